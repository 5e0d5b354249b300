"""The package installs and runs outside the checkout: a wheel into a clean venv runs the demo."""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _uv() -> str:
    exe = shutil.which("uv", path=str(Path(sys.executable).parent)) or shutil.which("uv")
    if exe is None:
        pytest.fail("uv is not installed; `make` installs it into .venv from uv.lock")
    return exe


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel `uv build` makes of this checkout."""
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([_uv(), "build", "--wheel", "--out-dir", str(out), "-q", str(ROOT)],
                   check=True, timeout=600)
    (whl,) = out.glob("skylight-*.whl")
    return whl


def test_the_wheel_carries_the_built_in_inputs(wheel):
    """Scenarios, KML, fault scripts, campaigns, parameters and the OPTW data are in the wheel,
    exactly the files the checkout has under scenarios/."""
    with zipfile.ZipFile(wheel) as z:
        shipped = {n for n in z.namelist() if n.startswith("scenarios/")}
    tracked = subprocess.run(["git", "ls-files", "scenarios"], cwd=ROOT, capture_output=True,
                             text=True, check=True).stdout.split()
    assert set(tracked) <= shipped, sorted(set(tracked) - shipped)[:5]
    for name in ("scenarios/lacus_mortis.toml", "scenarios/kings_bowl.kml",
                 "scenarios/faults/standard.toml", "scenarios/optw/bks.csv",
                 "scenarios/optw/cordeau_pr01_10/pr01.txt"):
        assert name in shipped, name


def test_the_installed_demo_runs_outside_the_checkout(wheel, tmp_path):
    """`pip install` of the wheel (with the locked dependencies) into a fresh venv, then
    `skylight demo` in an empty folder with no PYTHONPATH: it exits 0 and writes its files, and
    the code it ran is the venv's, not the checkout's."""
    uv = _uv()
    req = tmp_path / "requirements.txt"
    subprocess.run([uv, "export", "--project", str(ROOT), "--frozen", "--no-dev",
                    "--no-emit-project", "--format", "requirements-txt", "-q", "-o", str(req)],
                   check=True, timeout=120)
    venv = tmp_path / "venv"
    subprocess.run([uv, "venv", "-q", str(venv), "--python", sys.executable], check=True,
                   timeout=120)
    py = venv / "bin" / "python"
    subprocess.run([uv, "pip", "install", "-q", "--python", str(py), "-r", str(req), str(wheel)],
                   check=True, timeout=900)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    where = subprocess.run([str(py), "-c", "import services, scenarios; "
                            "print(services.__file__); print(scenarios.builtin('tiny.toml'))"],
                           cwd=tmp_path, env=env, capture_output=True, text=True, check=True)
    for line in where.stdout.split():
        assert Path(line).is_relative_to(venv), line
    run = tmp_path / "run"
    run.mkdir()
    proc = subprocess.run([str(venv / "bin" / "skylight"), "demo", "--out", "out/demo"],
                          cwd=run, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for name in ("plan.json", "plan.rrd", "mission.rrd", "mission/mission.json"):
        assert (run / "out" / "demo" / name).is_file(), name
    # the commands it prints at the end work as printed (here with --print-command, no screen)
    views = [line.split("Rerun", 1)[1].split() for line in proc.stdout.splitlines()
             if " in Rerun " in line]
    assert len(views) == 2, proc.stdout[-2000:]
    for argv in views:
        assert argv[-2] == "view", argv
        shown = subprocess.run([*argv[:-1], "--print-command", argv[-1]], cwd=run, env=env,
                               capture_output=True, text=True, timeout=120)
        assert shown.returncode == 0, shown.stderr
        assert shown.stdout.split()[:3] == [str(py), "-m", "rerun_cli"], shown.stdout
