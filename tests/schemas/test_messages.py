"""Wire messages: round trips, strictness, and decode errors that name the field and reason."""

from __future__ import annotations

import json

import pytest

from schemas import messages as m


def _state(**kw):
    fields = dict(sender="r1", seq=7, t_s=12.5, site="S0", mode="idle", battery_soc=0.8)
    fields.update(kw)
    return m.RoverState(**fields)


def _image(**kw):
    fields = dict(sender="r1", seq=8, image_id="img-1", t_s=13.0, site="S0", pan_deg=10.0,
                  tilt_deg=-20.0,
                  patches=[m.PatchResult(patch=3, accepted=True,
                                         ratings_deg={"view_h_deg": 12, "incidence_deg": 40}),
                           m.PatchResult(patch=4, accepted=False, reason="blur")])
    fields.update(kw)
    return m.ImageReport(**fields)


ALL = [
    ("state", _state()),
    ("image", _image()),
    ("cmd", m.Command(sender="ground", seq=1, action="set_constraints",
                      constraints=m.Constraints(max_total_distance_m=100.0,
                                                exclude_sites=["S2"]))),
    ("coverage", m.Coverage(sender="sch", seq=1, t_s=3.0, plan_version=2,
                            patches=[m.PatchCoverage(patch=0, views=2, score=1.0)],
                            model_value_pct=50.0, model_value_if_plan_completes_pct=80.0)),
    ("event", m.Event(sender="sch", seq=2, kind="replan", text="x",
                      refs={"latency_s": 0.01, "version": 3})),
    ("status", m.Status(sender="sch", seq=3, rover="r1", health="ok", t_s=0.0, plan_version=0,
                        queue_depth=0, counters=m.Counters(accepted=1))),
    ("ack", m.Ack(sender="sch", seq=4, highest_seq={"r1": 9}, seqs={"r1": [8, 9]})),
    ("clock", m.Clock(sender="mission", seq=5, t_s=100.0, rate=60.0)),
]


@pytest.mark.parametrize(("kind", "msg"), ALL, ids=[k for k, _ in ALL])
def test_round_trip(kind, msg):
    """Every model decodes back to an equal message from its own JSON."""
    assert m.decode(kind, m.encode(msg)) == msg


def _raw(msg) -> dict:
    return json.loads(m.encode(msg))


@pytest.mark.parametrize(("payload", "field", "words"), [
    (b"not json{", "<payload>", "not JSON"),
    (b"\xff\xfe", "<payload>", "not UTF-8"),
    (b"[1, 2]", "<payload>", "JSON object"),
    (b"{}", "schema_version", "missing"),
    (json.dumps({**_raw(_state()), "schema_version": 2}).encode(), "schema_version", "expected 1"),
    (json.dumps({**_raw(_state()), "battery_soc": "full"}).encode(), "battery_soc", "number"),
    (json.dumps({**_raw(_state()), "battery_soc": 1.5}).encode(), "battery_soc", "less than"),
    (json.dumps({**_raw(_state()), "mode": "flying"}).encode(), "mode", "driving"),
    (json.dumps({**_raw(_state()), "seq": "7"}).encode(), "seq", "integer"),
    (json.dumps({**_raw(_state()), "extra": 1}).encode(), "extra", "not permitted"),
    (json.dumps({k: v for k, v in _raw(_state()).items() if k != "sender"}).encode(),
     "sender", "required"),
    (json.dumps({**_raw(_state()), "stamp_utc": "yesterday"}).encode(), "stamp_utc", "datetime"),
    (json.dumps({**_raw(_state()), "stamp_utc": "2025-01-01T00:00:00"}).encode(),
     "stamp_utc", "timezone"),
])
def test_decode_errors_name_field_and_reason(payload, field, words):
    """Malformed payloads raise MessageError naming the field and why."""
    with pytest.raises(m.MessageError) as err:
        m.decode("state", payload)
    assert err.value.field == field
    assert words.lower() in err.value.reason.lower(), err.value.reason
    assert field in str(err.value)


def test_coverage_objective_is_one_of_the_two():
    """A coverage report without ``objective`` (a sender of before it) is OPTWIND's; an
    unknown one is refused, naming the field and the two it may be."""
    raw = _raw(ALL[3][1])
    assert raw.pop("objective") == "optwind"
    assert m.decode("coverage", json.dumps(raw)).objective == "optwind"
    with pytest.raises(m.MessageError) as err:
        m.decode("coverage", json.dumps({**raw, "objective": "points"}))
    assert err.value.field == "objective"
    assert "optwind" in err.value.reason and "model" in err.value.reason


