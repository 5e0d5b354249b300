"""Small random OPTWIND instances with no geometry, and simulated mission states, for tests,
properties and benchmarks.

Sites are random points on a plane; views are random ratings around each patch. The same
seed always gives the same instance, and the same states.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from planner.plan import Plan
from planner.problem import Instance
from planner.replan import advance_past
from planner.state import MissionState


def random_instance(seed: int = 0, *, n_sites: int = 5, n_divisions: int = 3,
                    n_patches: int = 8, view_prob: float = 0.5,
                    division_length_s: float = 3600.0, speed_m_per_s: float = 0.05,
                    imaging_time_s: float = 60.0, max_total_distance_m: float = float("inf"),
                    max_distance_per_division_m: float = float("inf")) -> Instance:
    """A random instance: every (division, site) with at least one view is a node.

    Ratings are (view_h_deg, incidence_deg); relative thresholds ask for 5-40 degrees of
    view difference and at most 15 degrees of incidence difference.
    """
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-60.0, 60.0, size=(n_sites, 2))
    site_xyz = np.column_stack([xy, np.zeros(n_sites)])
    dist = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=-1)
    # each site looks at each patch from a fixed horizontal angle; incidence varies by division
    site_angle = rng.integers(-45, 46, size=(n_sites, n_patches))
    incidence = rng.integers(0, 70, size=(n_divisions, n_patches))
    node_div: list[int] = []
    node_site: list[int] = []
    ptr, img_ptr = [0], [0]
    vpatch: list[int] = []
    vrat: list[list[int]] = []
    vimg: list[int] = []
    pan: list[float] = []
    tilt: list[float] = []
    for t in range(n_divisions):
        for s in range(n_sites):
            seen = np.flatnonzero(rng.random(n_patches) < view_prob)
            if seen.size == 0:
                continue
            node_div.append(t)
            node_site.append(s)
            # one image per two patches: images group neighbouring patches
            n_img = (seen.size + 1) // 2
            base = len(pan)
            pan.extend(rng.uniform(0, 360, n_img).tolist())
            tilt.extend(rng.uniform(-45, 0, n_img).tolist())
            img_ptr.append(base + n_img)
            for j, k in enumerate(seen):
                vpatch.append(int(k))
                vrat.append([int(site_angle[s, k]), int(incidence[t, k])])
                vimg.append(base + j // 2)
            ptr.append(len(vpatch))
    node_div_a = np.array(node_div, dtype=np.int64)
    n_img_per_node = np.diff(np.array(img_ptr))
    service = n_img_per_node * imaging_time_s
    open_s = node_div_a * division_length_s
    close_s = (node_div_a + 1) * division_length_s - service
    vrat_a = np.array(vrat, dtype=np.int32).reshape(-1, 2)
    vpatch_a = np.array(vpatch, dtype=np.int64)
    rel_min = np.array([5.0, 0.0])
    rel_max = np.array([40.0, 15.0])
    score_single = np.full(n_patches, 0.5)
    score_stereo = np.full(n_patches, 0.5)
    best = np.zeros(n_patches)
    for patch in range(n_patches):
        r = vrat_a[vpatch_a == patch]
        if len(r) == 0:
            continue
        best[patch] = score_single[patch]
        d = np.abs(r[:, None, :] - r[None, :, :])
        ok = np.all((d >= rel_min) & (d <= rel_max), axis=-1)
        np.fill_diagonal(ok, False)
        if ok.any():
            best[patch] += score_stereo[patch]
    return Instance(
        name=f"random-{seed}", mission_start_utc="2025-01-01T00:00:00Z",
        division_length_s=division_length_s, n_divisions=n_divisions,
        division_sun_up=np.ones(n_divisions, dtype=bool),
        site_names=tuple(f"S{i}" for i in range(n_sites)), site_xyz_m=site_xyz,
        distance_m=dist, start_site=0, speed_m_per_s=speed_m_per_s,
        max_total_distance_m=max_total_distance_m,
        max_distance_per_division_m=max_distance_per_division_m,
        node_division=node_div_a, node_site=np.array(node_site, dtype=np.int64),
        node_open_s=open_s.astype(float), node_close_s=close_s.astype(float),
        node_service_s=service.astype(float),
        node_image_ptr=np.array(img_ptr, dtype=np.int64),
        image_pan_deg=np.array(pan, dtype=float), image_tilt_deg=np.array(tilt, dtype=float),
        node_view_ptr=np.array(ptr, dtype=np.int64), view_patch=vpatch_a,
        view_ratings_deg=vrat_a, view_image=np.array(vimg, dtype=np.int64),
        n_patches=n_patches, patch_label=np.zeros(n_patches, dtype=np.int64),
        patch_label_names=("wall",), score_single=score_single, score_stereo=score_stereo,
        best_score=best, rating_names=("view_h_deg", "incidence_deg"),
        abs_min_deg=np.array([-45.0, 0.0]), abs_max_deg=np.array([45.0, 70.0]),
        rel_min_deg=rel_min, rel_max_deg=rel_max,
    )


def flown_states(instance: Instance, plan: Plan, state: MissionState, *,
                 accept_fraction: float = 0.5, delays_s: tuple[float, ...] = (0.0, 600.0, 3600.0),
                 seed: int = 0) -> list[MissionState]:
    """The mission states after each visit of ``plan`` flown from ``state``: a seeded
    ``accept_fraction`` of every visit's views accepted (the rest rejected) and a random
    delay from ``delays_s`` after each visit, as events reach the onboard re-planner. The
    images with an accepted view are the state's ``images_taken`` (the model objective's),
    as the scheduler keeps them."""
    rng = np.random.default_rng(seed)
    patches, ratings, images, out = [], [], [], []
    for v in plan.visits:
        sl = instance.views_of(v.node)
        keep = rng.random(sl.stop - sl.start) < accept_fraction
        patches += instance.view_patch[sl][keep].tolist()
        ratings += instance.view_ratings_deg[sl][keep].tolist()
        if instance.view_image.size:
            images += np.unique(instance.view_image[sl][keep]).tolist()
        state = advance_past(instance, state, v)
        state = replace(state, t_s=state.t_s + float(rng.choice(delays_s)),
                        views_patch=np.array(patches, dtype=np.int64),
                        views_ratings_deg=np.array(ratings, dtype=np.int32).reshape(
                            -1, instance.n_ratings),
                        images_taken=np.array(images, dtype=np.int64))
        out.append(state)
    return out


def wall_instance(camera_xy_m: list[tuple[float, float]], footprints: list[list[int]],
                  sun_az_deg: list[float], *, sun_el_deg: float = 30.0, n_patches: int = 24,
                  patch_size_m: float = 4.0, wall_depth_m: float = 10.0) -> Instance:
    """A straight wall seen by hand-placed images, with view geometry, for the predictor.

    Patch ``k`` is a square of ``patch_size_m`` centred at ``(k * patch_size_m, 0,
    -wall_depth_m)``, facing south (normal ``-y``). Image ``i`` is the only image of node
    ``i`` (division ``i``, site ``i``): its camera stands at ``camera_xy_m[i]`` at height 0,
    its footprint is ``footprints[i]`` (patch indices) and the sun of its node comes from
    azimuth ``sun_az_deg[i]`` (clockwise from north) at ``sun_el_deg``. Each footprint patch
    is also a qualifying view of the node, rated by its horizontal view angle and incidence.
    """
    n = len(camera_xy_m)
    if not (len(footprints) == len(sun_az_deg) == n):
        raise ValueError("wall_instance needs one footprint and one sun azimuth per camera")
    cams = np.array([[x, y, 0.0] for x, y in camera_xy_m], dtype=float).reshape(-1, 3)
    centre = np.column_stack([np.arange(n_patches) * patch_size_m, np.zeros(n_patches),
                              np.full(n_patches, -wall_depth_m)])
    normal = np.tile([0.0, -1.0, 0.0], (n_patches, 1))
    az, el = np.radians(np.asarray(sun_az_deg, dtype=float)), np.radians(sun_el_deg)
    sun = np.column_stack([np.sin(az) * np.cos(el), np.cos(az) * np.cos(el),
                           np.full(n, np.sin(el))])
    div_len = 3600.0
    vpatch, vrat, vimg, vptr, fptr, fpatch = [], [], [], [0], [0], []
    for i, foot in enumerate(footprints):
        ks = sorted(int(k) for k in foot)
        for k in ks:
            w = cams[i] - centre[k]
            view_h = np.degrees(np.arctan2(w[0], -w[1]))
            inc = np.degrees(np.arccos(np.clip(sun[i] @ normal[k], -1.0, 1.0)))
            vpatch.append(k)
            vrat.append([int(round(view_h)), int(round(inc))])
            vimg.append(i)
        vptr.append(len(vpatch))
        fpatch.extend(ks)
        fptr.append(len(fpatch))
    dist = np.linalg.norm(cams[:, None, :2] - cams[None, :, :2], axis=-1)
    vpatch_a = np.array(vpatch, dtype=np.int64)
    best = np.zeros(n_patches)
    best[np.unique(vpatch_a)] = 1.0
    return Instance(
        name="wall", mission_start_utc="2025-01-01T00:00:00Z", division_length_s=div_len,
        n_divisions=n, division_sun_up=np.ones(n, dtype=bool),
        site_names=tuple(f"S{i}" for i in range(n)), site_xyz_m=cams.copy(), distance_m=dist,
        start_site=0, speed_m_per_s=1.0, max_total_distance_m=float("inf"),
        max_distance_per_division_m=float("inf"),
        node_division=np.arange(n, dtype=np.int64), node_site=np.arange(n, dtype=np.int64),
        node_open_s=np.arange(n) * div_len, node_close_s=np.arange(n) * div_len + div_len - 60.0,
        node_service_s=np.full(n, 60.0), node_image_ptr=np.arange(n + 1, dtype=np.int64),
        image_pan_deg=np.zeros(n), image_tilt_deg=np.zeros(n),
        node_view_ptr=np.array(vptr, dtype=np.int64), view_patch=vpatch_a,
        view_ratings_deg=np.array(vrat, dtype=np.int32).reshape(-1, 2),
        view_image=np.array(vimg, dtype=np.int64), n_patches=n_patches,
        patch_label=np.zeros(n_patches, dtype=np.int64), patch_label_names=("wall",),
        score_single=np.full(n_patches, 0.5), score_stereo=np.full(n_patches, 0.5),
        best_score=best, rating_names=("view_h_deg", "incidence_deg"),
        abs_min_deg=np.array([-90.0, 0.0]), abs_max_deg=np.array([90.0, 90.0]),
        rel_min_deg=np.array([5.0, 0.0]), rel_max_deg=np.array([40.0, 15.0]),
        site_camera_m=cams, patch_centre_m=centre, patch_normal=normal,
        patch_area_m2=np.full(n_patches, patch_size_m ** 2), node_sun_in_site=sun,
        image_foot_ptr=np.array(fptr, dtype=np.int64),
        image_foot_patch=np.array(fpatch, dtype=np.int64))
