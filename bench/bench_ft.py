"""F/T sensor throughput and latency: the driver against ``forbal emulate-ft`` in its own process.

Part 1, throughput: the emulator plays an RFT80-6A01 (1000 Hz model) at 921600 baud streaming at
1000 Hz with the line's byte timing (a 19-byte packet takes 0.21 ms; the line is 21 % busy). The
driver (its reader thread) receives for ``--seconds``. Reported: packets per second, packets lost
(gaps in the emulator's packet numbers, which it writes into the two don't-care bytes), damaged
packets, and the driver latency of every packet: the host time its bytes were read minus the time
its last byte left the emulated sensor (``stream_t0 + k / rate``, both on CLOCK_MONOTONIC).

Part 2, sensor to snapshot: the console's controller (simulated Forbal-2 at ``--loop-hz``) with
the sensor feed on the same emulator (200 Hz, the paper's model's ceiling, then 1000 Hz).
For every snapshot: the age of the sample it carries at the cycle's joint reading (``ft.age_ms``)
plus that sample's driver latency = the time from the sensor sending the sample to the
controller putting it into a snapshot. (The sample is the newest received before the joint
reading; its driver latency is taken as the latest packet's.)

Part 3, the loop's cost: the same controller on the simulated Forbal-2 with and without the
simulated sensor (``SimulatedRft``, 200 Hz, polled in the loop's thread: the console's default),
alternating, ``--seconds`` each: the loop's busy time per cycle (read to publish) p50 / p99 and
the rate reached, and the feed's own time per cycle (``FtFeed.at``, packets made, parsed and
filtered included).

Run: ``.venv/bin/python bench/bench_ft.py [--seconds S] [--loop-hz HZ] [--parts 1,2,3]``.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from backend.controller import Controller
from backend.ft.build import hardware_feed, simulated_feed
from backend.ft.feed import FtFeed
from backend.ft.status import FtInfo
from forbal_core.drivers.ft import FtSample, RftSensor
from forbal_core.drivers.sim import SimDriver
from forbal_core.robot import load_robot

REPO = Path(__file__).resolve().parents[1]
BAUD = 921_600
_T0 = re.compile(r"packet k due at ([0-9.]+) \+ k / ([0-9.]+) s")


def start_emulator(link: Path, rate_hz: float) -> tuple[subprocess.Popen[str], float, float]:
    """``forbal emulate-ft`` in a process of its own; returns it when the link exists."""
    cmd = [sys.executable, "-m", "forbal_core.cli", "emulate-ft", "--link", str(link),
           "--model", "RFT80-6A01", "--baud", str(BAUD), "--rate", f"{rate_hz:g}"]  # fmt: skip
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not link.is_symlink():
        if proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"emulator did not start: {proc.stdout.read() if proc.stdout else ''}")
        time.sleep(0.05)
    return proc, 0.0, rate_hz


def stream_t0(proc: subprocess.Popen[str]) -> tuple[float, float]:
    """The emulator's timeline, read from its 'output started' line."""
    assert proc.stdout is not None
    while True:
        line = proc.stdout.readline()
        if not line:
            raise SystemExit("emulator ended before output started")
        m = _T0.search(line)
        if m:
            return float(m.group(1)), float(m.group(2))


def unwrap(spare: np.ndarray) -> np.ndarray:
    """Packet numbers from their 16-bit form (mod 65536), increasing."""
    d = np.diff(spare.astype(np.int64)) % 65536
    return np.concatenate([[int(spare[0])], int(spare[0]) + np.cumsum(d)])


def pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if x.size else float("nan")


