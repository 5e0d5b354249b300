"""`skylight bench prepare [SCENARIO]`: time each prepare stage and the ray stages' throughput.

Runs the whole prepare pipeline of a scenario (default: the reference,
``scenarios/lacus_mortis.toml``) without the cache ``--repeat`` times in this process, then
loads it from the cache ``--repeat`` times, and prints per stage the first (cold) time and the
median of the repeats. For the two ray-casting stages it prints rays per second next to the
raw Embree throughput on the same mesh in the same run: one ``intersects_first`` call (trimesh's
Embree path) on the same number of random rays (origins uniform in the mesh's bounding box,
directions uniform on the sphere), and one bare occlusion query (what the stages use) on those
rays, each the median of ``--repeat`` timings. The machine is shared, so compare the columns of
one run, not runs with each other.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from scenarios import builtin
from services.commands import inputs
from services.pipeline.errors import UserError

DEFAULT_SCENARIO = builtin("lacus_mortis.toml")
RAY_STAGES = (("lighting", "lighting_rays"), ("visibility", "visibility_rays"))


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("prepare", help="time the prepare stages and the ray throughput")
    p.add_argument("scenario", nargs="?", type=Path, default=DEFAULT_SCENARIO,
                   help=f"scenario TOML (default {DEFAULT_SCENARIO.name})")
    p.add_argument("--repeat", type=inputs.int_in(1, 1000), default=3, metavar="N",
                   help="uncached runs and cache loads to take the median of (default 3)")
    p.add_argument("--seed", type=inputs.seed, default=0, help="seed of the random raw-Embree rays")
    p.add_argument("--json", action="store_true", help="print one JSON document instead")
    p.set_defaults(func=run)


def _raw_embree(vertices: np.ndarray, faces: np.ndarray, n_rays: int, seed: int,
                repeat: int) -> dict[str, float]:
    """Rays per second of one ``intersects_first`` call and one occlusion query on random rays
    (median of ``repeat`` timings of each, interleaved so load on the machine hits both)."""
    import trimesh

    from planner.lighting import embree_intersector, occluded

    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False)
    ray = embree_intersector(mesh)
    rng = np.random.default_rng(seed)
    lo, hi = mesh.bounds
    origins = rng.uniform(lo, hi, size=(n_rays, 3))
    dirs = rng.normal(size=(n_rays, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ray.intersects_first(origins[:8], dirs[:8])  # build the BVH outside the timing
    first_s, occ_s = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        ray.intersects_first(origins, dirs)
        first_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        occluded(mesh, origins, dirs)
        occ_s.append(time.perf_counter() - t0)
    return {"intersects_first_rays_per_s": n_rays / statistics.median(first_s),
            "occlusion_rays_per_s": n_rays / statistics.median(occ_s)}


def measure(scenario: Path, repeat: int, seed: int) -> dict[str, Any]:
    """The benchmark's figures as a JSON-able dict (see the module docstring)."""
    from services.pipeline.prepare import STAGES, prepare

    if repeat < 1:
        raise UserError(f"--repeat must be >= 1, got {repeat}")
    if not scenario.is_file():
        raise UserError(f"{scenario}: no such scenario file")
    with tempfile.TemporaryDirectory(prefix="skylight-bench-") as cache:
        runs, totals = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            prep = prepare(scenario, cache_dir=cache, use_cache=False)
            totals.append(time.perf_counter() - t0)
            runs.append(prep)
        loads = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            cached = prepare(scenario, cache_dir=cache, use_cache=True)
            loads.append(time.perf_counter() - t0)
            if not cached.from_cache:
                raise UserError(f"{scenario}: the cache was not used on reload")
    stages = {}
    for name in STAGES:
        times = [r.stage_s.get(name, float("nan")) for r in runs]
        stages[name] = {"first_s": times[0], "median_s": statistics.median(times)}
    last = runs[-1]
    out: dict[str, Any] = {
        "scenario": str(scenario), "repeat": repeat,
        "sizes": {"patches": last.instance.n_patches, "sites": last.instance.n_sites,
                  "divisions": last.instance.n_divisions,
                  "mesh_faces": int(last.geometry.mesh_faces.shape[0])},
        "stages": stages,
        "total_first_s": totals[0], "total_median_s": statistics.median(totals),
        "cache_load_median_s": statistics.median(loads),
        "rays": {},
    }
    for stage, key in RAY_STAGES:
        n_rays = int(last.instance.meta.get(key, 0))
        stage_s = statistics.median([r.stage_s[stage] for r in runs])
        entry: dict[str, float] = {"rays": n_rays, "stage_median_s": stage_s,
                                   "rays_per_s": n_rays / stage_s if stage_s > 0 else 0.0}
        if n_rays > 0:
            raw = _raw_embree(last.geometry.mesh_vertices_m, last.geometry.mesh_faces, n_rays,
                              seed, repeat)
            entry.update(raw)
            entry["ratio_to_intersects_first"] = entry["rays_per_s"] / raw[
                "intersects_first_rays_per_s"]
            entry["ratio_to_occlusion"] = entry["rays_per_s"] / raw["occlusion_rays_per_s"]
        out["rays"][stage] = entry
    return out


def format_report(m: dict[str, Any]) -> str:
    lines = [f"prepare benchmark: {m['scenario']} ({m['repeat']} runs each)",
             "sizes: " + ", ".join(f"{k} {v}" for k, v in m["sizes"].items()),
             "", f"{'stage':<12}{'first s':>10}{'median s':>10}"]
    for name, t in m["stages"].items():
        lines.append(f"{name:<12}{t['first_s']:>10.4f}{t['median_s']:>10.4f}")
    lines.append(f"{'total':<12}{m['total_first_s']:>10.4f}{m['total_median_s']:>10.4f}"
                 "   (wall clock of prepare(), cache write included)")
    lines.append(f"{'from cache':<12}{'':>10}{m['cache_load_median_s']:>10.4f}")
    lines += ["", f"{'ray stage':<12}{'rays':>9}{'Mray/s':>9}{'raw first':>11}{'raw occl':>10}"
                  f"{'/first':>8}{'/occl':>7}"]
    for stage, r in m["rays"].items():
        if r["rays"] == 0:
            lines.append(f"{stage:<12}{0:>9}   (no rays cast)")
            continue
        lines.append(f"{stage:<12}{r['rays']:>9}{r['rays_per_s'] / 1e6:>9.2f}"
                     f"{r['intersects_first_rays_per_s'] / 1e6:>11.2f}"
                     f"{r['occlusion_rays_per_s'] / 1e6:>10.2f}"
                     f"{r['ratio_to_intersects_first']:>8.2f}{r['ratio_to_occlusion']:>7.2f}")
    lines.append("raw first = one trimesh intersects_first call, raw occl = one Embree occlusion "
                 "query, both on as many random rays in the mesh's box (Mray/s)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    m = measure(args.scenario, args.repeat, args.seed)
    print(json.dumps(m, indent=1) if args.json else format_report(m))
    return 0
