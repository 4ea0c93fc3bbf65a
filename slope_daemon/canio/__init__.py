"""CAN in and out: DBC files, frame -> sample (decode), estimate -> frame (encode), log readers, the bus.

Knows python-can and cantools; knows nothing of estimation.
"""
