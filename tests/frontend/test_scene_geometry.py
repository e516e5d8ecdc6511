"""What the console draws agrees with the library's geometry (no browser needed).

The arm drawing, the counter-mass spheres, the waypoint gizmo frames and the clamping of dragged
waypoints are checked against :mod:`forbal_core.frames` / :mod:`forbal_core.kinematics`.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import viser.transforms as vtf

from forbal_core.frames import frame_motion, mass_model, rot_z
from forbal_core.kinematics import fk, joint_positions, reachability
from forbal_core.robot import load_robot
from forbal_core.workspace import workspace_outline
from frontend.scene import (
    STEEL_DENSITY_KG_M3,
    arm_segments,
    counter_mass_points,
    outline_segments,
    segment_pose,
    sphere_radius_m,
)
from frontend.waypoints import (
    clamp_pose,
    inside_polygon,
    nearest_on_polygon,
    pose_from_rings,
    ring_orientations,
)

RNG = np.random.default_rng(7)


def random_q(robot_name: str, n: int) -> np.ndarray:
    robot = load_robot(robot_name)
    lim = robot.q_limits_rad
    q = lim[:, 0] + RNG.random((n, robot.n_joints)) * (lim[:, 1] - lim[:, 0])
    return q[np.asarray(reachability(robot, fk(robot, q)).ok)]  # inside every limit


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_links_end_at_the_joints_and_the_tool(name: str) -> None:
    robot = load_robot(name)
    for q in random_q(name, 20):
        seg = arm_segments(robot, q)
        jp = joint_positions(robot, q)
        l = robot.geometry.link_length_m
        assert np.allclose(seg["link11"][1], jp["j12"])
        assert np.allclose(seg["link21"][1], jp["j22"])
        assert np.allclose(seg["link12"], (jp["j12"], jp["p_c12"]))
        assert np.allclose(seg["link22"][1], jp["p_c22"])
        assert np.allclose(seg["ee"], (jp["p_c"], jp["p_e"]))
        # The drawn links keep their lengths (tails of l behind the joints).
        assert np.linalg.norm(seg["link11"][1] - seg["link11"][0]) == pytest.approx(2 * l)
        assert np.linalg.norm(seg["link21"][1] - seg["link21"][0]) == pytest.approx(2 * l)
        assert np.linalg.norm(seg["link22"][1] - seg["link22"][0]) == pytest.approx(2 * l)
        # The closing shaft spans the two link planes (the authors': 2 x 43.1 mm).
        g = robot.geometry
        span = g.joint_y_m[1] - g.joint_y_m[0]
        assert np.linalg.norm(seg["closing"][1] - seg["closing"][0]) == pytest.approx(span)
        ee = np.hypot(g.tool_extension_m, g.tool_y_offset_m)
        assert np.linalg.norm(seg["ee"][1] - seg["ee"][0]) == pytest.approx(ee)
        tip = fk(robot, q)
        if name == "forbal2":
            assert np.allclose(jp["p_e"][[0, 2]], tip)
        else:
            assert np.allclose(seg["implement"][1], tip[:3])


def test_counter_masses_are_where_the_mass_model_puts_them() -> None:
    robot = load_robot("forbal2")
    mm = mass_model(robot, "theoretical")
    for q in random_q("forbal2", 10):
        f = frame_motion(robot, q)
        for link, (_, centre) in counter_mass_points(robot, q).items():
            k = mm.names.index(f"cm_{link}")
            expected = f[link].p + f[link].R @ mm.com_m[k]
            assert np.allclose(centre, expected)


def test_sphere_volume_is_the_mass() -> None:
    for m in (0.0114, 0.0871, 0.3256):
        r = sphere_radius_m(m)
        assert 4.0 / 3.0 * math.pi * r**3 * STEEL_DENSITY_KG_M3 == pytest.approx(m)


def test_cylinder_pose_spans_the_segment() -> None:
    for _ in range(20):
        a, b = RNG.normal(size=3), RNG.normal(size=3)
        pos, wxyz = segment_pose(a, b)
        R = vtf.SO3(wxyz).as_matrix()
        half = 0.5 * np.linalg.norm(b - a)
        assert np.allclose(pos + R @ [0, 0, half], b)
        assert np.allclose(pos - R @ [0, 0, half], a)


def test_outline_segments_close_each_piece() -> None:
    outline = workspace_outline(load_robot("forbal2"), max_step_rad=0.05)
    segs = outline_segments(outline)
    assert np.allclose(segs[1:, 0], segs[:-1, 1])  # a chain
    assert np.allclose(segs[-1, 1], segs[0, 0])  # closed
    assert np.all(segs[..., 1] == 0.0)  # in the x-z plane


def test_clamped_waypoints_are_reachable_and_on_the_boundary() -> None:
    robot = load_robot("forbal2")
    outline = workspace_outline(robot, max_step_rad=0.005)
    start = np.array([0.30, 0.25])
    assert bool(reachability(robot, start).ok)
    assert np.array_equal(clamp_pose(robot, start, start, outline_xz=outline), start)
    for target in ([0.9, 0.3], [0.0, 0.9], [0.3, -0.6], [-0.4, 0.2]):
        p = clamp_pose(robot, np.array(target), start, outline_xz=outline)
        assert bool(reachability(robot, p).ok), p
        # Nearest on the boundary: no reachable point of a fine grid is much closer.
        edge = nearest_on_polygon(outline, target)
        assert np.linalg.norm(p - edge) < 2e-3
        assert not inside_polygon(outline, target)


def test_forbal5_clamp_keeps_the_pose_reachable() -> None:
    robot = load_robot("forbal5")
    start = np.asarray(fk(robot, np.array([0.2, 0.8, 0.8, 0.8, 0.1])), dtype=float)
    for target in ([0.9, 0.2, 0.3, 0.0, 0.0], [0.3, 0.0, 0.3, 3.0, 0.0], [0.0, 0.0, 0.9, 0, 0]):
        p = clamp_pose(robot, np.array(target), start)
        assert bool(reachability(robot, p).ok), p


def test_forbal5_gizmo_rings_are_the_implement_frame() -> None:
    """The nested rings compose to frames.py's implement orientation, and read back the pose."""
    robot = load_robot("forbal5")
    for q in random_q("forbal5", 20):
        pose = np.asarray(fk(robot, q), dtype=float)
        pitch_ring, yaw_ring, q0 = ring_orientations(pose, side_m=robot.geometry.implement_y_m)
        assert q0 == pytest.approx(q[0], abs=1e-12)  # the mount angle, 2.1 mm off atan2(y, x)
        R = vtf.SO3(pitch_ring).as_matrix() @ vtf.SO3(yaw_ring).as_matrix()
        assert np.allclose(R, frame_motion(robot, q)["implement"].R, atol=1e-9)
        assert np.allclose(vtf.SO3(pitch_ring).as_matrix()[:, 1], rot_z(q[0]) @ [0, 1, 0])
        back = pose_from_rings(pose[:3], pitch_ring, yaw_ring, q0)
        assert np.allclose(back, pose, atol=1e-9)
        # Turning the pitch ring by d about its own y axis lowers the pitch by d.
        d = 0.3
        turned = (vtf.SO3(pitch_ring) @ vtf.SO3.from_y_radians(d)).wxyz
        moved = pose_from_rings(pose[:3], turned, yaw_ring, q0)
        wrapped = (moved[3] - (pose[3] - d) + math.pi) % (2 * math.pi) - math.pi
        assert wrapped == pytest.approx(0.0, abs=1e-9)
