"""slope-daemon: road-slope estimation from CAN vehicle speed and a longitudinal accelerometer.

Data flow, each step in the subpackage named beside it (README "Code layout")::

    CAN frame -> canio (decode) -> estimation (prefilter, Kalman filter) -> canio (encode) -> CAN frame

:mod:`.pipeline` runs that path; :mod:`.service` (live) and :mod:`.tools` (offline: replay and the other
commands) feed it frames.
"""

__version__ = "0.1.0"
