"""Motion commands through a real server: joint and Cartesian jogs reach their targets,
continuous jogs stop on expiry, moves, freedrive/torque, e-stop/reset, and bad commands refused
with nothing moving."""

from __future__ import annotations

import time
from typing import Any

import httpx
import numpy as np
import pytest

from forbal_core.kinematics import fk
from forbal_core.robot import load_robot
from tests.backend.conftest import LiveServer, error_of

pytestmark = pytest.mark.timeout(120)

ROBOT = load_robot("forbal2")
#: Servo tracking at rest: the simulated position loop settles within a few encoder ticks.
Q_TOL_RAD = 0.006


def _idle(s: dict[str, Any]) -> bool:
    return s["mode"] == "idle"


def _settled(srv: LiveServer, q_goal: list[float]) -> dict[str, Any]:
    return srv.wait_state(
        lambda s: s["mode"] == "idle" and np.allclose(s["q"], q_goal, atol=Q_TOL_RAD),
        timeout_s=30,
    )


@pytest.fixture(scope="module")
def ctl(live_server: LiveServer) -> httpx.Client:
    return live_server.controller("jog-tests")


def test_joint_step_jog_reaches_its_target(live_server: LiveServer, ctl: httpx.Client) -> None:
    start = live_server.wait_state(_idle)
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.15})
    assert r.status_code == 200, r.text
    acc = r.json()["accepted"]
    assert acc["kind"] == "step" and acc["limited"] is False
    target = [start["q_goal"][0] + 0.15, start["q_goal"][1]]
    assert acc["target"] == pytest.approx(target, abs=1e-12)
    assert r.json()["latency_ms"] >= 0.0
    end = _settled(live_server, target)
    assert end["q_goal"] == pytest.approx(target, abs=1e-12)
    assert end["pose"] == pytest.approx(fk(ROBOT, np.array(end["q"])).tolist(), abs=1e-9)


def test_cartesian_step_jog_reaches_its_target(live_server: LiveServer, ctl: httpx.Client) -> None:
    start = live_server.wait_state(_idle)
    r = ctl.post("/api/jog", json={"space": "cartesian", "axis": "z", "step": 0.02})
    assert r.status_code == 200, r.text
    acc = r.json()["accepted"]
    want = [start["pose_goal"][0], start["pose_goal"][1] + 0.02]
    assert acc["target"] == pytest.approx(want, abs=1e-9)
    end = live_server.wait_state(
        lambda s: _idle(s) and np.allclose(s["pose"], want, atol=1e-3), timeout_s=30
    )
    assert end["pose_goal"] == pytest.approx(want, abs=1e-6)


def test_step_jog_is_cut_at_the_joint_limit(live_server: LiveServer, ctl: httpx.Client) -> None:
    live_server.wait_state(_idle)
    ctl.post("/api/move", json={"q": [0.8, 0.8]})
    _settled(live_server, [0.8, 0.8])
    hi = ROBOT.joint_limits_rad["q21"][1]
    step = min(1.0, hi - 0.8 + 0.3)
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q21", "step": step})
    acc = r.json()["accepted"]
    assert acc["limited"] is True and "q21" in acc["reason"]
    assert acc["target"][1] <= hi + 1e-12
    end = _settled(live_server, acc["target"])
    assert end["q_goal"][1] <= hi + 1e-12
    ctl.post("/api/move", json={"q": [0.8, 0.8]})
    _settled(live_server, [0.8, 0.8])


def test_continuous_jog_stops_when_not_renewed(live_server: LiveServer, ctl: httpx.Client) -> None:
    start = live_server.wait_state(_idle)
    v = 0.4
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q21", "velocity": v})
    assert r.status_code == 200
    acc = r.json()["accepted"]
    assert acc["kind"] == "continuous" and acc["expires_s"] - acc["t"] == pytest.approx(0.25)
    # The jog lasts about 0.3 s, shorter than a poll takes on a loaded machine: wait for its
    # outcome (moved, then idle again with no stop command), not for the transient jog mode.
    end = live_server.wait_state(
        lambda s: _idle(s) and s["q_goal"][1] > start["q_goal"][1], timeout_s=20
    )
    moved = end["q_goal"][1] - start["q_goal"][1]
    # At most v * timeout (plus the short speed ramps), never the open-ended motion. (The jog
    # integrates one period per cycle, so cycles skipped on a loaded machine shorten it.)
    assert 0.0 < moved < v * (0.25 + 0.15)
    time.sleep(0.3)
    assert live_server.state()["q_goal"] == end["q_goal"]  # stays stopped


def test_renewed_continuous_jog_keeps_moving(live_server: LiveServer, ctl: httpx.Client) -> None:
    start = live_server.wait_state(_idle)
    v = -0.02  # m/s along x
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        r = ctl.post("/api/jog", json={"space": "cartesian", "axis": "x", "velocity": v})
        assert r.status_code == 200, r.text
        time.sleep(0.08)
    end = live_server.wait_state(_idle, timeout_s=20)
    dx = end["pose_goal"][0] - start["pose_goal"][0]
    # Kept moving for the whole second (a single command would stop after 0.25 s), then stopped.
    assert 0.4 * v * 1.0 > dx > 1.1 * v * (1.0 + 0.25)
    assert end["pose_goal"][1] == pytest.approx(start["pose_goal"][1], abs=2e-4)  # straight line


