"""Fit the predictor's parameters to model-loop outcomes, and judge it on pits held out.

One :class:`Outcome` is one loop: a plan's images on one pit, which of them the structure
from motion put in its largest model (and which model each went to), and the reconstructed
coverage of each patch. The fit has three stages, each on the outcomes it is given:

1. **Dense** (:class:`planner.recon.params.DenseParams`): given the images that really
   registered, the per-patch probability of :func:`planner.recon.pairs.support_probability`
   (the foot of the wall's ceiling ``foot_coverage`` with it, in the start's ``foot_band_m``)
   against each achievable patch's reconstructed coverage, by weighted least squares
   (``scipy.optimize.least_squares``, weights the patches' areas), for each
   ``support_pairs`` in 1..3, the best kept. The triangulation angles are the dense step's
   own settings and are not fitted.
2. **Match** (:class:`planner.recon.params.MatchParams`): every image pair a loop matched is an
   example, with the two-view inliers structure from motion verified for it (the loop's
   ``database.db``; outcomes without them give none); a least-squares fit of ``ln(1 +
   inliers)`` on the log overlap, the squared view angle, log range ratio, sun differences
   and log transition tilt, and the log incidence (their weights bounded to the signs the
   rule needs) gives the intercept, the two weights and the scales. Without any such pair
   the match rule is kept.
3. **Joins** (only when asked, ``fit_joins``): the join limit and a shift of the intercept that
   make the whole predictor's registered images agree best with the loops, the predicted
   coverage breaking near-ties (a grid search: the joined groups make the objective piecewise
   constant). Otherwise the start's join limit is kept: judged by leaving one built-in pit
   out at a time, the grid's choice moved between 50 and 400 inliers from fold to fold and
   predicted as well as the start's 150 on three pits and far worse on two
   (docs/results/objective.md).

:func:`adapt_intercept` is not a fit of the rule but a move of it to one pit: the intercept
shifted by that pit's own verified pairs (a mission's first images), every other parameter
kept.

:func:`evaluate` runs the whole predictor on other outcomes and reports, per outcome and per
pit, predicted against reconstructed coverage, registration agreement and rank correlations.
Nothing here reads files: :mod:`services.commands.calibrate` gathers the outcomes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from planner.problem import Instance
from planner.recon.pairs import (
    angle_window,
    entries_of_images,
    entry_pairs,
    pair_features,
    ray_cosine,
)
from planner.recon.params import DenseParams, MatchParams, ReconParams
from planner.recon.predict import predict
from planner.recon.table import sun_difference_deg, view_table


@dataclass(frozen=True, eq=False)
class Outcome:
    """One loop's outcome.

    Attributes
    ----------
    pit : str
        The pit's name: outcomes of one pit are held out together.
    label : str
        The plan's name (for reports).
    instance : Instance
        With view geometry.
    images : (A,) int
        The plan's instance images.
    model : (A,) int
        The model structure from motion put each in (0 the largest, -1 none).
    coverage : (P,) float
        Reconstructed coverage of each patch in [0, 1], NaN where unknown.
    coverage_achievable_pct : float
        The loop's coverage of the achievable wall, percent.
    optwind_pct : float
        The plan's OPTWIND model value, percent (NaN: unknown), for comparison.
    pairs : (Q, 3) int, optional
        Every image pair the loop matched: instance image a, image b, and the two-view
        inliers structure from motion verified (0 for a pair that did not match).
    """

    pit: str
    label: str
    instance: Instance
    images: np.ndarray
    model: np.ndarray
    coverage: np.ndarray
    coverage_achievable_pct: float
    optwind_pct: float = float("nan")
    pairs: np.ndarray | None = None

    @property
    def registered(self) -> np.ndarray:
        return self.images[self.model == 0]


# ----- stage 1: dense ----------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _DenseData:
    """The entry pairs among one outcome's registered images, and what the fit reads."""

    patch: np.ndarray  # (M,) patch of each pair
    angle_deg: np.ndarray
    cos_view: np.ndarray  # (M, 2)
    cos_inc: np.ndarray  # (M, 2)
    range_m: np.ndarray  # (M, 2)
    sun_az_deg: np.ndarray
    sun_el_deg: np.ndarray
    target: np.ndarray  # (K,) patches fitted
    foot: np.ndarray  # (K,) bool: at the foot of a wall (DenseParams.foot_band_m)
    coverage: np.ndarray  # (K,)
    weight: np.ndarray  # (K,)
    n_patches: int