def test_nested_field_path():
    """An error inside a list names the full dotted path."""
    raw = _raw(_image())
    raw["patches"][1]["reason"] = "rain"
    with pytest.raises(m.MessageError) as err:
        m.decode("image", json.dumps(raw))
    assert err.value.field == "patches.1.reason"


def test_rejected_patch_needs_reason():
    """A rejected patch without a reason, or an accepted one with one, is invalid."""
    with pytest.raises(ValueError, match="needs a reason"):
        m.PatchResult(patch=1, accepted=False)
    with pytest.raises(ValueError, match="must not carry"):
        m.PatchResult(patch=1, accepted=True, reason="blur")


def test_oversize_refused_before_parsing():
    """A payload above the limit is refused with its size and the limit."""
    big = m.encode(_image(image_id="x" * 100))
    with pytest.raises(m.MessageError, match="exceeds the limit of 50 bytes"):
        m.decode("image", big, max_bytes=50)


def test_state_needs_a_place():
    """A RoverState with neither site nor position is refused."""
    with pytest.raises(ValueError, match="site or position_m"):
        _state(site=None)
    assert _state(site=None, position_m=(1.0, 2.0, 0.0)).position_m == (1.0, 2.0, 0.0)


def test_command_constraints_only_with_set_constraints():
    """set_constraints needs constraints; other actions take none."""
    with pytest.raises(ValueError, match="needs constraints"):
        m.Command(sender="g", seq=1, action="set_constraints")
    with pytest.raises(ValueError, match="takes no constraints"):
        m.Command(sender="g", seq=1, action="pause", constraints=m.Constraints())


@pytest.mark.parametrize("fields, match", [
    ({"action": "tune_match"}, "needs match_shift"),
    ({"action": "replan", "match_shift": 0.5}, "takes no match_shift"),
    ({"action": "tune_match", "match_shift": 5.5}, "less than or equal to 5"),
    ({"action": "tune_match", "match_shift": float("nan")}, "finite number"),
    ({"action": "replan", "match_view_angle_scale_deg": 30.0}, "takes no match_shift"),
    ({"action": "tune_match", "match_shift": 0.1, "match_view_angle_scale_deg": 0.0},
     "greater than or equal to 1"),
])
def test_tune_match_needs_a_shift_within_bounds_and_only_it_takes_one(fields, match):
    with pytest.raises(ValueError, match=match):
        m.Command(sender="g", seq=1, **fields)
    ok = m.Command(sender="g", seq=1, action="tune_match", match_shift=-0.59)
    assert m.decode("cmd", m.encode(ok)).match_shift == -0.59


def test_unknown_kind():
    """decode of an unknown kind says which kinds exist."""
    with pytest.raises(ValueError, match="unknown message kind"):
        m.decode("weather", b"{}")


def test_header_of_invalid_payloads():
    """header_of recovers sender and seq where it can, None where it cannot."""
    assert m.header_of(b'{"sender": "r1", "seq": 4, "mode": 1}') == ("r1", 4)
    assert m.header_of(b"garbage") == (None, None)
    assert m.header_of(b'{"sender": 5, "seq": true}') == (None, None)


def test_json_schemas_cover_every_model():
    """json_schemas exports a schema for every wire kind."""
    schemas = m.json_schemas()
    for kind in ("state", "image", "cmd", "coverage", "event", "status", "ack", "clock"):
        assert schemas[kind]["type"] == "object"
        assert "schema_version" in schemas[kind]["properties"]


def test_schemas_command_writes_every_kind(tmp_path):
    """``skylight schemas --out DIR`` writes a valid JSON Schema per message kind."""
    from services.commands.cli import main

    assert main(["schemas", "--out", str(tmp_path)]) == 0
    names = sorted(p.name for p in tmp_path.iterdir())
    for kind in ("ack", "clock", "cmd", "coverage", "event", "image", "plan", "state", "status"):
        assert f"{kind}.schema.json" in names
        schema = json.loads((tmp_path / f"{kind}.schema.json").read_text())
        assert schema["properties"]["schema_version"]
