"""The keep-out rule: no two rovers at sites closer than ``keep_out_m`` in one time division.

Where a rover is, at the division level: at its start site in the division of its start time
(a state's site and time mid-mission), and at each visit's site in that visit's division. Two
rovers *conflict* when, in one division, one is at site ``a`` and the other at site ``b`` with
``TeamInstance.close_sites[a, b]`` (horizontally closer than ``keep_out_m``, or one site).
A team without a keep-out distance (``keep_out_m = None``: benchmark vehicles sharing a
depot) has no such rule. Between visits a rover drives along the traverse graph; the rule does not follow it along its
legs (the divisions are the time resolution of the whole problem), and a rover parked after
its last visit does not hold its site in later divisions.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from planner.feasibility import division_of
from planner.state import MissionState
from planner.team.instance import TeamInstance, rover_states

#: (division, site) pairs, (M, 2) int.
Occupancy = np.ndarray


def occupancy(team: TeamInstance, rover: int, nodes: Sequence[int],
              state: MissionState | None = None) -> Occupancy:
    """Where rover ``rover`` is, as (division, site) rows: its start, then its route's visits.

    ``nodes`` are the rover's own node indices (``team.rovers[rover]``).
    """
    inst = team.rovers[rover]
    site = inst.start_site if state is None else int(state.site)
    t_s = 0.0 if state is None else float(state.t_s)
    idx = np.asarray(list(nodes), dtype=np.int64)
    rows = np.empty((idx.size + 1, 2), dtype=np.int64)
    rows[0] = (division_of(inst, t_s), site)
    rows[1:, 0] = inst.node_division[idx]
    rows[1:, 1] = inst.node_site[idx]
    return rows


def blocked(team: TeamInstance, occupied: Occupancy) -> np.ndarray:
    """(K, L) bool: (division, site) cells a rover may not be in, given others' ``occupied``."""
    out = np.zeros((team.instance.n_divisions, team.instance.n_sites), dtype=bool)
    if team.close_sites is None:  # no keep-out rule
        return out
    for d, s in np.asarray(occupied, dtype=np.int64).reshape(-1, 2):
        out[d] |= team.close_sites[s]
    return out


def forbidden_nodes(team: TeamInstance, rover: int, occupied: Occupancy) -> np.ndarray:
    """Rover ``rover``'s node indices that the others' ``occupied`` cells keep it out of."""
    inst = team.rovers[rover]
    cells = blocked(team, occupied)
    return np.flatnonzero(cells[inst.node_division, inst.node_site])


def conflicts(team: TeamInstance, routes: Sequence[Sequence[int]],
              states: Sequence[MissionState | None] | None = None) -> list[str]:
    """Every keep-out violation between two rovers' routes, human readable (empty = none).

    ``routes[r]`` are rover ``r``'s own node indices; ``states[r]`` its mission state.
    """
    if team.close_sites is None:  # no keep-out rule
        return []
    states = rover_states(team, states)
    occ = [occupancy(team, r, routes[r], states[r]) for r in range(team.n_rovers)]
    names = team.instance.site_names
    out: list[str] = []
    for a in range(team.n_rovers):
        for b in range(a + 1, team.n_rovers):
            same = occ[a][:, None, 0] == occ[b][None, :, 0]
            close = team.close_sites[occ[a][:, None, 1], occ[b][None, :, 1]]
            for i, j in zip(*np.nonzero(same & close), strict=True):
                d, sa, sb = int(occ[a][i, 0]), int(occ[a][i, 1]), int(occ[b][j, 1])
                out.append(f"keep-out: rovers {team.rover_ids[a]!r} at {names[sa]!r} and "
                           f"{team.rover_ids[b]!r} at {names[sb]!r} in division {d} are closer "
                           f"than {team.keep_out_m} m")
    return out