def _dense_data(o: Outcome, dense: DenseParams) -> _DenseData:
    t = view_table(o.instance)
    ents = entries_of_images(t, np.unique(o.registered))
    ea, eb = entry_pairs(t, ents)
    lo, hi = angle_window(dense)
    dot = ray_cosine(t, ea, eb)
    keep = (dot >= lo) & (dot <= hi)
    ea, eb, ang = ea[keep], eb[keep], np.degrees(np.arccos(np.clip(dot[keep], -1.0, 1.0)))
    daz, dele = sun_difference_deg(t, t.entry_image[ea], t.entry_image[eb])
    w = t.patch_weight_m2
    target = np.flatnonzero((w > 0) & np.isfinite(o.coverage))
    return _DenseData(patch=t.entry_patch[ea], angle_deg=ang,
                      cos_view=np.column_stack([t.entry_cos_view[ea], t.entry_cos_view[eb]]),
                      cos_inc=np.column_stack([t.entry_cos_incidence[ea],
                                               t.entry_cos_incidence[eb]]),
                      range_m=np.column_stack([t.entry_range_m[ea], t.entry_range_m[eb]]),
                      sun_az_deg=daz, sun_el_deg=dele, target=target,
                      foot=t.patch_foot_height_m[target] < dense.foot_band_m,
                      coverage=np.clip(o.coverage[target], 0.0, 1.0), weight=w[target],
                      n_patches=t.n_patches)


_DENSE_FREE = ("pair_rate", "view_exponent", "incidence_exponent", "half_quality_range_m",
               "sun_azimuth_scale_deg", "sun_elevation_scale_deg", "max_coverage",
               "foot_coverage")
_DENSE_LO = np.array([math.log(1e-3), 0.0, 0.0, math.log(10.0), math.log(5.0), math.log(2.0),
                      0.05, 0.01])
_DENSE_HI = np.array([math.log(1e3), 4.0, 4.0, math.log(2000.0), math.log(720.0),
                      math.log(360.0), 1.0, 1.0])


def _dense_vector(d: DenseParams) -> np.ndarray:
    return np.array([math.log(d.pair_rate), d.view_exponent, d.incidence_exponent,
                     math.log(d.half_quality_range_m), math.log(d.sun_azimuth_scale_deg),
                     math.log(d.sun_elevation_scale_deg), d.max_coverage, d.foot_coverage])


def _dense_of(x: np.ndarray, base: DenseParams, support: int) -> DenseParams:
    return replace(base, pair_rate=float(math.exp(x[0])), view_exponent=float(x[1]),
                   incidence_exponent=float(x[2]), half_quality_range_m=float(math.exp(x[3])),
                   sun_azimuth_scale_deg=float(math.exp(x[4])),
                   sun_elevation_scale_deg=float(math.exp(x[5])),
                   max_coverage=float(min(max(x[6], 1e-6), 1.0)), support_pairs=support,
                   foot_coverage=(float(min(max(x[7], 1e-6), 1.0)) if x.size > 7
                                  else base.foot_coverage))


def _support(lam: np.ndarray, support: int) -> np.ndarray:
    term = np.exp(-lam)
    below = term.copy()
    for m in range(1, support):
        term = term * lam / m
        below = below + term
    return np.clip(1.0 - below, 0.0, 1.0)


