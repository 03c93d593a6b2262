"""``ups bench narration | audit | sim`` from the command line."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from bench.narration_runs import results, write
from ups.bench.sim import SimBenchConfig
from ups.cli import bench
from ups.cli.main import app

runner = CliRunner()


OneLineError = Callable[[list[str], str], None]


def test_narration_for_all_tasks_writes_tables_json_and_figures(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["bench", "narration", "--task", "all", "--run-dir", str(tmp_path), "--no-progress"]
    )
    assert result.exit_code == 0, result.output
    for task in ("nut_square", "pnp_cup", "insert_block"):
        saved = json.loads((tmp_path / task / "results.json").read_text())
        assert saved["config"]["task"] == task
        assert (tmp_path / task / "uq_bars.png").stat().st_size > 0
        assert (tmp_path / task / "calibration_scores.png").stat().st_size > 0
        assert task in result.output
    assert result.output.count("q-hat:") == 3


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--task", "stacking"], "error: --task stacking: must be one of nut_square"),
        (["--verifier", "oracle"], "error: --verifier oracle: unknown verifier"),
        (["--k", "-1"], "error: --k -1: must be at least 1"),
        (["--epsilon", "0"], "error: --epsilon 0.0: must be strictly between 0 and 1"),
        (["--rule", "kno"], "error: --rule kno: must be one of ups, knowno"),
        (["--score", "magic"], "error: --score magic: must be one of vanilla"),
        (
            ["--verifier", "noise-model:sharpness=x"],
            "error: --verifier noise-model:sharpness=x",
        ),
        (
            ["--verifier", "llm:local:smollm2", "--cache-mode", "sometimes"],
            "error: --cache-mode sometimes: must be one of rw, ro, off",
        ),
        (
            ["--verifier", "llm:local:smollm2", "--value-reading", "digits"],
            "error: --value-reading digits: must be one of head, tokens, text",
        ),
    ],
)
def test_narration_rejects_bad_values_on_one_line(
    args: list[str], message: str, tmp_path: Path, one_line_error: OneLineError
) -> None:
    one_line_error(["bench", "narration", *args, "--run-dir", str(tmp_path / "run")], message)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--n", "-5"], "error: --n -5: must be at least 1"),
        (["--n", "five"], "error: --n five: expected comma-separated int values"),
        (["--epsilon", "1.5"], "error: --epsilon 1.5: must be strictly between 0 and 1"),
        (["--rule", "ups,maybe"], "error: --rule ups,maybe: must be a non-empty list"),
        (["--splits", "0"], "error: --splits 0: must be at least 1"),
        (["--scored", "/missing.jsonl"], "error: --scored /missing.jsonl: must be an existing"),
    ],
)
def test_audit_rejects_bad_values_on_one_line(
    args: list[str], message: str, tmp_path: Path, one_line_error: OneLineError
) -> None:
    one_line_error(["bench", "audit", *args, "--out", str(tmp_path / "out")], message)
    assert not (tmp_path / "out").exists()


def _corrupt_cache(tmp_path: Path) -> Path:
    path = tmp_path / "corrupt.sqlite3"
    path.write_bytes(b"this is not a database" * 100)
    return path


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--epsilon", "1.5"], "error: --epsilon 1.5: must be strictly between 0 and 1"),
        (["--llm", "nonsense:thing"], "error: --llm nonsense:thing: expected one of local:"),
        (["--k", "0"], "error: --k 0: must be at least 1"),
        (["--n-test", "-2"], "error: --n-test -2: must be at least 1"),
        (["--methods", "base,magic"], "error: --methods base,magic: must be a non-empty list"),
        (["--scores", "logits,guess"], "error: --scores logits,guess: must be a non-empty list"),
        (["--world-model", "dreamer"], "error: --world-model dreamer: must be one of learned"),
        (["--horizons", "grasp=ten"], "error: --horizons grasp=ten: expected name=integer"),
        (["--task", "pnp_cup"], "error: --task pnp_cup: must be one of nut_square"),
        (["--clarify", "shout"], "error: --clarify shout: must be one of free_text"),
    ],
)
def test_sim_rejects_bad_values_before_collecting_anything(
    args: list[str], message: str, tmp_path: Path, one_line_error: OneLineError
) -> None:
    one_line_error(["bench", "sim", *args, "--run-dir", str(tmp_path / "run")], message)
    assert not (tmp_path / "run").exists()


def test_sim_rejects_a_corrupt_cache_before_collecting_anything(
    tmp_path: Path, one_line_error: OneLineError
) -> None:
    cache = _corrupt_cache(tmp_path)
    one_line_error(
        ["bench", "sim", "--quick", "--cache", str(cache), "--run-dir", str(tmp_path / "run")],
        f"error: --cache {cache}: not a usable response cache",
    )
    assert not (tmp_path / "run").exists()


def test_sim_quick_keeps_every_option_given(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``--quick --k 10`` once ran with k = 3: an option equal to the default was dropped."""
    built: list[SimBenchConfig] = []

    class Captured:
        def __init__(self, config: SimBenchConfig, run_dir: Path, **_: Any) -> None:
            built.append(config)
            run_dir.mkdir(parents=True)
            (run_dir / "results.md").write_text("# captured\n")

        def run_all(self) -> None:
            return None

    monkeypatch.setattr(bench, "SimBenchmark", Captured)
    for extra, expected_k in (([], 3), (["--k", "10"], 10), (["--k", "7"], 7)):
        run_dir = tmp_path / f"k{expected_k}"
        args = ["bench", "sim", "--quick", *extra, "--run-dir", str(run_dir)]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        config = built[-1]
        assert config.steering.proposer.k == expected_k
        # the rest of the quick preset stays
        assert (config.n_calibration, config.scores) == (2, ("logits",))
    full = runner.invoke(app, ["bench", "sim", "--n-test", "5", "--run-dir", str(tmp_path / "f")])
    assert full.exit_code == 0 and built[-1].n_test == 5 and built[-1].steering.proposer.k == 10


