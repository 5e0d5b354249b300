"""Tests of `skylight campaign` as a user runs it: a bad file is one clear message, --dry-run
lists the runs, a prepare campaign writes its table."""

from __future__ import annotations

import helpers

from services.campaign import Progress, read_table
from services.commands.cli import main


def _file(tmp_path, body: str):
    p = tmp_path / "c.toml"
    p.write_text(f'schema_version = 1\nname = "c"\nscenario = "{helpers.TINY}"\n' + body)
    return p


def test_bad_campaign_file_is_one_message(tmp_path, capsys):
    """An unknown axis path: exit 2 and one line naming the file and the field."""
    p = _file(tmp_path, '[[axis]]\npath = "prior.radius"\nvalues = [20.0]\n')
    assert main(["campaign", str(p), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"skylight campaign: error: {p}: axis[0].path: 'prior.radius'")
    assert "radius_m" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out" / "runs").exists()


def test_dry_run_lists_the_runs(tmp_path, capsys):
    """--dry-run prints one line per run (index, run id, values) and runs nothing."""
    p = _file(tmp_path, 'run = "prepare"\n[[axis]]\npath = "mission.n_divisions"\n'
                        'values = [2, 3, 4]\n')
    assert main(["campaign", str(p), "--out", str(tmp_path / "out"), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and lines[1].split()[2] == "mission.n_divisions=3"
    assert len({ln.split()[1] for ln in lines}) == 3


def test_prepare_campaign_table(tmp_path, capsys):
    """A prepare campaign over the number of divisions: nodes = divisions x sites."""
    p = _file(tmp_path, 'run = "prepare"\n[[axis]]\npath = "mission.n_divisions"\n'
                        'values = [2, 3, 4]\n')
    out = tmp_path / "out"
    assert main(["campaign", str(p), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    t = read_table(out / "results.parquet")
    assert t["status"] == ["ok"] * 3
    assert [n // s for n, s in zip(t["n_nodes"], t["n_sites"], strict=True)] == [2, 3, 4]
    assert "3 runs: 0 finished before, 3 done now, 0 failed" in capsys.readouterr().out


def test_progress_line_counts_and_time_left():
    """The bar counts done, failed and remaining, and estimates from this session's runs."""
    p = Progress(total=10, skipped=2)
    assert "estimating time left" in p.line()
    p.done, p.failed = 3, 1
    p.started -= 8.0  # 4 runs in 8 s: 2 s a run, 4 left
    line = p.line()
    assert "5 done, 1 failed, 4 remaining of 10, 2 from before" in line
    assert "~8 s left" in line
