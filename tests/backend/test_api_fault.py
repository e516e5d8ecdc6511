"""A driver fault mid-run through the whole stack: ``forbal serve --driver dynamixel`` on the pty
of ``forbal emulate`` with a fault spec (servo 2 goes silent). The run ends ``failed`` with its
samples kept, the controller is in ``fault`` mode naming the servo, and reset is refused while
the servo stays silent."""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.backend.conftest import LiveServer, emulator, error_of

pytestmark = pytest.mark.timeout(180)

#: Emulator time (s since it started) at which servo 2 stops answering.
SILENT_AT_S = 5.0


def test_servo_silent_mid_run_ends_in_fault_with_data_kept(
    server_factory: Callable[..., LiveServer], tmp_path: Path
) -> None:
    link = tmp_path / "bus"
    # The server first: without its port the driver cannot connect and the loop is in fault.
    # A 1 s Bus Watchdog: a loaded test machine may stall the loop for longer than the default
    # 100 ms, which would stop the servos (a real, but here unwanted, fault).
    srv = server_factory(
        "--driver", "dynamixel", "--serial-port", str(link), "--bus-watchdog-ms", "1000"
    )
    st = srv.state()
    assert st["mode"] == "fault" and st["faults"], st
    ctl = srv.controller("fault-test")
    program = {
        "name": "long swing",
        "space": "joint",
        "waypoints": [
            {"t_s": 0.0, "values": [0.80, 0.70]},
            {"t_s": 4.0, "values": [1.05, 0.45]},
            {"t_s": 8.0, "values": [0.80, 0.70]},
        ],
    }
    pid = ctl.post("/api/programs", json=program).json()["id"]
    with emulator(link, f"silent=2@{SILENT_AT_S}"):
        t_emu0 = time.monotonic()
        r = ctl.post("/api/reset")  # connects to the emulated bus
        assert r.status_code == 200 and r.json()["mode"] == "idle", r.text
        r = ctl.post("/api/runs", json={"program_id": pid})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        assert time.monotonic() - t_emu0 < SILENT_AT_S - 1.0, "the run started too late"
        srv.wait_state(lambda s: s["run"] and s["run"]["phase"] == "trajectory", timeout_s=20)
        st = srv.wait_state(lambda s: s["mode"] == "fault", timeout_s=SILENT_AT_S + 30)
        fault = st["faults"][0]
        assert fault["code"] == "comm", fault
        # The driver names the silent servo when its partial reply shows which one it is (a
        # Fast Sync Read that gets no reply at all cannot tell).
        if "servo_id" in fault:
            assert (fault["servo_id"], fault["joint"]) == (2, "q21"), st["faults"]
            assert "servo 2" in fault["message"]
        run = srv.wait_run(run_id, {"failed"})
        assert fault["message"] in run["error"]
        # The samples up to the fault are kept (recording began with the trajectory).
        assert run["summary"]["n_samples"] == run["n_samples"]
        assert run["n_samples"] + run["summary"]["timing"]["missed_cycles"] > 50  # slots
        rows = list(csv.reader(io.StringIO(ctl.get(f"/api/runs/{run_id}/samples").text)))
        assert len(rows) - 1 == run["n_samples"]
        t = [float(r[1]) for r in rows[1:]]
        assert t[-1] < 8.5  # ended early, not at the end of the 8.5 s trajectory
        # The servo stays silent: reset is refused with the cause, nothing is commanded.
        r = ctl.post("/api/reset")
        assert r.status_code == 409
        assert "still failing" in error_of(r)["message"]
        assert srv.state()["mode"] == "fault"
        r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "step": 0.05})
        assert r.status_code == 409
    health = srv.client().get("/api/health").json()
    assert health["status"] == "degraded" and health["mode"] == "fault"
