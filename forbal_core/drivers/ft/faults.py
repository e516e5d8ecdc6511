"""Faults of the emulated F/T sensor: a spec string parsed into a schedule and rates.

Grammar (comma-separated items; T and D in seconds of emulator time, P a probability):

* ``unplug@T``: the pty closes at T (USB unplugged); the emulator then exits.
* ``stall@T[+D]``: from T (for D s, default: for good) the sensor sends nothing and answers
  nothing (a hung firmware or a cut data line).
* ``noise=SF[/ST]``: white Gaussian noise on every reading, SF N on forces, ST N*m on torques
  (default ST = SF / 40).
* ``drift=RF[/RT]``: every axis drifts by RF N/s (forces) and RT N*m/s (torques, default
  RF / 40), as a warming strain gauge does.
* ``overload=AXIS@T[+D]``: AXIS (Fx..Tz) reads beyond 120 % of its capacity from T (D s, default
  0.5 s): its overload bit is set and the sensor counts it.
* ``crc=P``: each F/T packet gets a wrong checksum with probability P.
* ``truncate=P``: each F/T packet is cut short (1..18 bytes sent) with probability P.
* ``garbage=P``: 1..8 random bytes precede an F/T packet with probability P.
* ``seed=N``: seed of the random draws (default 0: runs are reproducible).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from forbal_core.drivers.ft.tables import AXES
from forbal_core.errors import ForbalError

#: The item forms, for messages and ``--help``.
FT_FAULT_ITEMS = (
    "unplug@T, stall@T[+D], noise=SF[/ST], drift=RF[/RT], overload=AXIS@T[+D], crc=P, "
    "truncate=P, garbage=P, seed=N"
)


class FtFaultSpecError(ForbalError):
    """A ``--faults`` item of the F/T emulator does not parse."""


@dataclass(frozen=True)
class Window:
    """A fault active from ``start_s`` for ``duration_s`` (inf: for good)."""

    start_s: float
    duration_s: float = float("inf")

    def active(self, t_s: float) -> bool:
        """True while the fault acts at emulator time ``t_s``."""
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass
class FtFaults:
    """The parsed fault spec (see the module docstring)."""

    unplug_s: float | None = None
    stalls: list[Window] = field(default_factory=list)
    noise: tuple[float, float] = (0.0, 0.0)
    drift: tuple[float, float] = (0.0, 0.0)
    overloads: list[tuple[int, Window]] = field(default_factory=list)
    crc: float = 0.0
    truncate: float = 0.0
    garbage: float = 0.0
    seed: int = 0

    def stalled(self, t_s: float) -> bool:
        """True while a stall acts."""
        return any(w.active(t_s) for w in self.stalls)

    def overloaded_axes(self, t_s: float) -> list[int]:
        """Indices (0 Fx .. 5 Tz) forced beyond capacity now."""
        return [k for k, w in self.overloads if w.active(t_s)]


def _number(item: str, text: str, *, lo: float = 0.0, hi: float = float("inf")) -> float:
    try:
        value = float(text)
    except ValueError:
        raise FtFaultSpecError(
            f"fault {item!r}: {text!r} is not a number", value=item, where=item
        ) from None
    if not lo <= value <= hi:
        raise FtFaultSpecError(
            f"fault {item!r}: {value:g} outside [{lo:g}, {hi:g}]",
            value=value,
            allowed=(lo, hi),
            where=item,
        )
    return value


def _window(item: str, text: str, default_s: float) -> Window:
    start, _, dur = text.partition("+")
    return Window(_number(item, start), _number(item, dur) if dur else default_s)


def _pair(item: str, text: str) -> tuple[float, float]:
    f, _, t = text.partition("/")
    force = _number(item, f)
    return force, (_number(item, t) if t else force / 40.0)


def parse_ft_faults(spec: str | None) -> FtFaults:
    """Parse a fault spec (None or "" = no faults).

    Raises:
        FtFaultSpecError: An item does not parse; the message names it and the allowed forms.
    """
    out = FtFaults()
    if not spec:
        return out
    for raw in spec.split(","):
        item = raw.strip()
        if not item:
            continue
        key, sep, rest = item.partition("=")
        if not sep:
            key, sep, rest = item.partition("@")
            if key == "unplug" and sep:
                out.unplug_s = _number(item, rest)
                continue
            if key == "stall" and sep:
                out.stalls.append(_window(item, rest, float("inf")))
                continue
        elif key in ("crc", "truncate", "garbage"):
            setattr(out, key, _number(item, rest, hi=1.0))
            continue
        elif key in ("noise", "drift"):
            setattr(out, key, _pair(item, rest))
            continue
        elif key == "seed":
            out.seed = int(_number(item, rest, hi=2**32 - 1))
            continue
        elif key == "overload":
            axis, at, when = rest.partition("@")
            if axis not in AXES or not at:
                raise FtFaultSpecError(
                    f"fault {item!r}: want overload=AXIS@T[+D] with AXIS one of {', '.join(AXES)}",
                    value=item,
                    allowed=list(AXES),
                    where=item,
                )
            out.overloads.append((AXES.index(axis), _window(item, when, 0.5)))
            continue
        raise FtFaultSpecError(
            f"fault {item!r} not understood; allowed items: {FT_FAULT_ITEMS}",
            value=item,
            allowed=FT_FAULT_ITEMS,
            where=item,
        )
    return out
