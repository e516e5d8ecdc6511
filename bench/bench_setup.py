"""Set-up time on a fresh clone: `git clone` to the URL printed by `make run`, and `make test`.

Clones this repository (its committed ``HEAD``) into a temporary folder and times, from the
clone's start:

1. ``make run`` until the console prints its URL (``Forbal Console: http://...``), with uv's
   package cache warm (the normal case after the first install on a machine) and, with
   ``--cold``, with an empty cache (every wheel downloaded);
2. with ``--test``, the whole ``make test`` (lint, typecheck, the full pytest suite).

Nothing is asserted; figures are printed with the machine's load average. The clone is removed.

Run: ``.venv/bin/python bench/bench_setup.py [--cold] [--test]``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
URL = re.compile(r"Forbal Console: (http://\S+)")


def _load() -> str:
    one, five, _ = os.getloadavg()
    return f"load {one:.1f}/{five:.1f}"


def _clone(dest: Path) -> float:
    t0 = time.perf_counter()
    subprocess.run(["git", "clone", "--quiet", str(REPO), str(dest)], check=True)
    return time.perf_counter() - t0


def time_run(*, cold: bool, timeout_s: float = 600.0) -> tuple[float, float, str]:
    """Seconds from the clone's start to the printed URL; also the clone's share and the URL."""
    with tempfile.TemporaryDirectory(prefix="forbal-setup-") as tmp:
        env = dict(os.environ)
        if cold:
            env["UV_CACHE_DIR"] = str(Path(tmp) / "uv-cache")
        t0 = time.perf_counter()
        clone_s = _clone(Path(tmp) / "repo")
        # Ports 0: any free ports, so a console already running here does not collide.
        proc = subprocess.Popen(
            ["make", "run", "ARGS=--backend-port 0 --port 0"],
            cwd=Path(tmp) / "repo",
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        url = ""
        try:
            assert proc.stdout is not None
            deadline = t0 + timeout_s
            for line in proc.stdout:
                m = URL.search(line)
                if m:
                    url = m.group(1)
                    break
                if time.perf_counter() > deadline:
                    break
            total_s = time.perf_counter() - t0
        finally:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=30)
        if not url:
            raise SystemExit("make run printed no URL")
        return total_s, clone_s, url


def time_test() -> float:
    """Seconds of ``make test`` in a fresh clone (warm package cache)."""
    with tempfile.TemporaryDirectory(prefix="forbal-setup-") as tmp:
        t0 = time.perf_counter()
        _clone(Path(tmp) / "repo")
        result = subprocess.run(
            ["make", "test"], cwd=Path(tmp) / "repo", capture_output=True, text=True
        )
        total_s = time.perf_counter() - t0
        tail = result.stdout.strip().splitlines()[-1:] or ["(no output)"]
        print(f"  make test exit {result.returncode}: {tail[0]}")
        return total_s


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cold", action="store_true", help="also time with an empty uv cache")
    parser.add_argument("--test", action="store_true", help="also time the whole make test")
    args = parser.parse_args()
    print(f"# bench_setup  {time.strftime('%Y-%m-%d')}  {os.cpu_count()} cores  {_load()}")
    shutil.which("git") or sys.exit("git is needed")
    for cold in [False, True] if args.cold else [False]:
        total_s, clone_s, url = time_run(cold=cold)
        cache = "cold cache" if cold else "warm cache"
        print(
            f"clone -> URL ({cache}): {total_s:6.1f} s  (clone {clone_s:.1f} s, "
            f"install + start {total_s - clone_s:.1f} s)  {url}  {_load()}"
        )
    if args.test:
        print(f"make test on a fresh clone: {time_test():6.1f} s  {_load()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
