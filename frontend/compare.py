"""Comparing two runs fairly: are they comparable, and robust figures from their samples.

A comparison (``A`` the run under test, e.g. balanced; ``B`` the reference, e.g. unbalanced)
is only meaningful if both ran the same program the same number of times, with different
counter masses, and with a loop that kept its timing. :func:`comparability` names every
difference. The figures are computed from the recorded samples (the ``/samples`` CSV): the
mean and the 99th percentile of |x| per metric (a maximum is one late cycle's spike; p99 is
what the arm really does), and the reduction ``(B - A) / B`` only where B is clearly away from
zero (:func:`reduction`): a percentage of a near-zero base says nothing.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

#: A base below this fraction of the largest value of its group (and below the absolute floor
#: of its unit) gets no percentage.
NEAR_ZERO_FRACTION = 0.05
NEAR_ZERO_ABS = {"N·m": 0.01, "N": 0.05}
#: Sample periods above this multiple of the median count as late cycles.
LATE_FACTOR = 1.5
#: More late cycles than this fraction, or p99 periods that differ by this factor: a warning.
LATE_WARN_FRACTION = 0.02
P99_RATIO_WARN = 1.5


def _abs_stats(x: Array) -> tuple[float | None, float | None]:
    x = np.abs(np.asarray(x, dtype=float))
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None, None
    return float(np.mean(x)), float(np.percentile(x, 99))


def robust_figures(
    cols: Mapping[str, Array], joints: list[str]
) -> dict[str, tuple[str, float | None, float | None]]:
    """``{metric: (unit, mean |x|, p99 |x|)}`` from a run's sample columns (CSV headers)."""
    out: dict[str, tuple[str, float | None, float | None]] = {}
    groups = (
        ("|τ| measured", "tau_meas_{}_N_m", joints, "N·m"),
        ("|τ| model", "tau_model_{}_N_m", joints, "N·m"),
        ("|M|", "{}_N_m", ["Mx", "My", "Mz"], "N·m"),
        ("|F|", "{}_N", ["Fx", "Fy", "Fz"], "N"),
    )
    for label, pattern, names, unit in groups:
        for n in names:
            col = cols.get(pattern.format(n))
            if col is not None:
                out[f"{label} {n}"] = (unit, *_abs_stats(col))
    return out


def timing(cols: Mapping[str, Array]) -> dict[str, float]:
    """Sample periods of a run: ``period_ms_p50``, ``period_ms_p99``, ``late_fraction``."""
    t = np.asarray(cols.get("t_s", np.zeros(0)), dtype=float)
    dt = np.diff(t)
    dt = dt[np.isfinite(dt) & (dt > 0)]
    if dt.size == 0:
        return {"period_ms_p50": float("nan"), "period_ms_p99": float("nan"), "late_fraction": 0.0}
    med = float(np.median(dt))
    return {
        "period_ms_p50": 1000.0 * med,
        "period_ms_p99": 1000.0 * float(np.percentile(dt, 99)),
        "late_fraction": float(np.mean(dt > LATE_FACTOR * med)),
    }


def reduction(a: float | None, b: float | None, floor: float) -> float | None:
    """``(b - a) / b * 100``, or None if either is missing or ``|b| < floor`` (near zero)."""
    if a is None or b is None or not np.isfinite(a) or not np.isfinite(b) or abs(b) < floor:
        return None
    return 100.0 * (b - a) / b


def floors(figs: dict[str, tuple[str, float | None, float | None]]) -> dict[str, float]:
    """The near-zero floor of each metric: a fraction of its group's largest mean, at least
    the unit's absolute floor."""
    out: dict[str, float] = {}
    for label, (unit, _mean, _p99) in figs.items():
        group = label.rsplit(" ", 1)[0]
        big = max((m or 0.0) for k, (_u, m, _) in figs.items() if k.rsplit(" ", 1)[0] == group)
        out[label] = max(NEAR_ZERO_ABS.get(unit, 0.0), NEAR_ZERO_FRACTION * big)
    return out


def comparability(
    ra: dict[str, Any], rb: dict[str, Any], ta: dict[str, float], tb: dict[str, float]
) -> list[str]:
    """Why runs ``ra`` and ``rb`` (``GET /api/runs/{id}`` records) may not be comparable, in
    plain words; empty when they are. ``ta``/``tb``: their :func:`timing`."""
    out: list[str] = []
    pa, pb = ra.get("params") or {}, rb.get("params") or {}
    if ra.get("program_id") != rb.get("program_id"):
        out.append(
            f"different programs: A ran #{ra.get('program_id')} {ra.get('program_name')}, "
            f"B #{rb.get('program_id')} {rb.get('program_name')}"
        )
    if (pa.get("repetitions") or 1) != (pb.get("repetitions") or 1):
        out.append(
            f"different repetitions: A {pa.get('repetitions') or 1}, B {pb.get('repetitions') or 1}"
            " (the mean over more repetitions weighs the start and end differently)"
        )
    for key, what in (("speed_scale", "speed scale"), ("space", "interpolation")):
        if pa.get(key) != pb.get(key):
            out.append(f"different {what}: A {pa.get(key)}, B {pb.get(key)}")
    ca, cb = pa.get("counter_masses"), pb.get("counter_masses")
    if ca is None or cb is None:
        out.append(
            "a run does not record its counter masses (it ran with the backend's setting "
            f"of the time): A {ca or 'not recorded'}, B {cb or 'not recorded'}"
        )
    elif ca == cb:
        out.append(f"the same counter masses ({ca}): there is no balancing difference to see")
    for name, t in (("A", ta), ("B", tb)):
        if t["late_fraction"] > LATE_WARN_FRACTION:
            out.append(
                f"run {name} had {100 * t['late_fraction']:.1f} % late cycles (p99 period "
                f"{t['period_ms_p99']:.0f} ms): its torques have spikes from the late loop"
            )
    p99a, p99b = ta["period_ms_p99"], tb["period_ms_p99"]
    finite = np.isfinite(p99a) and np.isfinite(p99b) and min(p99a, p99b) > 0
    if finite and max(p99a, p99b) / min(p99a, p99b) > P99_RATIO_WARN:
        out.append(
            f"the loop's timing differed: p99 sample period A {p99a:.0f} ms, B {p99b:.0f} ms"
        )
    for name, r in (("A", ra), ("B", rb)):
        if r.get("status") != "completed":
            out.append(f"run {name} did not complete ({r.get('status')})")
    return out


def comparison_rows(
    fa: dict[str, tuple[str, float | None, float | None]],
    fb: dict[str, tuple[str, float | None, float | None]],
) -> list[list[str]]:
    """Table rows ``[metric (unit), A mean, B mean, reduction, A p99, B p99, reduction]``."""

    def num(v: float | None) -> str:
        return "–" if v is None else f"{v:.4g}"

    def pct(v: float | None) -> str:
        return "– (B near 0)" if v is None else f"{v:+.0f} %"

    fl = floors(fb)
    rows = []
    for label, (unit, ma, pa) in fa.items():
        if label not in fb:
            continue
        _u, mb, pb = fb[label]
        rows.append(
            [
                f"{label} ({unit})",
                num(ma),
                num(mb),
                pct(reduction(ma, mb, fl[label])),
                num(pa),
                num(pb),
                pct(reduction(pa, pb, fl[label])),
            ]
        )
    return rows
