"""Independent work items on worker processes, or as Ray tasks on a cluster.

Calibration episodes, closed-loop executions, rollouts and fidelity replays are independent of
one another and each takes seconds to minutes of simulation, so the way to use more cores (or a
cluster) is to run several at once. Running them at once must change nothing else:

- the results: every item carries its own seeds (none is drawn from a generator shared across
  items) and every worker computes on one thread, so a result does not depend on which worker
  ran it nor on how many there are;
- the records: :func:`run_in_order` hands results back in item order, each as soon as it and
  every item before it are done (later ones that finish first wait in a buffer). A caller that
  appends each result to an append-only file writes the same file as a sequential run, and an
  interrupted run leaves a prefix of the items recorded, which a resumed run skips;
- the setup: a :class:`Job` is a small picklable description (a configuration, model weights)
  that each worker turns once into the function it applies to its items (building an
  environment, loading models), so the cost of setting up is paid once per worker, not per item;
  :class:`Workers` keeps the workers, and the jobs they started, across the steps of a run.

One worker runs the items in the calling process. More start that many processes with the
'spawn' method (a forked child would inherit torch's threads and MuJoCo's GL state half made).
With a Ray address (``--ray`` or ``$RAY_ADDRESS``) each worker is a Ray actor on that cluster
and each item a Ray task on one of them; Ray is an optional extra (``pip install 'ups[ray]'``)
and the cluster's nodes need ``ups`` installed.
"""

from __future__ import annotations

import functools
import importlib.util
import multiprocessing
import os
import pickle
import sys
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any, Protocol, TypeVar

from ups.config import SettingError, at_least, with_overrides

ItemT = TypeVar("ItemT")
ResultT = TypeVar("ResultT")
ItemT_contra = TypeVar("ItemT_contra", contravariant=True)
ResultT_co = TypeVar("ResultT_co", covariant=True)

PARALLEL = "parallel"
"""The parameter through which a command receives its :class:`Parallelism` options
(``config_options(Parallelism, into=PARALLEL)``)."""
RAY_ADDRESS = "RAY_ADDRESS"
"""The environment variable Ray itself reads for the address of a running cluster."""
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
RAY_MISSING = "needs Ray, an optional extra: pip install 'ups[ray]'"


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity, not the machine's core count)."""
    return len(os.sched_getaffinity(0))


@dataclass(frozen=True)
class Parallelism:
    """How many items run at once, and where. Not part of any experiment's configuration: the
    records do not depend on it, so a run may be resumed with other values."""

    workers: int = field(
        default_factory=available_cores,
        metadata={
            "help": "episodes run at once, each worker in its own process (or Ray actor); "
            "1 runs them in this process"
        },
    )
    ray: str = field(
        default_factory=lambda: os.environ.get(RAY_ADDRESS, ""),
        metadata={
            "help": "Ray cluster address: run the episodes there as Ray tasks (empty: worker "
            f"processes on this machine; ${RAY_ADDRESS} when not given)"
        },
    )

    def __post_init__(self) -> None:
        at_least("workers", self.workers, 1)


SEQUENTIAL = Parallelism(workers=1, ray="")
"""What library calls do unless told otherwise: every item in the calling process."""


def from_options(overrides: Mapping[str, Any]) -> Parallelism:
    """A command's parallelism: every core and ``$RAY_ADDRESS`` unless the options say
    otherwise, checked before any work starts (a Ray address needs Ray installed)."""
    chosen = with_overrides(Parallelism(), overrides)
    if chosen.ray and not ray_installed():
        raise SettingError("ray", chosen.ray, RAY_MISSING)
    return chosen


def ray_installed() -> bool:
    return importlib.util.find_spec("ray") is not None


class Job(Protocol[ItemT_contra, ResultT_co]):
    """The work of every worker: picklable, and started once per worker into the function it
    applies to each of its items (which may hold what cannot be pickled: an environment)."""

    def start(self) -> Callable[[ItemT_contra], ResultT_co]: ...


