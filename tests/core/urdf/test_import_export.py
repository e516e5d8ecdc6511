"""URDF both ways: export -> import gives the same model; a lab's URDF imports; bad ones are
refused naming the element, and nothing is written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forbal_core.cli import main
from forbal_core.errors import UrdfError
from forbal_core.frames import frame_motion
from forbal_core.robot import Robot, load_robot
from forbal_core.urdf.exporter import FRAME_LINK, export_urdf, write_urdf
from forbal_core.urdf.importer import import_urdf
from forbal_core.urdf.shape import find_five_bar, load_urdf_model
from forbal_core.urdf.source import read_urdf
from tests.core.urdf.fixtures import BODIES, MOUNT_Z, PB, PLANE_Y, five_bar_xml

ROS2_CONTROL = """<ros2_control name="arm" type="system"><hardware>
<plugin>dynamixel_hardware/DynamixelHardware</plugin>
<param name="usb_port">/dev/ttyUSB1</param><param name="baud_rate">115200</param></hardware>
<joint name="joint11"><param name="id">7</param><param name="Position_P_Gain">10000</param>
<param name="Position_D_Gain">12000</param><param name="Velocity_P_Gain">1920</param></joint>
<joint name="joint21"><param name="id">8</param><param name="Position_P_Gain">15000</param>
<param name="Position_D_Gain">16000</param></joint></ros2_control>"""


def assert_same_model(a: Robot, b: Robot) -> None:
    """Same masses, CoMs and inertia tensors (in their frames), limits, geometry, counter
    masses and servos."""
    assert a.variant == b.variant
    assert set(a.bodies) == set(b.bodies)
    for name, body in a.bodies.items():
        other = b.bodies[name]
        assert other.frame == body.frame, name
        assert other.mass_kg == pytest.approx(body.mass_kg, abs=1e-12), name
        np.testing.assert_allclose(other.com_in_frame_m, body.com_in_frame_m, atol=1e-12)
        np.testing.assert_allclose(
            other.inertia_in_frame_kg_m2, body.inertia_in_frame_kg_m2, atol=1e-15
        )
    assert a.joint_limits_rad == b.joint_limits_rad
    ga, gb = a.geometry.model_dump(), b.geometry.model_dump()
    for k, v in ga.items():
        np.testing.assert_allclose(gb[k], v, atol=1e-10, err_msg=k)
    for cfg in (None, "none"):
        ma, mb = a.counter_mass_set(cfg), b.counter_mass_set(cfg)
        assert ma == pytest.approx(mb, abs=1e-12)
    for link, pos in a.counter_masses.position_m.items():
        np.testing.assert_allclose(b.counter_masses.position_m[link], pos, atol=1e-12)
    m = a.counter_mass_set(None)["link21"]
    np.testing.assert_allclose(
        b.counter_masses.ring_inertia_kg_m2(m), a.counter_masses.ring_inertia_kg_m2(m), atol=1e-15
    )
    assert [s.model_dump() for s in a.servos] == [s.model_dump() for s in b.servos]


def _export_import(robot: Robot, tmp_path: Path, **kw: object) -> Robot:
    path = write_urdf(export_urdf(robot, **kw), tmp_path / f"{robot.name}.urdf")  # type: ignore[arg-type]
    return import_urdf(path).robot


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_round_trip_shipped_robots(name: str, tmp_path: Path) -> None:
    robot = load_robot(name)
    back = _export_import(robot, tmp_path, ros2_control=True)
    assert_same_model(robot, back)
    assert back.bus.baud == robot.bus.baud  # the port: /dev/ttyUSB0 when the file names none


def test_round_trip_of_an_imported_lab_urdf(tmp_path: Path) -> None:
    """Off-diagonal tensors, bodies written in rotated CAD frames (rpy), rings, a servo block:
    lab URDF -> robot -> URDF -> robot changes nothing."""
    f = tmp_path / "lab5.urdf"
    f.write_text(five_bar_xml("forbal5", rings={"link21": 0.5, "link22": 0.19}))
    first = import_urdf(f).robot
    assert first.bodies["ee_motor"].rpy_rad != [0.0, 0.0, 0.0]
    back = _export_import(first, tmp_path)
    assert_same_model(first, back)


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_exported_urdf_moves_like_the_console_model(name: str, tmp_path: Path) -> None:
    """yourdfpy's forward kinematics of the exported tree (passive joints at q11 + q21) puts every
    link where frames.frame_motion puts its frame, and lc1 meets lc2: the loop closes."""
    robot = load_robot(name)
    res = export_urdf(robot)
    path = write_urdf(res, tmp_path / "r.urdf")
    src = read_urdf(path)
    tree = find_five_bar(src, load_urdf_model(src))
    rng = np.random.default_rng(3)
    lim = robot.q_limits_rad
    for _ in range(5):
        q = lim[:, 0] + rng.uniform(0.2, 0.8, robot.n_joints) * (lim[:, 1] - lim[:, 0])
        qd = dict(zip(robot.joint_names, q, strict=True))
        cfg = {**qd, "q12": qd["q11"] + qd["q21"], "q22": qd["q11"] + qd["q21"]}
        f = frame_motion(robot, q)
        for frame, link in FRAME_LINK.items():
            if frame not in f:
                continue
            T = tree.link_pose(cfg, link)
            np.testing.assert_allclose(T[:3, :3], f[frame].R, atol=1e-9, err_msg=link)
            np.testing.assert_allclose(T[:3, 3], f[frame].p, atol=1e-9, err_msg=link)
        np.testing.assert_allclose(
            tree.link_pose(cfg, "lc1")[:3, 3], tree.link_pose(cfg, "lc2")[:3, 3], atol=1e-9
        )


def test_lab_forbal5_geometry_rings_and_ros2_control(tmp_path: Path) -> None:
    f = tmp_path / "lab5.urdf"
    f.write_text(
        five_bar_xml(
            "forbal5", rings={"link21": 0.5}, extra=ROS2_CONTROL.replace("joint11", "joint0")
        )
    )
    res = import_urdf(f)
    r = res.robot
    g = r.geometry
    assert g.mount_height_m == pytest.approx(MOUNT_Z)
    assert g.base_point_m == pytest.approx([0.0, MOUNT_Z + PB[1]])
    assert g.joint_y_m == pytest.approx([-PLANE_Y, PLANE_Y])
    assert g.ee_y_offset_m == pytest.approx(-0.041)
    assert g.tool_extension_m == pytest.approx(0.025)
    assert g.tool_y_offset_m == pytest.approx(-0.019)
    # joint 3 -> 4: 24 mm forward, 19 mm up, 19 mm in +y in the level motor frame.
    assert g.implement_offset_m == pytest.approx([0.024, 0.019, 0.019])
    assert r.joint_limits_rad["q3"] == [-2.0, 1.55]
    m, com, _ = BODIES["ee_motor"]
    assert r.bodies["ee_motor"].mass_kg == m
    assert r.bodies["ee_motor"].com_m == pytest.approx(list(com))  # CAD numbers kept, with rpy
    assert r.counter_masses.default == "urdf"
    assert r.counter_mass_set(None) == pytest.approx({"link11": 0, "link21": 0.5, "link22": 0})
    assert r.counter_masses.ring_radii_m == pytest.approx([0.0032, 0.02])
    assert r.counter_masses.ring_density_kg_m3 == pytest.approx(8050.0)
    assert r.servo("q0").id == 7 and r.servo("q0").position_p_gain == 10000
    assert r.servo("q21").id == 8 and r.servo("q21").position_d_gain == 16000
    assert r.bus.baud == 115200 and r.bus.port == "/dev/ttyUSB1"


def test_joint_turning_the_other_way_is_converted(tmp_path: Path) -> None:
    f = tmp_path / "flip.urdf"
    f.write_text(five_bar_xml("forbal2", joint21_axis="0 1 0"))
    res = import_urdf(f)
    assert res.robot.joint_limits_rad["q21"] == [-1.25, 1.5]
    assert any("q21 = -joint21" in n for n in res.notes)


@pytest.mark.parametrize(
    ("kwargs", "where", "match"),
    [
        ({"drop_inertial": ("link11",)}, "link[name=link11]/inertial", "has no <inertial>"),
        ({"link12_length": 0.21}, "link[name=lc1]", "the loop does not close"),
        ({"joint21_axis": "1 0 0"}, "joint[name=joint21]/axis", "does not turn"),
    ],
)
def test_bad_urdf_refused(
    tmp_path: Path, kwargs: dict[str, object], where: str, match: str
) -> None:
    f = tmp_path / "bad.urdf"
    f.write_text(five_bar_xml("forbal2", **kwargs))  # type: ignore[arg-type]
    with pytest.raises(UrdfError, match=match) as err:
        import_urdf(f)
    assert err.value.where == where


def test_unequal_links_refused_naming_the_link(tmp_path: Path) -> None:
    f = tmp_path / "long.urdf"
    text = five_bar_xml("forbal2").replace(
        '<origin xyz="0.2 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>',
        '<origin xyz="0.23 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/>',
    )
    f.write_text(text)
    with pytest.raises(UrdfError, match="not a Forbal five-bar") as err:
        import_urdf(f)
    assert err.value.where == "link[name=link22]"


def test_inertia_without_diagonal_refused(tmp_path: Path) -> None:
    f = tmp_path / "noiyy.urdf"
    f.write_text(five_bar_xml("forbal2").replace('iyy="0.0051"', "", 1))
    with pytest.raises(UrdfError, match=r"lacks \['iyy'\]") as err:
        import_urdf(f)
    assert err.value.where == "link[name=link11]/inertial/inertia"


def test_cli_import_export_and_nothing_written_on_bad_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    urdf = tmp_path / "f5.urdf"
    assert main(["robot", "export-urdf", "--robot", "forbal5", "-o", str(urdf)]) == 0
    out = tmp_path / "f5.toml"
    assert main(["robot", "import-urdf", str(urdf), "-o", str(out), "--name", "lab5"]) == 0
    loaded = load_robot(out)
    assert loaded.name == "lab5"
    assert_same_model(load_robot("forbal5"), loaded)
    # An existing file is kept unless --force.
    assert main(["robot", "import-urdf", str(urdf), "-o", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    bad = tmp_path / "bad.urdf"
    bad.write_text(five_bar_xml("forbal2", drop_inertial=("link22",)))
    target = tmp_path / "never.toml"
    assert main(["robot", "import-urdf", str(bad), "-o", str(target)]) == 2
    err = capsys.readouterr().err
    assert "link[name=link22]" in err and "inertial" in err
    assert not target.exists() and not list(tmp_path.glob("*.tmp"))
