"""URDF's roll-pitch-yaw and homogeneous transforms (numpy)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def rpy_to_matrix(rpy_rad: ArrayLike) -> Array:
    """URDF roll-pitch-yaw ``(3,)`` rad -> rotation ``Rz(yaw) Ry(pitch) Rx(roll)`` ``(3, 3)``."""
    r, p, y = (float(v) for v in np.asarray(rpy_rad, dtype=float))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def rpy_of(R: ArrayLike) -> Array:
    """Roll-pitch-yaw ``(3,)`` rad of a rotation ``(3, 3)`` (inverse of :func:`rpy_to_matrix`;
    at pitch +-pi/2 the roll takes the whole of roll -/+ yaw)."""
    M = np.asarray(R, dtype=float)
    sp = float(np.clip(-M[2, 0], -1.0, 1.0))
    pitch = float(np.arcsin(sp))
    if abs(sp) < 1.0 - 1e-12:
        roll = float(np.arctan2(M[2, 1], M[2, 2]))
        yaw = float(np.arctan2(M[1, 0], M[0, 0]))
    else:  # gimbal lock: yaw = 0, roll from the remaining block
        yaw = 0.0
        roll = float(np.arctan2(sp * M[0, 1], M[1, 1]))
    return np.array([roll, pitch, yaw])


def transform(R: ArrayLike, p: ArrayLike) -> Array:
    """Homogeneous ``(4, 4)`` from rotation ``(3, 3)`` and translation ``(3,)``."""
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, dtype=float)
    T[:3, 3] = np.asarray(p, dtype=float)
    return T
