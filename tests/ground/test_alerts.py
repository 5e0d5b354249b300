"""Tests of ground.alerts: alerts grouped and counted."""

from __future__ import annotations

import pytest

from ground.alerts import AlertBoard, alert_key


@pytest.mark.parametrize("a, b, same", [
    ("rover late by 312 s", "rover late by 340.5 s", True),
    ("clock skew 1e+03 s", "clock skew 2e+03 s", True),
    ("rover late", "rover stuck", False),
])
def test_alerts_group_by_text_without_numbers(a, b, same):
    """Texts differing only in their numbers are one alert."""
    assert (alert_key("fault", a) == alert_key("fault", b)) is same


def test_a_flood_logs_the_first_and_the_tenth():
    """Ten identical alerts: the log gets the first and one line at the tenth; the panel 10."""
    board = AlertBoard(quiet_s=1000.0)
    lines = [board.add(5.0, "fault", f"rover late by {300 + i} s") for i in range(10)]
    assert lines[0] == "rover late by 300 s"
    assert lines[1:9] == [None] * 8
    assert lines[9] == "rover late by 309 s (seen 10 times)"
    assert "| 10 | fault |" in board.markdown("alerts")


def test_a_group_back_after_a_quiet_spell_is_logged_again():
    """The same alert an hour of mission time later is news again."""
    board = AlertBoard(quiet_s=600.0)
    assert board.add(0.0, "link", "silent") is not None
    assert board.add(10.0, "link", "silent") is None
    assert board.add(2000.0, "link", "silent") == "silent (seen 3 times)"
