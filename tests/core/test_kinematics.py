"""Kinematics: closed-form IK against the frames model, round trips, Jacobian, reasons."""

from __future__ import annotations

import numpy as np
import pytest

from forbal_core.errors import KinematicsError
from forbal_core.frames import frame_motion, plane_rotation, rot_z
from forbal_core.kinematics import (
    Reason,
    check_joints,
    fk,
    ik,
    jacobian,
    joint_positions,
    passive_joints,
    reachability,
    wrap_angle,
)
from forbal_core.robot import Robot, load_robot

NAMES = ["forbal2", "forbal5"]


def random_q_in_limits(robot: Robot, n: int, seed: int) -> np.ndarray:
    """Uniform joints inside the actuated box and the interior-angle limits."""
    rng = np.random.default_rng(seed)
    lim = robot.q_limits_rad
    q = rng.uniform(lim[:, 0], lim[:, 1], (4 * n, robot.n_joints))
    i11 = robot.joint_names.index("q11")
    s = q[:, i11] + q[:, i11 + 1]
    lo, hi = robot.interior_limits_rad
    q = q[(s > lo) & (s < hi)][:n]
    assert q.shape[0] == n
    return q


def random_poses(robot: Robot, n: int, seed: int) -> np.ndarray:
    """Poses drawn in a box around the workspace (many reachable, many not)."""
    rng = np.random.default_rng(seed)
    if robot.is_spatial:
        lo = [-0.55, -0.55, -0.2, -np.pi, -np.pi]
        hi = [0.55, 0.55, 0.75, np.pi, np.pi]
    else:
        lo, hi = [-0.1, -0.2], [0.5, 0.75]
    return rng.uniform(lo, hi, (n, len(lo)))


def with_limits(robot: Robot, **limits: list[float]) -> Robot:
    return robot.model_copy(update={"joint_limits_rad": {**robot.joint_limits_rad, **limits}})


def with_offset(robot: Robot, offset: list[float]) -> Robot:
    geometry = robot.geometry.model_copy(update={"implement_offset_m": offset})
    return robot.model_copy(update={"geometry": geometry})


# ---------------------------------------------------------------------------- forward model
@pytest.mark.parametrize("name", NAMES)
def test_fk_agrees_with_frames(name: str) -> None:
    robot = load_robot(name)
    q = np.random.default_rng(1).uniform(-2.0, 2.0, (300, robot.n_joints))
    pose = fk(robot, q)
    f = frame_motion(robot, q)
    if not robot.is_spatial:
        p_e = f["ee"].p + robot.geometry.tool_extension_m * f["ee"].R[..., :, 0]
        np.testing.assert_allclose(pose, p_e[:, [0, 2]], atol=1e-14)
        # The tool sits in the plane of p_c: y = +2.1 mm on the authors' arm (forbal2.xacro).
        np.testing.assert_allclose(p_e[:, 1], 0.0021, atol=1e-15)
        return
    np.testing.assert_allclose(pose[:, :3], f["implement"].p, atol=1e-14)
    # Motor frame: x axis pitched by `pitch` in the mount-frame x-z plane.
    R_B = rot_z(-q[:, 0]) @ f["motor"].R
    np.testing.assert_allclose(np.arctan2(R_B[:, 2, 0], R_B[:, 0, 0]), pose[:, 3], atol=1e-12)
    # Implement orientation is Rz(q0) P(pitch) Rz(yaw - q0): yaw = q0 + q4 (authors' arm).
    R = rot_z(q[:, 0]) @ plane_rotation(pose[:, 3]) @ rot_z(pose[:, 4] - q[:, 0])
    np.testing.assert_allclose(R, f["implement"].R, atol=1e-12)
    assert np.all(np.abs(pose[:, 3:]) <= np.pi)


