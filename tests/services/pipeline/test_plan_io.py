"""Tests for services.pipeline.plan_io and schemas.plan: round trips, refusals, CSV and GeoJSON."""

import csv
import json
import math
from dataclasses import replace

import numpy as np
import pytest

from planner.feasibility import schedule
from planner.synthetic import random_instance
from schemas.messages import decode
from schemas.plan import Plan as WirePlan
from services.pipeline import plan_io
from services.pipeline.errors import UserError


@pytest.fixture(scope="module")
def inst():
    return replace(random_instance(3, n_sites=5, n_divisions=3, n_patches=10), input_hash="h3")


@pytest.fixture(scope="module")
def plan(inst):
    # one node per division, the first feasible chain found
    nodes = []
    for t in range(inst.n_divisions):
        for n in np.flatnonzero(inst.node_division == t):
            if schedule(inst, nodes + [int(n)]) is not None:
                nodes.append(int(n))
                break
    p = schedule(inst, nodes)
    assert p is not None and len(p.visits) >= 2
    return replace(p, solver="handmade")


def test_round_trip(inst, plan):
    """Planner plan -> wire -> JSON -> wire -> planner plan gives back the same visits."""
    msg = plan_io.plan_to_wire(inst, plan, version=3, based_on_state_seq=7, sender="t", seq=1)
    again = WirePlan.model_validate_json(msg.model_dump_json())
    assert again == msg
    back = plan_io.plan_from_wire(inst, again)
    assert back.visits == plan.visits and back.solver == "handmade"
    assert msg.version == 3 and msg.based_on_state_seq == 7
    # the wire form is a valid bus message too
    assert decode("plan", msg.model_dump_json().encode()).visits == msg.visits


def test_images_cover_each_view_once(inst, plan):
    """Every qualifying view of a visited node is served by exactly one listed image."""
    msg = plan_io.plan_to_wire(inst, plan)
    for v, visit in zip(plan.visits, msg.visits, strict=True):
        views = inst.views_of(v.node)
        listed = sorted(k for im in visit.images for k in im.patches)
        assert listed == sorted(inst.view_patch[views].tolist())
        n_img = inst.node_image_ptr[v.node + 1] - inst.node_image_ptr[v.node]
        assert len(visit.images) == n_img
        assert visit.images[0].t_s == pytest.approx(v.start_s)
        assert visit.images[-1].t_s < v.depart_s
        for im in visit.images:
            assert len(im.ratings_deg) == len(im.patches)
    assert msg.score.n_images == sum(len(v.images) for v in msg.visits)


def test_utc_matches_seconds(inst, plan):
    """UTC times are the mission start plus the seconds."""
    msg = plan_io.plan_to_wire(inst, plan)
    for v in msg.visits:
        assert (v.start_utc - msg.mission_start_utc).total_seconds() == pytest.approx(v.start_s)


def edit(msg, i, **changes):
    visits = list(msg.visits)
    visits[i] = visits[i].model_copy(update=changes)
    return msg.model_copy(update={"visits": tuple(visits)})


@pytest.mark.parametrize("change, field, words", [
    (lambda m: m.model_copy(update={"instance_hash": "other"}), "instance_hash", "other"),
    (lambda m: edit(m, 1, site="NOPE"), "visits.1.site", "unknown site 'NOPE'"),
    (lambda m: edit(m, 0, division=99), "visits.0.division", "out of range"),
])
def test_refusals_name_the_field(inst, plan, change, field, words):
    """A plan that does not belong to the instance is refused, naming the field."""
    msg = change(plan_io.plan_to_wire(inst, plan))
    with pytest.raises(UserError) as info:
        plan_io.plan_from_wire(inst, msg, source="p.json")
    assert f"p.json: {field}" in str(info.value) and words in str(info.value)


def test_refuses_non_node_and_bad_patch_and_early_time(inst, plan):
    """A (division, site) with no node, an unknown patch id and a time before the start are refused."""
    sparse = replace(random_instance(1, n_sites=5, n_divisions=3, n_patches=3, view_prob=0.2),
                     input_hash="s")
    first = schedule(sparse, [0])
    smsg = plan_io.plan_to_wire(sparse, first)
    t0 = smsg.visits[0].division
    missing = [s for s in range(sparse.n_sites) if sparse.node_index(t0, s) < 0]
    assert missing, "the sparse instance must lack some node in the first visit's division"
    with pytest.raises(UserError, match="visits.0: .*is not a node"):
        plan_io.plan_from_wire(sparse, edit(smsg, 0, site=sparse.site_names[missing[0]]))
    msg = plan_io.plan_to_wire(inst, plan)
    v0 = msg.visits[0]
    im = v0.images[0].model_copy(update={"patches": (inst.n_patches + 5,)})
    with pytest.raises(UserError, match="patch id .* does not exist"):
        plan_io.plan_from_wire(inst, edit(msg, 0, images=(im,) + v0.images[1:]))
    early = msg.mission_start_utc.replace(year=msg.mission_start_utc.year - 1)
    with pytest.raises(UserError, match="visits.0.arrive_utc.*before the mission start"):
        plan_io.plan_from_wire(inst, edit(msg, 0, arrive_utc=early))


