"""Recordings rendered in Rerun's own native viewer, headless, checked as a person would.

The viewer runs headless through ``rerun.experimental.ViewerClient`` on Mesa's software
Vulkan driver (lavapipe; ``.ci/run`` installs ``mesa-vulkan-drivers``); without a driver the
tests skip and say why. Screenshots of the last run stay in ``out/viewer/`` to look at.

Checked: the recording opens on ``mission_time``; no view reports a problem; the pit fills a
good part of the 3-D panel; coverage colours are absent at the start and present at the end,
in 3-D and on the unrolled wall; every plot, the map and the tracks have data drawn.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np
import pytest

from ground.blueprint import default_blueprint
from ground.geometry import FaultWindow
from ground.mission_logger import log_mission_messages
from ground.rerun_sink import open_sink
from ground.scene import COVERAGE_COLORS, RIM_COLOR, TRAIL_COLOR
from ground.screenshots import headless_viewer, viewer_unavailable
from ground.synthetic import cylinder_geometry, synthetic_mission

OUT = Path(__file__).resolve().parents[2] / "out" / "viewer"

#: Views of the default blueprint that open behind another tab.
BEHIND_TABS = {"Lighting 3D", "Wall by lighting, per division", "Events"}

pytestmark = pytest.mark.skipif(viewer_unavailable() is not None,
                                reason=str(viewer_unavailable()))


def _read(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    return (mpimg.imread(path)[..., :3] * 255).astype(np.int16)


def _near(img: np.ndarray, rgb, tol: int = 30) -> float:
    """Fraction of pixels within ``tol`` of ``rgb`` in every channel."""
    return float((np.abs(img - np.asarray(rgb, np.int16)) <= tol).all(axis=-1).mean())


def _greenish(img: np.ndarray) -> float:
    """Fraction of clearly green pixels (the stereo-pair colour, however it is shaded)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return float(((g > r + 50) & (g > b + 30)).mean())


def _amber(img: np.ndarray) -> float:
    """Fraction of clearly amber pixels (the single-view colour, however it is shaded)."""
    r, g, b = (img[..., i].astype(float) for i in range(3))
    ratio = g / np.maximum(r, 1.0)  # 0.73 for the amber; 0.84 for the sun's yellow
    return float(((r > 80) & (ratio > 0.55) & (ratio < 0.8) & (b < 0.3 * r)).mean())


def _reddish(img: np.ndarray) -> float:
    """Fraction of clearly red pixels (trails, faults; the viewer darkens them a little)."""
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return float(((r > g + 80) & (r > b + 80)).mean())


def _lit(img: np.ndarray) -> np.ndarray:
    """Pixels brighter than the viewer's dark background and grid."""
    return img.max(axis=-1) > 70


def _extent(mask: np.ndarray) -> tuple[float, float]:
    """Fractions of the panel's width and height spanned by ``mask``'s pixels."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not rows.size:
        return 0.0, 0.0
    return (cols[-1] - cols[0] + 1) / mask.shape[1], (rows[-1] - rows[0] + 1) / mask.shape[0]


def _render(rrd: Path, out_dir: Path, last_s: float, *, everything: bool) -> dict:
    """Open ``rrd`` headless; shoot the 3-D and wall views at the start, and at ``last_s``
    those (fast case) or every view (``everything``).

    The shots are taken and read in a directory of this test process, then copied to
    ``out_dir`` for people to look at: with ``-n 2`` both workers may build the same
    module fixture, and shooting into one shared directory let one worker delete the
    other's pictures while it read them (FileNotFoundError in a full run)."""
    work = Path(tempfile.mkdtemp(prefix="viewer-shots-"))
    out = _shoot(rrd, work, last_s, everything=everything)
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("*.png"):
        old.unlink(missing_ok=True)
    for png in work.glob("*.png"):
        shutil.copyfile(png, out_dir / png.name)
    shutil.rmtree(work, ignore_errors=True)
    return out


def _shoot(rrd: Path, out_dir: Path, last_s: float, *, everything: bool) -> dict:
    with headless_viewer() as viewer:
        viewer.open(rrd)
        opened = viewer.client.get_state()
        views = viewer.views()
        out: dict = {"opened": opened, "views": views}
        # views behind another tab are not painted (asking for them leaves an error toast
        # on the next screenshots): the default blueprint's second tabs are left out
        shown = [v.name for v in views if v.name not in BEHIND_TABS]
        first = [n for n in shown if n == "Coverage 3D" or n.startswith("Wall")]
        for tag, t, which in (("start", 0.0, first),
                              ("end", last_s, shown if everything else first)):
            viewer.set_time_s("mission_time", t)
            out[tag] = {s.view: _read(s.path) for s in viewer.shoot(out_dir, tag, views=which)}
        out["reports"] = [(v.name, r.summary) for v in viewer.views() for r in v.reports]
    return out


def _synthetic_rrd(path: Path) -> tuple[Path, float]:
    geom = cylinder_geometry(n_around=24, n_down=4, n_sites=12, n_divisions=12)
    msgs = synthetic_mission(geom, n_visits=40, seed=0)
    length = geom.mission_length_s
    faults = [FaultWindow("blackout", 0.3 * length, 0.4 * length),
              FaultWindow("rover_stuck", 0.5 * length, 0.55 * length)]
    sink = open_sink(path, blueprint=default_blueprint(geom))
    log_mission_messages(sink, geom, msgs, faults=faults)
    sink.close()
    return path, max(getattr(m, "t_s", 0.0) for _, _, m in msgs) + 1.0


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    """The fast case: a synthetic mission, its 3-D and wall views at start and end."""
    rrd, last = _synthetic_rrd(tmp_path_factory.mktemp("viewer") / "mission.rrd")
    return {**_render(rrd, OUT / "synthetic", last, everything=False), "synthetic": True}