@pytest.mark.parametrize("name", NAMES)
def test_joint_positions_draw_the_linkage(name: str) -> None:
    robot = load_robot(name)
    q = random_q_in_limits(robot, 100, 2)
    jp = joint_positions(robot, q)
    tool = jp["joint4"] if robot.is_spatial else jp["p_e"][:, [0, 2]]
    np.testing.assert_allclose(tool, fk(robot, q)[:, : tool.shape[1]], atol=1e-14)
    if robot.is_spatial:  # the rest in the mount frame
        jp = {k: np.einsum("nji,nj->ni", rot_z(q[:, 0]), v) for k, v in jp.items()}
    g = robot.geometry
    l = g.link_length_m
    for a, b in (("p_b", "j12"), ("p_b21", "j22"), ("j12", "p_c12"), ("j22", "p_c22")):
        np.testing.assert_allclose(np.linalg.norm(jp[b] - jp[a], axis=-1), l, atol=1e-14)
        np.testing.assert_allclose(jp[b][:, 1], jp[a][:, 1], atol=1e-15)  # in one plane
    # The closing shaft: the authors' lc1 (0.2, +0.0452, 0) in link12 and lc2 / joint_ee
    # (0.2, -0.041, 0) in link22 (forbal5.xacro) are one point, p_c.
    np.testing.assert_allclose(jp["p_c12"] + [0.0, 0.0452, 0.0], jp["p_c"], atol=1e-14)
    np.testing.assert_allclose(jp["p_c22"] + [0.0, -0.041, 0.0], jp["p_c"], atol=1e-14)
    d = jp["p_e"] - jp["p_c"]
    np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 2]), g.tool_extension_m, atol=1e-14)
    np.testing.assert_allclose(d[:, 1], g.tool_y_offset_m, atol=1e-15)
    # Parallelogram: p_b -> j12 is parallel to j22 -> p_c (links 11 and 22).
    np.testing.assert_allclose(jp["j12"] - jp["p_b"], jp["p_c22"] - jp["j22"], atol=1e-14)


def test_passive_joints_are_the_interior_angle() -> None:
    robot = load_robot("forbal2")
    q = random_q_in_limits(robot, 50, 3)
    jp = joint_positions(robot, q)
    u11 = jp["j12"] - jp["p_b"]
    u21 = jp["j22"] - jp["p_b"]
    # Interior angle at p_b between link 21 and link 11 (the rhombus angle q12 = q22).
    ang = np.arccos(np.sum(u11 * u21, axis=-1) / robot.geometry.link_length_m**2)
    qp = passive_joints(robot, q)
    np.testing.assert_allclose(qp[:, 0], ang, atol=1e-7)
    np.testing.assert_allclose(qp[:, 1], ang, atol=1e-7)


# ---------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("name", NAMES)
def test_fk_of_ik_is_identity_on_random_reachable_poses(name: str) -> None:
    robot = load_robot(name)
    poses = random_poses(robot, 40_000, 4)
    res = reachability(robot, poses)
    ok = res.ok
    assert ok.sum() > 3000
    np.testing.assert_allclose(fk(robot, res.q[ok]), poses[ok], atol=1e-11)
    assert np.isnan(res.q[res.reason == Reason.OUT_OF_REACH]).all()
    # Every pose reported reachable is inside all limits.
    assert check_joints(robot, res.q[ok]).ok.all()


@pytest.mark.parametrize("name", NAMES)
def test_ik_of_fk_recovers_joints_inside_limits(name: str) -> None:
    robot = load_robot(name)
    q = random_q_in_limits(robot, 5000, 5)
    q_back = ik(robot, fk(robot, q))
    np.testing.assert_allclose(q_back, q, atol=1e-9)


def test_ik_has_the_branch_with_positive_interior_angle() -> None:
    robot = with_limits(load_robot("forbal2"), q11=[-3, 3], q21=[-3, 3], q12=[-3, 3], q22=[-3, 3])
    rng = np.random.default_rng(6)
    q = rng.uniform(-1.0, 1.0, (500, 2))
    q = q[np.abs(q.sum(axis=1)) > 0.05]
    q_back = reachability(robot, fk(robot, q)).q
    np.testing.assert_allclose(fk(robot, q_back), fk(robot, q), atol=1e-12)
    assert (q_back.sum(axis=1) > 0).all()
    pos = q.sum(axis=1) > 0
    np.testing.assert_allclose(q_back[pos], q[pos], atol=1e-9)
    assert not np.allclose(q_back[~pos], q[~pos], atol=1e-3)


