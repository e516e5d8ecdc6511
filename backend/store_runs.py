"""The runs and samples of the :class:`~backend.store.Store`: run statuses, records and methods.

:class:`RunsMixin` holds the run and sample methods of :class:`backend.store.Store` (create,
begin, status changes along :data:`TRANSITIONS`, summaries, listing, deleting; writing samples in
batches, reading them as arrays or streaming them as CSV), which owns the connection and lock;
:class:`StoredRun` is the record they return. Samples are one row per controller sample with the
row's float64 values as a little-endian BLOB (columns in :mod:`backend.run_samples`). See
``docs/storage.md``.
"""

from __future__ import annotations

import json
import logging
import sqlite3
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from backend.run_samples import RunSamples, csv_header_name, validate_columns
from backend.run_summary import summarize
from backend.store_db import (
    ERROR_MAX_LEN,
    ROBOT_MAX_LEN,
    RunStatusError,
    StoreError,
    cap_text,
    connect,
    dump_json,
    not_found,
    sanitize_name,
    transaction,
    utc_now,
)
from forbal_core.errors import ForbalError

if TYPE_CHECKING:
    from forbal_core.robot import Robot

__all__ = ["RUN_STATUSES", "TERMINAL_STATUSES", "TRANSITIONS", "RunsMixin", "StoredRun"]

log = logging.getLogger(__name__)

RUN_STATUSES = ("planned", "running", "paused", "completed", "stopped", "aborted", "failed")
#: Statuses a run never leaves.
TERMINAL_STATUSES = frozenset({"completed", "stopped", "aborted", "failed"})
#: Allowed status changes (setting the current status again is a no-op).
TRANSITIONS: dict[str, frozenset[str]] = {
    "planned": frozenset({"running", "stopped", "aborted", "failed"}),
    "running": frozenset({"paused", "completed", "stopped", "aborted", "failed"}),
    "paused": frozenset({"running", "stopped", "aborted", "failed"}),
    **{s: frozenset() for s in TERMINAL_STATUSES},
}


@dataclass(frozen=True)
class StoredRun:
    """One run as stored.

    Attributes:
        id: Run id.
        program_id: The program it ran (None once that program is deleted).
        program_name: The program's name when the run was created.
        robot: Robot name or file the run used.
        params: Run parameters (space, accel_time_s, dt_s, speed_scale, repetitions,
            counter_masses, ...), JSON.
        status: One of :data:`RUN_STATUSES`.
        columns: Names of the sample row columns (without ``t``), set when recording begins.
        n_samples: Samples stored.
        created_at, started_at, ended_at: UTC ISO-8601 timestamps (None if not reached).
        error: Why the run failed or was aborted.
        summary: :func:`backend.run_summary.summarize` output, once the run ended.
    """

    id: int
    program_id: int | None
    program_name: str | None
    robot: str
    params: dict[str, Any]
    status: str
    columns: tuple[str, ...]
    n_samples: int
    created_at: str
    started_at: str | None
    ended_at: str | None
    error: str | None
    summary: dict[str, Any] | None


