"""The base force/torque sensor as the controller and the API see it: filtered, aligned,
calibrated, and never able to stop the arm.

:class:`FtFeed` owns an :class:`~forbal_core.drivers.ft.RftSensor` (a real port or an
emulator's pty) or, under the simulated arm, a :class:`~forbal_core.drivers.ft.simulated.
SimulatedRft` (the emulated firmware's packets from the arm's base wrench, parsed and decoded by
the driver's own code, made when the control loop polls: no thread that would cost the loop its
rate). Every packet is filtered
with a first-order low-pass (50 Hz by default, as the paper) and keeps the last seconds;
:meth:`FtFeed.at` gives the controller, once per cycle and without I/O, the filtered wrench at
the time of the joint reading (the newest sample not after it, zero-order hold) minus the
calibration offsets, or NaN when the data is missing or stale. Faults (port gone, silence,
damaged packets, overload) are reported in :meth:`FtFeed.info` and mark the data; they never
enter the controller's fault list.

Calibration, the paper's two steps: (1) without the arm on the sensor, the mean Fz becomes the
Fz offset; (2) with the arm at the nominal pose, the means of Fx, Fy, Mx, My, Mz become theirs.
The offsets are stored in ``<data_dir>/ft_calibration.json`` and loaded at start.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forbal_core.drivers.ft import FtError, FtSample, RftSensor
from forbal_core.drivers.ft.simulated import SimulatedRft
from forbal_core.drivers.sim import SimDriver
from forbal_core.errors import ForbalError

Array = NDArray[np.float64]
log = logging.getLogger(__name__)

#: Wrench component names in the order of the arrays (the sensor's Tx..Tz are Mx..Mz).
AXES = ("Fx", "Fy", "Fz", "Mx", "My", "Mz")
#: Seconds of samples kept for alignment and calibration.
KEEP_S = 3.0
#: The simulated sensor: the paper's 100 N model at its highest rate.
SIM_MODEL = "RFT40-SA01"
SIM_RATE_HZ = 200.0
#: Silence while streaming that counts as a fault, ms (100 packets at 200 Hz).
SILENT_MS = 500.0


class FtCalibrationError(ForbalError):
    """A calibration step cannot be taken (no sensor data, wrong step)."""


@dataclass(frozen=True)
class FtInfo:
    """What a snapshot says about the measured wrench.

    Attributes:
        status: ``ok``, ``stale`` (no sample within ``stale_s``), ``fault`` (see ``message``),
            ``starting`` or ``off``.
        age_ms: Age of the sample used at the cycle's time, ms (None without one).
        overload: Axes flagged overloaded in that sample.
        calibrated: True when both calibration steps have been taken.
        message: The first fault's text, if any.
    """

    status: str
    age_ms: float | None = None
    overload: tuple[str, ...] = ()
    calibrated: bool = False
    message: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        age = None if self.age_ms is None or not math.isfinite(self.age_ms) else self.age_ms
        return {
            "status": self.status,
            "age_ms": None if age is None else round(age, 2),
            "overload": list(self.overload),
            "calibrated": self.calibrated,
            "message": self.message,
        }


OFF = FtInfo(status="off")


class FtFeed:
    """The sensor, filtered, aligned and calibrated (see the module docstring).

    Args:
        sensor: The driver (not yet connected), or the simulated sensor (polled at each
            :meth:`at`, in the control loop's thread: no thread of its own).
        cutoff_hz: Software low-pass cutoff, Hz (None: unfiltered).
        stale_s: A sample older than this at the cycle's time is not used, s (generous: a
            loaded host schedules the reader late; the sample's age is in every snapshot).
        rate_hz: Output rate to set at start (None: keep the sensor's stored rate).
        calibration_path: Where the offsets are stored (None: not stored).
    """

    def __init__(
        self,
        sensor: RftSensor | SimulatedRft,
        *,
        cutoff_hz: float | None = 50.0,
        stale_s: float = 0.25,
        rate_hz: float | None = None,
        calibration_path: Path | None = None,
    ) -> None:
        self.sensor = sensor
        self.cutoff_hz = cutoff_hz
        self.stale_s = float(stale_s)
        self.rate_hz = rate_hz
        self.simulated = isinstance(sensor, SimulatedRft)
        self.calibration_path = calibration_path
        self._lock = threading.Lock()
        self._t: deque[float] = deque()
        self._seq: deque[int] = deque()
        self._raw: deque[Array] = deque()
        self._filt: deque[Array] = deque()
        self._y: Array | None = None
        self._t_last = 0.0
        self._overload_events = np.zeros(6, dtype=np.int64)
        self._over_prev = 0
        self._error: str | None = None
        self._started = False
        self.offsets = np.zeros(6)
        self.calibration: dict[str, Any] = {"step1": None, "step2": None}
        sensor.on_sample = self._on_sample
        self._load_calibration()

    # ------------------------------------------------------------------------- lifecycle
    def start(self) -> None:
        """Connect, set the rate if asked, start output. A failure is recorded, not raised:
        the arm runs without measured wrench (``info().status == "fault"``)."""
        try:
            self.sensor.connect()
            if self.rate_hz is not None and self.sensor.rate_hz != self.rate_hz:
                self.sensor.set_rate(self.rate_hz)
            self.sensor.start()
            self._error = None
        except ForbalError as exc:
            self._error = str(exc)
            log.error("F/T sensor: %s (the arm runs without measured wrench)", exc)
        self._started = True

    def stop(self) -> None:
        """Stop output and close the port."""
        self.sensor.close()

    def restart(self) -> None:
        """Reconnect after a fault (port back, sensor restarted)."""
        self.sensor.close()
        self.start()

    # ------------------------------------------------------------------------- reader side
    def _on_sample(self, s: FtSample) -> None:
        """Reader thread: low-pass every packet, keep the last :data:`KEEP_S` seconds."""
        x = s.wrench
        if self._y is None or self.cutoff_hz is None:
            y = x
        else:
            rate = self.sensor.rate_hz or 0.0
            dt = 1.0 / rate if rate > 0 else max(s.t_s - self._t_last, 0.0)
            alpha = 1.0 - math.exp(-2.0 * math.pi * self.cutoff_hz * dt)
            y = self._y + alpha * (x - self._y)
        self._y = y
        self._t_last = s.t_s
        rising = s.overload & ~self._over_prev
        self._over_prev = s.overload
        with self._lock:
            self._t.append(s.t_s)
            self._seq.append(s.seq)
            self._raw.append(x)
            self._filt.append(y)
            while self._t and self._t[0] < s.t_s - KEEP_S:
                self._t.popleft()
                self._seq.popleft()
                self._raw.popleft()
                self._filt.popleft()
            if rising:
                for k in range(6):
                    if rising & (1 << (5 - k)):
                        self._overload_events[k] += 1

    # ------------------------------------------------------------------------- control side
    def at(self, t_s: float) -> tuple[Array, FtInfo]:
        """The calibrated, filtered wrench ``(6,)`` at host time ``t_s`` (monotonic) and its
        info; NaN when no sample is within ``stale_s`` before ``t_s`` or the sensor faults.
        Cheap and without I/O: called once per control cycle."""
        nan = np.full(6, np.nan)
        if not self._started:
            return nan, OFF
        if isinstance(self.sensor, SimulatedRft):
            self.sensor.poll(t_s)  # this thread makes the simulated packets due by now
        calibrated = self.calibrated
        faults = self.sensor.faults()
        gone = self._error is not None or any(
            type(f).__name__ in ("FtPortGoneError", "FtSilentError") for f in faults
        )
        with self._lock:
            if not self._t:
                value, age, t_used = None, None, None
            else:
                k = len(self._t) - 1
                while k > 0 and self._t[k] > t_s:  # newest sample not after t_s
                    k -= 1
                t_used = self._t[k]
                value = self._filt[k]
                age = (t_s - t_used) * 1000.0
        message = self._error or (str(faults[0]) if faults else None)
        if value is None or age is None:
            status = "fault" if gone else "starting"
            return nan, FtInfo(status=status, calibrated=calibrated, message=message)
        overload = self.sensor.latest().overloaded if self.sensor.latest() else ()  # type: ignore[union-attr]
        if gone or abs(age) > 1000.0 * self.stale_s:
            status = "fault" if gone else "stale"
            return nan, FtInfo(status, age, overload, calibrated, message)
        status = "fault" if faults else "ok"
        return value - self.offsets, FtInfo(status, age, overload, calibrated, message)

    # ------------------------------------------------------------------------- API side
    @property
    def calibrated(self) -> bool:
        """Both calibration steps taken."""
        return (
            self.calibration.get("step1") is not None and self.calibration.get("step2") is not None
        )

    def info(self) -> dict[str, Any]:
        """Everything ``GET /api/ft`` reports."""
        s = self.sensor
        now = time.monotonic()
        latest = s.latest()
        value, fi = self.at(now)
        with self._lock:
            events = self._overload_events.tolist()
        return {
            "present": True,
            "simulated": self.simulated,
            "port": s.port,
            "baud": s.baud,
            "connected": s.connected,
            "streaming": s.streaming,
            "model": None if s.info is None else s.info.model,
            "serial": None if s.info is None else s.info.serial,
            "firmware": None if s.info is None else s.info.firmware,
            "rate_hz": s.rate_hz,
            "cutoff_hz": self.cutoff_hz,
            "packets": s.packets,
            "damaged_rate": round(s.bad_rate(), 4),
            "reader": s.reader_stats(),
            "last_sample_age_ms": None if latest is None else round(1000 * (now - latest.t_s), 2),
            "overload": list(fi.overload),
            "overload_events": dict(zip(AXES, events, strict=True)),
            "status": fi.status,
            "faults": [{"code": type(f).__name__, "message": str(f)} for f in s.faults()]
            + ([{"code": "FtError", "message": self._error}] if self._error else []),
            "offsets": dict(zip(AXES, self.offsets.tolist(), strict=True)),
            "calibration": self.calibration,
            "calibrated": self.calibrated,
            "wrench": {
                a: (float(v) if math.isfinite(v) else None)
                for a, v in zip(AXES, value, strict=True)
            },
        }

    def bias(self, on: bool) -> None:
        """The sensor's own bias (tare) on or off.

        Raises:
            FtError: The sensor is not connected or the port is gone.
        """
        self.sensor.set_bias(on)

    def mean_raw(self, window_s: float, *, from_seq: int | None = None) -> Array:
        """Mean unfiltered wrench of the next ``window_s`` seconds of packets (waits for them;
        counted in packets at the output rate, so a late reader does not shorten the window).

        Args:
            window_s: Averaging window, s.
            from_seq: First packet to use (default: the next one to arrive).

        Raises:
            FtCalibrationError: Fewer than 5 packets came within ``4 window_s + 2`` s.
        """
        first = self.sensor.packets if from_seq is None else from_seq
        rate = self.sensor.rate_hz or 100.0
        want = max(5, round(window_s * rate))
        deadline = time.monotonic() + 4 * window_s + 2.0
        got: list[Array] = []
        while time.monotonic() < deadline:
            with self._lock:
                got = [r for q, r in zip(self._seq, self._raw, strict=True) if q >= first]
            if len(got) >= want:
                break
            time.sleep(0.02)
        if len(got) < 5:
            raise FtCalibrationError(
                f"F/T calibration: only {len(got)} packets in {4 * window_s + 2:g} s (need "
                ">= 5); is the sensor streaming?",
                value=len(got),
                allowed=">= 5",
                where="ft",
            )
        return np.mean(np.asarray(got[:want]), axis=0)

    def calibrate(
        self, step: int, *, window_s: float = 1.0, pose: dict[str, float] | None = None
    ) -> dict[str, Any]:
        """Take one step of the paper's calibration and store the offsets.

        Args:
            step: 1: the arm is off the sensor (the simulated sensor lifts it for the window);
                the mean Fz becomes the Fz offset. 2: the arm at the nominal pose; the means
                of Fx, Fy, Mx, My, Mz become their offsets.
            window_s: Averaging window, s.
            pose: Joint angles at step 2 (recorded with the offsets).

        Raises:
            FtCalibrationError: Bad step or no data.
        """
        if step not in (1, 2):
            raise FtCalibrationError(
                f"calibration step {step}: want 1 (arm off) or 2 (nominal pose)",
                value=step,
                allowed=[1, 2],
                where="step",
            )
        sim = self.sensor if isinstance(self.sensor, SimulatedRft) else None
        if sim is not None and step == 1:
            sim.core.arm_mounted = False  # the simulated arm is lifted for the window
        try:
            mean = self.mean_raw(window_s)
        finally:
            if sim is not None:
                sim.core.arm_mounted = True
        offsets = self.offsets.copy()
        if step == 1:
            offsets[2] = mean[2]
        else:
            offsets[[0, 1, 3, 4, 5]] = mean[[0, 1, 3, 4, 5]]
        record = {
            "mean": dict(zip(AXES, mean.tolist(), strict=True)),
            "window_s": window_s,
            "time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        if step == 2:
            record["pose"] = pose
        self.offsets = offsets
        self.calibration[f"step{step}"] = record
        self._save_calibration()
        return self.info()

    def reset_calibration(self) -> dict[str, Any]:
        """Forget the offsets (zero) and both steps."""
        self.offsets = np.zeros(6)
        self.calibration = {"step1": None, "step2": None}
        self._save_calibration()
        return self.info()

    def _save_calibration(self) -> None:
        if self.calibration_path is None:
            return
        data = {
            "offsets": dict(zip(AXES, self.offsets.tolist(), strict=True)),
            "calibration": self.calibration,
            "simulated": self.simulated,
        }
        tmp = self.calibration_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(self.calibration_path)

    def _load_calibration(self) -> None:
        path = self.calibration_path
        if path is None or not path.exists():
            return
        try:
            data = json.loads(path.read_text())
            if bool(data.get("simulated")) != self.simulated:
                return  # a simulated sensor's offsets are not the real one's
            self.offsets = np.array([float(data["offsets"][a]) for a in AXES])
            self.calibration = dict(data["calibration"])
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("F/T calibration %s not loaded: %s", path, exc)


def simulated_feed(driver: SimDriver, **options: Any) -> FtFeed:
    """The simulated sensor under the simulated arm: packets made by the emulated firmware
    from the arm's base wrench and decoded by the driver's own reader, polled by the control
    loop (:class:`~forbal_core.drivers.ft.simulated.SimulatedRft`)."""
    sensor = SimulatedRft(
        lambda: driver.base_wrench(wait=False)[1], model=SIM_MODEL, rate_hz=SIM_RATE_HZ
    )
    return FtFeed(sensor, **options)


def hardware_feed(port: str, *, baud: int, model: str | None = None, **options: Any) -> FtFeed:
    """The sensor on a serial port (or an emulator's pty link)."""
    return FtFeed(RftSensor(port, baud=baud, model=model, silent_ms=SILENT_MS), **options)


__all__ = [
    "AXES",
    "OFF",
    "FtCalibrationError",
    "FtError",
    "FtFeed",
    "FtInfo",
    "hardware_feed",
    "simulated_feed",
]