def _dense_residuals(x: np.ndarray, data: list[_DenseData], base: DenseParams,
                     support: int) -> np.ndarray:
    d = _dense_of(x, base, support)
    out = []
    for dd in data:
        q = (dd.cos_view ** d.view_exponent * dd.cos_inc ** d.incidence_exponent
             / (1.0 + (dd.range_m / d.half_quality_range_m) ** 2))
        light = np.exp(-(dd.sun_az_deg / d.sun_azimuth_scale_deg) ** 2
                       - (dd.sun_el_deg / d.sun_elevation_scale_deg) ** 2)
        rate = d.pair_rate * q[:, 0] * q[:, 1] * light
        lam = np.bincount(dd.patch, weights=rate, minlength=dd.n_patches)[dd.target]
        prob = d.max_coverage * _support(lam, support) * np.where(dd.foot, d.foot_coverage, 1.0)
        out.append(np.sqrt(dd.weight / dd.weight.sum()) * (prob - dd.coverage))
    return np.concatenate(out) if out else np.zeros(0)


def fit_dense(outcomes: Sequence[Outcome], start: DenseParams) -> tuple[DenseParams, dict]:
    """Stage 1 of the module docstring; returns the parameters and the fit's figures."""
    from scipy.optimize import least_squares

    data = [_dense_data(o, start) for o in outcomes if o.registered.size >= 2]
    if not data:
        raise ValueError("no outcome with two registered images to fit the dense step to")
    best: tuple[float, DenseParams, Any] | None = None
    # with no patch at the foot of a wall (foot_band_m = 0) its ceiling changes nothing: left
    # free, the flat direction only slowed the solver (the leave-one-out fits of the
    # repository's file took more than 15 min of CPU with it, 3.3 min without)
    n = len(_DENSE_FREE) if any(dd.foot.any() for dd in data) else len(_DENSE_FREE) - 1
    lo, hi = _DENSE_LO[:n], _DENSE_HI[:n]
    for support in (1, 2, 3):
        x0 = np.clip(_dense_vector(start)[:n], lo + 1e-9, hi - 1e-9)
        res = least_squares(_dense_residuals, x0, bounds=(lo, hi),
                            args=(data, start, support), max_nfev=400)
        cost = float(np.sum(res.fun ** 2))
        if best is None or cost < best[0]:
            best = (cost, _dense_of(res.x, start, support), res)
    assert best is not None
    return best[1], {"dense_weighted_rms": math.sqrt(best[0] / len(data)),
                     "dense_outcomes": len(data)}


# ----- stage 2: match ----------------------------------------------------------------------

#: The columns of :func:`_match_examples`: a constant, then the rule's terms.
_MATCH_COLUMNS = 9


def _match_examples(o: Outcome) -> tuple[np.ndarray, np.ndarray]:
    """(features (Q, 9), ln(1 + inliers) (Q,)) of every pair ``o`` matched that shares
    footprint on the prior: a constant, then the rule's terms (:data:`_MATCH_COLUMNS`)."""
    if o.pairs is None or len(o.pairs) == 0:
        return np.zeros((0, _MATCH_COLUMNS)), np.zeros(0)
    t = view_table(o.instance)
    ents = entries_of_images(t, np.unique(o.images))
    ea, eb = entry_pairs(t, ents)
    if ea.size == 0:
        return np.zeros((0, _MATCH_COLUMNS)), np.zeros(0)
    a, b, f = pair_features(t, ea, eb)
    pairs = np.asarray(o.pairs, dtype=np.int64)
    lo, hi = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    key = a * t.n_images + b  # a < b, ascending
    at = np.searchsorted(key, lo * t.n_images + hi)
    known = (at < key.size) & (key[np.minimum(at, key.size - 1)] == lo * t.n_images + hi)
    q = at[known]
    x = np.column_stack([np.ones(q.size), np.log(np.maximum(f["overlap"][q], 1e-6)),
                         f["view_angle_deg"][q] ** 2, f["ln_range_ratio"][q] ** 2,
                         f["sun_az_deg"][q] ** 2, f["sun_el_deg"][q] ** 2,
                         f["ln_tilt"][q] ** 2, f["ln_incidence"][q], f["grazing"][q]])
    return x, np.log1p(np.maximum(pairs[known, 2], 0).astype(float))


