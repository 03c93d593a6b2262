"""The evaluation guard: exact and near duplicates of held-out instructions are refused."""

from __future__ import annotations

import pytest

from ups.verify.adaptation.guard import EvaluationGuard, jaccard, normalise, token_set


def test_normalisation_ignores_case_punctuation_and_spacing() -> None:
    assert normalise("Put the  cup, in the LEFT bin!") == normalise("put the cup in the left bin")
    assert normalise("left-bin") == normalise("left bin")


def test_jaccard_by_hand() -> None:
    a, b = token_set("put the cup in the left bin"), token_set("put the mug in the left bin")
    # {put, the, cup, in, left, bin} vs {put, the, mug, in, left, bin}: 5 shared of 7
    assert jaccard(a, b) == pytest.approx(5 / 7)
    assert jaccard(a, a) == 1.0


def test_guard_refuses_duplicates_and_near_duplicates() -> None:
    guard = EvaluationGuard(["Put the cup in the left bin."])
    assert not guard.accept("put the cup in the LEFT bin")  # equal after normalisation
    # 6 of 7 tokens shared: 0.857 > 0.8
    assert not guard.accept("Put the cup in the left bin now.")
    assert guard.accept("Drop the mug into the bin on the left side.")
    assert guard.rejected == 2
    assert guard.closest == pytest.approx(
        jaccard(
            token_set("Drop the mug into the bin on the left side."),
            token_set("put the cup in the left bin"),
        )
    )
    with pytest.raises(ValueError, match="held-out instructions"):
        EvaluationGuard([])
