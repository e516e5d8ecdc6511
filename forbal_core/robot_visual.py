"""What a robot looks like: the mesh folder a robot file may name (the authors'
``forbal_description/meshes``) and which mesh is drawn on which frame.

``[visual]`` in a robot file::

    [visual]
    mesh_dir = "/home/lab/ws/src/forbal/forbal_description/meshes"   # or relative to the file
    [[visual.meshes]]
    frame = "link11"          # a frame of robot.FRAMES
    file = "link_11.dae"      # in mesh_dir (.dae, .stl, .obj, .ply, .glb: what trimesh reads)
    xyz_m = [0.0, 0.0, 0.0]   # the mesh's origin in the frame, m
    rpy_rad = [0.0, 0.0, 0.0] # its orientation (URDF roll-pitch-yaw), rad
    scale = [1.0, 1.0, 1.0]

Without it the console draws the arm from primitives.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class Mesh(BaseModel):
    """One mesh drawn rigidly with a frame."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    frame: str
    file: str = Field(min_length=1)
    xyz_m: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_rad: Vec3 = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    scale: Vec3 = Field(default_factory=lambda: [1.0, 1.0, 1.0])


class Visual(BaseModel):
    """The robot's meshes.

    Attributes:
        mesh_dir: The mesh folder: absolute, relative to the robot file (made absolute when the
            file is loaded), or a ``package://pkg/dir`` URI (kept for export; drawing needs a
            folder on disk).
        meshes: Meshes by frame.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mesh_dir: str
    meshes: list[Mesh] = Field(default_factory=list)

    def path(self, file: str) -> Path:
        """The mesh ``file`` on disk."""
        return Path(self.mesh_dir) / file

    def uri(self, file: str, *, style: Literal["path", "file", "package"] | str = "path") -> str:
        """``file`` as a URDF mesh filename: an absolute path, a ``file://`` URI, or, when
        ``mesh_dir`` is a ``package://`` URI and ``style`` is ``package``, that URI."""
        if self.mesh_dir.startswith("package://"):
            return f"{self.mesh_dir.rstrip('/')}/{file}"
        p = self.path(file).resolve()
        return p.as_uri() if style == "file" else str(p)

    def resolved(self, base_dir: Path) -> Visual:
        """This with a relative ``mesh_dir`` made absolute against ``base_dir``."""
        if self.mesh_dir.startswith("package://") or Path(self.mesh_dir).is_absolute():
            return self
        return self.model_copy(update={"mesh_dir": str((base_dir / self.mesh_dir).resolve())})
