"""Robot models: the shipped files load, carry the paper's tables, and bad files are refused."""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from forbal_core.errors import RobotConfigError
from forbal_core.robot import load_robot, robot_from_dict


def _data(name: str) -> dict[str, Any]:
    text = resources.files("forbal_core").joinpath(f"robots/{name}.toml").read_text("utf-8")
    return tomllib.loads(text)


def test_forbal2_tables() -> None:
    r = load_robot("forbal2")
    assert r.joint_names == ("q11", "q21")
    assert r.pose_axes == ("x", "z")
    np.testing.assert_allclose(r.q_limits_rad, [[-1.25, 1.45], [-1.5, 1.28]])  # Table IV
    assert r.interior_limits_rad == (0.3, 2.9)
    assert r.velocity_limit_rad_s == 7.0
    assert r.geometry.link_length_m == 0.2
    # Table I total without counter masses: 1405.1 g, the authors' CAD masses rounded to 0.1 g
    # body by body (six bodies: within 0.3 g); Table III totals with counter masses.
    total = sum(b.mass_kg for b in r.bodies.values())
    assert total == pytest.approx(1.4051, abs=3e-4)
    for config, with_cm in (("theoretical", 1.8476), ("actual", 1.8218)):
        assert total + sum(r.counter_mass_set(config).values()) == pytest.approx(with_cm, abs=3e-4)
    assert r.servo("q11").id == 1 and r.servo("q21").id == 2
    # The authors' forbal2.ros2_control.xacro (Table V has 14000 / 16000 for this row).
    assert (r.servo("q21").position_p_gain, r.servo("q21").position_d_gain) == (15000, 18000)
    assert r.bus.baud == 115200


def test_forbal2_geometry_is_the_authors() -> None:
    """forbal2.yaml / forbal2.xacro: p_b, planes, p_c and the 25 mm tool extension."""
    g = load_robot("forbal2").geometry
    assert g.base_point_m == [0.01616, 0.2275]
    assert g.joint_y_m == [-0.0431, 0.0431]
    assert g.closed_loop_y_m == pytest.approx(0.0021, abs=1e-12)
    assert g.tool_extension_m == 0.025 and g.tool_y_m == pytest.approx(0.0021, abs=1e-12)


def test_forbal5_geometry_is_the_authors() -> None:
    """forbal5.xacro: p_b 0.046 + 0.2275 m up, joint 3 at y -16.9 mm, joint 4 back at +2.1 mm."""
    g = load_robot("forbal5").geometry
    assert g.base_point_m == [0.0, 0.2735] and g.mount_height_m == 0.046
    assert g.tool_y_m == pytest.approx(-0.0169, abs=1e-12)
    assert g.implement_y_m == pytest.approx(0.0021, abs=1e-12)


def test_forbal5_tables() -> None:
    r = load_robot("forbal5")
    assert r.joint_names == ("q0", "q11", "q21", "q3", "q4")
    assert [r.servo(j).id for j in r.joint_names] == [0, 1, 2, 3, 4]
    assert (r.servo("q21").position_p_gain, r.servo("q21").position_d_gain) == (14000, 16000)
    assert r.bus.baud == 115200
    assert r.motors[r.servo("q0").model].model_number == 1020
    assert r.motors[r.servo("q3").model].model_number == 1090
    total = sum(b.mass_kg for b in r.bodies.values())
    for config, with_cm in (("theoretical", 2.4215), ("actual", 2.4407)):
        assert total + sum(r.counter_mass_set(config).values()) == pytest.approx(with_cm, abs=2e-4)


def test_counter_mass_configurations() -> None:
    r = load_robot("forbal2")
    assert r.counter_mass_set("none") == {"link11": 0.0, "link21": 0.0, "link22": 0.0}
    assert r.counter_mass_set({"link21": 0.1}) == {"link11": 0.0, "link21": 0.1, "link22": 0.0}
    with pytest.raises(RobotConfigError, match="unknown counter-mass configuration"):
        r.counter_mass_set("heavy")
    with pytest.raises(RobotConfigError, match="link12"):
        r.counter_mass_set({"link12": 0.1})
    with pytest.raises(RobotConfigError, match=r"must be in \[0, 20\]"):
        r.counter_mass_set({"link11": -0.1})
    custom = r.with_counter_masses("mine", {"link11": 0.05, "link21": 0.3, "link22": 0.1})
    assert custom.counter_mass_set() == {"link11": 0.05, "link21": 0.3, "link22": 0.1}
    assert r.counter_mass_set() == r.counter_mass_set("theoretical")  # original unchanged


def test_user_copy_changes_payload(tmp_path: Path) -> None:
    text = resources.files("forbal_core").joinpath("robots/forbal2.toml").read_text("utf-8")
    text = text.replace("mass_kg = 0.04366081", "mass_kg = 0.1000")
    path = tmp_path / "heavy.toml"
    path.write_text(text)
    assert load_robot(path).bodies["ee"].mass_kg == 0.1


def _broken(mutate: Any) -> dict[str, Any]:
    data = _data("forbal2")
    mutate(data)
    return data


