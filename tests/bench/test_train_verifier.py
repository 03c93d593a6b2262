"""``ups train-verifier``'s head stages: which examples they fit on and with what targets, and
the checks on an existing adapter they fit heads to (before any model is loaded)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ups import tasks
from ups.bench.train_verifier import (
    VerifierTrainingConfig,
    check_adapter_source,
    intent_examples,
    item_examples,
)
from ups.verify.adaptation.dataset import DataConfig, training_data
from ups.verify.adaptation.examples import Example
from ups.verify.backends.base import Message
from ups.verify.paths import shipped_adapter_dir
from ups.verify.prompts import PromptRole


def example(role: PromptRole, answer: str) -> Example:
    return Example(role, (Message("user", "-"),), answer, "pnp_cup", "direction")


def test_the_head_fits_on_item_listing_prompts_with_their_replies_as_targets() -> None:
    examples = [
        example(PromptRole.COT_SCORE, "A: .5\nB: .5"),
        example(PromptRole.VANILLA_SCORE, "A: .05\nB: .9\nC: .05"),
        example(PromptRole.INTENT_HYPOTHESES, "1. left\n2. right"),
        example(PromptRole.INTENT_PROBABILITIES, "A: .95\nB: .05"),
        example(PromptRole.INTENT_OPTION_SCORE, "A: 1\nB: 0"),
    ]
    chosen = item_examples(examples, 1)
    assert [e.role for e, _ in chosen] == [PromptRole.VANILLA_SCORE]
    assert chosen[0][1] == pytest.approx((0.05, 0.9, 0.05))
    every = item_examples(examples, 10)
    assert [e.role for e, _ in every] == [
        PromptRole.VANILLA_SCORE,
        PromptRole.INTENT_OPTION_SCORE,
    ]
    assert every[1][1] == pytest.approx((1.0, 0.0))


def test_the_intent_head_fits_on_the_first_instructions_with_their_intents_as_targets() -> None:
    from ups.verify.intent_head import IntentHeadConfig

    data = training_data(
        tasks.verification_domains(), tasks.evaluation_instructions(), DataConfig(instructions=40)
    )
    chosen = intent_examples(data, IntentHeadConfig(intent_examples=12), seed=2)
    assert [spec for _, spec, _ in chosen] == data.instructions[:12]
    assert {len(spec.intents) for _, spec, _ in chosen} == {1, 2}  # both kinds are fitted on
    for example, spec, target in chosen:
        assert example.role is PromptRole.INTENT_PROBABILITIES
        assert f'"{spec.text}"' in example.messages[-1].content
        book = next(d.phrasebook for d in tasks.verification_domains() if d.task == spec.task)
        listed = [
            line[3:] for line in example.messages[-1].content.splitlines() if line[1:3] == ") "
        ]
        assert sorted(listed) == sorted(book.intents.values())
        if len(spec.intents) == 2:
            assert target == pytest.approx((0.5, 0.5))
        else:
            meant = listed.index(book.intents[spec.intents[0]])
            assert target[meant] == pytest.approx(0.95) and sum(target) == pytest.approx(1.0)


def copy_shipped(tmp_path: Path) -> Path:
    folder = tmp_path / "adapter"
    shutil.copytree(shipped_adapter_dir(), folder)
    return folder


def test_the_shipped_adapter_is_a_valid_source_for_the_default_settings(tmp_path: Path) -> None:
    manifest = check_adapter_source(VerifierTrainingConfig(), shipped_adapter_dir())
    assert manifest["adapter_sha256"]


def test_an_adapter_trained_on_other_data_or_altered_is_refused(tmp_path: Path) -> None:
    folder = copy_shipped(tmp_path)
    other = VerifierTrainingConfig(data=DataConfig(seed=1))
    with pytest.raises(ValueError, match="other data settings"):
        check_adapter_source(other, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["adapter_sha256"] = "0" * 64
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match=r"is not the adapter its manifest\.json describes"):
        check_adapter_source(VerifierTrainingConfig(), folder)


def test_a_folder_without_an_adapter_is_a_one_line_error(
    one_line_error: Callable[[list[str], str], None], tmp_path: Path
) -> None:
    one_line_error(
        ["train-verifier", "--adapter-from", str(tmp_path), "--run-dir", str(tmp_path / "run")],
        f"error: --adapter-from {tmp_path}: needs adapter.safetensors and manifest.json",
    )
    assert not (tmp_path / "run").exists()


def test_a_tiny_run_trains_the_adapter_then_the_head_and_exports_both(tmp_path: Path) -> None:
    """The whole command on a tiny configuration: the head is fitted to the run's own adapter,
    its features resume from their chunks (a rerun gives the same bytes), and the export holds
    what ``local:ups-verifier`` loads."""
    import torch

    from ups.bench.train_verifier import (
        FEATURES_DIR,
        INTENT_FEATURES_DIR,
        export_adapter,
        train_verifier,
    )
    from ups.verify.adaptation.trainer import AdapterConfig
    from ups.verify.intent_head import INTENT_HEAD_FILE, IntentHeadConfig
    from ups.verify.item_head import ITEM_HEAD_FILE, ItemHeadConfig

    torch.set_num_threads(1)
    config = VerifierTrainingConfig(
        data=DataConfig(instructions=60, examples=24),  # 6 of them vanilla or option-given-intent
        adapter=AdapterConfig(top_layers=1, rank=2, epochs=1, accumulation=4, dtype="float32"),
        item_head=ItemHeadConfig(head_blocks=3, head_examples=6, head_steps=20),
        intent_head=IntentHeadConfig(
            intent_blocks=2, intent_examples=70, intent_steps=20, intent_fits=2
        ),
    )
    run = tmp_path / "run"
    summary = train_verifier(config, run, progress=False)
    assert summary["item_head_examples"] == sum(summary["item_head_roles"].values()) == 6
    assert len(list((run / FEATURES_DIR).glob("*/*.npz"))) == 1
    assert summary["intent_head_examples"] == 70
    assert summary["intent_head_instructions_beyond_the_pool"] == 10  # the pool is 60
    assert summary["intent_head_max_jaccard_to_evaluation"] <= 0.8
    assert len(list((run / INTENT_FEATURES_DIR).glob("*/*.npz"))) == 2  # chunks of 50
    again = train_verifier(config, run, progress=False)
    assert again["item_head_sha256"] == summary["item_head_sha256"]
    assert again["intent_head_sha256"] == summary["intent_head_sha256"]
    target = tmp_path / "assets"
    export_adapter(run, target)
    manifest = json.loads((target / "manifest.json").read_text())
    assert manifest["item_head_sha256"] == summary["item_head_sha256"]
    assert (target / ITEM_HEAD_FILE).read_bytes() == (run / ITEM_HEAD_FILE).read_bytes()
    assert (target / INTENT_HEAD_FILE).read_bytes() == (run / INTENT_HEAD_FILE).read_bytes()

    # the two fits (seeds 2 and 3, the mean's losses); one fit on the same features is the first
    from dataclasses import asdict, replace

    from ups.bench.train_verifier import train_intent_head
    from ups.runs import RunDir
    from ups.verify.intent_head import IntentHead, IntentHeadEnsemble, load_intent_reader

    ensemble = load_intent_reader(run / INTENT_HEAD_FILE)
    assert isinstance(ensemble, IntentHeadEnsemble) and len(ensemble.members) == 2
    assert [f["seed"] for f in summary["intent_head_each_fit"]] == [2, 3]
    losses = [f["validation_loss"] for f in summary["intent_head_each_fit"]]
    assert summary["intent_head_validation_loss"] == pytest.approx(sum(losses) / 2)
    one = replace(config.intent_head, intent_fits=1)
    data = training_data(tasks.verification_domains(), tasks.evaluation_instructions(), config.data)
    run_dir = RunDir.open(run, kind="train-verifier", config=asdict(config))
    chosen = intent_examples(data, one, seed=2)
    fields = train_intent_head(one, run_dir, chosen, 60, config.base, seed=2, progress=False)
    single = IntentHead.load(run / INTENT_HEAD_FILE)
    assert np.array_equal(ensemble.members[0].line_projection, single.line_projection)
    assert not np.array_equal(ensemble.members[1].line_projection, single.line_projection)
    assert fields["intent_head_validation_loss"] == losses[0]


def test_more_intent_prompts_than_instructions_continue_the_adapters_pool() -> None:
    """Beyond the adapter's pool the intent prompts come from the same generator gone on: the
    pool's instructions first, then new distinct ones that the evaluation guard admits."""
    from ups.verify.adaptation.guard import EvaluationGuard, normalise
    from ups.verify.intent_head import IntentHeadConfig

    data = training_data(
        tasks.verification_domains(), tasks.evaluation_instructions(), DataConfig(instructions=30)
    )
    chosen = intent_examples(data, IntentHeadConfig(intent_examples=90), seed=2)
    specs = [spec for _, spec, _ in chosen]
    assert specs[:30] == data.instructions
    assert len({normalise(s.text) for s in specs}) == 90
    guard = EvaluationGuard(tasks.evaluation_instructions())
    assert all(guard.accept(s.text) for s in specs[30:])
    within = intent_examples(data, IntentHeadConfig(intent_examples=30), seed=2)
    assert [e for e, _, _ in chosen[:30]] == [e for e, _, _ in within]  # same prompts, too


def test_feature_chunks_are_reused_by_a_longer_list_with_the_same_start(tmp_path: Path) -> None:
    from ups.bench.train_verifier import FEATURE_CHUNK, _chunked_features
    from ups.runs import RunDir

    run = RunDir.open(tmp_path / "run", kind="test", config={})
    calls: list[int] = []

    def read(item: int) -> dict[str, Any]:
        calls.append(item)
        return {"x": np.full(3, float(item))}

    def features(items: list[int], source: dict[str, Any]) -> list[dict[str, Any]]:
        return _chunked_features(run, "f", source, items, str, read, "test", False)

    first = list(range(FEATURE_CHUNK + 5))
    features(first, {"adapter": "a"})
    assert calls == first
    calls.clear()
    longer = features(list(range(2 * FEATURE_CHUNK + 5)), {"adapter": "a"})
    # the first chunk is reused; the second changed its items, so it is read again
    assert calls == list(range(FEATURE_CHUNK, 2 * FEATURE_CHUNK + 5))
    assert [float(r["x"][0]) for r in longer] == list(range(2 * FEATURE_CHUNK + 5))
    calls.clear()
    features(first, {"adapter": "b"})  # another adapter never reuses a chunk
    assert calls == first
