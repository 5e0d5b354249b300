"""The re-optimisation process: started light, tied to its parent, answers a counted job."""

from __future__ import annotations

import sys

from planner.plan import Plan
from planner.state import initial_state
from planner.synthetic import random_instance


def test_worker_module_imports_nothing_heavy():
    """The worker's entry module loads no planner, numpy or solver before it is tied to its
    parent (they come after ``die_with_parent``)."""
    import subprocess

    code = ("import sys, services.onboard.reoptimise_worker as w\n"
            "print(sorted(m for m in ('numpy', 'planner', 'ortools', 'zenoh') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_worker_answers_a_counted_job_and_closes():
    """A lockstep job (counted iterations) comes back as a valid plan; close ends the process."""
    from services.onboard.scheduler import _Reoptimiser

    inst = random_instance(3, n_sites=5, n_divisions=2, n_patches=8, view_prob=0.6)
    worker = _Reoptimiser(inst)
    try:
        caps = {"max_total_distance_m": inst.max_total_distance_m,
                "max_distance_per_division_m": inst.max_distance_per_division_m}
        state = initial_state(inst.start_site, inst.n_ratings)
        worker.request((caps, state, Plan(visits=()), frozenset(), 60.0, "greedy", 5, None))
        got = []
        for _ in range(600):
            got = worker.results(block_s=0.1)
            if got:
                break
        assert len(got) == 1
        plan, elapsed, error = got[0]
        assert plan is not None and error is None and elapsed >= 0
    finally:
        worker.close()
    assert not worker._proc.is_alive()
