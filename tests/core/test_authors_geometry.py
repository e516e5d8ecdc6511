"""The robot files against the authors' own URDF (github.com/yjvyas/forbal, forbal_description).

The joint chains below are copied from their forbal2.xacro / forbal5.xacro (origin xyz, rpy and
axis of every joint, at 784823d); an independent URDF-style forward chain built from them must
put every one of our frames where theirs is.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from forbal_core.frames import frame_motion
from forbal_core.kinematics import fk, ik, reachability
from forbal_core.planar_ik import authors_ik, plane_offset_error_m
from forbal_core.robot import load_robot, rpy_matrix

Joint = tuple[str, str, list[float], list[float], list[float] | None, str | None]
# (child, parent, xyz, rpy, axis or None for fixed, driving joint)
FORBAL2: list[Joint] = [
    ("link11", "base", [0.01616, -0.0431, 0.2275], [0, 0, 0], [0, 1, 0], "q11"),
    ("link12", "link11", [0.2, 0, 0], [0, 0, 0], [0, -1, 0], "q12"),
    ("link21", "base", [0.01616, 0.0431, 0.2275], [0, 0, 0], [0, -1, 0], "q21"),
    ("link22", "link21", [0.2, 0, 0], [0, 0, 0], [0, 1, 0], "q22"),
    ("ee", "link22", [0.2, -0.041, 0], [0, 0, 0], None, None),
]
FORBAL5: list[Joint] = [
    ("mount", "base", [0, 0, 0.046], [0, 0, 0], [0, 0, 1], "q0"),
    ("link11", "mount", [0, -0.0431, 0.2275], [0, 0, 0], [0, 1, 0], "q11"),
    ("link12", "link11", [0.2, 0, 0], [0, 0, 0], [0, -1, 0], "q12"),
    ("link21", "mount", [0, 0.0431, 0.2275], [0, 0, 0], [0, -1, 0], "q21"),
    ("link22", "link21", [0.2, 0, 0], [0, 0, 0], [0, 1, 0], "q22"),
    ("ee", "link22", [0.2, -0.041, 0], [0, 0, 0], None, None),
    ("ee_motor", "ee", [0.025, -0.019, 0], [1.5707963268, -1.57079633, 0], [0, 0, -1], "q3"),
    ("ee_imp", "ee_motor", [0.019, -0.024, -0.019], [0, -1.5707963268, 0], [0, 0, -1], "q4"),
    ("ee_mkr", "ee_imp", [0, 0, 0], [3.1415926536, 0, -1.5707963268], None, None),
]
#: Our frame for each of theirs (their ee_motor / ee_imp data frames are turned by rpy_rad).
OURS = {"ee_mkr": "implement", "ee_motor": "motor"}


def _axis_rotation(axis: list[float], angle: float) -> Any:
    k = np.asarray(axis, dtype=float)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def urdf_chain(chain: list[Joint], q: dict[str, float]) -> dict[str, tuple[Any, Any]]:
    """(R, p) of every URDF link in the world, from the joint list."""
    out: dict[str, tuple[Any, Any]] = {"base": (np.eye(3), np.zeros(3))}
    for child, parent, xyz, rpy, axis, name in chain:
        R0, p0 = out[parent]
        R = R0 @ rpy_matrix(rpy)
        if axis is not None and name is not None:
            R = R @ _axis_rotation(axis, q[name])
        out[child] = (R, p0 + R0 @ np.asarray(xyz, dtype=float))
    return out


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_every_frame_sits_where_the_authors_urdf_puts_it(name: str) -> None:
    robot = load_robot(name)
    chain = FORBAL5 if robot.is_spatial else FORBAL2
    rng = np.random.default_rng(11)
    for q in rng.uniform(-1.0, 1.0, (20, robot.n_joints)):
        qd = dict(zip(robot.joint_names, q, strict=True))
        qd["q12"] = qd["q22"] = qd["q11"] + qd["q21"]  # the rhombus (their resolve_passive_joints)
        theirs = urdf_chain(chain, qd)
        ours = frame_motion(robot, q)
        for link, (R, p) in theirs.items():
            frame = OURS.get(link, link)
            if frame not in ours:
                continue
            if link == "ee_motor":
                R = R @ rpy_matrix(robot.bodies["ee_motor"].rpy_rad).T
            np.testing.assert_allclose(ours[frame].p, p, atol=1e-9, err_msg=link)
            np.testing.assert_allclose(ours[frame].R, R, atol=1e-8, err_msg=link)
        if robot.is_spatial:
            np.testing.assert_allclose(fk(robot, q)[:3], theirs["ee_mkr"][1], atol=1e-9)


def test_forbal5_signs_are_the_built_arms() -> None:
    """forbal5.cpp after 784823d: q3 = q21 - q22 - pitch = -q11 - pitch, q4 = yaw - q0."""
    robot = load_robot("forbal5")
    pose = np.array([0.30, 0.05, 0.25, 0.4, 0.9])
    q = ik(robot, pose)
    assert q[3] == pytest.approx(-q[1] - pose[3])
    assert q[4] == pytest.approx(pose[4] - q[0])
    # Pitch tilts the joint-4 axis (z of the implement frame) towards -x of the mount plane.
    z = frame_motion(robot, q)["implement"].R[:, 2]
    radial = np.array([np.cos(q[0]), np.sin(q[0]), 0.0])
    assert z @ radial == pytest.approx(-np.sin(pose[3]))
    assert z[2] == pytest.approx(np.cos(pose[3]))


def test_plane_offsets_move_the_authors_planar_ik_by_2_1_mm_on_forbal5() -> None:
    robot = load_robot("forbal5")
    rng = np.random.default_rng(12)
    q = rng.uniform([-2, -0.5, 0.2, -0.5, -2], [2, 0.5, 1.2, 0.5, 2], (400, 5))
    poses = fk(robot, q)
    poses = poses[reachability(robot, poses).ok]
    assert len(poses) > 200
    err = plane_offset_error_m(robot, poses)
    # Joint 4 sits 2.1 mm beside the radial plane: their joints put it 2.1 mm across it.
    np.testing.assert_allclose(np.linalg.norm(err, axis=-1), 0.0021, atol=1e-9)
    radial = poses[:, :2] / np.linalg.norm(poses[:, :2], axis=-1, keepdims=True)
    np.testing.assert_allclose(np.sum(err[:, :2] * radial, axis=-1), 0.0, atol=2e-5)
    # The mount angle differs by atan2(2.1 mm, reach); the five-bar joints barely.
    dq = ik(robot, poses) - authors_ik(robot, poses)
    reach = np.linalg.norm(poses[:, :2], axis=-1)
    np.testing.assert_allclose(dq[:, 0], -np.arctan2(0.0021, np.sqrt(reach**2 - 0.0021**2)))


def test_forbal2_planar_ik_is_exact_in_its_plane() -> None:
    robot = load_robot("forbal2")
    q = np.random.default_rng(13).uniform([-0.3, 0.3], [0.6, 1.1], (300, 2))
    poses = fk(robot, q)
    poses = poses[reachability(robot, poses).ok]
    assert len(poses) > 200
    np.testing.assert_allclose(plane_offset_error_m(robot, poses), 0.0, atol=1e-15)
