"""Tests of the campaign file (services.campaign.spec): strict, one clear message per mistake."""

from __future__ import annotations

from pathlib import Path

import helpers
import pytest

from services.campaign import CampaignError, load_campaign, points

HEAD = f'''schema_version = 1
name = "t"
scenario = "{helpers.TINY}"
run = "plan"
'''


def write(tmp_path: Path, body: str, head: str = HEAD) -> Path:
    p = tmp_path / "c.toml"
    p.write_text(head + body)
    return p


def test_grid_of_scenario_and_run_axes(tmp_path):
    """A grid is the product of its axes, in file order, with each value checked."""
    c = load_campaign(write(tmp_path, '''
[[axis]]
path = "prior.depth_m"
values = [8.0, 12.0]
[[axis]]
path = "run.seed"
range = { start = 0, stop = 2, step = 1 }
'''))
    pts = points(c)
    assert len(pts) == 6
    assert pts[0] == {"prior.depth_m": 8.0, "run.seed": 0}
    assert pts[-1] == {"prior.depth_m": 12.0, "run.seed": 2}


def test_list_and_random_sampling(tmp_path):
    """list zips the axes; random draws n seeded points (the same seed, the same points)."""
    c = load_campaign(write(tmp_path, '''
[sampling]
method = "list"
[[axis]]
path = "thresholds.view_h_deg.rel_deg[1]"
values = [40.0, 50.0]
[[axis]]
path = "patches.size_m"
values = [3.0, 4.0]
'''))
    assert points(c) == [{"thresholds.view_h_deg.rel_deg[1]": 40.0, "patches.size_m": 3.0},
                         {"thresholds.view_h_deg.rel_deg[1]": 50.0, "patches.size_m": 4.0}]
    body = '''
[sampling]
method = "random"
n = 5
seed = 3
[[axis]]
path = "prior.depth_m"
low = 8.0
high = 12.0
[[axis]]
path = "run.seed"
low = 0
high = 100
'''
    a, b = points(load_campaign(write(tmp_path, body))), points(load_campaign(write(tmp_path, body)))
    assert a == b and len(a) == 5
    assert all(8.0 <= p["prior.depth_m"] <= 12.0 and isinstance(p["run.seed"], int) for p in a)


def test_start_date_moves_the_whole_span(tmp_path):
    """A time axis by range (step in seconds) moves end_utc with start_utc."""
    from datetime import UTC, datetime

    from services.campaign import build_specs

    c = load_campaign(write(tmp_path, '''
[[axis]]
path = "mission.start_utc"
range = { start = 2025-06-01T00:00:00Z, stop = 2025-06-03T00:00:00Z, step = 86400 }
'''))
    specs = build_specs(c, points(c))
    assert len(specs) == 3
    m = specs[2].scenario["mission"]
    assert m["start_utc"].startswith("2025-06-03T00:00:00")
    assert m["end_utc"].startswith("2025-06-10T00:00:00")  # tiny spans a week
    assert isinstance(points(c)[0]["mission.start_utc"], datetime)
    assert points(c)[0]["mission.start_utc"].tzinfo == UTC


def test_run_ids_hash_what_a_run_depends_on(tmp_path):
    """Same point, same id; a setting the kind does not read leaves the id alone."""
    from services.campaign import build_specs

    body = '''
[settings]
solver = "greedy"
{extra}
[[axis]]
path = "prior.depth_m"
values = [8.0, 12.0]
'''

    def ids(extra: str) -> list[str]:
        c = load_campaign(write(tmp_path, body.format(extra=extra)))
        return [s.run_id for s in build_specs(c, points(c))]

    base = ids("")
    assert len(set(base)) == 2
    assert ids("") == base
    assert ids("wall_s = 99.0") == base          # a plan does not read wall_s
    assert ids("time_limit_s = 3.0") != base


@pytest.mark.parametrize("body, where, says", [
    ('[[axis]]\npath = "prior.depht_m"\nvalues = [1.0]\n', "axis[0].path",
     "'prior.depht_m' is not a field of the scenario tiny.toml: prior has no field 'depht_m'"),
    ('[[axis]]\npath = "run.solverz"\nvalues = ["greedy"]\n', "axis[0].path",
     "unknown run setting"),
    ('[[axis]]\npath = "prior.depth_m"\nvalues = []\n', "axis[0].values", "empty"),
    ('[[axis]]\npath = "prior.depth_m"\nrange = { start = 5.0, stop = 1.0, step = 1.0 }\n',
     "axis[0].range", "empty"),
    ('[[axis]]\npath = "prior.depth_m"\nvalues = [8.0, "deep"]\n', "axis[0].values[1]",
     "prior.depth_m"),
    ('[[axis]]\npath = "mission.n_divisions"\nvalues = [2.5]\n', "axis[0].values[0]",
     "mission.n_divisions"),
    ('[[axis]]\npath = "run.time_limit_s"\nvalues = ["long"]\n', "axis[0].values[0]",
     "run.time_limit_s"),
    ('[[axis]]\npath = "run.faults"\nvalues = ["x.toml"]\n', "axis[0].path",
     "does not read 'run.faults'"),
    ('', "axis", "no [[axis]] tables"),
    ('record = ["valu"]\n[[axis]]\npath = "run.seed"\nvalues = [0]\n', "record[0]",
     "unknown figure 'valu'"),
    ('colour = "red"\n[[axis]]\npath = "run.seed"\nvalues = [0]\n', "colour", "unknown key"),
])
def test_bad_campaign_files(tmp_path, body, where, says):
    """Each mistake is one message naming the file and the field."""
    path = write(tmp_path, body)
    with pytest.raises(CampaignError) as info:
        load_campaign(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: {where}:"), msg
    assert says in msg, msg
    assert len(msg.splitlines()) == 1, msg


def test_bad_base_scenario_is_named(tmp_path):
    """A missing base scenario names the campaign file and its scenario field."""
    path = write(tmp_path, '[[axis]]\npath = "run.seed"\nvalues = [0]\n',
                 head='schema_version = 1\nname = "t"\nscenario = "nope.toml"\n')
    with pytest.raises(CampaignError, match=r"c\.toml: scenario: expected an existing file"):
        load_campaign(path)


@pytest.mark.parametrize("name, runs, kind", [
    ("depth_sensitivity", 24, "plan"), ("launch_window", 45, "plan"),
    ("threshold_sensitivity", 20, "plan"), ("fault_mc_tiny", 100, "mission"),
    ("fault_mc_reference", 100, "mission")])
def test_built_in_campaigns_load(name, runs, kind):
    """Every built-in campaign file is valid and has the runs its comment promises."""
    from services.campaign import plan_specs

    c = load_campaign(helpers.SCENARIOS / "campaigns" / f"{name}.toml")
    specs = plan_specs(c)
    assert c.run == kind and len(specs) == runs
    assert len({s.run_id for s in specs}) == runs