def match_residuals(outcome: Outcome, match: MatchParams) -> np.ndarray:
    """``ln(1 + inliers)`` of the pairs ``outcome`` verified minus what ``match`` expects,
    (Q,) (empty without verified pairs)."""
    x, y = _match_examples(outcome)
    return y - x @ _coefficients(match)


def _coefficients(m: MatchParams) -> np.ndarray:
    """The rule as the weights of :func:`_match_examples`' columns (what stage 2 fits)."""
    return np.array([m.intercept, m.overlap_weight, -m.view_angle_scale_deg ** -2.0,
                     -m.range_ratio_scale ** -2.0, -m.sun_azimuth_scale_deg ** -2.0,
                     -m.sun_elevation_scale_deg ** -2.0, -m.tilt_scale ** -2.0,
                     m.incidence_weight, -m.grazing_weight])


#: The view-angle scales an adaptation may choose, degrees (:func:`adapt_intercept`).
VIEW_ANGLE_SCALE_DEG = (5.0, 180.0)

#: How :func:`fit_match` weighs the pairs: ``log`` least squares on ``ln(1 + inliers)``;
#: ``counts`` the Poisson deviance of ``1 + inliers`` against ``1 + mu``, which fits the
#: expected inliers themselves (what models join by), failed pairs pulling them down where
#: pairs fail.
MATCH_LOSSES = ("log", "counts")


def fit_match(outcomes: Sequence[Outcome], start: MatchParams, loss: str = "log"
              ) -> tuple[MatchParams, dict]:
    """Stage 2 of the module docstring (with ``loss`` of :data:`MATCH_LOSSES`)."""
    if loss not in MATCH_LOSSES:
        raise ValueError(f"match loss must be one of {', '.join(MATCH_LOSSES)}, got {loss!r}")
    from scipy.optimize import lsq_linear

    xs, ys = zip(*(_match_examples(o) for o in outcomes), strict=True)
    x, y = np.vstack(xs), np.concatenate(ys)
    figures = {"match_pairs": int(x.shape[0]),
               "match_pairs_outcomes": int(sum(len(v) > 0 for v in ys))}
    if x.shape[0] < 10 or np.ptp(y) == 0:
        # no verified pairs (or all alike): nothing to fit the rule to; keep the start
        return start, {**figures, "match_fitted": 0}
    scale = np.maximum(np.abs(x).max(axis=0), 1e-9)
    # signs the rule needs: more overlap helps, every difference hurts
    lo = np.array([-np.inf, 0.0, -np.inf, -np.inf, -np.inf, -np.inf, -np.inf, 0.0, -np.inf])
    hi = np.array([np.inf, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0, np.inf, 0.0])
    res = lsq_linear(x / scale, y, bounds=(lo * scale, hi * scale))
    coef = res.x / scale
    if loss == "counts":
        coef = _fit_counts(x / scale, np.expm1(y), res.x, lo * scale, hi * scale) / scale

    def scale_of(k: int, cap: float) -> float:
        return float(min(1.0 / math.sqrt(max(-coef[k], 1e-12)), cap))

    got = replace(start, intercept=float(coef[0]), overlap_weight=float(coef[1]),
                  view_angle_scale_deg=scale_of(2, 180.0), range_ratio_scale=scale_of(3, 10.0),
                  sun_azimuth_scale_deg=scale_of(4, 720.0),
                  sun_elevation_scale_deg=scale_of(5, 360.0), tilt_scale=scale_of(6, 100.0),
                  incidence_weight=float(coef[7]),
                  grazing_weight=float(max(-coef[8], 0.0)))
    resid = y - x @ coef
    return got, {**figures, "match_fitted": 1,
                 "match_rms_ln_inliers": float(np.sqrt(np.mean(resid ** 2)))}


