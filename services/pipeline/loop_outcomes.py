"""Model-loop outcomes read back for the predictor's calibration: campaign runs and Table 1s.

Two sources, both written by this repository's own loop:

- a campaign folder of the ``model`` kind (``skylight campaign``): each finished run's
  ``spec.json`` (the pit's scenario data) and ``loop.json``
  (:func:`services.campaign.execute.loop_record`: per image its instance image and model,
  per patch its reconstructed coverage, per pair matched its inliers);
- a ``skylight model --out DIR`` folder: ``table1.json`` and, per plan, ``images/cameras.json``,
  ``model/reconstruction.json``, ``eval.json`` and, where kept, ``model/colmap/database.db``
  (the two-view inliers of every pair matched, for the match rule's fit).

Each becomes a :class:`planner.recon.calibrate.Outcome` over an instance prepared by this
version of the pipeline; a run whose images do not belong to it (another site for the same
image id) is skipped with a reason, never silently used.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from services.pipeline.errors import UserError


def _coverage(values: list[Any], n: int) -> np.ndarray:
    out = np.full(n, np.nan)
    for k, v in enumerate(values[:n]):
        if v is not None:
            out[k] = float(v)
    return out


def _check_images(inst: Any, images: list[int], sites: list[str], where: str) -> str:
    node_of = np.searchsorted(inst.node_image_ptr, np.asarray(images), side="right") - 1
    for img, node, site in zip(images, node_of.tolist(), sites, strict=True):
        if not 0 <= img < inst.n_images:
            return f"{where}: image {img} is not an image of the instance"
        if inst.site_names[int(inst.node_site[node])] != site:
            return (f"{where}: image {img} is at site {site!r} in the run but at "
                    f"{inst.site_names[int(inst.node_site[node])]!r} in this instance")
    return ""


# COLMAP's pair ids: image_id1 * 2147483647 + image_id2, image_id1 < image_id2
_PAIR_ID_BASE = 2147483647


def verified_pairs(db: Path, image_of_name: dict[str, int], *,
                   on_skip: Callable[[str], None]) -> np.ndarray | None:
    """(Q, 3) int64 of a COLMAP database: per pair it matched, the two instance images
    (``image_of_name``: the file name each image has there) and the two-view inliers (0 where
    the pair did not match); None when the database is missing or unreadable (said through
    ``on_skip``)."""
    if not db.exists():
        return None
    try:
        con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
        try:
            names = dict(con.execute("SELECT image_id, name FROM images").fetchall())
            rows = con.execute("SELECT pair_id, rows FROM two_view_geometries").fetchall()
        finally:
            con.close()
    except sqlite3.Error as exc:
        on_skip(f"{db}: cannot read its matches ({exc}); the match rule gets none of them")
        return None
    out = []
    for pair_id, inliers in rows:
        i2 = int(pair_id) % _PAIR_ID_BASE
        i1 = (int(pair_id) - i2) // _PAIR_ID_BASE
        a = image_of_name.get(Path(str(names.get(i1, ""))).name)
        b = image_of_name.get(Path(str(names.get(i2, ""))).name)
        if a is None or b is None:
            on_skip(f"{db}: pair {pair_id} names an image the plan does not hold; "
                    "the match rule gets none of its matches")
            return None
        out.append((a, b, int(inliers or 0)))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


def campaign_outcomes(out_dir: Path, *, on_skip: Callable[[str], None]) -> list[Any]:
    """The outcomes of a ``model`` campaign folder's finished runs."""
    from planner.recon.calibrate import Outcome
    from schemas.scenario import ScenarioError, parse_scenario
    from services.pipeline.prepare import prepare

    runs = Path(out_dir) / "runs"
    if not runs.is_dir():
        raise UserError(f"{out_dir}: not a campaign folder (no runs/)")
    got = []
    cache = Path(out_dir) / "cache"
    for run in sorted(p for p in runs.iterdir() if p.is_dir()):
        loop_file, spec_file = run / "loop.json", run / "spec.json"
        if not loop_file.exists() or not spec_file.exists():
            continue
        try:
            spec = json.loads(spec_file.read_text())
            loop = json.loads(loop_file.read_text())
        except ValueError as exc:
            on_skip(f"{run}: unreadable ({exc})")
            continue
        base = Path(spec["scenario_path"])
        try:
            scenario = parse_scenario(spec["scenario"], base)
        except ScenarioError as exc:
            on_skip(f"{run}: its scenario does not parse ({exc})")
            continue
        prep = prepare(base, cache_dir=cache, scenario=scenario)
        imgs = [int(r["image"]) for r in loop["images"]]
        why = _check_images(prep.instance, imgs, [r["site"] for r in loop["images"]], str(run))
        if why:
            on_skip(why)
            continue
        fig = loop.get("figures") or {}
        pin = loop.get("pair_inliers")
        got.append(Outcome(pit=prep.scenario.name, label=str(loop.get("plan", run.name)),
                           instance=prep.instance, images=np.asarray(imgs, dtype=np.int64),
                           model=np.asarray([int(r["model"]) for r in loop["images"]],
                                            dtype=np.int64),
                           coverage=_coverage(loop["patches"]["coverage"],
                                              prep.instance.n_patches),
                           coverage_achievable_pct=float(fig.get("coverage_achievable_pct")
                                                         or 0.0),
                           optwind_pct=_optwind_pct(loop.get("model_value_pct")),
                           pairs=(None if not pin else
                                  np.asarray(pin, dtype=np.int64).reshape(-1, 3))))
    return got


