"""Typed errors of the force/torque sensor (all :class:`~forbal_core.errors.DriverError`)."""

from __future__ import annotations

from typing import Any

from forbal_core.drivers.base import PortGoneError
from forbal_core.errors import DriverError


class FtError(DriverError):
    """Root of the force/torque sensor's errors."""


class FtPortGoneError(FtError, PortGoneError):
    """The sensor's serial port could not be opened or vanished (USB unplugged)."""


class FtSilentError(FtError):
    """No F/T packet for longer than allowed while output runs (cable, stall, wrong baud).

    Attributes:
        silent_ms: How long nothing came, ms.
        limit_ms: The allowed silence, ms.
    """

    def __init__(self, message: str, *, silent_ms: float, limit_ms: float, **kw: Any) -> None:
        kw.setdefault("value", round(silent_ms, 1))
        kw.setdefault("allowed", f"<= {limit_ms:g} ms")
        super().__init__(message, **kw)
        self.silent_ms = silent_ms
        self.limit_ms = limit_ms


class FtChecksumError(FtError):
    """Too many damaged packets (bad checksum or end byte) among the recent ones.

    Attributes:
        rate: Damaged / (damaged + good) over the window, 0..1.
        limit: The allowed rate.
    """

    def __init__(self, message: str, *, rate: float, limit: float, **kw: Any) -> None:
        kw.setdefault("value", round(rate, 4))
        kw.setdefault("allowed", f"<= {limit:g}")
        super().__init__(message, **kw)
        self.rate = rate
        self.limit = limit


class FtOverloadError(FtError):
    """Axes beyond 120 % of their rated capacity (the sensor's overload status bits).

    Attributes:
        axes: Overloaded axis names in packet order, e.g. ``("Fz", "Tx")``.
        bits: The raw overload status byte.
    """

    def __init__(self, message: str, *, axes: tuple[str, ...], bits: int, **kw: Any) -> None:
        kw.setdefault("value", list(axes))
        kw.setdefault("where", ",".join(axes))
        super().__init__(message, **kw)
        self.axes = axes
        self.bits = bits


class FtCommandError(FtError):
    """A command failed: the sensor answered with an error code, did not answer in time, or
    the command is not executable in the present state (only Stop and Bias while streaming).

    Attributes:
        command_id: The command (D1).
        code: The sensor's error code (1 unsupported, 2 out of range, 3 EEPROM), or None.
    """

    def __init__(
        self, message: str, *, command_id: int, code: int | None = None, **kw: Any
    ) -> None:
        kw.setdefault("where", f"command 0x{command_id:02X}")
        super().__init__(message, **kw)
        self.command_id = command_id
        self.code = code
