"""Tests of ground.report: the report PNGs exist, have a sensible size and real content."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from ground.geometry import FaultWindow
from ground.report import ReportData, report_from_messages, write_report
from ground.scene import COVERAGE_COLORS
from ground.synthetic import cylinder_geometry, synthetic_mission

FAULTS = [FaultWindow("blackout", 3600.0, 7200.0), FaultWindow("scheduler_kill", 10_000.0,
                                                                 12_000.0)]


@pytest.fixture(scope="module")
def pictures(tmp_path_factory):
    geom = cylinder_geometry(n_around=12, n_down=3, n_sites=6, n_divisions=8)
    msgs = synthetic_mission(geom, n_visits=10, replan_every=3, seed=2)
    data = report_from_messages(geom, msgs, title="test pit", faults=FAULTS)
    return data, write_report(data, tmp_path_factory.mktemp("report"))


def _has_colour(img: np.ndarray, rgb: np.ndarray, tol: float = 3 / 255) -> bool:
    return bool((np.abs(img[..., :3] - rgb / 255.0) <= tol).all(axis=-1).any())


def test_three_pngs_of_reasonable_size(pictures):
    """wall, map and value PNGs exist, each 10 KB..2 MB and at least 600 px wide."""
    _, files = pictures
    assert [f.name for f in files] == ["wall.png", "map.png", "value.png"]
    for f in files:
        assert 10_000 < f.stat().st_size < 2_000_000, f
        img = mpimg.imread(f)
        assert img.shape[1] >= 600 and img.shape[0] >= 400


def test_pngs_are_not_blank(pictures):
    """Each picture has many distinct colours and a non-trivial spread of brightness."""
    _, files = pictures
    for f in files:
        img = mpimg.imread(f)[..., :3]
        assert img.std() > 0.05, f
        assert len(np.unique((img * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 20, f


def test_wall_shows_the_coverage_states_present(pictures):
    """Every state that some patch has appears in the wall picture in its colour."""
    data, files = pictures
    img = mpimg.imread(files[0])
    present = np.unique(data.patch_state)
    assert present.size >= 2  # the synthetic mission leaves a mix of states
    for s in present:
        assert _has_colour(img, COVERAGE_COLORS[s].astype(float)), f"state {s} not drawn"


def test_wall_has_no_white_gaps(pictures):
    """Inside the plotted wall no pixel is white: the cells of the raster tile it."""
    _, files = pictures
    img = mpimg.imread(files[0])[..., :3]
    colours = np.vstack([COVERAGE_COLORS / 255.0])
    wall = (np.abs(img[..., None, :] - colours[None, None]) <= 3 / 255).all(-1).any(-1)
    rows = np.flatnonzero(wall.mean(axis=1) > 0.5)  # the wall's rows, not the legend's
    cols = np.flatnonzero(wall[rows].any(axis=0))
    inside = img[rows[0] + 2:rows[-1] - 1, cols[0] + 2:cols[-1] - 1]
    assert not (inside > 0.98).all(axis=-1).any()


def test_value_plot_shades_faults_and_marks_replans(pictures):
    """The value data carries the fault windows and one replan per plan after the first."""
    data, files = pictures
    assert [f[0] for f in data.fault_windows] == ["blackout", "scheduler_kill"]
    assert len(data.replan_t_s) >= 2
    img = mpimg.imread(files[2])[..., :3]
    assert _has_colour(img, np.array([0xE1, 0xCE, 0xF2], float), tol=12 / 255)  # blackout


def test_route_follows_the_traverse_graph(pictures):
    """The map's route joins sites along traverse edges (the ring), never across the pit."""
    data, _ = pictures
    sites = [int(np.argmin(np.linalg.norm(data.site_xy_m - p, axis=1))) for p in data.route_xy_m]
    n = len(data.site_names)
    assert all((b - a) % n in (1, n - 1) for a, b in zip(sites, sites[1:], strict=False))