def test_move_to_pose_and_joints(live_server: LiveServer, ctl: httpx.Client) -> None:
    live_server.wait_state(_idle)
    pose = [0.30, 0.26]
    r = ctl.post("/api/move", json={"pose": pose, "speed_scale": 2.0})
    assert r.status_code == 200, r.text
    acc = r.json()["accepted"]
    assert acc["pose_target"] == pytest.approx(pose, abs=1e-9) and acc["duration_s"] > 0
    end = live_server.wait_state(
        lambda s: _idle(s) and np.allclose(s["pose"], pose, atol=1.5e-3), timeout_s=30
    )
    assert end["q_goal"] == pytest.approx(acc["q_target"], abs=1e-12)


def test_bad_commands_are_refused_and_nothing_moves(
    live_server: LiveServer, ctl: httpx.Client
) -> None:
    before = live_server.wait_state(_idle)
    cases = [
        ({"space": "joint", "axis": "q99", "step": 0.1}, 422, "axis"),
        ({"space": "joint", "axis": "q11", "step": 5.0}, 422, "step"),
        ({"space": "cartesian", "axis": "x", "velocity": 9.0}, 422, "velocity"),
        ({"space": "joint", "axis": "q11", "step": 0.1, "velocity": 0.1}, 422, "body"),
        ({"space": "sideways", "axis": "q11", "step": 0.1}, 422, "body.space"),
    ]
    for body, status, where in cases:
        r = ctl.post("/api/jog", json=body)
        assert r.status_code == status, (body, r.text)
        assert error_of(r)["where"].startswith(where), (body, error_of(r))
    r = ctl.post("/api/move", json={"pose": [2.0, 0.0]})
    assert r.status_code == 422 and error_of(r)["type"] == "KinematicsError"
    r = ctl.post("/api/move", json={"q": [0.0, 9.0]})
    assert r.status_code == 422 and "q21" in error_of(r)["where"]
    r = ctl.post("/api/move", json={"q": [0.1]})
    assert r.status_code == 422 and error_of(r)["where"] == "q"
    time.sleep(0.1)
    after = live_server.state()
    assert after["mode"] == "idle" and after["q_goal"] == before["q_goal"]


def test_freedrive_and_torque(live_server: LiveServer, ctl: httpx.Client) -> None:
    live_server.wait_state(_idle)
    r = ctl.post("/api/freedrive", json={"enabled": True})
    assert r.status_code == 200 and r.json()["mode"] == "freedrive"
    st = live_server.wait_state(lambda s: not s["torque_enabled"], timeout_s=20)
    assert st["mode"] == "freedrive"
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.05})
    assert r.status_code == 409 and error_of(r)["type"] == "ControllerStateError"
    ctl.post("/api/freedrive", json={"enabled": False})
    st = live_server.wait_state(lambda s: _idle(s) and s["torque_enabled"], timeout_s=20)
    ctl.post("/api/torque", json={"enabled": False})
    live_server.wait_state(lambda s: not s["torque_enabled"], timeout_s=20)
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.05})
    assert r.status_code == 409 and "torque" in error_of(r)["message"]
    ctl.post("/api/torque", json={"enabled": True})
    live_server.wait_state(lambda s: _idle(s) and s["torque_enabled"], timeout_s=20)


def test_estop_holds_and_blocks_until_reset(live_server: LiveServer, ctl: httpx.Client) -> None:
    live_server.wait_state(_idle)
    ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "velocity": 0.5})
    assert live_server.state()["estop_by"] is None
    r = ctl.post("/api/estop")
    assert r.status_code == 200 and r.json()["mode"] == "estop"
    held = live_server.state()["q_goal"]
    time.sleep(0.3)
    st = live_server.state()
    assert st["mode"] == "estop" and st["q_goal"] == held and st["torque_enabled"]
    # Every client is told who pressed it: the lease holder's name and its address.
    assert st["estop_by"] == "jog-tests at 127.0.0.1"
    r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.05})
    assert r.status_code == 409 and "estop" in error_of(r)["message"]
    assert ctl.post("/api/reset").json()["mode"] == "idle"
    assert live_server.state()["estop_by"] is None
    assert ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.02}).is_success
    live_server.wait_state(_idle)


def test_estop_names_who_pressed_it(live_server: LiveServer, ctl: httpx.Client) -> None:
    live_server.wait_state(_idle)
    anon = httpx.Client(base_url=live_server.base_url, timeout=30.0)
    r = anon.post("/api/estop", json={"by": "console tab 7 (lab\npc)"})
    assert r.status_code == 200, r.text
    assert live_server.state()["estop_by"] == "console tab 7 (lab pc) at 127.0.0.1"
    anon.post("/api/estop", json={"by": "someone else"})  # a second press keeps the first name
    assert live_server.state()["estop_by"].startswith("console tab 7")
    assert anon.post("/api/estop", json={"by": 3}).status_code == 422  # a bad body changes nothing
    assert ctl.post("/api/reset").json()["mode"] == "idle"
    assert live_server.state()["estop_by"] is None
    assert anon.post("/api/estop").status_code == 200  # no body, no lease: the address
    assert live_server.state()["estop_by"] == "127.0.0.1"
    assert ctl.post("/api/reset").json()["mode"] == "idle"
    anon.close()
