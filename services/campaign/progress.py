"""Progress of a campaign: runs done, failed and remaining, and the time left, estimated from
the runs finished in this session (runs skipped on resume cost nothing and do not count)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class Progress:
    """Counts of a campaign in progress; ``total`` runs, of which ``skipped`` were finished
    before this session started."""

    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    workers: int = 1
    started: float = field(default_factory=time.monotonic)

    @property
    def finished(self) -> int:
        """Runs finished, counting the ones found finished on resume."""
        return self.skipped + self.done + self.failed

    @property
    def remaining(self) -> int:
        return self.total - self.finished

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    def eta_s(self) -> float | None:
        """Wall seconds left at this session's pace (None before its first run ends)."""
        ran = self.done + self.failed
        if ran == 0:
            return None
        return self.elapsed_s / ran * self.remaining

    def line(self, width: int = 30) -> str:
        """``[#####.....] 12/40 done (1 failed), 28 left, ~3 min 10 s left``."""
        frac = self.finished / self.total if self.total else 1.0
        bar = "#" * int(round(frac * width))
        eta = self.eta_s()
        left = "estimating time left" if eta is None else f"~{_duration(eta)} left"
        if self.remaining == 0:
            left = f"took {_duration(self.elapsed_s)}"
        ok = self.skipped + self.done
        resumed = f", {self.skipped} from before" if self.skipped else ""
        return (f"[{bar:<{width}}] {ok} done, {self.failed} failed, {self.remaining} "
                f"remaining of {self.total}{resumed}; {left}")


def _duration(s: float) -> str:
    s = max(0.0, s)
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{int(s // 60)} min {int(s % 60):02d} s"
    return f"{int(s // 3600)} h {int(s % 3600 // 60):02d} min"


ProgressCallback = Callable[[Progress], None]
