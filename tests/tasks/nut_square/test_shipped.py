"""What ships with the square-nut task is what its manifests say made it."""

from __future__ import annotations

import hashlib
import json

from ups import tasks
from ups.records import read_records
from ups.tasks.nut_square.shipped import (
    BENCHMARK_DIR,
    ENSEMBLE_DIR,
    FIDELITY_FILE,
    POLICY_DIR,
    THRESHOLD_FILE,
    WORLD_MODEL_DIR,
    asset_path,
    shipped_ensemble,
    shipped_fidelity,
)
from ups.types import Episode


def _sha(name: str) -> str:
    return hashlib.sha256((asset_path(name) / "model.safetensors").read_bytes()).hexdigest()


def test_the_shipped_episodes_were_made_with_the_shipped_weights() -> None:
    manifest = json.loads((asset_path(BENCHMARK_DIR) / "manifest.json").read_text())
    assert manifest["weights_sha256"] == {
        "policy": {"model.safetensors": _sha(POLICY_DIR)},
        "world_model": {"model.safetensors": _sha(WORLD_MODEL_DIR)},
    }
    assert manifest["command"].startswith("ups bench sim ")
    proposer = manifest["config"]["steering"]["proposer"]
    assert (proposer["policy_dir"], proposer["world_model_dir"]) == ("", "")
    for split, count in manifest["episodes"].items():
        episodes = [
            Episode.from_dict(r) for r in read_records(asset_path(BENCHMARK_DIR) / f"{split}.jsonl")
        ]
        assert len(episodes) == count
        # every real option says which outcome it is: labels and users never parse sentences
        assert all(o.outcome for e in episodes for q in e.queries for o in q.options[:-1])


def test_the_shipped_fidelity_was_measured_on_the_shipped_models() -> None:
    measured = shipped_fidelity()
    assert measured is not None
    assert measured["world_model"] == measured["policy"] == "shipped"
    assert measured["command"].startswith("ups task nut-square fidelity")
    assert {p["phase"] for p in measured["proposals"]} == set(tasks.get("nut_square").phases)
    assert (asset_path(WORLD_MODEL_DIR) / FIDELITY_FILE).is_file()


def test_the_shipped_ensemble_threshold_holds_for_the_shipped_members() -> None:
    folders, threshold = shipped_ensemble()
    record = json.loads((asset_path(ENSEMBLE_DIR) / THRESHOLD_FILE).read_text())
    assert record["base"] == "shipped" and threshold == record["threshold"] > 0
    assert record["command"].startswith("ups task nut-square export-ensemble")
    assert len(folders) >= 2  # with the base policy, an ensemble of at least three
    for folder in folders:
        weights = hashlib.sha256((folder / "model.safetensors").read_bytes()).hexdigest()
        assert record["weights_sha256"][folder.name] == weights
        # a member differs from the shipped policy by its training seed only
        member = json.loads((folder / "config.json").read_text())["policy"]
        base = json.loads((asset_path(POLICY_DIR) / "config.json").read_text())["policy"]
        assert member == base and weights != _sha(POLICY_DIR)
