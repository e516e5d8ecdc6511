"""A run's samples: the standard row columns, their units, and the :class:`RunSamples` arrays.

A sample row holds, in this order, for every joint ``j`` of ``robot.joint_names``: ``q_<j>``
(rad), ``q_goal_<j>`` (rad), ``qd_<j>`` (rad/s), ``tau_meas_<j>`` (N*m), ``tau_model_<j>``
(N*m); then the model base wrench ``Fx, Fy, Fz`` (N) and ``Mx, My, Mz`` (N*m). The time ``t``
(s) is stored beside the row. CSV headers append the unit: ``q_q11_rad``, ``qd_q11_rad_s``,
``Fz_N``.

A run the controller records (:func:`run_columns`) adds the base wrench measured by the
force/torque sensor, ``Fx_meas`` ... ``Mz_meas`` (same units; NaN where there was none: no
sensor, a fault, stale data; runs recorded before the sensor lack the columns), and the cycle's
``lateness`` (s).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from backend.store_db import NotFoundError, StoreError

_COLUMN_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
#: Base wrench columns: force (N) then moment (N*m) in frame O.
WRENCH_AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: Row-column prefixes (one column per joint) in row order, and the unit suffix used in CSV.
JOINT_GROUPS: tuple[tuple[str, str], ...] = (
    ("q", "rad"),
    ("q_goal", "rad"),
    ("qd", "rad_s"),
    ("tau_meas", "N_m"),
    ("tau_model", "N_m"),
)


@dataclass(frozen=True, eq=False)
class RunSamples:
    """A run's samples as arrays.

    Attributes:
        run_id: The run.
        columns: Row column names (without ``t``), e.g. ``q_q11``, ``tau_meas_q21``, ``Fz``.
        seq: ``(n,)`` sample sequence numbers 0, 1, ... (contiguous).
        t_s: ``(n,)`` sample times as recorded, s.
        data: ``(n, len(columns))`` values, SI units (rad, rad/s, N*m, N).
    """

    run_id: int
    columns: tuple[str, ...]
    seq: NDArray[np.int64]
    t_s: NDArray[np.float64]
    data: NDArray[np.float64]
    _index: dict[str, int] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_index", {c: i for i, c in enumerate(self.columns)})

    def __len__(self) -> int:
        return int(self.t_s.shape[0])

    def __contains__(self, name: object) -> bool:
        return name == "t" or name in self._index

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        """Column ``name`` ``(n,)`` (``"t"`` gives the times)."""
        if name == "t":
            return self.t_s
        if name not in self._index:
            raise NotFoundError(
                f"run {self.run_id} has no sample column {name!r}",
                value=name,
                allowed=list(self.columns),
                where="column",
            )
        return self.data[:, self._index[name]]

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joints named by the ``q_<joint>`` columns, in column order."""
        return tuple(
            c[2:] for c in self.columns if c.startswith("q_") and not c.startswith("q_goal_")
        )

    def joints(self, prefix: str) -> NDArray[np.float64] | None:
        """The ``<prefix>_<joint>`` columns ``(n, n_joints)`` in joint order, None if any is absent.

        Args:
            prefix: ``"q"``, ``"q_goal"``, ``"qd"``, ``"tau_meas"`` or ``"tau_model"``.
        """
        names = [f"{prefix}_{j}" for j in self.joint_names]
        if not names or any(n not in self._index for n in names):
            return None
        return self.data[:, [self._index[n] for n in names]]


def sample_columns(joint_names: Sequence[str]) -> list[str]:
    """The standard sample row columns (without ``t``) for a robot's joints.

    Order: ``q_<j>`` (rad), ``q_goal_<j>`` (rad), ``qd_<j>`` (rad/s), ``tau_meas_<j>`` (N*m),
    ``tau_model_<j>`` (N*m) for every joint, then the base wrench ``Fx, Fy, Fz`` (N) and
    ``Mx, My, Mz`` (N*m). Five joints give 31 columns.
    """
    return [f"{p}_{j}" for p, _ in JOINT_GROUPS for j in joint_names] + list(WRENCH_AXES)


#: Measured base wrench columns (F/T sensor, low-passed, calibrated, aligned to the joint
#: reading), in the order and units of :data:`WRENCH_AXES`.
MEASURED_AXES = tuple(f"{a}_meas" for a in WRENCH_AXES)

#: Timing column appended by the controller to every recorded row: how late the cycle woke
#: after its deadline, s (skipped slots included).
TIMING_COLUMNS = ("lateness",)


def run_columns(joint_names: Sequence[str]) -> list[str]:
    """The columns the controller records: :func:`sample_columns`, the measured wrench
    :data:`MEASURED_AXES`, then ``lateness`` (s)."""
    return [*sample_columns(joint_names), *MEASURED_AXES, *TIMING_COLUMNS]


def column_unit(name: str) -> str:
    """Unit suffix of a sample column (``"rad"``, ``"rad_s"``, ``"N_m"``, ``"N"``, ``"s"``; ``""``
    if unknown)."""
    if name == "t" or name in TIMING_COLUMNS:
        return "s"
    if name in WRENCH_AXES or name in MEASURED_AXES:
        return "N" if name[0] == "F" else "N_m"
    # Longest prefix first so that q_goal_ wins over q_.
    for prefix, unit in sorted(JOINT_GROUPS, key=lambda g: -len(g[0])):
        if name.startswith(prefix + "_"):
            return unit
    return ""


def csv_header_name(name: str) -> str:
    """A column's CSV header: its name with the unit appended, e.g. ``q_q11_rad``, ``Fz_N``."""
    unit = column_unit(name)
    return f"{name}_{unit}" if unit else name


def validate_columns(columns: Sequence[str]) -> tuple[str, ...]:
    """Check sample column names: identifiers (letter first, <= 64 chars), unique, not ``t``.

    Raises:
        StoreError: Naming the first bad column.
    """
    cols = tuple(columns)
    if not cols:
        raise StoreError("a run needs at least one sample column", value=[], where="columns")
    seen: set[str] = set()
    for i, c in enumerate(cols):
        if not isinstance(c, str) or not _COLUMN_RE.match(c) or c == "t":
            raise StoreError(
                f"sample column {c!r} is not a valid name",
                value=c,
                allowed="letter then letters/digits/_ (<= 64), not 't'",
                where=f"columns[{i}]",
            )
        if c in seen:
            raise StoreError(f"sample column {c!r} appears twice", value=c, where=f"columns[{i}]")
        seen.add(c)
    return cols
