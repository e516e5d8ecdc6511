"""The arm drawn with the meshes its robot file names (``[visual]``, e.g. the authors'
``forbal_description/meshes``), each moved with its frame from
:func:`forbal_core.frames.frame_motion`.

Meshes are read with trimesh (``.dae`` through pycollada, ``.stl``, ``.obj``, ``.ply``, ``.glb``)
and sent once with viser's ``add_mesh_trimesh``; afterwards only their poses change.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
import viser
import viser.transforms as vtf
from numpy.typing import ArrayLike, NDArray

from forbal_core.frames import frame_motion
from forbal_core.robot import Robot
from forbal_core.robot_visual import Mesh
from forbal_core.urdf.transforms import rpy_to_matrix

if TYPE_CHECKING:
    import trimesh

log = logging.getLogger(__name__)
Array = NDArray[np.float64]


#: Reads mesh ``index`` of ``robot.visual.meshes``: ``(bytes, file type such as "stl")``.
MeshSource = Callable[[int, Mesh], tuple[bytes, str]]


def disk_source(robot: Robot) -> MeshSource:
    """Mesh bytes from the robot file's mesh folder on this machine."""

    def read(index: int, mesh: Mesh) -> tuple[bytes, str]:
        assert robot.visual is not None
        path = robot.visual.path(mesh.file)
        return path.read_bytes(), path.suffix.lstrip(".").lower()

    return read


def load_mesh(data: bytes, file_type: str, scale: ArrayLike) -> trimesh.Trimesh:
    """One mesh file's bytes as a single scaled triangle mesh (scenes are concatenated).

    Raises:
        ValueError: Not a mesh trimesh can read, or no triangles in it.
    """
    import trimesh  # only a robot with meshes pays for it (seconds of import on a busy machine)

    loaded = trimesh.load(io.BytesIO(data), file_type=file_type, force="mesh")
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise ValueError(f"no triangles in this .{file_type}")
    mesh = loaded.copy()
    mesh.apply_scale(np.asarray(scale, dtype=float))
    return mesh


class MeshDrawing:
    """The robot file's meshes as scene nodes under ``prefix``.

    Args:
        scene: Where to draw.
        robot: A robot whose ``visual`` names meshes.
        prefix: Scene-tree name of the group.
        source: Where mesh bytes come from (default: the mesh folder on this machine; the
            console reads them from the backend, ``GET /api/robot/meshes/{i}``).

    Attributes:
        frames: The frames that carry at least one drawn mesh.
    """

    def __init__(
        self,
        scene: viser.SceneApi,
        robot: Robot,
        *,
        prefix: str,
        source: MeshSource | None = None,
    ) -> None:
        self.robot = robot
        self.handles: list[Any] = []
        self._offsets: list[tuple[str, Array, Array]] = []
        visual = robot.visual
        if visual is None:
            self.frames: set[str] = set()
            return
        read = source if source is not None else disk_source(robot)
        for i, m in enumerate(visual.meshes):
            try:
                mesh = load_mesh(*read(i, m), m.scale)
            except Exception as exc:  # OSError, BackendError, trimesh's ValueError/KeyError ...
                log.warning("mesh %s of frame %s not drawn: %s", m.file, m.frame, exc)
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
