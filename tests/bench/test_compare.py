"""The side-by-side table reads each run's own numbers into the right row and column."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.narration_runs import results, write
from ups.bench.compare import (
    ComparisonError,
    NarrationRun,
    comparison_markdown,
    find_runs,
    write_comparison,
)


def test_rows_and_cells_come_from_each_run(tmp_path: Path) -> None:
    write(tmp_path / "b" / "pnp_cup", results("pnp_cup", "vanilla (local:smollm2)", 0.9, 1.25))
    write(
        tmp_path / "a" / "nut_square",
        results("nut_square", "logits (local:ups-verifier)", 0.8, 2.0),
    )
    runs = find_runs([tmp_path])
    assert [(r.task, r.backend, r.score) for r in runs] == [
        ("nut_square", "local:ups-verifier", "logits"),
        ("pnp_cup", "local:smollm2", "vanilla"),
    ]
    # composition counts the scored episodes; the unscorable ones come on top
    assert runs[1].unscorable == 3 and runs[1].episodes == 123
    markdown, table, figure = write_comparison(runs, tmp_path / "out")
    text = markdown.read_text()
    # header: verifier, inform., unscorable, q-hat, method, then coverage / clarify / size for
    # the three categories in order
    row = next(
        line for line in text.splitlines() if "smollm2 vanilla | " in line and "| CP |" in line
    )
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:5] == ["local:smollm2 vanilla", "+0.432", "3/123", "0.700", "CP"]
    assert cells[5:] == ["0.90", "0.50", "0.50", "0.25", "0.25", "0.25", "1.25", "3.00", "3.00"]
    assert text.index("### nut_square") < text.index("### pnp_cup")
    assert len(json.loads(table.read_text())) == 2
    assert figure.stat().st_size > 0


def test_a_run_written_before_a_metric_existed_shows_a_dash(tmp_path: Path) -> None:
    data = results("pnp_cup", "vanilla (local:smollm2)", 0.9, 1.25)
    for by_category in data["metrics"].values():
        for cell in by_category.values():
            del cell["episode_set_size"]
    write(tmp_path / "old" / "pnp_cup", data)
    (run,) = find_runs([tmp_path])
    assert run.value("CP", "straightforward", "episode_set_size") is None
    assert run.value("CP", "straightforward", "coverage") == 0.9
    row = next(
        line
        for line in comparison_markdown([run]).splitlines()
        if "| CP |" in line and "smollm2" in line
    )
    assert [c.strip() for c in row.strip("|").split("|")][-3:] == ["-", "-", "-"]


def test_a_category_without_episodes_shows_as_a_dash(tmp_path: Path) -> None:
    data = results("insert_block", "cot (local:smollm2)", 0.9, 1.0)
    for by_category in data["metrics"].values():
        del by_category["incapable"]
    write(tmp_path / "run", data)
    (run,) = find_runs([tmp_path])
    assert run.value("CP", "incapable", "coverage") is None
    row = next(line for line in comparison_markdown([run]).splitlines() if "| CP |" in line)
    assert row.rstrip(" |").endswith("1.00 | 3.00 | -")
    write_comparison([run], tmp_path / "out")  # the figure draws the missing bar as 0


def test_a_file_that_is_no_narration_result_is_named(tmp_path: Path) -> None:
    write(tmp_path / "sim", {"config": {"task": "nut_square"}, "steering": {}})
    with pytest.raises(ComparisonError, match="not a narration benchmark result"):
        find_runs([tmp_path])
    data = results("nut_square", "a verifier without backend", 0.9, 1.0)
    (tmp_path / "sim" / "results.json").write_text(json.dumps(data))
    with pytest.raises(ComparisonError, match="names no backend"):
        NarrationRun.from_results(tmp_path / "sim" / "results.json")


def test_the_reading_a_run_manifest_records_tells_two_runs_of_one_verifier_apart(
    tmp_path: Path,
) -> None:
    for reading in ("tokens", "head"):
        folder = tmp_path / reading / "nut_square"
        write(folder, results("nut_square", "vanilla (local:ups-verifier)", 0.9, 1.0))
        manifest = {"config": {"verifier": {"llm": "local:ups-verifier", "value_reading": reading}}}
        (folder / "manifest.json").write_text(json.dumps(manifest))
    write(
        tmp_path / "old" / "nut_square",
        results("nut_square", "vanilla (local:ups-verifier)", 0.9, 1.0),
    )
    logits = tmp_path / "logits" / "nut_square"
    write(logits, results("nut_square", "logits (local:ups-verifier)", 0.9, 1.0))
    (logits / "manifest.json").write_text(json.dumps(manifest))
    chain = tmp_path / "chain" / "nut_square"
    write(chain, results("nut_square", "bayesian_intent (local:ups-verifier)", 0.9, 1.0))
    verifier = {"llm": "local:ups-verifier", "value_reading": "head", "intent_reading": "reply"}
    (chain / "manifest.json").write_text(json.dumps({"config": {"verifier": verifier}}))
    runs = find_runs([tmp_path])
    # letter logits read no reported probabilities: whatever the manifest says, no reading
    assert [r.verifier for r in runs] == [
        "local:ups-verifier bayesian_intent [head, reply intents]",
        "local:ups-verifier logits",
        "local:ups-verifier vanilla",
        "local:ups-verifier vanilla [head]",
        "local:ups-verifier vanilla [tokens]",
    ]
