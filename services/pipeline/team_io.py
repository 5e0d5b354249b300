"""Team plans in and out: planner plans of a team <-> ``schemas.plan.TeamPlan``, team plan files.

A team plan holds one ``schemas.plan.Plan`` per rover, each the exchanged form of that rover's
plan over its own instance (``services.pipeline.plan_io.plan_to_wire``), so a rover's plan is published
and read back exactly like a one-rover plan. Read back, a team plan is checked against the
team it claims to be for: its team hash, its rovers, every rover's plan
(``services.pipeline.plan_io.plan_from_wire``), then the team checker. Every refusal is a
``UserError`` naming the file and the field.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from planner.plan import Plan
from planner.scoring import Score
from planner.state import MissionState
from planner.team import TeamInstance, check_team, score_team
from schemas import plan as wire
from services.pipeline import plan_io
from services.pipeline.errors import UserError


def team_plan_to_wire(team: TeamInstance, plans: Sequence[Plan], *, score: Score | None = None,
                      solver: str = "", solve_time_s: float = 0.0, sender: str = "planner",
                      seq: int = 0, states: Sequence[MissionState | None] | None = None
                      ) -> wire.TeamPlan:
    """The exchanged form of a team's plans (``score``: the team's; computed if None)."""
    states = list(states) if states is not None else [None] * team.n_rovers
    sc = score if score is not None else score_team(team, plans, states)
    msgs = []
    for r, plan in enumerate(plans):
        msg = plan_io.plan_to_wire(team.rovers[r], plan, sender=sender, seq=seq, state=states[r])
        msgs.append(msg.model_copy(update={"rover": team.rover_ids[r]}))
    summary = plan_io.score_summary(
        sc, sum(m.score.distance_m for m in msgs if m.score is not None),
        sum(m.score.n_images for m in msgs if m.score is not None))
    return wire.TeamPlan(sender=sender, seq=seq, scenario=team.instance.name,
                         team_hash=team.instance.input_hash, keep_out_m=team.keep_out_m,
                         solver=solver, solve_time_s=float(solve_time_s),
                         rovers=team.rover_ids, plans=tuple(msgs), score=summary)


def team_plan_from_wire(team: TeamInstance, msg: wire.TeamPlan, *,
                        source: str = "team plan") -> tuple[Plan, ...]:
    """The planner plans of an exchanged team plan, refusing one that is not for ``team`` or
    that the team checker refuses."""
    if msg.team_hash != team.instance.input_hash:
        raise UserError(f"{source}: team_hash: the plan is for team {msg.team_hash!r}, not "
                        f"{team.instance.input_hash!r} ({team.instance.name}); plan it again")
    if tuple(msg.rovers) != team.rover_ids:
        raise UserError(f"{source}: rovers: the plan's rovers {list(msg.rovers)} are not the "
                        f"team's {list(team.rover_ids)}")
    if msg.keep_out_m != team.keep_out_m:
        raise UserError(f"{source}: keep_out_m: {msg.keep_out_m} m, the team's is "
                        f"{team.keep_out_m} m; plan it again")
    plans = tuple(plan_io.plan_from_wire(team.rovers[r], m, source=f"{source}: plans.{r}")
                  for r, m in enumerate(msg.plans))
    problems = check_team(team, plans)
    if problems:
        raise UserError(f"{source}: the plans break the team's rules: " + "; ".join(problems))
    return plans


def read_team_plan_file(path: Path, team: TeamInstance) -> tuple[wire.TeamPlan, tuple[Plan, ...]]:
    """Read a team plan file (written by ``services.pipeline.plan_io.write_plan_file``, as
    one rover's plan is) and check it against ``team`` (errors name the file and field)."""
    msg = plan_io.read_message_file(path, wire.TeamPlan, "team plan file")
    return msg, team_plan_from_wire(team, msg, source=str(path))
