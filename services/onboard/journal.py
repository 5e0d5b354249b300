"""The scheduler's journal: every message and every plan, in SQLite (WAL), before any effect.

What must survive a crash (SIGKILL, power loss) lives here, on the rover's own storage:

- ``messages``: every message received, with its raw payload and decoded key fields, and its
  fate: ``accepted`` (applied), ``rejected`` (failed validation or refused; ``reason`` says
  why), ``duplicate`` (same sender and seq as an accepted one) or ``stale`` (older than what
  was applied; recorded, ignored by the planner). A (sender, seq) is accepted at most once,
  which a unique index enforces.
- ``plans``: every plan version published, with its route (for rebuilding), its wire form, the
  coverage it implied, and the planning state it was made from (``state``: JSON of
  :func:`state_to_json`; ``committed``: how many leading visits were kept as they were, not
  planned from that state), so ``planner.feasibility.check_plan`` can be re-run on any version
  from outside with the scheduler's own state (first leg and per-division charge included).
  The two published documents (``wire``, ``coverage``) are stored zlib-compressed: they are
  JSON that repeats itself (per-patch coverage is mostly zeros), and a plan is journaled at
  every repair; compression makes them several times smaller for a small part of a repair's
  time (docs/results/onboard.md, "The journal's compression"). Rows written raw (by journals
  that did not compress) still read: a JSON document starts with ``{``, a zlib stream never
  does.
- ``meta``: the scenario's identity (name and instance hash) and the rover id. A journal from
  another scenario or rover is refused at open with a message saying both.

A journal never lies (opening, :class:`Journal`): a file that exists is used only if it is a
whole, healthy skylight journal. An empty file, one that is not SQLite, truncated or corrupt
(``PRAGMA quick_check``), on a read-only file system or unwritable, or in use by another
process (an exclusive ``flock`` held for the journal's lifetime: one process per journal) is
refused with a :class:`JournalError` naming the path and what to do. A fresh journal is made
only when the file does not exist or the caller says ``new=True`` (the old file is then moved
aside, never deleted). A write that fails at run time (a full disk, an I/O error) is rolled
back whole and raised as :class:`JournalWriteError`: nothing of the batch is stored, so
nothing of it may be acknowledged, and the caller retries.

Rows are written in batches, one transaction per batch, committed (``synchronous=FULL``)
before the scheduler applies or acknowledges them; :meth:`Journal.record` is the only write
path for messages. One connection serves two threads (the scheduler's ingest thread writes
messages, its handler writes plans): a lock serialises every call, so transactions never
interleave.

Formats: 1 had no planning state in ``plans``; opening a format-1 journal migrates it in place
(two columns added; its old plans keep ``state`` NULL and say so to whoever checks them). Any
other format is refused with a message naming both.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import sqlite3
import threading
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

#: Bumped when the tables change; format 1 is migrated at open, anything else is refused.
JOURNAL_FORMAT = 2
#: What format 1 lacked, added by the migration (existing rows get NULL / 0).
_MIGRATE_1_TO_2 = ("ALTER TABLE plans ADD COLUMN state TEXT",
                   "ALTER TABLE plans ADD COLUMN committed INTEGER NOT NULL DEFAULT 0")
#: Rejected payloads are kept up to this many bytes (an oversize attack must not fill the disk).
MAX_STORED_REJECT_BYTES = 65_536

STATUSES = ("accepted", "rejected", "duplicate", "stale")
#: zlib level of the plan documents: level 1 gets most of level 6's compression in less of
#: its time, inside the repair budget (docs/results/onboard.md, "The journal's compression").
_BLOB_LEVEL = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS messages (
    id INTEGER PRIMARY KEY,
    received_utc TEXT NOT NULL,
    key TEXT NOT NULL,
    kind TEXT NOT NULL,
    sender TEXT,
    seq INTEGER,
    status TEXT NOT NULL CHECK (status IN ('accepted', 'rejected', 'duplicate', 'stale')),
    reason TEXT,
    t_s REAL,
    image_id TEXT,
    size_bytes INTEGER NOT NULL,
    payload BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS messages_sender_seq ON messages (sender, seq);
CREATE UNIQUE INDEX IF NOT EXISTS messages_accepted_once
    ON messages (sender, seq) WHERE status = 'accepted';
CREATE TABLE IF NOT EXISTS plans (
    version INTEGER PRIMARY KEY,
    created_utc TEXT NOT NULL,
    t_s REAL NOT NULL,
    based_on_state_seq INTEGER,
    method TEXT NOT NULL,
    reason TEXT NOT NULL,
    latency_s REAL NOT NULL,
    visits TEXT NOT NULL,
    wire BLOB,
    coverage BLOB,
    state TEXT,
    committed INTEGER NOT NULL DEFAULT 0
);
"""


