"""A plan: the visits of one route, in order, with their times.

The images of a visit are the instance's images of that node (``Instance.images_of``); a plan
stores only the route and its time line. ``planner.feasibility`` checks a plan against an
instance; ``planner.scoring`` scores it.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Visit:
    """One node of a route: rover at ``node``'s site during ``node``'s division.

    ``arrive_s`` is when the rover reaches the site, ``start_s`` when imaging starts
    (``>= arrive_s`` and inside the node's window), ``depart_s`` when it leaves:
    ``start_s + service``, or later when the next leg waits at this site for the division it
    is charged to (``planner.feasibility.rules``).
    """

    node: int
    arrive_s: float
    start_s: float
    depart_s: float


@dataclass(frozen=True)
class Plan:
    """A route as a sequence of visits, plus who made it and how."""

    visits: tuple[Visit, ...]
    solver: str = ""
    solve_time_s: float = 0.0
    info: dict = field(default_factory=dict, compare=False)  # solver extras: bound, rounds

    @property
    def nodes(self) -> list[int]:
        return [v.node for v in self.visits]