def _fit_counts(x: np.ndarray, inliers: np.ndarray, start: np.ndarray, lo: np.ndarray,
                hi: np.ndarray, offset: np.ndarray | float = 0.0) -> np.ndarray:
    """Weights ``c`` minimising the Poisson deviance of ``1 + inliers`` against
    ``exp(x @ c + offset)`` within the bounds (convex; from ``start``)."""
    from scipy.optimize import minimize

    n = 1.0 + inliers

    def f(c: np.ndarray) -> tuple[float, np.ndarray]:
        z = x @ c + offset
        e = np.exp(np.minimum(z, 50.0))
        return float(np.sum(e - n * z)) / n.size, x.T @ (e - n) / n.size

    res = minimize(f, np.clip(start, lo, hi), jac=True, method="L-BFGS-B",
                   bounds=list(zip(lo, hi, strict=True)), options={"maxiter": 2000})
    return np.asarray(res.x)


# ----- stage 3 and the judge ---------------------------------------------------------------

def _registration_agreement(o: Outcome, params: ReconParams) -> tuple[float, float, Any]:
    pred = predict(o.instance, o.images, params)
    reg_true = np.isin(pred.images, o.registered)
    agree = float(np.mean(pred.registered == reg_true)) if pred.images.size else 1.0
    return agree, pred.coverage_pct, pred


JOIN_INLIERS = (50.0, 100.0, 150.0, 250.0, 400.0, 650.0, 1000.0)
INTERCEPT_SHIFTS = (-0.5, 0.0, 0.5)


def fit_edges(outcomes: Sequence[Outcome], params: ReconParams) -> tuple[ReconParams, dict]:
    """Stage 3 of the module docstring: the join limit and an intercept shift."""
    best: tuple[float, ReconParams, float, float] | None = None
    for shift in INTERCEPT_SHIFTS:
        for join in JOIN_INLIERS:
            m = replace(params.match, intercept=params.match.intercept + shift,
                        join_inliers=join)
            p = replace(params, match=m)
            agree, err = [], []
            for o in outcomes:
                a, cov, _ = _registration_agreement(o, p)
                agree.append(a)
                err.append(abs(cov - o.coverage_achievable_pct))
            # the join limit decides registration: judged by it, the coverage error only
            # breaking near-ties (the dense stage has fitted the coverage given registration)
            loss = (1.0 - float(np.mean(agree))) * 100.0 + 0.1 * float(np.mean(err))
            if best is None or loss < best[0]:
                best = (loss, p, float(np.mean(agree)), float(np.mean(err)))
    assert best is not None
    return best[1], {"fit_registration_agreement": best[2], "fit_mean_abs_error_pct": best[3]}


def fit(outcomes: Sequence[Outcome], start: ReconParams, *, fit_joins: bool = False,
        match_loss: str = "log") -> tuple[ReconParams, dict]:
    """The stages of the module docstring on ``outcomes`` (the third with ``fit_joins``);
    returns the parameters and the fit's figures."""
    dense, f1 = fit_dense(outcomes, start.dense)
    match, f2 = fit_match(outcomes, start.match, loss=match_loss)
    params = replace(start, dense=dense, match=match)
    if fit_joins:
        params, f3 = fit_edges(outcomes, params)
    else:
        agree = [_registration_agreement(o, params)[0] for o in outcomes]
        f3 = {"fit_registration_agreement": float(np.mean(agree)) if agree else float("nan"),
              "joins_fitted": 0}
    return params, {**f1, **f2, **f3, "outcomes": len(outcomes),
                    "pits": sorted({o.pit for o in outcomes})}


