"""Frames: the one geometric model. Rates against finite differences; parallelogram geometry."""

from __future__ import annotations

import numpy as np
import pytest

from forbal_core.frames import body_motion, frame_motion, mass_model
from forbal_core.robot import load_robot


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_rates_match_finite_differences(name: str) -> None:
    robot = load_robot(name)
    rng = np.random.default_rng(1)
    q = rng.uniform(-1.0, 1.0, (50, robot.n_joints))
    qd = rng.uniform(-2.0, 2.0, q.shape)
    qdd = rng.uniform(-5.0, 5.0, q.shape)
    h = 1e-6
    now = frame_motion(robot, q, qd, qdd)
    # Move along the path q(t) = q + qd t + qdd t^2/2 by +-h.
    ahead = frame_motion(robot, q + h * qd + 0.5 * h * h * qdd, qd + h * qdd, qdd)
    behind = frame_motion(robot, q - h * qd + 0.5 * h * h * qdd, qd - h * qdd, qdd)
    for frame, m in now.items():
        np.testing.assert_allclose((ahead[frame].p - behind[frame].p) / (2 * h), m.v, atol=1e-7)
        np.testing.assert_allclose((ahead[frame].v - behind[frame].v) / (2 * h), m.a, atol=1e-6)
        np.testing.assert_allclose((ahead[frame].w - behind[frame].w) / (2 * h), m.alpha, atol=1e-6)
        Rdot = (ahead[frame].R - behind[frame].R) / (2 * h)
        S = Rdot @ np.swapaxes(m.R, -1, -2)  # = skew(w)
        w = np.stack([S[..., 2, 1], S[..., 0, 2], S[..., 1, 0]], axis=-1)
        np.testing.assert_allclose(w, m.w, atol=1e-7)
        np.testing.assert_allclose(
            m.R @ np.swapaxes(m.R, -1, -2), np.broadcast_to(np.eye(3), m.R.shape), atol=1e-12
        )


def test_parallelogram_closes() -> None:
    robot = load_robot("forbal2")
    rng = np.random.default_rng(2)
    q = rng.uniform(-1.0, 1.0, (200, 2))
    f = frame_motion(robot, q)
    l = robot.geometry.link_length_m
    # Chain 1 (link 11 then link 12) and chain 2 (link 21 then link 22) meet at p_c, on the
    # closing shaft: the authors' lc1 is (0.2, +0.0452, 0) in link12 and joint_ee (0.2, -0.041,
    # 0) in link22 (forbal2.xacro / forbal5.xacro).
    p_c_chain1 = f["link12"].p + f["link12"].R @ np.array([l, 0.0452, 0.0])
    p_c_chain2 = f["link22"].p + f["link22"].R @ np.array([l, -0.041, 0.0])
    np.testing.assert_allclose(p_c_chain1, f["ee"].p, atol=1e-15)
    np.testing.assert_allclose(p_c_chain2, f["ee"].p, atol=1e-15)
    # Link 12 parallel to link 21, link 22 parallel to link 11.
    np.testing.assert_allclose(f["link12"].R, f["link21"].R)
    np.testing.assert_allclose(f["link22"].R, f["link11"].R)
    # Paper convention: a21 = q21 and a11 = -q11 (angles from +x towards +z).
    np.testing.assert_allclose(np.arctan2(f["link21"].R[:, 2, 0], f["link21"].R[:, 0, 0]), q[:, 1])
    np.testing.assert_allclose(np.arctan2(f["link11"].R[:, 2, 0], f["link11"].R[:, 0, 0]), -q[:, 0])


def test_batch_equals_loop_and_counter_masses_in_model() -> None:
    robot = load_robot("forbal5")
    rng = np.random.default_rng(3)
    q, qd, qdd = (rng.uniform(-1, 1, (20, 5)) for _ in range(3))
    model = mass_model(robot, "actual")
    assert {"cm_link11", "cm_link21", "cm_link22"} <= set(model.names)
    assert model.total_mass_kg == pytest.approx(2.4407, abs=2e-4)
    batch = body_motion(robot, model, q, qd, qdd)
    for i in range(len(q)):
        one = body_motion(robot, model, q[i], qd[i], qdd[i])
        np.testing.assert_allclose(one.r, batch.r[i], atol=1e-15)
        np.testing.assert_allclose(one.a, batch.a[i], atol=1e-13)
    assert "cm_link11" not in mass_model(robot, "none").names
