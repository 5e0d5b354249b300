"""The attacks an open bus invites, made by a hostile local process against a `skylight
mission` as a user runs it: a plan claiming the scheduler with version 10^6, forged acks
through a scheduler outage, the scheduler's liveliness token squatted. By default (mutual TLS)
the attacker never gets in; with ``--insecure`` it gets in, and the rover's own checks still
refuse the plan jump and the forged acks."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from services.onboard.journal import read_messages

pytestmark = pytest.mark.timeout(1800)

ROOT = Path(__file__).resolve().parents[3]
TINY = ROOT / "scenarios" / "tiny.toml"
HOSTILE = Path(__file__).with_name("hostile_client.py")
#: The scheduler is killed a quarter of the way in and restarted 10 % of the mission later: an
#: outage the forged acks have to themselves.
OUTAGE = """
[[fault]]
kind = "scheduler_kill"
at_frac = 0.25
down_frac = 0.10
"""


def _env() -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("SKYLIGHT_DEBUG", None)
    return env


def _attacked_mission(tmp_path: Path, *flags: str, squat: bool) -> tuple[int, dict, dict, Path]:
    """`skylight mission tiny --faults OUTAGE --report DIR *flags` with the hostile client
    started as soon as the runner names its endpoint; (exit code, report, attacker's account,
    report dir)."""
    faults = tmp_path / "outage.toml"
    faults.write_text(OUTAGE)
    report = tmp_path / "report"
    argv = [sys.executable, "-m", "services.commands.cli", "mission", str(TINY), "--faults",
            str(faults), "--report", str(report), "--solver", "greedy", "--json", *flags]
    mission = subprocess.Popen(argv, cwd=ROOT, env=_env(), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    said: list[str] = []
    attacker: list[subprocess.Popen] = []
    account = tmp_path / "attacker.json"

    def watch() -> None:
        assert mission.stderr is not None
        for line in mission.stderr:
            said.append(line)
            if " started on " in line and not attacker:
                endpoint = line.split(" started on ")[1].split(";")[0].strip()
                attacker.append(subprocess.Popen(
                    [sys.executable, str(HOSTILE), endpoint, str(report / "instance.npz"),
                     "600", str(account), *(["--squat"] if squat else [])],
                    cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
    reader = threading.Thread(target=watch, daemon=True)
    reader.start()
    assert mission.stdout is not None
    out = mission.stdout.read()  # the report (stderr is the watcher's)
    mission.wait(1500)
    reader.join(10)
    assert attacker, "the runner never named its endpoint:\n" + "".join(said)
    attacker[0].terminate()  # SIGTERM: it stops and writes its account
    attacker[0].wait(30)
    got = json.loads(account.read_text()) if account.exists() else {"opened": None}
    rep = json.loads(out) if out.strip().startswith("{") else {}
    assert rep, "".join(said)
    return mission.returncode, rep, got, report


def _acked_but_not_journaled(report: Path) -> set[int]:
    """Seqs the rover took as acknowledged that its scheduler's journal does not hold."""
    db = sqlite3.connect(report / "run" / "rover.sqlite")
    acked = {q for (q,) in db.execute("SELECT seq FROM report WHERE acked = 1")}
    db.close()
    journaled = {r.seq for r in read_messages(report / "run" / "journal.sqlite")
                 if r.sender == "r1"}
    return acked - journaled


def test_default_mission_keeps_a_hostile_local_process_out(tmp_path):
    """No flags: the run is mutual TLS, so the hostile process cannot join at all (neither on
    the TLS port nor in plain TCP to it): no forged plan, ack or liveliness token reaches
    anyone, the scheduler comes back after its outage, and the mission loses nothing."""
    code, rep, got, report = _attacked_mission(tmp_path, squat=True)
    run = rep["run"]
    assert got.get("opened") is False and got["refused"], got
    assert code == 0 and run["finished"] and run["accepted_images_lost"] == 0, run["notes"]
    assert run["scheduler_restarts"] == 1
    assert _acked_but_not_journaled(report) == set()
    rover_log = (report / "run" / "rover.log").read_text()
    assert "mutual TLS as 'r1'" in rover_log and "plan version 1000000:" not in rover_log


# slow: a second whole mission of ~2 min; the rover's checks themselves are in the default run
# (tests/services/onboard/test_hostile.py)
@pytest.mark.slow
def test_insecure_mission_still_refuses_the_forged_plan_and_acks(tmp_path):
    """With --insecure the hostile process joins, puts a plan of version 10^6 claiming the
    scheduler, and in the scheduler's outage a burst of such plans and of acks of every report
    it has overheard: the rover adopts no forged plan (it asks plan/latest, which does not
    confirm it) and takes no ack for a report the journal does not hold (it asks journaled),
    so nothing is lost. (The forged messages still hold up the lockstep barrier, which takes
    the first arrivals on a key as the counted ones: the drain may not end in time, so the
    mission's "finished" is not asserted here. That, too, is what TLS is for.)"""
    code, rep, got, report = _attacked_mission(tmp_path, "--insecure", squat=False)
    run = rep["run"]
    assert got.get("opened"), got
    assert got["outages_seen"] >= 1 and got["forged_acks"] >= 10, got
    rover_log = (report / "run" / "rover.log").read_text()
    assert "INSECURE" in rover_log
    assert "plan version 1000000:" not in rover_log and "not confirmed" in rover_log
    holds = json.loads(sqlite3.connect(report / "run" / "rover.sqlite").execute(
        "SELECT value FROM meta WHERE key = 'holds'").fetchone()[0])
    assert holds.get("plan_jumps", 0) > 0 and holds.get("acks_unconfirmed", 0) > 0, holds
    assert _acked_but_not_journaled(report) == set()
    assert run["accepted_images_lost"] == 0 and run["images_taken"] > 0, run["notes"]
    assert run["plans_failing_check"] == 0 and run["scheduler_restarts"] == 1
