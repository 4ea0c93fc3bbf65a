"""Slope estimation, pure: the Kalman filter, prefilters, noise adaptation, the profiles.

No python-can, no cantools, no clock, no logging, no I/O: time comes in with every sample.
"""
