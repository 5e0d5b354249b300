"""Where campaign runs execute: a local process pool (the embedded default, no server) or
Ray (a local Ray started here, or an existing cluster by its address). Both take run specs
and yield :class:`~services.campaign.execute.RunOutcome` as runs finish, in any order; the
driver puts the table in point order, so the table is the same on both.

A run that raises inside :func:`~services.campaign.execute.execute` is already a failure
outcome; a worker that dies under a run (killed, out of memory) is turned into one here too.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol

from services.campaign.execute import RunOutcome, execute
from services.campaign.runspec import RunSpec


def _code_modules() -> list[str]:
    """The folders of the packages a cluster's workers import, for Ray's ``py_modules`` (as
    paths: through the Ray Client, module objects fail to pickle in Ray 2.61's uv hook)."""
    import ground
    import planner
    import scenarios
    import schemas
    import services

    return [os.path.dirname(str(m.__file__)) for m in (planner, schemas, services, ground,
                                                      scenarios)]


class Engine(Protocol):
    name: str
    workers: int

    def run(self, specs: list[RunSpec]) -> Iterator[RunOutcome]:
        """Outcomes of ``specs`` as they finish."""
        ...

    def close(self) -> None:
        ...


def _worker_init(parent_pid: int) -> None:
    # a pool worker ends with its driver, even one killed with SIGKILL
    from services.onboard.signals import die_with_parent

    die_with_parent(parent_pid)


def _lost(spec: RunSpec, why: str) -> RunOutcome:
    return RunOutcome(run_id=spec.run_id, index=spec.index, status="failed", error=why)


#: Thread pools of the numeric libraries, sized per worker (as Ray does for its tasks): a
#: pool of N workers each running N-thread BLAS or OpenMP would oversubscribe the cores.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def _threads_per_worker(n: int) -> Iterator[None]:
    """The workers spawned inside get ``n`` threads per numeric library, unless the user set
    them (the driver's own libraries are loaded already and keep theirs)."""
    saved = {k: os.environ.get(k) for k in THREAD_VARS}
    for k in THREAD_VARS:
        os.environ.setdefault(k, str(n))
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@dataclass
class LocalEngine:
    """A pool of ``workers`` processes on this machine (spawned: nothing shared with the
    driver but the spec). ``cache_dir`` is the prepare cache of every run."""

    workers: int
    cache_dir: str | None = None
    name: str = "local"

    def _pool(self, n: int) -> Any:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"),
                                   initializer=_worker_init, initargs=(os.getpid(),))

    def run(self, specs: list[RunSpec]) -> Iterator[RunOutcome]:
        from concurrent.futures import FIRST_COMPLETED, wait
        from concurrent.futures.process import BrokenProcessPool

        threads = max(1, (os.cpu_count() or 1) // self.workers)
        todo = list(specs)
        while todo:
            pool = self._pool(self.workers)
            try:
                with _threads_per_worker(threads):
                    futures = {pool.submit(execute, s, self.cache_dir): s for s in todo}
                todo = []
                pending = set(futures)
                broken = False
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for f in done:
                        spec = futures[f]
                        try:
                            outcome = f.result()
                        except BrokenProcessPool:
                            broken = True
                            todo.append(spec)
                            continue
                        yield outcome
            except BaseException:
                # Ctrl-C, or the consumer stopped: do not wait for the runs in flight (their
                # workers end with this process, services.onboard.signals)
                pool.shutdown(wait=False, cancel_futures=True)
                raise
            pool.shutdown(wait=True)
            if broken:
                # a worker died: the pool cannot tell which run killed it, so each
                # unfinished run is tried once more alone; the one that dies again is the
                # culprit and becomes a failure row
                for spec in todo:
                    yield from self._alone(spec, threads)
                todo = []

    def _alone(self, spec: RunSpec, threads: int) -> Iterator[RunOutcome]:
        from concurrent.futures.process import BrokenProcessPool

        pool = self._pool(1)
        try:
            with _threads_per_worker(threads):
                future = pool.submit(execute, spec, self.cache_dir)
            try:
                outcome = future.result()
            except BrokenProcessPool:
                outcome = _lost(spec, "the worker process died during the run (killed, or "
                                      "out of memory)")
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
        yield outcome

    def close(self) -> None:
        pass


@dataclass
class RayEngine:
    """Ray: ``address`` None starts a local Ray with ``workers`` CPUs (no dashboard);
    ``"auto"`` or ``"ray://host:10001"`` / ``"host:6379"`` joins an existing cluster. Each
    run is one task of one CPU, never retried (a run is a pure function: a retry would give
    the same answer or the same crash)."""

    workers: int
    address: str | None = None
    cache_dir: str | None = None
    name: str = "ray"

    def __post_init__(self) -> None:
        import ray

        # a Ray already started in this process (a test, a notebook) is used as it is
        self._started = not ray.is_initialized()
        if self._started and self.address is None:
            # a local Ray's workers are children of the raylet ray.init starts here: they run
            # this interpreter and import the package as the driver does, with no runtime_env
            # (whose per-worker set-up showed in the wall time: benchmarks/bench_campaign.py)
            ray.init(num_cpus=self.workers, include_dashboard=False,
                     log_to_driver=False, configure_logging=False)
        elif self._started and self.address is not None:
            # a cluster's workers get the driver's very code, uploaded by Ray, whatever is
            # installed on the nodes (they need the dependencies: docs/operations.md)
            _connect_client(ray, self.address, _code_modules())
        if self.address is not None or not self._started:
            self.workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self._remote: Any = ray.remote(num_cpus=1, max_retries=0)(execute)

    def run(self, specs: list[RunSpec]) -> Iterator[RunOutcome]:
        import ray

        # on a cluster the prepare cache is each worker's own (a local path of the driver
        # would not exist there)
        cache = self.cache_dir if self.address is None else None
        refs = {self._remote.remote(s, cache): s for s in specs}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayError as exc:
                    yield _lost(refs[ref], f"the Ray task failed: {type(exc).__name__}: "
                                           f"{str(exc).splitlines()[0] if str(exc) else ''}")

    def close(self) -> None:
        import ray

        if self._started:
            ray.shutdown()


def make_engine(name: str, workers: int | None = None, address: str | None = None,
                cache_dir: str | None = None) -> Engine:
    """The engine called ``name`` (local or ray)."""
    n = workers or os.cpu_count() or 1
    if name == "local":
        if address is not None:
            raise ValueError("--address is for --engine ray")
        return LocalEngine(workers=n, cache_dir=cache_dir)
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--engine ray needs the ray package (pip install 'ray==2.61.*')"
                             ) from None
        return RayEngine(workers=n, address=address, cache_dir=cache_dir)
    raise ValueError(f"unknown engine {name!r}; expected local or ray")


__all__ = ["Engine", "LocalEngine", "RayEngine", "make_engine"]


#: Connections to a cluster tried before giving up (:func:`_connect_client`).
CLIENT_CONNECT_TRIES = 3


def _connect_client(ray: Any, address: str, py_modules: list[str]) -> None:
    """``ray.init`` through the Ray Client, tried again where the head could not start the
    connection's own client server: its proxier then answers ConnectionAbortedError ("Starting
    Ray client server failed"), which a fresh-clone CI run met on an otherwise idle 2-core
    machine, and which the next connection did not."""
    for attempt in range(1, CLIENT_CONNECT_TRIES + 1):
        try:
            ray.init(address=address, runtime_env={"py_modules": py_modules},
                     log_to_driver=False, configure_logging=False)
            return
        except ConnectionAbortedError:
            ray.shutdown()
            if attempt == CLIENT_CONNECT_TRIES:
                raise
