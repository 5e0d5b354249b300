"""Tests for the instance assembly (planner.assemble.build_instance) against brute force."""

import itertools

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from planner.assemble import AssemblyInputs, OptwindParams, build_instance
from planner.imaging import in_fov
from planner.problem import load_instance, save_instance


def make_inputs(seed=0, n_sites=5, n_div=4, n_patches=12, unreachable=(), view_prob=0.6):
    """Random but geometric-looking inputs: patches on a far wall, sites on the near rim."""
    rng = np.random.default_rng(seed)
    az = np.linspace(150, 210, n_patches)
    r = 30.0
    centres = np.column_stack([r * np.sin(np.radians(az)), r * np.cos(np.radians(az)),
                               rng.uniform(-15, -2, n_patches)])
    half = 1.0
    tangent = np.column_stack([np.cos(np.radians(az)), -np.sin(np.radians(az)), np.zeros(n_patches)])
    up = np.array([0.0, 0.0, 1.0])
    corners = np.stack([centres + s * half * tangent + u * half * up
                        for s, u in ((-1, 1), (1, 1), (1, -1), (-1, -1))], axis=1)
    sites = np.column_stack([np.linspace(-20, 20, n_sites), np.full(n_sites, 40.0), np.zeros(n_sites)])
    dist = np.abs(sites[:, None, 0] - sites[None, :, 0])
    for u in unreachable:
        dist[u, :] = dist[:, u] = np.inf
        dist[u, u] = 0.0
    vis = rng.random((n_sites, n_patches)) < view_prob
    vs, vp = np.nonzero(vis)
    inc = rng.uniform(0, 90, (n_div, n_patches))
    inc[rng.random((n_div, n_patches)) < 0.2] = np.nan
    sun_up = np.ones(n_div, dtype=bool)
    sun_up[-1] = False
    return AssemblyInputs(
        name="t", mission_start_utc="2025-01-01T00:00:00Z", division_length_s=3600.0,
        division_sun_up=sun_up, incidence_deg=inc, vis_site=vs, vis_patch=vp,
        vis_view_h_deg=rng.uniform(-70, 70, vs.size), vis_view_v_deg=rng.uniform(-40, 40, vs.size),
        site_names=tuple(f"S{i}" for i in range(n_sites)), site_xyz_m=sites,
        camera_xyz_m=sites + [0, 0, 1.5], distance_m=dist, start_site=0, speed_m_per_s=0.1,
        max_total_distance_m=np.inf, max_distance_per_division_m=np.inf,
        patch_centre_m=centres, patch_corners_m=corners,
        patch_label=np.array([0] * (n_patches - 2) + [1, 1]), patch_label_names=("wall", "floor"),
        fov_h_deg=40.0, fov_v_deg=30.0, imaging_time_s=60.0)


PARAMS = OptwindParams(abs_deg={"view_h_deg": (-45, 45), "incidence_deg": (0, 70)},
                       rel_deg={"view_h_deg": (5, 40), "incidence_deg": (0, 15)})
PARAMS_V = OptwindParams(
    abs_deg={"view_h_deg": (-60, 60), "incidence_deg": (0, 80), "view_v_deg": (-30, 30)},
    rel_deg={"view_h_deg": (0, 40), "incidence_deg": (0, 15), "view_v_deg": (0, 20)},
    label_weights={"floor": 2.0})


def brute_force(inp, params):
    """Every qualifying (division, site, patch) by loops, and best scores by all pairs."""
    names = params.rating_names
    views = {}  # (t, l, k) -> ratings tuple
    reach = np.isfinite(inp.distance_m[inp.start_site])
    for w in range(inp.vis_site.size):
        site, k = int(inp.vis_site[w]), int(inp.vis_patch[w])
        for t in range(inp.incidence_deg.shape[0]):
            if not inp.division_sun_up[t] or np.isnan(inp.incidence_deg[t, k]) or not reach[site]:
                continue
            vals = {"view_h_deg": int(np.rint(inp.vis_view_h_deg[w])),
                    "incidence_deg": int(np.rint(inp.incidence_deg[t, k])),
                    "view_v_deg": int(np.rint(inp.vis_view_v_deg[w]))}
            r = tuple(vals[n] for n in names)
            # a floor's view_h is measured from north: its absolute limits do not apply
            floor = inp.patch_label_names[inp.patch_label[k]] == "floor"
            if all(params.abs_deg[n][0] <= vals[n] <= params.abs_deg[n][1] for n in names
                   if not (floor and n == "view_h_deg")):
                views[(t, site, k)] = r
    best = np.zeros(inp.incidence_deg.shape[1])
    for k in range(best.size):
        mine = [r for (_t, _s, kk), r in views.items() if kk == k]
        if not mine:
            continue
        w = params.label_weights.get(inp.patch_label_names[inp.patch_label[k]], 1.0)
        best[k] = params.score_single * w
        if any(all(params.rel_deg[n][0] <= abs(a[i] - b[i]) <= params.rel_deg[n][1]
                   for i, n in enumerate(names))
               for a, b in itertools.combinations(mine, 2)):
            best[k] = params.score_pair_total * w
    return views, best


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("params", [PARAMS, PARAMS_V], ids=["hv", "hvv"])
def test_views_and_best_scores_match_brute_force(seed, params):
    """Nodes, qualifying views, ratings and best_score equal a loop-by-loop reference."""
    inp = make_inputs(seed, unreachable=(4,) if seed % 2 else ())
    inst = build_instance(inp, params)
    views, best = brute_force(inp, params)
    got = {}
    for n in range(inst.n_nodes):
        for v in range(*inst.views_of(n).indices(inst.n_views)):
            key = (int(inst.node_division[n]), int(inst.node_site[n]), int(inst.view_patch[v]))
            got[key] = tuple(int(x) for x in inst.view_ratings_deg[v])
    assert got == views
    np.testing.assert_allclose(inst.best_score, best)
    assert inst.rating_names == params.rating_names


