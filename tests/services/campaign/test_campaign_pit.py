"""The campaign pit axis: generated pits and scenario files as whole points of a campaign."""

from __future__ import annotations

from pathlib import Path

import pytest

from planner.pit_generator import generate_scenario
from services.campaign.driver import plan_specs
from services.campaign.spec import CampaignError, load_campaign

ROOT = Path(__file__).resolve().parents[3]


def _campaign(tmp_path: Path, values: str, extra: str = "") -> Path:
    f = tmp_path / "c.toml"
    f.write_text(f'''schema_version = 1
name = "pits"
scenario = "{ROOT / 'scenarios' / 'tiny.toml'}"
run = "model"
[[axis]]
path = "pit"
values = {values}
{extra}''')
    return f


def test_a_pit_axis_swaps_the_whole_scenario(tmp_path):
    """A generated pit's run carries that pit's scenario; a file's run carries the file's,
    anchored at the file; other scenario axes apply on top; the ids differ."""
    lacus = ROOT / "scenarios" / "lacus_mortis.toml"
    f = _campaign(tmp_path, f'["generated:3", "{lacus}"]',
                  '[[axis]]\npath = "patches.size_m"\nvalues = [4.0]\n')
    specs = plan_specs(load_campaign(f))
    assert len(specs) == 2
    gen = generate_scenario(3)
    assert specs[0].scenario["name"] == gen["name"]
    assert specs[0].scenario["prior"]["semi_major_m"] == gen["prior"]["semi_major_m"]
    assert specs[1].scenario["name"] == "lacus_mortis"
    assert specs[1].scenario_path == str(lacus)
    assert specs[1].scenario["patches"]["size_m"] == 4.0
    assert specs[0].run_id != specs[1].run_id


@pytest.mark.parametrize("values, match", [('["generated:x"]', "whole number"),
                                           ('[3]', "generated:<seed>"),
                                           ('["nowhere.toml"]', "existing file")])
def test_a_bad_pit_value_is_refused_naming_it(tmp_path, values, match):
    """A seed that is not a number, a bare number and a missing file are refused."""
    with pytest.raises(CampaignError, match=match):
        load_campaign(_campaign(tmp_path, values))


def test_the_calibration_campaign_loads():
    """The built-in calibration campaign is valid and spans pits by plan kind."""
    c = load_campaign(ROOT / "scenarios" / "campaigns" / "loop_calibration.toml")
    specs = plan_specs(c)
    assert len(specs) >= 50
    assert {s.settings["plan"] for s in specs} == {"solver", "random", "thinned"}
    assert len({s.scenario["name"] for s in specs[:14]}) == 14
