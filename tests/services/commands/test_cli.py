"""The `skylight` command: every subcommand answers --help, start-up stays light, errors are clean."""

import subprocess
import sys

import pytest

from services.commands.cli import COMMANDS, build_parser, main


@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_subcommand_has_help(name, capsys):
    """`skylight NAME --help` prints a usage line and exits 0."""
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    assert "usage: skylight" in capsys.readouterr().out


def test_building_the_parser_imports_no_heavy_library():
    """Subcommands import their heavy dependencies when they run, so `skylight prepare` from
    the cache is not paying for trimesh, OR-Tools, Zenoh or Rerun at start-up."""
    code = ("import sys, services.commands.cli as c; c.build_parser(); "
            "print(','.join(m for m in ('trimesh', 'ortools', 'zenoh', 'rerun', 'scipy', "
            "'spiceypy', 'matplotlib', 'pyvrp', 'embreex') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout.strip()
    assert out == "", f"imported at start-up: {out}"


def test_user_error_is_one_line_without_traceback(tmp_path, capsys):
    """A missing scenario file is reported as `skylight prepare: error: ...` with exit 2."""
    assert main(["prepare", str(tmp_path / "missing.toml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("skylight prepare: error:") and "missing.toml" in err
    assert "Traceback" not in err


def test_parser_lists_every_command():
    """The help lists each registered command."""
    text = build_parser().format_help()
    for name in ("demo", "prepare", "plan", "compare", "bench", "mission", "scheduler", "ground"):
        assert name in text


def test_a_reader_that_goes_away_stops_the_command_quietly(monkeypatch, capsys):
    """`skylight schemas | head -1`: the pipe's reader closes, and the command ends with 141
    (a shell's code for SIGPIPE) and no traceback instead of a BrokenPipeError."""
    import os

    read_fd, write_fd = os.pipe()
    os.close(read_fd)  # the reader has gone
    out = os.fdopen(write_fd, "w", buffering=1)
    monkeypatch.setattr(sys, "stdout", out)
    try:
        assert main(["schemas"]) == 141
    finally:
        monkeypatch.undo()
        out.close()
    assert "Traceback" not in capsys.readouterr().err