@pytest.mark.parametrize("name", NAMES)
def test_batch_equals_loop_and_leading_axes(name: str) -> None:
    robot = load_robot(name)
    poses = random_poses(robot, 60, 7).reshape(3, 4, 5, -1)
    res = reachability(robot, poses)
    assert res.q.shape == (3, 4, 5, robot.n_joints)
    assert res.ok.shape == res.reason.shape == res.joint.shape == (3, 4, 5)
    for idx in np.ndindex(3, 4, 5):
        one = reachability(robot, poses[idx])
        assert one.ok.shape == ()
        assert int(one.reason) == int(res.reason[idx])
        assert int(one.joint) == int(res.joint[idx])
        np.testing.assert_array_equal(one.q, res.q[idx])
    q = random_q_in_limits(robot, 24, 8).reshape(2, 3, 4, -1)
    np.testing.assert_array_equal(fk(robot, q)[1, 2], fk(robot, q[1, 2]))
    np.testing.assert_array_equal(jacobian(robot, q)[0, 1, 3], jacobian(robot, q[0, 1, 3]))


def test_single_pose_and_wrong_shape() -> None:
    robot = load_robot("forbal2")
    q = ik(robot, [0.3, 0.25])
    assert q.shape == (2,)
    np.testing.assert_allclose(fk(robot, q), [0.3, 0.25], atol=1e-14)
    with pytest.raises(KinematicsError, match=r"shape \(\.\.\., 2\)"):
        ik(robot, np.zeros((3, 5)))
    with pytest.raises(KinematicsError, match="q11, q21"):
        fk(robot, np.zeros(3))


# ---------------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("name", NAMES)
def test_jacobian_matches_finite_differences(name: str) -> None:
    robot = load_robot(name)
    q = random_q_in_limits(robot, 200, 9)
    J = jacobian(robot, q)
    h = 1e-6
    for k in range(robot.n_joints):
        dq = np.zeros(robot.n_joints)
        dq[k] = h
        d = fk(robot, q + dq) - fk(robot, q - dq)
        if robot.is_spatial:
            d[:, 3:] = wrap_angle(d[:, 3:])
        np.testing.assert_allclose(J[..., k], d / (2 * h), atol=1e-8)
    # Full rank inside the limits (no singularity there: interior angle in [0.3, 2.9]).
    assert (np.abs(np.linalg.det(J)) > 1e-4).all()


def test_forbal2_jacobian_determinant() -> None:
    robot = load_robot("forbal2")
    q = random_q_in_limits(robot, 100, 10)
    l = robot.geometry.link_length_m
    L = l + robot.geometry.tool_extension_m
    np.testing.assert_allclose(
        np.linalg.det(jacobian(robot, q)), -l * L * np.sin(q.sum(axis=1)), atol=1e-15
    )


# ---------------------------------------------------------------------------- reasons
def test_forbal2_reasons_for_crafted_poses() -> None:
    robot = load_robot("forbal2")
    l = robot.geometry.link_length_m
    L = l + robot.geometry.tool_extension_m
    pb = np.array(robot.geometry.base_point_m)
    d = np.array([np.cos(-0.3), np.sin(-0.3)])
    poses = np.array(
        [
            pb + 1.001 * (l + L) * d,  # too far
            pb + 0.99 * (L - l) * d,  # too close
            pb,  # at p_b itself
            [np.nan, 0.2],
            [0.3, np.inf],
            fk(robot, [0.5, 0.5]),  # fine
        ]
    )
    res = reachability(robot, poses)
    assert res.reason.tolist() == [1, 1, 1, 4, 4, 0]
    assert res.ok.tolist() == [False] * 5 + [True]
    assert res.joint.tolist() == [-1] * 6
    assert np.isnan(res.q[:5]).all()
    # l = 0.2 m, L = l + 25 mm (forbal2.yaml ee_length).
    assert "out of reach: |p_e - p_b| = 0.425425 m outside [0.025, 0.425] m" in res.describe(0)
    assert "not finite" in res.describe(3)


