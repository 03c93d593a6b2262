"""Items on workers: results in item order whatever order they finish in, one thread per worker,
errors at their item's turn, workers ended when the caller stops, and the options' checks.

The fake jobs here are module-level classes: a worker process imports them from this module by
name, so the repository root is put on the path the workers inherit.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from ups import parallel
from ups.config import SettingError
from ups.parallel import Parallelism, Workers, from_options, in_order, run_in_order

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def importable_fakes(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(ROOT))


@dataclass(frozen=True)
class OddItemsFinishFirst:
    """Item 2j waits until item 2j+1 has finished (a marker file in ``folder``), so with two
    or more workers items complete in the order 1, 0, 3, 2, ...; returns the item's square,
    when it finished, and its worker's thread setting."""

    folder: str

    def start(self) -> Callable[[int], tuple[int, float, str]]:
        folder = Path(self.folder)

        def square(item: int) -> tuple[int, float, str]:
            if item % 2 == 0:
                deadline = time.monotonic() + 120
                while not (folder / f"done-{item + 1}").exists():
                    if time.monotonic() > deadline:
                        raise TimeoutError(f"item {item + 1} never finished")
                    time.sleep(0.02)
            finished = time.monotonic()
            (folder / f"done-{item}").touch()
            return item * item, finished, os.environ.get("OMP_NUM_THREADS", "")

        return square


@dataclass(frozen=True)
class FailsOn:
    """Returns each item, except ``bad``, which raises."""

    bad: int

    def start(self) -> Callable[[int], int]:
        def check(item: int) -> int:
            if item == self.bad:
                raise ValueError(f"item {item} is bad")
            return item

        return check


@dataclass(frozen=True)
class NeverStarts:
    def start(self) -> Callable[[int], int]:
        raise AssertionError("a job with no items must not start")


@dataclass(frozen=True)
class SleepsAfterFirst:
    """Item 0 returns at once; every other item records its worker's pid in ``folder`` and
    sleeps far longer than the test runs."""

    folder: str

    def start(self) -> Callable[[int], int]:
        def run(item: int) -> int:
            if item:
                (Path(self.folder) / f"started-{item}").write_text(str(os.getpid()))
                time.sleep(600)
            return item

        return run


@dataclass(frozen=True)
class CountsStarts:
    """Records each start (a file per start in ``folder``); items come back with the label."""

    folder: str
    label: str

    def start(self) -> Callable[[int], tuple[str, int]]:
        (Path(self.folder) / f"{self.label}-{os.getpid()}-{time.monotonic_ns()}").touch()

        def run(item: int) -> tuple[str, int]:
            time.sleep(0.05)  # long enough for both workers to take items
            return self.label, item

        return run


@dataclass(frozen=True)
class WaitsForMarker:
    """Each item leaves a marker ``<label>-<item>`` in ``folder`` when it finishes; with
    ``waits_for`` set, an item first waits (a minute at most) for that marker to appear."""

    folder: str
    label: str
    waits_for: str = ""

    def start(self) -> Callable[[int], tuple[str, int]]:
        folder = Path(self.folder)

        def run(item: int) -> tuple[str, int]:
            deadline = time.monotonic() + 60
            while self.waits_for and not (folder / self.waits_for).exists():
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{self.waits_for} never finished")
                time.sleep(0.02)
            (folder / f"{self.label}-{item}").touch()
            return self.label, item

        return run


@pytest.mark.parametrize("workers", [1, 2])
def test_items_of_several_jobs_in_one_pass_come_back_in_task_order(
    tmp_path: Path, workers: int
) -> None:
    first, second = CountsStarts(str(tmp_path), "a"), CountsStarts(str(tmp_path), "b")
    tasks = [(first, 0), (first, 1), (second, 0), (first, 2), (second, 1)]
    with Workers(Parallelism(workers=workers)) as session:
        results = list(session.run_tasks_in_order(tasks))
    assert results == [("a", 0), ("a", 1), ("b", 0), ("a", 2), ("b", 1)]
    starts = [p.name.split("-")[0] for p in tmp_path.iterdir()]
    assert 1 <= starts.count("a") <= workers and 1 <= starts.count("b") <= workers


def test_a_free_worker_takes_the_next_jobs_item_before_the_last_of_the_first_is_done(
    tmp_path: Path,
) -> None:
    # the first job's item can only finish once the second job's item has run: with one pass
    # over two workers it does; with a barrier between the jobs it would time out
    blocked = WaitsForMarker(str(tmp_path), "a", waits_for="b-0")
    unblocking = WaitsForMarker(str(tmp_path), "b")
    with Workers(Parallelism(workers=2)) as session:
        results = list(session.run_tasks_in_order([(blocked, 0), (unblocking, 0)]))
    assert results == [("a", 0), ("b", 0)]


def test_results_come_in_item_order_though_later_items_finish_first(tmp_path: Path) -> None:
    job = OddItemsFinishFirst(str(tmp_path))
    results = list(run_in_order(job, range(4), Parallelism(workers=2)))
    assert [square for square, _, _ in results] == [0, 1, 4, 9]
    finished = [when for _, when, _ in results]
    assert finished[1] < finished[0] and finished[3] < finished[2]  # completed out of order
    assert {threads for _, _, threads in results} == {"1"}  # every worker on one thread


