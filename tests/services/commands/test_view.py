"""`skylight view` opens recordings in the viewer of the installed rerun-sdk, and refuses what
is not a recording."""

import subprocess
import sys

import pytest

from services.commands.cli import main
from services.commands.view import RRD_MAGIC, viewer_command


def test_the_viewer_is_the_one_that_ships_with_the_sdk():
    """The command runs rerun_cli with this interpreter, and that viewer is the SDK's release."""
    import rerun

    out = subprocess.run([sys.executable, "-m", "rerun_cli", "--version"], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert out.split()[:2] == ["rerun-cli", rerun.__version__]


def test_print_command_names_the_files(tmp_path, capsys):
    """--print-command prints the argv it would exec: this Python, rerun_cli and the files."""
    rec = tmp_path / "m.rrd"
    rec.write_bytes(RRD_MAGIC + b"\0" * 16)
    assert main(["view", "--print-command", str(rec)]) == 0
    line = capsys.readouterr().out.strip()
    assert line == f"{sys.executable} -m rerun_cli {rec}"
    assert viewer_command([rec], web=True)[3] == "--web-viewer"


@pytest.mark.parametrize("content, message", [
    (None, "no such recording"),
    (b"", "not a Rerun recording"),
    (b'{"schema_version": 1}', "not a Rerun recording"),
])
def test_what_is_not_a_recording_is_refused_by_name(tmp_path, capsys, content, message):
    """A missing, empty or non-Rerun file gets one line naming it, exit 2, no traceback."""
    f = tmp_path / "bad.rrd"
    if content is not None:
        f.write_bytes(content)
    assert main(["view", str(f)]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and message in err and "Traceback" not in err
