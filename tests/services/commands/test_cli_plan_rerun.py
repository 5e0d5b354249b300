"""`skylight plan --rerun FILE.rrd` records the scene and the plan, and the file reads back."""

import json
from pathlib import Path

from ground import paths
from ground.readback import by_entity, read_rows
from services.commands.cli import main

TINY = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"


def test_plan_rerun_records_scene_route_and_every_planned_image(tmp_path, capsys):
    """Pit, sites and route are in the file; the planned camera moves once per planned image;
    the model value after the last visit is the plan's model value."""
    rrd = tmp_path / "sub" / "plan.rrd"
    code = main(["plan", str(TINY), "--solver", "timewindow", "--time-limit", "2",
                 "--rerun", str(rrd), "--out", str(tmp_path / "plan.json"),
                 "--cache-dir", str(tmp_path / "cache")])
    assert code == 0 and rrd.stat().st_size > 0
    capsys.readouterr()
    plan = json.loads((tmp_path / "plan.json").read_text())
    n_images = sum(len(v["images"]) for v in plan["visits"])
    ents = by_entity(read_rows(rrd))
    for e in (paths.PIT, paths.SITES, paths.plan("r1")):
        assert e in ents, e
    cam = [rows for e, rows in ents.items() if e == f"{paths.ROVERS}/r1/planned_camera"]
    assert cam, "no planned camera entity"
    moves = [r for r in cam[0] if "Transform3D:translation" in r.components]
    assert len(moves) == n_images > 0
    # the scalar rows only: the series' style (colour, name) lives on the same entity
    value = [r for r in ents[paths.value("r1", "achieved")] if "Scalars:scalars" in r.components]
    last = value[-1].components["Scalars:scalars"]
    last = last[0] if isinstance(last, list) else last
    assert abs(float(last) - plan["score"]["model_value_pct"]) < 1e-6
    # the default objective on a pit is the predicted model, and the legend says so
    assert plan["score"]["objective"] == "model"
    style = [r for r in ents[paths.value("r1", "achieved")] if "SeriesLines:names" in r.components]
    names = style[-1].components["SeriesLines:names"]
    assert "r1 predicted model, achieved" in (names if isinstance(names, list) else [names])