class RunsMixin:
    """Run and sample methods of :class:`backend.store.Store`.

    The store provides the connection, its lock and the file path (for CSV read connections).
    """

    path: Path
    _conn: sqlite3.Connection
    _lock: threading.RLock

    # -------------------------------------------------------------- runs
    def create_run(self, *, program_id: int | None, robot: str, params: dict[str, Any]) -> int:
        """Create a run in status ``planned``.

        Args:
            program_id: The program it will run (must exist), or None for an ad-hoc run.
            robot: Robot name or file (sanitised, <= ``ROBOT_MAX_LEN`` characters).
            params: JSON-serialisable parameters (space, accel_time_s, dt_s, speed_scale,
                repetitions, counter_masses).

        Raises:
            NotFoundError: Unknown ``program_id``.
            StoreError: ``params`` is not a JSON object.
        """
        robot = sanitize_name(robot, max_len=ROBOT_MAX_LEN, where="robot")
        params_json = dump_json(params, where="params")
        with self._lock, transaction(self._conn) as c:
            program_name = None
            if program_id is not None:
                row = c.execute("SELECT name FROM programs WHERE id = ?", (program_id,)).fetchone()
                if row is None:
                    raise not_found("program", program_id)
                program_name = row[0]
            cur = c.execute(
                "INSERT INTO runs (program_id, program_name, robot, params, status, created_at) "
                "VALUES (?, ?, ?, ?, 'planned', ?)",
                (program_id, program_name, robot, params_json, utc_now()),
            )
            return int(cur.lastrowid or 0)

    def begin_run(self, run_id: int, columns: Sequence[str]) -> None:
        """Set a ``planned`` run's sample columns and mark it ``running`` (sets ``started_at``).

        Raises:
            NotFoundError: Unknown run.
            RunStatusError: The run is not ``planned``.
            StoreError: Bad column names (see :func:`validate_columns`).
        """
        cols = validate_columns(columns)
        with self._lock, transaction(self._conn) as c:
            status = self._status(c, run_id)
            if status != "planned":
                raise RunStatusError(
                    f"run {run_id} is {status}: recording can only begin on a planned run",
                    value=status,
                    allowed=["planned"],
                    where=f"run {run_id}",
                )
            c.execute(
                "UPDATE runs SET columns = ?, status = 'running', started_at = ? WHERE id = ?",
                (json.dumps(list(cols)), utc_now(), run_id),
            )

    def set_run_status(self, run_id: int, status: str, *, error: str | None = None) -> None:
        """Change a run's status along :data:`TRANSITIONS`.

        ``running`` sets ``started_at`` (first time), a terminal status sets ``ended_at``. Setting
        the current status again is a no-op.

        Raises:
            NotFoundError: Unknown run.
            RunStatusError: Unknown status or a transition not allowed.
        """
        if status not in RUN_STATUSES:
            raise RunStatusError(
                f"unknown run status {status!r}", value=status, allowed=list(RUN_STATUSES)
            )
        err = None if error is None else cap_text(error, ERROR_MAX_LEN)
        with self._lock, transaction(self._conn) as c:
            old = self._status(c, run_id)
            if old == status:
                return
            if status not in TRANSITIONS[old]:
                raise RunStatusError(
                    f"run {run_id} cannot go from {old} to {status}",
                    value=status,
                    allowed=sorted(TRANSITIONS[old]),
                    where=f"run {run_id}",
                )
            now = utc_now()
            c.execute(
                "UPDATE runs SET status = ?, error = COALESCE(?, error), "
                "started_at = CASE WHEN ? = 'running' THEN COALESCE(started_at, ?) "
                "ELSE started_at END, "
                "ended_at = CASE WHEN ? THEN ? ELSE ended_at END WHERE id = ?",
                (status, err, status, now, status in TERMINAL_STATUSES, now, run_id),
            )

    def set_run_summary(self, run_id: int, summary: dict[str, Any]) -> None:
        """Store a run's summary (JSON object; non-finite numbers are stored as null).

        Raises:
            NotFoundError: Unknown run.
        """
        text = dump_json(summary, where="summary")
        with self._lock, transaction(self._conn) as c:
            self._status(c, run_id)
            c.execute("UPDATE runs SET summary = ? WHERE id = ?", (text, run_id))

    def unsummarized_run_ids(self) -> list[int]:
        """Ended runs without a summary yet (oldest first)."""
        marks = ",".join("?" * len(TERMINAL_STATUSES))
        with self._lock:
            rows = self._conn.execute(
                f"SELECT id FROM runs WHERE summary IS NULL AND status IN ({marks}) ORDER BY id",
                tuple(sorted(TERMINAL_STATUSES)),
            ).fetchall()
        return [int(r[0]) for r in rows]

    def get_run(self, run_id: int) -> StoredRun:
        """One run. Raises :class:`NotFoundError` for an unknown id."""
        with self._lock:
            row = self._conn.execute(f"SELECT {_RUN_FIELDS} FROM runs WHERE id = ?", (run_id,))
            found = row.fetchone()
        if found is None:
            raise not_found("run", run_id)
        return _run_from_row(found)

    def list_runs(
        self,
        *,
        program_id: int | None = None,
        status: str | None = None,
        limit: int | None = None,
    ) -> list[StoredRun]:
        """Runs, newest first (descending id), optionally of one program and/or one status."""
        where: list[str] = []
        args: list[Any] = []
        if program_id is not None:
            where.append("program_id = ?")
            args.append(program_id)
        if status is not None:
            where.append("status = ?")
            args.append(status)
        sql = f"SELECT {_RUN_FIELDS} FROM runs"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY id DESC"
        if limit is not None:
            sql += f" LIMIT {max(0, int(limit))}"
        with self._lock:
            rows = self._conn.execute(sql, args).fetchall()
        return [_run_from_row(r) for r in rows]

    def delete_run(self, run_id: int) -> None:
        """Delete a run and its samples.

        Raises:
            NotFoundError: Unknown run.
            RunStatusError: The run is ``running`` or ``paused`` (end it first).
        """
        with self._lock, transaction(self._conn) as c:
            status = self._status(c, run_id)
            if status in ("running", "paused"):
                raise RunStatusError(
                    f"run {run_id} is {status}: end it before deleting it",
                    value=status,
                    allowed=sorted(TERMINAL_STATUSES | {"planned"}),
                    where=f"run {run_id}",
                )
            c.execute("DELETE FROM runs WHERE id = ?", (run_id,))

    def summarize_run(self, run_id: int, *, robot: Robot | None = None) -> dict[str, Any] | None:
        """Compute and store a run's summary from its samples (:func:`run_summary.summarize`).

        Args:
            run_id: The run.
            robot: Model for the task-space error; default: load the run's robot by name.

        Returns:
            The summary, or None if it could not be computed (logged, never raised: the run has
            already ended and its status must stand).
        """
        try:
            run = self.get_run(run_id)
            if robot is None:
                robot = _load_robot_or_none(run.robot)
            rate = run.params.get("rate_hz") if isinstance(run.params, dict) else None
            period = 1.0 / float(rate) if isinstance(rate, (int, float)) and rate > 0 else None
            summary = summarize(self.samples(run_id), robot=robot, period_s=period)
            self.set_run_summary(run_id, summary)
        except (ForbalError, sqlite3.Error, ValueError) as exc:
            log.error("run %d: summary not stored: %s", run_id, exc)
            return None
        return summary

    # -------------------------------------------------------------- samples
    def write_samples(self, rows: Sequence[tuple[int, int, float, bytes]]) -> None:
        """Append a batch of samples in one transaction (used by the recorder's writer thread).

        Args:
            rows: ``(run_id, seq, t_s, data)`` with ``data`` the float64 row as bytes; ``seq``
                must continue each run's sequence (0, 1, ...).

        Raises:
            StoreError: A row's length does not match the run's columns, or a ``seq`` is taken.
            NotFoundError: Unknown run.
        """
        if not rows:
            return
        last: dict[int, int] = {}
        for run_id, seq, _t, _d in rows:
            last[run_id] = seq
        with self._lock, transaction(self._conn) as c:
            for run_id in last:
                found = c.execute(
                    "SELECT columns, n_samples FROM runs WHERE id = ?", (run_id,)
                ).fetchone()
                if found is None:
                    raise not_found("run", run_id)
                width = 8 * len(json.loads(found[0]))
                bad = next((r for r in rows if r[0] == run_id and len(r[3]) != width), None)
                if bad is not None:
                    raise StoreError(
                        f"sample {bad[1]} of run {run_id} has {len(bad[3]) // 8} values",
                        value=len(bad[3]) // 8,
                        allowed=width // 8,
                        where=f"run {run_id} seq {bad[1]}",
                    )
            try:
                c.executemany("INSERT INTO samples (run_id, seq, t, data) VALUES (?,?,?,?)", rows)
            except sqlite3.IntegrityError as exc:
                raise StoreError(f"samples rejected: {exc}", where="samples") from exc
            for run_id, seq in last.items():
                c.execute("UPDATE runs SET n_samples = ? WHERE id = ?", (seq + 1, run_id))

    def samples(self, run_id: int) -> RunSamples:
        """All samples of a run as arrays (see :class:`RunSamples`).

        Raises:
            NotFoundError: Unknown run.
        """
        run = self.get_run(run_id)
        with self._lock:
            rows = self._conn.execute(
                "SELECT seq, t, data FROM samples WHERE run_id = ? ORDER BY seq", (run_id,)
            ).fetchall()
        return _samples_from_rows(run, rows)

    def samples_csv(self, run_id: int, *, chunk_rows: int = 1000) -> Iterator[str]:
        """Stream a run's samples as CSV text chunks.

        The first chunk is the header ``seq,t_s,<column>_<unit>,...`` (e.g. ``q_q11_rad``,
        ``qd_q11_rad_s``, ``tau_meas_q11_N_m``, ``Fz_N``); then lines of up to ``chunk_rows``
        samples each, numbers written with Python's shortest round-trip ``repr``. Reads through
        its own connection, so the stream holds no lock between chunks.

        Raises:
            NotFoundError: Unknown run (raised at once, before any chunk).
        """
        run = self.get_run(run_id)
        return self._csv_chunks(run, max(1, int(chunk_rows)))

    def _csv_chunks(self, run: StoredRun, chunk_rows: int) -> Iterator[str]:
        header = ["seq", "t_s", *(csv_header_name(c) for c in run.columns)]
        yield ",".join(header) + "\n"
        # A streaming response may resume the generator on another thread.
        conn = connect(self.path, check_same_thread=False)
        try:
            cur = conn.execute(
                "SELECT seq, t, data FROM samples WHERE run_id = ? ORDER BY seq", (run.id,)
            )
            while batch := cur.fetchmany(chunk_rows):
                lines = []
                for seq, t, data in batch:
                    values = np.frombuffer(data, dtype="<f8").tolist()
                    lines.append(",".join([str(seq), repr(float(t)), *map(repr, values)]))
                yield "\n".join(lines) + "\n"
        finally:
            conn.close()

    # -------------------------------------------------------------- internals
    @staticmethod
    def _status(conn: sqlite3.Connection, run_id: int) -> str:
        row = conn.execute("SELECT status FROM runs WHERE id = ?", (run_id,)).fetchone()
        if row is None:
            raise not_found("run", run_id)
        return str(row[0])


