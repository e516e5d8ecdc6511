"""The console draws the arm with the meshes its robot file names (scene level, real viser)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import trimesh
import viser

from forbal_core.frames import frame_motion
from forbal_core.robot import Robot, load_robot, robot_from_dict
from frontend.scene import ArmDrawing
from tests.frontend.conftest import free_port


@pytest.fixture
def server() -> Iterator[viser.ViserServer]:
    s = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        yield s
    finally:
        s.stop()


def _robot_with_meshes(tmp_path: Path) -> Robot:
    # .dae like the authors' meshes (read through pycollada)
    trimesh.creation.box(extents=(0.4, 0.02, 0.01)).export(tmp_path / "bar.dae")
    trimesh.creation.icosphere(radius=0.01).export(tmp_path / "tool.obj")
    data = load_robot("forbal5").model_dump(mode="json", exclude_none=True)
    data["visual"] = {
        "mesh_dir": str(tmp_path),
        "meshes": [
            {"frame": "link11", "file": "bar.dae", "xyz_m": [0.0, 0.0, 0.0]},
            {"frame": "implement", "file": "tool.obj", "xyz_m": [0.0, 0.0, 0.01]},
        ],
    }
    return robot_from_dict(data)


def test_meshes_drawn_and_moved_with_their_frames(
    server: viser.ViserServer, tmp_path: Path
) -> None:
    robot = _robot_with_meshes(tmp_path)
    arm = ArmDrawing(server.scene, robot, prefix="/arm")
    assert arm.meshes is not None and len(arm.meshes.handles) == 2
    assert arm.meshes.frames == {"link11", "implement"}
    assert not arm._links["link11"].visible  # the bar the mesh replaces
    q = np.array([0.4, -0.3, 0.5, 0.2, 0.7])
    arm.update(q, force=True)
    f = frame_motion(robot, q)
    bar, tool = arm.meshes.handles
    np.testing.assert_allclose(bar.position, f["link11"].p, atol=1e-6)
    expected_tool = f["implement"].p + f["implement"].R @ np.array([0.0, 0.0, 0.01])
    np.testing.assert_allclose(tool.position, expected_tool, atol=1e-6)
    # The mesh's orientation is its frame's.
    R = np.asarray(viser.transforms.SO3(np.asarray(bar.wxyz)).as_matrix())
    np.testing.assert_allclose(R, f["link11"].R, atol=1e-6)


def test_primitives_without_meshes_and_for_ghosts(
    server: viser.ViserServer, tmp_path: Path
) -> None:
    assert ArmDrawing(server.scene, load_robot("forbal5"), prefix="/plain").meshes is None
    ghost = ArmDrawing(
        server.scene, _robot_with_meshes(tmp_path), prefix="/ghost", opacity=0.35, tint=(1, 2, 3)
    )
    assert ghost.meshes is None


def test_unreadable_mesh_is_skipped(server: viser.ViserServer, tmp_path: Path) -> None:
    robot = _robot_with_meshes(tmp_path)
    (tmp_path / "bar.dae").write_text("not a mesh")
    arm = ArmDrawing(server.scene, robot, prefix="/arm2")
    assert arm.meshes is not None and arm.meshes.frames == {"implement"}
