"""The Robotous RFT series serial protocol as data: commands, parameter indices, models.

Every number here is from the fact sheet ``/work/shared/notes/ft-sensor.md``, which cites the
RFT Series manual ver. 1.82 (M182) section by section; the section is named beside each table.
Where the official sources disagree, the manual wins and the note says so.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final

# ----------------------------------------------------------------------------------- framing
#: Start and end of every packet (M182 §3.5.2).
SOP: Final = 0x55
EOP: Final = 0xAA
#: Bytes of a command (SOP, D1..D8, CHK, EOP) and of a response (SOP, D1..D16, CHK, EOP).
COMMAND_SIZE: Final = 11
RESPONSE_SIZE: Final = 19
#: Data-field bytes of each (the checksum is their sum mod 256).
COMMAND_DATA: Final = 8
RESPONSE_DATA: Final = 16
#: Bits on the wire per byte (8N1: start, 8 data, stop).
BITS_PER_BYTE: Final = 10

# ---------------------------------------------------------------------------------- commands
#: Command IDs (D1), M182 §3.6.1-3.6.19.
CMD_READ_MODEL: Final = 0x01
CMD_READ_SERIAL: Final = 0x02
CMD_READ_FIRMWARE: Final = 0x03
CMD_SET_BAUD: Final = 0x06
CMD_READ_BAUD: Final = 0x07
CMD_SET_FILTER: Final = 0x08
CMD_READ_FILTER: Final = 0x09
CMD_READ_FT: Final = 0x0A
CMD_START: Final = 0x0B
CMD_STOP: Final = 0x0C
CMD_SET_RATE: Final = 0x0F
CMD_READ_RATE: Final = 0x10
CMD_SET_BIAS: Final = 0x11
CMD_READ_OVERLOAD: Final = 0x12

COMMAND_NAMES: Final = MappingProxyType(
    {
        CMD_READ_MODEL: "read model name",
        CMD_READ_SERIAL: "read serial number",
        CMD_READ_FIRMWARE: "read firmware version",
        CMD_SET_BAUD: "set baud rate",
        CMD_READ_BAUD: "read baud rate",
        CMD_SET_FILTER: "set filter",
        CMD_READ_FILTER: "read filter",
        CMD_READ_FT: "read F/T once",
        CMD_START: "start F/T output",
        CMD_STOP: "stop F/T output",
        CMD_SET_RATE: "set output rate",
        CMD_READ_RATE: "read output rate",
        CMD_SET_BIAS: "set bias",
        CMD_READ_OVERLOAD: "read overload count",
    }
)
#: Commands the sensor never answers (M182 §3.6.13, §3.6.17).
NO_REPLY: Final = frozenset({CMD_STOP, CMD_SET_BIAS})
#: The only commands executed while F/T output runs (M182 §3.3; M17 lists Read Output Rate
#: instead of Set Bias, the newer manual wins).
WHILE_STREAMING: Final = frozenset({CMD_STOP, CMD_SET_BIAS})
#: Length of the ASCII strings of commands 0x01-0x03 (D2..D16).
STRING_BYTES: Final = 15

#: Error codes in D3 of a failed set command (M182 §3.6.19).
ERROR_CODES: Final = MappingProxyType(
    {1: "unsupported command", 2: "value out of range", 3: "failed to set parameters (EEPROM)"}
)
ERR_UNSUPPORTED: Final = 1
ERR_RANGE: Final = 2

# ------------------------------------------------------------------------ parameter indices
#: Baud index -> bit/s (M182 §3.6.7); 0 and 4 are both 115200, 0 the factory default.
BAUD_BY_INDEX: Final = MappingProxyType(
    {0: 115_200, 1: 921_600, 2: 460_800, 3: 230_400, 4: 115_200, 5: 57_600}
)
#: Low-pass cutoff index (filter type 1) -> Hz; index 0 is "no filter" (M182 §3.6.9; the
#: PKT_H macro names run the other way round, the official GUI follows the manual).
CUTOFF_BY_INDEX: Final = MappingProxyType(
    {
        1: 500.0,
        2: 300.0,
        3: 200.0,
        4: 150.0,
        5: 100.0,
        6: 50.0,
        7: 40.0,
        8: 30.0,
        9: 20.0,
        10: 10.0,
        11: 5.0,
        12: 3.0,
        13: 2.0,
        14: 1.0,
    }
)
FILTER_NONE: Final = 0
FILTER_LOWPASS: Final = 1
#: Output-rate index -> Hz (M182 §3.6.16); 0 and 5 are both 200 Hz, 0 the factory default.
RATE_BY_INDEX: Final = MappingProxyType(
    {0: 200.0, 1: 10.0, 2: 20.0, 3: 50.0, 4: 100.0, 5: 200.0, 6: 333.0, 7: 500.0, 8: 1000.0}
)
#: Highest output rate each line rate carries, Hz (M182 §3.6.16; M17).
MAX_RATE_BY_BAUD: Final = MappingProxyType(
    {921_600: 1000.0, 460_800: 500.0, 230_400: 500.0, 115_200: 333.0, 57_600: 200.0}
)


def index_of(table: MappingProxyType[int, float] | MappingProxyType[int, int], value: float) -> int:
    """The first index of ``table`` whose value is ``value`` (the canonical one), or -1."""
    for index, v in table.items():
        if v == value:
            return index
    return -1


# ------------------------------------------------------------------------------- F/T layout
#: Axis names in packet order (M182 §3.6.11).
AXES: Final = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
#: Byte offset of the first F/T value in a response, and of the overload status byte.
FT_OFFSET: Final = 2
OVERLOAD_OFFSET: Final = 14
#: Overload status bit of each axis: bit 5 Fx ... bit 0 Tz (M182 §3.6.11; PKT_H).
OVERLOAD_BITS: Final = MappingProxyType({axis: 1 << (5 - k) for k, axis in enumerate(AXES)})
#: A bit is set while its component exceeds the rated capacity by more than this factor.
OVERLOAD_FACTOR: Final = 1.2


@dataclass(frozen=True)
class SensorModel:
    """One RFT model: dividers, rated capacity per axis, fastest output rate.

    Attributes:
        name: Model name as the sensor reports it (``RFT40-SA01``).
        force_divider: Counts per N of Fx, Fy, Fz (raw = N * divider).
        torque_divider: Counts per N*m of Tx, Ty, Tz.
        capacity: Rated capacity ``(Fx, Fy, Fz, Tx, Ty, Tz)`` in N and N*m, or None where the
            fact sheet does not give it.
        max_rate_hz: Fastest output rate of the model, Hz (specification table).
    """

    name: str
    force_divider: float
    torque_divider: float
    capacity: tuple[float, float, float, float, float, float] | None
    max_rate_hz: float

    @property
    def dividers(self) -> tuple[float, float, float, float, float, float]:
        """Divider of each axis in packet order."""
        f, t = self.force_divider, self.torque_divider
        return (f, f, f, t, t, t)

    @property
    def full_scale(self) -> tuple[float, float, float, float, float, float]:
        """Largest magnitude a packet can carry per axis (int16 / divider), N and N*m."""
        return tuple(32767.0 / d for d in self.dividers)  # type: ignore[return-value]

    @property
    def overload_limit(self) -> tuple[float, float, float, float, float, float]:
        """Magnitude beyond which an axis' overload bit is set: 120 % of the rated capacity
        (M182 §3.6.11), or the full scale where the capacity is not known."""
        if self.capacity is None:
            return self.full_scale
        return tuple(OVERLOAD_FACTOR * c for c in self.capacity)  # type: ignore[return-value]


_100N = (100.0, 100.0, 150.0, 2.5, 2.5, 2.5)

#: Models with their dividers (M182 §3.6.11; M17 adds RFT76/RFT82) and, for the "100 N"
#: models, capacities (SPEC, M182 §4.1). The paper's "100 N" sensor fits RFT40-SA01 and
#: RFT44-SB01 (both 50/2000, 200 Hz); which of the two is unconfirmed. Other models: 1000 Hz.
MODELS: Final = MappingProxyType(
    {
        m.name: m
        for m in (
            SensorModel("RFT40-SA01", 50, 2000, _100N, 200.0),
            SensorModel("RFT44-SB01", 50, 2000, _100N, 200.0),
            SensorModel("RFT60-HA01", 50, 2000, None, 1000.0),
            SensorModel("RFT64-SB01", 50, 2000, None, 1000.0),
            SensorModel("RFT64-6A01", 50, 1000, None, 1000.0),
            SensorModel("RFT76-HA01", 50, 2000, None, 1000.0),
            SensorModel("RFT80-6A01", 50, 1000, None, 1000.0),
            SensorModel("RFT80-6A02", 50, 1000, None, 1000.0),
            SensorModel("RFT80-6A03", 25, 500, None, 1000.0),
            SensorModel("RFT82-HA02", 50, 1000, None, 1000.0),
        )
    }
)
#: The model assumed when the sensor's name is not in :data:`MODELS` (library default
#: dividers 50/2000, PKT_H) and the one the emulator plays by default.
DEFAULT_MODEL: Final = "RFT40-SA01"


def max_rate_hz(model: SensorModel, baud: int) -> float:
    """Fastest output rate the model delivers at ``baud`` bit/s, Hz."""
    return min(model.max_rate_hz, MAX_RATE_BY_BAUD.get(baud, 0.0))


def packet_wire_s(baud: int, size: int = RESPONSE_SIZE) -> float:
    """Time ``size`` bytes take on the line at ``baud`` bit/s (8N1), s."""
    return size * BITS_PER_BYTE / baud
