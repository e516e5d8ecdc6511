"""The Jog tab: per-joint and per-axis -/+ buttons, step or continuous while held, and Move-to.

*Step* mode: a click moves by the step size (``POST /api/jog`` with ``step``). *Hold* mode: while
a button is held it sends a velocity jog at 10 Hz (``velocity``); the backend stops the jog by
itself 0.25 s after the last one, so releasing the button (or losing the connection) stops the
arm. Joints and pitch/yaw are shown in degrees, positions in mm; the API gets SI.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import viser

from frontend.panels import assign, axis_unit

if TYPE_CHECKING:
    from frontend.session import Session

#: Rate of the velocity jogs sent while a button is held, Hz.
HOLD_RATE_HZ = 10.0


class JogPanel:
    """Jog and Move-to controls of one tab."""

    def __init__(self, session: Session, gui: viser.GuiApi) -> None:
        self.s = session
        robot = session.robot
        self.mode = gui.add_dropdown("Mode", ("Step", "Hold (continuous)"), initial_value="Step")
        self.step_deg = gui.add_slider("Step (deg)", min=0.5, max=30.0, step=0.5, initial_value=5.0)
        self.step_mm = gui.add_slider("Step (mm)", min=1.0, max=50.0, step=1.0, initial_value=10.0)
        self.speed_deg = gui.add_slider(
            "Speed (deg/s)", min=5.0, max=90.0, step=5.0, initial_value=30.0
        )
        self.speed_mm = gui.add_slider(
            "Speed (mm/s)", min=5.0, max=150.0, step=5.0, initial_value=40.0
        )
        with gui.add_folder("Joints"):
            for j in robot.joint_names:
                self._buttons(gui, "joint", j)
        with gui.add_folder("Cartesian"):
            for a in robot.pose_axes:
                self._buttons(gui, "cartesian", a)
        with gui.add_folder("Move to", expand_by_default=False):
            self.q_inputs = [
                gui.add_number(f"{j} (deg)", initial_value=0.0, step=0.1) for j in robot.joint_names
            ]
            gui.add_button("Move to joints").on_click(lambda _e: self._move_joints())
            self.pose_inputs = [
                gui.add_number(f"{a} ({axis_unit(a)[0]})", initial_value=0.0, step=0.1)
                for a in robot.pose_axes
            ]
            gui.add_button("Move to pose").on_click(lambda _e: self._move_pose())
            self.speed_scale = gui.add_slider(
                "Speed scale", min=0.1, max=2.0, step=0.1, initial_value=1.0
            )
            gui.add_button("Fill in the current position").on_click(lambda _e: self.fill_current())

    def _buttons(self, gui: viser.GuiApi, space: str, axis: str) -> None:
        for sign, label in ((-1.0, "−"), (1.0, "+")):
            b = gui.add_button(f"{axis} {label}", hint=f"jog {axis} {label}")
            step, hold = self._handlers(space, axis, sign)
            b.on_click(step)
            b.on_hold(hold, callback_hz=HOLD_RATE_HZ)

    def _handlers(
        self, space: str, axis: str, sign: float
    ) -> tuple[Callable[[Any], None], Callable[[Any], None]]:
        def step(_event: Any) -> None:
            self._step(space, axis, sign)

        def hold(_event: Any) -> None:
            self._hold(space, axis, sign)

        return step, hold

    def _is_angle(self, space: str, axis: str) -> bool:
        return space == "joint" or axis in ("pitch", "yaw")

    def _step(self, space: str, axis: str, sign: float) -> None:
        if self.mode.value != "Step":
            return
        step = (
            math.radians(self.step_deg.value)
            if self._is_angle(space, axis)
            else self.step_mm.value / 1000.0
        )
        self.s.call(f"Jog {axis}", self.s.api.jog, space=space, axis=axis, step=sign * step)

    def _hold(self, space: str, axis: str, sign: float) -> None:
        if self.mode.value == "Step":
            return
        v = (
            math.radians(self.speed_deg.value)
            if self._is_angle(space, axis)
            else self.speed_mm.value / 1000.0
        )
        self.s.call(f"Jog {axis}", self.s.api.jog, space=space, axis=axis, velocity=sign * v)

    def _move_joints(self) -> None:
        q = [math.radians(float(h.value)) for h in self.q_inputs]
        self.s.call("Move", self.s.api.move, q=q, speed_scale=float(self.speed_scale.value))

    def _move_pose(self) -> None:
        pose = [
            float(h.value) / axis_unit(a)[1]
            for h, a in zip(self.pose_inputs, self.s.robot.pose_axes, strict=True)
        ]
        self.s.call("Move", self.s.api.move, pose=pose, speed_scale=float(self.speed_scale.value))

    def fill_current(self) -> None:
        """Copy the arm's current joint angles and pose into the Move-to inputs."""
        q = self.s.current_values("joint")
        p = self.s.current_values("task")
        if q is not None:
            for h, v in zip(self.q_inputs, q, strict=True):
                assign(h, round(math.degrees(v), 2))
        if p is not None:
            for h, v, a in zip(self.pose_inputs, p, self.s.robot.pose_axes, strict=True):
                assign(h, round(v * axis_unit(a)[1], 2))

    def update(self, snap: dict[str, Any] | None) -> None:
        return None
