"""Force balance: CoM model, paper's counter masses (Tables II/III), family, rings, exact option."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from forbal_core import balance as bal
from forbal_core import balance_design as design
from forbal_core.cli import main
from forbal_core.dynamics import gravity_torque, inverse_dynamics
from forbal_core.errors import BalanceError
from forbal_core.robot import Body, Robot, load_robot


@pytest.fixture(scope="module", params=["forbal2", "forbal5"])
def robot(request: pytest.FixtureRequest) -> Robot:
    return load_robot(request.param)


@pytest.fixture(scope="module")
def family(robot: Robot) -> design.BalanceFamily:
    return design.balanced_family(robot)


def random_q(robot: Robot, n: int, *, seed: int = 0, q3_zero: bool = True) -> np.ndarray:
    """Random configurations over full turns (the frames accept any angle)."""
    q = np.random.default_rng(seed).uniform(-np.pi, np.pi, (n, robot.n_joints))
    if robot.is_spatial and q3_zero:
        q[:, robot.joint_names.index("q3")] = 0.0
    return q


def five_bar_torques(robot: Robot, tau: np.ndarray) -> np.ndarray:
    """Static torques the counter masses must cancel: q11, q21 (and q0, vertical axis)."""
    keep = [robot.joint_names.index(j) for j in ("q0", "q11", "q21") if j in robot.joint_names]
    return tau[..., keep]


# ---------------------------------------------------------------------------- centre of mass
@pytest.mark.parametrize("cm", ["none", "theoretical", "actual"])
def test_com_model_reconstructs_center_of_mass(robot: Robot, cm: str) -> None:
    model = bal.com_model(robot, counter_masses=cm)
    q = random_q(robot, 1000, seed=1, q3_zero=False)
    c = bal.center_of_mass(robot, q, counter_masses=cm)
    np.testing.assert_allclose(model.moment(robot, q) / model.mass_kg, c, atol=1e-13)
    assert np.ptp(c, axis=0).max() > 1e-3  # the model is not trivially constant


def test_center_of_mass_include_static() -> None:
    robot = load_robot("forbal2")
    q = random_q(robot, 50, seed=2)
    moving = bal.center_of_mass(robot, q, counter_masses="none")
    every = bal.center_of_mass(robot, q, counter_masses="none", include_static=True)
    base = robot.bodies["base"]
    total = sum(b.mass_kg for b in robot.bodies.values())  # Table I: 1405.1 g
    m_moving = total - base.mass_kg
    expected = (m_moving * moving + base.mass_kg * np.array(base.com_m)) / total
    np.testing.assert_allclose(every, expected, atol=1e-14)


def test_paper_equations_are_the_coefficients(robot: Robot) -> None:
    """A is eq. 7; B is eq. 8 (times l) plus eq. 9: the parallelogram needs only two conditions."""
    for cm in ("none", "theoretical", {"link11": 0.1, "link21": 0.05, "link22": 0.3}):
        r = bal.balance_residuals(robot, counter_masses=cm)
        eq7, eq8, eq9 = r.paper_eq
        assert abs(r.A - eq7) < 1e-14
        assert abs(r.B - (eq8 + eq9)) < 1e-14


# ----------------------------------------------------------------------------- paper's method
def test_paper_method_reproduces_table_ii() -> None:
    robot = load_robot("forbal2")
    p = bal.paper_counter_masses(robot)
    grams = {k: 1000 * v for k, v in p.masses_kg.items()}
    table = {"link11": 29.8, "link21": 325.6, "link22": 87.1}
    for k, v in table.items():
        assert abs(grams[k] - v) < 0.1, k
    # The authors' CAD masses sum to 1405.01 g; Table I rounds each body to 0.1 g (1405.1 g).
    assert 1000 * p.total_without_kg == pytest.approx(1405.1, abs=0.3)
    # Table II adds its rounded masses (1405.1 + 442.5); unrounded the total is 1847.57 g.
    assert abs(1000 * p.total_with_kg - 1847.6) < 0.15
    # The authors' forbal2.urdf.xacro carries the same set to 0.01 g.
    for k, v in {"link11": 29.82881, "link21": 325.6004, "link22": 87.13178}.items():
        assert grams[k] == pytest.approx(v, abs=0.01), k
    r = bal.balance_residuals(robot, counter_masses=p.masses_kg)
    assert max(abs(x) for x in (r.A, r.B, *r.paper_eq)) < 1e-14


def test_paper_method_reproduces_table_iii_forbal5() -> None:
    """Forbal-5: m11,c to 0.1 g; m22,c and m21,c 1.5 g above Table III (see docs/balance.md)."""
    robot = load_robot("forbal5")
    p = bal.paper_counter_masses(robot)
    grams = {k: 1000 * v for k, v in p.masses_kg.items()}
    assert abs(grams["link11"] - 29.8) < 0.1
    # With the authors' CAD bodies (EE motor and implement at q3 = 0), eq. 12 gives 191.57 g;
    # Table III and their forbal5.urdf.xacro carry 190.09 g.
    assert 1.4 < grams["link22"] - 190.09 < 1.6
    assert 0.0 < grams["link21"] - 515.5 < 2.0
    assert p.groups["link22"].bodies == ("link22", "ee", "ee_motor", "implement")
    # eq. 9 turns each extra gram on link 22 into one gram on link 21 (|e_21,c| = l): Table III's
    # 515.5 g needs a link-22 group of 474.4 g, Table I gives 475.9 g.
    implied = (
        515.5e-3 * 0.2 - p.groups["link21"].first_moment - p.groups["link12"].first_moment
    ) / 0.2
    actual = p.groups["link22"].mass_kg + p.masses_kg["link22"]
    assert 1000 * (actual - implied) == pytest.approx(grams["link21"] - 515.5, abs=1e-9)


def test_link_planes_reproduce_the_papers_com_y() -> None:
    """The authors' planes (links at y = -/+43.1 mm, counter masses in their links' planes) give
    the balanced CoM y = 9.89 mm the paper states, and a counter-mass x-moment of -0.16 N*m
    (the paper measured "about -0.2 N*m")."""
    robot = load_robot("forbal2")
    q = np.deg2rad([45.0, 45.0])
    c = bal.center_of_mass(robot, q, counter_masses="theoretical", include_static=True)
    assert 1000 * c[1] == pytest.approx(9.89, abs=0.005)
    zero = np.zeros(2)
    mx = [
        inverse_dynamics(robot, q, zero, zero, counter_masses=k).moment[0]
        for k in ("none", "theoretical")
    ]
    assert mx[1] - mx[0] == pytest.approx(-0.162, abs=0.002)
    assert abs(mx[1] - mx[0] + 0.2) < 0.05


# ------------------------------------------------------------------------------- the family
def test_family_members_are_inline_balanced(robot: Robot, family: design.BalanceFamily) -> None:
    lo, hi = family.interval_kg
    assert lo == 0.0 and hi > 0.05
    paper = bal.paper_counter_masses(robot).masses_kg
    assert family.at(paper["link22"]) == pytest.approx(paper, abs=1e-12)
    q = random_q(robot, 2000, seed=3)
    for t in np.linspace(lo, hi, 4):
        m = family.at(float(t))
        assert min(m.values()) >= 0.0
        r = bal.balance_residuals(robot, counter_masses=m)
        assert abs(r.A) < 1e-13 and abs(r.B) < 1e-13
        # What is left moves the CoM perpendicular to the links only: M c = c0 + A' n11 + B' n21.
        mdl = bal.com_model(robot, counter_masses=m)
        names, vecs, R_OB = bal._basis(robot, q)
        perp = (
            mdl.c0 + r.A_perp * vecs[:, names.index("n11")] + r.B_perp * vecs[:, names.index("n21")]
        )
        c = bal.center_of_mass(robot, q, counter_masses=m)
        np.testing.assert_allclose(np.einsum("nij,nj->ni", R_OB, perp) / mdl.mass_kg, c, atol=1e-13)
    ends = [family.at(lo), family.at(hi)]
    assert min(ends[0].values()) == 0.0 and min(ends[1].values()) < 1e-12
    with pytest.raises(BalanceError):
        family.at(hi + 0.01)
    with pytest.raises(BalanceError):
        family.at(-0.001)


def test_min_mass_member(robot: Robot, family: design.BalanceFamily) -> None:
    paper = bal.paper_counter_masses(robot).masses_kg
    best = family.min_mass
    assert sum(best.values()) < sum(paper.values()) - 0.05
    for t in np.linspace(*family.interval_kg, 7):
        assert family.total_kg(float(t)) >= sum(best.values()) - 1e-12
    assert best["link22"] == 0.0  # at the end of the interval


# --------------------------------------------------------------------------- exact balance
def fixed_com_robot(robot: Robot) -> Robot:
    """Forbal-5's mount CoM is 0.01 mm off the q0 axis (Table I): put it on the axis."""
    if not robot.is_spatial:
        return robot
    mount = robot.bodies["mount"]
    com = [0.0, 0.0, mount.com_m[2]]
    return robot.with_body("mount", Body(frame="mount", mass_kg=mount.mass_kg, com_m=com))