Task = tuple[Job[Any, Any], Any]
"""One item and the job that runs it (:meth:`Workers.run_tasks_in_order`)."""


def run_in_order(
    job: Job[ItemT, ResultT], items: Iterable[ItemT], parallelism: Parallelism = SEQUENTIAL
) -> Iterator[ResultT]:
    """The result of every item, in item order, each as soon as it and all before it are done,
    on workers started for these items alone (never more than there are items)."""
    todo = list(items)
    if not todo:
        return
    workers = min(parallelism.workers, len(todo))
    with Workers(Parallelism(workers=workers, ray=parallelism.ray)) as started:
        yield from started.run_in_order(job, todo)


def in_order(completions: Iterable[tuple[int, Callable[[], ResultT]]]) -> Iterator[ResultT]:
    """Completions ``(item index, how to get its result)`` in any order -> results in index
    order. A result is got only when its turn comes, so an item's error waits for the items
    before it (and their results reach the caller's records first)."""
    waiting: dict[int, Callable[[], ResultT]] = {}
    following = 0
    for index, result in completions:
        waiting[index] = result
        while following in waiting:
            yield waiting.pop(following)()
            following += 1


def _torch_threads(threads: int) -> int | None:
    """Set torch's intra-op threads, if torch is loaded; the previous count (None: no torch).

    Matrix products split differently over two threads than over one, and their last bits
    differ: one thread everywhere is what makes results independent of the worker count.
    """
    torch: ModuleType | None = sys.modules.get("torch")
    if torch is None:
        return None
    before = int(torch.get_num_threads())
    torch.set_num_threads(threads)
    return before


class Workers:
    """Workers that stay up across the jobs of a run (a ``with`` block): each worker starts a
    job the first time it runs one of its items and keeps it for the job's later items.

    Starting a worker (a process importing torch, building a simulator and loading models)
    takes seconds, so a run of several steps (calibration episodes, then each method's
    closed-loop executions), or of many small batches (the K samples of every imagined chunk),
    shares one set of workers. Jobs travel to the workers with every item, pickled: keep them
    small (a configuration that says what to load rather than the weights) when they have many
    items. With one worker everything runs in this process and nothing is pickled.
    """

    def __init__(self, parallelism: Parallelism = SEQUENTIAL) -> None:
        self.parallelism = parallelism
        self._here: dict[int, tuple[Job[Any, Any], Callable[[Any], Any]]] = {}
        self._pool: ProcessPoolExecutor | None = None
        self._actors: list[Any] = []

    def run_in_order(self, job: Job[ItemT, ResultT], items: Iterable[ItemT]) -> Iterator[ResultT]:
        """The result of every item, in item order, each as soon as it and all before it are
        done. An item that raises raises here when its turn comes, after the results of every
        item before it (which the caller can record first)."""
        yield from self.run_tasks_in_order((job, item) for item in items)

    def run_tasks_in_order(self, tasks: Iterable[Task]) -> Iterator[Any]:
        """:meth:`run_in_order` for items of several jobs at once, ``(job, item)`` pairs.

        Steps of a run that do not depend on one another (collecting episodes, steering with a
        method that needs no calibration) run as one pass: a worker done with one job's items
        takes the next job's instead of waiting, idle, for the other worker's last item.
        """
        todo = list(tasks)
        if not todo:
            return
        if self.parallelism.ray:
            yield from in_order(self._on_ray(_pickled(todo)))
        elif self.parallelism.workers == 1:
            yield from self._in_this_process(todo)
        else:
            yield from in_order(self._in_processes(_pickled(todo)))

    def close(self, *, now: bool = False) -> None:
        """Shut the workers down once they are idle, or (``now``: after an error, an interrupt,
        a caller that stopped reading) end them at once rather than after their items."""
        self._here.clear()
        if self._pool is not None:
            _stop(self._pool, now)
            self._pool = None
        if self._actors:
            ray = _import_ray()
            for actor in self._actors:
                ray.kill(actor)
            self._actors = []

    def __enter__(self) -> Workers:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        self.close(now=kind is not None)

    def _in_this_process(self, tasks: list[Task]) -> Iterator[Any]:
        """On one torch thread, as a worker would be (the caller's count restored after)."""
        before = _torch_threads(1)
        try:
            for job, item in tasks:
                if id(job) not in self._here:  # the job kept, so its id stays its own
                    self._here[id(job)] = (job, job.start())
                yield self._here[id(job)][1](item)
        finally:
            if before is not None:
                _torch_threads(before)

    def _in_processes(
        self, tasks: list[tuple[bytes, Any]]
    ) -> Iterator[tuple[int, Callable[[], Any]]]:
        if self._pool is None:
            self._pool = ProcessPoolExecutor(
                self.parallelism.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_start_process,
            )
        pending = {
            self._pool.submit(_run_in_process, job, item): index
            for index, (job, item) in enumerate(tasks)
        }
        try:
            while pending:
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    yield pending.pop(future), future.result
        finally:
            for future in pending:  # a caller that stopped reading: drop what has not started
                future.cancel()

    def _on_ray(self, tasks: list[tuple[bytes, Any]]) -> Iterator[tuple[int, Callable[[], Any]]]:
        """Each item a task on the next free actor (one actor per worker, started once). An
        already initialised Ray (``ray.init()`` by the caller) is used as it is."""
        ray = _import_ray()
        if not self._actors:
            if not ray.is_initialized():
                ray.init(address=self.parallelism.ray)
            actor_class = ray.remote(num_cpus=1)(_Worker)
            self._actors = [actor_class.remote() for _ in range(self.parallelism.workers)]
        shared = {job: ray.put(job) for job in dict.fromkeys(job for job, _ in tasks)}
        queue = iter(enumerate(tasks))
        pending: dict[Any, tuple[int, Any]] = {}

        def give(actor: Any) -> None:
            following = next(queue, None)
            if following is not None:
                index, (job, item) = following
                pending[actor.run.remote(shared[job], item)] = (index, actor)

        for actor in self._actors:
            give(actor)
        while pending:
            (ready,), _ = ray.wait(list(pending), num_returns=1)
            index, actor = pending.pop(ready)
            give(actor)
            yield index, functools.partial(ray.get, ready)


