"""slope-daemon: road-slope estimation from CAN vehicle speed and a longitudinal accelerometer.

Data flow, one module per step::

    CAN frame -> decode -> prefilter -> kalman (+ adaptive R) -> estimator -> encode -> CAN frame

``pipeline`` strings these together; ``service`` (live) and ``replay`` (offline) feed it frames.
"""

__version__ = "0.1.0"
