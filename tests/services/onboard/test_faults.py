"""Fault scripts (schema, resolution) and the injectors (rover faults, faulty link, bad payloads)."""

from __future__ import annotations

from pathlib import Path

import pytest

from schemas.faults import ROVER_FAULT_KINDS, load_fault_script, parse_fault_script
from schemas.messages import MessageError, decode
from services.onboard.faults import (
    FaultyLink,
    RoverFaults,
    kill_schedule,
    load_faults,
    malformed_payloads,
    resolve_faults,
)

ROOT = Path(__file__).resolve().parents[3]
STANDARD = ROOT / "scenarios" / "faults" / "standard.toml"
NONE = ROOT / "scenarios" / "faults" / "none.toml"


def _script(*faults: dict):
    return parse_fault_script({"fault": list(faults)}, "test.toml")


def test_standard_script_has_every_fault_kind_once():
    """The standard script injects every kind of fault one rover can have."""
    script = load_fault_script(STANDARD)
    assert sorted(f.kind for f in script.fault) == sorted(ROVER_FAULT_KINDS)


def test_none_script_is_empty():
    """The none script injects nothing."""
    assert load_fault_script(NONE).fault == []


@pytest.mark.parametrize("fault, field", [
    ({"kind": "stuck", "at_s": 1.0}, "fault[0]"),
    ({"kind": "drop", "at_s": 1.0, "at_frac": 0.1, "duration_s": 1.0, "probability": 0.5},
     "at_s"),
    ({"kind": "drop", "at_s": 1.0, "duration_s": 1.0, "probability": 1.5}, "probability"),
    ({"kind": "drop", "at_s": 1.0, "probability": 0.5}, "duration"),
    ({"kind": "rover_slow", "at_s": 1.0, "duration_s": 5.0, "speed_factor": 1.0}, "speed_factor"),
    ({"kind": "blackout", "at_s": -1.0, "duration_s": 5.0}, "at_s"),
    ({"kind": "blackout", "at_s": 1.0, "duration_s": 5.0, "colour": "red"}, "colour"),
    ({"kind": "malformed", "at_s": 1.0, "variants": ["gibberish"]}, "variants"),
    ({"kind": "clock_jump", "at_s": 1.0, "jump_s": 0.0}, "jump_s"),
    ({"kind": "delay", "at_s": "noon", "duration_s": 5.0, "delay_s": 3.0}, "at_s"),
])
def test_invalid_fault_is_refused_naming_file_and_field(fault, field):
    """A bad fault table is refused with the file and the field in the message."""
    with pytest.raises(ValueError, match="test.toml") as exc:
        _script(fault)
    assert field in str(exc.value)


