"""Run directories: manifests record provenance and refuse to mix experiments."""

from __future__ import annotations

from pathlib import Path

import pytest

from ups.runs import RunDir, RunDirMismatchError


def test_manifest_records_config_and_versions(tmp_path: Path) -> None:
    run = RunDir.open(
        tmp_path / "run",
        kind="bench-narration",
        config={"task": "nut_square"},
        seeds={"episodes": 3},
    )
    manifest = run.manifest
    assert manifest["kind"] == "bench-narration"
    assert manifest["config"] == {"task": "nut_square"}
    assert manifest["seeds"] == {"episodes": 3}
    assert "numpy" in manifest["versions"] and "python" in manifest["versions"]
    run.record_output("results.json", "metrics per method")
    assert run.manifest["outputs"] == {"results.json": "metrics per method"}


def test_reopening_resumes_the_same_experiment(tmp_path: Path) -> None:
    RunDir.open(tmp_path, kind="k", config={"a": 1})
    again = RunDir.open(tmp_path, kind="k", config={"a": 1})
    assert len(again.manifest["resumed"]) == 1


@pytest.mark.parametrize(
    ("kind", "config", "seeds"),
    [("k", {"a": 2}, {}), ("other", {"a": 1}, {}), ("k", {"a": 1}, {"s": 1})],
)
def test_reopening_with_another_experiment_is_refused(
    tmp_path: Path, kind: str, config: dict[str, int], seeds: dict[str, int]
) -> None:
    RunDir.open(tmp_path, kind="k", config={"a": 1})
    with pytest.raises(RunDirMismatchError):
        RunDir.open(tmp_path, kind=kind, config=config, seeds=seeds)
