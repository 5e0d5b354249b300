"""A small cylinder pit and a synthetic mission message stream, for tests and benchmarks.

No planner: the geometry is built here from a few lines of numpy, and the messages are
``schemas.messages`` models with plausible contents (the rover drives between sites, takes
images, some patches are rejected, coverage grows, plans are replaced now and then).
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np

from ground.geometry import SceneGeometry


def cylinder_geometry(*, radius_m: float = 40.0, depth_m: float = 30.0, n_around: int = 24,
                      n_down: int = 4, n_sites: int = 12, n_divisions: int = 12,
                      division_length_s: float = 3600.0, latitude_deg: float = 10.0,
                      seed: int = 0) -> SceneGeometry:
    """A cylinder pit with ``n_around x n_down`` wall patches and sites on a rim ring.

    The sun turns once around the pit over the divisions in a plane tilted ``latitude_deg``
    from vertical (the analytic model's shape); incidence is the angle between the sun and
    the patch normal, NaN where the sun is behind the patch or below the horizon.
    """
    rng = np.random.default_rng(seed)
    az = np.linspace(0.0, 2 * np.pi, n_around + 1)
    z = np.linspace(0.0, -depth_m, n_down + 1)
    # wall mesh and patches share the same grid
    grid = np.array([[radius_m * np.sin(a), radius_m * np.cos(a), h] for h in z for a in az])
    w = n_around + 1
    faces, corners, centres, normals = [], [], [], []
    for i in range(n_down):
        for j in range(n_around):
            a, b, c, d = i * w + j, i * w + j + 1, (i + 1) * w + j + 1, (i + 1) * w + j
            faces += [[a, b, c], [a, c, d]]
            quad = grid[[a, b, c, d]]
            corners.append(quad)
            centre = quad.mean(axis=0)
            centres.append(centre)
            n = -np.array([centre[0], centre[1], 0.0])
            normals.append(n / np.linalg.norm(n))
    ring = np.linspace(0, 2 * np.pi, n_sites, endpoint=False) + rng.uniform(0, 0.1)
    sites = np.column_stack([(radius_m + 8) * np.sin(ring), (radius_m + 8) * np.cos(ring),
                             np.zeros(n_sites)])
    hour = 2 * np.pi * (np.arange(n_divisions) + 0.5) / n_divisions
    lat = np.radians(latitude_deg)
    # hour angle from midnight: east at 6 h, toward the equator (south) and up at noon
    sun = np.column_stack([np.sin(hour), np.cos(hour) * np.sin(lat), -np.cos(hour) * np.cos(lat)])
    # the rim ring is the traverse graph: neighbours only, never across the pit
    ring_edges = np.array([[i, (i + 1) % n_sites] for i in range(n_sites)], dtype=np.int64)
    normals_a = np.array(normals)
    centres_a = np.array(centres)
    cos_inc = normals_a @ sun.T  # (P, K)
    inc = np.degrees(np.arccos(np.clip(cos_inc, -1, 1)))
    inc[(cos_inc <= 0) | (sun[:, 2] <= 0)[None, :]] = np.nan
    return SceneGeometry(
        vertices_m=grid, faces=np.array(faces), patch_corners_m=np.array(corners),
        patch_centre_m=np.array(centres), site_names=tuple(f"S{i:02d}" for i in range(n_sites)),
        site_xyz_m=sites, mission_start_utc=datetime(2026, 1, 1, tzinfo=UTC),
        division_length_s=division_length_s, sun_in_site=sun, incidence_deg=inc,
        score_single=np.full(len(corners), 0.5),
        patch_azimuth_deg=np.degrees(np.arctan2(centres_a[:, 0], centres_a[:, 1])) % 360.0,
        patch_depth_m=-centres_a[:, 2],
        rim_xy_m=radius_m * np.column_stack([np.sin(az[:-1]), np.cos(az[:-1])]),
        patch_normal=normals_a, traverse_edges=ring_edges,
        traverse_predecessor=_predecessors(sites, ring_edges))


def _predecessors(xyz: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Shortest-path predecessors (L, L) over ``edges`` weighted by straight length."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import shortest_path

    n = len(xyz)
    w = np.linalg.norm(xyz[edges[:, 0]] - xyz[edges[:, 1]], axis=1)
    graph = csr_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, pred = shortest_path(graph, method="D", directed=False, return_predecessors=True)
    return pred


def _xyz(p: np.ndarray) -> tuple[float, float, float]:
    return float(p[0]), float(p[1]), float(p[2])


def synthetic_mission(geom: SceneGeometry, *, rover: str = "r1", n_visits: int = 40,
                      images_per_visit: int = 3, states_per_leg: int = 6,
                      reject_prob: float = 0.15, replan_every: int = 10,
                      faults: bool = True, seed: int = 0) -> list[tuple[str, str, object]]:
    """``(rover, kind, message)`` triples of a whole mission, in publication order.

    Per visit: driving states along the leg, an arrival state, ``images_per_visit`` image
    reports (a patch is rejected with ``reject_prob``), a coverage report; every
    ``replan_every`` visits a new plan version (an Event of kind replan with a latency).
    A mission clock message comes before every message that moves time on. With ``faults``:
    a third of the way in, the scheduler's liveliness drops and comes back (a kill and its
    recovery); half way, a flood of five "rover late" faults at one instant.
    """
    from datetime import timedelta

    from ground.mission_logger import SchedulerLiveliness
    from schemas.messages import (
        Clock,
        Coverage,
        Event,
        ImageReport,
        PatchCoverage,
        PatchResult,
        RoverState,
    )
    from schemas.plan import Plan, PlannedImage, PlannedVisit

    rng = np.random.default_rng(seed)
    out: list[tuple[str, str, object]] = []
    seq = iter(range(10**9))
    n_sites, n_patches = len(geom.site_names), geom.n_patches
    views = np.zeros(n_patches, dtype=np.int64)
    score = np.zeros(n_patches)
    site, odo, t, version = 0, 0.0, 0.0, 0
    dt_visit = geom.division_length_s * geom.n_divisions / max(n_visits, 1)

    def utc(t_s: float):
        return geom.mission_start_utc + timedelta(seconds=t_s)

    def plan_msg(first_visit: int) -> Plan:
        nonlocal version
        version += 1
        stops = rng.integers(0, n_sites, size=max(n_visits - first_visit, 1))
        visits = []
        for i, s in enumerate(stops):
            start = t + (i + 0.5) * dt_visit
            served = tuple(int(k) for k in rng.choice(n_patches, size=min(2, n_patches),
                                                      replace=False))
            image = PlannedImage(image=i, t_s=start, time_utc=utc(start),
                                 site=geom.site_names[int(s)],
                                 pan_deg=float(rng.uniform(0, 360)), tilt_deg=-30.0,
                                 patches=served, ratings_deg=tuple((10, 40) for _ in served))
            visits.append(PlannedVisit(
                division=int(min(start // geom.division_length_s, geom.n_divisions - 1)),
                site=geom.site_names[int(s)], arrive_s=start - 1.0, start_s=start,
                depart_s=start + 60.0, arrive_utc=utc(start - 1.0), start_utc=utc(start),
                depart_utc=utc(start + 60.0), images=(image,)))
        return Plan(sender=f"scheduler-{rover}", seq=next(seq), scenario="synthetic",
                    instance_hash="synthetic", solver="random", version=version, made_at_s=t,
                    based_on_state_seq=None, solve_time_s=0.0,
                    mission_start_utc=geom.mission_start_utc,
                    division_length_s=geom.division_length_s,
                    rating_names=("view_h_deg", "incidence_deg"), visits=tuple(visits))

    out.append((rover, "plan", plan_msg(0)))
    for v in range(n_visits):
        if faults and v == n_visits // 3:
            out.append((rover, "liveliness", SchedulerLiveliness(alive=False)))
        if faults and v == n_visits // 3 + 1:
            out.append((rover, "liveliness", SchedulerLiveliness(alive=True)))
            out.append((rover, "event", Event(
                sender=f"scheduler-{rover}", seq=next(seq), kind="recovered",
                text="restarted from the journal", refs={"rows": 10})))
        if faults and v == n_visits // 2:
            for i in range(5):
                out.append((rover, "event", Event(
                    sender=f"scheduler-{rover}", seq=next(seq), kind="fault",
                    text=f"rover late by {300 + 10 * i} s", refs={"what": "late"})))
        nxt = int((site + rng.integers(-2, 3)) % n_sites)  # a neighbour along the rim
        a, b = geom.site_xyz_m[site], geom.site_xyz_m[nxt]
        leg = float(np.linalg.norm(b - a))
        for s in range(1, states_per_leg + 1):
            f = s / states_per_leg
            t += 0.3 * dt_visit / states_per_leg
            out.append((rover, "state", RoverState(
                sender=rover, seq=next(seq), t_s=t, position_m=_xyz(a + f * (b - a)),
                odometer_m=odo + f * leg, mode="driving", battery_soc=0.8,
                plan_version=version, site=geom.site_names[nxt] if s == states_per_leg else None)))
        odo += leg
        site = nxt
        out.append((rover, "state", RoverState(
            sender=rover, seq=next(seq), t_s=t, site=geom.site_names[site], odometer_m=odo,
            mode="imaging", battery_soc=0.8, plan_version=version)))
        toward_pit = float(np.degrees(np.arctan2(-b[0], -b[1])))
        for i in range(images_per_visit):
            t += 0.1 * dt_visit
            ks = rng.choice(n_patches, size=min(4, n_patches), replace=False)
            results = []
            for k in ks:
                ok = bool(rng.random() >= reject_prob)
                results.append(PatchResult(patch=int(k), accepted=ok,
                                           reason=None if ok else "blur",
                                           ratings_deg={"view_h_deg": 10.0, "incidence_deg": 40.0}))
                if ok:
                    views[k] += 1
                    score[k] = 1.0 if views[k] >= 2 else 0.5
            out.append((rover, "image", ImageReport(
                sender=rover, seq=next(seq), image_id=f"{rover}-{v:04d}-{i}", t_s=t,
                site=geom.site_names[site], pan_deg=toward_pit + float(rng.uniform(-30, 30)),
                tilt_deg=float(rng.uniform(-45, -20)), patches=results)))
        listed = np.flatnonzero(views > 0)
        value = 100.0 * score.sum() / n_patches
        out.append((rover, "coverage", Coverage(
            sender=f"scheduler-{rover}", seq=next(seq), t_s=t, plan_version=version,
            patches=[PatchCoverage(patch=int(k), views=int(views[k]), score=float(score[k]))
                     for k in listed],
            model_value_pct=value, model_value_if_plan_completes_pct=min(100.0, value + 20.0))))
        if replan_every and (v + 1) % replan_every == 0 and v + 1 < n_visits:
            p = plan_msg(v + 1)
            out.append((rover, "event", Event(
                sender=f"scheduler-{rover}", seq=next(seq), kind="replan",
                text=f"plan v{p.version} after visit {v + 1}",
                refs={"version": p.version, "latency_s": float(rng.uniform(0.05, 0.5))})))
            out.append((rover, "plan", p))
    # the mission clock, as the mission runner publishes it: never behind what is reported
    timed: list[tuple[str, str, object]] = []
    clock_s = -1.0
    for item in out:
        t_s = getattr(item[2], "t_s", None)
        if t_s is not None and item[1] != "plan" and t_s > clock_s:
            clock_s = float(t_s)
            timed.append((rover, "clock", Clock(sender="mission", seq=next(seq), t_s=clock_s,
                                                rate=1.0)))
        timed.append(item)
    return timed