def test_unreadable_and_non_toml_files(tmp_path):
    """A missing file and a file that is not TOML are refused naming the file."""
    with pytest.raises(ValueError, match="cannot read"):
        load_fault_script(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[[fault]\nkind = ")
    with pytest.raises(ValueError, match="bad.toml: not valid TOML"):
        load_fault_script(bad)


def test_resolve_scales_fractions_and_sorts():
    """Fractions of the mission become seconds; faults come out sorted by start."""
    script = _script({"kind": "blackout", "at_frac": 0.5, "duration_frac": 0.1},
                     {"kind": "scheduler_kill", "at_s": 100.0, "down_s": 50.0,
                      "restart_delay_s": 5.0},
                     {"kind": "clock_jump", "at_frac": 0.25, "jump_s": -60.0})
    faults = resolve_faults(script, 1000.0)
    assert [f.kind for f in faults] == ["scheduler_kill", "clock_jump", "blackout"]
    assert (faults[2].start_s, faults[2].end_s) == pytest.approx((500.0, 600.0))
    assert faults[1].start_s == faults[1].end_s == pytest.approx(250.0)
    assert kill_schedule(faults) == [(100.0, 155.0)]  # down, then the boot
    with pytest.raises(ValueError, match="mission_length_s"):
        resolve_faults(script, 0.0)


def test_rover_faults_answer_by_mission_time():
    """Stuck, slow, burst and clock jump apply inside their windows only; bad payloads once."""
    faults = resolve_faults(_script(
        {"kind": "rover_stuck", "at_s": 10.0, "duration_s": 5.0},
        {"kind": "rover_slow", "at_s": 20.0, "duration_s": 5.0, "speed_factor": 0.25},
        {"kind": "reject_burst", "at_s": 30.0, "duration_s": 5.0, "reason": "exposure"},
        {"kind": "clock_jump", "at_s": 40.0, "jump_s": 3600.0},
        {"kind": "malformed", "at_s": 50.0}), 100.0)
    rf = RoverFaults(faults)
    assert rf.stuck_until_s(9.9) is None and rf.stuck_until_s(12.0) == 15.0
    assert rf.speed_factor(19.0) == 1.0 and rf.speed_factor(21.0) == 0.25
    assert rf.forced_rejection(29.0) is None and rf.forced_rejection(31.0) == "exposure"
    assert rf.clock_offset_s(39.0) == 0.0 and rf.clock_offset_s(99.0) == 3600.0
    assert rf.malformed_due(49.0) == []
    assert len(rf.malformed_due(50.0)) == 1 and rf.malformed_due(60.0) == []


def test_count_limited_burst_rejects_the_next_n_images_only():
    """`images = 2`: nothing before at_s, then exactly two rejections, then none, however late."""
    faults = resolve_faults(_script(
        {"kind": "reject_burst", "at_s": 30.0, "images": 2, "reason": "blur"}), 100.0)
    assert faults[0].end_s == 100.0  # lasts until used up (or the mission ends)
    rf = RoverFaults(faults)
    assert rf.forced_rejection(29.0) is None
    assert [rf.forced_rejection(t) for t in (31.0, 80.0, 81.0, 99.0)] == ["blur", "blur", None, None]


@pytest.mark.parametrize("extent", [{}, {"images": 2, "duration_s": 5.0},
                                    {"images": 0}, {"duration_frac": 0.1, "duration_s": 5.0}])
def test_reject_burst_needs_exactly_one_extent(extent):
    """A burst is a window or a count, never both or neither; a count is positive."""
    with pytest.raises(ValueError):
        _script({"kind": "reject_burst", "at_s": 1.0, **extent})


def _link(*faults: dict, seed: int = 0) -> FaultyLink:
    return FaultyLink(resolve_faults(_script(*faults), 1000.0), seed=seed)


def test_link_passes_everything_without_faults():
    """No fault: each item arrives at once, in order, once."""
    link = _link()
    assert [x for i in range(10) for x in link.offer(float(i), i)] == list(range(10))


def test_link_blackout_and_drop_lose_items_only_inside_the_window():
    """A blackout drops everything in its window; nothing outside it."""
    link = _link({"kind": "blackout", "at_s": 10.0, "duration_s": 10.0})
    got = [x for t in range(30) for x in link.offer(float(t), t)]
    assert got == [t for t in range(30) if not 10 <= t < 20]
    assert link.counts["blacked_out"] == 10
    drop = _link({"kind": "drop", "at_s": 0.0, "duration_s": 100.0, "probability": 0.5}, seed=3)
    kept = [x for t in range(200) for x in drop.offer(t / 2, t)]
    assert 50 < len(kept) < 150 and kept == sorted(kept)
    assert drop.counts["dropped"] == 200 - len(kept)


def test_link_duplicate_delay_reorder():
    """Duplicates arrive twice; delayed items arrive delay_s later; reordering loses nothing."""
    dup = _link({"kind": "duplicate", "at_s": 0.0, "duration_s": 10.0, "probability": 1.0})
    assert dup.offer(1.0, "a") == ["a", "a"]
    delay = _link({"kind": "delay", "at_s": 0.0, "duration_s": 10.0, "delay_s": 5.0})
    assert delay.offer(1.0, "a") == [] and delay.in_flight == 1
    assert delay.pump(5.9) == [] and delay.pump(6.0) == ["a"]
    reo = _link({"kind": "reorder", "at_s": 0.0, "duration_s": 100.0, "window": 4}, seed=1)
    got = [x for i in range(8) for x in reo.offer(float(i), i)]
    assert sorted(got) == list(range(8)) and got != list(range(8))
    held = _link({"kind": "reorder", "at_s": 0.0, "duration_s": 2.0, "window": 10})
    assert held.offer(0.0, 1) == [] and held.offer(1.0, 2) == []
    assert sorted(held.pump(3.0)) == [1, 2]  # released when the fault ends


@pytest.mark.parametrize("variant, field", [
    ("not_json", "<payload>"), ("wrong_version", "schema_version"), ("wrong_types", "seq"),
    ("huge", "<payload>"),
])
def test_malformed_payloads_fail_decoding_with_a_named_field(variant, field):
    """Each bad-payload variant is refused by the wire decoder, naming the field."""
    good = {"schema_version": 1, "sender": "r1", "seq": 0, "stamp_utc": "2025-01-01T00:00:00Z",
            "t_s": 5.0, "site": "S0", "mode": "idle", "battery_soc": 1.0}
    decode("state", malformed_payloads("wrong_version", good).replace(b"999", b"1"))  # control
    with pytest.raises(MessageError) as exc:
        decode("state", malformed_payloads(variant, good, huge_bytes=1_100_000))
    assert exc.value.field == field


def test_load_faults_none_is_empty():
    """No script path means no faults."""
    script, faults = load_faults(None, 100.0)
    assert script.fault == [] and faults == []


# ----- a whole mission under each fault ------------------------------------------------------
#
# Each fault alone, strong and long enough to meet traffic, on the tiny scenario compressed to a
# few wall seconds: the mission finishes, every image report with an accepted patch in the
# rover's own log is in the scheduler's journal as accepted, every plan version the scheduler
# journaled passes planner.feasibility.check_plan, and the fault visibly did something.

import tomli_w  # noqa: E402

from services.missions.mission import MissionSettings, run_once  # noqa: E402
from services.pipeline.team import load_mission_instance  # noqa: E402

TINY = ROOT / "scenarios" / "tiny.toml"

FAULT_CASES = {
    "scheduler_kill": ({"at_frac": 0.3, "down_frac": 0.1}, ("restarts", "plans_after_restart")),
    "rover_stuck": ({"at_frac": 0.02, "duration_frac": 0.2}, ("stuck_states",)),
    "rover_slow": ({"at_frac": 0.0, "duration_frac": 0.9, "speed_factor": 0.3},
                   ("driving_states",)),
    "reject_burst": ({"at_frac": 0.0, "duration_frac": 0.6, "reason": "blur"},
                     ("patches_rejected",)),
    "drop": ({"at_frac": 0.0, "duration_frac": 0.9, "probability": 0.4},
             ("up_dropped", "down_dropped")),
    "duplicate": ({"at_frac": 0.0, "duration_frac": 0.9, "probability": 0.5},
                  ("up_duplicated", "journal_duplicates")),
    "reorder": ({"at_frac": 0.0, "duration_frac": 0.9, "window": 4}, ("up_reordered",)),
    "delay": ({"at_frac": 0.0, "duration_frac": 0.9, "delay_s": 20000.0}, ("up_delayed",)),
    "malformed": ({"at_frac": 0.1, "count": 2}, ("journal_rejected",)),
    "blackout": ({"at_frac": 0.2, "duration_frac": 0.3}, ("up_blacked_out",)),
    "clock_jump": ({"at_frac": 0.3, "jump_s": 3600.0}, ("reports_shifted",)),
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """The tiny scenario's instance, and the child processes' arguments to load it."""
    from planner.problem import save_instance

    inst = load_mission_instance(TINY, None)
    npz = save_instance(inst, tmp_path_factory.mktemp("tiny") / "tiny.npz")
    return inst, ["--instance", str(npz)]


def test_every_fault_kind_has_a_mission_test():
    """No single-rover fault kind goes without its mission test (team kinds: test_mission_team)."""
    assert sorted(FAULT_CASES) == sorted(ROVER_FAULT_KINDS)


@pytest.mark.parametrize("kind", sorted(FAULT_CASES))
def test_mission_survives_fault(kind, tiny, tmp_path):
    """Under the fault the mission finishes, loses no accepted image, publishes only valid plans."""
    params, evidence = FAULT_CASES[kind]
    script = tmp_path / f"{kind}.toml"
    script.write_text(tomli_w.dumps({"schema_version": 1, "seed": 3,
                                     "fault": [{"kind": kind, **params}]}))
    inst, inst_args = tiny
    settings = MissionSettings(scenario=TINY, faults=script, target_wall_s=3.0, seed=1,
                               solver="greedy")  # the cheapest re-optimisation on 2 shared cores
    run = run_once(settings, inst, inst_args, tmp_path / "run", script, kind, lambda _m: None)
    assert run.finished, run.notes
    assert run.unacked_at_end == 0
    assert run.images_taken > 0
    assert run.accepted_images_lost == 0
    assert run.journal_image_reports >= run.images_with_accepted
    assert run.plans_published >= 1 and run.replans >= 0
    assert run.plans_failing_check == 0, run.plan_check_problems
    assert run.exit_codes["rover"] == [0]
    expected_sched = [-9, 0] if kind == "scheduler_kill" else [0]
    assert run.exit_codes["scheduler"] == expected_sched
    (fault,) = run.faults
    assert fault["survived"]
    assert sum(fault["effect"][k] for k in evidence) > 0, fault["effect"]
