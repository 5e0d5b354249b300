"""The rover's storage and downlink queue (a data budget): it never overflows, even when a
window is lost, and the audit replays it."""

from __future__ import annotations

import json
from types import SimpleNamespace

import helpers
import numpy as np
import pytest

from planner.downlink import downlink_of
from planner.solvers import solve_checked
from schemas.faults import parse_fault_script
from schemas.messages import ImageReport, RoverState, decode
from services.missions.data_audit import data_audit
from services.onboard.faults import flown_link, resolve_faults
from services.onboard.rover_sim import DriveModel, QualityModel, RoverSimulator


@pytest.fixture(scope="module")
def data_instance(tmp_path_factory):
    from services.pipeline.prepare import prepare

    return prepare(helpers.ROOT / "scenarios" / "data" / "tiny_data.toml",
                   cache_dir=tmp_path_factory.mktemp("tiny-data-cache")).instance


def _fly(inst, faults):
    """Fly the budget plan (made with every window) to the end; (simulator, reports)."""
    plan, _ = solve_checked("routing", inst, time_limit_s=1)
    sim = RoverSimulator(inst, faults, seed=0, quality=QualityModel(random_reject_rate=0.0),
                         drive=DriveModel(speed_noise_frac=0.0))
    sim.set_plan(plan.visits, 1)
    end = inst.n_divisions * inst.division_length_s
    reports = []
    while sim.t_s < end - 1e-6:
        reports += sim.advance(min(end, max(sim.next_event_s(), sim.t_s + 1.0)))
    return sim, reports, plan


def _lost_first_window(inst):
    """A fault script losing the instance's first downlink window."""
    return resolve_faults(parse_fault_script({"schema_version": 1, "fault": [{
        "kind": "downlink_lost", "at_s": float(inst.downlink_start_s[0]) - 1.0,
        "duration_s": 3602.0}]}), inst.n_divisions * inst.division_length_s)


def _messages(reports):
    """Each report as its wire message, as the outbox would send it."""
    out = []
    for k, r in enumerate(reports):
        fields = {"schema_version": 1, "sender": "rover", "seq": k + 1,
                  "stamp_utc": "2025-06-01T00:00:00Z", **r.fields}
        out.append(decode(r.kind, json.dumps(fields).encode()))
    return out


def test_the_flown_link_loses_the_window(data_instance):
    """flown_link takes the lost window's capacity away and leaves the others."""
    faults = _lost_first_window(data_instance)
    full = flown_link(data_instance, [])
    lost = flown_link(data_instance, faults)
    assert full.total_B - lost.total_B == pytest.approx(3.6e6)


def test_storage_never_overflows_and_discards_what_does_not_fit(data_instance):
    """With the first window lost, the plan's images no longer fit: the rover discards the
    ones that would overflow (storage_full), its storage never passes storage_B, its states
    report stored_B, and the audit's replay agrees that nothing overflowed."""
    inst = data_instance
    faults = _lost_first_window(inst)
    plan, _ = solve_checked("routing", inst, time_limit_s=1)
    planned = downlink_of(inst, plan.visits)
    assert planned.overflow == -1
    sim, reports, _ = _fly(inst, faults)
    msgs = _messages(reports)
    states = [m for m in msgs if isinstance(m, RoverState)]
    images = [m for m in msgs if isinstance(m, ImageReport)]
    assert sim.storage_peak_B <= inst.storage_B + 1e-6
    assert all(s.stored_B is not None and s.stored_B <= inst.storage_B + 1e-6 for s in states)
    discarded = [m for m in images if all(p.reason == "storage_full" for p in m.patches)]
    assert sim.images_discarded == len(discarded) > 0
    rows = [(SimpleNamespace(t_s=r.t_s), m) for r, m in zip(
        [r for r in reports if r.kind == "image"], images, strict=True)]
    audit = data_audit(inst, rows, faults)
    assert audit is not None and not audit["overflowed"]
    assert audit["peak_storage_B"] == pytest.approx(sim.storage_peak_B)
    assert audit["images_discarded_storage_full"] == len(discarded)
    assert audit["capacity_lost_B"] == pytest.approx(3.6e6)
    # what did get home is worth no more than it would have been with the window
    assert audit["value_arrived"] <= audit["value_arrived_as_planned"] + 1e-9
    assert audit["value_lost_to_downlink"] == pytest.approx(
        audit["value_arrived_as_planned"] - audit["value_arrived"])


def test_without_faults_every_planned_image_is_kept(data_instance):
    """The plan as made fits: no image is discarded and the audit loses nothing."""
    sim, reports, plan = _fly(data_instance, [])
    assert sim.images_discarded == 0
    n_images = sum(np.diff(data_instance.node_image_ptr)[plan.nodes])
    assert sim.images_taken == n_images


class _HeavyCamera:
    """A camera whose every rendered image weighs more than the whole storage."""

    def __init__(self, size_B: float) -> None:
        self.measured: dict = {}
        self.size_B = size_B

    def patch_results(self, inst, views, image, t_s, forced, image_seed):
        self.measured["last_image_B"] = self.size_B
        return [{"patch": int(inst.view_patch[v]), "accepted": True, "reason": None,
                 "ratings_deg": {n: float(inst.view_ratings_deg[v][z])
                                 for z, n in enumerate(inst.rating_names)}} for v in views]


def test_with_a_camera_the_measured_size_is_stored(data_instance):
    """--render: the storage takes what the rendered image weighs, not the scenario's size;
    an image heavier than the storage is discarded, every patch storage_full."""
    from services.onboard.rover_camera import png_size_B

    assert 0 < png_size_B(np.zeros((8, 8), dtype=np.uint8)) < 200
    plan, _ = solve_checked("greedy", data_instance, time_limit_s=1)
    sim = RoverSimulator(data_instance, [], seed=0, camera=_HeavyCamera(5e6),
                         drive=DriveModel(speed_noise_frac=0.0))
    sim.set_plan(plan.visits, 1)
    reports = sim.advance(data_instance.n_divisions * data_instance.division_length_s)
    images = [r for r in reports if r.kind == "image"]
    assert images and sim.images_discarded == len(images) and sim.storage_peak_B == 0.0
    assert all(p["reason"] == "storage_full" and not p["accepted"]
               for r in images for p in r.fields["patches"])
