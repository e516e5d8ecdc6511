"""Forbal-5 (the longest tabs: five joints, five pose axes) in a small window: the pinned E-STOP
stays in view at the end of the Teach tab (jog pairs, Move to) and of Results, and the
keyboard jog drives the fourth and fifth axes (pitch on W)."""

from __future__ import annotations

from typing import Any

import pytest

from tests.frontend.conftest import (
    Stack,
    click,
    focus_view,
    in_view,
    scroll_panel_to_end,
    tab,
    wait_until,
)

pytestmark = pytest.mark.timeout(2400)
ROBOT = "forbal5"
VIEWPORT = {"width": 1100, "height": 650}


def test_estop_in_view_in_long_tabs_and_keyboard_pitch(stack: Stack, operator: Any) -> None:
    page = operator
    estop = page.get_by_role("button", name="E-STOP", exact=True)
    tab(page, "Teach")
    for name in ("yaw +", "y −"):
        assert page.get_by_role("button", name=name, exact=True).count() == 1
    # The pairs sit side by side: one row per axis.
    a = page.get_by_role("button", name="pitch −", exact=True).bounding_box()
    b = page.get_by_role("button", name="pitch +", exact=True).bounding_box()
    assert abs(a["y"] - b["y"]) < 2 and b["x"] > a["x"] + a["width"] / 2
    # The pinned bar, floating in the 3D view, lies over none of the control panel's buttons
    # (in this narrow window the live plots' column makes room for it).
    for name in ("pitch −", "yaw −", "yaw +"):
        button = page.get_by_role("button", name=name, exact=True)
        button.scroll_into_view_if_needed()
        wait_until(lambda b=button: in_view(page, b), 30.0, f"{name} uncovered")
    scroll_panel_to_end(page, "Freedrive (hand guiding)")
    assert in_view(page, estop)
    tab(page, "Results")
    scroll_panel_to_end(page, "Experiments")
    assert in_view(page, estop)
    # Keyboard jog in the 3D view: W holds pitch +.
    tab(page, "Teach")
    pitch0 = stack.api.state()["pose"][3]
    focus_view(page)
    page.keyboard.down("w")
    wait_until(lambda: stack.api.state()["pose"][3] > pitch0 + 0.02, 60.0, "pitch to grow")
    page.keyboard.up("w")
    wait_until(lambda: stack.api.state()["mode"] == "idle", 15.0, "the jog to stop")
    # Esc is E-STOP here too.
    page.keyboard.press("Escape")
    wait_until(lambda: stack.api.state()["mode"] == "estop", 30.0, "e-stop")
    # Its notice stays until reset, inside the 3D view: the tabs stay free to reach Reset.
    page.get_by_text("The arm is stopped.").first.wait_for()
    status = page.get_by_role("tab", name="Status", exact=True)
    wait_until(lambda: in_view(page, status), 30.0, "the Status tab uncovered")
    tab(page, "Status")
    click(page, "Reset (after E-STOP / fault)")
    wait_until(lambda: stack.api.state()["mode"] == "idle", 30.0, "reset")
