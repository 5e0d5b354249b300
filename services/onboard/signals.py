"""How a service stops: SIGINT and SIGTERM set a stop event, and a child dies with its parent.

What every runnable process shares, kept in one place:

- :func:`install_stop_handlers`: SIGINT (Ctrl-C) and SIGTERM set a ``threading.Event`` that
  the service's loop waits on, so it leaves its ``with zenoh.open(...)`` block with journal and
  logs closed; it returns the function that puts the previous handlers back.
- :func:`interrupt_on_sigterm`: for a command that cleans up on Ctrl-C (``skylight
  mission``), SIGTERM raises ``KeyboardInterrupt`` too, so a supervisor's stop is as clean.
- :func:`die_with_parent`: a child of ``skylight mission`` (scheduler, rover, recorder) or of
  the scheduler (its re-optimisation process) must not outlive its parent, however the parent
  ends, SIGKILL included, when no ``finally`` of the parent runs. On Linux the kernel does it:
  ``prctl(PR_SET_PDEATHSIG)`` asks for a signal when the parent dies (SIGTERM, so a service
  still stops cleanly). Elsewhere a daemon thread polls ``os.getppid()``. Either way, a parent
  that died before the child got there (the race between ``fork`` and ``prctl``) is caught by
  comparing ``os.getppid()`` with the parent's pid, and an orphan whose clean stop hangs ends
  itself hard ``ORPHAN_GRACE_S`` seconds after its parent.

A parent marks its children with :func:`child_env` (the ``SKYLIGHT_PARENT_PID`` variable);
``skylight``'s entry point calls :func:`die_with_parent_from_env`, so any subcommand started
that way is bound to its parent, and the variable is consumed there (a grandchild is bound to
its own parent, not to this one).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping

#: Environment variable holding the pid of the parent a child must die with.
PARENT_PID_ENV = "SKYLIGHT_PARENT_PID"
#: ``PR_SET_PDEATHSIG`` from ``<linux/prctl.h>``.
_PR_SET_PDEATHSIG = 1
#: Wall seconds between two looks at the parent (where ``prctl`` is not available, and for
#: the orphan's deadline).
_POLL_S = 0.5
#: Wall seconds an orphan has to stop cleanly after its parent ended before it ends itself
#: hard (``os._exit``): a clean stop can hang where the main thread waits in native code that
#: a signal handler cannot interrupt (a rover simulator outlived its SIGKILLed mission by more
#: than 30 s in a fresh CI run, its SIGTERM caught and its shutdown stuck). Every accepted
#: message is already committed to the journal, so ending hard loses nothing accepted.
ORPHAN_GRACE_S = 10.0
#: The exit status of an orphan ended hard.
ORPHAN_EXIT_STATUS = 70


def install_stop_handlers(stop: threading.Event) -> Callable[[], None]:
    """Have SIGINT and SIGTERM set ``stop``; returns a function that puts the old handlers back.

    Signal handlers can only be installed from the main thread: in any other thread (a test
    running a service in a thread, stopping it through ``stop``) this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    for sig in old:
        signal.signal(sig, lambda *_: stop.set())

    def restore() -> None:
        for sig, handler in old.items():
            signal.signal(sig, handler)
    return restore


def interrupt_on_sigterm() -> Callable[[], None]:
    """Have SIGTERM interrupt the main thread as Ctrl-C does (``KeyboardInterrupt``), so a
    command that cleans up on Ctrl-C (the mission runner stops its children, removes its
    scratch directory) does the same when a supervisor stops it. Returns the restorer; off the
    main thread it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    old = signal.getsignal(signal.SIGTERM)

    def interrupt(*_: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, interrupt)

    def restore() -> None:
        signal.signal(signal.SIGTERM, old)
    return restore


def child_env(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default: this process's) plus the mark that binds a child to this process."""
    out = dict(os.environ if env is None else env)
    out[PARENT_PID_ENV] = str(os.getpid())
    return out


def die_with_parent(parent_pid: int, sig: int = signal.SIGTERM,
                    grace_s: float = ORPHAN_GRACE_S) -> str:
    """Have this process receive ``sig`` when ``parent_pid`` (its parent) ends, and end hard
    (``os._exit(ORPHAN_EXIT_STATUS)``) if it still runs ``grace_s`` seconds after that.

    Returns how ``sig`` comes: ``"prctl"`` (Linux: the kernel sends it) or ``"poll"`` (a
    daemon thread sends it to this process once the parent is gone). If the parent is already
    gone, ``sig`` is sent at once. The same daemon thread keeps the deadline either way.

    With ``prctl``, "the parent" is the thread that started this process: a parent that starts
    children from a thread which exits while the process lives on would kill them early. The
    runner and the scheduler start theirs from the thread that also stops them.
    """
    how = "poll"
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0:
            how = "prctl"
    orphan = os.getppid() != parent_pid  # died before the prctl took hold
    if orphan:
        os.kill(os.getpid(), sig)

    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(_POLL_S)
        if how == "poll" and not orphan:
            os.kill(os.getpid(), sig)
        time.sleep(grace_s)
        os._exit(ORPHAN_EXIT_STATUS)

    threading.Thread(target=watch, name="skylight-parent-watch", daemon=True).start()
    return how


def die_with_parent_from_env(sig: int = signal.SIGTERM) -> str | None:
    """:func:`die_with_parent` if a parent marked this process with :func:`child_env`.

    The mark is removed from ``os.environ`` so this process's own children do not inherit it.
    Returns how (see :func:`die_with_parent`), or None when the process was not marked.
    """
    text = os.environ.pop(PARENT_PID_ENV, None)
    if text is None:
        return None
    try:
        parent_pid = int(text)
    except ValueError:
        return None  # not ours to interpret: run unbound rather than refuse to start
    return die_with_parent(parent_pid, sig)