@pytest.mark.parametrize(
    ("mutate", "key", "rule"),
    [
        (lambda d: d["geometry"].pop("link_length_m"), "geometry.link_length_m", "required"),
        (lambda d: d["geometry"].update(link_length_m=-0.2), "geometry.link_length_m", "greater"),
        (lambda d: d["joint_limits_rad"].pop("q21"), "joint_limits_rad.q21", "missing"),
        (lambda d: d["joint_limits_rad"].update(q11=[1.0, -1.0]), "q11", "min must be < max"),
        (lambda d: d["joint_limits_rad"].update(q7=[0, 1]), "q7", "unknown joint"),
        (lambda d: d["bodies"]["link11"].update(frame="link99"), "bodies.link11.frame", "unknown"),
        (lambda d: d["bodies"]["ee"].update(mass_kg=-1), "bodies.ee.mass_kg", "greater"),
        (lambda d: d["bodies"]["ee"].update(com_m=[0, 0]), "bodies.ee.com_m", "at least 3"),
        (lambda d: d["servos"][1].update(id=1), "servos", "ID 1 is used twice"),
        (lambda d: d["servos"].pop(), "servos", "missing servo"),
        (lambda d: d["servos"][0].update(model="XL320"), "servos.q11.model", "not in motors"),
        (lambda d: d.update(variant="forbal9"), "variant", "forbal2"),
        (lambda d: d.update(colour="red"), "colour", "Extra inputs"),
        (
            lambda d: d["counter_masses"]["sets"]["actual"].update(link12=0.1),
            "counter_masses.sets.actual.link12",
            "no position_m",
        ),
    ],
)
def test_bad_robot_file_names_key_and_rule(mutate: Any, key: str, rule: str) -> None:
    with pytest.raises(RobotConfigError) as info:
        robot_from_dict(_broken(mutate), origin="bad.toml")
    message = str(info.value)
    assert key in message and rule in message, message


def test_bad_files_on_disk(tmp_path: Path) -> None:
    with pytest.raises(RobotConfigError, match="not found"):
        load_robot(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(RobotConfigError, match="not valid TOML"):
        load_robot(bad)


@pytest.mark.parametrize(
    ("inertia", "rule"),
    [
        ({"ixx": 1e-4, "iyy": 1e-4, "izz": 1e-4, "ixy": 2e-4}, "positive semi-definite"),
        ({"ixx": 1e-4, "iyy": 1e-4, "izz": 5e-4}, "triangle inequality"),
        ([1e-4, 1e-4], "3 diagonal moments"),
    ],
)
def test_unphysical_inertia_refused(inertia: Any, rule: str) -> None:
    data = _data("forbal2")
    data["bodies"]["link11"]["inertia_kg_m2"] = inertia
    with pytest.raises(RobotConfigError, match=rule) as info:
        robot_from_dict(data)
    assert "bodies.link11.inertia_kg_m2" in str(info.value)


def test_body_rpy_turns_com_and_tensor_into_its_frame() -> None:
    data = _data("forbal2")
    data["bodies"]["ee"]["com_m"] = [0.01, 0.02, 0.03]
    data["bodies"]["ee"]["inertia_kg_m2"] = {"ixx": 1e-5, "iyy": 2e-5, "izz": 2.5e-5, "ixy": 1e-6}
    data["bodies"]["ee"]["rpy_rad"] = [0.0, 0.0, np.pi / 2]  # data x = our y, data y = -our x
    body = robot_from_dict(data).bodies["ee"]
    np.testing.assert_allclose(body.com_in_frame_m, [-0.02, 0.01, 0.03], atol=1e-15)
    np.testing.assert_allclose(
        body.inertia_in_frame_kg_m2,
        [[2e-5, -1e-6, 0], [-1e-6, 1e-5, 0], [0, 0, 2.5e-5]],
        atol=1e-15,
    )


def test_ring_geometry_gives_a_hollow_cylinder_inertia() -> None:
    """Ring stack (r 3.2 / 20 mm, steel): axial m (ri^2 + ro^2) / 2, thickness from the mass."""
    data = _data("forbal2")
    data["counter_masses"]["ring_radii_m"] = [0.0032, 0.02]
    cm = robot_from_dict(data).counter_masses
    m = 0.3256004
    t = m / (8050.0 * np.pi * (0.02**2 - 0.0032**2))
    inertia = cm.ring_inertia_kg_m2(m)
    assert inertia[1, 1] == pytest.approx(m * (0.02**2 + 0.0032**2) / 2)
    assert (
        inertia[0, 0]
        == inertia[2, 2]
        == pytest.approx(m * (3 * (0.02**2 + 0.0032**2) + t * t) / 12)
    )


def test_forbal2_has_no_implement_or_mount() -> None:
    data = _data("forbal2")
    data["geometry"]["implement_offset_m"] = [0.03, 0.01, 0.0]
    with pytest.raises(RobotConfigError, match="no implement"):
        robot_from_dict(data)
    data = _data("forbal2")
    data["geometry"]["mount_height_m"] = 0.05
    with pytest.raises(RobotConfigError, match="no mount"):
        robot_from_dict(data)


def test_authors_cad_tensors_load_in_their_data_frames() -> None:
    """forbal5.xacro: link11's ixy as written; the EE motor's values in their ee_motor frame."""
    r = load_robot("forbal5")
    assert r.bodies["link11"].inertia_kg_m2.tensor[0, 1] == -0.00020385
    motor = r.bodies["ee_motor"]
    # Their ee_motor frame: x = our z, y = -our x, z = -our y.
    np.testing.assert_allclose(
        motor.com_in_frame_m, [0.01200346, 0.01739333, 0.00137859], atol=1e-9
    )
    inertia = motor.inertia_in_frame_kg_m2
    np.testing.assert_allclose(np.diag(inertia), [1.572e-5, 2.704e-5, 2.692e-5], atol=1e-12)