@pytest.mark.parametrize("where", [0.0, 0.3, "paper", 0.7, 1.0])
def test_exact_balance_fixes_com_and_zeroes_gravity_torque(
    robot: Robot, family: design.BalanceFamily, where: float | str
) -> None:
    lo, hi = family.interval_kg
    masses = (
        bal.paper_counter_masses(robot).masses_kg
        if where == "paper"
        else family.at(lo + float(where) * (hi - lo))
    )
    q = random_q(robot, 5000, seed=4)
    for r in (robot, fixed_com_robot(robot)):
        exact = design.exact_balance(r, masses)
        assert exact.masses_kg == masses
        for k, pos in exact.positions_m.items():
            assert pos[0] == r.counter_masses.position_m[k][0]  # still on the link axis at x = -l
        c = bal.center_of_mass(exact.robot, q)
        spread = np.linalg.norm(c - c.mean(axis=0), axis=-1).max()
        mount = r.bodies.get("mount")
        orbit = (
            mount.mass_kg * math.hypot(mount.com_m[0], mount.com_m[1]) / exact.residuals.mass_kg
            if mount
            else 0.0
        )
        assert spread <= 2 * orbit + 1e-12  # the mount's offset circles the axis
        tau = gravity_torque(exact.robot, q[:300])
        np.testing.assert_allclose(five_bar_torques(r, tau), 0.0, atol=1e-12)
    assert orbit == 0.0  # fixed_com_robot: truly fixed