def table_outcomes(out_dir: Path, *, on_skip: Callable[[str], None]) -> list[Any]:
    """The outcomes of a ``skylight model --out DIR`` folder (one per plan row)."""
    from planner.recon.calibrate import Outcome
    from services.pipeline.prepare import prepare

    table = json.loads((Path(out_dir) / "table1.json").read_text())
    got = []
    preps: dict[str, Any] = {}
    for row in table.get("rows", []):
        label = row["plan"]
        d = Path(out_dir) / label
        cams_file, rec_file = d / "images" / "cameras.json", d / "model" / "reconstruction.json"
        if not cams_file.exists() or not rec_file.exists():
            on_skip(f"{d}: no images or reconstruction")
            continue
        cams = json.loads(cams_file.read_text())
        rec = json.loads(rec_file.read_text())
        scen = cams["scenario_file"]
        if scen not in preps:
            preps[scen] = prepare(Path(scen))
        prep = preps[scen]
        status = {s["name"]: s for s in rec.get("image_status", [])}
        imgs = [int(c["image"]) for c in cams["images"]]
        inst = prep.instance
        if label == "fullview":
            # the full view set's images are an instance of their own, rebuilt as the
            # loop built the set (services.pipeline.model_table.full_view_plan)
            own = _full_view_instance(prep, str(d), on_skip)
            if own is None:
                continue
            inst = own
        why = _check_images(inst, imgs, [c["site"] for c in cams["images"]], str(d))
        if why:
            on_skip(why)
            continue
        model = [int(status.get(c["name"], {}).get("model", -1)) for c in cams["images"]]
        ev_file = d / "eval.json"
        cov = (_coverage(json.loads(ev_file.read_text()).get("patch_coverage", []),
                         prep.instance.n_patches) if ev_file.exists()
               else np.zeros(prep.instance.n_patches))
        pairs = verified_pairs(d / "model" / "colmap" / "database.db",
                               {Path(c["name"]).name: int(c["image"]) for c in cams["images"]},
                               on_skip=on_skip)
        got.append(Outcome(pit=prep.scenario.name, label=label, instance=inst,
                           images=np.asarray(imgs, dtype=np.int64),
                           model=np.asarray(model, dtype=np.int64), coverage=cov,
                           coverage_achievable_pct=float(row.get("coverage_achievable_pct")
                                                         or 0.0),
                           optwind_pct=_optwind_pct(row.get("model_value_pct")),
                           pairs=pairs))
    return got


def _optwind_pct(value: Any) -> float:
    """A row's OPTWIND value; NaN where it has none (the full view set's ``null``)."""
    return float("nan") if value is None else float(value)


def _full_view_instance(prep: Any, where: str, on_skip: Callable[[str], None]) -> Any:
    """The full view set's own instance for ``prep`` (None, said through ``on_skip``, when
    the scenario has no [full_view_set] or no view geometry)."""
    from services.pipeline.model_table import full_view_plan

    try:
        own = full_view_plan(prep).instance
    except UserError as exc:
        on_skip(f"{where}: {exc}")
        return None
    if own is None:
        on_skip(f"{where}: the instance has no view geometry to rebuild the full view set's "
                "footprints")
    return own


def read_outcomes(folders: list[Path], *, on_skip: Callable[[str], None]) -> list[Any]:
    """Every outcome of the given campaign or Table 1 folders."""
    got = []
    for f in folders:
        f = Path(f)
        if (f / "table1.json").exists():
            got += table_outcomes(f, on_skip=on_skip)
        elif (f / "runs").is_dir():
            got += campaign_outcomes(f, on_skip=on_skip)
        else:
            raise UserError(f"{f}: neither a campaign folder (runs/) nor a skylight model "
                            "folder (table1.json)")
    return got
