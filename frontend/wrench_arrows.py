"""The base reaction moment drawn as arrows at the base frame O: measured (orange) and model
(blue, thinner), each the moment vector ``(Mx, My, Mz)`` scaled to :data:`M_PER_N_M` metres per
N*m, so the balanced arm's arrows shrink to nearly nothing and an unbalanced arm's grow."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import viser

#: Arrow length per N*m of moment, m.
M_PER_N_M = 0.1
#: Longest arrow drawn, m (a sensor overload must not fill the scene).
MAX_LEN_M = 0.4
MEASURED_RGB = (232, 132, 42)
MODEL_RGB = (52, 120, 200)


def moment_of(values: dict[str, Any] | None) -> np.ndarray | None:
    """``(Mx, My, Mz)`` of a snapshot's wrench dict, or None when any is missing."""
    if not values:
        return None
    out: list[float] = []
    for a in ("Mx", "My", "Mz"):
        v = values.get(a)
        if v is None or not math.isfinite(float(v)):
            return None
        out.append(float(v))
    return np.array(out)


def arrow_points(moment: np.ndarray) -> np.ndarray:
    """``(1, 2, 3)`` start (O) and end of the arrow of ``moment`` N*m."""
    v = moment * M_PER_N_M
    n = float(np.linalg.norm(v))
    if n > MAX_LEN_M:
        v = v * (MAX_LEN_M / n)
    return np.array([[[0.0, 0.0, 0.0], v]])


class MomentArrows:
    """The two arrows at O (hidden while their moment is unknown)."""

    def __init__(self, scene: viser.SceneApi, *, name: str = "/base_moment") -> None:
        self.handles: dict[str, Any] = {}
        for kind, rgb, r in (("measured", MEASURED_RGB, 0.006), ("model", MODEL_RGB, 0.004)):
            h = scene.add_arrows(
                f"{name}/{kind}",
                points=arrow_points(np.array([0.0, 0.0, 1e-3])),
                colors=rgb,
                shaft_radius=r,
                head_radius=2.2 * r,
                head_length=0.02,
            )
            h.visible = False
            self.handles[kind] = h
        self.shown: dict[str, np.ndarray | None] = {"measured": None, "model": None}

    def update(self, snap: dict[str, Any]) -> None:
        """Redraw from a snapshot (``wrench_measured`` and ``wrench``)."""
        for kind, key in (("measured", "wrench_measured"), ("model", "wrench")):
            m = moment_of(snap.get(key))
            h = self.handles[kind]
            prev = self.shown[kind]
            if m is None:
                if prev is not None:
                    h.visible = False
                    self.shown[kind] = None
                continue
            if prev is not None and np.allclose(prev, m, atol=2e-3):
                continue  # at rest nothing changes in the browser
            h.points = arrow_points(m)
            h.visible = bool(np.linalg.norm(m) > 1e-4)
            self.shown[kind] = m