def _pickled(tasks: list[Task]) -> list[tuple[bytes, Any]]:
    """Each task with its job pickled, a job shared by many items pickled once."""
    blobs: dict[int, bytes] = {}
    for job, _ in tasks:
        if id(job) not in blobs:
            blobs[id(job)] = pickle.dumps(job)
    return [(blobs[id(job)], item) for job, item in tasks]


def _stop(pool: ProcessPoolExecutor, now: bool) -> None:
    if not now:
        pool.shutdown()
        return
    processes = list(pool._processes.values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join()


class _Worker:
    """The jobs of one worker process (or Ray actor): one thread, each job started on its first
    item and kept for the next ones.

    Starting on the first item rather than when the process starts sends an error of the job's
    setup back with that item, with its traceback, instead of breaking the pool.
    """

    def __init__(self) -> None:
        for name in THREAD_VARIABLES:  # before a job's unpickling imports torch or numpy
            os.environ[name] = "1"
        self._started: dict[bytes, Callable[[Any], Any]] = {}

    def run(self, job: bytes, item: Any) -> Any:
        if job not in self._started:
            self._started[job] = pickle.loads(job).start()
            _torch_threads(1)
        return self._started[job](item)


_process_worker: _Worker | None = None
"""The worker of this process, when it is one of a pool's."""


def _start_process() -> None:
    global _process_worker
    _process_worker = _Worker()


def _run_in_process(job: bytes, item: Any) -> Any:
    if _process_worker is None:
        raise RuntimeError("not a worker process of ups.parallel")
    return _process_worker.run(job, item)


def _import_ray() -> ModuleType:
    try:
        import ray
    except ImportError:
        raise ImportError(f"running on a Ray cluster {RAY_MISSING}") from None
    module: ModuleType = ray
    return module