def adapt_intercept(outcomes: Sequence[Outcome], start: ReconParams,
                    min_pairs: int = 20, *, view_angle: bool = False
                    ) -> tuple[ReconParams, dict]:
    """The start's match rule moved to one pit's own matches: its intercept shifted so that
    the pairs ``outcomes`` verified hold as many inliers in all as the rule expects of them,
    ``ln(sum(1 + inliers) / sum(1 + mu))``, every other weight kept; for a mission's first
    images to tune the rule to its pit before the rest is planned.

    Why the sums: models join by summed expected inliers (:func:`planner.recon.graph.
    join_groups`), so the shift that keeps those sums right is the one the joins need. The
    mean residual of ``ln(1 + inliers)`` (the least-squares intercept) is pulled down by the
    pairs that failed outright: on generated pit 100, where 63 % of a first plan's pairs
    verified nothing, it shifted by -1.22 against the sums' -0.60, and routing under it
    planned 3 images, predicting that no two would join, where the first plan's 52 had built
    a model of 36. Why only the intercept: across the fitted pits the residual is mostly a
    per-pit offset (from -1.4 on tiny to +1.2 on mars_skylight), and a first plan's hundred
    pairs are too few to refit the scales. ``ValueError`` with fewer than ``min_pairs``
    pairs.

    With ``view_angle`` the view-angle scale moves too, both by the Poisson deviance of the
    pit's pairs (the other weights kept): how fast matching fails as the view angle grows is
    the scene's (at 30-45 degrees no pair failed on mars_skylight and half did on
    lacus_mortis). The intercept is then the fit's, not the sums' shift."""
    examples = [_match_examples(o) for o in outcomes]
    y = np.concatenate([e[1] for e in examples]) if examples else np.zeros(0)
    if y.size < min_pairs:
        raise ValueError(f"{y.size} verified pairs in {len(outcomes)} loops; adapting the match "
                         f"rule needs at least {min_pairs} (loops of skylight model or a model "
                         "campaign keep them in model/colmap/database.db)")
    z = np.concatenate([e[0] for e in examples]) @ _coefficients(start.match)
    # log-sum-exp on both sides: ln(sum e^y) - ln(sum e^z), safe for large exponents
    sums_shift = float(np.logaddexp.reduce(y) - np.logaddexp.reduce(z))
    shift = sums_shift
    match = replace(start.match, intercept=start.match.intercept + shift)
    if view_angle:
        x = np.vstack([e[0] for e in examples])
        c = _coefficients(start.match)
        free = [0, 2]  # the intercept and the view angle's weight, -1 / scale^2
        kept = [k for k in range(_MATCH_COLUMNS) if k not in free]
        offset = x[:, kept] @ c[kept]
        lo = np.array([-np.inf, -1.0 / VIEW_ANGLE_SCALE_DEG[0] ** 2])
        hi = np.array([np.inf, -1.0 / VIEW_ANGLE_SCALE_DEG[1] ** 2])
        got = _fit_counts(x[:, free], np.expm1(y), np.array([c[0] + shift, c[2]]), lo, hi,
                          offset=offset)
        match = replace(start.match, intercept=float(got[0]),
                        view_angle_scale_deg=float((-got[1]) ** -0.5))
        shift = match.intercept - start.match.intercept
    params = replace(start, match=match)
    return params, {"adapted_pairs": int(y.size),
                    "adapted_outcomes": int(sum(e[1].size > 0 for e in examples)),
                    "intercept_shift": shift, "start_intercept": start.match.intercept,
                    "view_angle_scale_deg": params.match.view_angle_scale_deg,
                    "start_view_angle_scale_deg": start.match.view_angle_scale_deg,
                    "sums_ratio": math.exp(sums_shift),
                    "mean_log_residual": float(np.mean(y - z)),
                    "failed_share": float(np.mean(y < np.log(2.0))),
                    "pits": sorted({o.pit for o in outcomes})}