def throughput(seconds: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "ft"
        proc, _, _ = start_emulator(link, 1000.0)
        try:
            sensor = RftSensor(str(link), baud=BAUD, buffer=int(seconds * 1000 * 2))
            sensor.connect()
            cpu0 = time.process_time()
            sensor.start()
            t0, rate = stream_t0(proc)
            time.sleep(seconds)
            sensor.stop()
            cpu = time.process_time() - cpu0
            got: list[FtSample] = sensor.take()
            stats = sensor.reader_stats()
            sensor.close()
        finally:
            proc.terminate()
            out = proc.communicate(timeout=30)[0]
    k = unwrap(np.array([s.spare for s in got]))
    t = np.array([s.t_s for s in got])
    sent = t0 + k / rate
    lat_ms = 1000.0 * (t - sent)
    span = (t[-1] - t[0]) if len(t) > 1 else float("nan")
    gaps = int(k[-1] - k[0] + 1 - len(k))
    m = re.search(r"after (\d+) F/T packets \((\d+) skipped", out)
    sent_n = int(m.group(1)) if m else -1
    skipped = int(m.group(2)) if m else -1
    print("## Part 1: throughput, RFT80-6A01 at 921600 baud, 1000 Hz output")
    print(f"packets received      {len(got)} in {span:.2f} s = {(len(got) - 1) / span:.1f} /s")
    print(f"packets sent          {sent_n} by the emulator, {sent_n - len(got)} of them lost by "
          "the driver")  # fmt: skip
    print(f"gaps in the numbers   {gaps} ({skipped} packets the emulator skipped: it ran late)")
    print(f"damaged / skipped     {stats['bad_checksum'] + stats['bad_frame']} / "
          f"{stats['skipped_bytes']} bytes")  # fmt: skip
    print(f"driver latency        p50 {pct(lat_ms, 50):.2f} ms, p99 {pct(lat_ms, 99):.2f} ms, "
          f"max {lat_ms.max():.2f} ms")  # fmt: skip
    print(f"driver CPU            {100 * cpu / seconds:.1f} % of one core")
    print(f"emulator              {out.strip().splitlines()[-1] if out.strip() else '?'}")
    print()


def to_snapshot(seconds: float, loop_hz: float, rate_hz: float) -> None:
    robot = load_robot("forbal2")
    with tempfile.TemporaryDirectory() as tmp:
        link = Path(tmp) / "ft"
        proc, _, _ = start_emulator(link, rate_hz)
        driver = SimDriver(robot, realtime=True)
        feed = hardware_feed(str(link), baud=BAUD)
        lat: dict[str, float] = {"ms": float("nan")}
        timeline: list[float] = []
        inner = feed.sensor.on_sample

        def hook(s: FtSample) -> None:
            if timeline:
                k = s.spare  # numbers of the first 65536 packets are exact
                lat["ms"] = 1000.0 * (s.t_s - (timeline[0] + k / timeline[1]))
            if inner is not None:
                inner(s)

        feed.sensor.on_sample = hook
        feed.start()
        timeline.extend(stream_t0(proc))
        ctl = Controller(robot, driver, rate_hz=loop_hz, ft=feed)
        ctl.start()
        total: list[float] = []
        ages: list[float] = []
        try:
            seq = ctl.snapshot().seq
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                snap = ctl.wait_for_seq(seq + 1, 5.0)
                seq = snap.seq
                if snap.ft is not None and snap.ft.age_ms is not None and snap.ft.status == "ok":
                    ages.append(snap.ft.age_ms)
                    total.append(snap.ft.age_ms + lat["ms"])
            loop = ctl.snapshot().loop
        finally:
            ctl.stop()
            feed.stop()
            proc.terminate()
            proc.communicate(timeout=30)
    a, tot = np.array(ages), np.array(total)
    print(f"## Part 2: sensor to snapshot, {rate_hz:g} Hz sensor, controller {loop_hz:g} Hz "
          f"(reached {loop.rate_hz:.1f} Hz)")  # fmt: skip
    print(f"snapshots with a sample  {len(a)}")
    print(f"sample age at the cycle  p50 {pct(a, 50):.2f} ms, p99 {pct(a, 99):.2f} ms")
    print(f"sensor -> snapshot       p50 {pct(tot, 50):.2f} ms, p99 {pct(tot, 99):.2f} ms")
    print()


class TimedFeed:
    """The feed with its time per call measured (what the loop spends in it)."""

    def __init__(self, feed: FtFeed) -> None:
        self.feed = feed
        self.spent_s: list[float] = []

    def at(self, t_s: float) -> tuple[np.ndarray, FtInfo]:
        t0 = time.perf_counter()
        out = self.feed.at(t_s)
        self.spent_s.append(time.perf_counter() - t0)
        return out


def loop_cost(seconds: float, loop_hz: float) -> None:
    robot = load_robot("forbal2")
    rows: list[tuple[str, float, float, float, float]] = []
    for with_ft in (False, True, False, True):
        driver = SimDriver(robot, realtime=True)
        timed = None
        if with_ft:
            feed = simulated_feed(driver)
            feed.start()
            timed = TimedFeed(feed)
        ctl = Controller(robot, driver, rate_hz=loop_hz, ft=timed)
        ctl.start()
        time.sleep(seconds)
        loop = ctl.snapshot().loop
        ctl.stop()
        spent = 1e3 * np.array(timed.spent_s[10:]) if timed is not None else np.zeros(0)
        rows.append(
            ("with" if with_ft else "without", loop.rate_hz, loop.busy_ms_p50, loop.busy_ms_p99,
             pct(spent, 50) if spent.size else float("nan"))
        )  # fmt: skip
    print(f"## Part 3: the loop's cost of the simulated sensor, controller {loop_hz:g} Hz")
    print("sensor    rate (Hz)  busy p50 (ms)  busy p99 (ms)  FtFeed.at p50 (ms)")
    for name, rate, b50, b99, spent50 in rows:
        print(f"{name:8s}  {rate:9.1f}  {b50:13.3f}  {b99:13.3f}  {spent50:18.3f}")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--loop-hz", type=float, default=100.0)
    parser.add_argument("--parts", default="1,2,3", help="which parts to run (1,2,3)")
    args = parser.parse_args()
    parts = {int(p) for p in args.parts.split(",")}
    print(f"# bench_ft ({time.strftime('%Y-%m-%d %H:%M')}, load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs)\n")  # fmt: skip
    if 1 in parts:
        throughput(args.seconds)
    if 2 in parts:
        for rate in (200.0, 1000.0):
            to_snapshot(args.seconds, args.loop_hz, rate)
    if 3 in parts:
        loop_cost(args.seconds, args.loop_hz)


if __name__ == "__main__":
    main()