_RUN_FIELDS = (
    "id, program_id, program_name, robot, params, status, columns, n_samples, created_at, "
    "started_at, ended_at, error, summary"
)


def _run_from_row(r: Sequence[Any]) -> StoredRun:
    return StoredRun(
        id=int(r[0]),
        program_id=None if r[1] is None else int(r[1]),
        program_name=r[2],
        robot=r[3],
        params=json.loads(r[4]),
        status=r[5],
        columns=tuple(json.loads(r[6])),
        n_samples=int(r[7]),
        created_at=r[8],
        started_at=r[9],
        ended_at=r[10],
        error=r[11],
        summary=None if r[12] is None else json.loads(r[12]),
    )


def _samples_from_rows(run: StoredRun, rows: list[Any]) -> RunSamples:
    n, k = len(rows), len(run.columns)
    seq = np.fromiter((r[0] for r in rows), dtype=np.int64, count=n)
    t = np.fromiter((r[1] for r in rows), dtype=np.float64, count=n)
    blob = b"".join(r[2] for r in rows)
    if len(blob) != 8 * n * k:
        raise StoreError(
            f"run {run.id}: stored sample rows do not match its {k} columns",
            value=len(blob) // 8,
            allowed=n * k,
            where=f"run {run.id}",
        )
    data = np.frombuffer(blob, dtype="<f8").astype(np.float64).reshape(n, k)
    return RunSamples(run_id=run.id, columns=run.columns, seq=seq, t_s=t, data=data)


def _load_robot_or_none(robot: str) -> Robot | None:
    """The robot model named by a run (for task-space summaries), None if it cannot be loaded."""
    from forbal_core.robot import load_robot

    try:
        return load_robot(robot)
    except (ForbalError, OSError) as exc:
        log.info("robot %r not loadable for a summary: %s", robot, exc)
        return None
