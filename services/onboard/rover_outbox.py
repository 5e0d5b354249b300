"""Store and forward on the rover: every report lives in the rover's own SQLite log until the
scheduler's ``Ack`` covers its seq, and is re-sent until then (after a restart, a blackout, a
dropped frame or a dead scheduler alike).

The log is also the rover's record of what it did: rows are marked acknowledged, never
deleted, so a mission's reports can be counted from it afterwards (``stats``,
``image_rows``) and set against the scheduler's journal.

Delivery is in seq order, with at most ``window`` reports unacknowledged on the wire. A report
is forgotten only when its seq appears in an ``Ack``'s selective ``seqs`` list
(``schemas.messages.Ack``): the Ack's ``highest_seq`` alone would cover a dropped report that a
later one overtook. The scheduler applies an image report whatever its seq (reports are facts)
and records an older state as stale, so a window above one costs nothing in correctness;
``window=1`` gives strict stop-and-wait. Seqs are persisted, so they keep increasing across
restarts.

One process per log: the file is held under an exclusive ``flock`` for the outbox's lifetime
(as the scheduler's journal is), so a second rover simulator on the same file is refused with
the path instead of racing the first one's seqs; a file that is not a rover log (not SQLite,
or a SQLite file of something else) is refused with its path too.
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import sqlite3
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS report (
    seq INTEGER PRIMARY KEY,
    kind TEXT NOT NULL,            -- state | image
    key TEXT NOT NULL,             -- Zenoh key expression it is published on
    t_s REAL NOT NULL,             -- mission time of the report
    payload BLOB NOT NULL,         -- the exact bytes sent (re-sends are identical)
    image_id TEXT,
    n_patches INTEGER NOT NULL DEFAULT 0,
    n_accepted INTEGER NOT NULL DEFAULT 0,
    acked INTEGER NOT NULL DEFAULT 0,
    sends INTEGER NOT NULL DEFAULT 0,
    last_sent_wall REAL
);
CREATE INDEX IF NOT EXISTS report_unacked ON report (acked, seq);
"""


@dataclass(frozen=True)
class NewReport:
    """A report to store: ``build(seq)`` makes its payload once its seq is known."""

    kind: str
    key: str
    t_s: float
    build: Callable[[int], bytes]
    image_id: str | None = None
    n_patches: int = 0
    n_accepted: int = 0


@dataclass(frozen=True)
class OutgoingReport:
    """A report due to be (re-)sent."""

    seq: int
    kind: str
    key: str
    payload: bytes
    sends: int


