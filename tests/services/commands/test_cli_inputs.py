"""Every bad command-line input of issue 10 gets one clear message naming the file and field, or
the option, and a non-zero exit; no traceback, no hang, no silent coercion."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from schemas.scenario import ScenarioError, load_scenario
from services.commands.cli import main

ROOT = Path(__file__).resolve().parents[3]
TINY = (ROOT / "scenarios" / "tiny.toml").read_text()


def _cli(capsys, *argv) -> tuple[int, str]:
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refuses an option with exit 2
        code = int(exc.code or 0)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    return code, err


def _scenario(tmp_path, old: str, new: str) -> Path:
    assert re.search(old, TINY, flags=re.M), old
    path = tmp_path / "bad.toml"
    path.write_text(re.sub(old, new, TINY, count=1, flags=re.M))
    return path


@pytest.mark.parametrize(("old", "new", "words"), [
    (r"^radius_m = 25.0", 'radius_m = "25"', "prior.radius_m: Input should be a valid number"),
    (r"^floor = false", 'floor = "no"', "prior.floor: Input should be a valid boolean"),
    (r"^n_divisions = 3", "n_divisions = 9223372036854775807", "mission.n_divisions"),
    (r"^n_divisions = 3", "n_divisions = 1000000000", "mission.n_divisions"),
    (r"^n_divisions = 3", "n_divisions = 1e9", "mission.n_divisions: Input should be a valid int"),
    (r"^n_divisions = 3", "division_length_s = 1.0", "at most 5000 divisions"),
    (r'^end_utc = "2025-06-08T00:00:00Z"', 'end_utc = "9999-12-31T00:00:00Z"',
     "a mission of at most 100 years"),
    (r'^end_utc = .*\nn_divisions = 3',
     'end_utc = "2099-12-31T00:00:00Z"\ndivision_length_s = 1.0', "at most 5000 divisions"),
    (r"^size_m = 4.0", "size_m = 1e-4", "patches.size_m"),
    (r"^spacing_m = 30.0", "spacing_m = 1e-4", "at most 2000 sites"),
    (r"^single = 0.5", "single = nan", "scores.single: expected a finite number, got nan"),
    (r"^pair_total = 1.0", "pair_total = 1.0\nlabel_weights = { wall = nan }",
     "scores.label_weights.wall: expected a finite number, got nan"),
    (r"^speed_m_per_s = 0.05", "speed_m_per_s = inf", "rover.speed_m_per_s: expected a finite"),
    (r"^radius_m = 25.0\ndepth_m = 10.0", "radius_m = 25.0\ndepth_m = nan", "prior.depth_m"),
])
def test_scenario_values_refused_strictly(tmp_path, old, new, words):
    """Coercions, NaN and sizes that would exhaust memory or time are refused naming the
    file and the field."""
    path = _scenario(tmp_path, old, new)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    assert str(path) in str(err.value) and words in str(err.value), str(err.value)


def test_nan_in_an_outline_refused(tmp_path):
    """A NaN vertex in an outline is refused before any geometry (it was a GEOS error)."""
    path = _scenario(tmp_path, r'^kind = "cylinder"\nradius_m = 25.0',
                     'kind = "outline"\noutline_xy_m = [[0.0, 0.0], [30.0, nan], [0.0, 30.0]]')
    with pytest.raises(ScenarioError, match=r"prior\.outline_xy_m\.1\.1: expected a finite"):
        load_scenario(path)


@pytest.mark.parametrize("content", [b"\x00\x01\x02binary" * 100, b"\xff\xfe\xfd not utf-8",
                                     b"x = " + b"[" * 100_000 + b"]" * 100_000])
def test_binary_undecodable_and_deep_files_name_the_file(tmp_path, capsys, content):
    """A binary, non-UTF-8 or 100,000-deep scenario file is refused naming the file."""
    path = tmp_path / "scenario.toml"
    path.write_bytes(content)
    code, err = _cli(capsys, "prepare", path)
    assert code == 2 and str(path) in err


def test_deep_fault_script_refused(tmp_path):
    """A fault script nested 100,000 deep is refused naming the file, not a RecursionError."""
    from schemas.faults import load_fault_script

    path = tmp_path / "faults.toml"
    path.write_bytes(b"x = " + b"[" * 100_000 + b"]" * 100_000)
    with pytest.raises(ValueError, match=re.escape(str(path))):
        load_fault_script(path)


def test_deep_json_report_input_refused(tmp_path, capsys):
    """``skylight report`` on a JSON file nested 200,000 deep names the file."""
    src = tmp_path / "plan.json"
    src.write_bytes(b"[" * 200_000 + b"]" * 200_000)
    code, err = _cli(capsys, "report", src, "--out", tmp_path / "out")
    assert code == 2 and str(src) in err


@pytest.mark.parametrize("argv", [
    ["mission", "scenarios/tiny.toml", "--wall-s", "inf"],
    ["mission", "scenarios/tiny.toml", "--wall-s", "nan"],
    ["mission", "scenarios/tiny.toml", "--rate", "-1"],
    ["ground", "scenarios/tiny.toml", "--duration", "nan"],
    ["cmd", "pause", "--timeout", "nan"],
    ["cmd", "pause", "--timeout", "inf"],
    ["cmd", "set_constraints", "--max-total-distance-m", "nan"],
    ["scheduler", "--synthetic", "1", "--journal", "j.sqlite", "--reoptimise-time", "nan"],
    ["scheduler", "--synthetic", "1", "--journal", "j.sqlite", "--queue-size", "0"],
    ["rover-sim", "scenarios/tiny.toml", "--reject-rate", "2"],
    ["rover-sim", "scenarios/tiny.toml", "--window", "0"],
    ["plan", "scenarios/tiny.toml", "--time-limit", "nan"],
    ["ground", "scenarios/tiny.toml", "--grpc-port", "70000"],
])
def test_numeric_options_refused_naming_the_option(capsys, argv):
    """NaN, infinite, negative or out-of-range numbers are refused by the option's name."""
    code, err = _cli(capsys, *argv)
    option = [a for a in argv if a.startswith("--")][-1]
    assert code == 2 and f"argument {option}" in err, err