def test_floor_views_skip_the_absolute_horizontal_limit():
    """A floor patch seen at a view_h outside the absolute limits still qualifies (its view_h
    is an azimuth from north, not an obliqueness); a wall patch at the same angle does not."""
    inp = make_inputs(0, view_prob=1.0)
    vh = np.full(inp.vis_site.size, 80.0)  # outside PARAMS' (-45, 45)
    inc = np.full_like(inp.incidence_deg, 10.0)
    import dataclasses

    inst = build_instance(dataclasses.replace(inp, vis_view_h_deg=vh, incidence_deg=inc), PARAMS)
    labels = np.asarray(inp.patch_label)
    seen = set(inst.view_patch.tolist())
    assert seen == set(np.flatnonzero(labels == 1).tolist())


def test_windows_service_and_images():
    """Windows are [tT, (t+1)T - service]; service = images x imaging time; images cover views."""
    inp = make_inputs(1)
    inst = build_instance(inp, PARAMS)
    assert inst.n_nodes > 0
    t_len = inp.division_length_s
    n_img = np.diff(inst.node_image_ptr)
    assert (n_img >= 1).all()
    np.testing.assert_allclose(inst.node_service_s, n_img * inp.imaging_time_s)
    np.testing.assert_allclose(inst.node_open_s, inst.node_division * t_len)
    np.testing.assert_allclose(inst.node_close_s, (inst.node_division + 1) * t_len - inst.node_service_s)
    assert inst.division_sun_up[inst.node_division].all()
    for n in range(inst.n_nodes):
        views = inst.views_of(n)
        imgs = inst.view_image[views]
        assert ((imgs >= inst.node_image_ptr[n]) & (imgs < inst.node_image_ptr[n + 1])).all()
        cam = inp.camera_xyz_m[inst.node_site[n]]
        for v, i in zip(range(*views.indices(inst.n_views)), imgs, strict=True):
            k = inst.view_patch[v]
            assert in_fov(inp.patch_corners_m[k] - cam, inst.image_pan_deg[i],
                          inst.image_tilt_deg[i], inp.fov_h_deg, inp.fov_v_deg).all()


def test_unreachable_site_has_no_nodes_and_night_none():
    """A site unreachable from the start and a night division contribute no node."""
    inp = make_inputs(2, unreachable=(3,))
    inst = build_instance(inp, PARAMS)
    assert 3 not in inst.node_site
    assert (inst.node_division != inp.incidence_deg.shape[0] - 1).all()
    assert inst.meta["dropped_unreachable_views"] >= 0


def test_shadowed_patch_has_no_rating():
    """A patch unlit in every division has no view and best score 0."""
    inp = make_inputs(3)
    inp.incidence_deg[:, 0] = np.nan
    inst = build_instance(inp, PARAMS)
    assert 0 not in inst.view_patch
    assert inst.best_score[0] == 0


def test_save_load_round_trip(tmp_path):
    """An assembled instance survives the npz round trip."""
    inst = build_instance(make_inputs(4), PARAMS_V, input_hash="abc")
    back = load_instance(save_instance(inst, tmp_path / "i.npz"))
    assert_array_equal(back.view_ratings_deg, inst.view_ratings_deg)
    assert back.input_hash == "abc" and back.rating_names == inst.rating_names