class JournalError(ValueError):
    """The journal file cannot be used as it is; the message names the path and what to do."""


class JournalMismatch(JournalError):
    """The journal belongs to another scenario, instance, rover or format."""


class JournalWriteError(RuntimeError):
    """A write failed (disk full, I/O error) and was rolled back: nothing of it is stored."""


#: The first 16 bytes of every SQLite 3 database file.
_SQLITE_MAGIC = b"SQLite format 3\x00"


def _is_full(exc: BaseException) -> bool:
    return isinstance(exc, sqlite3.Error) and "full" in str(exc) or \
        isinstance(exc, OSError) and exc.errno == errno.ENOSPC


def _advice(path: Path, exc: BaseException) -> str:
    """What an operator should do about a failed journal write or open."""
    if _is_full(exc):
        return f"the disk holding {path} is full: free space there (nothing was stored)"
    if "readonly" in str(exc) or isinstance(exc, OSError) and exc.errno in (errno.EROFS,
                                                                            errno.EACCES):
        return f"{path} cannot be written (read-only file system or permissions): remount it " \
               "read-write or give a --journal on writable storage"
    return f"check the storage holding {path} ({exc})"


def _move_aside(path: Path) -> Path:
    """Rename a journal (and its -wal, -shm) to ``<name>.old-<UTC time>``; returns the new name."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S%f")
    target = path.with_name(f"{path.name}.old-{stamp}")
    for suffix in ("", "-wal", "-shm"):
        src = Path(str(path) + suffix)
        if src.exists():
            src.rename(Path(str(target) + suffix))
    return target


def check_journal_file(path: Path) -> None:
    """Refuse an existing journal file that cannot be a whole SQLite database.

    Raises
    ------
    JournalError
        A directory, an empty file, not SQLite, or shorter than its header says (truncated).
    """
    if path.is_dir():
        raise JournalError(f"journal {path} is a directory; give the path of a journal file")
    size = path.stat().st_size
    if size == 0:
        raise JournalError(
            f"journal {path} exists but is empty (0 bytes), so it holds nothing a scheduler "
            "wrote (a failed copy, or a disk that filled?). Restore it from a backup, or pass "
            "--new to start a fresh journal (the empty file is moved aside)")
    with path.open("rb") as f:
        head = f.read(100)
    if not head.startswith(_SQLITE_MAGIC):
        raise JournalError(f"journal {path}: not a SQLite journal (it starts with "
                           f"{head[:16]!r}); give the right file, or --new to start afresh")
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    # the header's page count is valid only when its "valid-for" counter matches
    pages = int.from_bytes(head[28:32], "big") if head[92:96] == head[24:28] else 0
    if len(head) < 100 or page < 512 or size % page or size < pages * page:
        raise JournalError(
            f"journal {path} is truncated ({size} bytes; its header says {pages} pages of "
            f"{page} bytes). Restore it from a backup, or pass --new to start afresh (it is "
            "moved aside, never deleted)")


@dataclass(frozen=True)
class MessageRow:
    """One journaled message. ``payload`` is the raw bytes as received."""

    key: str
    kind: str
    status: str
    payload: bytes
    sender: str | None = None
    seq: int | None = None
    reason: str | None = None
    t_s: float | None = None
    image_id: str | None = None
    received_utc: str = ""
    id: int | None = None

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"message status must be one of {STATUSES}, got {self.status!r}")


@dataclass(frozen=True)
class PlanRow:
    """One published plan version.

    ``visits`` is the route as ``[[node, arrive_s, start_s, depart_s], ...]`` (planner
    terms, so recovery needs no wire conversion); ``wire`` and ``coverage`` are the JSON
    published (compressed on disk, given back as published). ``state`` is the planning state
    of :func:`state_to_json` (None only for plans of a migrated format-1 journal); the first
    ``committed`` visits were kept from the previous version (the visit in progress) and the
    rest was planned from ``state``.
    """

    version: int
    t_s: float
    method: str
    reason: str
    latency_s: float
    visits: list
    based_on_state_seq: int | None = None
    wire: bytes | None = None
    coverage: bytes | None = None
    created_utc: str = ""
    state: dict | None = None
    committed: int = 0


def _pack(doc: bytes | None) -> bytes | None:
    return None if doc is None else zlib.compress(doc, _BLOB_LEVEL)


def _unpack(blob: bytes | None) -> bytes | None:
    """A stored plan document as published (raw rows of older journals pass through)."""
    if blob is None:
        return None
    blob = bytes(blob)
    return blob if blob[:1] == b"{" else zlib.decompress(blob)


def _now() -> str:
    return datetime.now(UTC).isoformat()


def state_to_json(state: Any, *, forbidden: frozenset[int] = frozenset(),
                  views_through_row: int | None = None) -> dict:
    """The journal's form of a ``planner.state.MissionState`` a plan was made from.

    Views are referenced, not copied (they grow with the mission; a plan is journaled every
    few seconds): ``n_views`` accepted views, namely those of the accepted image messages with
    journal row id ``<= views_through_row``. ``forbidden_nodes`` are the nodes the ground
    excluded (the planner sees them as visited, ``planner.replan.planning_state``).
    """
    return {"t_s": float(state.t_s), "site": int(state.site),
            "distance_travelled_m": float(state.distance_travelled_m),
            "distance_in_division_m": float(state.distance_in_division_m),
            "visited_nodes": sorted(int(n) for n in state.visited_nodes),
            "forbidden_nodes": sorted(int(n) for n in forbidden),
            "n_views": int(len(state.views_patch)), "views_through_row": views_through_row,
            "stored_B": float(getattr(state, "stored_B", 0.0))}


def state_from_json(d: dict, n_ratings: int) -> Any:
    """The ``MissionState`` to check a journaled plan against: visited and forbidden nodes
    both count as visited (as the scheduler checked it); views left empty (feasibility does
    not depend on them; rebuild them from the referenced messages to score).

    Raises
    ------
    ValueError
        A field is missing or has the wrong type (names it).
    """
    from services.onboard.mission_state import build_mission_state

    try:
        visited = frozenset(int(n) for n in d["visited_nodes"]) | \
            frozenset(int(n) for n in d.get("forbidden_nodes", ()))
        return build_mission_state(n_ratings, t_s=float(d["t_s"]), site=int(d["site"]),
                                   distance_travelled_m=float(d["distance_travelled_m"]),
                                   distance_in_division_m=float(d["distance_in_division_m"]),
                                   visited_nodes=visited,
                                   stored_B=float(d.get("stored_B", 0.0)))
    except KeyError as exc:
        raise ValueError(f"journaled plan state has no field {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ValueError(f"journaled plan state is malformed: {exc}") from None


class Journal:
    """An open journal.

    Parameters
    ----------
    path : str or Path
        SQLite file (created with its directory if missing).
    scenario : str
        Scenario name stored at creation and checked at every later open.
    instance_hash : str
        Instance content hash, checked likewise.
    rover : str, optional
        Rover id, checked likewise (a journal without one, from before, is given it).
    new : bool
        Start a fresh journal even if the file exists (it is moved aside, never deleted).

    Raises
    ------
    JournalMismatch
        The file was created for another scenario, instance or rover, or by another format.
    JournalError
        The file is a directory, empty, not SQLite, truncated, corrupt, read-only, on a full
        disk or in use by another process (see the module docstring).
    """

    def __init__(self, path: str | Path, *, scenario: str, instance_hash: str,
                 rover: str | None = None, new: bool = False) -> None:
        self.path = Path(path)
        self._lock = threading.RLock()
        self._lock_fd: int | None = None
        self._held = False  # this object took the file's lock
        if new and self.path.exists():
            self._take_lock()  # not while another process uses it
            self._release_lock()
            self.moved_aside: Path | None = _move_aside(self.path)
        else:
            self.moved_aside = None
        existed = self.path.exists()
        if existed:
            check_journal_file(self.path)
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise JournalError(f"journal {self.path}: cannot make its folder: "
                                   f"{_advice(self.path, exc)}") from None
        try:
            self._open(existed, scenario, instance_hash, rover)
        except BaseException:
            if not existed and self._held:  # a file this call created and locked, and could
                # not make a journal of (a full disk): leave nothing behind, or the next start
                # would find it empty (never another process's file: that one holds the lock)
                for suffix in ("", "-wal", "-shm"):
                    Path(str(self.path) + suffix).unlink(missing_ok=True)
            raise

    def _open(self, existed: bool, scenario: str, instance_hash: str,
              rover: str | None) -> None:
        self._take_lock()
        self._held = True
        try:
            self._check_writable()
            # check_same_thread off: the handler thread writes, the Zenoh query thread reads
            # counters through the scheduler's lock, never concurrently with a write
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
        except (OSError, sqlite3.Error) as exc:
            self._release_lock()
            raise JournalError(f"journal {self.path}: cannot open: "
                               f"{_advice(self.path, exc)}") from None
        try:
            if existed:
                self._check_healthy()
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)
        except (sqlite3.DatabaseError, JournalError) as exc:
            self.close()
            if isinstance(exc, JournalError):
                raise
            if _is_full(exc) or "readonly" in str(exc):
                raise JournalError(f"journal {self.path}: cannot open: "
                                   f"{_advice(self.path, exc)}") from None
            raise JournalError(f"journal {self.path}: not a SQLite journal ({exc}); restore "
                               "it from a backup, or --new to start afresh") from None
        self._check_identity(scenario, instance_hash, rover)

    def _take_lock(self) -> None:
        """An exclusive ``flock`` on the journal file, held until :meth:`close`: a second
        process (a second scheduler on the same file) is refused, not left to corrupt it."""
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM):
                try:  # a read-only file: still say whether someone else has it
                    fd = os.open(self.path, os.O_RDONLY)
                except OSError:
                    raise JournalError(f"journal {self.path}: {_advice(self.path, exc)}") \
                        from None
            else:
                raise JournalError(f"journal {self.path}: cannot open: "
                                   f"{_advice(self.path, exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)
            raise JournalError(
                f"journal {self.path} is in use by another process (a scheduler already "
                "running on it?); one process per journal: stop that one, or give another "
                "--journal") from None
        self._lock_fd = fd

    def _release_lock(self) -> None:
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # closing the descriptor releases the flock
            self._lock_fd = None

    def _check_writable(self) -> None:
        folder = self.path.parent
        st = os.statvfs(folder)
        if st.f_flag & os.ST_RDONLY:
            raise OSError(errno.EROFS, "read-only file system", str(folder))
        if not os.access(self.path, os.W_OK) or not os.access(folder, os.W_OK):
            raise OSError(errno.EACCES, "not writable", str(self.path))

    def _check_healthy(self) -> None:
        """``PRAGMA quick_check`` of an existing file: a scribbled page is refused at open,
        not met as a traceback in the middle of a recovery."""
        try:
            rows = [r[0] for r in self._db.execute("PRAGMA quick_check(5)")]
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"journal {self.path} is corrupt ({exc}); restore it from a "
                               "backup, or --new to start afresh") from None
        if rows != ["ok"]:
            raise JournalError(f"journal {self.path} is corrupt ({'; '.join(rows)[:300]}); "
                               "restore it from a backup, or --new to start afresh")
        tables = {r[0] for r in self._db.execute(
            "SELECT name FROM sqlite_master WHERE type = 'table'")}
        if "meta" not in tables:
            raise JournalError(f"journal {self.path}: a SQLite file, but not a skylight "
                               "journal (no meta table); give the right file, or --new")

    def _check_identity(self, scenario: str, instance_hash: str, rover: str | None) -> None:
        meta = dict(self._db.execute("SELECT key, value FROM meta"))
        want = {"scenario": scenario, "instance_hash": instance_hash,
                "journal_format": str(JOURNAL_FORMAT)}
        if rover is not None:
            want["rover"] = rover
        if not meta:
            self._write_meta([*want.items(), ("created_utc", _now())])
            return
        if meta.get("journal_format") not in ("1", want["journal_format"]):
            self.close()
            raise JournalMismatch(f"journal {self.path}: format {meta.get('journal_format')}, "
                                  f"expected {JOURNAL_FORMAT} (or 1, which is migrated); move "
                                  "it away to start afresh")
        if (meta.get("scenario"), meta.get("instance_hash")) != (scenario, instance_hash):
            self.close()
            raise JournalMismatch(
                f"journal {self.path} belongs to scenario {meta.get('scenario')!r} (instance "
                f"{meta.get('instance_hash')}), not {scenario!r} (instance {instance_hash}); "
                "use another --journal or move that file away")
        if rover is not None and meta.get("rover", rover) != rover:
            self.close()
            raise JournalMismatch(
                f"journal {self.path} belongs to rover {meta['rover']!r}, not {rover!r}; "
                "use that rover's --rover or another --journal")
        if rover is not None and "rover" not in meta:  # older journals learn their rover once
            self._write_meta([("rover", rover)])
        if meta["journal_format"] == "1":  # only our own journal is migrated, never a foreign one
            self._migrate_from_1()

    def _write_meta(self, items: list[tuple[str, str]]) -> None:
        try:
            self._db.execute("BEGIN")
            self._db.executemany("INSERT INTO meta VALUES (?, ?)", items)
            self._db.execute("COMMIT")
        except sqlite3.Error as exc:
            self._rollback()
            self.close()
            raise JournalError(f"journal {self.path}: cannot write: "
                               f"{_advice(self.path, exc)}") from None

    def _rollback(self) -> None:
        """Roll back if a transaction is open; SQLite has already rolled back after some
        errors (a full disk), and a failing ROLLBACK must not hide the error that caused it."""
        try:
            if self._db.in_transaction:
                self._db.execute("ROLLBACK")
        except sqlite3.Error:
            pass

    def _migrate_from_1(self) -> None:
        """Format 1 -> 2 in one transaction: the plans' state columns (NULL for old plans)."""
        cols = {r[1] for r in self._db.execute("PRAGMA table_info(plans)")}
        self._db.execute("BEGIN IMMEDIATE")
        try:
            for sql, col in zip(_MIGRATE_1_TO_2, ("state", "committed"), strict=True):
                if col not in cols:
                    self._db.execute(sql)
            self._db.execute("UPDATE meta SET value = ? WHERE key = 'journal_format'",
                             (str(JOURNAL_FORMAT),))
            self._db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise

    def close(self) -> None:
        with self._lock:
            db = getattr(self, "_db", None)
            if db is not None:
                db.close()
            self._release_lock()

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- writes ----------------------------------------------------------------------
    def record(self, rows: Sequence[MessageRow]) -> list[MessageRow]:
        """Write a batch of messages in one committed transaction.

        An ``accepted`` row whose (sender, seq) is already accepted is stored as
        ``duplicate`` instead (the unique index decides, so this holds across restarts and
        batches). Returns the rows as stored (status possibly changed, ids filled in).
        """
        with self._lock:
            try:
                return self._record(rows)
            except sqlite3.Error as exc:
                self._rollback()
                raise JournalWriteError(f"journal {self.path}: {len(rows)} messages not "
                                        f"stored: {_advice(self.path, exc)}") from exc

    def _record(self, rows: Sequence[MessageRow]) -> list[MessageRow]:
        out = []
        now = _now()
        self._db.execute("BEGIN IMMEDIATE")
        try:
            for r in rows:
                payload = r.payload if r.status != "rejected" else \
                    r.payload[:MAX_STORED_REJECT_BYTES]
                args = [r.received_utc or now, r.key, r.kind, r.sender, r.seq, r.status,
                        r.reason, r.t_s, r.image_id, len(r.payload), payload]
                try:
                    cur = self._db.execute(
                        "INSERT INTO messages (received_utc, key, kind, sender, seq, status, "
                        "reason, t_s, image_id, size_bytes, payload) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", args)
                    stored = r
                except sqlite3.IntegrityError:
                    args[5], args[6] = "duplicate", "same sender and seq already accepted"
                    cur = self._db.execute(
                        "INSERT INTO messages (received_utc, key, kind, sender, seq, status, "
                        "reason, t_s, image_id, size_bytes, payload) "
                        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", args)
                    stored = MessageRow(**{**r.__dict__, "status": "duplicate",
                                           "reason": args[6]})
                out.append(MessageRow(**{**stored.__dict__, "id": cur.lastrowid,
                                         "received_utc": args[0]}))
            self._db.execute("COMMIT")
        except BaseException:
            self._rollback()
            raise
        return out

    def record_plan(self, row: PlanRow) -> None:
        """Write one plan version (committed)."""
        state = json.dumps(row.state) if row.state is not None else None
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute(
                    "INSERT INTO plans (version, created_utc, t_s, based_on_state_seq, method, "
                    "reason, latency_s, visits, wire, coverage, state, committed) "
                    "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    (row.version, row.created_utc or _now(), row.t_s, row.based_on_state_seq,
                     row.method, row.reason, row.latency_s, json.dumps(row.visits),
                     _pack(row.wire), _pack(row.coverage), state, int(row.committed)))
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                self._rollback()
                raise JournalWriteError(f"journal {self.path}: plan v{row.version} not stored: "
                                        f"{_advice(self.path, exc)}") from exc
            except BaseException:
                self._rollback()
                raise

    def quarantine(self, rows: Sequence[tuple[int, str]]) -> None:
        """Mark accepted rows that cannot be applied as rejected (``(id, reason)`` pairs), in
        one transaction: recovery skips them from now on, and the reason says why."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.executemany(
                    "UPDATE messages SET status = 'rejected', reason = ? WHERE id = ?",
                    [(f"quarantined at recovery: {reason}"[:2000], i) for i, reason in rows])
                self._db.execute("COMMIT")
            except sqlite3.Error as exc:
                self._rollback()
                raise JournalWriteError(f"journal {self.path}: quarantine not stored: "
                                        f"{_advice(self.path, exc)}") from exc

    # ----- reads -----------------------------------------------------------------------
    def messages(self, status: str | None = None) -> Iterator[MessageRow]:
        """Journaled messages in arrival order (optionally of one status)."""
        sql = ("SELECT id, received_utc, key, kind, sender, seq, status, reason, t_s, image_id, "
               "payload FROM messages")
        args: tuple = ()
        if status is not None:
            sql += " WHERE status = ?"
            args = (status,)
        with self._lock:
            rows = self._db.execute(sql + " ORDER BY id", args).fetchall()
        for row in rows:
            yield MessageRow(id=row[0], received_utc=row[1], key=row[2], kind=row[3],
                             sender=row[4], seq=row[5], status=row[6], reason=row[7],
                             t_s=row[8], image_id=row[9], payload=bytes(row[10]))

    _PLAN_COLUMNS = ("SELECT version, created_utc, t_s, based_on_state_seq, method, reason, "
                     "latency_s, visits, wire, coverage, state, committed FROM plans ")

    @staticmethod
    def _plan_row(row: tuple) -> PlanRow:
        return PlanRow(version=row[0], created_utc=row[1], t_s=row[2], based_on_state_seq=row[3],
                       method=row[4], reason=row[5], latency_s=row[6], visits=json.loads(row[7]),
                       wire=_unpack(row[8]), coverage=_unpack(row[9]),
                       state=json.loads(row[10]) if row[10] is not None else None,
                       committed=int(row[11]))

    def latest_plan(self) -> PlanRow | None:
        """The highest plan version, or None."""
        with self._lock:
            row = self._db.execute(self._PLAN_COLUMNS + "ORDER BY version DESC LIMIT 1").fetchone()
        return None if row is None else self._plan_row(row)

    def plans(self) -> Iterator[PlanRow]:
        """Every journaled plan version, oldest first, documents as published."""
        with self._lock:
            rows = self._db.execute(self._PLAN_COLUMNS + "ORDER BY version").fetchall()
        for row in rows:
            yield self._plan_row(row)

    def counts(self) -> dict[str, int]:
        """Rows per status (every status present, zero included)."""
        with self._lock:
            got = dict(self._db.execute("SELECT status, COUNT(*) FROM messages GROUP BY status"))
        return {s: int(got.get(s, 0)) for s in STATUSES}

    def n_messages(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM messages").fetchone()[0])

    def n_plans(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM plans").fetchone()[0])

    def holds(self, sender: str, seqs: Sequence[int]) -> list[int]:
        """Which of ``seqs`` of ``sender`` the journal holds (any status), sorted: the
        ``journaled`` queryable's answer (thread-safe, like every method here)."""
        wanted = sorted({int(q) for q in seqs})
        held: list[int] = []
        with self._lock:
            for i in range(0, len(wanted), 500):  # SQLite's bound on host parameters
                part = wanted[i:i + 500]
                held += [int(q) for (q,) in self._db.execute(
                    f"SELECT DISTINCT seq FROM messages WHERE sender = ? AND seq IN "
                    f"({','.join('?' * len(part))})", (sender, *part))]
        return sorted(held)

    def highest_seq(self) -> dict[str, int]:
        """Highest journaled seq per sender (any status)."""
        with self._lock:
            return {s: int(q) for s, q in self._db.execute(
                "SELECT sender, MAX(seq) FROM messages WHERE sender IS NOT NULL AND seq IS NOT "
                "NULL GROUP BY sender")}


