"""The knobs of the routing solver, checked when made and loadable from TOML."""

from __future__ import annotations

from dataclasses import dataclass, replace

#: The replace move's tries per objective where ``RoutingParams.replace_tries`` is None (other
#: objectives: every visit). Under the model objective three tries found far better plans in
#: the same time (scale r3_7m 600 s 13,295 against 10,948, 60 s 10,924 against 10,586;
#: lacus_mortis 10 s +1.5-1.9 %); under OPTWIND slightly worse (r3_7m 60 s 598 / 593 against
#: 602.5 / 610): docs/results/scale.md, "Fewer tries per replace move".
REPLACE_TRIES_OF = {"model": 3}


@dataclass(frozen=True)
class RoutingParams:
    """Knobs of :class:`RoutingSolver`.

    Knobs measured not to pay are not among them (docs/results/routing_knobs.md).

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
    powers : tuple of float
        Exponents of the insertion ratio ``gain**power / shift``; each ILS iteration draws one.
    replace : bool
        Use the replace move in the local search.
    replace_tries : int or None
        If > 0, a replace move tries at most this many visits (the least valuable first)
        before it gives up; 0 tries every visit; None (the default) takes the objective's
        own: :data:`REPLACE_TRIES_OF`. Each try re-prices the candidates without that visit,
        which under the model objective on a large instance is most of an ILS iteration's
        time (docs/results/scale.md, "Why the 60 s search falls short there").
    accept_drop : float
        A perturbed route worse than the previous one by more than this fraction of the best
        value is discarded (1 = always accept: a random walk between restarts).
    seed_nodes : int
        Random nodes (drawn by value) put first into a route rebuilt from nothing (8 measured
        better than 0 on pr02-pr10 and the same on Solomon).
    dist_weight : float
        If > 0 and the total distance is capped, the ILS's insertion ratio also prices the
        distance an insertion adds
        (:func:`planner.solvers.routing.ils.insert_all`); nothing changes where no total
        budget binds (OPTW). 2 measured better than 0 and 1 on scale r3_7m
        (docs/results/scale.md, "Routing on the target rung").
    """

    ortools_fraction: float = 0.2
    ortools_rounds: int = 3
    ortools_solution_limit: int = 0
    ils_iterations: int = 0
    ils_restart_after: int = 30
    noise: float = 0.9
    replace: bool = True
    replace_tries: int | None = None
    seed_nodes: int = 8
    accept_drop: float = 1.0
    powers: tuple[float, ...] = (1.0, 2.0, 3.0)
    dist_weight: float = 2.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.ortools_fraction <= 1.0:
            raise ValueError(f"ortools_fraction must be in [0, 1], got {self.ortools_fraction}")
        for name in ("ortools_rounds", "ortools_solution_limit", "ils_iterations",
                     "replace_tries"):
            if (getattr(self, name) or 0) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.ils_restart_after < 1:
            raise ValueError(f"ils_restart_after must be >= 1, got {self.ils_restart_after}")
        if not 0.0 <= self.noise < 1.0:
            raise ValueError(f"noise must be in [0, 1), got {self.noise}")
        if self.seed_nodes < 0:
            raise ValueError(f"seed_nodes must be >= 0, got {self.seed_nodes}")
        if not 0.0 <= self.accept_drop <= 1.0:
            raise ValueError(f"accept_drop must be in [0, 1], got {self.accept_drop}")
        if not 0.0 <= self.dist_weight <= 100.0:
            raise ValueError(f"dist_weight must be in [0, 100], got {self.dist_weight}")
        if not self.powers or any(not 0.0 <= x <= 10.0 for x in self.powers):
            raise ValueError(f"powers must be a non-empty tuple of numbers in [0, 10], "
                             f"got {self.powers}")

    def for_objective(self, name: str) -> RoutingParams:
        """These knobs with ``replace_tries`` settled for the objective ``name`` (None:
        :data:`REPLACE_TRIES_OF`, else every visit)."""
        if self.replace_tries is not None:
            return self
        return replace(self, replace_tries=REPLACE_TRIES_OF.get(name, 0))