def test_one_worker_runs_the_items_here_in_order() -> None:
    results = list(run_in_order(FailsOn(-1), [2, 0, 1], Parallelism(workers=1)))
    assert results == [2, 0, 1]


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_start_each_job_once_across_the_runs_of_a_session(
    tmp_path: Path, workers: int
) -> None:
    first, second = CountsStarts(str(tmp_path), "a"), CountsStarts(str(tmp_path), "b")
    with Workers(Parallelism(workers=workers)) as session:
        for _ in range(3):
            assert list(session.run_in_order(first, range(4))) == [("a", i) for i in range(4)]
        assert list(session.run_in_order(second, [7])) == [("b", 7)]
    starts = sorted(p.name.split("-")[0] for p in tmp_path.iterdir())
    assert starts.count("a") <= workers and starts.count("b") == 1


def test_in_order_gets_a_result_only_at_its_turn() -> None:
    """Completions in the order 2, 0, 3, 1: results come out 0, 1, 2, 3, and item 2's error
    surfaces only after items 0 and 1 (whose results the caller records first)."""

    def value(v: int) -> Callable[[], int]:
        return lambda: v

    def broken() -> int:
        raise ValueError("item 2")

    got: list[int] = []
    completions = [(2, broken), (0, value(0)), (3, value(3)), (1, value(1))]
    with pytest.raises(ValueError, match="item 2"):
        got.extend(in_order(completions))
    assert got == [0, 1]
    assert list(in_order([(1, value(10)), (2, value(20)), (0, value(0))])) == [0, 10, 20]


def test_a_workers_error_arrives_after_the_results_before_it() -> None:
    received: list[int] = []
    with pytest.raises(ValueError, match="item 2 is bad"):
        received.extend(run_in_order(FailsOn(2), range(5), Parallelism(workers=2)))
    assert received == [0, 1]


def test_no_items_start_no_worker() -> None:
    assert list(run_in_order(NeverStarts(), [], Parallelism(workers=2))) == []


def test_a_caller_that_stops_reading_ends_the_workers(tmp_path: Path) -> None:
    results = run_in_order(SleepsAfterFirst(str(tmp_path)), range(4), Parallelism(workers=2))
    assert next(results) == 0
    marker = tmp_path / "started-1"
    for _ in range(600):  # the other worker picks item 1 up while item 0 is handed back
        if marker.exists() and marker.read_text():
            break
        time.sleep(0.1)
    pid = int(marker.read_text())
    results.close()  # e.g. an error or an interrupt in the caller's loop
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # ended and reaped, not left sleeping through item 1


def test_settings_are_checked(monkeypatch: pytest.MonkeyPatch) -> None:
    with pytest.raises(SettingError, match=r"^workers = 0: must be at least 1$"):
        Parallelism(workers=0)
    monkeypatch.delenv(parallel.RAY_ADDRESS, raising=False)
    assert Parallelism() == Parallelism(workers=len(os.sched_getaffinity(0)), ray="")
    monkeypatch.setenv(parallel.RAY_ADDRESS, "10.0.0.1:6379")
    assert Parallelism().ray == "10.0.0.1:6379"  # the address Ray itself would use
    assert from_options({"ray": "", "workers": 3}) == Parallelism(workers=3, ray="")
    monkeypatch.setattr(parallel, "ray_installed", lambda: False)
    with pytest.raises(SettingError, match=r"ray = 'auto': needs Ray.*pip install 'ups\[ray\]'"):
        from_options({"ray": "auto"})


@pytest.mark.parametrize(
    "args, message",
    [
        (["bench", "sim", "--workers", "0"], "error: --workers 0: must be at least 1"),
        (["task", "nut-square", "rollouts", "--workers", "0"], "error: --workers 0: must be"),
        (["task", "nut-square", "interleaved-rollouts", "--workers", "-2"], "error: --workers -2"),
        (["task", "nut-square", "fidelity", "--workers", "0"], "error: --workers 0: must be"),
        (["bench", "sim", "--ray", "auto"], "error: --ray auto: needs Ray, an optional extra"),
    ],
)
def test_bad_values_stop_the_commands_before_any_work(
    args: list[str],
    message: str,
    one_line_error: Callable[[list[str], str], None],
    monkeypatch: pytest.MonkeyPatch,
    tmp_path: Path,
) -> None:
    monkeypatch.setattr(parallel, "ray_installed", lambda: False)
    monkeypatch.chdir(tmp_path)
    one_line_error(args, message)
    assert list(tmp_path.iterdir()) == []  # no run directory was made


@pytest.fixture(scope="module")
def local_ray() -> Iterator[str]:
    """A local Ray instance on the loopback address, whose workers can import the fakes."""
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # bind to 127.0.0.1
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = pytest.importorskip("ray")
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"env_vars": {"PYTHONPATH": str(ROOT)}},
    )
    yield str(ray.get_runtime_context().gcs_address)
    ray.shutdown()


def test_ray_actors_hand_results_back_in_item_order(local_ray: str, tmp_path: Path) -> None:
    on_ray = Parallelism(workers=2, ray=local_ray)
    results = list(run_in_order(OddItemsFinishFirst(str(tmp_path)), range(4), on_ray))
    assert [square for square, _, _ in results] == [0, 1, 4, 9]
    finished = [when for _, when, _ in results]
    assert finished[1] < finished[0] and finished[3] < finished[2]
    assert {threads for _, _, threads in results} == {"1"}
    received: list[int] = []
    with pytest.raises(ValueError, match="item 2 is bad"):
        received.extend(run_in_order(FailsOn(2), range(5), on_ray))
    assert received == [0, 1]
    blocked = WaitsForMarker(str(tmp_path), "a", waits_for="b-0")
    unblocking = WaitsForMarker(str(tmp_path), "b")
    with Workers(on_ray) as session:  # two jobs in one pass: each job in the store once
        mixed = list(session.run_tasks_in_order([(blocked, 0), (unblocking, 0), (blocked, 1)]))
    assert mixed == [("a", 0), ("b", 0), ("a", 1)]
