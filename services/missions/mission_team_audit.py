"""The team mission audit: what a team run did, from what every rover left behind.

Per rover, :func:`services.missions.mission_audit.audit_run` tallies its rover log and journal as for a
single rover (images, lost reports, every published plan re-checked by
``planner.feasibility`` against the planning state journaled with it, which holds the
keep-out nodes of the team-mates' commitments it planned around). On top, for the team:

- **held views**: a view is *accepted* when a scheduler journals its image report; the team
  *holds* it while some surviving scheduler's journal has it (its own image, or team news).
  ``accepted_views_lost`` counts accepted views no survivor holds (the target: 0), and
  ``views_missing`` per survivor what it does not hold of what the team holds (0 once every
  partition has merged).
- **team value**: the held views scored together (``planner.scoring``: a pair may take one
  image from each of two rovers), by division end.
- **pairs**: for every patch with a stereo pair, the first two views (in time) that make it,
  and whose images they are (``rover/image_id``): the report's "whose image made each pair".
- **team checker**: every plan each scheduler journaled, re-checked by
  ``planner.team.check_team`` (the one feasibility engine under that rover's rules) against
  the planning state journaled with it, whose visited nodes include the keep-out cells of the
  commitments it planned around; and the keep-out rule (``planner.team.conflicts``) on the
  routes as flown (the nodes each rover imaged), where a partition may have let two rovers
  meet.
- **team faults**: ``rover_lost`` (the lost rover's views held by the survivors, the
  survivors' re-plans after it) and ``partition`` (team news across the groups inside the
  window, none expected, and after it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from planner.problem import Instance
from planner.scoring import STATUS_PAIR
from planner.team import TeamInstance
from schemas.messages import MessageError, decode
from services.missions.mission_audit import (
    RoverLog,
    RunRecord,
    audit_run,
    division_ends_s,
    value_of_views,
)
from services.onboard.faults import ResolvedFault, for_rover
from services.onboard.journal import read_messages, read_plans
from services.onboard.scheduler_team import ViewKey, first_pairs


def held_views(journal_path: Any, rover: str, rating_names: Sequence[str]
               ) -> tuple[dict[ViewKey, tuple[float, tuple[float, ...]]], dict[ViewKey, Any]]:
    """The views a scheduler's journal holds: ``(own, all)``, each ``(rover, image_id, patch)
    -> (t_s, ratings)``; ``all`` adds its team-mates' views from their accepted news."""
    own: dict[ViewKey, tuple[float, tuple[float, ...]]] = {}
    every: dict[ViewKey, tuple[float, tuple[float, ...]]] = {}
    for row in read_messages(journal_path, "accepted"):
        if row.kind not in ("image", "team"):
            continue
        try:
            msg = decode(row.kind, row.payload, check_seq_ahead=False)
        except (MessageError, ValueError):
            continue  # accepted when it came; a later schema may differ (the audit says so)
        if row.kind == "image":
            t_s = float(row.t_s if row.t_s is not None else msg.t_s)
            for p in msg.patches:
                if p.accepted:
                    key = (rover, msg.image_id, int(p.patch))
                    val = (t_s, tuple(float(p.ratings_deg[n]) for n in rating_names))
                    own[key] = val
                    every[key] = val
        else:
            for v in msg.views:
                every.setdefault((msg.rover, v.image_id, int(v.patch)),
                                 (float(v.t_s), tuple(float(x) for x in v.ratings_deg)))
    return own, every