def cross_validate(outcomes: Sequence[Outcome], start: ReconParams, *,
                   fit_joins: bool = False, match_loss: str = "log") -> dict:
    """Leave one pit out: each pit of ``outcomes`` judged by a fit on the others (to choose
    between variants of the predictor without looking at the pits held out of the fit)."""
    rows: list[dict] = []
    for pit in sorted({o.pit for o in outcomes}):
        rest = [o for o in outcomes if o.pit != pit]
        if not rest:
            continue
        params, _ = fit(rest, start, fit_joins=fit_joins, match_loss=match_loss)
        rows += evaluate([o for o in outcomes if o.pit == pit], params)["rows"]
    errors = [abs(r["error_pct"]) for r in rows]
    return {"rows": rows, "mean_abs_error_pct": float(np.mean(errors)) if rows else float("nan"),
            "within_10_points": int(sum(e <= 10.0 for e in errors)),
            "registration_agreement": float(np.mean([r["registration_agreement"]
                                                     for r in rows])) if rows else float("nan")}


def rank_correlation(a: Sequence[float], b: Sequence[float]) -> float:
    """Spearman's rank correlation over the pairs whose two values are finite (a plan a
    figure does not score, as OPTWIND the full view set, is left out of it); mean ranks for
    ties; NaN under 3 such pairs or constant."""
    x, y = np.asarray(a, float), np.asarray(b, float)
    both = np.isfinite(x) & np.isfinite(y)
    x, y = x[both], y[both]
    if x.size < 3:
        return float("nan")

    def ranks(v: np.ndarray) -> np.ndarray:
        r = np.empty(v.size)
        r[np.argsort(v, kind="stable")] = np.arange(v.size, dtype=float)
        for u in np.unique(v):
            r[v == u] = r[v == u].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def per_pit(rows: Sequence[dict]) -> dict[str, dict[str, Any]]:
    """Per pit of :func:`evaluate`'s rows: its plans, the rank correlation of the predicted
    (and of OPTWIND's) value with the reconstruction, the largest error and the plans within
    10 points."""
    pits: dict[str, Any] = {}
    for pit in sorted({r["pit"] for r in rows}):
        mine = [r for r in rows if r["pit"] == pit]
        pits[pit] = {"plans": len(mine),
                     "spearman": rank_correlation([r["predicted_pct"] for r in mine],
                                                  [r["reconstructed_pct"] for r in mine]),
                     "spearman_optwind": rank_correlation([r["optwind_pct"] for r in mine],
                                                          [r["reconstructed_pct"] for r in mine]),
                     "max_abs_error_pct": max(abs(r["error_pct"]) for r in mine),
                     "within_10_points": int(sum(abs(r["error_pct"]) <= 10.0 for r in mine))}
    return pits


def evaluate(outcomes: Sequence[Outcome], params: ReconParams) -> dict:
    """The whole predictor against each outcome (see the module docstring)."""
    rows = []
    for o in outcomes:
        agree, cov, pred = _registration_agreement(o, params)
        rows.append({"pit": o.pit, "plan": o.label, "images": int(o.images.size),
                     "registered": int(o.registered.size),
                     "predicted_registered": pred.n_registered,
                     "registration_agreement": agree, "predicted_pct": cov,
                     "reconstructed_pct": o.coverage_achievable_pct,
                     "error_pct": cov - o.coverage_achievable_pct,
                     "optwind_pct": o.optwind_pct})
    return {"rows": rows, "pits": per_pit(rows),
            "spearman_all": rank_correlation([r["predicted_pct"] for r in rows],
                                             [r["reconstructed_pct"] for r in rows]),
            "mean_abs_error_pct": float(np.mean([abs(r["error_pct"]) for r in rows]))
            if rows else float("nan"),
            "within_10_points": int(sum(abs(r["error_pct"]) <= 10.0 for r in rows))}
