"""The base F/T sensor in the browser against a real backend (the simulated arm's simulated
sensor): the Sensor tab shows it live, the paper's two-step calibration taken from its buttons
is stored by the backend, and the live charts plot measured against model."""

from __future__ import annotations

from typing import Any

from tests.frontend.conftest import Stack, click, front, tab, wait_text, wait_until


def test_sensor_tab_calibration_and_live_charts(stack: Stack, operator: Any) -> None:
    page = operator
    assert stack.api.request("GET", "/api/ft").json()["calibrated"] is False
    tab(page, "Sensor")
    wait_text(page, "RFT40-SA01 (simulated)")  # the details from GET /api/ft
    wait_text(page, "not calibrated")  # the live line from the snapshots
    wait_text(page, "sample age")
    click(page, "Step 1: Fz without the arm")
    wait_until(
        lambda: stack.api.request("GET", "/api/ft").json()["calibration"]["step1"] is not None,
        60.0,
        "step 1 stored",
    )
    click(page, "Step 2: other axes at the nominal pose")
    wait_until(
        lambda: stack.api.request("GET", "/api/ft").json()["calibrated"] is True,
        60.0,
        "both steps stored",
    )
    wait_text(page, " · calibrated")  # the snapshots say so too
    info = stack.api.request("GET", "/api/ft").json()
    assert info["calibration"]["step2"]["pose"] is not None
    # after the calibration the measured Fz is the arm's weight: what the model says
    state = stack.api.request("GET", "/api/state").json()
    fz_meas, fz_model = state["wrench_measured"]["Fz"], state["wrench"]["Fz"]
    assert fz_meas is not None and abs(fz_meas - fz_model) < 0.05 * abs(fz_model)
    front(page)
    wait_text(page, "Base reaction moments: measured vs model")
    wait_text(page, "My measured")
    wait_text(page, "My model")
    click(page, "Forget calibration")
    wait_until(
        lambda: stack.api.request("GET", "/api/ft").json()["calibrated"] is False,
        60.0,
        "the calibration forgotten",
    )
