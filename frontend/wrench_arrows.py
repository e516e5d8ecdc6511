"""The base reaction moment drawn as arrows at the base frame O: measured by the F/T sensor
(orange) and model (blue, thinner), each the moment vector ``(Mx, My, Mz)`` (right-hand rule)
scaled to :data:`M_PER_N_M` metres per N*m, so the balanced arm's arrows shrink to nearly nothing
and an unbalanced arm's grow. Both are drawn from the same snapshot, so a gap between their tips
is the model's error at that instant (or the sensor's offset before the calibration)."""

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


#: The arrows: kind, snapshot key, colour, shaft radius (m).
KINDS = (
    ("measured", "wrench_measured", MEASURED_RGB, 0.006),
    ("model", "wrench", MODEL_RGB, 0.004),
)


class MomentArrows:
    """The arrows at O (each hidden while its moment is unknown).

    Args:
        scene: The viser scene.
        name: Scene node prefix.
        kinds: Which to draw (``measured``, ``model``).
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        *,
        name: str = "/base_moment",
        kinds: tuple[str, ...] = ("measured", "model"),
    ) -> None:
        self.kinds = tuple((k, key) for k, key, _, _ in KINDS if k in kinds)
        self.handles: dict[str, Any] = {}
        for kind, _, rgb, r in KINDS:
            if kind not in kinds:
                continue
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
        self.shown: dict[str, np.ndarray | None] = dict.fromkeys(self.handles)

    def update(self, snap: dict[str, Any]) -> None:
        """Redraw from a snapshot (``wrench_measured`` and ``wrench``)."""
        for kind, key in self.kinds:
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
