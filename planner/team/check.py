"""The team checker: every rover's plan by the one feasibility engine, then the keep-out rule."""

from __future__ import annotations

from collections.abc import Sequence

from planner.feasibility import check_plan
from planner.plan import Plan
from planner.state import MissionState
from planner.team.instance import TeamInstance, rover_states
from planner.team.keepout import conflicts


def check_team(team: TeamInstance, plans: Sequence[Plan],
               states: Sequence[MissionState | None] | None = None) -> list[str]:
    """Every violation of a team's plans, human readable (empty = valid).

    ``plans[r]`` is rover ``r``'s plan over its own instance (``team.rovers[r]``), checked with
    :func:`planner.feasibility.check_plan` under that rover's rules and ``states[r]``; then the
    keep-out rule between every two rovers (:func:`planner.team.keepout.conflicts`).
    """
    if len(plans) != team.n_rovers:
        return [f"{len(plans)} plans for a team of {team.n_rovers} rovers "
                f"({', '.join(team.rover_ids)})"]
    states = rover_states(team, states)
    if len(states) != team.n_rovers:
        return [f"{len(states)} mission states for a team of {team.n_rovers} rovers"]
    problems: list[str] = []
    for r, (plan, state) in enumerate(zip(plans, states, strict=True)):
        problems += [f"rover {team.rover_ids[r]!r}: {p}"
                     for p in check_plan(team.rovers[r], plan, state)]
    # keep-out reads node indices: judged whenever they all are indices, whatever else fails
    if all(0 <= n < team.rovers[r].n_nodes for r, p in enumerate(plans) for n in p.nodes):
        problems += conflicts(team, [p.nodes for p in plans], states)
    return problems
