"""Workspace: three methods agree where they should, the paper's figures, trajectory feasibility."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from forbal_core.cli import main
from forbal_core.errors import KinematicsError
from forbal_core.kinematics import fk, reachability
from forbal_core.robot import Robot, load_robot
from forbal_core.workspace import (
    PAPER_AREA_M2,
    PAPER_MAX_REACH_M,
    exact_workspace,
    joint_regions,
    ray_workspace,
    sample_workspace,
    with_tool_extension,
    workspace_outline,
)


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_exact_and_grid_agree(name: str) -> None:
    robot = load_robot(name)
    exact = exact_workspace(robot)
    grid = sample_workspace(robot, resolution_m=0.001)
    assert grid.area_m2 == pytest.approx(exact.area_m2, rel=2e-3)
    np.testing.assert_allclose(grid.centroid_m, exact.centroid_m, atol=2e-4)
    assert grid.span_m == pytest.approx(exact.span_m, abs=3e-3)
    assert grid.reach_from_base_m == pytest.approx(exact.reach_from_base_m, abs=1.5e-3)
    if robot.is_spatial:
        assert exact.volume_m3 is not None and grid.volume_m3 is not None
        assert grid.volume_m3 == pytest.approx(exact.volume_m3, rel=2e-3)
        # Pappus over the q0 limits (the authors': +-pi) against the full turn.
        lo, hi = robot.joint_limits_rad["q0"]
        turn = min(hi - lo, 2 * np.pi)
        assert exact.volume_full_turn_m3 == pytest.approx(exact.volume_m3 * 2 * np.pi / turn)
    else:
        assert exact.volume_m3 is None


def test_forbal2_area_is_the_integral_of_the_jacobian_determinant() -> None:
    # Independent of both task-space methods: area = l L * integral of sin(q11 + q21) dq.
    robot = load_robot("forbal2")
    l = robot.geometry.link_length_m
    L = l + robot.geometry.tool_extension_m
    (lo11, hi11), (lo21, hi21) = robot.q_limits_rad
    lo, hi = robot.interior_limits_rad
    n = 2000
    a = lo11 + (np.arange(n) + 0.5) * (hi11 - lo11) / n
    b = lo21 + (np.arange(n) + 0.5) * (hi21 - lo21) / n
    s = a[:, None] + b[None, :]
    inside = (s >= lo) & (s <= hi)
    area = l * L * np.sum(np.sin(s) * inside) * (hi11 - lo11) * (hi21 - lo21) / n**2
    assert exact_workspace(robot).area_m2 == pytest.approx(area, rel=2e-3)


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_outline_lies_on_the_boundary(name: str) -> None:
    robot = load_robot(name)
    outline = workspace_outline(robot)
    assert outline.ndim == 2 and outline.shape[1] == 2 and outline.shape[0] > 500
    y4 = robot.geometry.implement_y_m  # the plane joint 4 moves in (2.1 mm beside the axis)
    if robot.is_spatial:
        z = np.zeros(len(outline))
        poses = np.column_stack([outline[:, 0], z + y4, outline[:, 1], z, z])
    else:
        poses = outline
    assert reachability(robot, poses).ok.all()
    # On the boundary: a 1 mm circle around each point has reachable and unreachable points
    # (finely sampled: some corners of the region are sharp).
    ang = np.linspace(0.0, 2.0 * np.pi, 360, endpoint=False)
    ring = 1e-3 * np.stack([np.cos(ang), np.sin(ang)], axis=-1)
    near = outline[::7, None, :] + ring[None, :, :]
    if robot.is_spatial:
        z = np.zeros(near.shape[:-1])
        near = np.stack([near[..., 0], z + y4, near[..., 1], z, z], axis=-1)
    ok = reachability(robot, near).ok
    assert ok.any(axis=1).all() and (~ok).any(axis=1).all()


def test_forbal5_cross_section_is_one_piece_on_the_authors_limits() -> None:
    # q3 = wrap(-q11 - pitch) in [-2.0, 1.55] leaves a gap of 2 pi - 3.55 = 2.73 rad in q11,
    # wider than q11's range (2.72 rad): at no pitch do two bands fit.
    robot = load_robot("forbal5")
    for pitch in np.linspace(-np.pi, np.pi, 73):
        assert len(joint_regions(robot, pitch_rad=float(pitch))) <= 1


def test_forbal5_cross_section_can_split_near_pitch_pi() -> None:
    # With q3 in [-2, 2] the gap is 2.28 rad: at pitch 2.93 both q11 bands fit.
    base = load_robot("forbal5")
    robot = base.model_copy(
        update={"joint_limits_rad": {**base.joint_limits_rad, "q3": [-2.0, 2.0]}}
    )
    regions = joint_regions(robot, pitch_rad=2.93)
    assert len(regions) == 2  # q3 = wrap(-q11 - pitch) fits its limits in two q11 bands
    outline = workspace_outline(robot, pitch_rad=2.93)
    assert np.isnan(outline).any(axis=1).sum() == 1
    exact = exact_workspace(robot, pitch_rad=2.93)
    grid = sample_workspace(robot, resolution_m=0.0005, pitch_rad=2.93)
    assert grid.area_m2 == pytest.approx(exact.area_m2, rel=5e-3)


def test_ray_hits_lie_on_the_boundary() -> None:
    robot = load_robot("forbal2")
    rays = ray_workspace(robot)
    hits = rays.points_m
    assert hits.shape == (36, 2)
    start = fk(robot, [np.pi / 4, np.pi / 4])
    d = (hits - start) / np.linalg.norm(hits - start, axis=1, keepdims=True)
    assert reachability(robot, hits).ok.all()
    assert not reachability(robot, hits + 1e-6 * d).ok.any()
    # Each ray stops where the workspace ends, so no hit lies beyond the exact outline's reach.
    assert rays.reach_from_base_m <= exact_workspace(robot).reach_from_base_m + 1e-9


def test_paper_workspace_is_the_ray_method_at_p_c() -> None:
    # The paper's 0.081 m^2 and 0.605 m come out of its ray method applied to the EE-frame
    # origin p_c (l_e = 0), with "maximum reach" read as the span of the ray polygon.
    paper = ray_workspace(with_tool_extension(load_robot("forbal2"), 0.0))
    assert paper.area_m2 == pytest.approx(PAPER_AREA_M2, abs=5e-4)
    assert paper.max_reach_m == pytest.approx(PAPER_MAX_REACH_M, abs=2e-3)
    # The true area of the same region is larger (rays cut the axe's concave corners).
    exact = exact_workspace(with_tool_extension(load_robot("forbal2"), 0.0))
    assert exact.area_m2 > paper.area_m2 * 1.05


def test_bad_arguments_raise() -> None:
    robot = load_robot("forbal2")
    with pytest.raises(KinematicsError, match="resolution"):
        sample_workspace(robot, resolution_m=0.0)
    with pytest.raises(KinematicsError, match="ray spacing"):
        ray_workspace(robot, spacing_deg=0.0)
    with pytest.raises(KinematicsError, match="outside the limits"):
        ray_workspace(robot, start_q_rad=(2.0, 0.0))


# ------------------------------------------------------------------ the paper's trajectories
def _segments(points: list[tuple[float, float]], n: int = 400) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.vstack([a + t * (b - a) for a, b in itertools.pairwise(p)])


def _circle(cx: float, cz: float, r: float, n: int = 2000) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return np.column_stack([cx + r * np.cos(t), cz + r * np.sin(t)])


def _ellipse(cx: float, cz: float, n: int = 2000) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n)
    return np.column_stack([cx + 0.05 * np.cos(t), cz + 0.025 * np.sin(t)])


# The authors' scripts (forbal2_commands_trapezoid.txt, forbal5_commands.txt).
TRAJ1 = _segments([(0.22, 0.22), (0.32, 0.32), (0.42, 0.22), (0.32, 0.12), (0.22, 0.22)])
TRAJ3 = np.vstack([_ellipse(0.26, 0.225), _ellipse(0.26, 0.175)])
TRAJ4 = _circle(0.30, 0.22, 0.05)
# The paper's text: circles centred (0.235, 0.225) and (0.285, 0.175); a circle centred
# (0.25, 0.22). Both reach x = 0.21 m at z = 0.25 m, where q21 passes its 1.28 rad limit.
TEXT3 = np.vstack([_circle(0.235, 0.225, 0.025), _circle(0.285, 0.175, 0.025)])
TEXT4 = _circle(0.25, 0.22, 0.05)


def _f5(xz: np.ndarray, yaw: float) -> np.ndarray:
    z = np.zeros(len(xz))
    return np.column_stack([xz[:, 0], z, xz[:, 1], z, z + yaw])


def _forbal5_traj3(n: int = 2000) -> np.ndarray:
    t = np.linspace(0.0, 2.0 * np.pi, n)
    z = np.zeros(n)
    return np.column_stack([0.3 + z, 0.05 * np.cos(t), 0.30 + 0.05 * np.sin(t), z, z])


def _margin(robot: Robot, poses: np.ndarray) -> float:
    """Smallest distance of the IK solution to any joint limit along the path, rad."""
    res = reachability(robot, poses)
    assert res.ok.all(), res.describe(res.first_failure() or 0)
    lim = robot.q_limits_rad
    q = res.q
    i = robot.joint_names.index("q11")
    s = q[:, i] + q[:, i + 1]
    lo, hi = robot.interior_limits_rad
    return float(min((q - lim[:, 0]).min(), (lim[:, 1] - q).min(), (s - lo).min(), (hi - s).min()))


@pytest.mark.parametrize(
    ("path", "min_margin"),
    [(TRAJ1, 0.1), (TRAJ3, 0.03), (TRAJ4, 0.1), (TEXT3, 0.01)],
    ids=["traj1", "traj3", "traj4", "text3"],
)
def test_forbal2_paper_trajectories_are_reachable(path: np.ndarray, min_margin: float) -> None:
    # Margins on the authors' arm: 0.107, 0.038, 0.143 rad; the text's circles 0.015 rad.
    assert _margin(load_robot("forbal2"), path) > min_margin


def test_the_papers_text_circle_leaves_the_authors_limits() -> None:
    """The text's trajectory 4 (centre (0.25, 0.22)) passes q21's limit by up to 53 mrad on
    Forbal-2 and q11's by 2 mrad as Forbal-5's trajectory 2: the authors' scripts moved it."""
    res = reachability(load_robot("forbal2"), TEXT4)
    bad = res.first_failure()
    assert bad is not None and res.names[int(res.joint[bad])] == "q21"
    over = float(np.nanmax(res.q[:, 1])) - 1.28
    assert 0.05 < over < 0.056
    res5 = reachability(load_robot("forbal5"), _f5(TEXT4, -1.570796))
    bad = res5.first_failure()
    assert bad is not None and res5.names[int(res5.joint[bad])] == "q11"
    assert 0.0015 < float(np.nanmax(res5.q[:, 1])) - 1.45 < 0.0025


@pytest.mark.parametrize(
    "poses",
    [_f5(TRAJ1, 0.0), _f5(TRAJ4, -1.570796), _forbal5_traj3()],
    ids=["traj1", "traj2", "traj3"],
)
def test_forbal5_paper_trajectories_are_reachable(poses: np.ndarray) -> None:
    # Margins on the authors' arm: 0.140, 0.195, 0.131 rad.
    assert _margin(load_robot("forbal5"), poses) > 0.1


# ------------------------------------------------------------------ command line
@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_cli_json_and_table(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["workspace", "--robot", name, "--resolution", "5", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    methods = {row["method"]: row for row in data["results"]}
    assert set(methods) >= {"exact", "grid", "rays"}
    key = "volume_m3" if name == "forbal5" else "area_m2"
    assert methods["grid"][key] == pytest.approx(methods["exact"][key], rel=0.02)
    assert data["paper"]["max_reach_m"] == PAPER_MAX_REACH_M
    assert main(["workspace", "--robot", name, "--resolution", "5"]) == 0
    text = capsys.readouterr().out
    assert "rays" in text and "paper" in text and "max reach" in text
