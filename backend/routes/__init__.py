"""HTTP and websocket routes and the dependencies they share: the :class:`Services` of a running
server (built in ``backend.main``, defined in ``backend.services``) and the access checks.

Every route module exposes ``router`` (a :class:`fastapi.APIRouter`); :data:`ROUTERS` lists them
in the order ``/docs`` shows them. Handlers that call the controller or the store are plain
``def`` functions, so FastAPI runs them in its thread pool and a command that waits one control
cycle never blocks the event loop that serves the websocket viewers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from fastapi import Depends, Request, WebSocket

from backend.security import Lease
from backend.services import Services

if TYPE_CHECKING:
    from fastapi import APIRouter

__all__ = ["Services", "Svc", "counter_masses_out", "routers", "services"]


def counter_masses_out(svc: Services, masses: dict[str, float] | None = None) -> dict[str, Any]:
    """The counter-mass state as JSON (``backend.counter_masses.CounterMassState`` owns it)."""
    return svc.masses.to_json(masses)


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
