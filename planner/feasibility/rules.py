"""The rules every time line obeys, stated once: tolerance, divisions, departures, caps, start.

``planner.feasibility.reference`` (``schedule``, ``check_plan``) and
``planner.feasibility.fast`` (the vectorised time line of the routing search) both build on
these functions, so the two engines cannot drift apart: one tolerance, one departure rule, one
cap rule.

- **Departure rule.** Where the instance caps each division's distance (a finite
  ``max_distance_per_division_m``), a leg that drives (longer than :data:`TOLERANCE`) leaves
  no earlier than the start of the division it is charged to: the rover waits at the origin,
  not at the destination, so the leg is driven inside its division and a division's driving
  as timed is what is charged to it (without the rule, legs charged to a division were driven
  in the previous one and broke its cap as timed; on Mars it also keeps the rover from driving
  through the night before a dawn window). A zero-length leg (staying at a site into the next
  division) drives nothing and waits for nothing. Without a per-division cap no division has
  a budget to keep, so the rule protects nothing and does not bind: waiting at the origin for
  a division to begin would only make legs miss their windows (a repair from scratch of a
  random instance found far fewer visits and less value with the rule binding there:
  docs/results/onboard.md, "The departure rule without a per-division cap").
  :func:`departure_bound_s` (and :func:`departure_bounds_s`, its array form) is the one place
  that decides; every time line, the checker and every solver model take the bound from
  there, and :func:`departure_rule_binds` is its shortcut for hot loops. :func:`departure_s`
  times one leg, :func:`departures_s` many at once.
- **Cap rule.** What a route may still drive in a scope (the whole mission, or one division)
  is :func:`budget_m`: the cap minus what the state already drove there, never below zero.
  A route is within a cap when what it drives in that scope is at most the budget plus
  :data:`TOLERANCE`; so a state already past a cap (the rover drove more than planned) still
  allows a route that drives no further there (stopping, or staying at a site).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.problem import Instance
from planner.state import MissionState

#: Slack of every time (s) and distance (m) comparison, in every time line and the checker.
TOLERANCE = 1e-6


def division_of(instance: Instance, t_s: float) -> int:
    """The division containing ``t_s`` (seconds since mission start), clipped to 0..K-1.

    Division ``k`` is ``[k * T, (k + 1) * T)`` with the boundaries computed as the float
    products ``k * T``, exactly as the node windows are. Neither ``t_s // T`` nor
    ``floor(t_s / T)`` alone honours that: ``(14 * T) // T`` is 13 for the Mars scenario's
    ``T = 7398.33... s``, which put a rover waiting for a window that opens at dawn in the
    night before it. The quotient is a first guess that the products then correct.
    """
    length_s = instance.division_length_s
    k = math.floor(t_s / length_s)
    if k * length_s > t_s:
        k -= 1
    elif (k + 1) * length_s <= t_s:
        k += 1
    return min(max(k, 0), instance.n_divisions - 1)


def division_start_s(instance: Instance, division: int) -> float:
    """When ``division`` begins (s): the float product ``k * T``, as :func:`division_of` uses."""
    return division * instance.division_length_s


def departure_rule_binds(instance: Instance) -> bool:
    """Whether the departure rule can delay any leg: a finite per-division cap and more than
    one division (with one division every leg leaves after it began anyway)."""
    return instance.n_divisions > 1 and math.isfinite(instance.max_distance_per_division_m)


def departure_bound_s(instance: Instance, division: int) -> float:
    """The earliest a driving leg charged to ``division`` may leave (s): the division's start
    (:func:`division_start_s`) where the departure rule binds, else ``-inf`` (no bound)."""
    return division_start_s(instance, division) if departure_rule_binds(instance) else -math.inf


def departure_bounds_s(instance: Instance, divisions: np.ndarray) -> np.ndarray:
    """:func:`departure_bound_s` of each of ``divisions`` (the same float products)."""
    divisions = np.asarray(divisions, dtype=np.int64)
    if departure_rule_binds(instance):
        return divisions * instance.division_length_s
    return np.full(divisions.shape, -math.inf)


def departure_s(ready_s: float, leg_m: float, bound_s: float) -> float:
    """When a leg leaves: at ``ready_s``, or at its departure bound ``bound_s``
    (:func:`departure_bound_s`) if it drives and that is later (the departure rule of the
    module docstring)."""
    return bound_s if leg_m > TOLERANCE and ready_s < bound_s else ready_s


def departures_s(ready_s: np.ndarray, leg_m: np.ndarray, bound_s: np.ndarray) -> np.ndarray:
    """:func:`departure_s` of each element (arrays broadcast together), the same rule."""
    ready_s = np.asarray(ready_s, dtype=float)
    return np.where((np.asarray(leg_m) > TOLERANCE) & (ready_s < bound_s), bound_s, ready_s)


def budget_m(cap_m: float, used_m: float) -> float:
    """What a route may still drive under ``cap_m`` after ``used_m`` (never negative)."""
    return max(cap_m - used_m, 0.0)


def within(driven_m: float, budget: float) -> bool:
    """``driven_m`` fits ``budget`` (the cap rule, with :data:`TOLERANCE`)."""
    return driven_m <= budget + TOLERANCE


@dataclass(frozen=True)
class Start:
    """Where and when a route begins, and the distance already charged (from a state)."""

    site: int
    t_s: float
    distance_m: float
    division: int  # division containing t_s (clipped), charged distance_in_division_m
    distance_in_division_m: float
    visited: frozenset[int]

    def total_budget_m(self, instance: Instance) -> float:
        """What the route may drive in all (:func:`budget_m` of the total cap)."""
        return budget_m(instance.max_total_distance_m, self.distance_m)

    def division_budget_m(self, instance: Instance, division: int) -> float:
        """What the route may drive in ``division`` (:func:`budget_m` of the per-division cap)."""
        used = self.distance_in_division_m if division == self.division else 0.0
        return budget_m(instance.max_distance_per_division_m, used)


def start_of(instance: Instance, state: MissionState | None = None) -> Start:
    """The route's starting point: ``state``'s, or ``start_site`` at 0 with nothing done."""
    if state is None:
        return Start(instance.start_site, 0.0, 0.0, 0, 0.0, frozenset())
    if not 0 <= state.site < instance.n_sites:
        raise ValueError(f"MissionState.site {state.site} is not a site index "
                         f"(0..{instance.n_sites - 1})")
    bad = [n for n in state.visited_nodes if not 0 <= n < instance.n_nodes]
    if bad:
        raise ValueError(f"MissionState.visited_nodes holds {sorted(bad)[:5]}, not node indices "
                         f"of instance {instance.name!r} (0..{instance.n_nodes - 1})")
    return Start(state.site, float(state.t_s), float(state.distance_travelled_m),
                 division_of(instance, state.t_s), float(state.distance_in_division_m),
                 frozenset(int(n) for n in state.visited_nodes))


def return_leg(instance: Instance, ready_s: float, leg_m: float) -> tuple[float, float, int]:
    """Departure, arrival (s) and charged division of the return leg to ``end_site``.

    The return leg is charged to the division in which it arrives; by the departure rule
    (where it binds) it leaves once that division has begun (leaving at ``ready_s`` when it
    stays inside one division). A return leg longer than a division that must cross a
    boundary cannot satisfy the rule: its departure then lies before the charged division's
    :func:`departure_bound_s`, which :func:`planner.feasibility.check_plan` reports and
    ``schedule`` refuses.
    """
    travel_s = leg_m / instance.speed_m_per_s
    leave = ready_s
    arrive = leave + travel_s
    if math.isfinite(arrive) and departure_rule_binds(instance):
        leave = departure_s(ready_s, leg_m,
                            departure_bound_s(instance, division_of(instance, arrive)))
        arrive = leave + travel_s
    charged = division_of(instance, arrive) if math.isfinite(arrive) else 0
    return leave, arrive, charged