@pytest.mark.parametrize("bad, match", [
    (dict(abs_deg={"view_h_deg": (0, 1)}, rel_deg={"view_h_deg": (0, 1)}), "incidence_deg"),
    (dict(abs_deg={"view_h_deg": (5, 1), "incidence_deg": (0, 1)},
          rel_deg={"view_h_deg": (0, 1), "incidence_deg": (0, 1)}), "min <= max"),
    (dict(abs_deg=PARAMS.abs_deg, rel_deg=PARAMS.rel_deg, score_single=0.8, score_pair_total=0.5),
     "score_single"),
])
def test_params_validate(bad, match):
    """OptwindParams refuses inconsistent thresholds and scores, saying what is wrong."""
    with pytest.raises(ValueError, match=match):
        OptwindParams(**bad)


# ----- lighting at the image's own time (planner.image_time rules) ----------------------------

S_INT = 6  # sample intervals per division in these tests


def with_samples(inp, seed, n_int=S_INT):
    """``inp`` plus (K, S + 1, P) sample incidences: the centre value drifting through the
    division, with random shadow runs, so that views come and go within a division."""
    import dataclasses

    rng = np.random.default_rng(100 + seed)
    k_, p_ = inp.incidence_deg.shape
    base = np.where(np.isnan(inp.incidence_deg), rng.uniform(0, 90, (k_, p_)), inp.incidence_deg)
    drift = rng.uniform(-20, 20, (k_, 1, p_)) * np.linspace(-1, 1, n_int + 1)[None, :, None]
    s = base[:, None, :] + drift
    shade = np.zeros_like(s, dtype=bool)
    starts = rng.integers(0, n_int + 1, (k_, p_))
    lengths = rng.integers(0, n_int + 2, (k_, p_))
    i = np.arange(n_int + 1)[None, :, None]
    shade = (rng.random((k_, 1, p_)) < 0.5) & (i >= starts[:, None, :]) & (i < (starts + lengths)[:, None, :])
    s[shade | (s < 0) | (s >= 90)] = np.nan
    return dataclasses.replace(inp, sample_incidence_deg=s)


def sample_ok(inp, params):
    s = inp.sample_incidence_deg
    r = np.rint(np.where(np.isfinite(s), s, 0.0))
    lo, hi = params.abs_deg["incidence_deg"]
    return np.isfinite(s) & (r >= lo) & (r <= hi)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("params", [PARAMS, PARAMS_V], ids=["hv", "hvv"])
def test_whole_rule_is_the_centre_rule_on_views_lit_throughout(seed, params):
    """'whole' = the centre rule applied to the mean incidence of views that qualify at every
    sample of their division (and nothing else)."""
    import dataclasses

    from planner.image_time import ImageTimeParams

    inp = with_samples(make_inputs(seed, unreachable=(4,) if seed % 2 else ()), seed)
    ok_all = sample_ok(inp, params).all(axis=1)
    mean = np.where(np.isfinite(inp.sample_incidence_deg), inp.sample_incidence_deg, 0).mean(axis=1)
    ref = dataclasses.replace(inp, incidence_deg=np.where(ok_all, mean, np.nan))
    views, best = brute_force(ref, params)
    inst = build_instance(inp, params, image_time=ImageTimeParams(rule="whole"))
    got = {}
    for n in range(inst.n_nodes):
        for v in range(*inst.views_of(n).indices(inst.n_views)):
            key = (int(inst.node_division[n]), int(inst.node_site[n]), int(inst.view_patch[v]))
            got[key] = tuple(int(x) for x in inst.view_ratings_deg[v])
    assert got == views and len(views) > 0
    np.testing.assert_allclose(inst.best_score, best)


def site_part(inp, params, site):
    """Patches that ``site`` sees within the absolute view limits (floors skip view_h's)."""
    out = set()
    for w in np.flatnonzero(inp.vis_site == site):
        k = int(inp.vis_patch[w])
        vals = {"view_h_deg": np.rint(inp.vis_view_h_deg[w]), "view_v_deg": np.rint(inp.vis_view_v_deg[w])}
        floor = inp.patch_label_names[inp.patch_label[k]] == "floor"
        if all(params.abs_deg[n][0] <= vals[n] <= params.abs_deg[n][1] for n in vals
               if n in params.abs_deg and not (floor and n == "view_h_deg")):
            out.add(k)
    return out


