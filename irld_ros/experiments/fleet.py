"""Fleet work: one picklable function mapped over many tasks on Dask distributed.

:func:`fleet_map` runs ``fn(task)`` for every task and returns the results in the tasks'
order.  Where it runs:

* ``scheduler`` None: a :class:`distributed.LocalCluster` on this machine, ``workers``
  processes of one thread each (default: one per core this process may use), started
  for the call and closed after it;
* ``scheduler`` an address (``tcp://host:8786``): the Dask cluster there (``dask
  scheduler`` + ``dask worker`` processes); ``workers`` = wait until that many workers
  are connected;
* ``workers`` 0 and no scheduler: in this process, one task after another (debugging,
  and the reference the cluster's results are compared with).

A task that raises is reported with its input (a line on stderr and a
:class:`TaskFailure`) while the others finish.  A worker that dies is Dask's to handle:
the scheduler runs its tasks again on another worker (up to
``distributed.scheduler.allowed-failures`` times per task), and each task's result is
kept once, under its own key.  Workers run one thread with ``OMP_NUM_THREADS=1`` (Dask's
default), so a task's arithmetic is that of one core; the results equal a sequential run
bit for bit (``test/experiments/test_fleet.py``).
"""

from __future__ import annotations

import logging
import os
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TextIO

from tqdm import tqdm

from ..core.errors import FleetError

CONNECT_TIMEOUT_S = 30.0
"""Seconds to reach a scheduler given by address."""
WORKERS_TIMEOUT_S = 120.0
"""Seconds to wait for a scheduler's workers (``workers`` of them, else the first)."""


SCHEMES = ("tcp", "tls", "inproc", "ucx", "ws", "wss")
"""Transports of a Dask address (``SCHEME://HOST:PORT``; no scheme = tcp)."""


def scheduler_address(text: str) -> str:
    """``text``, a Dask scheduler address (``[SCHEME://]HOST:PORT``); FleetError when it is none."""
    scheme, sep, rest = text.rpartition("://")
    host, _, port = rest.rpartition(":")
    if (sep and scheme not in SCHEMES) or not host or any(c.isspace() for c in text) or not port.isdigit() or not 0 < int(port) < 65536:
        raise FleetError(f"scheduler address {text!r} is not [SCHEME://]HOST:PORT (SCHEME one of {', '.join(SCHEMES)}, PORT 1-65535)")
    return text


def machine_workers() -> int:
    """Workers of a LocalCluster sized to this machine: the cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


@dataclass(frozen=True)
class TaskFailure:
    """A task that raised.

    Attributes:
        index: the task's position in the input.
        task: the task itself (its input).
        error: ``"ExceptionType: message"``.
        traceback: the formatted traceback, as the worker raised it.
    """

    index: int
    task: Any
    error: str
    traceback: str


@dataclass(frozen=True)
class FleetRun:
    """The outcome of :func:`fleet_map`.

    Attributes:
        results: one per task, in the tasks' order; None where the task failed.
        failures: the failed tasks, in input order.
        workers: workers the work ran on (0: in this process).
        where: ``"in-process"``, ``"local"`` (a LocalCluster) or the scheduler's address.
        wall_s: seconds from the first submission to the last result (start-up excluded).
    """

    results: list[Any]
    failures: list[TaskFailure]
    workers: int
    where: str
    wall_s: float

    def values(self, label: Callable[[Any], str] = repr) -> list[Any]:
        """The results; FleetError naming every failed task's input and error when any failed."""
        if self.failures:
            listed = "; ".join(f"{label(f.task)}: {f.error}" for f in self.failures)
            raise FleetError(f"{len(self.failures)} of {len(self.results)} tasks failed ({listed})")
        return list(self.results)


