"""The base F/T sensor in the console, in a real browser against a real backend (simulated arm
and sensor): the Sensor tab's live status and table, the calibration buttons, the measured vs
model plots; and the moment arrows' geometry."""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from frontend.cli_console import start_backend
from frontend.client import BackendClient
from frontend.panels.ft import info_md, live_md
from frontend.wrench_arrows import M_PER_N_M, MAX_LEN_M, arrow_points, moment_of
from tests.frontend import conftest
from tests.frontend.conftest import Stack, click, tab, wait_text, wait_until

pytestmark = pytest.mark.timeout(900)
#: Backend and console start-up allowed here, s: importing the web stack alone took over a
#: minute on the machine shared by many test suites.
START_S = 300.0


@pytest.fixture(scope="module")
def stack() -> Iterator[Stack]:
    """The conftest's stack (simulated Forbal-2 and its simulated sensor), more patient."""
    data = Path(tempfile.mkdtemp(prefix="forbal-ft-console-"))
    args = argparse.Namespace(
        backend_port=0, robot="forbal2", driver="sim", serial_port=None, data=str(data)
    )
    backend, url = start_backend(args, timeout_s=START_S)
    port = conftest.free_port()
    log = (data / "console.log").open("wb")
    cmd = [sys.executable, "-m", "frontend.cli_console", "console", "--backend", url,
           "--port", str(port)]  # fmt: skip
    console = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    api = BackendClient.connect(url)
    try:
        conftest._wait_http(f"http://127.0.0.1:{port}", console, START_S)
        yield Stack(url, f"http://127.0.0.1:{port}", api, data, backend, console)
    finally:
        api.close()
        conftest._stop(console)
        conftest._stop(backend)
        log.close()
        shutil.rmtree(data, ignore_errors=True)


def test_sensor_tab_shows_the_sensor_and_calibrates(stack: Stack, operator: Any) -> None:
    page = operator
    tab(page, "Sensor")
    wait_text(page, "RFT40-SA01", timeout_ms=60_000)  # GET /api/ft: the simulated 100 N model
    wait_text(page, "not calibrated")
    assert page.get_by_text("measured", exact=False).count() >= 1
    click(page, "Step 1: Fz without the arm")
    wait_until(lambda: stack.api.ft()["calibration"]["step1"] is not None, 120, "step 1 stored")
    click(page, "Step 2: other axes at the nominal pose")
    wait_until(lambda: stack.api.ft()["calibrated"], 120, "step 2 stored")
    wait_text(page, "· calibrated", timeout_ms=60_000)
    # the live plots compare measured and model
    for title in (
        "Base reaction moments: measured vs model",
        "Base reaction forces: measured vs model",
    ):
        assert page.get_by_text(title).count() >= 1
    click(page, "Forget calibration")
    wait_until(lambda: not stack.api.ft()["calibrated"], 60, "calibration forgotten")


def test_live_and_info_text() -> None:
    snap = {
        "ft": {"status": "fault", "age_ms": None, "overload": ["Fz"], "calibrated": False,
               "message": "F/T sensor port gone"},
        "wrench_measured": {"Fz": None},
        "wrench": {"Fz": -13.78, "My": 0.2},
    }  # fmt: skip
    text = live_md(snap)
    assert "**fault**" in text and "OVERLOAD Fz" in text and "port gone" in text
    assert "| Fz | - | -13.78 | N |" in text
    assert "No force/torque sensor" in live_md({"ft": None})
    assert info_md({"present": False}) == ""
    md = info_md({"present": True, "simulated": True, "model": "RFT40-SA01", "rate_hz": 200,
                  "offsets": {"Fz": -3.04}, "calibration": {"step1": None, "step2": None},
                  "faults": [], "overload_events": {"Fz": 2}})  # fmt: skip
    assert "RFT40-SA01 (simulated)" in md and "Fz 2" in md and "not done" in md


def test_moment_arrows_scale_and_cap() -> None:
    assert moment_of({"Mx": 0.1, "My": None, "Mz": 0.0}) is None
    m = moment_of({"Mx": 0.0, "My": -1.5, "Mz": 0.0})
    assert m is not None
    pts = arrow_points(m)
    assert pts.shape == (1, 2, 3) and np.allclose(pts[0, 0], 0.0)
    assert np.allclose(pts[0, 1], [0.0, -1.5 * M_PER_N_M, 0.0])
    big = arrow_points(np.array([100.0, 0.0, 0.0]))
    assert np.linalg.norm(big[0, 1]) == pytest.approx(MAX_LEN_M)
