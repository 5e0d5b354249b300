"""The fault script: which faults a simulated mission injects, and when (strict, TOML).

A script is a list of ``[[fault]]`` tables, each with a ``kind``. Times are mission times:
either absolute seconds since mission start (``at_s``, ``duration_s``) or fractions of the
mission's length (``at_frac``, ``duration_frac``), so one script fits a short test scenario
and a whole lunar daylight alike. Exactly one of each pair is given (``duration`` only for the
kinds that last).

Kinds
-----
``scheduler_kill``
    SIGKILL the scheduler process at ``at``; restart it after ``down`` (``down_s``/``down_frac``);
    it is back ``restart_delay_s`` mission seconds later (its boot, default 60 s).
``rover_stuck``
    The rover makes no progress (no driving, no imaging) for ``duration``.
``rover_slow``
    The rover drives at ``speed_factor`` times the planned speed for ``duration``.
``reject_burst``
    Every image taken during ``duration`` is rejected with ``reason``.
``drop`` / ``duplicate`` / ``reorder`` / ``delay``
    Rover-scheduler messages in both directions are dropped or duplicated with
    ``probability``, reordered (held and released shuffled, ``window`` messages at a time) or
    delayed by ``delay_s`` of mission time, during ``duration``.
``malformed``
    At ``at`` the rover sends ``count`` bad payloads of each variant on its report keys.
``blackout``
    No message passes between rover and scheduler during ``duration``.
``clock_jump``
    The rover's clock jumps by ``jump_s`` from ``at`` on: its message stamps (``stamp_utc``)
    and the mission time ``t_s`` it reports (what it actually does is unchanged).
``downlink_lost``
    During ``duration`` the downlink sends at ``rate_factor`` times its planned rate (0, the
    default: a window that does not happen; between 0 and 1: fewer bytes go down than
    planned). Only a scenario with a data budget (``[data]``) has a downlink.

Team missions (a scenario with several ``[[rovers]]``) add two kinds, and every fault above
takes an optional ``rover`` (the rover id it applies to; none = every rover of the team):

``rover_lost``
    At ``at`` the rover ``rover`` is lost for good: its rover simulator and its scheduler are
    SIGKILLed and never restarted (``rover`` is required).
``partition``
    From ``at`` for ``duration`` the team's rovers are split into ``groups`` (lists of rover
    ids; a rover named in no group is alone): no team message passes between groups, and each
    group goes on alone; when it ends the groups merge (they exchange what they missed).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

FAULT_SCHEMA_VERSION = 1

MalformedVariant = Literal["not_json", "wrong_version", "wrong_types", "huge"]
RejectReason = Literal["blur", "exposure", "occlusion", "other"]
_ALL_VARIANTS: tuple[MalformedVariant, ...] = ("not_json", "wrong_version", "wrong_types", "huge")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)


RoverId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")]


class _At(_Strict):
    rover: RoverId | None = None  # team missions: the rover it applies to (None = every one)
    at_s: float | None = Field(default=None, ge=0)
    at_frac: float | None = Field(default=None, ge=0, le=1)

    @model_validator(mode="after")
    def _one_at(self):
        if (self.at_s is None) == (self.at_frac is None):
            raise ValueError("give exactly one of at_s (seconds since mission start) "
                             "or at_frac (fraction of the mission, 0..1)")
        return self


class _Lasting(_At):
    duration_s: float | None = Field(default=None, gt=0)
    duration_frac: float | None = Field(default=None, gt=0, le=1)

    @model_validator(mode="after")
    def _one_duration(self):
        if (self.duration_s is None) == (self.duration_frac is None):
            raise ValueError("give exactly one of duration_s (seconds) "
                             "or duration_frac (fraction of the mission, 0..1)")
        return self


class SchedulerKill(_At):
    kind: Literal["scheduler_kill"]
    down_s: float | None = Field(default=None, ge=0)
    down_frac: float | None = Field(default=None, ge=0, le=1)
    #: mission seconds the restarted scheduler takes to boot (process start, loading,
    #: journal recovery) before it is back: charged as mission time in lockstep, where the
    #: wall time of a restart costs none
    restart_delay_s: float = Field(default=60.0, ge=0, le=1e7)

    @model_validator(mode="after")
    def _one_down(self):
        if (self.down_s is None) == (self.down_frac is None):
            raise ValueError("give exactly one of down_s or down_frac (how long the "
                             "scheduler stays down before it is restarted)")
        return self


class RoverStuck(_Lasting):
    kind: Literal["rover_stuck"]


class RoverSlow(_Lasting):
    kind: Literal["rover_slow"]
    speed_factor: float = Field(gt=0, lt=1)


class RejectBurst(_At):
    """Every image is rejected, for a time window (``duration_*``) or for the next ``images``
    images taken from ``at_*`` on (dust on the lens until it is cleaned). The count form hits
    however sparse the imaging is; a window may fall where no image is taken."""

    kind: Literal["reject_burst"]
    reason: RejectReason = "blur"
    duration_s: float | None = Field(default=None, gt=0)
    duration_frac: float | None = Field(default=None, gt=0, le=1)
    images: int | None = Field(default=None, gt=0)

    @model_validator(mode="after")
    def _one_extent(self):
        if sum(x is not None for x in (self.duration_s, self.duration_frac, self.images)) != 1:
            raise ValueError("give exactly one of duration_s, duration_frac (a time window) "
                             "or images (the next N images)")
        return self


class Drop(_Lasting):
    kind: Literal["drop"]
    probability: float = Field(gt=0, le=1)


class Duplicate(_Lasting):
    kind: Literal["duplicate"]
    probability: float = Field(gt=0, le=1)


class Reorder(_Lasting):
    kind: Literal["reorder"]
    window: int = Field(default=4, ge=2, le=1000)


class Delay(_Lasting):
    kind: Literal["delay"]
    delay_s: float = Field(gt=0)


class Malformed(_At):
    kind: Literal["malformed"]
    variants: list[MalformedVariant] = Field(default_factory=lambda: list(_ALL_VARIANTS),
                                             min_length=1)
    count: int = Field(default=1, ge=1, le=100)
    huge_bytes: int = Field(default=2_000_000, ge=1024, le=64_000_000)


class Blackout(_Lasting):
    kind: Literal["blackout"]


class ClockJump(_At):
    kind: Literal["clock_jump"]
    jump_s: float

    @model_validator(mode="after")
    def _nonzero(self):
        if self.jump_s == 0:
            raise ValueError("jump_s must be non-zero")
        return self


class DownlinkLost(_Lasting):
    kind: Literal["downlink_lost"]
    rate_factor: float = Field(default=0.0, ge=0, lt=1)


class RoverLost(_At):
    """A rover lost for good (its scheduler and rover killed, never restarted)."""

    kind: Literal["rover_lost"]

    @model_validator(mode="after")
    def _names_a_rover(self):
        if self.rover is None:
            raise ValueError("rover_lost needs rover (the id of the rover that is lost)")
        return self


class Partition(_Lasting):
    """The team split into groups that hear nothing of each other, then merged."""

    kind: Literal["partition"]
    groups: list[Annotated[list[RoverId], Field(min_length=1, max_length=64)]] = Field(
        min_length=1, max_length=64)

    @model_validator(mode="after")
    def _disjoint(self):
        if self.rover is not None:
            raise ValueError("a partition is between groups of rovers: give groups, not rover")
        seen: set[str] = set()
        for g in self.groups:
            for r in g:
                if r in seen:
                    raise ValueError(f"rover {r!r} is in two groups of the partition")
                seen.add(r)
        return self


Fault = Annotated[
    SchedulerKill | RoverStuck | RoverSlow | RejectBurst | Drop | Duplicate | Reorder | Delay
    | Malformed | Blackout | ClockJump | DownlinkLost | RoverLost | Partition,
    Field(discriminator="kind"),
]

FAULT_KINDS = ("scheduler_kill", "rover_stuck", "rover_slow", "reject_burst", "drop",
               "duplicate", "reorder", "delay", "malformed", "blackout", "clock_jump",
               "downlink_lost", "rover_lost", "partition")
#: Kinds that only make sense in a team mission ...
TEAM_FAULT_KINDS = ("rover_lost", "partition")
#: ... those that act only where the scenario has a data budget ([data]: a downlink) ...
DATA_FAULT_KINDS = ("downlink_lost",)
#: ... and those of one rover on any scenario (every one of which a team script may aim at one
#: rover; scenarios/faults/standard.toml has each once).
ROVER_FAULT_KINDS = tuple(k for k in FAULT_KINDS
                          if k not in TEAM_FAULT_KINDS and k not in DATA_FAULT_KINDS)


class FaultScript(_Strict):
    """A whole fault script; ``fault`` is the list of ``[[fault]]`` tables (may be empty)."""

    schema_version: Literal[1] = 1  # FAULT_SCHEMA_VERSION
    name: str = ""
    seed: int = 0
    fault: list[Fault] = Field(default_factory=list)


def _where(loc: tuple) -> str:
    return ".".join(f"[{p}]" if isinstance(p, int) else str(p) for p in loc).replace(".[", "[")


def parse_fault_script(data: dict, source: str = "<fault script>") -> FaultScript:
    """Validate a decoded fault script; errors name ``source`` and every bad field."""
    try:
        return FaultScript.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            # the discriminator's own tag is noise in the location ("fault[0].drop.probability")
            loc = tuple(p for p in err["loc"] if p not in FAULT_KINDS)
            lines.append(f"{_where(loc) or '(top level)'}: {err['msg']}")
        raise ValueError(f"{source}: invalid fault script:\n  " + "\n  ".join(lines)) from None


def load_fault_script(path: str | Path) -> FaultScript:
    """Read and validate a TOML fault script; errors name the file, line or field."""
    from schemas.scenario import read_toml_text

    path = Path(path)
    text = read_toml_text(path, "fault script")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise ValueError(f"{path}: nested too deep to be a fault script") from None
    return parse_fault_script(data, str(path))
