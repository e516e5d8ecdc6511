"""The arm drawn with the meshes its robot file names (``[visual]``, e.g. the authors'
``forbal_description/meshes``), each moved with its frame from
:func:`forbal_core.frames.frame_motion`.

Meshes are read with trimesh (``.dae`` through pycollada, ``.stl``, ``.obj``, ``.ply``, ``.glb``)
and sent once with viser's ``add_mesh_trimesh``; afterwards only their poses change.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import trimesh
import viser
import viser.transforms as vtf
from numpy.typing import ArrayLike, NDArray

from forbal_core.frames import frame_motion
from forbal_core.robot import Robot
from forbal_core.urdf.transforms import rpy_to_matrix

log = logging.getLogger(__name__)
Array = NDArray[np.float64]


def load_mesh(path: str, scale: ArrayLike) -> trimesh.Trimesh:
    """One mesh file as a single scaled triangle mesh (scenes are concatenated)."""
    loaded = trimesh.load(path, force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"{path}: no triangles in it")
    mesh = loaded.copy()
    mesh.apply_scale(np.asarray(scale, dtype=float))
    return mesh


class MeshDrawing:
    """The robot file's meshes as scene nodes under ``prefix``.

    Args:
        scene: Where to draw.
        robot: A robot whose ``visual`` names meshes.
        prefix: Scene-tree name of the group.

    Attributes:
        frames: The frames that carry at least one drawn mesh.
    """

    def __init__(self, scene: viser.SceneApi, robot: Robot, *, prefix: str) -> None:
        self.robot = robot
        self.handles: list[Any] = []
        self._offsets: list[tuple[str, Array, Array]] = []
        visual = robot.visual
        if visual is None:
            self.frames: set[str] = set()
            return
        for i, m in enumerate(visual.meshes):
            path = visual.path(m.file)
            try:
                mesh = load_mesh(str(path), m.scale)
            except Exception as exc:  # trimesh raises ValueError, OSError, KeyError ...
                log.warning("mesh %s of frame %s not drawn: %s", path, m.frame, exc)
                continue
            h = scene.add_mesh_trimesh(f"{prefix}/mesh_{i}_{m.frame}", mesh)
            self.handles.append(h)
            self._offsets.append((m.frame, rpy_to_matrix(m.rpy_rad), np.asarray(m.xyz_m, float)))
        self.frames = {f for f, _, _ in self._offsets}

    def poses(self, q: ArrayLike) -> list[tuple[Array, Array]]:
        """``(position (3,), wxyz (4,))`` of every drawn mesh at configuration ``q``."""
        f = frame_motion(self.robot, np.asarray(q, dtype=float))
        out = []
        for frame, R_off, p_off in self._offsets:
            R, p = f[frame].R, f[frame].p
            wxyz = np.asarray(vtf.SO3.from_matrix(R @ R_off).wxyz, dtype=float)
            out.append((p + R @ p_off, wxyz))
        return out

    def update(self, q: ArrayLike) -> None:
        """Move every mesh to configuration ``q``."""
        for h, (pos, wxyz) in zip(self.handles, self.poses(q), strict=True):
            h.position, h.wxyz = pos, wxyz

    def set_visible(self, visible: bool) -> None:
        """Show or hide the meshes."""
        for h in self.handles:
            h.visible = visible
