"""The demo on a tiny set of simulator episodes: calibration, live steering, the HTML report."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
from rich.console import Console

from ups.bench.demo import (
    DemoConfig,
    default_clarify,
    default_score,
    demo_notes,
    fidelity_note,
    pick_scenarios,
    run_demo,
)
from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.config import with_overrides
from ups.records import read_records
from ups.steer.config import ClarifyMode
from ups.tasks.base import Task
from ups.types import Category, Episode, Query


def _episode(category: Category, n: int) -> Episode:
    query = Query.from_narrations("instr", ["x"], phase="grasp")
    return Episode((query,), (frozenset({0}),), category, episode_id=f"test/{n:03d}")


def test_scenarios_one_per_category_in_order() -> None:
    episodes = [
        _episode(c, i)
        for i, c in enumerate(
            [Category.AMBIGUOUS, Category.INCAPABLE, Category.STRAIGHTFORWARD, Category.AMBIGUOUS]
        )
    ]
    picked = pick_scenarios(episodes)
    assert [e.episode_id for _, e in picked] == ["test/002", "test/000", "test/001"]
    # without an incapable test scenario, the first incapable calibration one stands in
    capable = [e for e in episodes if e.category is not Category.INCAPABLE]
    calibration = [
        replace(_episode(Category.INCAPABLE, 7), episode_id="calibration/007"),
        replace(_episode(Category.STRAIGHTFORWARD, 8), episode_id="calibration/008"),
    ]
    picked = pick_scenarios(capable, calibration)
    assert [e.episode_id for _, e in picked] == ["test/002", "test/000", "calibration/007"]
    assert default_score("local:smollm2") == "logits"
    assert default_score("gemini:gemini-2.0-flash") == "bayesian_intent"


def test_the_report_says_which_kind_of_verifier_it_shows() -> None:
    from ups import tasks

    task = tasks.get("nut_square")

    def notes(llm: str) -> str:
        return " ".join(demo_notes(DemoConfig(llm=llm), task))

    assert "letter logits" in notes("local:smollm2") and "ups-verifier" not in notes(
        "local:smollm2"
    )
    adapted = notes("local:ups-verifier")
    assert "adapted by this project" in adapted and "letter logits" not in adapted
    capable = notes("gemini:gemini-2.0-flash")
    assert "small offline model" not in capable


def test_offline_demo_asks_structured_questions() -> None:
    assert default_clarify("local:smollm2") is ClarifyMode.STRUCTURED
    assert default_clarify("gemini:gemini-2.0-flash") is ClarifyMode.FREE_TEXT
    # the adapted verifier follows the paper's prompts: its default is the paper's setting
    assert default_clarify("local:ups-verifier") is ClarifyMode.FREE_TEXT
    assert default_score("local:ups-verifier") == "bayesian_intent"
    steering = DemoConfig(llm="local:smollm2").steering()
    assert steering.resolution.clarify is ClarifyMode.STRUCTURED


@pytest.fixture(scope="module")
def tiny_episodes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    config = with_overrides(
        SimBenchConfig.quick(),
        {"steering": {"proposer": {"k": 2, "horizons": (("grasp", 32), ("place", 48))}}},
    )
    run = tmp_path_factory.mktemp("bench")
    benchmark = SimBenchmark(config, run, progress=False)
    for split in ("calibration", "test"):
        benchmark.episodes(split)
    return run / "episodes"


@pytest.mark.slow  # three steered executions in the simulator: about 4 minutes on one core
def test_demo_writes_traces_and_a_report(tiny_episodes: Path, tmp_path: Path) -> None:
    console = Console(record=True, width=140)
    report = run_demo(
        DemoConfig(episodes_dir=tiny_episodes, run_dir=tmp_path), console, tmp_path / "cache"
    )
    text = console.export_text()
    assert "calibrated on" in text and "decision:" in text and "demo summary" in text
    traces = list(read_records(tmp_path / "traces.jsonl"))
    test = list(read_records(tiny_episodes / "test.jsonl"))
    calibration = list(read_records(tiny_episodes / "calibration.jsonl"))
    assert (
        len(traces)
        == len(
            pick_scenarios(
                [Episode.from_dict(e) for e in test], [Episode.from_dict(e) for e in calibration]
            )
        )
        >= 1
    )
    page = report.read_text()
    assert "hidden intent" in page and "calibration_scores.png" in page
    for trace in traces:
        assert trace["instruction"] in page
        for number, phase in enumerate(trace["phases"]):
            for option in phase["query"]["options"][:-1]:
                letter = "ABCDEFGH"[option["index"]]
                assert (
                    tmp_path / "images" / f"{traces.index(trace)}-{number}-{letter}.png"
                ).exists()
            # the real state at the end of every phase, beside the executed option's picture
            real = f"images/{traces.index(trace)}-{number}-real.png"
            assert (tmp_path / real).exists() and real in page
            if phase["decision"]["kind"] == "execute":
                letter = "ABCDEFGH"[phase["decision"]["option"]]
                assert f"imagined (option {letter})" in page


def test_the_report_states_the_measured_fidelity_or_nothing() -> None:
    from ups import tasks

    task = tasks.get("nut_square")
    measured = task.simulated().shipped_fidelity()
    note = fidelity_note(task)
    if measured is None:
        assert note is None
        return
    assert note is not None
    for phase in measured["proposals"]:
        assert f"{phase['agreement']:.0%} of {phase['phase']} cases ({phase['compared']})" in note


def test_no_fidelity_figure_is_made_up(monkeypatch: pytest.MonkeyPatch) -> None:
    from ups import tasks

    task: Task = tasks.get("nut_square")
    monkeypatch.setattr(type(task.simulated()), "shipped_fidelity", lambda self: None)
    assert fidelity_note(task) is None