@pytest.fixture(scope="module")
def shots(tmp_path_factory):
    """A real mission (tiny scenario, standard faults) recorded by `skylight mission
    --rerun`, every view shot at its start and end."""
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[2]
    work = tmp_path_factory.mktemp("mission")
    rrd = work / "mission.rrd"
    done = subprocess.run(
        [sys.executable, "-m", "services.commands.cli", "mission", str(repo / "scenarios" / "tiny.toml"),
         "--faults", str(repo / "scenarios" / "faults" / "standard.toml"), "--wall-s", "6",
         "--time-limit", "2", "--report", str(work / "report"), "--rerun", str(rrd)],
        cwd=work, capture_output=True, text=True, timeout=600)
    assert done.returncode in (0, 1) and rrd.is_file(), done.stderr[-2000:]
    import json

    length = json.loads((work / "report" / "mission.json").read_text())["mission_length_s"]
    return _render(rrd, OUT / "mission", float(length), everything=True)


@pytest.fixture(params=["quick", pytest.param("shots", marks=pytest.mark.slow)])
def render(request):
    """Each check on the fast synthetic case, and (slow) on a real mission recording."""
    return request.getfixturevalue(request.param)


def test_recording_opens_on_mission_time(render):
    """The active timeline is mission_time (not utc or log_time) before anyone touches it."""
    state = render["opened"]
    (rec,) = [r for r in state.recordings if r.store_id == state.active_recording]
    assert rec.current_timeline == "mission_time"


def test_no_view_reports_a_problem(render):
    """No view says it cannot show something (e.g. 3-D content under a pinhole)."""
    assert render["reports"] == []


def test_default_blueprint_has_the_ground_views(render):
    """3-D, map, wall, four plots, tracks, alerts and events are all in the layout."""
    classes = sorted(v.view_class for v in render["views"])
    assert classes.count("3D") == 2 and classes.count("2D") == 3
    assert classes.count("TimeSeries") == 4
    assert {"StateTimeline", "TextDocument", "TextLog"} <= set(classes)


def test_the_pit_fills_the_3d_panel(render):
    """The pit and its rim fill a good part of the 3-D view at the start (framed, not 1 km
    away)."""
    lit = _lit(render["start"]["Coverage 3D"])
    width, height = _extent(lit)
    assert lit.mean() > 0.1 and width > 0.6 and height > 0.6


def test_coverage_colours_absent_at_start_present_at_end(render):
    """Grey patches at the start; green (stereo) and amber (single view) ones at the end.

    A real rover takes its first image at mission time 0, so there "absent" means far fewer
    coloured patches at the start than at the end; the synthetic mission starts all grey.
    """
    start3d, end3d = render["start"]["Coverage 3D"], render["end"]["Coverage 3D"]
    coloured_start = _greenish(start3d) + _amber(start3d)
    coloured_end = _greenish(end3d) + _amber(end3d)
    # measured against the pit's own pixels, not the panel's: tiny's wall is a thin ring seen
    # from above the rim, and half of it coloured was 2 % of the panel (16 % of the pit)
    assert _greenish(end3d) > 0.005 and coloured_end > 0.1 * _lit(end3d).mean()
    wall = next(k for k in render["end"] if k.startswith("Wall by coverage"))
    start_wall, end_wall = render["start"][wall], render["end"][wall]
    for colour in COVERAGE_COLORS[1:]:
        assert _near(end_wall, colour, 12) > 0.01
    if render.get("synthetic"):
        assert coloured_start < 0.002
        for colour in COVERAGE_COLORS[1:]:
            assert _near(start_wall, colour, 12) < 0.001
        assert _near(start_wall, COVERAGE_COLORS[0], 12) > 0.3
    else:
        assert coloured_start < 0.5 * coloured_end
        assert _near(start_wall, COVERAGE_COLORS[0], 12) > _near(end_wall, COVERAGE_COLORS[0], 12)


@pytest.mark.parametrize("view, colour", [
    ("Model value (%)", (38, 170, 90)),
    ("Distance (m)", tuple(TRAIL_COLOR)),
    ("Images (count)", (60, 220, 110)),
    ("Replan latency (s)", (200, 120, 255)),
])
@pytest.mark.slow
def test_every_plot_has_data(shots, view, colour):
    """Each plot panel shows its series at the end of the mission."""
    assert _near(shots["end"][view], colour, 40) > 0.002, view


@pytest.mark.slow
def test_map_and_tracks_have_data(shots):
    """The map draws the rim and the driven trail; the tracks draw coloured states."""
    top = shots["end"]["Map (north up)"]
    assert _near(top, RIM_COLOR, 30) > 0.001
    assert _reddish(top) > 0.002  # the driven trail
    tracks = next(v for k, v in shots["end"].items() if k.startswith("Tracks"))
    assert _greenish(tracks) > 0.05  # link up, scheduler alive
    assert _reddish(tracks) > 0.005  # the fault windows
