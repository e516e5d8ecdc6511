"""Writing a robot model as a TOML robot file (the format :func:`forbal_core.robot.load_robot`
reads), with comments that say where each value came from."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import tomlkit
from tomlkit.items import AoT, Table

#: Values this close to zero are round-off of a frame change and written as 0.
_ZERO = 1e-15
_DIGITS = 12


def _clean(value: Any) -> Any:
    if isinstance(value, bool) or value is None:
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError(f"cannot write {value} to TOML")
        if abs(value) < _ZERO:
            return 0.0
        return float(f"{value:.{_DIGITS}g}")
    if isinstance(value, int):
        return value
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    try:  # numpy scalars
        return _clean(float(value))
    except (TypeError, ValueError):
        return value


def _table(data: Mapping[str, Any], key: str, comments: Mapping[str, str]) -> Table:
    t = tomlkit.table()
    if key in comments:
        t.comment(comments[key])
    _fill(t, data, key, comments)
    return t


def _fill(
    container: Any, data: Mapping[str, Any], prefix: str, comments: Mapping[str, str]
) -> None:
    scalars = {k: v for k, v in data.items() if not _is_table(v)}
    tables = {k: v for k, v in data.items() if _is_table(v)}
    for k, v in scalars.items():
        item = tomlkit.item(v)
        dotted = f"{prefix}.{k}" if prefix else k
        if dotted in comments:
            item.comment(comments[dotted])
        container.add(k, item)
    for k, v in tables.items():
        dotted = f"{prefix}.{k}" if prefix else k
        if isinstance(v, list):
            aot = AoT([])
            for i, entry in enumerate(v):
                aot.append(_table(entry, f"{dotted}[{i}]", comments))
            container.add(k, aot)
        else:
            container.add(k, _table(v, dotted, comments))


def _is_table(v: Any) -> bool:
    if isinstance(v, Mapping):
        return True
    return isinstance(v, list) and bool(v) and all(isinstance(e, Mapping) for e in v)


def robot_toml(
    data: Mapping[str, Any],
    *,
    header: Sequence[str] = (),
    comments: Mapping[str, str] | None = None,
) -> str:
    """The TOML text of a robot model dict (as :func:`~forbal_core.robot.robot_from_dict` takes).

    Args:
        data: The model; floats are written with 12 significant digits, |x| < 1e-15 as 0.
        header: Comment lines at the top of the file.
        comments: Dotted key (``bodies.link11``, ``servos[0]``, ``geometry.joint_y_m``) ->
            comment written on that table's header or after that value.
    """
    doc = tomlkit.document()
    for line in header:
        doc.add(tomlkit.comment(line))
    _fill(doc, _clean(data), "", comments or {})
    return tomlkit.dumps(doc)
