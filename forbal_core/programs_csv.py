"""CSV waypoint files: a header row of names (``t`` + pose axes or joint names, optional unit
suffixes) and one waypoint per row.

Rows are numbered as an editor shows them (the header is row 1); blank lines are skipped but
counted. A CSV file holds only the table, so the interpolation space and the acceleration time
come from the caller (command-line options) or default to the value space and 0.5 s.
"""

from __future__ import annotations

import csv
import io
import math
import re
from typing import cast

from forbal_core.errors import ProgramFormatError
from forbal_core.programs import MAX_WAYPOINTS, MIN_WAYPOINTS, Program, ProgramOrigin, check_times
from forbal_core.programs_columns import (
    UNITS,
    from_si,
    quantity_kind,
    resolve_columns,
    to_si,
    variant_of,
)
from forbal_core.programs_io import decode
from forbal_core.robot import Robot, Variant
from forbal_core.trajectory import Space

_NUMBER = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?")
_NOT_FINITE = re.compile(r"[+-]?(nan|inf|infinity)", re.IGNORECASE)


_SI = frozenset({"s", "m", "rad"})


def _fast_number(cell: str) -> float | None:
    """The common case (a plain ASCII decimal) quickly; None sends the cell to the full check."""
    if not cell.isascii() or "_" in cell:
        return None
    try:
        value = float(cell)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def parse_number(cell: str, where: str) -> float:
    """A decimal number (``1``, ``-0.25``, ``2.5e-3``), finite.

    Raises:
        ProgramFormatError: Empty, not a number (e.g. ``1,5`` or ``abc``) or NaN/inf.
    """
    text = cell.strip()
    if not text:
        raise ProgramFormatError(f"{where}: empty value (need a number)", value=cell, where=where)
    if _NOT_FINITE.fullmatch(text):
        raise ProgramFormatError(
            f"{where}: {text!r} is not finite (NaN and inf are not allowed)",
            value=text,
            where=where,
        )
    if not _NUMBER.fullmatch(text):
        raise ProgramFormatError(
            f"{where}: {text!r} is not a number (use a decimal point, e.g. 0.25)",
            value=text,
            where=where,
        )
    value = float(text)
    if not math.isfinite(value):
        raise ProgramFormatError(
            f"{where}: {text!r} overflows to infinity", value=text, where=where
        )
    return value


def parse_csv(
    data: bytes | str,
    *,
    robot: Robot | Variant | None = None,
    name: str = "program",
    interpolation: Space | None = None,
    accel_time_s: float | None = None,
) -> Program:
    """Parse a CSV waypoint file.

    Args:
        data: File content.
        robot: Expected robot or variant (None: inferred from the columns).
        name: Program name.
        interpolation: Interpolation space (default: the value space).
        accel_time_s: Acceleration time of the speed law (default: None = 0.5 s when planning).

    Raises:
        ProgramFormatError: See ``docs/waypoint-files.md`` for every rule; ``where`` is
            ``"row R"`` or ``"row R, column C"`` (header = row 1) or ``"file"``.
    """
    text = decode(data, "csv")
    expected = variant_of(robot)
    reader = csv.reader(io.StringIO(text, newline=""), skipinitialspace=True)
    header: list[str] | None = None
    header_row = 0
    cols = None
    scaled = False
    times: list[float] = []
    values: list[tuple[float, ...]] = []
    rows: list[int] = []
    try:
        for cells in reader:
            row = reader.line_num
            if not any(c.strip() for c in cells):
                continue  # blank line
            if header is None:
                header, header_row = cells, row

                def where(i: int, r: int = row, h: list[str] = cells) -> str:
                    return f"row {r}, column {h[i].strip() or i + 1}"

                cols = resolve_columns(cells, expected, where, f"row {row}")
                scaled = any(u not in _SI for u in cols.units)
                continue
            assert cols is not None
            if len(cells) != len(header):
                raise ProgramFormatError(
                    f"row {row}: {len(cells)} values, the header (row {header_row}) has "
                    f"{len(header)} columns",
                    value=len(cells),
                    allowed=len(header),
                    where=f"row {row}",
                )
            if len(times) >= MAX_WAYPOINTS:
                raise ProgramFormatError(
                    f"row {row}: more than {MAX_WAYPOINTS} waypoints",
                    value=len(times) + 1,
                    allowed=MAX_WAYPOINTS,
                    where=f"row {row}",
                )
            fast = [_fast_number(c) for c in cells]
            if None in fast:  # the slow path names the cell and the rule
                where_ = f"row {row}, column "
                nums = [parse_number(c, where_ + cols.labels[i]) for i, c in enumerate(cells)]
            else:
                nums = cast(list[float], fast)
            if scaled:
                nums = [
                    v if u in _SI else to_si(v, u) for v, u in zip(nums, cols.units, strict=True)
                ]
            times.append(nums[cols.time])
            values.append(tuple(nums[i] for i in cols.index))
            rows.append(row)
    except csv.Error as exc:
        raise ProgramFormatError(
            f"row {reader.line_num}: malformed CSV: {exc}", where=f"row {reader.line_num}"
        ) from exc
    if header is None or cols is None:
        raise ProgramFormatError(
            "empty file: need a header row (e.g. t,x,z) and at least 2 waypoints", where="file"
        )
    if len(times) < MIN_WAYPOINTS:
        what = "no waypoints after the header" if not times else "only 1 waypoint"
        raise ProgramFormatError(
            f"{what}: a program needs at least {MIN_WAYPOINTS}",
            value=len(times),
            allowed=f">= {MIN_WAYPOINTS}",
            where="file",
        )
    time_label = cols.labels[cols.time]
    check_times(times, lambda i: f"row {rows[i]}, column {time_label}")
    origin = ProgramOrigin(
        "csv", tuple(rows), time_label, tuple(cols.labels[i] for i in cols.index)
    )
    return Program(
        name=name,
        robot=cols.robot,
        space=cols.space,
        t_s=tuple(times),
        values=tuple(values),
        interpolation=interpolation,
        accel_time_s=accel_time_s,
        origin=origin,
    )


def labels_for(program: Program, units: dict[str, str] | None) -> list[tuple[str, str]]:
    """``(label, unit)`` of the time and every value column; SI names are written bare.

    Raises:
        ProgramFormatError: A unit that does not fit the quantity (e.g. ``x: deg``).
    """
    out = []
    for name in ("t", *program.columns):
        unit = (units or {}).get(name)
        if unit is None:
            out.append((name, ""))
            continue
        table = UNITS[quantity_kind(name)]
        if unit not in table:
            raise ProgramFormatError(
                f"unit {unit!r} for {name}: allowed {', '.join(table)}",
                value=unit,
                allowed=list(table),
                where=name,
            )
        out.append((f"{name}_{unit}", unit))
    return out


def _num(value: float, unit: str) -> str:
    return repr(from_si(value, unit) if unit else value)


def write_csv(program: Program, *, units: dict[str, str] | None = None) -> str:
    """The program as CSV text: header ``t,<columns>`` then one row per waypoint.

    Values are written with ``repr`` (shortest exact form), so SI files round-trip exactly.
    """
    labels = labels_for(program, units)
    lines = [",".join(lab for lab, _ in labels)]
    for t, row in zip(program.t_s, program.values, strict=True):
        cells = [_num(t, labels[0][1])]
        cells += [_num(v, u) for v, (_, u) in zip(row, labels[1:], strict=True)]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"
