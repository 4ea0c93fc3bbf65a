"""The one path from a CAN frame to an estimate, the same live and offline.

Decode -> input health (periods, timeouts, stuck inputs) -> estimator -> status -> publish schedule.
"""
