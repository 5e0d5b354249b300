"""The SQLite journal: batches, duplicates once, identity check, survival across reopen."""

from __future__ import annotations

import sqlite3

import pytest

from services.onboard.journal import Journal, JournalMismatch, MessageRow, PlanRow


def _row(seq, status="accepted", sender="r1", **kw):
    return MessageRow(key="skylight/r1/image", kind="image", status=status, sender=sender,
                      seq=seq, payload=b'{"x": %d}' % seq, **kw)


def test_batch_and_reopen(tmp_path):
    """Rows written in a batch are there, in order, after closing and reopening."""
    path = tmp_path / "j.sqlite"
    with Journal(path, scenario="s", instance_hash="h") as j:
        stored = j.record([_row(1), _row(2), _row(3, "rejected", reason="bad")])
        assert [r.id for r in stored] == [1, 2, 3]
        j.record_plan(PlanRow(version=1, t_s=0.0, method="repair", reason="start",
                              latency_s=0.01, visits=[[3, 0.0, 1.0, 2.0]]))
    with Journal(path, scenario="s", instance_hash="h") as j:
        assert [r.seq for r in j.messages("accepted")] == [1, 2]
        assert j.counts() == {"accepted": 2, "rejected": 1, "duplicate": 0, "stale": 0}
        assert j.latest_plan().visits == [[3, 0.0, 1.0, 2.0]]
        assert j.highest_seq() == {"r1": 3}


def test_duplicate_accepted_once(tmp_path):
    """The same sender and seq is accepted once; later copies are stored as duplicates."""
    with Journal(tmp_path / "j.sqlite", scenario="s", instance_hash="h") as j:
        j.record([_row(5)])
        again = j.record([_row(5), _row(5, sender="r2")])
        assert [r.status for r in again] == ["duplicate", "accepted"]
        assert j.counts()["accepted"] == 2 and j.counts()["duplicate"] == 1


def test_other_scenario_refused(tmp_path):
    """A journal from another scenario is refused with both identities in the message."""
    path = tmp_path / "j.sqlite"
    Journal(path, scenario="tiny", instance_hash="aaa").close()
    with pytest.raises(JournalMismatch, match=r"belongs to scenario 'tiny'.*not 'lacus'"):
        Journal(path, scenario="lacus", instance_hash="bbb")


def test_not_a_database(tmp_path):
    """A file that is not SQLite is refused with a clear message."""
    path = tmp_path / "j.sqlite"
    path.write_bytes(b"hello, this is not a database" * 100)
    with pytest.raises(ValueError, match="not a SQLite journal"):
        Journal(path, scenario="s", instance_hash="h")


def test_wal_mode_and_rejected_payload_capped(tmp_path):
    """The journal runs in WAL mode; a huge rejected payload is stored truncated with its size."""
    path = tmp_path / "j.sqlite"
    with Journal(path, scenario="s", instance_hash="h") as j:
        j.record([MessageRow(key="k", kind="image", status="rejected", payload=b"x" * 10**6,
                             reason="oversize")])
    db = sqlite3.connect(path)
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    size, stored = db.execute("SELECT size_bytes, length(payload) FROM messages").fetchone()
    assert (size, stored) == (10**6, 65_536)


def test_bad_status():
    """An unknown status is a ValueError."""
    with pytest.raises(ValueError, match="status"):
        _row(1, status="lost")


_FORMAT_1_PLANS = """CREATE TABLE plans (version INTEGER PRIMARY KEY, created_utc TEXT NOT NULL,
    t_s REAL NOT NULL, based_on_state_seq INTEGER, method TEXT NOT NULL, reason TEXT NOT NULL,
    latency_s REAL NOT NULL, visits TEXT NOT NULL, wire BLOB, coverage BLOB)"""


