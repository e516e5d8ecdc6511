"""Counter-mass advisor: the paper's masses for the unchanged payload, a CoM that stays fixed
for a new payload, ring builds that add up, the predicted effect, bad input, the CLI."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from forbal_core.advisor import Payload, advise, as_com
from forbal_core.balance import balance_residuals, center_of_mass
from forbal_core.commands import advise as advise_cmd
from forbal_core.errors import BalanceError
from forbal_core.paper_trajectories import load_paper_trajectory
from forbal_core.robot import Robot, load_robot


@pytest.fixture(scope="module")
def forbal2() -> Robot:
    return load_robot("forbal2")


def _random_q(robot: Robot, n: int, seed: int = 5) -> np.ndarray:
    lim = robot.q_limits_rad
    q = np.random.default_rng(seed).uniform(lim[:, 0], lim[:, 1], size=(n, robot.n_joints))
    if robot.is_spatial:
        q[:, robot.joint_names.index("q3")] = 0.0  # payload inline with link 22
    return q


def _com_motion(robot: Robot, masses: dict[str, float], q: np.ndarray) -> float:
    c = center_of_mass(robot, q, counter_masses=masses)
    return float(np.linalg.norm(c - c.mean(axis=0), axis=-1).max())


def test_unchanged_payload_gives_the_papers_masses(forbal2: Robot) -> None:
    ee = forbal2.bodies["ee"]
    adv = advise(forbal2, Payload(ee.mass_kg, tuple(ee.com_m)))  # type: ignore[arg-type]
    got = {k: 1000 * v for k, v in adv.options["paper_method"].target_kg.items()}
    for link, table_ii in (("link11", 29.8), ("link21", 325.6), ("link22", 87.1)):
        assert got[link] == pytest.approx(table_ii, abs=0.1)
    assert adv.effect is None


def test_new_payload_solution_keeps_the_com_fixed(forbal2: Robot) -> None:
    adv = advise(forbal2, Payload(0.150, (0.02, 0.0, 0.005)))
    new = adv.robot
    assert new.bodies["ee"].mass_kg == 0.150 and forbal2.bodies["ee"].mass_kg == 0.04366081
    q = _random_q(new, 400)
    # The exact option (counter masses offset in the plane) fixes the CoM completely.
    exact = new.counter_masses.model_copy(update={"position_m": adv.exact_positions_m})
    exact_robot = new.model_copy(update={"counter_masses": exact})
    paper = adv.options["paper_method"].target_kg
    assert _com_motion(exact_robot, paper, q) < 1e-9
    # The inline solutions leave only the Table I z-offset residual, well under the current
    # masses' drift with the heavier payload.
    for name in ("paper_method", "min_mass"):
        target = adv.options[name].target_kg
        motion = _com_motion(new, target, q)  # from the sample mean: at most twice the amplitude
        assert motion <= 2 * balance_residuals(new, counter_masses=target).amplitude_m + 1e-9
        assert motion < 3e-3
    assert _com_motion(new, adv.options["current"].target_kg, q) > 0.02


def test_forbal5_implement_payload_is_balanced_with_q3_zero() -> None:
    f5 = load_robot("forbal5")
    adv = advise(f5, Payload(0.040, (0.0, 0.0, 0.015)))
    assert adv.body == "implement" and adv.payload.frame == "implement"
    exact = adv.robot.counter_masses.model_copy(update={"position_m": adv.exact_positions_m})
    robot = adv.robot.model_copy(update={"counter_masses": exact})
    q = _random_q(robot, 300)
    # What remains is the mount's own Table I x offset circling the q0 axis: 2.4 um
    # (docs/balance.md), which no counter mass on a link can cancel.
    assert _com_motion(robot, adv.options["paper_method"].target_kg, q) < 3e-6


def test_ring_builds_add_up_and_leave_small_static_torques(forbal2: Robot) -> None:
    adv = advise(forbal2, Payload(0.100, (0.015, 0.0, 0.0)))
    for name in ("paper_method", "min_mass"):
        opt = adv.options[name]
        assert opt.rings is not None
        rings = np.array(opt.rings.rings_kg)
        for link, counts in opt.rings.counts.items():
            assert np.dot(counts, rings) == pytest.approx(opt.mounted_kg[link], abs=1e-12)
            assert abs(opt.mounted_kg[link] - opt.target_kg[link]) <= 2 * rings.max() + 1e-12
        assert max(opt.max_static_torque_N_m.values()) < 0.03
    assert max(adv.options["current"].max_static_torque_N_m.values()) > 0.1


def test_predicted_effect_on_a_trajectory(forbal2: Robot) -> None:
    adv = advise(
        forbal2, Payload(0.120, (0.02, 0.0, 0.0)), program=load_paper_trajectory("forbal2", 4)
    )
    assert adv.effect is not None
    red = adv.effect["reductions"]
    assert set(red) == {"current", "paper_method", "min_mass"}
    # The re-balanced arm cuts the planar moment and the torques more than the old masses.
    for key in ("paper_method", "min_mass"):
        assert red[key]["wrench"]["My"]["mean_abs"] > red["current"]["wrench"]["My"]["mean_abs"]
        assert red[key]["tau"]["q21"]["mean_abs"] > 90.0
    json.dumps(adv.to_dict())  # JSON-ready for the API


def test_bad_payloads_are_refused(forbal2: Robot) -> None:
    with pytest.raises(BalanceError):
        advise(forbal2, Payload(-0.1, (0.0, 0.0, 0.0)))
    with pytest.raises(BalanceError):
        as_com("0.1,0.2")
    with pytest.raises(BalanceError):
        as_com("a,b,c")
    assert as_com("0.01, 0, -0.002") == (0.01, 0.0, -0.002)


def test_cli_json(capsys: pytest.CaptureFixture[str]) -> None:
    parser = argparse.ArgumentParser()
    advise_cmd.register(parser.add_subparsers())
    args = parser.parse_args(
        [
            "advise",
            "--robot",
            "forbal2",
            "--payload-mass",
            "0.08",
            "--payload-com",
            "0.012,0,0",
            "--trajectory",
            "paper:forbal2:1",
            "--json",
        ]
    )
    assert args.func(args) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["body"] == "ee" and doc["effect"]["program"] == "forbal2_traj1"
    assert doc["options"]["paper_method"]["rings"]["counts"]["link21"]
    args = parser.parse_args(
        [
            "advise",
            "--payload-mass",
            "0.08",
            "--payload-com",
            "0.012,0,0",
        ]
    )
    assert args.func(args) == 0
    assert "paper_method" in capsys.readouterr().out
