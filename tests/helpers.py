"""What several test modules build on: the hand-made instance builder, the hand-worked golden
instance, the brute-force oracle and the repository's data folders.

Test modules never import each other; they get these through the fixtures of ``conftest.py``
(or import this module for what must exist at collection time, such as parametrize lists).
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.feasibility import check_plan, schedule
from planner.problem import Instance
from planner.scoring import RouteScorer
from planner.state import MissionState

#: The checkout's root: every file a test reads is under it.
ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"
TINY = SCENARIOS / "tiny.toml"
#: The OPTW benchmark data kept in the repository (``scenarios/optw/``).
OPTW = SCENARIOS / "optw"


def run_skylight(*args: str, timeout: float = 1200.0) -> subprocess.CompletedProcess:
    """``skylight ARGS`` as a user runs it, in a child process of this checkout (its code
    first on the path, debug tracebacks off), from the checkout's root; the finished process
    with its text output. ``timeout`` (s) is generous: a lockstep mission takes as long as
    a loaded machine needs."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("SKYLIGHT_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "services.commands.cli", *args], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def build_instance(site_x_m, nodes, *, n_patches, division_length_s=100.0, n_divisions=2,
                   speed_m_per_s=1.0, rel_min_deg=(5.0, 0.0), rel_max_deg=(40.0, 15.0),
                   max_total_distance_m=float("inf"),
                   max_distance_per_division_m=float("inf"), end_site=-1,
                   end_by_s=float("inf"), score_single=0.5, score_stereo=0.5) -> Instance:
    """A hand-made instance: sites on a line at ``site_x_m``; ``nodes`` is a list of
    ``(division, site, service_s, [(patch, view_h_deg, incidence_deg), ...])``; windows are
    ``[t T, (t + 1) T - service]``; one image per view."""
    x = np.asarray(site_x_m, dtype=float)
    n_sites = x.size
    dist = np.abs(x[:, None] - x[None, :])
    div, site, service, ptr, vpatch, vrat = [], [], [], [0], [], []
    for d, s, serv, views in nodes:
        div.append(d)
        site.append(s)
        service.append(serv)
        for k, h, inc in views:
            vpatch.append(k)
            vrat.append([h, inc])
        ptr.append(len(vpatch))
    div_a = np.array(div, dtype=np.int64)
    service_a = np.array(service, dtype=float)
    vrat_a = np.array(vrat, dtype=np.int32).reshape(-1, 2)
    vpatch_a = np.array(vpatch, dtype=np.int64)
    rel_min, rel_max = np.array(rel_min_deg), np.array(rel_max_deg)
    single = np.full(n_patches, score_single)
    stereo = np.full(n_patches, score_stereo)
    best = np.zeros(n_patches)
    for k in range(n_patches):
        r = vrat_a[vpatch_a == k]
        if len(r):
            best[k] = single[k]
            dd = np.abs(r[:, None, :] - r[None, :, :])
            ok = np.all((dd >= rel_min) & (dd <= rel_max), axis=-1)
            np.fill_diagonal(ok, False)
            best[k] += stereo[k] if ok.any() else 0.0
    n_views = vpatch_a.size
    return Instance(
        name="hand", mission_start_utc="2025-01-01T00:00:00Z",
        division_length_s=division_length_s, n_divisions=n_divisions,
        division_sun_up=np.ones(n_divisions, dtype=bool),
        site_names=tuple(f"S{i}" for i in range(n_sites)),
        site_xyz_m=np.column_stack([x, np.zeros(n_sites), np.zeros(n_sites)]),
        distance_m=dist, start_site=0, speed_m_per_s=speed_m_per_s,
        max_total_distance_m=max_total_distance_m,
        max_distance_per_division_m=max_distance_per_division_m,
        node_division=div_a, node_site=np.array(site, dtype=np.int64),
        node_open_s=div_a * division_length_s,
        node_close_s=(div_a + 1) * division_length_s - service_a, node_service_s=service_a,
        node_image_ptr=np.array(ptr, dtype=np.int64),
        image_pan_deg=np.zeros(n_views), image_tilt_deg=np.zeros(n_views),
        node_view_ptr=np.array(ptr, dtype=np.int64), view_patch=vpatch_a,
        view_ratings_deg=vrat_a, view_image=np.arange(n_views, dtype=np.int64),
        n_patches=n_patches, patch_label=np.zeros(n_patches, dtype=np.int64),
        patch_label_names=("wall",), score_single=single, score_stereo=stereo,
        best_score=best, rating_names=("view_h_deg", "incidence_deg"),
        abs_min_deg=np.array([-90.0, 0.0]), abs_max_deg=np.array([90.0, 90.0]),
        rel_min_deg=rel_min, rel_max_deg=rel_max, end_site=end_site, end_by_s=end_by_s)


