"""The base force/torque sensor on the control side (docs/ft-sensor.md).

* :mod:`.status`: :class:`~.status.FtInfo`, what a snapshot says about the measured wrench
  (imported by :mod:`backend.snapshot`, so it imports nothing of the backend).
* :mod:`.calibration`: the paper's two-step calibration, its offsets and their file.
* :mod:`.feed`: :class:`~.feed.FtFeed`, the sensor filtered, aligned to the control samples and
  calibrated; it lives in the control process beside the loop and never stops the arm.
"""
