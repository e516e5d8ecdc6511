"""Benchmark of the backend API (figures for docs/bench-api.md).

Starts a real server (``python -m backend``, simulated Forbal-2, 100 Hz loop) and measures:

1. **Loop rate and jitter** under 0, 10 and 50 websocket viewers (50 Hz each, the default), from
   the controller's own statistics in the snapshots (period error |T - 10 ms|, p50/p99 over its
   512-cycle window, sampled every 0.5 s).
2. **Jog command -> driver write latency**: continuous jog commands (refreshes); the server times
   each from receipt to the answer, which the controller gives after the cycle that applied the
   command has written the goal and published its snapshot (``latency_ms``). Target: p50 <= one
   control period (10 ms). Also the client's HTTP round trip.
3. **State fan-out throughput**: 1, 10, 50 viewers at the loop rate (100 Hz); messages/s
   received in total and MB/s.
4. **A run under load** (``--load``; also on the emulated Dynamixel bus with ``--bus``): a 20 s
   run with 0 and 50 viewers at 100 Hz, plan requests of a 10-minute program in a loop (the
   heaviest report-like request: inverse dynamics of 60 000 samples), one plan of a one-hour
   program and a 37 MB upload at once. Figures: loop rate and period p99 over the run (from the
   controller's statistics, sampled every 0.5 s), the run's missed cycles and worst lateness
   (its summary), its recorded duration against the plan, and faults (a Bus Watchdog fault on
   the emulated bus would end the run ``failed``). Targets: >= 99 Hz mean, p99 <= 12 ms, no
   watchdog fault, duration within 1 % of the plan.

Prints tables (and ``--json`` for machine-readable output). Run: ``python bench/bench_api.py``.
The machine's load average is printed: other work on the same cores lowers every figure.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from websockets.asyncio.client import connect

REPO = Path(__file__).resolve().parents[1]
PERIOD_MS = 10.0


class Server:
    """``python -m backend`` on a free port with a temporary data directory."""

    def __init__(self, *args: str) -> None:
        self.tmp = tempfile.TemporaryDirectory(prefix="bench-api-")
        log = Path(self.tmp.name) / "server.log"
        self.log = log
        cmd = [sys.executable, "-m", "backend", "--port", "0", "--log-level", "warning"]
        cmd += ["--data", str(Path(self.tmp.name) / "data"), *args]
        env = {k: v for k, v in os.environ.items() if not k.startswith("FORBAL_")}
        with open(log, "wb") as out:
            self.proc = subprocess.Popen(
                cmd, cwd=REPO, stdout=out, stderr=subprocess.STDOUT, env=env
            )
        end = time.monotonic() + 240  # two interpreters start (web + control) on a busy box
        while True:
            m = re.search(r"listening on (http://\S+)", log.read_text(errors="replace"))
            if m:
                self.url = m.group(1)
                break
            if self.proc.poll() is not None or time.monotonic() > end:
                raise RuntimeError(f"server did not start:\n{log.read_text()}")
            time.sleep(0.05)
        self.ws = "ws" + self.url.removeprefix("http")

    def close(self) -> None:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.tmp.cleanup()


async def _viewer(url: str, stop: asyncio.Event, stats: dict[str, float]) -> None:
    async with connect(url, max_queue=4) as ws:
        await ws.recv()  # hello
        while not stop.is_set():
            try:
                text = await asyncio.wait_for(ws.recv(), 1.0)
            except TimeoutError:
                continue
            stats["n"] += 1
            stats["bytes"] += len(text)


async def _with_viewers(
    srv: Server, n: int, rate_hz: float, seconds: float, sample: bool
) -> dict[str, Any]:
    """Run ``n`` viewers for ``seconds`` (after 2 s warm-up); sample the loop statistics."""
    stop = asyncio.Event()
    stats = [{"n": 0.0, "bytes": 0.0} for _ in range(n)]
    url = f"{srv.ws}/ws/state?rate_hz={rate_hz:g}"
    tasks = [asyncio.create_task(_viewer(url, stop, s)) for s in stats]
    await asyncio.sleep(2.0)
    n0 = sum(s["n"] for s in stats)
    b0 = sum(s["bytes"] for s in stats)
    loops: list[dict[str, float]] = []
    t0 = time.monotonic()
    async with httpx.AsyncClient(base_url=srv.url, timeout=30) as c:
        while time.monotonic() - t0 < seconds:
            await asyncio.sleep(0.5)
            if sample:
                loops.append((await c.get("/api/state")).json()["loop"])
    elapsed = time.monotonic() - t0
    n1 = sum(s["n"] for s in stats)
    b1 = sum(s["bytes"] for s in stats)
    stop.set()
    await asyncio.gather(*tasks)
    return {"loops": loops, "msgs_s": (n1 - n0) / elapsed, "mb_s": (b1 - b0) / elapsed / 1e6}


def loop_figures(srv: Server, viewers: list[int], seconds: float) -> list[dict[str, Any]]:
    out = []
    for n in viewers:
        res = asyncio.run(_with_viewers(srv, n, 50.0, seconds, sample=True))
        loops = res["loops"]
        out.append(
            {
                "viewers": n,
                "rate_hz": statistics.median(x["rate_hz"] for x in loops),
                "jitter_ms_p50": statistics.median(x["jitter_ms_p50"] for x in loops),
                "jitter_ms_p99": statistics.median(x["jitter_ms_p99"] for x in loops),
                "jitter_ms_p99_worst": max(x["jitter_ms_p99"] for x in loops),
                "busy_ms_p50": statistics.median(x["busy_ms_p50"] for x in loops),
                "viewer_msgs_s": res["msgs_s"],
            }
        )
    return out


def jog_latency(srv: Server, commands: int, viewers: int) -> dict[str, Any]:
    """Continuous-jog refreshes every 20 ms (a console's slider); server and client timing."""

    async def run() -> tuple[list[float], list[float]]:
        stop = asyncio.Event()
        stats = [{"n": 0.0, "bytes": 0.0} for _ in range(viewers)]
        url = f"{srv.ws}/ws/state?rate_hz=50"
        tasks = [asyncio.create_task(_viewer(url, stop, s)) for s in stats]
        server_ms: list[float] = []
        rtt_ms: list[float] = []
        async with httpx.AsyncClient(base_url=srv.url, timeout=30) as c:
            lease = (await c.post("/api/control/acquire", json={"client_name": "bench"})).json()
            c.headers["X-Forbal-Lease"] = lease["lease_id"]
            await asyncio.sleep(1.0)
            for k in range(commands):
                v = 0.05 if (k // 50) % 2 == 0 else -0.05
                t = time.perf_counter()
                r = await c.post("/api/jog", json={"space": "joint", "axis": "q11", "velocity": v})
                rtt_ms.append((time.perf_counter() - t) * 1000.0)
                r.raise_for_status()
                server_ms.append(r.json()["latency_ms"])
                await asyncio.sleep(0.02)
        stop.set()
        await asyncio.gather(*tasks)
        return server_ms, rtt_ms

    server_ms, rtt_ms = asyncio.run(run())
    s, r = np.array(server_ms), np.array(rtt_ms)
    return {
        "viewers": viewers,
        "commands": commands,
        "server_ms_p50": float(np.percentile(s, 50)),
        "server_ms_p99": float(np.percentile(s, 99)),
        "rtt_ms_p50": float(np.percentile(r, 50)),
        "rtt_ms_p99": float(np.percentile(r, 99)),
        "period_ms": PERIOD_MS,
    }


def fanout(srv: Server, viewers: list[int], seconds: float) -> list[dict[str, Any]]:
    out = []
    for n in viewers:
        res = asyncio.run(_with_viewers(srv, n, 100.0, seconds, sample=False))
        out.append({"viewers": n, "rate_hz": 100.0, "msgs_s": res["msgs_s"], "mb_s": res["mb_s"]})
    return out


def _program(duration_s: float, name: str) -> dict[str, Any]:
    """A joint-space back-and-forth program of about ``duration_s`` (waypoints every 2.5 s)."""
    n = max(2, int(duration_s / 2.5) + 1)
    pts = [[0.80, 0.70] if k % 2 == 0 else [1.00, 0.50] for k in range(n)]
    wps = [{"t_s": 2.5 * k, "values": v} for k, v in enumerate(pts)]
    return {"name": name, "space": "joint", "waypoints": wps}


def run_under_load(srv: Server, viewers: int, *, run_s: float, load: bool) -> dict[str, Any]:
    """One run of ``run_s`` with ``viewers`` at 100 Hz, and (``load``) the request storm."""

    async def scenario() -> dict[str, Any]:
        stop = asyncio.Event()
        stats = [{"n": 0.0, "bytes": 0.0} for _ in range(viewers)]
        url = f"{srv.ws}/ws/state?rate_hz=100"
        tasks = [asyncio.create_task(_viewer(url, stop, s)) for s in stats]
        counts = {"plans": 0, "hour_plan_s": None, "upload_status": None}
        async with httpx.AsyncClient(base_url=srv.url, timeout=600) as c:
            lease = (await c.post("/api/control/acquire", json={"client_name": "bench"})).json()
            c.headers["X-Forbal-Lease"] = lease["lease_id"]
            pid = (await c.post("/api/programs", json=_program(run_s, "bench run"))).json()["id"]
            await asyncio.sleep(1.0)
            r = await c.post("/api/runs", json={"program_id": pid})
            if r.status_code != 201:
                raise RuntimeError(f"run refused: {r.status_code} {r.text}")
            rid = r.json()["id"]

            def own() -> httpx.AsyncClient:  # one connection per load task
                return httpx.AsyncClient(base_url=srv.url, timeout=600)

            async def plans() -> None:
                body = {"program": _program(600.0, "ten minutes"), "max_points": 500}
                async with own() as o:
                    while not stop.is_set():
                        await o.post("/api/plan", json=body)
                        counts["plans"] += 1

            async def hour_plan() -> None:
                t = time.perf_counter()
                body = {"program": _program(3600.0, "one hour"), "max_points": 2000}
                async with own() as o:
                    await o.post("/api/plan", json=body)
                counts["hour_plan_s"] = time.perf_counter() - t

            async def upload() -> None:
                blob = b"t,q11,q21\n" + b"0.0,0.8,0.7\n" * (37 * 1024 * 1024 // 12)
                try:  # refused over the cap (413), possibly before the body is read
                    async with own() as o:
                        r = await o.post(
                            "/api/programs/upload", files={"file": ("big.csv", blob, "text/csv")}
                        )
                    counts["upload_status"] = r.status_code
                except httpx.HTTPError as exc:
                    counts["upload_status"] = type(exc).__name__

            loads = []
            if load:
                loads = [
                    asyncio.create_task(plans()),
                    asyncio.create_task(plans()),
                    asyncio.create_task(hour_plan()),
                    asyncio.create_task(upload()),
                ]
            loops: list[dict[str, Any]] = []
            while True:
                try:
                    st = (await c.get("/api/state")).json()
                except httpx.TransportError:
                    await asyncio.sleep(0.1)
                    continue
                if st["run"] and st["run"]["id"] == rid and st["run"]["phase"] == "trajectory":
                    loops.append(st["loop"])
                if st["mode"] != "run" and st["run"] and st["run"]["id"] == rid:
                    break
                await asyncio.sleep(0.5)
            stop.set()
            for t in loads:
                t.cancel()
            await asyncio.gather(*loads, return_exceptions=True)
            while True:
                done = (await c.get(f"/api/runs/{rid}")).json()
                if done["summary"] is not None:
                    break
                await asyncio.sleep(0.2)
            plan = (await c.post("/api/plan", json={"program_id": pid})).json()
        await asyncio.gather(*tasks)
        return {"loops": loops, "run": done, "plan_s": plan["duration_s"], "counts": counts}

    res = asyncio.run(scenario())
    loops, run = res["loops"], res["run"]
    timing = run["summary"]["timing"]
    return {
        "viewers": viewers,
        "load": load,
        "status": run["status"],
        "error": run["error"],
        "rate_hz_mean": statistics.mean(x["rate_hz"] for x in loops) if loops else None,
        "period_ms_p99_worst": max(x["period_ms_p99"] for x in loops) if loops else None,
        "missed_cycles": timing["missed_cycles"],
        "lateness_max_ms": 1e3 * (timing["lateness_max_s"] or 0.0),
        "duration_s": run["summary"]["duration_s"],
        "plan_s": res["plan_s"],
        "duration_error_percent": 100.0 * (run["summary"]["duration_s"] / res["plan_s"] - 1.0),
        "plans_done": res["counts"]["plans"],
        "hour_plan_s": res["counts"]["hour_plan_s"],
        "upload_status": res["counts"]["upload_status"],
    }


def print_load(rows: list[dict[str, Any]], what: str) -> None:
    print(f"\na run on {what} (load: 2 loops of 10-minute plans, a one-hour plan, a 37 MB upload)")
    print(
        "viewers  load  status     rate Hz  p99 ms  missed  late max ms  duration s  plan s  "
        "err %  plans"
    )
    for x in rows:
        print(
            f"{x['viewers']:7d}  {'yes' if x['load'] else 'no':4s}  {x['status']:9s}  "
            f"{x['rate_hz_mean'] or 0:7.2f}  {x['period_ms_p99_worst'] or 0:6.2f}  "
            f"{x['missed_cycles']:6d}  {x['lateness_max_ms']:11.1f}  {x['duration_s']:10.2f}  "
            f"{x['plan_s']:6.2f}  {x['duration_error_percent']:5.2f}  {x['plans_done']:5d}"
            + (f"  error: {x['error']}" if x["error"] else "")
        )


def load_figures(args: argparse.Namespace, *server_args: str) -> list[dict[str, Any]]:
    srv = Server(*server_args)
    try:
        return [
            run_under_load(srv, n, run_s=args.run_s, load=load)
            for n, load in ((0, False), (50, False), (0, True), (50, True))
        ]
    finally:
        srv.close()


def _fifo_allowed() -> bool:
    try:
        subprocess.run(["chrt", "-f", "1", "true"], check=True, capture_output=True)
    except (OSError, subprocess.CalledProcessError):
        return False
    return True


def bus_load_figures(args: argparse.Namespace) -> list[dict[str, Any]]:
    """The same on the emulated Dynamixel bus (``forbal emulate`` on a pty, watchdog 100 ms)."""
    tmp = tempfile.TemporaryDirectory(prefix="bench-bus-")
    link = Path(tmp.name) / "bus"
    log = open(Path(tmp.name) / "emulate.log", "wb")  # noqa: SIM115 - closed below
    # The emulated servos stand in for hardware that answers in microseconds: run them at
    # real-time priority too where permitted (chrt), else a starved emulator times out.
    rt = ["chrt", "-f", "20"] if shutil.which("chrt") and _fifo_allowed() else []
    emu = subprocess.Popen(
        [*rt, sys.executable, "-m", "forbal_core.cli", "emulate", "--link", str(link)],
        cwd=REPO,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    try:
        end = time.monotonic() + 60
        while not link.exists():
            if emu.poll() is not None or time.monotonic() > end:
                raise RuntimeError("emulator did not start")
            time.sleep(0.05)
        time.sleep(1.0)
        return load_figures(args, "--driver", "dynamixel", "--serial-port", str(link))
    finally:
        emu.send_signal(signal.SIGTERM)
        emu.wait(20)
        log.close()
        tmp.cleanup()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=10.0, help="measurement per scenario")
    p.add_argument("--commands", type=int, default=300, help="jog commands per latency run")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--load", action="store_true", help="only the runs under load (item 4)")
    p.add_argument("--bus", action="store_true", help="with --load: also on the emulated bus")
    p.add_argument("--run-s", type=float, default=20.0, help="run length under load, s")
    args = p.parse_args()
    load0 = os.getloadavg()
    if args.load:
        print(
            f"forbal backend bench under load: forbal2, 100 Hz, {os.cpu_count()} CPUs, load "
            f"average {load0[0]:.1f}",
            flush=True,
        )
        sim = load_figures(args)
        print_load(sim, "the simulated arm")
        if args.bus:
            print_load(bus_load_figures(args), "the emulated Dynamixel bus")
        print(f"load average at the end {os.getloadavg()[0]:.1f}")
        return 0
    srv = Server()
    try:
        loop = loop_figures(srv, [0, 10, 50], args.seconds)
        lat = [jog_latency(srv, args.commands, n) for n in (0, 10)]
        fan = fanout(srv, [1, 10, 50], args.seconds)
    finally:
        srv.close()
    result = {
        "cpus": os.cpu_count(),
        "load_avg_1min": [load0[0], os.getloadavg()[0]],
        "loop": loop,
        "jog_latency": lat,
        "fanout": fan,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"forbal backend bench: simulated forbal2, 100 Hz loop, {os.cpu_count()} CPUs, "
        f"load average {load0[0]:.1f} -> {os.getloadavg()[0]:.1f}"
    )
    print("\nloop rate and jitter |period - 10 ms| (viewers at 50 Hz)")
    print("viewers  rate Hz  jitter p50 ms  jitter p99 ms  worst p99 ms  busy p50 ms  msgs/s")
    for x in loop:
        print(
            f"{x['viewers']:7d}  {x['rate_hz']:7.1f}  {x['jitter_ms_p50']:13.2f}  "
            f"{x['jitter_ms_p99']:13.2f}  {x['jitter_ms_p99_worst']:12.1f}  "
            f"{x['busy_ms_p50']:11.2f}  {x['viewer_msgs_s']:6.0f}"
        )
    print("\njog command -> driver write (server: receipt to answer after the write)")
    print("viewers  commands  server p50 ms  server p99 ms  HTTP RTT p50 ms  RTT p99 ms")
    for x in lat:
        print(
            f"{x['viewers']:7d}  {x['commands']:8d}  {x['server_ms_p50']:13.2f}  "
            f"{x['server_ms_p99']:13.2f}  {x['rtt_ms_p50']:15.2f}  {x['rtt_ms_p99']:10.2f}"
        )
    print("\nstate fan-out at 100 Hz per viewer")
    print("viewers  msgs/s  MB/s")
    for x in fan:
        print(f"{x['viewers']:7d}  {x['msgs_s']:6.0f}  {x['mb_s']:4.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