def _arrays(views: dict[ViewKey, tuple[float, tuple[float, ...]]], z: int
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    keys = list(views)
    t = np.array([views[k][0] for k in keys], dtype=float)
    patch = np.array([k[2] for k in keys], dtype=np.int64)
    ratings = np.array([views[k][1] for k in keys], dtype=float).reshape(-1, z)
    return t, patch, ratings


def flown_route(log: RoverLog) -> list[int]:
    """The rover's own node indices it imaged, in order (image ids are ``n<node>-i<k>``)."""
    out: list[int] = []
    for _row, rep in log.images():
        head = rep.image_id.split("-", 1)[0]
        if head.startswith("n") and head[1:].isdigit() and int(head[1:]) not in out:
            out.append(int(head[1:]))
    return out


def check_team_plans(team: TeamInstance, k: int, journal_path: Any) -> tuple[int, list[str]]:
    """``planner.team.check_team`` on every plan rover ``k``'s scheduler journaled, each with
    its journaled planning state (the committed visit in progress is checked by
    ``services.missions.mission_audit.check_journal_plans``); (plans checked, problems)."""
    from planner.plan import Plan, Visit
    from planner.team import check_team
    from services.onboard.journal import state_from_json

    one = team.subteam([k])
    inst = team.rovers[k]
    problems, n = [], 0
    for row in read_plans(journal_path):
        if row.state is None:
            continue
        n += 1
        vs = tuple(Visit(int(a), float(b), float(c), float(d)) for a, b, c, d in row.visits)
        try:
            state = state_from_json(row.state, inst.n_ratings)
        except ValueError as exc:
            problems.append(f"{team.rover_ids[k]} plan v{row.version}: {exc}")
            continue
        for p in check_team(one, [Plan(vs[int(row.committed):])], [state]):
            problems.append(f"{team.rover_ids[k]} plan v{row.version}: {p}")
    return n, problems


def _team_instance(team: Sequence[Any], keep_out_m: float) -> TeamInstance:
    """Members on instances of one node space (same nodes, own limits) as a team instance."""
    base = team[0].instance
    ident = np.arange(base.n_nodes, dtype=np.int64)
    return TeamInstance(base, tuple(mb.rover for mb in team),
                        tuple(mb.instance for mb in team), tuple(ident for _ in team),
                        float(keep_out_m))


def audit_team_run(team: Sequence[Any], rec: Any, faults: Sequence[ResolvedFault],
                   keep_out_m: float = 0.0, team_instance: TeamInstance | None = None) -> dict:
    """The team run's report (JSON-able): per rover and for the team (module docstring).

    ``team_instance`` is the team's (its node space scores the team); without it the members
    must share one node space. Only the members of ``team`` are audited (a sub-team of it)."""
    from planner.team import conflicts

    ids_all = [mb.rover for mb in team]
    if team_instance is None:
        tinst = _team_instance(team, keep_out_m)
    else:
        tinst = team_instance.subteam([team_instance.rover_index(r) for r in ids_all])
    inst0: Instance = tinst.instance
    names = tuple(inst0.rating_names)
    z = len(names)
    ids = [mb.rover for mb in team]
    survivors = [r for r in ids if r not in rec.lost]
    per_rover: dict[str, dict] = {}
    own: dict[str, dict] = {}
    held: dict[str, dict] = {}
    logs: dict[str, RoverLog] = {}
    for mb in team:
        r = mb.rover
        rover_faults = [f for f in for_rover(faults, r) if f.kind not in ("rover_lost", "partition")]
        result = audit_run(mb.instance, RunRecord(
            label=f"{rec.label} {r}", faults_path=rec.faults_path, faults=rover_faults,
            wall_s=rec.wall_s, rate=rec.rate, finished=rec.finished or r in rec.lost,
            rover_log=rec.rover_log(r), journal=rec.journal(r), rover=r,
            wire_plans=rec.wire_plans.get(r, []), wire_coverage=rec.wire_coverage.get(r, []),
            restarts=rec.restarts.get(r, 0), exit_codes=rec.exit_codes.get(r, {}),
            notes=[]))
        per_rover[r] = asdict(result)
        per_rover[r]["lost_at_s"] = rec.lost.get(r)
        own[r], held[r] = held_views(rec.journal(r), r, names)
        logs[r] = RoverLog.read(rec.rover_log(r))
    accepted = {k: v for r in ids for k, v in own[r].items()}
    team_held = {k: v for r in survivors for k, v in held[r].items()}
    lost_views = sorted(set(accepted) - set(team_held))
    missing = {r: len(set(team_held) - set(held[r])) for r in survivors}
    t, patch, ratings = _arrays(team_held, z)
    score = value_of_views(inst0, patch, ratings)
    over_time = [(e, value_of_views(inst0, patch[t <= e], ratings[t <= e]).model_value_pct)
                 for e in division_ends_s(inst0)]
    pairs = first_pairs(inst0, team_held)
    scored_pairs = {int(p) for p in np.flatnonzero(score.status == STATUS_PAIR)}
    cross = sum(1 for a, b in pairs.values() if a[0] != b[0])
    by_maker: dict[str, int] = {}
    for a, b in pairs.values():
        who = a[0] if a[0] == b[0] else "+".join(sorted((a[0], b[0])))
        by_maker[who] = by_maker.get(who, 0) + 1
    flown = [flown_route(logs[r]) for r in ids]
    violations = conflicts(tinst, flown)
    checked, team_check_problems = 0, []
    for k, r in enumerate(ids):
        n, probs = check_team_plans(tinst, k, rec.journal(r))
        checked += n
        team_check_problems += probs
    team_faults = []
    for f in faults:
        if f.kind == "rover_lost" and f.rover is not None and f.rover in ids:
            lost_own = set(own[f.rover])
            plans_after = {s: sum(1 for p in read_plans(rec.journal(s)) if p.t_s >= f.start_s)
                           for s in survivors}
            effect = {"lost_at_s": round(rec.lost.get(f.rover, -1.0), 1),
                      "its_accepted_views": len(lost_own),
                      "its_views_held_by_survivors": len(lost_own & set(team_held)),
                      "survivor_plans_after_loss": sum(plans_after.values())}
            team_faults.append({"kind": f.kind, "what": f.describe(), "effect": effect,
                                "start_s": f.start_s, "end_s": f.end_s,
                                "took_effect": f.rover in rec.lost,
                                "survived": bool(rec.finished and not lost_views)})
        elif f.kind == "partition":
            effect = _partition_effect(f, rec, ids, survivors)
            team_faults.append({"kind": f.kind, "what": f.describe(), "effect": effect,
                                "start_s": f.start_s, "end_s": f.end_s,
                                "took_effect": effect["news_across_after"] > 0,
                                "survived": bool(rec.finished and not lost_views
                                                 and not any(missing.values()))})
    plans_published = sum(p["plans_published"] for p in per_rover.values())
    plans_failing = sum(p["plans_failing_check"] for p in per_rover.values())
    return {
        "label": rec.label, "faults_script": str(rec.faults_path) if rec.faults_path else None,
        "wall_s": rec.wall_s, "rate": rec.rate, "finished": rec.finished,
        "rovers": ids, "lost": rec.lost, "survivors": survivors,
        "value_total": score.total, "model_value_pct": score.model_value_pct,
        "value_over_time": over_time,
        "views_accepted": len(accepted), "views_held": len(team_held),
        "accepted_views_lost": len(lost_views),
        "accepted_views_lost_sample": [list(k) for k in lost_views[:10]],
        "views_missing": missing,
        "pairs": {str(p): [f"{a[0]}/{a[1]}", f"{b[0]}/{b[1]}"] for p, (a, b) in
                  sorted(pairs.items())},
        "pairs_by_maker": by_maker, "pairs_across_rovers": cross,
        "pairs_agree_with_scoring": set(pairs) == scored_pairs,
        "plans_published": plans_published, "plans_failing_check": plans_failing,
        "plans_team_checked": checked, "plans_failing_team_check": len(team_check_problems),
        "team_check_problems": team_check_problems[:20],
        "keep_out_violations_flown": violations[:20],
        "n_keep_out_violations_flown": len(violations),
        "team_faults": team_faults, "per_rover": per_rover, "notes": rec.notes,
    }


def _partition_effect(f: ResolvedFault, rec: Any, ids: list[str], survivors: list[str]) -> dict:
    """Team news accepted across the partition's groups inside its window (its edges less the
    clocks' delivery lag) and after it."""
    def group(r: str) -> str:
        for i, g in enumerate(f.params["groups"]):
            if r in g:
                return f"g{i}"
        return f"alone-{r}"

    # a news stamped by its sender's clock just inside an edge may pass by the receiver's,
    # which is ahead or behind by the clock's delivery lag: 50 ms of wall time at the rate
    margin_s = 0.05 * float(getattr(rec, "rate", 0.0))
    inside = after = 0
    for r in survivors:
        for row in read_messages(rec.journal(r), "accepted"):
            if row.kind != "team" or row.sender is None:
                continue
            mate = row.sender.removeprefix("scheduler-")
            if mate not in ids or group(mate) == group(r):
                continue
            t = float(row.t_s) if row.t_s is not None else -1.0
            if f.start_s + margin_s < t < f.end_s - margin_s:
                inside += 1
            elif t >= f.end_s:
                after += 1
    return {"news_across_inside": inside, "news_across_after": after}


def team_report(settings: Any, team: Sequence[Any], run: dict, alone: dict | None) -> dict:
    """The whole team mission report: the run, the survivors alone, the ratio."""
    inst0 = team[0].instance
    rep = {"scenario": str(settings.scenario) if settings.scenario else inst0.name,
           "instance": inst0.name, "team": [mb.rover for mb in team],
           "mission_length_s": inst0.n_divisions * inst0.division_length_s,
           "n_divisions": inst0.n_divisions, "run": run, "survivors_alone": alone}
    if alone is not None and alone["value_total"] > 0:
        rep["value_ratio_vs_survivors_alone"] = run["value_total"] / alone["value_total"]
    return rep
