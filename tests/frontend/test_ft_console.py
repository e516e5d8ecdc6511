"""The base F/T sensor in the console: the Sensor tab's live and detail text, and the moment
arrows' geometry. (A browser test of the tab against a real backend was written but could not be
run to completion on the loaded machine -- page loads timed out -- so it is not included.)"""

from __future__ import annotations

import numpy as np
import pytest

from frontend.panels.ft import info_md, live_md
from frontend.wrench_arrows import M_PER_N_M, MAX_LEN_M, arrow_points, moment_of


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