@pytest.mark.parametrize(
    ("q", "joint", "limit"),
    [
        ([1.50, 0.5], "q11", "[-1.25, 1.45]"),
        ([-1.30, 1.7], "q11", "[-1.25, 1.45]"),  # q21 also out: q11 is reported first
        ([0.6, 1.33], "q21", "[-1.5, 1.28]"),
        ([0.1, 0.1], "q22", "[0.3, 2.9]"),
    ],
)
def test_forbal2_each_joint_limit(q: list[float], joint: str, limit: str) -> None:
    robot = load_robot("forbal2")
    res = reachability(robot, fk(robot, q))
    assert int(res.reason) == Reason.JOINT_LIMIT
    assert res.names[int(res.joint)] == joint
    np.testing.assert_allclose(res.q, q, atol=1e-12)  # the computed joints are kept
    text = res.describe(0)
    assert f"joint limit {joint} = " in text and limit in text
    # check_joints agrees on the same configuration.
    cj = check_joints(robot, q)
    assert int(cj.reason) == Reason.JOINT_LIMIT and cj.names[int(cj.joint)] == joint


def test_lower_q21_limit() -> None:
    # q21 < -1.5 with q11 <= 1.45 makes q11 + q21 < 0, the other IK branch: from a pose, the
    # branch's joints are reported; as a configuration, q21 itself.
    robot = load_robot("forbal2")
    cj = check_joints(robot, [1.4, -1.55])
    assert cj.names[int(cj.joint)] == "q21"
    assert "q21 = -1.55 rad outside [-1.5, 1.28]" in cj.describe(0)
    res = reachability(robot, fk(robot, [1.4, -1.55]))
    assert int(res.reason) == Reason.JOINT_LIMIT
    assert res.q.sum() > 0


def test_interior_angle_reports_the_binding_passive_joint() -> None:
    base = load_robot("forbal2")
    wide = with_limits(base, q11=[-3, 3], q21=[-3, 3])
    res = check_joints(wide, [[1.5, 1.5], [0.1, 0.1]])
    assert [res.names[j] for j in res.joint] == ["q22", "q22"]  # q22 = [0.3, 2.9] binds
    tight12 = with_limits(wide, q12=[0.5, 2.0])
    res = check_joints(tight12, [[1.5, 1.5], [0.2, 0.2], [0.5, 0.5]])
    assert [res.names[j] for j in res.joint[:2]] == ["q12", "q12"]
    assert res.reason.tolist() == [2, 2, 0] and res.joint[2] == -1
    assert "q12 = 3 rad outside [0.5, 2]" in res.describe(0)


