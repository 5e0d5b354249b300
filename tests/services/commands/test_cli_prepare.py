"""`skylight prepare` as a user runs it: summaries, JSON, and bad input without tracebacks."""

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from services.commands.cli import main

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def tiny_data() -> dict:
    return tomllib.loads((SCENARIOS / "tiny.toml").read_text())


def run_cli(capsys, *argv):
    code = main(["prepare", *map(str, argv)])
    out, err = capsys.readouterr()
    return code, out, err


def bad(tmp_path, capsys, data, *fragments):
    """Prepare a broken scenario: exit 2, one message naming the file and the field, no traceback."""
    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps(data))
    code, out, err = run_cli(capsys, path, "--cache-dir", tmp_path / "cache")
    assert code == 2, (out, err)
    assert "Traceback" not in err
    assert str(path) in err, err
    for f in fragments:
        assert f in err, err
    return err


def test_summary_table_and_out_file(tmp_path, capsys):
    """The table names every count and stage time; --out writes a loadable instance."""
    from planner.problem import load_instance

    out_file = tmp_path / "tiny.npz"
    code, out, _ = run_cli(capsys, SCENARIOS / "tiny.toml", "--cache-dir", tmp_path, "--out", out_file)
    assert code == 0
    for word in ("patches", "sites", "divisions", "nodes", "visible site-patch pairs",
                 "qualifying node-patch pairs", "achievable maximum", "visibility"):
        assert word in out
    inst = load_instance(out_file)
    assert inst.n_nodes > 0 and inst.name == "tiny"


def test_json_summary_matches_instance(tmp_path, capsys):
    """--json prints one object whose counts equal the instance's."""
    code, out, _ = run_cli(capsys, SCENARIOS / "tiny.toml", "--cache-dir", tmp_path, "--json",
                           "--out", tmp_path / "i.npz")
    assert code == 0
    s = json.loads(out)
    from planner.problem import load_instance

    inst = load_instance(tmp_path / "i.npz")
    assert s["nodes"] == inst.n_nodes and s["qualifying_node_patch_pairs"] == inst.n_views
    assert s["achievable"]["max_value"] == pytest.approx(inst.max_value)
    assert set(s["stage_s"]) == {"terrain", "patches", "sun", "lighting", "lighting_samples",
                                 "sites", "visibility", "instance"}


def test_unknown_key(tmp_path, capsys):
    d = tiny_data()
    d["camera"]["zoom"] = 2
    bad(tmp_path, capsys, d, "camera.zoom", "unknown key")


def test_negative_speed(tmp_path, capsys):
    d = tiny_data()
    d["rover"]["speed_m_per_s"] = -1.0
    bad(tmp_path, capsys, d, "rover.speed_m_per_s", "greater than 0")


@pytest.mark.parametrize("fov", [0.0, 190.0])
def test_fov_out_of_range(tmp_path, capsys, fov):
    d = tiny_data()
    d["camera"]["fov_v_deg"] = fov
    bad(tmp_path, capsys, d, "camera.fov_v_deg")


def test_outline_not_simple(tmp_path, capsys):
    """A bow-tie outline is refused as not a simple polygon."""
    d = tiny_data()
    d["prior"] = {"kind": "outline", "depth_m": 10.0,
                  "outline_xy_m": [[-20, -20], [20, 20], [20, -20], [-20, 20]]}
    bad(tmp_path, capsys, d, "prior.outline_xy_m", "simple polygon")


def test_mesh_not_watertight(tmp_path, capsys):
    """A mesh prior with a hole in the pit wall names the mesh file and the open edges."""
    from planner.terrain import CylinderPrior, build_pit_model

    mesh = build_pit_model(CylinderPrior(25.0, 10.0)).mesh.copy()
    c = mesh.triangles_center
    wall = np.abs(np.hypot(c[:, 0], c[:, 1]) - 25.0) < 0.5
    mesh.update_faces(~(wall & (c[:, 2] < -3) & (c[:, 2] > -7) & (c[:, 0] > 20)))
    assert not mesh.is_watertight
    mesh.export(tmp_path / "holed.ply")
    d = tiny_data()
    d["prior"] = {"kind": "mesh", "file": "holed.ply"}
    bad(tmp_path, capsys, d, "prior", "holed.ply", "open")
    # the same mesh without the hole is accepted
    build_pit_model(CylinderPrior(25.0, 10.0)).mesh.export(tmp_path / "whole.ply")
    d["prior"]["file"] = "whole.ply"
    (tmp_path / "whole.toml").write_text(tomli_w.dumps(d))
    code, _, err = run_cli(capsys, tmp_path / "whole.toml", "--cache-dir", tmp_path / "c2")
    assert code == 0, err


def test_missing_meta_kernel(tmp_path, capsys):
    d = tiny_data()
    d["sun"] = {"model": "spice", "meta_kernel": "nowhere.tm"}
    bad(tmp_path, capsys, d, "sun.meta_kernel", "nowhere.tm")


def test_span_outside_ephemeris(tmp_path, capsys):
    """A mission after de421 ends is refused before SPICE is asked."""
    d = tiny_data()
    d["sun"] = {"model": "spice"}
    d["mission"]["start_utc"] = "2060-01-01T00:00:00Z"
    d["mission"]["end_utc"] = "2060-01-10T00:00:00Z"
    bad(tmp_path, capsys, d, "mission", "coverage", "2060-01-01")


def test_start_site_missing(tmp_path, capsys):
    """A start site that is not among the sites names the field and lists valid names."""
    d = tiny_data()
    d["rover"]["start_site"] = "Q9"
    bad(tmp_path, capsys, d, "rover.start_site", "'Q9'", "R1_01")


def test_patch_above_footprint(tmp_path, capsys):
    d = tiny_data()
    d["camera"]["min_range_m"] = 2.0
    bad(tmp_path, capsys, d, "patches.size_m", "footprint")


def test_missing_scenario_file(tmp_path, capsys):
    code, _, err = run_cli(capsys, tmp_path / "none.toml")
    assert code == 2 and "no such scenario file" in err and "Traceback" not in err


@pytest.mark.parametrize("name", sorted(p.name for p in SCENARIOS.glob("*.toml")))
def test_fast_builtins_prepare(tmp_path, capsys, name):
    """Every built-in scenario prepares (each in about a second) to an instance with value."""
    code, out, _ = run_cli(capsys, SCENARIOS / name, "--cache-dir", tmp_path, "--json")
    assert code == 0
    s = json.loads(out)
    assert s["nodes"] > 0 and s["achievable"]["max_value"] > 0