def golden_instance(**kw):
    """3 sites on a line (S0 = 0 m start, S1 = 10 m, S2 = 30 m), speed 1 m/s, two divisions of
    100 s, service 10 s, total distance cap 40 m; relative thresholds 5..40 deg view, <= 15 deg
    incidence; 2 patches, 0.5 single + 0.5 pair each.

    node 0 (div 0, S1): patch 0 (0, 10)
    node 1 (div 0, S2): patch 0 (20, 10), patch 1 (0, 10)
    node 2 (div 1, S1): patch 1 (20, 10)
    node 3 (div 1, S2): patch 1 (10, 15)

    Pairs: patch 0 n0-n1; patch 1 n1-n3 (10, 5), n2-n3 (10, 5), n1-n2 (20, 0).
    Feasible routes by distance: [0, 1, 3] = 10 + 20 + 0 = 30 m -> patch 0 pair + patch 1 pair
    = 2.0, the maximum possible. Every route with nodes 1 and 2 is >= 50 m (too long);
    [0, 2, 3] = 30 m -> 0.5 + 1.0 = 1.5. So the optimum is 2.0, uniquely by [0, 1, 3].
    With a per-division cap of 25 m, node 1 (>= 30 m in division 0) is out and the optimum is
    [0, 2, 3] = 1.5 (division 0: 10 m, division 1: 20 m).
    """
    kw.setdefault("max_total_distance_m", 40.0)
    return build_instance([0.0, 10.0, 30.0], [
        (0, 1, 10.0, [(0, 0, 10)]),
        (0, 2, 10.0, [(0, 20, 10), (1, 0, 10)]),
        (1, 1, 10.0, [(1, 20, 10)]),
        (1, 2, 10.0, [(1, 10, 15)]),
    ], n_patches=2, **kw)


def brute_force(instance: Instance, state: MissionState | None = None) -> tuple[float, list[int]]:
    """The best value over every feasible route, and one route that has it.

    Depth-first over appends (every visiting order is some sequence of appends); a prefix that
    ``schedule`` refuses is not extended, since no append makes an infeasible route feasible.
    Values come from the one scorer (``RouteScorer``, incremental), and the best route is
    verified by the one checker. Exponential: for instances of a handful of nodes.

    Returns
    -------
    (float, list of int)
        The optimum and a route that reaches it (the first found, in node order).
    """
    visited = state.visited_nodes if state is not None else frozenset()
    candidates = [n for n in range(instance.n_nodes) if n not in visited]
    scorer = RouteScorer(instance, state)
    best: list = [scorer.total, []]

    def extend(route: list[int]) -> None:
        if scorer.total > best[0] + 1e-12:
            best[:] = [scorer.total, list(route)]
        for n in candidates:
            if n in scorer or schedule(instance, [*route, n], state) is None:
                continue
            scorer.add(n)
            extend([*route, n])
            scorer.remove(n)

    extend([])
    plan = schedule(instance, best[1], state)
    assert plan is not None and check_plan(instance, plan, state) == [], "oracle's own route"
    return float(best[0]), best[1]


#: Runs a test twice: the default run checks what it checks and prints its figures; the
#: ``timed`` variant (``-m timed``) also asserts the speed targets it hands to the
#: ``speed_target`` fixture. The parameter's value is only the variant's name.
with_timed_variant = pytest.mark.parametrize(
    "timing", ["untimed", pytest.param("timed", marks=pytest.mark.timed)])


def scheduler_core(instance: Instance, journal_path: Path, clock=None, **journal_kw):
    """A recovered :class:`services.onboard.scheduler_state.SchedulerCore` on a journal at
    ``journal_path`` (instance hash "h"; ``journal_kw`` e.g. ``rover="r1"``), driven by a
    :class:`services.onboard.clock.SimClock` (``clock``, or a new one)."""
    from services.onboard.clock import SimClock
    from services.onboard.journal import Journal
    from services.onboard.scheduler_state import CoreSettings, SchedulerCore

    clock = clock or SimClock()
    j = Journal(journal_path, scenario=instance.name, instance_hash="h", **journal_kw)
    core = SchedulerCore(instance, j, CoreSettings(), clock.now_s, observe_t=clock.observe)
    core.recover()
    return core


def footed(inst):
    """``inst`` with its patch 0 a floor patch 2 m below the wall and every other patch raised
    by 6 m: half the wall 2 m above the floor, half 8 m (tiny's wall is one row, no floor)."""
    names = list(inst.patch_label_names)
    label = inst.patch_label.copy()
    label[0] = names.index("floor")
    centre = inst.patch_centre_m.copy()
    centre[0, 2] = float(centre[:, 2].min()) - 2.0
    centre[1::2, 2] += 6.0
    return replace(inst, patch_label=label, patch_centre_m=centre)
