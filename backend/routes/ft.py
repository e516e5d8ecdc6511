"""``/api/ft``: the base force/torque sensor: status, bias, the paper's two-step calibration.

The calibration is a guided procedure (the console walks the operator through it):

1. ``POST /api/ft/calibrate {"step": 1}`` with the arm lifted off the sensor (the simulated
   sensor lifts it for the averaging window): the mean Fz becomes the Fz offset.
2. ``POST /api/ft/calibrate {"step": 2}`` with the arm at the nominal pose: the means of Fx,
   Fy, Mx, My, Mz become their offsets (the joint angles are stored with them).

Offsets are subtracted from every measured sample (snapshots, recorded runs) and stored in the
data directory; ``DELETE /api/ft/calibration`` forgets them. None of this touches the control
loop: the averaging runs on the sensor's reader side while the arm keeps its rate.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from backend.ft_feed import FtFeed
from backend.routes import Services, Svc, require_control
from backend.store import NotFoundError

router = APIRouter(tags=["ft"])

#: What the console shows for each step.
STEPS = (
    {
        "step": 1,
        "title": "Fz without the arm",
        "instruction": "Lift the arm off the sensor (in simulation it is lifted for you), keep "
        "the sensor still, then take step 1: the mean Fz becomes its offset.",
    },
    {
        "step": 2,
        "title": "Other axes at the nominal pose",
        "instruction": "Mount the arm and hold it at the nominal pose, torque on, no motion, "
        "then take step 2: the means of Fx, Fy, Mx, My, Mz become their offsets.",
    },
)


class BiasRequest(BaseModel):
    """``POST /api/ft/bias``: the sensor's own tare on (present reading = zero) or off."""

    model_config = ConfigDict(extra="forbid")
    on: bool = True


class CalibrateRequest(BaseModel):
    """``POST /api/ft/calibrate``: one calibration step."""

    model_config = ConfigDict(extra="forbid")
    step: int = Field(ge=1, le=2, description="1: arm off the sensor; 2: nominal pose")
    window_s: float = Field(default=1.0, ge=0.1, le=10.0, description="averaging window, s")


def _feed(svc: Services) -> FtFeed:
    if svc.ft is None:
        raise NotFoundError(
            "no force/torque sensor configured (start the server with --ft-port DEV or sim)",
            value=svc.settings.ft_port,
            where="ft_port",
        )
    return svc.ft


def _out(svc: Services) -> dict[str, Any]:
    if svc.ft is None:
        return {"present": False, "port": svc.settings.ft_port, "steps": list(STEPS)}
    return svc.ft.info() | {"steps": list(STEPS)}


@router.get("/api/ft")
def ft_status(svc: Svc) -> dict[str, Any]:
    """Model, serial, firmware, rate, filter, bias offsets and calibration, overloads, the last
    sample's age, damaged-packet rate and active faults; ``present`` is false without one."""
    return _out(svc)


@router.post("/api/ft/bias", dependencies=[Depends(require_control)])
def ft_bias(body: BiasRequest, svc: Svc) -> dict[str, Any]:
    """The sensor-side bias (tare): on makes the present reading the zero, off restores the
    factory zero. Prefer the calibration for measurements: it keeps the arm's weight in Fz."""
    _feed(svc).bias(body.on)
    return _out(svc)


@router.post("/api/ft/calibrate", dependencies=[Depends(require_control)])
async def ft_calibrate(body: CalibrateRequest, svc: Svc) -> dict[str, Any]:
    """Take one step of the paper's calibration (see the module docstring); returns the
    status with the new offsets. 409 when the sensor delivers no data."""
    feed = _feed(svc)
    snap = svc.snapshot()
    pose = dict(zip(snap.joint_names, (float(x) for x in snap.q.tolist()), strict=True))
    await run_in_threadpool(feed.calibrate, body.step, window_s=body.window_s, pose=pose)
    return _out(svc)


@router.delete("/api/ft/calibration", dependencies=[Depends(require_control)])
def ft_calibration_reset(svc: Svc) -> dict[str, Any]:
    """Forget the calibration offsets."""
    _feed(svc).reset_calibration()
    return _out(svc)


@router.post("/api/ft/reconnect", dependencies=[Depends(require_control)])
async def ft_reconnect(svc: Svc) -> dict[str, Any]:
    """Reopen the sensor after a fault (cable back in); a failure is reported in the status."""
    await run_in_threadpool(_feed(svc).restart)
    return _out(svc)