class RoverOutbox:
    """The rover's durable report log and send queue.

    Parameters
    ----------
    path : Path
        SQLite file (created if missing; WAL so the mission runner can read it live).
    sender : str
        The rover id; a log written by another sender is refused.
    window : int
        Most reports unacknowledged on the wire at once (see the module docstring).
    """

    def __init__(self, path: str | Path, sender: str, *, window: int = 16):
        if window < 1:
            raise ValueError(f"outbox window must be >= 1, got {window}")
        self.path, self.sender, self.window = Path(path), sender, window
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd: int | None = _take_lock(self.path)
        try:
            self._open(sender)
        except BaseException:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None
            raise

    def _open(self, sender: str) -> None:
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._lock = threading.Lock()
        try:
            with self._lock:
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=NORMAL")
                tables = {r[0] for r in self._db.execute(
                    "SELECT name FROM sqlite_master WHERE type = 'table'")}
                if tables and not {"meta", "report"} <= tables:
                    raise ValueError(f"{self.path} is a SQLite file but not a rover log (its "
                                     f"tables: {', '.join(sorted(tables))}); give the rover "
                                     "its own --outbox file")
                self._db.executescript(_SCHEMA)
                owner = self._meta_get("sender")
                if owner is None:
                    self._meta_set("sender", sender)
                elif owner != sender:
                    raise ValueError(f"{self.path}: rover log belongs to sender {owner!r}, "
                                     f"not {sender!r}; use another --outbox file")
                row = self._db.execute("SELECT MAX(seq) FROM report").fetchone()
                last = self._meta_get("last_seq")
                # first seq from the wall clock (like services.onboard.bus.SeqCounter), so a
                # rover whose log was wiped still never reuses a seq the scheduler has already
                # journaled
                floor = int(last) if last is not None else int(time.time() * 1e6)
                self._next_seq = max(floor, (row[0] or 0)) + 1
        except sqlite3.DatabaseError as exc:
            self._db.close()
            raise ValueError(f"{self.path} is not a rover log ({exc}); give the rover its "
                             "own --outbox file (a new path starts a new log)") from None
        except BaseException:
            self._db.close()
            raise

    # ----- meta (also used by the simulator to persist its own state) ---------------------
    def _meta_get(self, key: str) -> str | None:
        row = self._db.execute("SELECT value FROM meta WHERE key = ?", (key,)).fetchone()
        return None if row is None else row[0]

    def _meta_set(self, key: str, value: str) -> None:
        self._db.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (key, value))

    def get_meta(self, key: str) -> str | None:
        with self._lock:
            return self._meta_get(key)

    def set_meta(self, key: str, value: str) -> None:
        with self._lock:
            self._meta_set(key, value)

    # ----- writing -------------------------------------------------------------------------
    def add(self, kind: str, key: str, t_s: float, build: Callable[[int], bytes], *,
            image_id: str | None = None, n_patches: int = 0, n_accepted: int = 0) -> int:
        """Give a report the next seq, build its payload with it, and store it durably.

        The row is committed before this returns, so a report is never sent that the log
        does not hold. Returns the seq.
        """
        return self.add_batch([NewReport(kind, key, t_s, build, image_id, n_patches,
                                         n_accepted)])[0]

    def add_batch(self, reports: list[NewReport], meta: dict[str, str] | None = None) -> list[int]:
        """Store several reports, and ``meta`` entries, in one committed transaction.

        The simulator passes its snapshot as ``meta`` with the reports that led to it, so a
        rover restarted after a crash neither repeats nor forgets a report.
        """
        with self._lock:
            seqs = []
            self._db.execute("BEGIN IMMEDIATE")
            try:
                seq = self._next_seq
                for r in reports:
                    self._db.execute(
                        "INSERT INTO report (seq, kind, key, t_s, payload, image_id, n_patches,"
                        " n_accepted) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (seq, r.kind, r.key, r.t_s, r.build(seq), r.image_id, r.n_patches,
                         r.n_accepted))
                    seqs.append(seq)
                    seq += 1
                if seqs:
                    self._meta_set("last_seq", str(seqs[-1]))
                for k, v in (meta or {}).items():
                    self._meta_set(k, v)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
            self._next_seq = seq
            return seqs

    def ack(self, seqs: list[int]) -> int:
        """Mark the reports with these seqs acknowledged; returns how many were new."""
        if not seqs:
            return 0
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            n = 0
            for s in seqs:
                n += self._db.execute("UPDATE report SET acked = 1 WHERE seq = ? AND acked = 0",
                                      (int(s),)).rowcount
            self._db.execute("COMMIT")
            return n

    def unacked_among(self, seqs: list[int]) -> list[int]:
        """Those of ``seqs`` that are reports of this log not yet acknowledged, sorted."""
        wanted = sorted({int(q) for q in seqs})
        out: list[int] = []
        with self._lock:
            for i in range(0, len(wanted), 500):
                part = wanted[i:i + 500]
                out += [int(q) for (q,) in self._db.execute(
                    f"SELECT seq FROM report WHERE acked = 0 AND seq IN "
                    f"({','.join('?' * len(part))})", part)]
        return sorted(out)

    # ----- sending -------------------------------------------------------------------------
    def due(self, now_wall_s: float, resend_after_s: float,
            max_backoff: int = 8) -> list[OutgoingReport]:
        """The reports to put on the wire now: within the window, lowest seq first, never sent
        or last sent at least ``resend_after_s * min(2 ** (sends - 1), max_backoff)`` wall
        seconds ago (backing off, so a slow scheduler is not buried in copies)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT seq, kind, key, payload, sends, last_sent_wall FROM report"
                " WHERE acked = 0 ORDER BY seq LIMIT ?", (self.window,)).fetchall()
        return [OutgoingReport(seq, kind, key, bytes(payload), sends)
                for seq, kind, key, payload, sends, last in rows
                if last is None
                or now_wall_s - last >= resend_after_s * min(2 ** max(sends - 1, 0), max_backoff)]

    def next_due(self, resend_after_s: float, max_backoff: int = 8) -> float:
        """When :meth:`due` next has a report to (re-)send, in the units of the times given to
        :meth:`mark_sent` (``inf`` when every report is acknowledged; ``-inf`` when one in
        the window was never sent)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT sends, last_sent_wall FROM report WHERE acked = 0 ORDER BY seq LIMIT ?",
                (self.window,)).fetchall()
        if any(last is None for _sends, last in rows):
            return -math.inf
        return min((last + resend_after_s * min(2 ** max(sends - 1, 0), max_backoff)
                    for sends, last in rows), default=math.inf)

    def mark_sent(self, seqs: list[int], now_wall_s: float) -> None:
        """Record that ``seqs`` went on the wire at ``now_wall_s`` (not durable-critical)."""
        if not seqs:
            return
        with self._lock:
            self._db.executemany(
                "UPDATE report SET sends = sends + 1, last_sent_wall = ? WHERE seq = ?",
                [(now_wall_s, s) for s in seqs])

    def reset_send_times(self, *, retried_only: bool = False) -> None:
        """Make unacknowledged reports due at once: all of them (after a restart of the rover)
        or only those already sent more than once (the link is back after a blackout or a
        scheduler restart, and their back-off would hold them)."""
        with self._lock:
            self._db.execute("UPDATE report SET last_sent_wall = NULL WHERE acked = 0"
                             + (" AND sends > 1" if retried_only else ""))

    # ----- reading -------------------------------------------------------------------------
    @property
    def pending(self) -> int:
        """Reports not yet acknowledged."""
        with self._lock:
            return self._db.execute("SELECT COUNT(*) FROM report WHERE acked = 0").fetchone()[0]

    def stats(self) -> dict[str, int]:
        """Counts over the whole log (see :func:`read_stats`)."""
        with self._lock:
            return _stats(self._db)

    def close(self) -> None:
        with self._lock:
            self._db.close()
            if self._lock_fd is not None:
                os.close(self._lock_fd)  # releases the flock
                self._lock_fd = None

    def __enter__(self) -> RoverOutbox:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _take_lock(path: Path) -> int:
    """An exclusive ``flock`` on the rover log, returned as its descriptor (held until
    :meth:`RoverOutbox.close`); ``ValueError`` naming the path when another process holds it
    or the file cannot be opened."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        if exc.errno == errno.EISDIR:
            raise ValueError(f"rover log {path} is a directory; give a file path") from None
        raise ValueError(f"rover log {path}: cannot open: {exc.strerror}") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        raise ValueError(f"rover log {path} is in use by another process (a rover simulator "
                         "already running on it?); one process per rover log: stop that one, "
                         "or give another --outbox") from None
    return fd


def _stats(db: sqlite3.Connection) -> dict[str, int]:
    row = db.execute(
        "SELECT COUNT(*), COALESCE(SUM(kind = 'image'), 0),"
        " COALESCE(SUM(kind = 'image' AND n_accepted > 0), 0),"
        " COALESCE(SUM(CASE WHEN kind = 'image' THEN n_accepted ELSE 0 END), 0),"
        " COALESCE(SUM(CASE WHEN kind = 'image' THEN n_patches - n_accepted ELSE 0 END), 0),"
        " COALESCE(SUM(acked = 0), 0), COALESCE(SUM(sends), 0),"
        " COALESCE(SUM(CASE WHEN sends > 1 THEN sends - 1 ELSE 0 END), 0) FROM report").fetchone()
    keys = ("reports", "images", "images_with_accepted", "patch_views_accepted",
            "patch_views_rejected", "unacked", "sends", "resends")
    return dict(zip(keys, (int(v) for v in row), strict=True))


def read_stats(path: str | Path) -> dict[str, int]:
    """Counts of a rover log read from outside (the mission runner, tests), read-only.

    Keys: reports, images, images_with_accepted (image reports with at least one accepted
    patch), patch_views_accepted, patch_views_rejected, unacked, sends, resends.
    """
    db = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    try:
        return _stats(db)
    finally:
        db.close()


def image_rows(path: str | Path) -> list[tuple[int, str, float, int, int]]:
    """Every image report in a rover log: (seq, image_id, t_s, n_patches, n_accepted)."""
    db = sqlite3.connect(f"file:{Path(path)}?mode=ro", uri=True)
    try:
        return [(int(a), str(b), float(c), int(d), int(e)) for a, b, c, d, e in db.execute(
            "SELECT seq, image_id, t_s, n_patches, n_accepted FROM report"
            " WHERE kind = 'image' ORDER BY seq")]
    finally:
        db.close()


def _read_only(path: str | Path) -> sqlite3.Connection:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"rover log {path}: no such file")
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True)


@dataclass(frozen=True)
class ReportRow:
    """One report of a rover log as stored: ``payload`` is the exact bytes sent, ``t_s`` the
    true mission time of the report (the payload's own ``t_s`` is what the rover believed,
    which a clock fault moves)."""

    seq: int
    kind: str
    key: str
    t_s: float
    payload: bytes
    image_id: str | None
    n_patches: int
    n_accepted: int
    acked: bool
    sends: int


def read_reports(path: str | Path, kind: str | None = None) -> list[ReportRow]:
    """Every report of a rover log (optionally of one ``kind``: state or image), in seq
    order, read-only."""
    sql = ("SELECT seq, kind, key, t_s, payload, image_id, n_patches, n_accepted, acked, sends"
           " FROM report")
    args: tuple = ()
    if kind is not None:
        sql, args = sql + " WHERE kind = ?", (kind,)
    db = _read_only(path)
    try:
        return [ReportRow(int(s), str(k), str(key), float(t), bytes(p),
                          None if i is None else str(i), int(n), int(a), bool(ack), int(sends))
                for s, k, key, t, p, i, n, a, ack, sends
                in db.execute(sql + " ORDER BY seq", args)]
    finally:
        db.close()


def read_meta(path: str | Path) -> dict[str, str]:
    """The ``meta`` entries of a rover log (its sender, last seq, and what the simulator keeps
    there: ``sim_snapshot``, ``link_counts``), read-only."""
    db = _read_only(path)
    try:
        return {str(k): str(v) for k, v in db.execute("SELECT key, value FROM meta")}
    finally:
        db.close()