def test_audit_on_synthetic_and_on_scored_episodes(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "bench",
            "audit",
            "--n",
            "30",
            "--epsilon",
            "0.1,0.2",
            "--rule",
            "ups,knowno",
            "--splits",
            "300",
            "--out",
            str(tmp_path / "synthetic"),
        ],
    )
    assert result.exit_code == 0, result.output
    cells = json.loads((tmp_path / "synthetic" / "audit.json").read_text())
    assert len(cells) == 4 and all(c["within_bounds"] for c in cells)
    assert (tmp_path / "synthetic" / "audit.png").stat().st_size > 0

    narrated = runner.invoke(
        app, ["bench", "narration", "--run-dir", str(tmp_path / "run"), "--no-progress"]
    )
    assert narrated.exit_code == 0, narrated.output
    scored = [str(tmp_path / "run" / "scored" / f"{s}.jsonl") for s in ("calibration", "test")]
    result = runner.invoke(
        app,
        [
            "bench",
            "audit",
            "--n",
            "60",
            "--epsilon",
            "0.15",
            "--rule",
            "ups",
            "--splits",
            "200",
            "--scored",
            scored[0],
            "--scored",
            scored[1],
            "--out",
            str(tmp_path / "scored"),
        ],
    )
    assert result.exit_code == 0, result.output
    (cell,) = json.loads((tmp_path / "scored" / "audit.json").read_text())
    assert cell["n_calibration"] == 60 and cell["n_test"] == 60


def test_compare_rejects_what_is_not_a_narration_run(
    tmp_path: Path, one_line_error: OneLineError
) -> None:
    one_line_error(["bench", "compare", str(tmp_path / "absent")], "error: RUNS ")
    one_line_error(["bench", "compare", str(tmp_path)], "error: RUNS ")
    (tmp_path / "results.json").write_text(json.dumps({"steering": {}}))
    one_line_error(
        ["bench", "compare", str(tmp_path), "--out", str(tmp_path / "out")], "error: RUNS "
    )
    assert not (tmp_path / "out").exists()


def test_compare_prints_the_reading_label_as_text(tmp_path: Path) -> None:
    """Rich would take "[head]" for a markup tag and print nothing of it."""
    folder = tmp_path / "run" / "nut_square"
    write(folder, results("nut_square", "vanilla (local:ups-verifier)", 0.9, 1.5))
    verifier = {"llm": "local:ups-verifier", "value_reading": "head"}
    (folder / "manifest.json").write_text(json.dumps({"config": {"verifier": verifier}}))
    result = runner.invoke(
        app, ["bench", "compare", str(tmp_path / "run"), "--out", str(tmp_path / "out")]
    )
    assert result.exit_code == 0, result.output
    assert "vanilla [head]" in result.output


def test_clarification_checks_its_calibration_file(
    tmp_path: Path, one_line_error: OneLineError
) -> None:
    absent = tmp_path / "calibration.jsonl"
    one_line_error(
        ["bench", "clarification", "--calibration", str(absent), "--llm", "local:smollm2"],
        f"error: --calibration {absent}: must be a JSONL file",
    )
    absent.write_text("")
    one_line_error(
        ["bench", "clarification", "--calibration", str(absent), "--llm", "local:smollm2"],
        f"error: --calibration {absent}: holds no scored episodes",
    )
    one_line_error(
        ["bench", "clarification", "--calibration", str(absent), "--llm", "nonsense:x"],
        "error: --llm nonsense:x",
    )
