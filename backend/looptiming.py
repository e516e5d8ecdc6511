"""Fixed-rate scheduling and self-measurement of the controller loop.

:class:`RateKeeper` sleeps to absolute deadlines ``t0 + k * period`` (no drift: a late cycle does
not shift the following ones) and skips a slot when a deadline has already passed by a whole
period (an *overrun*), instead of running a burst of catch-up cycles. :class:`LoopMeter` keeps a
ring buffer of measured periods and compute times and reports rate, period and jitter
percentiles as a :class:`~backend.snapshot.LoopStats`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from backend.snapshot import LoopStats


class RateKeeper:
    """Absolute-deadline sleeper for a loop of ``rate_hz``.

    Args:
        rate_hz: Loop rate, Hz (> 0).
        clock: Monotonic clock in seconds (``time.monotonic`` by default).
        sleep: Sleep function (``time.sleep`` by default).
    """

    def __init__(
        self,
        rate_hz: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.period_s = 1.0 / rate_hz
        self._clock = clock
        self._sleep = sleep
        self.t0 = clock()
        self._next = self.t0 + self.period_s
        #: Slot of the last wake-up: its deadline is ``t0 + index * period_s``.
        self.index = 0
        #: Slots the last wake-up advanced (1 on time, more after a skip).
        self.ticks = 1
        #: How late the last wake-up was after the deadline it waited for (the slot after the
        #: previous one), s; includes the skipped slots.
        self.late_s = 0.0
        self.overruns = 0

    def wait(self) -> float:
        """Sleep until the next deadline; returns the clock time after waking.

        If the deadline passed more than one period ago, the missed slots are dropped
        (``overruns`` counts them) and the schedule restarts from now; ``index`` then jumps by
        ``ticks`` slots, so a slot index always follows the clock (a late cycle skips ahead,
        never stretches the schedule).
        """
        now = self._clock()
        delay = self._next - now
        missed = 0
        if delay > 0.0:
            self._sleep(delay)
            now = self._clock()
        elif -delay > self.period_s:
            missed = int(-delay // self.period_s)
            self.overruns += missed
        self.late_s = max(0.0, now - self._next)
        self._next += (missed + 1) * self.period_s
        self.ticks = missed + 1
        self.index += self.ticks
        return now


class LoopMeter:
    """Measured periods and compute times over the last ``window`` cycles.

    Args:
        rate_hz: The nominal rate (for jitter = |period - 1/rate|).
        window: Number of cycles kept (default 512: about 5 s at 100 Hz).
    """

    def __init__(self, rate_hz: float, *, window: int = 512) -> None:
        self.rate_hz = rate_hz
        self.nominal_s = 1.0 / rate_hz
        self._t = np.full(window, np.nan)  # cycle start times
        self._busy = np.full(window, np.nan)
        self._n = 0
        self.cycles = 0

    def tick(self, t_start_s: float, busy_s: float) -> None:
        """Record one cycle: its start time and how long its work took (s)."""
        i = self._n % self._t.size
        self._t[i] = t_start_s
        self._busy[i] = busy_s
        self._n += 1
        self.cycles += 1

    def periods_s(self) -> np.ndarray:
        """Measured periods of the window, oldest first, s."""
        n = min(self._n, self._t.size)
        if n < 2:
            return np.zeros(0)
        start = self._n % self._t.size if self._n > self._t.size else 0
        t = np.roll(self._t, -start)[:n]
        return np.diff(t)

    def stats(self, overruns: int) -> LoopStats:
        """Rate, period, jitter and busy-time percentiles of the window."""
        per = self.periods_s()
        if per.size == 0:
            return LoopStats(rate_target_hz=self.rate_hz, overruns=overruns, cycles=self.cycles)
        busy = self._busy[np.isfinite(self._busy)]
        jit = np.abs(per - self.nominal_s)
        p = np.percentile(per, [50.0, 99.0]) * 1e3
        j = np.percentile(jit, [50.0, 99.0]) * 1e3
        b = np.percentile(busy, [50.0, 99.0]) * 1e3
        total = float(per.sum())
        return LoopStats(
            rate_target_hz=self.rate_hz,
            rate_hz=per.size / total if total > 0.0 else 0.0,
            period_ms_p50=float(p[0]),
            period_ms_p99=float(p[1]),
            jitter_ms_p50=float(j[0]),
            jitter_ms_p99=float(j[1]),
            busy_ms_p50=float(b[0]),
            busy_ms_p99=float(b[1]),
            overruns=overruns,
            cycles=self.cycles,
        )
