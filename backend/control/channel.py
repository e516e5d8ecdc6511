"""The latest-value state channel from the control process to the web process: a seqlock over
a memory-mapped file.

The control loop publishes one :class:`~backend.snapshot.StateSnapshot` per cycle. It must
never wait for a reader (a stalled or dead web process cannot slow or stop the loop), and a
reader only ever wants the newest snapshot. So the loop writes the pickled snapshot into a
shared mapping under a sequence lock and moves on; readers copy it out and check that the lock
did not move while they copied (else they retry). Nothing queues: latest value wins.

Layout (little-endian): ``lock u64`` (odd while a write is in progress), ``length u64``,
``published_ns u64`` (``time.monotonic_ns()`` of the write: the system-wide monotonic clock, so
the reader can tell how old it is), ``pid u64`` (the writer), then ``length`` bytes of pickle.

Measured (``bench/bench_controller.py --ipc``): publishing a Forbal-2 snapshot costs the loop
about as much as one ``to_json``; the alternative, a pipe with a drain thread, costs a syscall
per cycle and blocks the loop when the reader stops draining.
"""

from __future__ import annotations

import mmap
import os
import pickle
import struct
import time
from pathlib import Path

from backend.snapshot import StateSnapshot
from forbal_core.errors import ForbalError

_HEADER = struct.Struct("<QQQQ")
#: Bytes of the mapping (a Forbal-5 snapshot pickles to about 4 KB).
CHANNEL_BYTES = 256 * 1024


class ChannelError(ForbalError):
    """The state channel cannot be opened or read."""


def channel_path(key: str) -> Path:
    """Where the mapping of ``key`` lives: ``/dev/shm`` when there is one (RAM), else the
    temporary directory."""
    base = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(os.environ.get("TMPDIR", "/tmp"))
    return base / f"forbal-state-{key}"


class StateWriter:
    """The control process's end: :meth:`publish` never blocks.

    Args:
        path: File of the mapping (created or truncated to :data:`CHANNEL_BYTES`).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            os.ftruncate(fd, CHANNEL_BYTES)
            self._map = mmap.mmap(fd, CHANNEL_BYTES)
        finally:
            os.close(fd)
        self._lock = 0
        self.too_big = 0
        _HEADER.pack_into(self._map, 0, 0, 0, 0, os.getpid())

    def publish(self, snap: StateSnapshot) -> None:
        """Write ``snap`` as the latest value (a pickle; oversize snapshots are counted and
        dropped, never block)."""
        data = pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL)
        n = len(data)
        if n > CHANNEL_BYTES - _HEADER.size:
            self.too_big += 1
            return
        m = self._map
        self._lock += 1  # odd: a write is in progress
        struct.pack_into("<Q", m, 0, self._lock)
        m[_HEADER.size : _HEADER.size + n] = data
        struct.pack_into("<QQ", m, 8, n, time.monotonic_ns())
        self._lock += 1
        struct.pack_into("<Q", m, 0, self._lock)

    def close(self, *, unlink: bool = True) -> None:
        """Unmap (and remove the file)."""
        self._map.close()
        if unlink:
            self.path.unlink(missing_ok=True)


class StateReader:
    """The web process's end: the latest snapshot, decoded once per new value.

    Args:
        path: File of the mapping (written by a :class:`StateWriter`).

    Raises:
        ChannelError: The file does not exist or is too small.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            fd = os.open(self.path, os.O_RDONLY)
        except OSError as exc:
            raise ChannelError(
                f"state channel {self.path} cannot be opened: {exc.strerror}",
                value=str(self.path),
                where="channel",
            ) from exc
        try:
            self._map = mmap.mmap(fd, CHANNEL_BYTES, prot=mmap.PROT_READ)
        except (OSError, ValueError) as exc:
            raise ChannelError(
                f"state channel {self.path} is not a state channel: {exc}",
                value=str(self.path),
                where="channel",
            ) from exc
        finally:
            os.close(fd)
        self._lock_seen = -1
        self._snap: StateSnapshot | None = None
        self.published_ns = 0
        self.retries = 0

    def latest(self) -> StateSnapshot | None:
        """The newest snapshot (None before the first); decodes only when it changed."""
        m = self._map
        for _ in range(1000):
            lock = struct.unpack_from("<Q", m, 0)[0]
            if lock == self._lock_seen:
                return self._snap
            if lock & 1:  # being written: the writer is done within microseconds
                self.retries += 1
                time.sleep(0)
                continue
            n, published = struct.unpack_from("<QQ", m, 8)
            data = m[_HEADER.size : _HEADER.size + n]
            if struct.unpack_from("<Q", m, 0)[0] != lock:
                self.retries += 1
                continue
            if n == 0:
                return None
            self._snap = pickle.loads(data)
            self._lock_seen = lock
            self.published_ns = published
            return self._snap
        return self._snap

    def age_s(self) -> float:
        """Seconds since the writer last published (inf before the first)."""
        published = int(struct.unpack_from("<Q", self._map, 16)[0])
        if not published:
            return float("inf")
        return (time.monotonic_ns() - published) / 1e9

    @property
    def writer_pid(self) -> int:
        """The pid the writer stored."""
        return int(struct.unpack_from("<Q", self._map, 24)[0])

    def close(self) -> None:
        """Unmap."""
        self._map.close()
