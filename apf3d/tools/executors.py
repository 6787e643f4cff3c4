"""Where ``apf3d bench`` and ``apf3d sweep`` run their problems: this process, a process pool,
a Dask cluster or a Ray cluster, each behind the ``concurrent.futures.Executor`` API.

:func:`open_pool` opens one (``--executor process|dask|ray``, ``--workers``, ``--address``) and
:func:`stream` runs a function over items on it, yielding ``(index, result)`` as results arrive.
A worker that dies (killed, out of memory) never hangs a run: its item is retried once and then
reported through ``crash(item, error)``:

- process pool: a dead worker breaks the whole ``ProcessPoolExecutor`` (``BrokenProcessPool``);
  the pool is rebuilt, the items that were in flight are retried one at a time (so the one that
  kills its worker again is known), and the items not yet started are resubmitted;
- Dask: the scheduler reschedules the task of a lost worker; ``allowed-failures = 1`` (set for
  ``--address local``; a remote scheduler reads ``DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES``)
  turns a second loss into ``KilledWorker``;
- Ray: tasks are submitted with ``max_retries=1``; a second loss raises ``WorkerCrashedError``.

The workers import apf3d and read the problem files by their paths: on a remote cluster both must
be installed and mounted at the same paths. A worker process keeps its robot models and parsed
problem sets (the caches of :mod:`apf3d.problems.loading`) from one task to the next.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import contextlib
import logging
import os
import signal
import sys
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from typing import Any

from apf3d.exceptions import InvalidParameter

EXECUTORS = ("process", "dask", "ray")
#: The optional package each executor needs: (import name, distribution, apf3d extra).
NEEDS = {"dask": ("distributed", "dask[distributed]", "dask"), "ray": ("ray", "ray", "ray")}
#: Exception class names that mean "the worker running this task died" (dask, ray).
_LOST = {"KilledWorker", "WorkerCrashedError", "OutOfMemoryError", "NodeDiedError",
         "LocalRayletDiedError"}


@dataclass(frozen=True)
class PoolSpec:
    """Which executor to open: ``kind`` (process, dask, ray), ``workers`` and ``address``
    (``None``/``local``: start a local cluster on loopback; else the scheduler's address)."""

    kind: str = "process"
    workers: int = 1
    address: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise InvalidParameter(f"--executor must be one of {', '.join(EXECUTORS)}, "
                                   f"got {self.kind!r}")
        if self.workers < 1:
            raise InvalidParameter(f"--workers must be >= 1, got {self.workers}")
        if self.address is not None and self.kind == "process":
            raise InvalidParameter("--address needs --executor dask or ray")

    @property
    def local(self) -> bool:
        """Whether this starts its own cluster (no remote address)."""
        return self.address in (None, "local")


class Pool:
    """A live executor (``None``: this process) and how to replace it after a dead worker.

    Attributes:
        executor: where tasks go; ``None`` runs them in this process, in order.
        window: at most this many tasks in flight (``None``: all at once).
        rebuild: makes a new executor after a ``BrokenProcessPool`` (``None``: cannot).
    """

    def __init__(self, executor: cf.Executor | None, window: int | None = None,
                 rebuild: Callable[[], cf.Executor] | None = None) -> None:
        self.executor, self.window, self.rebuild = executor, window, rebuild

    def replace(self) -> None:
        """Shut the broken executor down and start a new one."""
        if self.rebuild is None or self.executor is None:
            raise RuntimeError("this executor cannot be rebuilt")
        self.executor.shutdown(wait=False, cancel_futures=True)
        self.executor = self.rebuild()


def require(kind: str) -> None:
    """Raise one line saying what to install when ``--executor kind`` is missing its package."""
    if kind not in NEEDS:
        return
    module, dist, extra = NEEDS[kind]
    try:
        __import__(module)
    except ImportError:
        raise InvalidParameter(f"--executor {kind} needs {dist}, which is not installed: "
                               f"pip install 'apf3d[{extra}]'") from None


@contextlib.contextmanager
def open_pool(spec: PoolSpec) -> Iterator[Pool]:
    """The executor of ``spec``, shut down (and its local cluster stopped) on exit."""
    require(spec.kind)
    if spec.kind == "process":
        if spec.workers == 1:
            yield Pool(None)
            return

        def make() -> cf.Executor:
            return cf.ProcessPoolExecutor(max_workers=spec.workers, initializer=die_with_parent,
                                          initargs=(os.getpid(),))

        pool = Pool(make(), window=2 * spec.workers, rebuild=make)
        try:
            yield pool
        finally:
            if pool.executor is not None:
                pool.executor.shutdown(cancel_futures=True)
        return
    opener = _dask_executor if spec.kind == "dask" else _ray_executor
    with opener(spec) as executor:
        yield Pool(executor)


@contextlib.contextmanager
def _dask_executor(spec: PoolSpec) -> Iterator[cf.Executor]:
    import dask
    from distributed import Client, LocalCluster

    with contextlib.ExitStack() as stack:
        stack.enter_context(dask.config.set({"distributed.scheduler.allowed-failures": 1}))
        if spec.local:
            cluster = stack.enter_context(LocalCluster(
                n_workers=spec.workers, threads_per_worker=1, processes=True,
                host="127.0.0.1", dashboard_address=None, silence_logs=logging.ERROR))
            client = stack.enter_context(Client(cluster))
        else:
            client = stack.enter_context(Client(spec.address))
        yield client.get_executor(pure=False)


@contextlib.contextmanager
def _ray_executor(spec: PoolSpec) -> Iterator[cf.Executor]:
    import ray

    if spec.local:
        ray.init(num_cpus=spec.workers, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.ERROR)
    else:
        ray.init(address=spec.address, log_to_driver=False, logging_level=logging.ERROR)
    try:
        yield RayExecutor()
    finally:
        ray.shutdown()


class RayExecutor(cf.Executor):
    """``concurrent.futures.Executor`` over Ray tasks (``max_retries=1``: a task whose worker
    dies runs once more, then its future raises ``WorkerCrashedError``)."""

    def __init__(self) -> None:
        self._remote: dict[Callable[..., Any], Any] = {}

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> cf.Future[Any]:
        import ray

        if fn not in self._remote:
            self._remote[fn] = ray.remote(max_retries=1, retry_exceptions=False)(fn)
        return self._remote[fn].remote(*args, **kwargs).future()


def die_with_parent(parent: int) -> None:
    """In a pool worker: exit when the process that started the pool dies (``kill -9`` of
    ``apf3d bench`` leaves no orphan workers). Linux only (``PR_SET_PDEATHSIG``); a no-op
    elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # it died before prctl took effect
        os._exit(1)


def worker_lost(exc: BaseException) -> bool:
    """Whether ``exc`` says the worker running the task died (rather than the task failing)."""
    if isinstance(exc, BrokenProcessPool):
        return True
    return any(c.__name__ in _LOST for c in type(exc).__mro__)


def stream(fn: Callable[[Any], Any], items: Sequence[Any], pool: Pool | None,
           crash: Callable[[Any, str], Any]) -> Iterator[tuple[int, Any]]:
    """``(i, fn(items[i]))`` for every item, as results arrive (in order without an executor).

    An item whose worker dies twice yields ``(i, crash(item, error))`` instead.
    """
    if pool is None or pool.executor is None:
        for i, item in enumerate(items):
            yield i, fn(item)
        return
    yield from _Run(fn, items, pool, crash).results()


class _Run:
    """The state of one :func:`stream` on an executor: what waits, what runs, what was lost."""

    def __init__(self, fn: Callable[[Any], Any], items: Sequence[Any], pool: Pool,
                 crash: Callable[[Any, str], Any]) -> None:
        self.fn, self.items, self.pool, self.crash = fn, items, pool, crash
        self.todo = collections.deque(range(len(items)))
        self.suspects: collections.deque[int] = collections.deque()  # retried one at a time
        self.lost: set[int] = set()  # in flight once when a worker died
        self.running: dict[cf.Future[Any], int] = {}
        self.refused = False  # a submit found the pool broken (a worker died between results)

    def results(self) -> Iterator[tuple[int, Any]]:
        while self.todo or self.suspects or self.running:
            self._submit()
            if self.refused and not self.running:  # it broke with nothing in flight
                if self.pool.rebuild is None:
                    raise BrokenProcessPool("a worker process died")
                self.refused = False
                self.pool.replace()
                continue
            done, _ = cf.wait(self.running, return_when=cf.FIRST_COMPLETED)
            broken = []
            for fut in done:
                i = self.running.pop(fut)
                exc = fut.exception()
                if exc is None:
                    yield i, fut.result()
                elif not worker_lost(exc) or (isinstance(exc, BrokenProcessPool)
                                              and self.pool.rebuild is None):
                    raise exc
                elif isinstance(exc, BrokenProcessPool):
                    broken.append(i)
                else:  # dask and ray retried it already
                    yield i, self.crash(self.items[i], _describe(exc))
            if broken:
                yield from self._recover(broken)

    def _submit(self) -> None:
        if self.suspects:  # after a dead worker: one suspect at a time, nothing else
            if not self.running:
                self._put(self.suspects)
            return
        limit = self.pool.window or len(self.items)
        while self.todo and len(self.running) < limit and not self.refused:
            self._put(self.todo)

    def _put(self, queue: collections.deque[int]) -> None:
        executor = self.pool.executor
        if executor is None:
            raise RuntimeError("no executor to submit to")
        if self.refused:
            return
        i = queue.popleft()
        try:
            self.running[executor.submit(self.fn, self.items[i])] = i
        except BrokenProcessPool:  # never ran: back to the front of its queue
            queue.appendleft(i)
            self.refused = True

    def _recover(self, broken: list[int]) -> Iterator[tuple[int, Any]]:
        """The pool broke: every task still in it fails (or finished just before); the ones
        that failed are suspects, retried one at a time, and crashes the second time."""
        cf.wait(self.running, timeout=30)
        for fut, i in self.running.items():
            if fut.done() and fut.exception() is None:
                yield i, fut.result()
            else:
                broken.append(i)
        self.running.clear()
        for i in sorted(broken):
            if i in self.lost:
                yield i, self.crash(self.items[i], "its worker process died twice")
            else:
                self.lost.add(i)
                self.suspects.append(i)
        self.refused = False
        self.pool.replace()


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]


__all__ = ["EXECUTORS", "Pool", "PoolSpec", "RayExecutor", "die_with_parent", "open_pool",
           "require", "stream", "worker_lost"]
