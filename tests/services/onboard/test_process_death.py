"""Processes that end together: the children of `skylight mission` and of the scheduler die
with their parent, however it dies (SIGKILL included), as a user would see it in ``ps``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[3]
TINY = ROOT / "scenarios" / "tiny.toml"

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")


def _descendants(pid: int) -> dict[int, str]:
    """Live (not zombie) descendants of ``pid`` from ``/proc``: pid -> command line."""
    children: dict[int, list[int]] = {}
    cmd: dict[int, str] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmdline = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        state, ppid = stat.rsplit(")", 1)[1].split()[:2]
        if state != "Z":
            children.setdefault(int(ppid), []).append(int(d.name))
            cmd[int(d.name)] = cmdline
    out, todo = {}, [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out[c] = cmd[c]
            todo.append(c)
    return out


def _alive(pids) -> dict[int, str]:
    out = {}
    for p in pids:
        try:
            stat = Path(f"/proc/{p}/stat").read_text()
        except OSError:
            continue
        if stat.rsplit(")", 1)[1].split()[0] != "Z":
            out[p] = stat.split()[1]
    return out


def _outlivers(kids: dict[int, str]) -> dict[int, str]:
    """Each live one of ``kids``: its command line, state, parent and signal masks (why a
    SIGTERM did not end it)."""
    out = {}
    for p in _alive(kids):
        try:
            status = Path(f"/proc/{p}/status").read_text().splitlines()
        except OSError:
            continue
        fields = [ln for ln in status if ln.split(":")[0] in ("State", "PPid", "SigBlk",
                                                               "SigIgn", "SigCgt")]
        out[p] = f"{kids.get(p, '?')[:160]} | " + "; ".join(fields)
    return out


def test_sigkill_of_the_mission_takes_its_children_with_it(tmp_path):
    """SIGKILL `skylight mission` mid-run: its scheduler, rover, the scheduler's re-optimisation
    process and multiprocessing's resource tracker all end within seconds."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "services.commands.cli", "mission", str(TINY),
                             "--wall-s", "60", "--solver", "greedy", "--time-limit", "1",
                             "--report", str(tmp_path)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kids: dict[int, str] = {}
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # the clock runs: every process is up
            if "mission clock running" in line:
                break
        else:
            pytest.fail(f"the mission never started (exit {proc.wait()})")
        deadline = time.monotonic() + 20
        kids = _descendants(proc.pid)
        while time.monotonic() < deadline and not any("resource_tracker" in c
                                                       for c in kids.values()):
            time.sleep(0.1)  # the scheduler starts its worker (and tracker) as it comes up
            kids = _descendants(proc.pid)
        names = " | ".join(kids.values())
        for what in (" scheduler ", " rover-sim ", "resource_tracker", "multiprocessing.spawn"):
            assert what in names, f"no {what.strip()} among the mission's children: {names}"
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        # 30 s, not 10: once on a loaded CI machine a child was still there after 10 (which
        # one and in what state, _outlivers says if it happens again)
        deadline = time.monotonic() + 30
        while _alive(kids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _alive(kids), f"outlived the mission: {_outlivers(kids)}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in _alive(kids):  # leave nothing behind, pass or fail
            os.kill(p, signal.SIGKILL)


def test_sigkill_of_the_scheduler_takes_its_worker_and_tracker_with_it(tmp_path):
    """SIGKILL a scheduler on its own: its re-optimisation process and multiprocessing's
    resource tracker end within seconds (the worker is told by the kernel, not by polling)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "services.commands.cli", "scheduler", "--synthetic",
                             "1", "--journal", str(tmp_path / "j.sqlite"), "--listen",
                             "tcp/127.0.0.1:0", "--insecure"], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kids: dict[int, str] = {}
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if " up: " in line:
                break
        else:
            pytest.fail(f"the scheduler never came up (exit {proc.wait()})")
        kids = _descendants(proc.pid)
        names = " | ".join(kids.values())
        assert "resource_tracker" in names and "multiprocessing.spawn" in names, names
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        deadline = time.monotonic() + 10
        while _alive(kids) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(kids), f"outlived the scheduler: {_alive(kids)}"
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in _alive(kids):
            os.kill(p, signal.SIGKILL)


def test_sigterm_stops_the_mission_as_ctrl_c_does(tmp_path):
    """SIGTERM to `skylight mission`: exit 130 like Ctrl-C, the scheduler and the rover
    stopped cleanly (exit 0, their logs say so), nothing left running."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "services.commands.cli", "mission", str(TINY),
                             "--wall-s", "60", "--solver", "greedy", "--time-limit", "1",
                             "--report", str(tmp_path)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    kids: dict[int, str] = {}
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if "mission clock running" in line:
                break
        else:
            pytest.fail(f"the mission never started (exit {proc.wait()})")
        kids = _descendants(proc.pid)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 130
        assert not _alive(kids), f"outlived the mission: {_alive(kids)}"
        assert "scheduler stopped" in (tmp_path / "run" / "scheduler.log").read_text()
        assert "stopping the rover and the scheduler" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        for p in _alive(kids):
            os.kill(p, signal.SIGKILL)