def all_pairs_best(inst, params, inp):
    """best_score by comparing every two views of a patch (eq. 11), from the instance's views."""
    best = np.zeros(inst.n_patches)
    for k in range(inst.n_patches):
        r = inst.view_ratings_deg[inst.view_patch == k]
        if r.shape[0] == 0:
            continue
        w = params.label_weights.get(inp.patch_label_names[inp.patch_label[k]], 1.0)
        pair = any(np.all((np.abs(a - b) >= inst.rel_min_deg) & (np.abs(a - b) <= inst.rel_max_deg))
                   for a, b in itertools.combinations(r.astype(float), 2))
        best[k] = (params.score_pair_total if pair else params.score_single) * w
    return best


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("params", [PARAMS, PARAMS_V], ids=["hv", "hvv"])
def test_clipped_rule_windows_hold_only_views_lit_throughout(seed, params):
    """'clipped': each window runs between two samples of its division, every view qualifies at
    every sample from its opening to the end of its imaging and is rated with the mean there,
    no sub-interval that fits its images keeps more view weight, and best_score is eq. 11 over the
    views."""
    from planner.image_time import ImageTimeParams, sample_times_s
    from planner.imaging import group_images

    inp = with_samples(make_inputs(seed, unreachable=(4,) if seed % 2 else ()), seed)
    inst = build_instance(inp, params, image_time=ImageTimeParams(rule="clipped"))
    ok = sample_ok(inp, params)
    tau = sample_times_s(inp.incidence_deg.shape[0], inp.division_length_s, S_INT)
    z_inc = inst.rating_names.index("incidence_deg")
    assert inst.n_nodes > 0 and inst.meta["samples_per_division"] == S_INT
    for n in range(inst.n_nodes):
        t, site = int(inst.node_division[n]), int(inst.node_site[n])
        i0 = int(np.flatnonzero(np.isclose(tau[t], inst.node_open_s[n]))[0])
        i1 = int(np.flatnonzero(np.isclose(tau[t], inst.node_close_s[n] + inst.node_service_s[n]))[0])
        assert i0 < i1
        vs = inst.views_of(n)
        patches = inst.view_patch[vs]
        assert ok[t, i0:i1 + 1][:, patches].all()
        mean = inp.sample_incidence_deg[t, i0:i1 + 1][:, patches].mean(axis=0)
        assert_array_equal(inst.view_ratings_deg[vs, z_inc], np.rint(mean))
        site_patches = site_part(inp, params, site)
        assert set(patches.tolist()) <= site_patches
        weight = {k: params.label_weights.get(inp.patch_label_names[inp.patch_label[k]], 1.0)
                  for k in site_patches}
        kept = sum(weight[k] for k in patches.tolist())
        for a in range(S_INT):
            for b in range(a + 1, S_INT + 1):
                more = [p for p in site_patches if ok[t, a:b + 1, p].all()]
                if sum(weight[k] for k in more) > kept + 1e-9:
                    g = group_images(inp.camera_xyz_m[site], inp.patch_corners_m[more],
                                     inp.patch_centre_m[more], inp.fov_h_deg, inp.fov_v_deg)
                    assert len(g) * inp.imaging_time_s > tau[t, b] - tau[t, a] + 1e-9
    np.testing.assert_allclose(inst.best_score, all_pairs_best(inst, params, inp))


def test_clipped_rule_golden_keep_share():
    """Two patches, one lit all division long, one only in its first half: the clipped window is
    that first half with both; keeping half the views is enough for the whole division with one."""
    import dataclasses

    from planner.image_time import ImageTimeParams

    inp = make_inputs(0, n_sites=1, n_div=2, n_patches=2, view_prob=1.0)
    s = np.full((2, 5, 2), np.nan)
    s[0, :, 0] = 30.0
    s[0, :3, 1] = 40.0
    inp = dataclasses.replace(inp, sample_incidence_deg=s, vis_view_h_deg=np.zeros(2))
    t_len = inp.division_length_s
    inst = build_instance(inp, PARAMS, image_time=ImageTimeParams(rule="clipped"))
    assert inst.n_nodes == 1
    assert inst.view_patch.tolist() == [0, 1]
    assert inst.node_open_s[0] == 0.0
    assert inst.node_close_s[0] + inst.node_service_s[0] == pytest.approx(t_len / 2)
    half = build_instance(inp, PARAMS, image_time=ImageTimeParams(rule="clipped", keep_share=0.5))
    assert half.view_patch.tolist() == [0]
    assert half.node_close_s[0] + half.node_service_s[0] == pytest.approx(t_len)
    whole = build_instance(inp, PARAMS, image_time=ImageTimeParams(rule="whole"))
    assert whole.view_patch.tolist() == [0]  # patch 1 is dark in the second half


def test_sampled_rules_need_samples():
    """A rule other than 'centre' without sample incidences is refused, saying what it needs."""
    from planner.image_time import ImageTimeParams

    with pytest.raises(ValueError, match="sample_incidence_deg"):
        build_instance(make_inputs(0), PARAMS, image_time=ImageTimeParams(rule="clipped"))