def _format_1_journal(path, scenario="s"):
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
    db.executemany("INSERT INTO meta VALUES (?, ?)", [("scenario", scenario),
                                                      ("instance_hash", "h"),
                                                      ("journal_format", "1")])
    db.execute(_FORMAT_1_PLANS)
    db.execute("INSERT INTO plans VALUES (1, 'x', 0.0, NULL, 'repair', 'start', 0.01, "
               "'[[3, 0.0, 1.0, 2.0]]', NULL, NULL)")
    db.commit()
    db.close()


def test_plan_state_round_trips(tmp_path):
    """A plan's planning state and committed count come back as written, as a MissionState."""
    import numpy as np

    from planner.state import MissionState
    from services.onboard.journal import state_from_json, state_to_json

    st = MissionState(t_s=12.5, site=2, distance_travelled_m=30.0, distance_in_division_m=7.5,
                      views_patch=np.array([1, 4]),
                      views_ratings_deg=np.array([[10, 20], [5, 6]], dtype=np.int32),
                      visited_nodes=frozenset({3, 8}))
    d = state_to_json(st, forbidden=frozenset({11}), views_through_row=42)
    with Journal(tmp_path / "j.sqlite", scenario="s", instance_hash="h") as j:
        j.record_plan(PlanRow(version=1, t_s=12.5, method="repair", reason="r", latency_s=0.0,
                              visits=[[3, 0.0, 1.0, 2.0]], state=d, committed=1))
        row = j.latest_plan()
    assert row.committed == 1 and row.state == d
    assert row.state["n_views"] == 2 and row.state["views_through_row"] == 42
    back = state_from_json(row.state, n_ratings=2)
    assert (back.t_s, back.site, back.distance_travelled_m, back.distance_in_division_m) == \
        (12.5, 2, 30.0, 7.5)
    assert back.visited_nodes == {3, 8, 11} and back.views_ratings_deg.shape == (0, 2)
    with pytest.raises(ValueError, match="site"):
        state_from_json({k: v for k, v in d.items() if k != "site"}, 2)


def test_plan_documents_are_stored_compressed_and_read_back_as_published(tmp_path):
    """The wire plan and coverage come back byte for byte; on disk they take a fraction of
    their size; a row stored raw by an earlier version still reads."""
    import json

    wire = json.dumps({"visits": [{"site": f"s{i % 7}", "patches": list(range(i % 30))}
                                  for i in range(400)]}).encode()
    coverage = json.dumps({"patches": [{"patch": k, "views": 0, "score": 0.0}
                                       for k in range(2000)]}).encode()
    path = tmp_path / "j.sqlite"
    with Journal(path, scenario="s", instance_hash="h") as j:
        for version in (1, 2):
            j.record_plan(PlanRow(version=version, t_s=0.0, method="repair", reason="r",
                                  latency_s=0.0, visits=[], wire=wire, coverage=coverage))
        j.record_plan(PlanRow(version=3, t_s=0.0, method="repair", reason="r", latency_s=0.0,
                              visits=[]))
    db = sqlite3.connect(path)
    stored = db.execute("SELECT length(wire) + length(coverage) FROM plans WHERE version = 1")
    assert stored.fetchone()[0] < (len(wire) + len(coverage)) / 4
    db.execute("UPDATE plans SET wire = ?, coverage = ? WHERE version = 2", (wire, coverage))
    db.commit()
    db.close()
    with Journal(path, scenario="s", instance_hash="h") as j:
        rows = list(j.plans())
        assert [r.version for r in rows] == [1, 2, 3]
        assert all((r.wire, r.coverage) == (wire, coverage) for r in rows[:2])
        assert (rows[2].wire, rows[2].coverage) == (None, None)
        assert j.latest_plan().version == 3


def test_format_1_journal_is_migrated(tmp_path):
    """A format-1 journal (no plan state) opens as format 2; its old plans have no state."""
    path = tmp_path / "old.sqlite"
    _format_1_journal(path)
    with Journal(path, scenario="s", instance_hash="h") as j:
        old = j.latest_plan()
        assert old.visits == [[3, 0.0, 1.0, 2.0]] and old.state is None and old.committed == 0
        j.record_plan(PlanRow(version=2, t_s=1.0, method="repair", reason="r", latency_s=0.0,
                              visits=[], state={"t_s": 1.0}))
        assert j.latest_plan().state == {"t_s": 1.0}
    db = sqlite3.connect(path)
    assert db.execute("SELECT value FROM meta WHERE key='journal_format'").fetchone() == ("2",)
    db.close()


