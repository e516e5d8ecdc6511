"""The base F/T sensor in the console without a browser: the Sensor tab's live and detail text,
the moment arrows' geometry, the Results rows and series of the measured wrench, and the live
charts' measured-then-model series (test_ft_browser.py drives the real page)."""

from __future__ import annotations

import numpy as np
import pytest

from frontend.measured import coverage_text, measured_or_model, measured_rows
from frontend.panels.ft import info_md, live_md
from frontend.panels.results import summary_rows
from frontend.plots import LiveBuffer, wrench_series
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


def test_results_rows_and_series_of_the_measured_wrench() -> None:
    summary = {
        "wrench_measured": {"status": "partial", "fraction": 0.62, "first_gap_s": 3.414},
        "measured_moment_mean_abs_N_m": {"Mx": 0.01, "My": 0.25, "Mz": 0.0},
        "moment_mean_abs_N_m": {"Mx": 0.02, "My": 0.3, "Mz": 0.0},
    }
    assert coverage_text(summary) == "partial (62 %, first gap at 3.41 s)"
    rows = dict(summary_rows(summary, ["q11", "q21"]))
    assert rows["F/T sensor data"] == "partial (62 %, first gap at 3.41 s)"
    assert rows["measured mean |M| My (N·m)"] == 0.25 and rows["mean |M| My (N·m)"] == 0.3
    missing = dict(measured_rows({"wrench_measured": {"status": "missing", "fraction": 0.0}}))
    assert list(missing) == ["F/T sensor data"]  # no empty metric rows
    assert coverage_text({}) == "missing (0 %)"  # a run summarised before the sensor existed
    model = np.array([0.1, 0.2, 0.3])
    meas = np.array([0.11, np.nan, np.nan])
    assert measured_or_model({"My_N_m": model, "My_meas_N_m": meas}, "My") is meas
    nothing = np.full(3, np.nan)
    assert measured_or_model({"My_N_m": model, "My_meas_N_m": nothing}, "My") is model
    assert measured_or_model({"Fz_N": model}, "Fz") is model


def test_live_charts_get_measured_then_model() -> None:
    labels = [s["label"] for s in wrench_series(("Mx", "My", "Mz"))]
    assert labels == ["Mx measured", "My measured", "Mz measured", "Mx model", "My model",
                      "Mz model"]  # fmt: skip
    buf = LiveBuffer(2, window_s=1.0, capacity=8)
    buf.append({"seq": 1, "t": 0.0, "wrench": {"My": 0.3}, "wrench_measured": {"My": 0.28}})
    row = buf.window()[-1]
    model_my, meas_my = 1 + 4 + 4, 1 + 4 + 6 + 4
    assert row[model_my] == 0.3 and row[meas_my] == 0.28
