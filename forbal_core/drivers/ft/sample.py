"""What the force/torque sensor delivers: one timestamped sample, the sensor's identity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from forbal_core.drivers.ft.protocol import overloaded_axes

Array = NDArray[np.float64]


@dataclass(frozen=True)
class FtSample:
    """One F/T packet as received.

    Attributes:
        t_s: Host clock when its bytes were read (``time.monotonic``), s.
        seq: Number of the packet since connect (0, 1, ...): a gap is a lost packet.
        wrench: ``(Fx, Fy, Fz, Tx, Ty, Tz)`` ``(6,)`` in N and N*m, as the sensor sends it
            (after its own bias, before any software offset).
        overload: Overload status byte (bit 5 Fx ... bit 0 Tz).
        spare: The two don't-care bytes (15-16) as a big-endian number: meaningless on a real
            sensor; the emulator numbers its packets there (mod 65536), which the benchmark
            uses to find lost packets and each packet's send time.
    """

    t_s: float
    seq: int
    wrench: Array
    overload: int = 0
    spare: int = 0

    @property
    def overloaded(self) -> tuple[str, ...]:
        """Axes flagged as overloaded."""
        return overloaded_axes(self.overload)


@dataclass(frozen=True)
class SensorInfo:
    """Identity and settings read from the sensor at connect.

    Attributes:
        model: Model name (``RFT40-SA01``).
        serial: Serial number.
        firmware: Firmware version.
        dividers: Counts per N / N*m of each axis used to decode ``(6,)``.
        known_model: False when the model is not in the tables (default dividers assumed).
    """

    model: str
    serial: str
    firmware: str
    dividers: tuple[float, float, float, float, float, float]
    known_model: bool = True
