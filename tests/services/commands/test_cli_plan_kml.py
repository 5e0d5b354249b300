"""`skylight plan --kml`: route, sites and image footprints in the body's lon/lat."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygeoif.geometry as geo
from fastkml import KML
from fastkml.features import Placemark
from fastkml.utils import find_all

from planner.kml import body_radius_m, latlon_to_local_m, read_kml
from services.commands.cli import main
from services.pipeline.plan_io import read_plan_file
from services.pipeline.prepare import prepare

TINY = Path(__file__).resolve().parents[3] / "scenarios" / "tiny.toml"


def test_plan_kml_round_trips_to_the_sites_and_follows_the_traverse_graph(tmp_path, capsys):
    """Read back with the project's own KML reader, the sites land on the instance's sites
    (to a centimetre); the route joins sites by traverse edges; one footprint per image."""
    kml, plan_file = tmp_path / "plan.kml", tmp_path / "plan.json"
    code = main(["plan", str(TINY), "--solver", "greedy", "--time-limit", "2", "--out",
                 str(plan_file), "--kml", str(kml), "--cache-dir", str(tmp_path / "c")])
    assert code == 0 and "kml" in capsys.readouterr().out
    prep = prepare(TINY, cache_dir=tmp_path / "c")
    inst, s = prep.instance, prep.scenario
    msg, _ = read_plan_file(plan_file, inst)
    radius = body_radius_m(s.body)
    content = read_kml(kml)
    got = latlon_to_local_m(content.point_latlon_deg[:, 0], content.point_latlon_deg[:, 1],
                            s.latitude_deg, s.longitude_deg, radius)
    idx = {n: i for i, n in enumerate(inst.site_names)}
    want = np.asarray(inst.site_xyz_m)[[idx[n] for n in content.point_names], :2]
    np.testing.assert_allclose(got, want, atol=0.01)
    assert set(content.point_names) == {v.site for v in msg.visits} | {
        inst.site_names[inst.start_site]}
    marks = list(find_all(KML.parse(kml, strict=False), of_type=Placemark))
    (route,) = [m for m in marks if isinstance(m.geometry, geo.LineString)]
    coords = np.array([c[:2] for c in route.geometry.coords])
    xy = latlon_to_local_m(coords[:, 1], coords[:, 0], s.latitude_deg, s.longitude_deg, radius)
    on = [int(np.argmin(np.linalg.norm(np.asarray(inst.site_xyz_m)[:, :2] - p, axis=1)))
          for p in xy]
    edges = {tuple(sorted(map(int, e))) for e in prep.geometry.traverse_edges}
    assert all(tuple(sorted((a, b))) in edges for a, b in zip(on, on[1:], strict=False))
    footprints = [m for m in marks if isinstance(m.geometry, geo.Polygon)]
    assert len(footprints) == sum(1 for v in msg.visits for im in v.images if im.patches) > 0
