"""Alerts grouped and counted: what floods an event log becomes one line with a count.

Two alerts are the same when their kind and their text, with the numbers taken out, agree
("rover late by 312 s" and "rover late by 340 s" are one alert seen twice). The event log
gets the first of a group, then a line at the 10th, 100th, 1000th... repeat, and again when a
group comes back after a quiet spell; the alerts panel shows every group with its count.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def alert_key(kind: str, text: str) -> tuple[str, str]:
    """The grouping key of an alert: its kind and its text with numbers as ``#``."""
    return kind, _NUMBER.sub("#", text).strip()


@dataclass
class AlertGroup:
    """One group of alerts: its first text, how many, when first and last seen (mission s)."""

    kind: str
    text: str
    level: str
    count: int
    first_s: float
    last_s: float


class AlertBoard:
    """Groups alerts and says which ones the event log should show.

    Parameters
    ----------
    quiet_s : float
        A group seen again after this long without a repeat is logged again.
    """

    def __init__(self, quiet_s: float = 3600.0) -> None:
        self.quiet_s = float(quiet_s)
        self.groups: dict[tuple[str, str], AlertGroup] = {}

    def add(self, t_s: float, kind: str, text: str, level: str = "WARN") -> str | None:
        """Count one alert; returns the line for the event log, or None to stay quiet."""
        key = alert_key(kind, text)
        g = self.groups.get(key)
        if g is None:
            self.groups[key] = AlertGroup(kind, text, level, 1, t_s, t_s)
            return text
        g.count += 1
        quiet = t_s - g.last_s > self.quiet_s
        g.last_s = max(g.last_s, t_s)
        n = g.count
        if quiet or (n >= 10 and 10 ** round(math.log10(n)) == n):
            return f"{text} (seen {n} times)"
        return None

    @property
    def total(self) -> int:
        return sum(g.count for g in self.groups.values())

    def markdown(self, title: str) -> str:
        """The alerts panel: one row per group, most frequent first."""
        if not self.groups:
            return f"### {title}\n\nno alerts"
        rows = sorted(self.groups.values(), key=lambda g: (-g.count, g.first_s))
        lines = [f"### {title}: {self.total} alerts in {len(rows)} groups", "",
                 "| count | kind | first seen | last seen | alert |", "|---:|---|---:|---:|---|"]
        for g in rows:
            text = g.text.replace("|", "/")
            lines.append(f"| {g.count} | {g.kind} | {_hours(g.first_s)} | {_hours(g.last_s)} "
                         f"| {text} |")
        return "\n".join(lines)


def _hours(t_s: float) -> str:
    h, rest = divmod(int(round(t_s)), 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}"

