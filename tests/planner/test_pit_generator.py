"""Generated pits: seeded, always valid scenarios, drawn across shapes, bodies and light."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.pit_generator import PitGeneratorParams, generate_scenario
from schemas.scenario import load_scenario, parse_scenario
from services.commands.cli import main
from services.pipeline.errors import UserError
from services.pipeline.generated_pits import generated_scenario, generator_params

SEEDS = range(40)


def test_the_same_seed_gives_the_same_scenario():
    """Two draws of one seed are equal; two seeds differ."""
    assert generate_scenario(7) == generate_scenario(7)
    assert generate_scenario(7) != generate_scenario(8)


@pytest.mark.parametrize("seed", SEEDS)
def test_every_generated_pit_is_a_valid_scenario(seed):
    """The schema accepts every seed's scenario, with a perturbed truth."""
    s = parse_scenario(generate_scenario(seed), Path(f"gen{seed}.toml"))
    assert s.truth is not None and s.truth.kind == "perturbed"
    assert s.prior.kind == "parametric"


def test_the_draws_cover_both_bodies_and_every_shape_feature():
    """Forty seeds hold Moon and Mars pits, funnels, overhangs (sectors and all round), ramps,
    both hemispheres and more than one division count."""
    scen = [generate_scenario(s) for s in SEEDS]
    assert {s["body"] for s in scen} == {"moon", "mars"}
    assert any("funnel_width_m" in s["prior"] for s in scen)
    assert any(s["prior"].get("overhang_azimuths_deg") == [] for s in scen)
    assert any(s["prior"].get("overhang_azimuths_deg") for s in scen)
    assert any("ramp_azimuth_deg" in s["prior"] for s in scen)
    assert any("overhang_m" not in s["prior"] and "ramp_azimuth_deg" not in s["prior"]
               for s in scen)
    assert {np.sign(s["latitude_deg"]) for s in scen} >= {-1.0, 1.0}
    assert len({s["mission"]["n_divisions"] for s in scen}) > 3


def test_no_ramp_runs_down_under_an_overhang_all_round():
    """A pit overhung all round has no ramp."""
    for seed in SEEDS:
        p = generate_scenario(seed)["prior"]
        if p.get("overhang_azimuths_deg") == []:
            assert "ramp_azimuth_deg" not in p


def test_a_spice_pit_starts_at_its_sunrise():
    """With the ephemeris sun the mission starts within an hour or so of the real sunrise."""
    from planner.sun import SpiceSun, sun_elevation_deg

    params = PitGeneratorParams(sun_model="spice", mars_share=1.0)
    s = parse_scenario(generate_scenario(3, params), Path("g.toml"))
    sun = SpiceSun(s.body, s.latitude_deg, s.longitude_deg,
                   s.mission.start_utc.isoformat().replace("+00:00", "Z"))
    elev = sun_elevation_deg(sun.directions_in_site(np.array([0.0, 3600.0])))
    assert elev[0] < 0.5 < elev[1]


@pytest.mark.parametrize("bad", [dict(mars_share=1.5), dict(semi_major_m=(50.0, 20.0)),
                                 dict(aspect=(0.1, 1.0)), dict(sun_model="moonlight"),
                                 dict(moon_latitude_deg=(0.0, 89.0)),
                                 dict(epoch_utc="yesterday")])
def test_bad_generator_ranges_are_refused(bad):
    """A range out of order, a share beyond 1 or an unknown sun model is a ValueError."""
    with pytest.raises(ValueError):
        PitGeneratorParams(**bad)


def test_generator_params_file_names_the_bad_key(tmp_path):
    """An unknown key in the ranges file is refused naming the file."""
    f = tmp_path / "g.toml"
    f.write_text("mars_share = 0.5\nwobble = 2\n")
    with pytest.raises(UserError, match="wobble"):
        generator_params(f)
    f.write_text("mars_share = 1.0\nsemi_major_m = [20.0, 30.0]\n")
    assert generator_params(f).semi_major_m == (20.0, 30.0)
    assert generated_scenario(0, generator_params(f))["body"] == "mars"


def test_skylight_generate_writes_loadable_scenarios(tmp_path, capsys):
    """One file, then a folder of three; each loads as a scenario named after its seed."""
    assert main(["generate", "--seed", "5", "--out", str(tmp_path / "one.toml")]) == 0
    assert load_scenario(tmp_path / "one.toml").name.startswith("gen5_")
    assert main(["generate", "--seed", "10", "--count", "3", "--out", str(tmp_path / "d")]) == 0
    files = sorted((tmp_path / "d").glob("*.toml"))
    assert len(files) == 3
    assert {load_scenario(f).name.split("_")[0] for f in files} == {"gen10", "gen11", "gen12"}
    assert "Generated pit (seed 12)" in capsys.readouterr().out
