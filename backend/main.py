"""The FastAPI application: :func:`create_app` wires robot, driver, store, recorder and
controller together for the lifetime of the server.

Start-up (the app's lifespan): load the robot model, open the store in the data directory (runs a
crashed process left running are marked ``aborted``), start the run recorder, create the driver
(``sim`` by default) and the controller, and start the control loop (a driver that fails to
connect leaves the loop in ``fault`` mode, so the API still answers and ``POST /api/reset``
retries). Shut-down: stop the loop (an active run ends ``aborted``, its samples kept), flush the
recorder, close the store.
"""

from __future__ import annotations

import json
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.config import Settings, SettingsError
from backend.controller import Controller
from backend.errors import PayloadTooLarge, install_error_handlers
from backend.ft_feed import FtFeed, hardware_feed, simulated_feed
from backend.http_guard import HttpGuard
from backend.hub import Hub
from backend.recorder import RunRecorder
from backend.routes import Services, routers
from backend.security import Access
from backend.store import Store
from forbal_core.drivers.base import Driver, make_driver
from forbal_core.drivers.sim import SimDriver
from forbal_core.robot import Robot, load_robot

log = logging.getLogger("backend")

API_DESCRIPTION = """\
The Forbal backend owns the arm: every operator action is one of these calls, used alike by the
viser console and by scripts. SI units throughout (m, rad, s, N, N*m). Watching (GET and the
`/ws/state` stream) is open; commands need the operator token when one is configured and the
control lease (`POST /api/control/acquire`, header `X-Forbal-Lease`) when they move the arm.
Errors: `{"error": {"type", "message", "value", "allowed", "where"}}` with a 4xx status.
See docs/api.md.
"""


class BodySizeLimit:
    """Refuse request bodies over ``max_bytes`` with 413 (checked from ``Content-Length`` before
    reading, and counted while reading for chunked bodies)."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    def _error(self, size: str) -> PayloadTooLarge:
        return PayloadTooLarge(
            f"request body of {size} bytes is over the cap of {self.max_bytes} bytes",
            value=size,
            allowed=self.max_bytes,
            where="body",
        )

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers") or [])
        length = headers.get(b"content-length")
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            body = json.dumps({"error": self._error(length.decode()).to_dict()}).encode()
            await send(
                {
                    "type": "http.response.start",
                    "status": 413,
                    "headers": [
                        (b"content-type", b"application/json"),
                        (b"content-length", str(len(body)).encode()),
                        (b"connection", b"close"),
                    ],
                }
            )
            await send({"type": "http.response.body", "body": body})
            return
        seen = 0

        async def limited() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    # An HTTPException is passed through FastAPI's body parsing unchanged.
                    raise HTTPException(413, detail=self._error(f"> {self.max_bytes}").to_dict())
            return message

        await self.app(scope, limited, send)


def build_driver(robot: Robot, settings: Settings) -> Driver:
    """The driver chosen by the settings (``sim``: real-time simulator with the start-up
    counter masses; ``dynamixel``: the bus on ``serial_port``)."""
    options: dict[str, Any]
    if settings.driver == "sim":
        options = {"counter_masses": settings.counter_masses, "realtime": True}
    else:
        options = {
            "port": settings.serial_port,
            "baud": settings.baud,  # None: the robot file's [bus] baud
            "watchdog_ms": settings.bus_watchdog_ms,
        }
    return make_driver(robot, settings.driver, **options)


def build_ft(settings: Settings, driver: Driver) -> FtFeed | None:
    """The base F/T sensor the settings choose (started; a failing sensor is reported by the
    feed and never stops the arm), or None."""
    choice = settings.ft_port
    if choice == "off" or (choice == "auto" and not isinstance(driver, SimDriver)):
        return None
    options = {
        "cutoff_hz": settings.ft_cutoff_hz or None,
        "rate_hz": settings.ft_rate_hz,
        "calibration_path": settings.data_dir / "ft_calibration.json",
    }
    if choice in ("auto", "sim"):
        if not isinstance(driver, SimDriver):
            raise SettingsError("ft_port 'sim' needs the sim driver (the arm it weighs)")
        feed = simulated_feed(driver, **options)
    else:
        feed = hardware_feed(choice, baud=settings.ft_baud, model=settings.ft_model, **options)
    feed.start()
    return feed


def start_services(settings: Settings, robot: Robot) -> Services:
    """Open the store and recorder, create driver and controller and start the loop."""
    store = Store(settings.data_dir)
    try:
        recorder = RunRecorder(store.path)
    except BaseException:
        store.close()
        raise
    driver = build_driver(robot, settings)
    # A rate the bus cannot carry would overrun every cycle (and stretch every run): run at
    # what it carries and say so (115200 baud caps Forbal-5 near 57 Hz).
    rate_hz, rate_note = driver.carried_rate(settings.rate_hz)
    if rate_note is not None:
        log.warning("%s", rate_note)
    ft = build_ft(settings, driver)
    controller = Controller(
        robot,
        driver,
        rate_hz=rate_hz,
        recorder=recorder,
        estop_torque_off=settings.estop_torque_off,
        counter_masses=settings.counter_masses,
        jog_timeout_s=settings.jog_timeout_s,
        ft=ft,
    )
    controller.start()
    log.info(
        "forbal backend: %s on %s driver, loop %g Hz, data %s, mode %s",
        robot.name,
        settings.driver,
        rate_hz,
        store.path,
        controller.snapshot().mode,
    )
    return Services(
        settings=settings,
        robot=robot,
        driver=driver,
        controller=controller,
        store=store,
        recorder=recorder,
        access=Access(settings),
        hub=Hub(controller, default_rate_hz=min(settings.ws_default_rate_hz, rate_hz)),
        counter_masses=settings.counter_masses,
        ft=ft,
    )


def stop_services(svc: Services) -> None:
    """Stop the loop (aborting a run), flush the recorder, close the store."""
    try:
        svc.controller.stop()
    finally:
        try:
            svc.recorder.close()
        finally:
            try:
                svc.store.close()
            finally:
                if svc.ft is not None:
                    svc.ft.stop()


def create_app(settings: Settings | None = None) -> FastAPI:
    """The backend application.

    Args:
        settings: Server settings (default: from the ``FORBAL_*`` environment).

    Raises:
        SettingsError: Bad settings (e.g. a non-loopback host without a token).
        RobotConfigError: The robot file cannot be loaded (checked here, before serving).
    """
    settings = settings or Settings.load()
    robot = load_robot(settings.robot)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        svc = start_services(settings, robot)
        app.state.services = svc
        try:
            yield
        finally:
            stop_services(svc)

    app = FastAPI(
        title="Forbal backend",
        version="0.1.0",
        description=API_DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    install_error_handlers(app)
    for router in routers():
        app.include_router(router)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(HttpGuard, settings=settings)  # outermost: before anything is read
    return app