def test_one_rover_and_a_team_map_draw_the_same_ground(pictures, tmp_path):
    """One rover's map and a team's draw the pit, the traverse graph and the sites with one
    function (``ground.report.draw_ground``): the same three legend entries, the team's
    fainter (smaller sites, no rim outline); the team report writes its four pictures."""
    import matplotlib.pyplot as plt

    from ground.report import draw_ground
    from ground.team_report import TeamReportData, write_team_report

    data, _ = pictures
    drawn = {}
    for faint in (False, True):
        fig, ax = plt.subplots()
        draw_ground(ax, data, faint=faint)
        drawn[faint] = (set(ax.get_legend_handles_labels()[1]), len(ax.lines),
                        float(ax.collections[-1].get_sizes()[0]))
        plt.close(fig)
    assert drawn[False][0] == drawn[True][0] == {"pit", "traverse graph", "candidate sites"}
    assert drawn[False][1] == drawn[True][1] + 1  # the rim's outline
    assert drawn[False][2] > drawn[True][2]
    team = TeamReportData(base=data, rovers=("r1", "r2"),
                          routes_xy_m={"r1": data.route_xy_m, "r2": data.route_xy_m[::-1]},
                          pair_makers={0: ("r1",), 1: ("r1", "r2")}, lost_at_s={"r2": 3600.0})
    files = write_team_report(team, tmp_path)
    assert [f.name for f in files] == ["wall.png", "pairs.png", "map.png", "value.png"]
    assert all(10_000 < f.stat().st_size < 2_000_000 for f in files)


def test_report_data_rejects_mismatched_arrays():
    """Arrays of different lengths are refused with the field named."""
    with pytest.raises(ValueError, match="patch_state"):
        ReportData(title="x", patch_azimuth_deg=np.zeros(3), patch_depth_m=np.zeros(3),
                   patch_state=np.zeros(2, int), site_names=("a",), site_xy_m=np.zeros((1, 2)),
                   route_xy_m=np.zeros((0, 2)), sun_in_site=np.zeros((1, 3)))


def test_report_command_on_a_plan_file(tmp_path):
    """`skylight report PLAN --out DIR` writes the three pictures for a greedy plan of tiny."""
    from services.commands.cli import main

    plan = tmp_path / "plan.json"
    tiny = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"
    assert main(["plan", str(tiny), "--solver", "greedy", "--out", str(plan)]) == 0
    assert main(["report", str(plan), "--out", str(tmp_path / "rep")]) == 0
    for name in ("wall.png", "map.png", "value.png"):
        img = mpimg.imread(tmp_path / "rep" / name)
        assert img.std() > 0.05, name


def test_report_command_refuses_unknown_input(tmp_path, capsys):
    """A JSON file that is neither plan nor mission is a one-line error, exit code 2."""
    from services.commands.cli import main

    bad = tmp_path / "x.json"
    bad.write_text('{"hello": 1}')
    assert main(["report", str(bad), "--out", str(tmp_path / "rep")]) == 2
    assert "neither a plan file" in capsys.readouterr().err


def test_a_model_objective_plan_is_pictured_by_its_own_objective(tmp_path, capsys):
    """`skylight report` on a plan made for the model objective colours and plots the
    predicted model (its states' own names), ending at the plan's own predicted value; an
    OPTWIND plan keeps OPTWIND's names."""
    import argparse
    import json

    from ground.report import MODEL_STATE_NAMES
    from services.commands.cli import main
    from services.commands.report import plan_report

    tiny = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"
    for name in ("model", "optwind"):
        out = tmp_path / f"{name}.json"
        assert main(["plan", str(tiny), "--solver", "greedy", "--time-limit", "2",
                     "--objective", name, "--out", str(out), "--json",
                     "--cache-dir", str(tmp_path / "c")]) == 0
        s = json.loads(capsys.readouterr().out)
        data = plan_report(argparse.Namespace(scenario=tiny, input=None, rover=None), out)
        (_, values), = data.value_series.values()
        assert values[-1] == pytest.approx(s["model_value_pct"])
        assert (data.state_names == MODEL_STATE_NAMES) == (name == "model")
        assert int((data.patch_state == 2).sum()) == s["patches_1"]
