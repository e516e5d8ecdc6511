"""One browser tab of the console: its own lease identity, program draft, waypoint layer, GUI.

Every tab sees the same live arm (the shared scene of :class:`~frontend.main.ConsoleApp`); what
a tab edits (its program draft, the selected waypoint, the ghost arm, the planned path) is its
own. Each tab is its own control client: it acquires the backend's control lease under its own
name (``console tab <n> (<host>)``), so "who holds control" is per tab and a viewer tab's
commands are refused by the backend (403 naming the holder).
"""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
import viser

from frontend.client import BackendClient, BackendError
from frontend.draft import ProgramDraft
from frontend.panels.balance import BalancePanel
from frontend.panels.ft import FtPanel
from frontend.panels.jog import JogPanel
from frontend.panels.program import ProgramPanel
from frontend.panels.results import ResultsPanel
from frontend.panels.run import RunPanel
from frontend.panels.status import Header, StatusPanel
from frontend.panels.teach import TeachPanel
from frontend.plots import LivePlots
from frontend.waypoints import WaypointScene

if TYPE_CHECKING:
    from frontend.main import ConsoleApp

log = logging.getLogger(__name__)
T = TypeVar("T")

#: The lease is renewed this often while the tab holds control, s (the backend's timeout is
#: 10 s by default).
RENEW_INTERVAL_S = 3.0


