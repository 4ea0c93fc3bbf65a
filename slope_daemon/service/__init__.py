"""The live daemon: the loop on the bus, the frame clock, signals and reload, sd_notify, status.
"""
