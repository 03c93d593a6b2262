"""The item head: where item lines end, its arithmetic, persistence, and that fitting recovers a
known rule from synthetic features."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ups.config import SettingError
from ups.verify.item_head import ItemHead, ItemHeadConfig, fit_item_head, item_line_ends

TEXT = (
    "Option A) is mentioned in passing.\n"
    "The options:\n"
    "A) left.\n"
    "B) right side\n"
    "C) none\n"
    "Reply with A: ..."
)


def test_line_ends_are_the_last_character_of_each_lettered_line() -> None:
    ends = item_line_ends(TEXT, ["A", "B", "C"])
    assert [TEXT[e] for e in ends] == [".", "e", "e"]
    assert [TEXT[: e + 1].splitlines()[-1] for e in ends] == [
        "A) left.",
        "B) right side",
        "C) none",
    ]


def test_a_run_of_other_letters_is_not_taken_for_the_items() -> None:
    text = "A) one\nC) two\n\nA) first\nB) second\n"
    assert [text[: e + 1].splitlines()[-1] for e in item_line_ends(text, ["A", "B"])] == [
        "A) first",
        "B) second",
    ]
    with pytest.raises(ValueError, match="does not list the items A, B, C, D"):
        item_line_ends(TEXT, ["A", "B", "C", "D"])


def head() -> ItemHead:
    return ItemHead(
        blocks=3,
        mean=np.array([1.0, 0.0], dtype=np.float32),
        scale=np.array([2.0, 1.0], dtype=np.float32),
        weight=np.array([1.0, -1.0], dtype=np.float32),
    )


def test_logits_and_log_probabilities_by_hand() -> None:
    features = np.array([[3.0, 1.0], [1.0, 0.0]])
    # ((3-1)/2)*1 - 1 = 0 and 0 - 0 = 0: a tie; then log 1/2 each
    assert head().logits(features) == pytest.approx([0.0, 0.0])
    assert head().log_probabilities(features) == pytest.approx([np.log(0.5)] * 2, abs=1e-6)
    skewed = np.array([[5.0, 0.0], [1.0, 0.0]])  # logits 2 and 0
    expected = [2 - np.log(np.exp(2) + 1), -np.log(np.exp(2) + 1)]
    assert head().log_probabilities(skewed) == pytest.approx(expected, abs=1e-6)
    with pytest.raises(ValueError, match="do not fit a head of width 2"):
        head().logits(np.zeros((2, 3)))


def test_save_and_load_round_trip(tmp_path: Path) -> None:
    path = head().save(tmp_path / "h.safetensors")
    loaded = ItemHead.load(path)
    assert loaded.blocks == 3
    for name in ("mean", "scale", "weight"):
        assert np.array_equal(getattr(loaded, name), getattr(head(), name))


def test_mismatched_vectors_are_refused() -> None:
    with pytest.raises(ValueError, match="disagree in shape"):
        ItemHead(2, np.zeros(2, np.float32), np.ones(3, np.float32), np.zeros(2, np.float32))


def synthetic(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list[list[float]]]:
    """Prompts of 3-4 items; the true item's feature 0 is raised by 2, the rest is noise."""
    features, targets = [], []
    for _ in range(n):
        items = int(rng.integers(3, 5))
        f = rng.normal(size=(items, 8)).astype(np.float32)
        true = int(rng.integers(items))
        f[true, 0] += 2.0
        features.append(f)
        targets.append([0.85 if i == true else 0.15 / (items - 1) for i in range(items)])
    return features, targets


def test_fitting_recovers_the_rule_on_fresh_prompts_and_is_deterministic() -> None:
    config = ItemHeadConfig(head_blocks=5, head_steps=200)
    features, targets = synthetic(np.random.default_rng(0), 200)
    fitted, loss = fit_item_head(features, targets, config)
    again, _ = fit_item_head(features, targets, config)
    assert fitted.blocks == 5
    assert np.array_equal(fitted.weight, again.weight)
    assert int(np.argmax(np.abs(fitted.weight))) == 0
    fresh, fresh_targets = synthetic(np.random.default_rng(1), 200)
    hits = [
        int(np.argmax(fitted.logits(f))) == int(np.argmax(t))
        for f, t in zip(fresh, fresh_targets, strict=True)
    ]
    # the Bayes rule (argmax of feature 0) is right 84% of the time here (simulated, 200k)
    assert np.mean(hits) > 0.75
    assert loss < fit_item_head(features, targets, ItemHeadConfig(head_steps=1))[1]


def test_fitting_refuses_targets_that_do_not_fit() -> None:
    with pytest.raises(ValueError, match="does not fit 3 items"):
        fit_item_head([np.zeros((3, 2))], [[0.5, 0.5]], ItemHeadConfig())
    with pytest.raises(SettingError):
        ItemHeadConfig(head_examples=1)
