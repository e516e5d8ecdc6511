"""Meshes through URDF: a lab URDF's <visual><mesh> becomes the robot file's [visual] section,
and the export names the same files again."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from forbal_core.robot import load_robot
from forbal_core.robot_toml import robot_toml
from forbal_core.urdf.exporter import export_urdf, write_urdf
from forbal_core.urdf.importer import import_urdf
from tests.core.urdf.fixtures import five_bar_xml, write_package


def test_package_mesh_imported_written_and_exported(tmp_path: Path) -> None:
    pkg = write_package(tmp_path, "lab_description")
    trimesh.creation.box(extents=(0.03, 0.02, 0.01)).export(pkg / "meshes" / "ee.stl")
    urdf = pkg / "urdf" / "arm.urdf"
    urdf.write_text(five_bar_xml("forbal2", ee_mesh="package://lab_description/meshes/ee.stl"))
    res = import_urdf(urdf)
    vis = res.robot.visual
    assert vis is not None
    assert Path(vis.mesh_dir) == (pkg / "meshes").resolve()
    assert [(m.frame, m.file) for m in vis.meshes] == [("ee", "ee.stl")]
    # The robot file keeps it; loading resolves the folder.
    out = tmp_path / "lab.toml"
    out.write_text(robot_toml(res.data, header=res.header, comments=res.comments))
    loaded = load_robot(out)
    assert loaded.visual is not None and loaded.visual.mesh_dir == vis.mesh_dir
    assert [(m.frame, m.file) for m in loaded.visual.meshes] == [("ee", "ee.stl")]
    np.testing.assert_allclose(loaded.visual.meshes[0].rpy_rad, vis.meshes[0].rpy_rad, atol=1e-12)
    # Export names the mesh by its absolute path (or file://); re-import finds it again.
    exported = export_urdf(loaded, mesh_uri="file")
    assert (pkg / "meshes" / "ee.stl").resolve().as_uri() in exported.xml
    # For RViz: the mesh inside its ROS package is named package://pkg/... again.
    as_ros = export_urdf(loaded, mesh_uri="package").xml
    assert 'filename="package://lab_description/meshes/ee.stl"' in as_ros
    back = import_urdf(write_urdf(export_urdf(loaded), tmp_path / "again.urdf")).robot
    assert back.visual is not None and back.visual.meshes[0].frame == "ee"
    np.testing.assert_allclose(back.visual.meshes[0].xyz_m, [0, 0, 0], atol=1e-12)


def test_missing_mesh_is_a_note_not_an_error(tmp_path: Path) -> None:
    urdf = tmp_path / "arm.urdf"
    urdf.write_text(five_bar_xml("forbal2", ee_mesh="meshes/nowhere.stl"))
    res = import_urdf(urdf)
    assert res.robot.visual is None
    assert any("nowhere.stl" in n and "not drawn" in n for n in res.notes)


def test_relative_mesh_dir_is_relative_to_the_robot_file(tmp_path: Path) -> None:
    (tmp_path / "cad").mkdir()
    data = load_robot("forbal2").model_dump(mode="json", exclude_none=True)
    data["visual"] = {"mesh_dir": "cad", "meshes": [{"frame": "link11", "file": "l11.stl"}]}
    f = tmp_path / "r.toml"
    f.write_text(robot_toml(data))
    r = load_robot(f)
    assert r.visual is not None and Path(r.visual.mesh_dir) == (tmp_path / "cad").resolve()
    data["visual"]["meshes"][0]["frame"] = "elbow"
    f.write_text(robot_toml(data))
    with pytest.raises(Exception, match=r"visual.meshes\[0\].frame = 'elbow'"):
        load_robot(f)