def test_plan_file_errors_name_file(tmp_path, inst, plan):
    """A plan file with a negative time or a missing field names the file and the field."""
    path = plan_io.write_plan_file(tmp_path / "p.json", plan_io.plan_to_wire(inst, plan))
    msg, back = plan_io.read_plan_file(path, inst)
    assert back.visits == plan.visits
    data = json.loads(path.read_text())
    data["visits"][0]["arrive_s"] = -5.0
    path.write_text(json.dumps(data))
    with pytest.raises(UserError, match=r"p.json: visits.0.arrive_s: .*greater than or equal to 0"):
        plan_io.read_plan_file(path, inst)
    del data["instance_hash"]
    path.write_text(json.dumps(data))
    with pytest.raises(UserError, match="instance_hash"):
        plan_io.read_plan_file(path, inst)


@pytest.mark.parametrize(("model", "what"), [("Plan", "plan file"),
                                             ("TeamPlan", "team plan file")])
def test_unreadable_plan_files_are_one_error_naming_the_file(tmp_path, model, what):
    """One reader (``read_message_file``) serves one rover's plan files and a team's: a missing
    file, one that is not text, a folder, and JSON that is not the message are each a
    ``UserError`` naming the file and what it should have been."""
    from schemas import plan as wire

    cls = getattr(wire, model)
    with pytest.raises(UserError, match=f"nope.json: no such {what}"):
        plan_io.read_message_file(tmp_path / "nope.json", cls, what)
    binary = tmp_path / "binary.json"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(UserError, match=f"binary.json: cannot read the {what}"):
        plan_io.read_message_file(binary, cls, what)
    with pytest.raises(UserError, match=f"cannot read the {what}"):
        plan_io.read_message_file(tmp_path, cls, what)
    empty = tmp_path / "empty.json"
    empty.write_text("{}")
    with pytest.raises(UserError, match="empty.json: .*problems"):
        plan_io.read_message_file(empty, cls, what)


def test_csv_of_image_commands(tmp_path, inst, plan):
    """One CSV row per image with time, site, pan, tilt and its patch ids."""
    msg = plan_io.plan_to_wire(inst, plan)
    path = plan_io.write_image_csv(tmp_path / "i.csv", msg)
    rows = list(csv.DictReader(path.open()))
    images = [im for v in msg.visits for im in v.images]
    assert len(rows) == len(images)
    assert tuple(rows[0]) == plan_io.CSV_COLUMNS
    for row, im in zip(rows, images, strict=True):
        assert row["site"] == im.site
        assert float(row["pan_deg"]) == pytest.approx(im.pan_deg, abs=0.01)
        assert tuple(int(k) for k in row["patch_ids"].split()) == im.patches
        assert row["time_utc"].endswith("Z")


def test_geojson_positions(inst, plan):
    """Points are the visited sites in lon/lat; distances on the sphere match site-frame metres."""
    msg = plan_io.plan_to_wire(inst, plan)
    lat0, lon0 = 44.962, 25.61
    gj = plan_io.rover_positions_geojson(msg, inst, body="moon", latitude_deg=lat0,
                                         longitude_deg=lon0)
    pts = [f for f in gj["features"] if f["geometry"]["type"] == "Point"]
    assert len(pts) == len(msg.visits) + 1 and pts[0]["properties"]["kind"] == "start"
    route = gj["features"][-1]["geometry"]
    assert route["type"] == "LineString" and len(route["coordinates"]) == len(pts)
    r = 1737.4e3
    (lo_a, la_a), (lo_b, la_b) = pts[0]["geometry"]["coordinates"], pts[1]["geometry"]["coordinates"]
    dn = math.radians(la_b - la_a) * r
    de = math.radians(lo_b - lo_a) * r * math.cos(math.radians(lat0))
    a = inst.site_xyz_m[inst.start_site, :2]
    b = inst.site_xyz_m[inst.site_names.index(msg.visits[0].site), :2]
    assert math.hypot(de, dn) == pytest.approx(float(np.linalg.norm(b - a)), rel=1e-3, abs=1e-3)
