"""The ground's side of a data budget: only images that arrive are rendered, in the rover's
encoding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.downlink import downlink_of
from planner.feasibility import schedule_ignoring_data
from planner.plan import Plan
from schemas.scenario import load_scenario
from services.pipeline import plan_io
from services.pipeline.model_loop import image_suffix, save_image

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def data_prepared(tmp_path_factory):
    from services.pipeline.prepare import prepare

    return prepare(ROOT / "scenarios" / "data" / "tiny_data.toml",
                   cache_dir=tmp_path_factory.mktemp("tiny-data-cache"))


def test_arrived_images_keeps_only_what_gets_home(data_prepared):
    """A route past the last window: its late images are not the ground's."""
    inst = data_prepared.instance
    last = float(inst.downlink_end_s[-1])
    late = [int(n) for n in np.flatnonzero(inst.node_open_s >= last)][:1]
    early = [int(n) for n in np.argsort(inst.node_open_s)[:1]]
    timed = schedule_ignoring_data(inst, early + late)
    assert timed is not None and late
    plan = Plan(timed.visits)
    msg = plan_io.plan_to_wire(inst, plan)
    every = [img for v in msg.visits for img in v.images]
    kept = plan_io.arrived_images(inst, plan, every)
    dl = downlink_of(inst, plan.visits)
    assert {int(i.image) for i in kept} == set(dl.image[dl.arrived].tolist())
    assert len(kept) < len(every)


def test_the_encoding_names_and_writes_the_files(tmp_path):
    """png by default; jpeg where [data] says so, smaller than the PNG of the same pixels."""
    assert image_suffix(load_scenario(ROOT / "scenarios" / "tiny.toml")) == ".png"
    jpeg = load_scenario(ROOT / "scenarios" / "data" / "lacus_mortis_data_jpeg.toml")
    assert image_suffix(jpeg) == ".jpg" and jpeg.data is not None
    rng = np.random.default_rng(0)
    img = (rng.random((64, 64)) * 40 + np.linspace(0, 200, 64)[None, :]).astype(np.uint8)
    save_image(img, tmp_path / "a.jpg", jpeg)
    save_image(img, tmp_path / "a.png", load_scenario(ROOT / "scenarios" / "tiny.toml"))
    assert 0 < (tmp_path / "a.jpg").stat().st_size < (tmp_path / "a.png").stat().st_size
