"""Tests for services.onboard.signals: stop handlers, and children that die with their parent."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from services.onboard.signals import (
    PARENT_PID_ENV,
    child_env,
    die_with_parent_from_env,
    install_stop_handlers,
)

ROOT = Path(__file__).resolve().parents[3]


def test_stop_handlers_set_the_event_and_restore_the_old_ones():
    """SIGTERM sets the stop event while installed; the previous handler is back afterwards."""
    before = signal.getsignal(signal.SIGTERM)
    stop = threading.Event()
    restore = install_stop_handlers(stop)
    try:
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5)
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is before


def test_stop_handlers_off_the_main_thread_do_nothing():
    """From another thread nothing is installed (Python allows handlers only in the main one)."""
    before = signal.getsignal(signal.SIGINT)
    out: list = []
    t = threading.Thread(target=lambda: out.append(install_stop_handlers(threading.Event())))
    t.start()
    t.join()
    out[0]()
    assert signal.getsignal(signal.SIGINT) is before


def test_child_env_marks_this_process_and_the_mark_is_consumed(monkeypatch):
    """The child's mark is this pid; reading it removes it, so grandchildren are not bound."""
    assert child_env({})[PARENT_PID_ENV] == str(os.getpid())
    monkeypatch.delenv(PARENT_PID_ENV, raising=False)
    assert die_with_parent_from_env() is None
    monkeypatch.setenv(PARENT_PID_ENV, "not a pid")
    assert die_with_parent_from_env() is None and PARENT_PID_ENV not in os.environ


def _ends_within(pid: int, seconds: float) -> bool:
    """Whether process ``pid`` is gone (or a zombie) within ``seconds``; SIGKILLed if not."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    os.kill(pid, signal.SIGKILL)
    return False


_GRANDCHILD = """
import sys, time
from services.onboard.signals import die_with_parent_from_env
print(die_with_parent_from_env(), flush=True)
time.sleep(60)
"""
# the middle process starts the marked grandchild, reports its pid, and waits to be SIGKILLed
_MIDDLE = """
import subprocess, sys, time
from services.onboard.signals import child_env
p = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=child_env(),
                     stdout=subprocess.PIPE, text=True)
print(p.pid, p.stdout.readline().strip(), flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_a_marked_child_dies_when_its_parent_is_sigkilled():
    """A child started with child_env() ends within seconds of its parent's SIGKILL."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    middle = subprocess.Popen([sys.executable, "-c", _MIDDLE, _GRANDCHILD], env=env,
                              stdout=subprocess.PIPE, text=True)
    assert middle.stdout is not None
    pid_text, how = middle.stdout.readline().split()
    child = int(pid_text)
    assert how == "prctl"
    middle.kill()
    middle.wait()
    if not _ends_within(child, 5.0):
        pytest.fail("the child outlived its SIGKILLed parent")


def test_sigterm_interrupts_like_ctrl_c_and_is_restored():
    """SIGTERM raises KeyboardInterrupt while installed; the old handler is back afterwards."""
    from services.onboard.signals import interrupt_on_sigterm

    before = signal.getsignal(signal.SIGTERM)
    restore = interrupt_on_sigterm()
    try:
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler runs at the next bytecode; never reached
    finally:
        restore()
    assert signal.getsignal(signal.SIGTERM) is before


# a grandchild whose clean stop hangs: SIGTERM ignored, so only the orphan's deadline ends it
_STUCK_GRANDCHILD = """
import signal, sys, time
from services.onboard.signals import die_with_parent
signal.signal(signal.SIGTERM, signal.SIG_IGN)
print(die_with_parent(int(sys.argv[1]), grace_s=1.0), flush=True)
time.sleep(60)
"""
_STUCK_MIDDLE = """
import os, subprocess, sys, time
p = subprocess.Popen([sys.executable, "-c", sys.argv[1], str(os.getpid())],
                     stdout=subprocess.PIPE, text=True)
print(p.pid, p.stdout.readline().strip(), flush=True)
time.sleep(60)
"""


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_an_orphan_whose_clean_stop_hangs_ends_itself_after_its_grace():
    """A child that ignores the SIGTERM its parent's death brings still ends, by itself,
    about ``grace_s`` after the parent's SIGKILL (and not before it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    middle = subprocess.Popen([sys.executable, "-c", _STUCK_MIDDLE, _STUCK_GRANDCHILD],
                              env=env, stdout=subprocess.PIPE, text=True)
    assert middle.stdout is not None
    pid_text, how = middle.stdout.readline().split()
    child = int(pid_text)
    assert how == "prctl"
    time.sleep(1.5)  # more than the grace: the deadline runs only once the parent is gone
    assert Path(f"/proc/{child}").exists()
    middle.kill()
    middle.wait()
    if not _ends_within(child, 8.0):
        pytest.fail("the orphan outlived its grace")
