"""Tests for services.onboard.rover_outbox's read-only readers: the rover log as the audit reads it."""

from __future__ import annotations

import pytest

from services.onboard.rover_outbox import RoverOutbox, read_meta, read_reports, read_stats


@pytest.fixture
def log(tmp_path):
    """A rover log with a state, two images (one acknowledged) and two meta entries."""
    path = tmp_path / "rover.sqlite"
    with RoverOutbox(path, "r1") as box:
        s = box.add("state", "skylight/r1/state", 1.0, lambda q: b'{"state": %d}' % q)
        a = box.add("image", "skylight/r1/image", 2.0, lambda q: b'{"a": %d}' % q,
                    image_id="a", n_patches=3, n_accepted=2)
        b = box.add("image", "skylight/r1/image", 3.0, lambda q: b"{}", image_id="b",
                    n_patches=1)
        box.mark_sent([s, a, b], 10.0)
        box.mark_sent([a], 11.0)
        box.ack([a])
        box.set_meta("sim_snapshot", '{"odometer_m": 4.0}')
    return path, (s, a, b)


def test_read_reports_in_seq_order_with_payloads_as_sent(log):
    """Every report comes back typed, with its exact payload, counts, ack and sends."""
    path, (s, a, b) = log
    rows = read_reports(path)
    assert [r.seq for r in rows] == [s, a, b]
    st, im, _ = rows
    assert (st.kind, st.key, st.t_s, st.payload, st.image_id) == (
        "state", "skylight/r1/state", 1.0, b'{"state": %d}' % s, None)
    assert (im.image_id, im.n_patches, im.n_accepted, im.acked, im.sends) == ("a", 3, 2, True, 2)
    assert [r.seq for r in read_reports(path, "image")] == [a, b]
    assert read_stats(path)["unacked"] == 2


def test_read_meta_has_the_owner_and_what_the_simulator_keeps(log):
    """The meta table: the sender written at creation, the last seq, the simulator's entries."""
    path, (_s, _a, b) = log
    meta = read_meta(path)
    assert meta["sender"] == "r1" and meta["last_seq"] == str(b)
    assert meta["sim_snapshot"] == '{"odometer_m": 4.0}'


def test_readers_name_a_missing_log(tmp_path):
    """Reading a log that is not there is a FileNotFoundError naming it; no file is made."""
    for read in (read_reports, read_meta):
        with pytest.raises(FileNotFoundError, match="rover log .*none.sqlite"):
            read(tmp_path / "none.sqlite")
    assert not (tmp_path / "none.sqlite").exists()


def test_a_second_process_on_one_outbox_is_refused(tmp_path):
    """One process per rover log: a second opener is refused with the path (a lock)."""
    import subprocess
    import sys

    path = tmp_path / "rover.sqlite"
    with RoverOutbox(path, "r1"):
        code = ("import sys\nfrom services.onboard.rover_outbox import RoverOutbox\n"
                f"try:\n    RoverOutbox({str(path)!r}, 'r1')\nexcept ValueError as e:\n"
                "    print(e); sys.exit(3)\n")
        proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              timeout=60)
        assert proc.returncode == 3, proc.stderr
        assert str(path) in proc.stdout and "in use by another process" in proc.stdout
    RoverOutbox(path, "r1").close()  # free again once the first one closed


@pytest.mark.parametrize("content, says", [
    (b"this is not a database at all" * 100, "is not a rover log"),
    (None, "is a SQLite file but not a rover log"),
])
def test_a_file_that_is_not_an_outbox_is_refused_with_its_path(tmp_path, content, says):
    """Not SQLite, or SQLite of something else: a clear error naming the file."""
    import sqlite3

    path = tmp_path / "other.sqlite"
    if content is None:
        db = sqlite3.connect(path)
        db.execute("CREATE TABLE journal (x)")
        db.commit()
        db.close()
    else:
        path.write_bytes(content)
    with pytest.raises(ValueError, match=says) as err:
        RoverOutbox(path, "r1")
    assert str(path) in str(err.value)