def test_unbalanced_com_moves(robot: Robot) -> None:
    """The checks above can fail: without counter masses the CoM moves by centimetres."""
    q = random_q(robot, 2000, seed=5)
    c = bal.center_of_mass(robot, q, counter_masses="none")
    assert np.linalg.norm(c - c.mean(axis=0), axis=-1).max() > 0.02
    assert (
        np.abs(five_bar_torques(robot, gravity_torque(robot, q[:100], counter_masses="none"))).max()
        > 0.3
    )


def test_inline_solution_leaves_perpendicular_residual(robot: Robot) -> None:
    """A' and B' (Table I z offsets) remain with counter masses on the link axis."""
    paper = bal.paper_counter_masses(robot).masses_kg
    r = bal.balance_residuals(robot, counter_masses=paper)
    assert abs(r.A_perp) > 5e-4 and abs(r.B_perp) > 5e-4  # kg*m: about 1 kg*mm each
    tau = five_bar_torques(
        robot, gravity_torque(robot, random_q(robot, 2000, seed=6), counter_masses=paper)
    )
    t11, t21 = r.max_gravity_torque_N_m(robot.gravity_m_s2)
    assert np.abs(tau).max() == pytest.approx(max(t11, t21), rel=2e-3)


# ------------------------------------------------------------------------------------- rings
def test_ring_quantisation_residual_is_consistent(robot: Robot) -> None:
    paper = bal.paper_counter_masses(robot).masses_kg
    best = design.quantize_rings(robot, paper)
    closest = design.quantize_rings(robot, paper, method="closest")
    rings = np.array(robot.counter_masses.rings_kg)
    for sol in (best, closest):
        for k, n in sol.counts.items():
            assert np.dot(n, rings) == pytest.approx(sol.masses_kg[k])
            assert abs(sol.masses_kg[k] - paper[k]) <= 2 * rings.max()
    assert best.residuals.inline_amplitude_m <= closest.residuals.inline_amplitude_m
    for k in paper:  # closest really is the closest per link
        n_max = int(paper[k] / rings.min()) + 3
        masses = np.add.outer(np.arange(n_max) * rings[0], np.arange(n_max) * rings[1])
        assert abs(closest.masses_kg[k] - paper[k]) == pytest.approx(
            np.abs(masses - paper[k]).min()
        )
    # The CoM over all angles deviates from its mean by the reported amplitude.
    grid = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    a, b = np.meshgrid(grid, grid)
    q = np.zeros((a.size, robot.n_joints))
    q[:, robot.joint_names.index("q11")], q[:, robot.joint_names.index("q21")] = (
        a.ravel(),
        b.ravel(),
    )
    c = bal.center_of_mass(robot, q, counter_masses=best.masses_kg)
    dev = np.linalg.norm(c - c.mean(axis=0), axis=-1).max()
    assert dev == pytest.approx(best.residuals.amplitude_m, rel=2e-3)
    assert dev > 3e-4  # rings leave a real residual
    tau = five_bar_torques(robot, gravity_torque(robot, q, counter_masses=best.masses_kg))
    assert np.abs(tau).max() == pytest.approx(
        max(best.residuals.max_gravity_torque_N_m(9.81)), rel=2e-3
    )
    in_limits = best.max_gravity_torque_N_m
    assert 0.0 < max(in_limits.values()) <= np.abs(tau).max() + 1e-12


