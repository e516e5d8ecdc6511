"""``forbal emulate-ft`` as a command: help, refusals, and a driver talking to it."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from forbal_core.drivers.ft import RftSensor
from forbal_core.drivers.ft.emulator_core import ZERO_OFFSET

REPO = Path(__file__).resolve().parents[3]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "forbal_core.cli", *args],
        cwd=REPO,
        env={**os.environ, "COLUMNS": "100"},
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_help_gives_the_fault_grammar() -> None:
    res = _cli("emulate-ft", "--help")
    assert res.returncode == 0, res.stderr
    for form in ("unplug@T", "stall@T[+D]", "noise=SF[/ST]", "overload=AXIS@T[+D]", "crc=P"):
        assert form in res.stdout
    assert "RFT40-SA01" in res.stdout
    assert "--ft-link" in _cli("emulate", "--help").stdout


def test_bad_options_are_refused_naming_the_rule() -> None:
    res = _cli("emulate-ft", "--link", "/tmp/forbal-ft-never", "--faults", "crc=7")
    assert res.returncode == 2 and "crc=7" in res.stderr and "[0, 1]" in res.stderr
    res = _cli("emulate-ft", "--link", "/tmp/forbal-ft-never", "--rate", "1000")
    assert res.returncode == 2 and "1000" in res.stderr
    res = _cli("emulate-ft", "--link", "/tmp/forbal-ft-never", "--load", "1,2")
    assert res.returncode == 2 and "six numbers" in res.stderr


def test_driver_reads_the_commands_load(tmp_path: Path) -> None:
    link = tmp_path / "ft"
    proc = subprocess.Popen(
        [sys.executable, "-m", "forbal_core.cli", "emulate-ft", "--link", str(link),
         "--load", "0,0,-20,0,0.5,0", "--baud", "230400"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not link.is_symlink():
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        with RftSensor(str(link), baud=230_400) as s:
            w = s.read_once().wrench
        np.testing.assert_allclose(w - np.asarray(ZERO_OFFSET), [0, 0, -20, 0, 0.5, 0], atol=0.02)
    finally:
        proc.terminate()
        assert proc.wait(20) == 0
