"""The knobs of the routing solver, checked when made and loadable from TOML."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class RoutingParams:
    """Knobs of :class:`RoutingSolver`.

    Attributes
    ----------
    ortools_fraction : float
        Share of the time limit given to the OR-Tools rounds (0 disables them).
    ortools_rounds : int
        Maximum number of re-priced OR-Tools rounds.
    ortools_solution_limit : int
        If > 0, each OR-Tools round stops after this many solutions (deterministic).
    ils_iterations : int
        If > 0, the ILS stops after this many perturbations (deterministic); else at the
        time limit.
    ils_restart_after : int
        Non-improving ILS iterations after which the search restarts from the best route.
    noise : float
        Largest relative random noise on insertion ratios in the ILS (diversification);
        each iteration draws its level uniformly from ``[0, noise)``.
    compact : bool
        Also relocate visits to end the route earlier when insertions are stuck (slower per
        iteration; off by default, it did not pay on the OPTW sample).
    powers : tuple of float
        Exponents of the insertion ratio ``gain**power / shift``; each ILS iteration draws one.
    replace : bool
        Use the replace move in the local search.
    scatter : float
        Probability that a perturbation removes visits at random positions instead of a
        consecutive segment.
    accept_drop : float
        A perturbed route worse than the previous one by more than this fraction of the best
        value is discarded (1 = always accept: a random walk between restarts).
    eject : int
        If > 0, also try forcing each of the ``eject`` most valuable unvisited nodes in,
        ejecting the cheapest later visits until the route fits.
    seed_nodes : int
        Random nodes (drawn by value) put first into a route rebuilt from nothing (8 measured
        better than 0 on pr02-pr10 and the same on Solomon).
    replace_scan : int
        If > 0, the replace move's full scan tries only this many lowest-loss visits.
    dist_weight : float
        If > 0 and the total distance is capped, the ILS's insertion ratio also prices the
        distance an insertion adds
        (:func:`planner.solvers.routing.ils.insert_all`); nothing changes where no total
        budget binds (OPTW). 2 measured better than 0 and 1 on scale r3_7m (400 counted
        iterations, seeds 0-2: medians 590.0, 592.5 and 602.5).
    relocate : bool
        Move whole stays of each new best route elsewhere while that raises its value
        (:func:`planner.solvers.routing.ils.relocate_stay`), where the total distance is
        capped (off: with ``dist_weight`` it did not pay on scale r3_7m).
    starts : int
        Independent ILS runs (a portfolio, :func:`planner.solvers.routing.ils.portfolio`)
        from the starting route, each with its own random stream, before the best of them is
        continued; 1 runs one ILS.
    starts_share : float
        Share of the ILS's time (or of ``ils_iterations``) the ``starts`` runs get together;
        the best of them gets the rest.
    """

    ortools_fraction: float = 0.2
    ortools_rounds: int = 3
    ortools_solution_limit: int = 0
    ils_iterations: int = 0
    ils_restart_after: int = 30
    noise: float = 0.9
    compact: bool = False
    replace: bool = True
    scatter: float = 0.0
    eject: int = 0
    seed_nodes: int = 8
    replace_scan: int = 0
    accept_drop: float = 1.0
    powers: tuple[float, ...] = (1.0, 2.0, 3.0)
    dist_weight: float = 2.0
    relocate: bool = False
    starts: int = 1
    starts_share: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.ortools_fraction <= 1.0:
            raise ValueError(f"ortools_fraction must be in [0, 1], got {self.ortools_fraction}")
        for name in ("ortools_rounds", "ortools_solution_limit", "ils_iterations"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.ils_restart_after < 1:
            raise ValueError(f"ils_restart_after must be >= 1, got {self.ils_restart_after}")
        if not 0.0 <= self.noise < 1.0:
            raise ValueError(f"noise must be in [0, 1), got {self.noise}")
        if self.eject < 0 or self.seed_nodes < 0 or self.replace_scan < 0:
            raise ValueError(f"eject, seed_nodes and replace_scan must be >= 0, got "
                             f"{self.eject}, {self.seed_nodes}, {self.replace_scan}")
        if not 0.0 <= self.scatter <= 1.0 or not 0.0 <= self.accept_drop <= 1.0:
            raise ValueError(f"scatter and accept_drop must be in [0, 1], got {self.scatter}, "
                             f"{self.accept_drop}")
        if not 0.0 <= self.dist_weight <= 100.0:
            raise ValueError(f"dist_weight must be in [0, 100], got {self.dist_weight}")
        if self.starts < 1:
            raise ValueError(f"starts must be >= 1, got {self.starts}")
        if not 0.0 < self.starts_share <= 1.0:
            raise ValueError(f"starts_share must be in (0, 1], got {self.starts_share}")
        if not self.powers or any(not 0.0 <= x <= 10.0 for x in self.powers):
            raise ValueError(f"powers must be a non-empty tuple of numbers in [0, 10], "
                             f"got {self.powers}")