# ----------------------------------------------------------------------------------- errors
def test_errors() -> None:
    robot = load_robot("forbal2")
    with pytest.raises(BalanceError):
        design.quantize_rings(robot, {"link11": 0.03}, method="nearest")
    bad = design.robot_with_counter_masses(robot, {"link11": 0.01}, {"link11": [0.05, 0.0, 0.0]})
    with pytest.raises(BalanceError, match="behind the joint"):
        bal.paper_counter_masses(bad)
    with pytest.raises(BalanceError, match="not inline balanced"):
        design.exact_balance(robot, {"link11": 0.03, "link21": 0.3, "link22": 0.08})
    # B' can only be cancelled by a counter mass on link 21: none there -> no exact solution.
    with pytest.raises(BalanceError, match="cannot cancel"):
        design._min_weighted_offsets(
            np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
            np.array([1e-3, 1e-3]),
            np.array([0.1, 0.0, 0.1]),
        )


# ---------------------------------------------------------------------------------------- CLI
def test_cli_balance(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["balance", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["robot"] == "forbal2"
    assert rep["paper_method"]["masses_g"]["link21"] == pytest.approx(325.6, abs=0.1)
    assert rep["family"]["interval_g"][0] == 0.0
    assert rep["rings"]["balance"]["residual"]["inline_amplitude_mm"] < 0.1
    assert rep["file_theoretical"]["com_y_mm_all_bodies"] == pytest.approx(9.89, abs=0.005)
    assert main(["balance", "--robot", "forbal5"]) == 0
    out = capsys.readouterr().out
    assert "Balanced family" in out and "515.5" in out and "Exact option" in out
