"""The entry of the scheduler's re-optimisation process, kept light on purpose.

A spawned process imports the module of its target before it runs it, and unpickles its
arguments: for the scheduler's module that is the planner, numpy and OR-Tools, seconds on a
loaded machine. Until the target runs, nothing ties the process to its parent, so a scheduler
SIGKILLed in those seconds would leave an orphan. This module imports only the standard
library and ``services.onboard.signals``; :func:`worker_entry` ties the process to its parent
first, then loads the instance, the objective and the solvers (``services.onboard.scheduler.worker_loop``).
"""

from __future__ import annotations

import pickle
import signal
from typing import Any


def worker_entry(job_pickle: bytes, requests: Any, results: Any, parent_pid: int) -> None:
    """Die with ``parent_pid``, then serve re-optimisation requests until told to stop."""
    from services.onboard.signals import die_with_parent

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    die_with_parent(parent_pid)  # a SIGKILLed scheduler must not leave an orphan solving forever
    # our own parent's instance and objective
    instance, objective = pickle.loads(job_pickle)  # noqa: S301
    from services.onboard.scheduler import worker_loop

    worker_loop(instance, requests, results, objective)
