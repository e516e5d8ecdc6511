"""HTTP and websocket routes, and what they share: the :class:`Services` of a running server and
the access dependencies.

Every route module exposes ``router`` (a :class:`fastapi.APIRouter`); :data:`ROUTERS` lists them
in the order ``/docs`` shows them. Handlers that call the controller or the store are plain
``def`` functions, so FastAPI runs them in its thread pool and a command that waits one control
cycle never blocks the event loop that serves the websocket viewers.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from fastapi import Depends, Request, WebSocket

from backend.config import Settings
from backend.controller import COUNTER_MASS_MODES, Controller
from backend.estimator import counter_mass_name
from backend.ft_feed import FtFeed
from backend.hub import Hub
from backend.recorder import RunRecorder
from backend.security import Access, Lease
from backend.snapshot import StateSnapshot
from backend.store import Store
from forbal_core.drivers.base import Driver
from forbal_core.dynamics import CounterMassSpec
from forbal_core.robot import Robot

if TYPE_CHECKING:
    from fastapi import APIRouter

#: Modes in which the counter-mass configuration may change (the arm is not being moved by a
#: motion generator, so a change of the physics cannot upset a planned motion).


@dataclass
class Services:
    """Everything a request handler needs; built by the app's lifespan (``backend.main``).

    Attributes:
        settings: The server settings.
        robot: The robot model.
        driver: The driver (owned by the controller loop).
        controller: The controller.
        store: The database.
        recorder: The run recorder (writer thread).
        access: Token and lease checks.
        hub: Latest-value fan-out of the snapshots to the websocket clients.
        started_monotonic: ``time.monotonic()`` at start-up.
        counter_masses: The counter-mass configuration of the model (and of the simulated arm).
        run_lock: Serialises run starts and counter-mass changes.
        ft: The base force/torque sensor, or None.
    """

    settings: Settings
    robot: Robot
    driver: Driver
    controller: Controller
    store: Store
    recorder: RunRecorder
    access: Access
    hub: Hub
    started_monotonic: float = field(default_factory=time.monotonic)
    counter_masses: CounterMassSpec = None
    run_lock: threading.Lock = field(default_factory=threading.Lock)
    ft: FtFeed | None = None

    def snapshot(self) -> StateSnapshot:
        """The controller's latest snapshot."""
        return self.controller.snapshot()

    @property
    def counter_masses_name(self) -> str:
        """Display name of the current configuration (``none``, a set name or ``custom``)."""
        return counter_mass_name(self.robot, self.counter_masses)

    @property
    def physics_switchable(self) -> bool:
        """True if the driver's physical counter masses can be switched (the simulator)."""
        return callable(getattr(self.driver, "set_counter_masses", None))

    def set_counter_masses(self, config: CounterMassSpec) -> dict[str, Any]:
        """Switch the model's (and on the simulator, the arm's) counter-mass configuration.

        The simulated arm's physics follow at once; the model used for ``tau_model`` and the
        wrench is replaced by one of the new configuration. On hardware only the model changes:
        the rings are mounted by hand, the setting tells the model what is mounted.

        Raises:
            RobotConfigError: Unknown set name, link or a mass outside [0, 20] kg.
            ControllerStateError: The arm is jogging, moving or running.
        """
        masses = self.robot.counter_mass_set(config)  # validates (RobotConfigError)
        self.controller.set_counter_masses(config, allowed_modes=COUNTER_MASS_MODES)
        self.counter_masses = config
        return counter_masses_out(self, masses)


def counter_masses_out(svc: Services, masses: dict[str, float] | None = None) -> dict[str, Any]:
    """The counter-mass state as JSON."""
    kg = masses if masses is not None else svc.robot.counter_mass_set(svc.counter_masses)
    return {
        "config": svc.counter_masses_name,
        "masses_kg": kg,
        "total_kg": float(np.sum(list(kg.values()))),
        "physics": svc.physics_switchable,
        "sets": {"none": svc.robot.counter_mass_set("none")}
        | {name: svc.robot.counter_mass_set(name) for name in svc.robot.counter_masses.sets},
        "default": svc.robot.counter_masses.default,
    }


def services(request: Request) -> Services:
    """The services of the app serving ``request`` (a FastAPI dependency)."""
    svc: Services = request.app.state.services
    return svc


#: A handler parameter that receives the :class:`Services`.
Svc = Annotated[Services, Depends(services)]


def ws_services(websocket: WebSocket) -> Services:
    """The services of the app serving a websocket."""
    svc: Services = websocket.app.state.services
    return svc


def require_operator(request: Request) -> None:
    """Dependency: the operator token (when one is configured)."""
    services(request).access.require_operator(request)


def require_control(request: Request) -> Lease:
    """Dependency: the operator token and the control lease (renewed)."""
    return services(request).access.require_control(request)


def require_estop(request: Request) -> None:
    """Dependency: e-stop access (token or loopback peer; no lease)."""
    services(request).access.require_estop(request)


def routers() -> list[APIRouter]:
    """Every router, in the order ``/docs`` lists them."""
    from backend.routes import (
        balance,
        driver,
        experiments,
        ft,
        health,
        jog,
        programs,
        robot,
        runs,
        ws,
    )

    return [
        health.router,
        driver.router,
        robot.router,
        jog.router,
        programs.router,
        runs.router,
        experiments.router,
        balance.router,
        ft.router,
        ws.router,
    ]
