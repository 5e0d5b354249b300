"""The plan as exchanged: plan files (``skylight plan --out``) and the ``plan`` wire message.

A plan names its instance (``instance_hash``) and refers to sites by name and to time divisions
by index, so a reader can check it against the instance it belongs to
(``services.pipeline.plan_io.plan_from_wire``). Times are given twice: seconds since the mission start
(``*_s``, what the planner uses) and UTC (``*_utc``, what people read). ``version`` and
``based_on_state_seq`` let the onboard scheduler say which plan replaces which and what rover
state it was made from.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, model_validator

from schemas.messages import (
    MAX_ANGLE_DEG,
    MAX_DISTANCE_M,
    MAX_INDEX,
    MAX_ITEMS,
    MAX_NAME,
    MAX_SEQ,
    MAX_T_S,
    Header,
)
from schemas.scenario import MAX_ROVERS, ROVER_ID_PATTERN

Seconds = Annotated[float, Field(ge=0.0, le=MAX_T_S, allow_inf_nan=False,
                                 description="seconds since mission start")]
Degrees = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG, allow_inf_nan=False)]
Name = Annotated[str, Field(min_length=1, max_length=MAX_NAME)]
Index = Annotated[int, Field(ge=0, le=MAX_INDEX)]
Count = Annotated[int, Field(ge=0, le=MAX_SEQ)]
Rating = Annotated[int, Field(ge=-int(MAX_ANGLE_DEG), le=int(MAX_ANGLE_DEG))]
#: Largest score figure (a plan's value is at most one per patch).
MAX_SCORE = float(MAX_INDEX)
Score = Annotated[float, Field(ge=0.0, le=MAX_SCORE, allow_inf_nan=False)]
#: A rover id of a team (it names Zenoh keys), as in the scenario's ``[[rovers]]``.
RoverId = Annotated[str, Field(min_length=1, max_length=32, pattern=ROVER_ID_PATTERN)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PlannedImage(_Strict):
    """One camera pointing of a visit and the patches it serves."""

    image: Index = Field(description="index of the image in the instance")
    t_s: Seconds
    time_utc: AwareDatetime
    site: Name
    pan_deg: Degrees = Field(description="camera azimuth, degrees clockwise from north")
    tilt_deg: Degrees = Field(ge=-90.0, le=90.0,
                              description="camera elevation, degrees (negative = down)")
    patches: tuple[Index, ...] = Field(max_length=MAX_ITEMS,
                                       description="patch ids served by this image")
    ratings_deg: tuple[Annotated[tuple[Rating, ...], Field(max_length=64)], ...] = Field(
        max_length=MAX_ITEMS,
        description="per served patch, its integer ratings in the plan's rating_names order")


class PlannedVisit(_Strict):
    """Rover at ``site`` during ``division``: arrive, image from ``start``, leave at ``depart``."""

    division: Index
    site: Name
    arrive_s: Seconds
    start_s: Seconds
    depart_s: Seconds
    arrive_utc: AwareDatetime
    start_utc: AwareDatetime
    depart_utc: AwareDatetime
    images: tuple[PlannedImage, ...] = Field((), max_length=MAX_ITEMS)


class ScoreSummary(_Strict):
    """The plan's value by its objective's judge and its headline figures.

    ``objective`` ``optwind``: ``planner.scoring`` (eqs. 8-12, points); ``model``: the predictor
    of reconstruction (``planner.recon``: ``total`` in m^2 of predicted wall,
    ``model_value_pct`` the predicted coverage of the achievable wall).
    """

    objective: Literal["optwind", "model"] = "optwind"
    total: Score
    max_value: Score
    model_value_pct: float = Field(ge=0.0, le=100.0 + 1e-9, allow_inf_nan=False)
    n_zero: Count
    n_single: Count
    n_pair: Count
    distance_m: float = Field(ge=0.0, le=MAX_DISTANCE_M, allow_inf_nan=False)
    n_images: Count


class Plan(Header):
    """A route with its images, for one instance."""

    scenario: str = Field(max_length=256)
    instance_hash: str = Field(max_length=256)
    solver: str = Field("", max_length=MAX_NAME)
    version: int = Field(0, ge=0, le=MAX_SEQ,
                         description="increases with every plan the scheduler publishes")
    based_on_state_seq: int | None = Field(None, ge=0, le=MAX_SEQ,
                                           description="seq of the RoverState it was made from")
    made_at_s: Seconds = 0.0
    mission_start_utc: AwareDatetime
    division_length_s: float = Field(gt=0.0, le=MAX_T_S, allow_inf_nan=False)
    rating_names: tuple[Name, ...] = Field(max_length=64)
    solve_time_s: float = Field(0.0, ge=0.0, le=MAX_T_S, allow_inf_nan=False)
    visits: tuple[PlannedVisit, ...] = Field((), max_length=MAX_ITEMS)
    score: ScoreSummary | None = None
    #: the rover of a team this plan is for (unset: the scenario's one rover)
    rover: RoverId | None = None


class TeamPlan(Header):
    """One plan per rover of a team, and the team's value (``skylight plan`` on a team scenario).

    ``plans[i]`` is rover ``rovers[i]``'s plan over its own instance (its ``instance_hash``);
    ``score`` is the team's value by ``planner.scoring`` over every route together (the
    per-plan scores count each route alone).
    """

    scenario: str = Field(max_length=256)
    team_hash: str = Field(max_length=256, description="hash of the team's node space")
    keep_out_m: float | None = Field(ge=0.0, le=MAX_DISTANCE_M, allow_inf_nan=False,
                                     description="the team's keep-out distance, metres; "
                                                 "null: no keep-out rule (benchmark vehicles)")
    solver: str = Field("", max_length=MAX_NAME)
    solve_time_s: float = Field(0.0, ge=0.0, le=MAX_T_S, allow_inf_nan=False)
    rovers: tuple[RoverId, ...] = Field(min_length=1, max_length=MAX_ROVERS)
    plans: tuple[Plan, ...] = Field(min_length=1, max_length=MAX_ROVERS)
    score: ScoreSummary | None = None

    @model_validator(mode="after")
    def _one_plan_per_rover(self) -> TeamPlan:
        if len(set(self.rovers)) != len(self.rovers):
            raise ValueError(f"rovers must be unique, got {list(self.rovers)}")
        if len(self.plans) != len(self.rovers):
            raise ValueError(f"one plan per rover: {len(self.plans)} plans for "
                             f"{len(self.rovers)} rovers")
        for i, (rover, plan) in enumerate(zip(self.rovers, self.plans, strict=True)):
            if plan.rover != rover:
                raise ValueError(f"plans.{i}.rover is {plan.rover!r}, expected {rover!r} "
                                 "(rovers in the same order)")
        return self
