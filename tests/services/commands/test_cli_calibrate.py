"""`skylight calibrate --adapt` as a user runs it: a pit's own verified pairs tune the match
rule, written as a parameter file `skylight plan --recon-params` reads; bad input told."""

from __future__ import annotations

import json
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from planner.recon.pairs import (
    entries_of_images,
    entry_pairs,
    expected_inliers,
    match_log_inliers,
    pair_features,
)
from planner.recon.params import ReconParams
from planner.recon.predict import images_of_nodes
from planner.recon.table import view_table
from services.commands.cli import main
from services.pipeline.objectives import recon_params

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def _campaign(folder: Path, prep, scenario: Path, match, nodes) -> Path:
    """A model campaign folder of one finished loop on ``scenario`` whose COLMAP verified, for
    each pair of its images, the inliers ``match`` expects (pairs of 20 or more)."""
    inst = prep.instance
    imgs = images_of_nodes(inst, nodes)
    t = view_table(inst)
    a, b, f = pair_features(t, *entry_pairs(t, entries_of_images(t, imgs)))
    z = match_log_inliers(f, match)
    keep = z > 3.0
    node_of = np.searchsorted(inst.node_image_ptr, imgs, side="right") - 1
    run = folder / "runs" / "0000"
    run.mkdir(parents=True)
    (run / "spec.json").write_text(json.dumps({
        "scenario_path": str(scenario),
        "scenario": tomllib.loads(scenario.read_text())}))
    (run / "loop.json").write_text(json.dumps({
        "plan": "first-images",
        "images": [{"image": int(i), "site": inst.site_names[int(inst.node_site[n])],
                    "model": 0} for i, n in zip(imgs, node_of, strict=True)],
        "patches": {"coverage": [0.0] * inst.n_patches},
        "pair_inliers": [[int(x), int(y), int(round(m))] for x, y, m in
                         zip(a[keep], b[keep], expected_inliers(z[keep]), strict=True)]}))
    return folder


def test_adapt_moves_the_rule_to_the_pits_pairs(tmp_path, capsys):
    """The pit's pairs run 0.6 above the repository's rule: the file written has the
    intercept 0.6 higher and every other parameter as it was, and names the pit."""
    from services.pipeline.prepare import prepare

    scenario = SCENARIOS / "tiny.toml"
    prep = prepare(scenario, cache_dir=tmp_path / "cache")
    base = recon_params(None)
    pit_rule = replace(base.match, intercept=base.match.intercept + 0.6)
    nodes = list(range(0, prep.instance.n_nodes, 2))
    folder = _campaign(tmp_path / "first", prep, scenario, pit_rule, nodes)
    out = tmp_path / "tiny_adapted.toml"
    assert main(["calibrate", str(folder), "--adapt", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "tiny" in said and "(+0.6" in said
    got = ReconParams.from_file(out)
    assert got.match.intercept == pytest.approx(pit_rule.intercept, abs=0.05)
    assert replace(got.match, intercept=0.0) == replace(base.match, intercept=0.0)
    assert got.dense == base.dense and got.objective == base.objective
    fit = tomllib.loads(out.read_text())["fit"]
    assert fit["adapted_to_pit"] == "tiny" and fit["adapted_pairs"] > 20


def test_adapt_refuses_loops_of_two_pits_and_loops_without_pairs(tmp_path, capsys):
    from services.pipeline.prepare import prepare

    tiny = SCENARIOS / "tiny.toml"
    prep = prepare(tiny, cache_dir=tmp_path / "cache")
    base = recon_params(None).match
    a = _campaign(tmp_path / "a", prep, tiny, base, list(range(0, prep.instance.n_nodes, 2)))
    other = tmp_path / "other.toml"
    data = tomllib.loads(tiny.read_text())
    data["name"] = "tiny_elsewhere"
    import tomli_w

    other.write_text(tomli_w.dumps(data))
    b = _campaign(tmp_path / "b", prepare(other, cache_dir=tmp_path / "cache2"), other, base,
                  list(range(1, prep.instance.n_nodes, 2)))
    assert main(["calibrate", str(a), str(b), "--adapt", "--out",
                 str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert "one pit" in err and "tiny, tiny_elsewhere" in err and "Traceback" not in err
    loop = a / "runs" / "0000" / "loop.json"
    rec = json.loads(loop.read_text())
    rec["pair_inliers"] = []
    loop.write_text(json.dumps(rec))
    assert main(["calibrate", str(a), "--adapt", "--out", str(tmp_path / "x.toml")]) == 2
    err = capsys.readouterr().err
    assert "0 verified pairs" in err and "Traceback" not in err
    assert not (tmp_path / "x.toml").exists()
