"""``slope-daemon bench``: what the daemon costs on this machine, measured against baselines.
"""
