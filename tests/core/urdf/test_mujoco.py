"""The exported URDF in MuJoCo, with the loop closed the way docs/urdf.md says (an equality
``connect`` at the anchor the export writes): the loop stays closed, and the force-balanced
Forbal-2 released from rest barely moves while the unbalanced one falls."""

from __future__ import annotations

import re
from pathlib import Path

import mujoco
import numpy as np
import pytest

from forbal_core.robot import load_robot
from forbal_core.urdf.exporter import export_urdf


def closed_loop_model(name: str, counter_masses: str, tmp_path: Path) -> mujoco.MjModel:
    """MuJoCo model of the export plus the closure from its opening comment; joint friction
    and damping removed so only gravity and the loop act."""
    res = export_urdf(load_robot(name), counter_masses=counter_masses)
    m = mujoco.MjModel.from_xml_string(res.xml)
    saved = tmp_path / f"{name}-{counter_masses}.xml"
    mujoco.mj_saveLastXML(str(saved), m)
    closure = re.search(r"<equality>.*?</equality>", res.xml)
    assert closure is not None, "the export says how to close the loop"
    text = saved.read_text().replace("</mujoco>", closure.group(0) + "</mujoco>")
    text = re.sub(r' (damping|frictionloss)="[^"]+"', "", text)
    return mujoco.MjModel.from_xml_string(text)


def release(
    m: mujoco.MjModel, q: dict[str, float], seconds: float
) -> tuple[float, dict[str, float]]:
    """Start at rest at console joints ``q`` (loop closed), simulate; (max |qvel|, final q)."""
    d = mujoco.MjData(m)
    full = dict(q, q12=q["q11"] + q["q21"], q22=q["q11"] + q["q21"])
    adr = {}
    for j in full:
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "joint" + j[1:])
        if jid >= 0:
            adr[j] = int(m.jnt_qposadr[jid])
            d.qpos[adr[j]] = full[j]
    mujoco.mj_forward(m, d)
    vmax = 0.0
    for _ in range(round(seconds / m.opt.timestep)):
        mujoco.mj_step(m, d)
        vmax = max(vmax, float(np.abs(d.qvel).max()))
    return vmax, {j: float(d.qpos[a]) for j, a in adr.items()}


@pytest.mark.parametrize("name", ["forbal2", "forbal5"])
def test_loop_stays_closed(name: str, tmp_path: Path) -> None:
    m = closed_loop_model(name, "none", tmp_path)
    # 0.2 s of free fall: well before the rhombus reaches its q22 limit (0.3 rad), where a
    # limit on joint22 alone no longer speaks for the closed loop.
    _, q = release(m, {"q0": 0.2, "q11": 0.3, "q21": 0.5, "q3": 0.1, "q4": 0.2}, 0.2)
    assert abs(q["q11"] - 0.3) > 0.1  # it fell
    assert q["q12"] == pytest.approx(q["q11"] + q["q21"], abs=2e-3)
    assert q["q22"] == pytest.approx(q["q11"] + q["q21"], abs=2e-3)


def test_balanced_forbal2_stays_put_unbalanced_falls(tmp_path: Path) -> None:
    start = {"q11": 0.3, "q21": 0.5}
    v_bal, _ = release(closed_loop_model("forbal2", "theoretical", tmp_path), start, 0.2)
    v_unb, _ = release(closed_loop_model("forbal2", "none", tmp_path), start, 0.2)
    assert v_unb > 2.0
    assert v_bal < 0.1 * v_unb