def fleet_map(
    fn: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
    progress: bool = True,
    desc: str = "tasks",
    label: Callable[[Any], str] = repr,
    log: TextIO | None = None,
) -> FleetRun:
    """``[fn(t) for t in tasks]`` on Dask distributed (see the module docstring for where).

    ``fn`` and the tasks must pickle (a module-level function, a ``functools.partial`` of
    one, dataclasses); each result travels back pickled.  ``progress``: a tqdm bar on
    stderr; ``desc`` names it; each failure is one line ``desc label(task) failed: error``
    on ``log`` (default stderr).

    Raises:
        FleetError: the scheduler cannot be reached, or its workers do not come, in time.
    """
    tasks = list(tasks)
    if workers is not None and workers < 0:
        raise FleetError(f"workers must be >= 0, got {workers!r}")
    out = log if log is not None else sys.stderr
    results: list[Any] = [None] * len(tasks)
    failures: list[TaskFailure] = []
    bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=True)

    def start(n: int) -> float:
        nonlocal bar
        bar = tqdm(total=len(tasks), desc=desc, unit="task", disable=not progress or not tasks, file=sys.stderr)
        bar.set_postfix_str(f"{n} workers" if n else "in-process", refresh=False)
        return time.perf_counter()

    def record(i: int, exc: BaseException | None, value: Any = None, tb: str = "") -> None:
        if exc is None:
            results[i] = value
        else:
            failures.append(TaskFailure(i, tasks[i], f"{type(exc).__name__}: {exc}", tb))
            bar.write(f"{desc} {label(tasks[i])} failed: {type(exc).__name__}: {exc}", file=out)
        bar.update()

    try:
        if scheduler is None and workers == 0:
            n, where, t0 = 0, "in-process", start(0)
            for i, task in enumerate(tasks):
                try:
                    record(i, None, fn(task))
                except Exception as exc:
                    record(i, exc, tb=traceback.format_exc())
            wall_s = time.perf_counter() - t0
        else:
            with _client(scheduler, workers) as client:
                n = len(client.scheduler_info(n_workers=-1)["workers"])
                where, t0 = "local" if scheduler is None else scheduler, start(n)
                _gather(client, fn, tasks, desc, record)
                wall_s = time.perf_counter() - t0
                bar.close()
    finally:
        bar.close()
    return FleetRun(results, sorted(failures, key=lambda f: f.index), n, where, wall_s)


def _gather(client: Any, fn: Callable[[Any], Any], tasks: list[Any], desc: str, record: Callable[..., None]) -> None:
    """Submit every task under its own key and record each result as it arrives."""
    from distributed import as_completed

    run_id = uuid.uuid4().hex[:8]
    keys = [f"{desc}-{run_id}-{i}" for i in range(len(tasks))]
    futures = client.map(fn, tasks, key=keys, pure=False)
    index = {f.key: i for i, f in enumerate(futures)}
    for future in as_completed(futures, loop=client.loop):
        i = index[future.key]
        try:
            value = future.result()
        except Exception as exc:
            record(i, exc, tb="".join(traceback.format_exception(exc)))
        else:
            record(i, None, value)
        future.release()


def local_cluster(workers: int) -> Any:
    """The LocalCluster of :func:`fleet_map`: ``workers`` processes of one thread, on 127.0.0.1."""
    from distributed import LocalCluster

    return LocalCluster(
        n_workers=workers,
        threads_per_worker=1,
        processes=True,
        dashboard_address="127.0.0.1:0",  # its HTTP server (health, metrics) on a free loopback port
        silence_logs=logging.CRITICAL,
    )


class _client:
    """Context manager: a Client on a fresh LocalCluster, or on the scheduler at ``address``."""

    def __init__(self, address: str | None, workers: int | None) -> None:
        self.address = address
        self.workers = workers
        self.cluster: Any = None
        self.client: Any = None

    def __enter__(self) -> Any:
        from distributed import Client

        if self.address is None:
            self.cluster = local_cluster(self.workers or machine_workers())
            self.client = Client(self.cluster, set_as_default=False)
            return self.client
        try:
            self.client = Client(self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise FleetError(f"cannot reach the Dask scheduler at {self.address!r} within {CONNECT_TIMEOUT_S:g} s: {exc}") from None
        want = self.workers or 1
        try:
            self.client.wait_for_workers(want, timeout=WORKERS_TIMEOUT_S)
        except TimeoutError:
            have = len(self.client.scheduler_info(n_workers=-1)["workers"])
            self.client.close()
            raise FleetError(
                f"the Dask scheduler at {self.address!r} has {have} workers after {WORKERS_TIMEOUT_S:g} s, expected {want}"
            ) from None
        return self.client

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()