# ----- reading a journal from outside (the mission runner's audit, tests) -------------------


def _read_only(path: str | Path) -> sqlite3.Connection:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"journal {path}: no such file")
    return sqlite3.connect(f"file:{path}?mode=ro", uri=True)


def read_messages(path: str | Path, status: str | None = None) -> list[MessageRow]:
    """Every journaled message of the journal file at ``path`` (optionally of one status), in
    arrival order, read-only: no identity check, nothing created or migrated."""
    sql = ("SELECT id, received_utc, key, kind, sender, seq, status, reason, t_s, image_id, "
           "payload FROM messages")
    args: tuple = ()
    if status is not None:
        sql, args = sql + " WHERE status = ?", (status,)
    db = _read_only(path)
    try:
        rows = db.execute(sql + " ORDER BY id", args).fetchall()
    finally:
        db.close()
    return [MessageRow(id=r[0], received_utc=r[1], key=r[2], kind=r[3], sender=r[4], seq=r[5],
                       status=r[6], reason=r[7], t_s=r[8], image_id=r[9], payload=bytes(r[10]))
            for r in rows]


def read_plans(path: str | Path) -> list[PlanRow]:
    """Every plan version of the journal file at ``path``, oldest first, read-only. A format-1
    journal not yet migrated reads too: its plans have ``state`` None and ``committed`` 0."""
    db = _read_only(path)
    try:
        cols = {r[1] for r in db.execute("PRAGMA table_info(plans)")}
        sql = Journal._PLAN_COLUMNS
        if "state" not in cols:
            sql = sql.replace("state, committed", "NULL, 0")
        rows = db.execute(sql + "ORDER BY version").fetchall()
    finally:
        db.close()
    return [Journal._plan_row(r) for r in rows]