def test_unknown_format_refused_and_foreign_old_journal_left_alone(tmp_path):
    """A journal of an unknown format is refused naming it; another scenario's format-1
    journal is refused without being migrated."""
    path = tmp_path / "future.sqlite"
    _format_1_journal(path)
    db = sqlite3.connect(path)
    db.execute("UPDATE meta SET value = '9' WHERE key = 'journal_format'")
    db.commit()
    db.close()
    with pytest.raises(JournalMismatch, match="format 9, expected 2"):
        Journal(path, scenario="s", instance_hash="h")
    other = tmp_path / "other.sqlite"
    _format_1_journal(other, scenario="elsewhere")
    with pytest.raises(JournalMismatch, match="elsewhere"):
        Journal(other, scenario="s", instance_hash="h")
    db = sqlite3.connect(other)
    assert db.execute("SELECT value FROM meta WHERE key='journal_format'").fetchone() == ("1",)
    db.close()


def test_concurrent_writers_do_not_interleave_transactions(tmp_path):
    """Messages from one thread and plans from another, at once, all land (the lock)."""
    import threading

    with Journal(tmp_path / "j.sqlite", scenario="s", instance_hash="h") as j:
        def plans():
            for v in range(1, 101):
                j.record_plan(PlanRow(version=v, t_s=0.0, method="repair", reason="r",
                                      latency_s=0.0, visits=[]))
        t = threading.Thread(target=plans)
        t.start()
        for i in range(100):
            j.record([_row(2 * i), _row(2 * i + 1)])
        t.join()
        assert j.n_messages() == 200 and j.n_plans() == 100


# ----- the read-only readers (the mission audit's view of a journal) -----------------------------


def test_readers_give_what_the_journal_holds_without_opening_it(tmp_path):
    """read_messages and read_plans see every row as the Journal does, and write nothing."""
    from services.onboard.journal import read_messages, read_plans

    path = tmp_path / "j.sqlite"
    with Journal(path, scenario="s", instance_hash="h") as j:
        j.record([_row(1), _row(2, "rejected", reason="bad"), _row(1)])
        j.record_plan(PlanRow(version=1, t_s=0.0, method="repair", reason="start",
                              latency_s=0.01, visits=[[3, 0.0, 1.0, 2.0]], wire=b'{"v": 1}',
                              state={"t_s": 0.0}, committed=0))
        want_messages, want_plans = list(j.messages()), list(j.plans())
    before = path.read_bytes()
    assert read_messages(path) == want_messages
    assert [m.status for m in read_messages(path, "duplicate")] == ["duplicate"]
    assert read_plans(path) == want_plans and want_plans[0].wire == b'{"v": 1}'
    assert path.read_bytes() == before


def test_readers_read_a_format_1_journal_unmigrated(tmp_path):
    """An old journal reads as it is (no state), and is left at format 1."""
    from services.onboard.journal import read_plans

    path = tmp_path / "old.sqlite"
    _format_1_journal(path)
    (plan,) = read_plans(path)
    assert plan.visits == [[3, 0.0, 1.0, 2.0]] and plan.state is None and plan.committed == 0
    db = sqlite3.connect(path)
    assert db.execute("SELECT value FROM meta WHERE key='journal_format'").fetchone() == ("1",)
    db.close()


def test_readers_name_a_missing_journal(tmp_path):
    """A journal that is not there is a FileNotFoundError naming the path, not a new file."""
    from services.onboard.journal import read_messages, read_plans

    for read in (read_messages, read_plans):
        with pytest.raises(FileNotFoundError, match="none.sqlite"):
            read(tmp_path / "none.sqlite")
    assert not (tmp_path / "none.sqlite").exists()
