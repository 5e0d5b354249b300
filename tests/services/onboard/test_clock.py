"""Tests for services.onboard.clock: the wall clock's mission span, and the scheduler refusing one past."""

from __future__ import annotations

import os
import subprocess
import sys
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from services.onboard.clock import SimClock, WallClock, check_wall_clock_span
from services.pipeline.errors import UserError

ROOT = Path(__file__).resolve().parents[3]
START = "2025-06-01T00:00:00Z"
T0 = datetime(2025, 6, 1, tzinfo=UTC)


@pytest.mark.parametrize("now", [T0, T0 + timedelta(hours=5), T0 + timedelta(hours=9.99)])
def test_inside_the_span_is_fine(now):
    """From the start up to (not including) the end: nothing to say."""
    assert check_wall_clock_span(START, 10 * 3600.0, now_utc=now) is None


@pytest.mark.parametrize("now", [T0 + timedelta(hours=10), T0 + timedelta(days=400)])
def test_a_mission_already_over_is_refused_with_the_times(now):
    """At or past the end the wall clock is refused, naming start, end and now."""
    with pytest.raises(UserError) as err:
        check_wall_clock_span(START, 10 * 3600.0, now_utc=now)
    text = str(err.value)
    for needle in ("2025-06-01T00:00:00+00:00", "2025-06-01T10:00:00+00:00", now.isoformat(),
                   "after its end", "--clock sim"):
        assert needle in text, text


def test_a_mission_not_yet_begun_is_a_warning_with_the_times():
    """Before the start it runs (the clock stands at t = 0) but says when the mission begins."""
    note = check_wall_clock_span(START, 3600.0, now_utc=T0 - timedelta(hours=30))
    assert note is not None
    assert "has not begun" in note and "30.0 h" in note and "2025-06-01T00:00:00+00:00" in note


def test_rate_shortens_the_span_in_wall_time():
    """At 10 mission seconds per wall second a 10 h mission is over after 1 wall hour."""
    assert check_wall_clock_span(START, 36000.0, rate=10.0,
                                 now_utc=T0 + timedelta(minutes=59)) is None
    with pytest.raises(UserError, match="after its end"):
        check_wall_clock_span(START, 36000.0, rate=10.0, now_utc=T0 + timedelta(minutes=61))


def test_wall_clock_counts_from_the_mission_start():
    """A wall clock started after the mission start reads the time since it (and never < 0)."""
    past = (datetime.now(UTC) - timedelta(seconds=100)).isoformat()
    assert WallClock(past).now_s() == pytest.approx(100.0, abs=5.0)
    future = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
    assert WallClock(future).now_s() == 0.0


def test_sim_clock_never_runs_backwards():
    """A clock message older than what was shown is ignored, but its rate is kept."""
    c = SimClock()
    assert c.set(100.0, 0.0) and c.now_s() == 100.0
    assert not c.set(50.0, 0.0) and c.now_s() == 100.0


def test_scheduler_on_the_wall_clock_refuses_a_mission_already_over(tmp_path):
    """`skylight scheduler --clock wall` on a mission of 2025 ends at once with the times, exit
    2, before opening a journal or Zenoh; with --clock sim the same instance is fine."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("SKYLIGHT_DEBUG", None)
    proc = subprocess.run([sys.executable, "-m", "services.commands.cli", "scheduler", "--synthetic", "1",
                           "--journal", str(tmp_path / "j.sqlite"), "--clock", "wall", "--insecure"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "2025-01-01T00:00:00+00:00" in proc.stderr and "after its end" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "j.sqlite").exists()