class Session:
    """The state and GUI of one connected browser tab.

    Args:
        app: The console.
        client: The tab's viser client handle.
    """

    def __init__(self, app: ConsoleApp, client: viser.ClientHandle) -> None:
        self.app = app
        self.client = client
        self.robot = app.robot
        self.name = f"console tab {client.client_id} ({socket.gethostname()})"
        self.api: BackendClient = app.api.with_lease(self.name)
        self.lock = threading.RLock()
        self.draft: ProgramDraft | None = None
        self.click_adds = False
        self._last_renew = 0.0
        self._closed = False
        self.scene = WaypointScene(
            client.scene,
            app.robot,
            outline_xz=app.outline_xz,
            on_edit=lambda i: self.draft_changed(structural=False),
            on_select=self._selected,
            lock=self.lock,
        )
        client.scene.on_click()(self._scene_click)
        self._build_gui()

    # ---------------------------------------------------------------------------- GUI
    def _build_gui(self) -> None:
        gui = self.client.gui
        gui.configure_theme(
            control_width="large",
            show_share_button=False,
            show_logo=False,
            brand_color=(40, 90, 160),
        )
        self.header = Header(self, gui)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Status"):
            self.status = StatusPanel(self, gui)
        with tabs.add_tab("Jog"):
            self.jog = JogPanel(self, gui)
        with tabs.add_tab("Teach"):
            self.teach = TeachPanel(self, gui)
        with tabs.add_tab("Program"):
            self.program = ProgramPanel(self, gui)
        with tabs.add_tab("Run"):
            self.run = RunPanel(self, gui)
        with tabs.add_tab("Results"):
            self.results = ResultsPanel(self, gui)
        with tabs.add_tab("Sensor"):
            self.ft = FtPanel(self, gui)
        panel = gui.add_panel()
        with panel.add_tab("Live plots"):
            self.plots = LivePlots(gui, self.robot.joint_names)
        with panel.add_tab("Balance"):
            self.balance = BalancePanel(self, gui)
        panel.dock_left()
        panel.set_width(470)
        self.panels = (
            self.header,
            self.status,
            self.jog,
            self.teach,
            self.program,
            self.run,
            self.results,
            self.ft,
            self.balance,
        )

    # ------------------------------------------------------------------------ helpers
    def notify(self, title: str, body: str, *, error: bool = False) -> None:
        """A notification in this tab only."""
        if self._closed:
            return
        self.client.add_notification(
            title,
            body,
            auto_close_seconds=None if error else 4.0,
            color="red" if error else "teal",
            with_close_button=True,
        )

    def call(self, what: str, fn: Callable[..., T], *args: Any, **kw: Any) -> T | None:
        """Call the API; on a refusal notify ``what`` failed with the backend's reason."""
        try:
            return fn(*args, **kw)
        except BackendError as exc:
            if exc.status == 403 and self.api.lease_id is None and "viewer" not in exc.message:
                msg = f"{exc.describe()} (take control in the Status tab first)"
            else:
                msg = exc.describe()
            self.notify(f"{what} refused", msg, error=True)
            return None

    def act(self, what: str, fn: Callable[..., Any], *args: Any, **kw: Any) -> None:
        """:meth:`call` for a button: the result is not needed."""
        self.call(what, fn, *args, **kw)

    @property
    def holder_name(self) -> str | None:
        """Name of the client holding control (polled by the app), or None."""
        ctl = self.app.control_state
        holder = ctl.get("holder") if ctl else None
        return str(holder["client_name"]) if holder else None

    @property
    def has_control(self) -> bool:
        """True if this tab holds the control lease."""
        return self.api.lease_id is not None and self.holder_name == self.name

    def take_control(self) -> None:
        """Acquire the lease (taking it over from another holder)."""
        # The lease id, not the name, identifies the holder: a tab that lost its id (the
        # backend restarted its lease table, a reconnect) takes over even from its own name.
        holder = self.holder_name
        takeover = holder is not None and (holder != self.name or self.api.lease_id is None)
        if self.call("Take control", self.api.acquire, takeover=takeover) is not None:
            self._last_renew = time.monotonic()
            self.app.poll_control()
            self.notify("Control", "This tab now controls the arm.")

    def release_control(self) -> None:
        """Give the lease back."""
        self.call("Release control", self.api.release)
        self.app.poll_control()

    # ---------------------------------------------------------------------------- draft
    def open_draft(self, draft: ProgramDraft | None) -> None:
        """Edit ``draft`` in this tab (None: nothing)."""
        with self.lock:
            self.draft = draft
            self.scene.set_draft(draft)
        self.draft_changed(structural=True, replan=False)

    def draft_changed(self, *, structural: bool = True, replan: bool = True) -> None:
        """Refresh the scene and panels after the draft changed."""
        if structural and replan:
            self.scene.refresh()
        self.teach.refresh_list()
        self.program.refresh_draft()

    def _selected(self, index: int | None) -> None:
        self.teach.show_selected(index)

    def current_values(self, space: str) -> tuple[float, ...] | None:
        """The arm's current pose (task) or joint angles (joint) from the stream."""
        snap = self.app.stream.latest
        if snap is None:
            return None
        vals = snap.get("pose" if space == "task" else "q") or []
        if not vals or any(v is None for v in vals):
            return None
        return tuple(float(v) for v in vals)

    def _scene_click(self, event: Any) -> None:
        if not self.click_adds or self.draft is None:
            return
        o = np.asarray(event.ray_origin, dtype=float)
        d = np.asarray(event.ray_direction, dtype=float)
        q = (self.app.stream.latest or {}).get("q") or [0.0]
        azimuth = float(q[0] or 0.0) if self.robot.is_spatial else 0.0
        n = np.array([-np.sin(azimuth), np.cos(azimuth), 0.0])  # the arm plane's normal
        den = float(d @ n)
        if abs(den) < 1e-9:
            return
        s = -float(o @ n) / den
        if s <= 0:
            return
        with self.lock:
            idx = self.scene.add_at_scene_point(o + s * d, t_s=self.teach.next_time())
        if idx is not None:
            self.draft_changed(structural=False)

    # ------------------------------------------------------------------------- periodic
    def tick(self, snap: dict[str, Any] | None) -> None:
        """Refresh the panels (a few times per second) and renew the lease while held."""
        if self._closed:
            return
        now = time.monotonic()
        if self.api.lease_id is not None and now - self._last_renew > RENEW_INTERVAL_S:
            self._last_renew = now
            try:
                self.api.renew()
            except BackendError as exc:
                if exc.status == 403:
                    self.api.lease_id = None
                    self.notify("Control lost", exc.describe(), error=True)
        for p in self.panels:
            try:
                p.update(snap)
            except Exception:  # a display bug must not stop the other panels
                log.exception("panel update failed")

    def close(self) -> None:
        """The tab went away: give control back."""
        self._closed = True
        if self.api.lease_id is not None:
            with contextlib.suppress(BackendError):
                self.api.release()
