"""Fitting the accelerometer's offset, sign and body pitch (and the speed's scale) from a drive.
"""
