"""slope-daemon: road-slope estimation from CAN vehicle speed and a longitudinal accelerometer.

Data flow::

    CAN frame -> decode -> prefilter -> Kalman filter -> estimate -> encode -> CAN frame

:mod:`.core` runs that path; :mod:`.daemon` (live) and :mod:`.replay` (offline) feed it frames.
"""

__version__ = "0.1.0"
