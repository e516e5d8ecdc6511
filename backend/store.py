"""SQLite storage of programs, runs and run samples (``docs/storage.md``): the :class:`Store`.

One database file (``forbal.sqlite3`` in the data directory) in WAL mode with
``synchronous=NORMAL`` and foreign keys on. Tables: ``schema_version``, ``programs``, ``runs`` and
``samples`` (one row per controller sample: ``run_id, seq, t, data`` with ``data`` the row's
float64 values as a little-endian BLOB, columns named in ``runs.columns``). This module holds the
:class:`Store` itself (opening the file, lifecycle, integrity check, crash recovery); its program
methods live in :mod:`backend.store_programs`, its run and sample methods in
:mod:`backend.store_runs`, the connection settings and schema in :mod:`backend.store_db`.

Threads: a :class:`Store` owns one connection guarded by a lock, so its methods may be called from
any thread (FastAPI's threadpool); calls are serialised, which is fine for the API's load. The
recorder's writer thread owns its own :class:`Store` (``recover=False``). :meth:`Store.samples_csv`
opens a dedicated read connection per stream, so a slow download never holds the lock (WAL lets
readers run beside the writer).

Crash recovery: opening a :class:`Store` with ``recover=True`` (the default; the backend does this
once at start-up) marks runs left ``running``/``paused`` as ``aborted`` and summarises the samples
they kept. Timestamps are UTC ISO-8601 strings with milliseconds.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from backend.run_samples import RunSamples, column_unit, csv_header_name, sample_columns
from backend.store_db import (
    DB_FILENAME,
    SCHEMA_VERSION,
    NotFoundError,
    RunStatusError,
    StoreError,
    connect,
    ensure_schema,
)
from backend.store_programs import ProgramsMixin
from backend.store_runs import RunsMixin

__all__ = [
    "DB_FILENAME",
    "SCHEMA_VERSION",
    "NotFoundError",
    "RunSamples",
    "RunStatusError",
    "Store",
    "StoreError",
    "column_unit",
    "csv_header_name",
    "sample_columns",
]

log = logging.getLogger(__name__)


class Store(ProgramsMixin, RunsMixin):
    """Programs, runs and samples in one SQLite file.

    Args:
        path: The database file (created with its schema if missing), or a data directory
            (an existing directory or a path without suffix; created if missing), then
            ``<dir>/forbal.sqlite3``.
        recover: Mark runs left ``running``/``paused`` by a crashed process as ``aborted``. Only the
            process that owns the robot should do this, once at start-up: a second process that
            opened the file with ``recover=True`` during a run would abort that run.
        summarize: Summarise the recovered runs at once (the control process leaves that to
            the web process's summarizer).
    """

    def __init__(self, path: Path, *, recover: bool = True, summarize: bool = True) -> None:
        path = Path(path)
        if path.is_dir() or not path.suffix:  # a data directory (created if missing)
            path = path / DB_FILENAME
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self._lock = threading.RLock()
        # One connection shared by the API's threads under the lock.
        self._conn = connect(path, check_same_thread=False)
        try:
            ensure_schema(self._conn)
            self.recovered_run_ids: list[int] = self._recover(summarize) if recover else []
        except BaseException:
            self._conn.close()
            raise

    # -------------------------------------------------------------- lifecycle
    def close(self) -> None:
        """Close the connection (idempotent)."""
        with self._lock:
            self._conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check`` plus a foreign-key check: ``"ok"`` or the problems found."""
        with self._lock:
            rows = [r[0] for r in self._conn.execute("PRAGMA integrity_check").fetchall()]
            fk = self._conn.execute("PRAGMA foreign_key_check").fetchall()
        problems = [r for r in rows if r != "ok"] + [f"foreign key: {tuple(r)}" for r in fk]
        return "ok" if not problems else "; ".join(problems)

    def schema_version(self) -> int:
        """The schema version of the open file."""
        with self._lock:
            return int(self._conn.execute("SELECT MAX(version) FROM schema_version").fetchone()[0])

    def _recover(self, summarize: bool = True) -> list[int]:
        with self._lock:
            ids = [
                int(r[0])
                for r in self._conn.execute(
                    "SELECT id FROM runs WHERE status IN ('running', 'paused') ORDER BY id"
                )
            ]
        for run_id in ids:
            n = self.get_run(run_id).n_samples
            log.warning(
                "run %d was left running by a crashed process: aborted (%d samples)", run_id, n
            )
            self.set_run_status(
                run_id, "aborted", error="the process ended during the run (recovered at start-up)"
            )
            if summarize:
                self.summarize_run(run_id)
        return ids
