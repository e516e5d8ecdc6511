"""The base force/torque sensor: Robotous RFT series over a serial port, and its emulator.

* :mod:`.tables`: the protocol as data (commands, indices, models and dividers).
* :mod:`.protocol`: packets (build, check, decode) and a resynchronising reader.
* :mod:`.driver`: :class:`RftSensor`, the sensor over pyserial with a timestamping reader thread.
* :mod:`.emulator_core` / :mod:`.emulator`: the sensor's firmware and a pty speaking it.
* :mod:`.faults`: the emulator's fault spec.

See docs/ft-sensor.md.
"""

from forbal_core.drivers.ft.driver import RftSensor
from forbal_core.drivers.ft.errors import (
    FtChecksumError,
    FtCommandError,
    FtError,
    FtOverloadError,
    FtPortGoneError,
    FtSilentError,
)
from forbal_core.drivers.ft.sample import FtSample, SensorInfo

__all__ = [
    "FtChecksumError",
    "FtCommandError",
    "FtError",
    "FtOverloadError",
    "FtPortGoneError",
    "FtSample",
    "FtSilentError",
    "RftSensor",
    "SensorInfo",
]