@pytest.mark.parametrize(("argv", "kind"), [
    (["plan", "scenarios/tiny.toml", "--out", "{dir}"], "folder"),
    (["prepare", "scenarios/tiny.toml", "--out", "{dir}"], "folder"),
    (["prepare", "scenarios/tiny.toml", "--cache-dir", "{file}"], "file"),
    (["scheduler", "--synthetic", "1", "--journal", "{dir}"], "folder"),
    (["rover-sim", "scenarios/tiny.toml", "--outbox", "{dir}"], "folder"),
    (["mission", "scenarios/tiny.toml", "--report", "{file}"], "file"),
    (["ground", "scenarios/tiny.toml", "--message-log", "{dir}"], "folder"),
    (["plan", "scenarios/tiny.toml", "--out", "{file}/inside.json"], "file"),
])
def test_output_path_of_the_wrong_kind_refused(tmp_path, capsys, argv, kind):
    """An existing folder where a file is written, or a file where a folder is, is refused
    naming the option and the path."""
    folder = tmp_path / "existing"
    folder.mkdir()
    file = tmp_path / "existing.txt"
    file.write_text("x")
    argv = [a.format(dir=folder, file=file) for a in argv]
    code, err = _cli(capsys, *argv)
    option = [a for a in argv if a.startswith("--")][-1]
    assert code == 2 and f"argument {option}" in err and f"is a {kind}" in err, err


def test_scheduler_refuses_an_empty_journal_and_takes_new(tmp_path, capsys):
    """``skylight scheduler`` on an empty journal file says what to do (--new) and exits 2."""
    journal = tmp_path / "j.sqlite"
    journal.write_bytes(b"")
    code, err = _cli(capsys, "scheduler", "--synthetic", "1", "--journal", journal, "--quiet",
                     "--insecure")
    assert code == 2 and str(journal) in err and "--new" in err


def test_inf_allowed_where_it_means_no_cap(tmp_path):
    """``inf`` stays valid for the distance caps, where it means no cap."""
    path = _scenario(tmp_path, r"^max_distance_per_division_m = 80.0",
                     "max_distance_per_division_m = inf")
    assert load_scenario(path).rover.max_distance_per_division_m == float("inf")
