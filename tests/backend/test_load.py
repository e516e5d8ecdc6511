"""Load scenario (slow): 50 websocket viewers plus one controller jogging for 30 s against a real
server. Every jog is answered, every viewer keeps receiving and never more than it asked for, and
a stalled viewer is served latest-value-wins: when it reads again, it jumps to current snapshots
instead of replaying a backlog.

The loop's rate under this load is a figure, not a pass mark (it depends on what else the machine
runs): ``bench/bench_api.py`` measures it, and this test prints what it saw."""

from __future__ import annotations

import asyncio
import itertools
import json
import statistics
import threading
import time
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect

from tests.backend.conftest import LiveServer, StalledViewer

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

VIEWERS = 50
VIEWER_RATE_HZ = 20.0
DURATION_S = 30.0
#: How long the stalled viewer reads nothing, s: several times the ~3 s of frames its send
#: buffer holds, shorter than the server's keepalive (a connection that answers no ping for
#: 20 + 20 s is closed, as it should be for a dead client).
STALL_S = 15.0


async def _viewer(url: str, stop: asyncio.Event, out: dict[str, Any]) -> None:
    """Count messages; parse one in ten (the loop statistics) to keep the client cheap."""
    async with connect(url, max_queue=4) as ws:
        json.loads(await ws.recv())  # hello
        n = 0
        out["t0"] = time.monotonic()
        while not stop.is_set():
            text = await ws.recv()
            n += 1
            if n % 10 == 0:
                msg = json.loads(text)
                out.setdefault("rates", []).append(msg["loop"]["rate_hz"])
                out["last_seq"] = msg["seq"]
        out["n"] = n
        out["rate"] = n / (time.monotonic() - out["t0"])


def _sample_rates(servers: dict[str, LiveServer], stop: threading.Event, out: dict) -> None:
    """Every 0.5 s, each server's own measured loop rate."""
    while not stop.wait(0.5):
        for name, srv in servers.items():
            out.setdefault(name, []).append(srv.state()["loop"]["rate_hz"])


def _jogger(
    srv: LiveServer, stop: threading.Event, latencies: list[float], answers: list[tuple[float, int]]
) -> None:
    """The controller: a continuous jog renewed at 10 Hz, reversing every second.

    Records each answer as (monotonic time s, HTTP status); the test asserts on them, since an
    assertion in this thread would only end the thread."""
    ctl = srv.controller("load-controller")
    sign = 1.0
    t_flip = time.monotonic() + 1.0
    while not stop.is_set():
        if time.monotonic() > t_flip:
            sign, t_flip = -sign, time.monotonic() + 1.0
        r = ctl.post("/api/jog", json={"space": "joint", "axis": "q11", "velocity": 0.2 * sign})
        answers.append((time.monotonic(), r.status_code))
        if r.status_code == 200:
            latencies.append(r.json()["latency_ms"])
        time.sleep(0.1)


def test_fifty_viewers_and_a_controller(live_server: LiveServer) -> None:
    target = live_server.state()["loop"]["rate_target_hz"]
    loop_rates: dict[str, list[float]] = {}
    stop_sampling = threading.Event()
    sampler = threading.Thread(
        target=_sample_rates,
        args=({"loaded": live_server}, stop_sampling, loop_rates),
    )
    url = live_server.ws_url + f"/ws/state?rate_hz={VIEWER_RATE_HZ:g}"
    results: list[dict[str, Any]] = [{} for _ in range(VIEWERS)]
    stalled_seq: dict[str, int] = {}
    stop_jog = threading.Event()
    latencies: list[float] = []
    answers: list[tuple[float, int]] = []
    jogger = threading.Thread(target=_jogger, args=(live_server, stop_jog, latencies, answers))
    t_end = 0.0

    async def scenario() -> None:
        nonlocal t_end
        stop = asyncio.Event()
        tasks = [asyncio.create_task(_viewer(url, stop, r)) for r in results]
        # A stalled viewer: connects, then reads nothing for STALL_S.
        stalled = StalledViewer(live_server.base_url, "/ws/state?rate_hz=100")
        try:
            json.loads(stalled.recv_text())
            jogger.start()
            sampler.start()
            await asyncio.sleep(STALL_S)
            now = json.loads(httpx.get(live_server.base_url + "/api/state").text)["seq"]

            def catch_up() -> list[int]:
                # Reading again: the buffered frames, then current snapshots.
                seqs = [json.loads(stalled.recv_text())["seq"]]
                while seqs[-1] < now:
                    seqs.append(json.loads(stalled.recv_text())["seq"])
                return seqs

            seqs = await asyncio.to_thread(catch_up)
        finally:
            stalled.close()
        gap = max(b - a for a, b in itertools.pairwise(seqs))
        stalled_seq.update(first=seqs[0], last=seqs[-1], now=now, read=len(seqs), gap=gap)
        await asyncio.sleep(DURATION_S - STALL_S)
        t_end = time.monotonic()
        stop.set()
        await asyncio.gather(*tasks)

    try:
        asyncio.run(scenario())
    finally:
        stop_jog.set()
        stop_sampling.set()
        for t in (jogger, sampler):
            if t.is_alive():
                t.join(10)
    loaded = statistics.median(loop_rates["loaded"])
    seen = [x for r in results for x in r.get("rates", [])]  # as the viewers saw it
    jog_p50_ms = statistics.median(latencies) if latencies else float("nan")
    print(
        f"\nloop rate: target {target:g} Hz, with {VIEWERS} viewers {loaded:.1f} Hz (min "
        f"{min(loop_rates['loaded']):.1f}, viewers saw {statistics.median(seen):.1f}); "
        f"jog latency p50 {jog_p50_ms:.1f}"
        f" ms; stalled viewer {stalled_seq}"
    )
    # Every viewer kept receiving to the end, never more than it asked for.
    rates_rx = [r["rate"] for r in results]
    assert min(r["n"] for r in results) > 0, rates_rx
    assert max(rates_rx) <= 1.05 * VIEWER_RATE_HZ, rates_rx
    assert all(r.get("last_seq", -1) >= stalled_seq["now"] for r in results), "a viewer stopped"
    # The controller was served all along: every jog answered 200, to the end.
    assert answers, "no jog was answered"
    assert all(status == 200 for _, status in answers), [s for _, s in answers if s != 200]
    assert answers[-1][0] >= t_end - 5.0, (answers[-1][0], t_end)
    # The stalled viewer was not served its backlog: after the frames its transport had
    # buffered, the stream jumped to the current snapshot (a seq gap of many seconds of cycles).
    assert stalled_seq["last"] >= stalled_seq["now"], stalled_seq
    cycles = stalled_seq["now"] - stalled_seq["first"]
    assert stalled_seq["gap"] >= 0.3 * cycles, stalled_seq
    assert stalled_seq["read"] < 0.7 * cycles, stalled_seq
