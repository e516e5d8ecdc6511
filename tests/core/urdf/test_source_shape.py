"""Reading URDF and xacro files and finding the five-bar in them (yourdfpy, xacro)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from forbal_core.errors import ForbalError, UrdfError
from forbal_core.urdf.packages import PackageResolver
from forbal_core.urdf.shape import find_five_bar, load_urdf_model
from forbal_core.urdf.source import read_urdf
from tests.core.urdf.fixtures import PLANE_Y, L, five_bar_xml, write_package


def _tree(path: Path):  # type: ignore[no-untyped-def]
    src = read_urdf(path)
    return find_five_bar(src, load_urdf_model(src))


def test_plain_urdf_forbal2_joints_and_frames(tmp_path: Path) -> None:
    f = tmp_path / "arm.urdf"
    f.write_text(five_bar_xml("forbal2", rings={"link21": 0.3}))
    t = _tree(f)
    assert t.variant == "forbal2"
    assert t.joints == {"q11": "joint11", "q12": "joint12", "q21": "joint21", "q22": "joint22"}
    assert t.frame_links["ee"] == "ee" and t.frame_links["base"] == "base"
    assert t.attached["link21_cm"] == "link21" and t.attached["ee_mkr"] == "ee"
    assert t.closure_links == {"lc1": "lc1", "lc2": "lc2"}
    # yourdfpy's forward kinematics: with q12 = q22 = q11 + q21 the two branches meet at p_c.
    q11, q21 = 0.3, 0.5
    cfg = {"q11": q11, "q21": q21, "q12": q11 + q21, "q22": q11 + q21}
    lc1, lc2 = t.link_pose(cfg, "lc1"), t.link_pose(cfg, "lc2")
    np.testing.assert_allclose(lc1[:3, 3], lc2[:3, 3], atol=1e-12)
    # p_c = p_b + l u(a21) + l u(a11) with a11 = -q11, a21 = q21 (x-z plane).
    expect_x = 0.016 + L * (np.cos(q21) + np.cos(-q11))
    expect_z = 0.2275 + L * (np.sin(q21) + np.sin(-q11))
    np.testing.assert_allclose(lc1[[0, 2], 3], [expect_x, expect_z], atol=1e-12)
    assert lc1[1, 3] == pytest.approx(PLANE_Y - 0.041)


def test_forbal5_found_by_joint0(tmp_path: Path) -> None:
    f = tmp_path / "arm5.urdf"
    f.write_text(five_bar_xml("forbal5"))
    t = _tree(f)
    assert t.variant == "forbal5"
    assert t.frame_links["mount"] == "mount"
    assert t.frame_links["motor"] == "ee_motor" and t.frame_links["implement"] == "ee_imp"


def test_xacro_with_find_and_macro_expands(tmp_path: Path) -> None:
    """A lab's package layout: $(find pkg) resolved from package.xml next to the file, a macro
    with a block parameter, and an <xacro:arg>."""
    pkg = write_package(tmp_path)
    body = five_bar_xml("forbal2").split("\n", 2)[2].rsplit("</robot>", 1)[0]
    (pkg / "urdf" / "arm.xacro").write_text(
        '<?xml version="1.0"?><robot xmlns:xacro="http://www.ros.org/wiki/xacro">'
        f'<xacro:macro name="arm">{body}</xacro:macro></robot>'
    )
    top = pkg / "urdf" / "arm.urdf.xacro"
    top.write_text(
        '<?xml version="1.0"?><robot name="lab" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:arg name="ring" default="0.25"/>'
        '<xacro:include filename="$(find lab_description)/urdf/arm.xacro"/><xacro:arm/>'
        '<xacro:property name="m" value="$(arg ring)"/>'
        '<link name="link21_cm"><inertial><origin xyz="0 0 0"/><mass value="${m * 2}"/>'
        '<inertia ixx="1e-5" iyy="2e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<joint name="j_cm" type="fixed"><parent link="link21"/><child link="link21_cm"/>'
        '<origin xyz="-0.2 0 0"/></joint></robot>'
    )
    src = read_urdf(top, xacro_args={"ring": "0.2"})
    assert src.expanded
    t = find_five_bar(src, load_urdf_model(src))
    assert t.urdf.link_map["link21_cm"].inertial.mass == pytest.approx(0.4)
    assert t.attached["link21_cm"] == "link21"


def test_find_of_unknown_package_names_it(tmp_path: Path) -> None:
    top = tmp_path / "arm.urdf.xacro"
    top.write_text(
        '<?xml version="1.0"?><robot name="x" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:include filename="$(find no_such_pkg)/urdf/a.xacro"/></robot>'
    )
    with pytest.raises(UrdfError, match="no_such_pkg") as err:
        read_urdf(top)
    assert err.value.where == "$(find no_such_pkg)"


def test_package_path_option_and_package_uri(tmp_path: Path) -> None:
    pkg = write_package(tmp_path / "elsewhere", "meshes_pkg")
    r = PackageResolver([tmp_path / "elsewhere" / "src"], use_environment=False)
    assert r.find("meshes_pkg") == pkg.resolve()
    assert r.resolve_uri("package://meshes_pkg/meshes/a.stl", base_dir=tmp_path) == (
        pkg.resolve() / "meshes" / "a.stl"
    )
    assert r.resolve_uri("m/a.stl", base_dir=tmp_path) == tmp_path / "m" / "a.stl"
    assert r.resolve_uri("file:///x/a.stl", base_dir=tmp_path) == Path("/x/a.stl")


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("<robot name='x'><link name='a'></robot>", "not well-formed XML"),
        ("<model name='x'/>", "root element is <model>"),
    ],
)
def test_bad_xml_refused(tmp_path: Path, text: str, match: str) -> None:
    f = tmp_path / "bad.urdf"
    f.write_text(text)
    with pytest.raises(UrdfError, match=match):
        read_urdf(f)


def test_missing_file_and_xacro_error(tmp_path: Path) -> None:
    with pytest.raises(UrdfError, match="not found"):
        read_urdf(tmp_path / "nope.urdf")
    f = tmp_path / "m.xacro"
    f.write_text(
        '<robot name="x" xmlns:xacro="http://www.ros.org/wiki/xacro"><xacro:undefined_macro/>'
        "</robot>"
    )
    with pytest.raises(UrdfError, match="xacro failed") as err:
        read_urdf(f)
    assert isinstance(err.value, ForbalError)


@pytest.mark.parametrize(
    ("kwargs", "where", "match"),
    [
        ({"drop_joint": "joint12"}, "joint[name=joint12]", "no joint joint12"),
        (
            {
                "extra": '<link name="grip"/><joint name="finger" type="prismatic"><parent '
                'link="ee"/><child link="grip"/><axis xyz="1 0 0"/><limit lower="0" '
                'upper="0.01" effort="1" velocity="1"/></joint>'
            },
            "joint[name=finger]",
            "not a joint of a forbal2 five-bar",
        ),
    ],
)
def test_not_a_five_bar_refused_naming_the_element(
    tmp_path: Path, kwargs: dict[str, str], where: str, match: str
) -> None:
    f = tmp_path / "arm.urdf"
    f.write_text(five_bar_xml("forbal2", **kwargs))  # type: ignore[arg-type]
    with pytest.raises(UrdfError, match=match) as err:
        _tree(f)
    assert err.value.where == where


def test_link_with_two_parents_refused(tmp_path: Path) -> None:
    """Closing the loop in the URDF itself (link 12 also a child of link 22) is not a tree."""
    extra = '<joint name="close" type="fixed"><parent link="link22"/><child link="link12"/></joint>'
    f = tmp_path / "loop.urdf"
    f.write_text(five_bar_xml("forbal2", extra=extra))
    with pytest.raises(UrdfError, match="child of both") as err:
        _tree(f)
    assert err.value.where == "link[name=link12]"


def test_cli_xacro_args_and_package_path(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``forbal robot import-urdf X.xacro --arg ring:=0.3 --package-path DIR`` prints the file."""
    from forbal_core.cli import main

    pkg = write_package(tmp_path / "ws", "arm_pkg")
    (pkg / "urdf" / "arm.xacro").write_text(
        '<?xml version="1.0"?><robot xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:macro name="arm">'
        + five_bar_xml("forbal2").split("\n", 2)[2].rsplit("</robot>", 1)[0]
        + "</xacro:macro></robot>"
    )
    top = tmp_path / "elsewhere" / "lab.urdf.xacro"  # not inside the package: needs the path
    top.parent.mkdir()
    top.write_text(
        '<?xml version="1.0"?><robot name="lab" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:arg name="ring" default="0.25"/>'
        '<xacro:include filename="$(find arm_pkg)/urdf/arm.xacro"/><xacro:arm/>'
        '<link name="link21_cm"><inertial><origin xyz="0 0 0"/><mass value="$(arg ring)"/>'
        '<inertia ixx="1e-5" iyy="2e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial></link>'
        '<joint name="j_cm" type="fixed"><parent link="link21"/><child link="link21_cm"/>'
        '<origin xyz="-0.2 0 0"/></joint></robot>'
    )
    assert main(["robot", "import-urdf", str(top), "--arg", "ring:=0.3"]) == 2
    assert "arm_pkg" in capsys.readouterr().err
    args = ["robot", "import-urdf", str(top), "--arg", "ring:=0.3"]
    assert main([*args, "--package-path", str(tmp_path / "ws" / "src")]) == 0
    out = capsys.readouterr().out
    assert "[counter_masses.sets.urdf]" in out and "link21 = 0.3 # link[name=link21_cm]" in out
    assert main(["robot", "import-urdf", str(top), "--arg", "ring=0.3"]) == 2
    assert "NAME:=VALUE" in capsys.readouterr().err
