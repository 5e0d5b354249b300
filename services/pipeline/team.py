"""A scenario's team of rovers: ``[[rovers]]`` and ``[team]`` -> ``planner.team.TeamInstance``.

The scenario's own instance (``services.pipeline.prepare``: its ``[rover]`` and ``[camera]``) is the
team's node space. Each ``[[rovers]]`` entry becomes a :class:`planner.team.RoverLimits`
(fields left out take ``[rover]``'s values); an entry with a ``camera`` of its own gets the
instance prepared with that camera (cached like any other), joined into the team's node space
(:func:`planner.team.team_with_cameras`). A scenario without ``[[rovers]]`` is a team of one:
its ``[rover]``, named :data:`SOLO_ROVER_ID`.

Every refusal is a :class:`UserError` naming the file and the field, e.g.
``lacus_mortis_team.toml: rovers.1.start_site: ...``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from planner.problem import Instance, load_instance
from planner.team import RoverLimits, TeamInstance, team_with_cameras
from schemas.scenario import Scenario, ScenarioError, load_scenario
from services.pipeline.errors import UserError
from services.pipeline.prepare import OnStage, Prepared, prepare

#: The rover id of a scenario without ``[[rovers]]``.
SOLO_ROVER_ID = "rover"
#: The keep-out distance when ``[[rovers]]`` has no ``[team]`` table (schemas.scenario.TeamSpec).
DEFAULT_KEEP_OUT_M = 10.0


@dataclass(frozen=True, eq=False)
class PreparedTeam:
    """The scenario prepared (its instance and geometry) and its team."""

    prepared: Prepared
    team: TeamInstance

    @property
    def scenario(self) -> Scenario:
        return self.prepared.scenario


def team_limits(s: Scenario, path: Path, instance: Instance) -> list[RoverLimits]:
    """The rovers' limits, start sites resolved against ``instance``'s sites."""
    if not s.rovers:
        return [RoverLimits(SOLO_ROVER_ID, instance.start_site, s.rover.speed_m_per_s,
                            s.rover.max_total_distance_m, s.rover.max_distance_per_division_m)]
    index = {name: i for i, name in enumerate(instance.site_names)}
    reach = np.isfinite(instance.distance_m[instance.start_site])
    out = []
    for i, r in enumerate(s.rovers):
        where = f"{path}: rovers.{i}"
        if r.start_site not in index:
            names = instance.site_names
            shown = ", ".join(names[:12]) + (", ..." if len(names) > 12 else "")
            raise UserError(f"{where}.start_site: expected one of the {len(names)} site names "
                            f"({shown}); got {r.start_site!r}")
        start = index[r.start_site]
        if not reach[start]:
            raise UserError(f"{where}.start_site: site {r.start_site!r} cannot be reached from "
                            f"rover.start_site {s.rover.start_site!r} on the traverse graph; a "
                            "team shares one connected set of sites")
        pick = {name: (getattr(r, name) if getattr(r, name) is not None
                       else getattr(s.rover, name))
                for name in ("speed_m_per_s", "max_total_distance_m",
                             "max_distance_per_division_m")}
        try:
            out.append(RoverLimits(r.id, start, **pick))
        except ValueError as exc:
            raise UserError(f"{where}: {exc}") from None
    return out


def _check_starts(path: Path, instance: Instance, limits: list[RoverLimits],
                  keep_out_m: float) -> None:
    """Refuse two rovers starting closer than the keep-out distance, naming both fields."""
    xy = instance.site_xyz_m[:, :2]
    for b in range(len(limits)):
        for a in range(b):
            sa, sb = limits[a].start_site, limits[b].start_site
            d = float(np.hypot(*(xy[sa] - xy[sb])))
            if d < keep_out_m:
                raise UserError(
                    f"{path}: rovers.{b}.start_site: site {instance.site_names[sb]!r} is "
                    f"{d:.1f} m from rovers.{a}.start_site {instance.site_names[sa]!r}, closer "
                    f"than team.keep_out_m = {keep_out_m} m")


def prepare_team(scenario_path: str | Path, *, cache_dir: str | Path | None = None,
                 on_stage: OnStage | None = None, use_cache: bool = True,
                 scenario: Scenario | None = None) -> PreparedTeam:
    """Prepare a scenario and build its team (see the module docstring).

    Raises
    ------
    UserError
        Anything wrong with the scenario or its team, naming the file and the field.
    """
    path = Path(scenario_path)
    if scenario is None:
        try:
            scenario = load_scenario(path)
        except ScenarioError as exc:
            raise UserError(str(exc)) from None
    prep = prepare(path, cache_dir=cache_dir, on_stage=on_stage, use_cache=use_cache,
                   scenario=scenario)
    limits = team_limits(scenario, path, prep.instance)
    cameras = [scenario.camera]
    blocks = [prep.instance]
    rover_block: list[int] = []
    for r in scenario.rovers or ():
        cam = r.camera if r.camera is not None else scenario.camera
        if cam not in cameras:
            cameras.append(cam)
            other = prepare(path, cache_dir=cache_dir, on_stage=on_stage, use_cache=use_cache,
                            scenario=scenario.model_copy(update={"camera": cam}))
            if other.instance.site_names != prep.instance.site_names:
                raise UserError(f"{path}: rovers.{len(rover_block)}.camera: its mast height "
                                "changes the candidate sites; a team shares one set of sites")
            blocks.append(other.instance)
        rover_block.append(cameras.index(cam))
    if not scenario.rovers:
        rover_block = [0]
    keep_out = scenario.team.keep_out_m if scenario.team is not None else DEFAULT_KEEP_OUT_M
    _check_starts(path, prep.instance, limits, keep_out)
    try:
        team = team_with_cameras(blocks, rover_block, limits, keep_out)
    except ValueError as exc:
        raise UserError(f"{path}: rovers: {exc}") from None
    return PreparedTeam(prep, team)


def scenario_team_of(scenario: Path) -> TeamInstance | None:
    """The ``planner.team.TeamInstance`` of a scenario with ``[[rovers]]``, else None."""
    try:
        if not load_scenario(scenario).rovers:
            return None
    except ScenarioError as exc:
        raise UserError(str(exc)) from None
    return prepare_team(scenario).team


def load_mission_instance(scenario: Path | None, instance_path: Path | None, *,
                          rover: str | None = None) -> Instance:
    """The instance of a scenario (prepared, cached) or of an ``.npz`` file. With a team
    scenario (``[[rovers]]``) and ``rover``, that rover's own instance (its start, speed, caps
    and camera)."""
    if instance_path is not None:
        return load_instance(instance_path)
    if scenario is None:
        raise ValueError("give a scenario file or an instance .npz")
    if rover is not None:
        team = scenario_team_of(scenario)
        if team is not None:
            if rover not in team.rover_ids:
                raise UserError(f"{scenario}: no rover {rover!r} in its [[rovers]] (rovers: "
                                f"{', '.join(team.rover_ids)})")
            return team.rovers[team.rover_index(rover)]
    return prepare(scenario).instance
