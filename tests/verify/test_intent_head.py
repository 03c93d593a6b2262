"""The intent head: its formula by hand, its file, and fitting a known synthetic rule."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ups.config import SettingError
from ups.verify.intent_head import (
    IntentFeatures,
    IntentHead,
    IntentHeadConfig,
    IntentHeadEnsemble,
    fit_intent_head,
    load_intent_reader,
)
from ups.verify.item_head import ItemHead

F32 = np.float32


def hand_head(open_bias: float) -> IntentHead:
    """Width 2, rank 1: the instruction's first coordinate times each line's first."""
    return IntentHead(
        blocks=3,
        instruction_mean=np.zeros(2, F32),
        instruction_scale=np.ones(2, F32),
        line_mean=np.zeros(2, F32),
        line_scale=np.ones(2, F32),
        instruction_projection=np.array([[1.0], [0.0]], F32),
        line_projection=np.array([[1.0], [0.0]], F32),
        open_weight=np.zeros(2, F32),
        open_bias=np.array([open_bias], F32),
    )


def test_probabilities_by_hand() -> None:
    features = IntentFeatures(np.array([2.0, 7.0], F32), np.array([[1.0, 5.0], [-1.0, 3.0]], F32))
    # scores 2 and -2; the gate sigmoid(0) = 1/2 leaves half the mass open, a quarter each
    matched = math.exp(2) / (math.exp(2) + math.exp(-2))
    expected = [0.5 * matched + 0.25, 0.5 * (1 - matched) + 0.25]
    assert hand_head(0.0).probabilities(features) == pytest.approx(expected, abs=1e-6)


def test_an_open_instruction_spreads_evenly_over_any_number_of_intents() -> None:
    lines = np.array([[3.0, 0.0], [-1.0, 0.0], [0.5, 0.0]], F32)
    features = IntentFeatures(np.array([4.0, 0.0], F32), lines)
    assert hand_head(40.0).probabilities(features) == pytest.approx([1 / 3] * 3, abs=1e-9)
    committed = hand_head(-40.0).probabilities(features)  # scores 12, -4 and 2
    total = math.exp(12) + math.exp(-4) + math.exp(2)
    expected = [math.exp(12) / total, math.exp(-4) / total, math.exp(2) / total]
    assert committed == pytest.approx(expected, abs=1e-9)


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    head = hand_head(0.3)
    loaded = IntentHead.load(head.save(tmp_path / "intent_head.safetensors"))
    assert loaded.blocks == 3
    for name in ("instruction_projection", "line_projection", "open_bias", "line_scale"):
        assert np.array_equal(getattr(loaded, name), getattr(head, name))


def test_an_item_head_file_is_not_an_intent_head(tmp_path: Path) -> None:
    item = ItemHead(2, np.zeros(2, F32), np.ones(2, F32), np.ones(2, F32))
    with pytest.raises(ValueError, match="not an intent head"):
        IntentHead.load(item.save(tmp_path / "item_head.safetensors"))


def test_an_ensemble_reads_its_members_mean_by_hand() -> None:
    features = IntentFeatures(np.array([2.0, 7.0], F32), np.array([[1.0, 5.0], [-1.0, 3.0]], F32))
    # scores 2 and -2 in both; the gates sigmoid(0) = 1/2 and sigmoid(-40) ~ 0
    matched = math.exp(2) / (math.exp(2) + math.exp(-2))
    half_open = [0.5 * matched + 0.25, 0.5 * (1 - matched) + 0.25]
    closed = [matched, 1 - matched]
    expected = [(a + b) / 2 for a, b in zip(half_open, closed, strict=True)]
    ensemble = IntentHeadEnsemble((hand_head(0.0), hand_head(-40.0)))
    assert ensemble.blocks == 3
    assert ensemble.probabilities(features) == pytest.approx(expected, abs=1e-9)


def test_a_file_gives_back_the_head_or_ensemble_saved_in_it(tmp_path: Path) -> None:
    single = hand_head(0.3)
    assert isinstance(load_intent_reader(single.save(tmp_path / "one.safetensors")), IntentHead)
    ensemble = IntentHeadEnsemble((hand_head(0.3), hand_head(-1.0), hand_head(2.0)))
    loaded = load_intent_reader(ensemble.save(tmp_path / "three.safetensors"))
    assert isinstance(loaded, IntentHeadEnsemble) and len(loaded.members) == 3
    for saved, read in zip(ensemble.members, loaded.members, strict=True):
        assert read.blocks == 3 and np.array_equal(read.open_bias, saved.open_bias)
    with pytest.raises(ValueError, match="not an intent head"):
        IntentHead.load(tmp_path / "three.safetensors")
    from safetensors.numpy import save_file

    partial = tmp_path / "partial.safetensors"
    save_file({"0.instruction_mean": np.zeros(2, F32)}, str(partial), metadata={"blocks": "3"})
    with pytest.raises(ValueError, match="not an intent head ensemble"):
        load_intent_reader(partial)


def test_an_ensembles_file_bytes_do_not_vary_from_save_to_save(tmp_path: Path) -> None:
    """The manifest records the file's sha256, and a rerun must reproduce it. (Two metadata
    entries were written in a different order from one save to the next.)"""
    ensemble = IntentHeadEnsemble((hand_head(0.3), hand_head(-1.0)))
    saved = {ensemble.save(tmp_path / f"{i}.safetensors").read_bytes() for i in range(6)}
    assert len(saved) == 1


def test_an_ensemble_needs_two_heads_of_one_block_and_width() -> None:
    with pytest.raises(ValueError, match="at least two heads"):
        IntentHeadEnsemble((hand_head(0.0),))
    deeper = IntentHead(**{**hand_head(0.0).__dict__, "blocks": 4})
    with pytest.raises(ValueError, match="same block and width"):
        IntentHeadEnsemble((hand_head(0.0), deeper))


def test_shapes_that_disagree_are_refused() -> None:
    good = hand_head(0.0)
    with pytest.raises(ValueError, match="disagree in shape"):
        IntentHead(**{**good.__dict__, "line_projection": np.ones((2, 2), F32)})
    with pytest.raises(ValueError, match="vector and a matrix"):
        IntentFeatures(np.zeros((1, 2), F32), np.zeros((2, 2), F32))
    with pytest.raises(ValueError, match="do not fit"):
        good.probabilities(IntentFeatures(np.zeros(3, F32), np.zeros((2, 3), F32)))


def synthetic(
    rng: np.random.Generator, n: int, width: int = 6
) -> tuple[list[IntentFeatures], list[list[float]], list[int | None]]:
    """Instructions whose coordinate 0 says the side (+1 or -1; 0 when they leave it open, and
    then coordinate 2 says so, as the words of an open request would), two intents whose
    coordinate 1 is their side, in random order; the rest is noise."""
    features, targets, meant = [], [], []
    for _ in range(n):
        side = int(rng.choice([-1, 0, 1]))
        order = rng.permutation([-1, 1])
        instruction = rng.normal(0, 0.3, width).astype(F32)
        instruction[0] += 1.5 * side
        instruction[2] += 1.5 * (side == 0)
        lines = rng.normal(0, 0.3, (2, width)).astype(F32)
        lines[:, 1] += order
        features.append(IntentFeatures(instruction, lines))
        if side == 0:
            targets.append([0.5, 0.5])
            meant.append(None)
        else:
            targets.append([0.95 if s == side else 0.05 for s in order])
            meant.append(int(np.flatnonzero(order == side)[0]))
    return features, targets, meant


def test_fitting_learns_the_rule_on_fresh_prompts_and_is_deterministic() -> None:
    config = IntentHeadConfig(intent_blocks=2, intent_rank=2, intent_steps=300)
    features, targets, _ = synthetic(np.random.default_rng(0), 300)
    fit = fit_intent_head(features, targets, config)
    again = fit_intent_head(features, targets, config)
    assert np.array_equal(fit.head.line_projection, again.head.line_projection)
    assert fit.head.blocks == 2 and 0 < fit.best_step <= 300
    fresh, _, meant = synthetic(np.random.default_rng(1), 300)
    intended, spread = [], []
    for f, m in zip(fresh, meant, strict=True):
        p = fit.head.probabilities(f)
        if m is None:
            spread.append(float(p.min()))
        else:
            intended.append(float(p[m]))
    # the sides are 1.5 / 0.3 = 5 noise widths apart: the rule is all but certain
    assert np.mean(intended) > 0.85 and np.mean(np.array(intended) > 0.5) > 0.95
    assert np.mean(spread) > 0.4
    untrained = fit_intent_head(features, targets, IntentHeadConfig(intent_steps=1))
    assert fit.validation_loss < untrained.validation_loss


def test_fitting_refuses_targets_that_do_not_fit() -> None:
    features, targets, _ = synthetic(np.random.default_rng(0), 5)
    with pytest.raises(ValueError, match="does not fit 2 intents"):
        fit_intent_head(features, [[1.0, 0.0, 0.0], *targets[1:]], IntentHeadConfig())
    with pytest.raises(ValueError, match="at least 5"):
        fit_intent_head(features[:4], targets[:4], IntentHeadConfig())
    with pytest.raises(SettingError):
        IntentHeadConfig(intent_validation=1.0)