def test_forbal5_reasons_for_crafted_poses() -> None:
    robot = with_limits(load_robot("forbal5"), q0=[-3.0, 3.0])  # theirs is +-pi: never binds
    q = np.array([0.2, 0.6, 0.7, 0.3, -0.4])
    good = fk(robot, q)
    behind = good.copy()
    behind[:2] = [-np.hypot(*good[:2]), -1e-12]  # q0 near -pi: past the q0 limit
    yaw_pi = good.copy()
    yaw_pi[4] = wrap_angle(q[0] + np.pi)  # q4 = yaw - q0 = pi: past the q4 limit
    q3_out = fk(robot, [0.2, 0.1, 0.7, 2.05, 0.0])  # q3 above 1.55
    up = fk(robot, [0.2, 0.3, 0.7, -0.3 - np.pi / 2, -0.4])
    up[3] = np.pi / 2  # joint-4 axis horizontal (pitch = -q11 - q3)
    axis_far = [0.0, 0.0, 0.9, 0.0, 0.0]  # on the mount axis, too high
    # On the axis at a height the five-bar reaches: joint 4 sits 2.1 mm beside the radial plane,
    # so no q0 puts it there.
    axis_near = [0.0, 0.0, 0.3, 0.0, 0.0]
    poses = np.array([good, behind, yaw_pi, q3_out, up, axis_far, [2, 0, 0, 0, 0], axis_near])
    poses = np.vstack([poses, good])
    poses[-1, 3] = np.nan
    res = reachability(robot, poses)
    assert res.reason.tolist() == [0, 2, 2, 2, 3, 1, 1, 1, 4]
    joints = [res.names[j] if j >= 0 else None for j in res.joint]
    assert joints == [None, "q0", "q4", "q3", None, None, None, None, None]
    assert np.isnan(res.q[5:]).all()  # no q0 on the mount axis
    np.testing.assert_allclose(res.q[0], q, atol=1e-12)
    assert "singular pitch 1.5708 rad" in res.describe(4)
    assert "less than the 0.0021 m the implement point sits beside" in res.describe(7)
    # Accepting the horizontal axis: the same pose solves and round-trips.
    relaxed = reachability(robot, up, singular_pitch_cos=0.0)
    assert bool(relaxed.ok)
    np.testing.assert_allclose(fk(robot, relaxed.q), up, atol=1e-12)


def test_forbal5_reachable_point_on_the_mount_axis_is_singular() -> None:
    # All in one plane, an implement offset pointing back by 0.25 m lets joint 4 reach the axis.
    base = load_robot("forbal5")
    flat = base.geometry.model_copy(
        update={"joint_y_m": [0.0, 0.0], "ee_y_offset_m": 0.0, "tool_y_offset_m": 0.0}
    )
    robot = with_offset(base.model_copy(update={"geometry": flat}), [-0.25, 0.0, 0.0])
    q = np.array([0.0, 0.5, 0.6, -0.5, 0.0])  # pitch 0
    pose = fk(robot, q)
    pose[0] = 0.0
    res = reachability(robot, pose)
    assert int(res.reason) == Reason.SINGULAR_PITCH
    assert np.isnan(res.q).all()
    assert "q0 undefined" in res.describe(0)


def test_q4_is_wrapped() -> None:
    robot = load_robot("forbal5")
    pose = fk(robot, [0.3, 0.6, 0.7, 0.3, 0.0])
    for yaw in (3.0, -3.0, 0.35):
        pose[4] = yaw
        q = ik(robot, pose)
        assert -np.pi < q[4] <= np.pi
        np.testing.assert_allclose(q[4], wrap_angle(yaw - 0.3))
    np.testing.assert_allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.0]), [np.pi] * 3 + [0.0])


def test_strict_ik_names_the_first_bad_pose() -> None:
    robot = load_robot("forbal2")
    poses = np.array([[0.3, 0.25], [0.32, 0.3], [0.9, 0.3], [0.3, np.nan]])
    with pytest.raises(KinematicsError) as info:
        ik(robot, poses)
    err = info.value
    assert "pose 2 (x=0.9 m, z=0.3 m): out of reach" in str(err)
    assert "1 more unreachable" in str(err)
    assert err.where == "pose 2"
    assert err.value == [0.9, 0.3]
    assert err.allowed == pytest.approx((0.025, 0.425))
    with pytest.raises(KinematicsError, match=r"pose 1 .*joint limit q21"):
        ik(robot, np.array([[0.3, 0.25], fk(robot, [0.6, 1.33])]))


def test_check_joints_not_finite_and_ok() -> None:
    robot = load_robot("forbal5")
    res = check_joints(
        robot, [[0, 0.5, 0.5, 0, 0], [np.nan, 0.5, 0.5, 0, 0], [3.2, 0.5, 0.5, 0, 0]]
    )
    assert res.reason.tolist() == [0, 4, 2]
    assert res.first_failure() == 1
    assert "configuration 2" in res.describe(2) and "q0 = 3.2 rad" in res.describe(2)
    assert check_joints(robot, np.zeros((0, 5))).first_failure() is None
