from __future__ import annotations

import math

import torch

from ups.verify.grouped_softmax import group_normalisers


def softmax_within(scores: torch.Tensor, groups: torch.Tensor, n: int) -> torch.Tensor:
    top, summed = group_normalisers(scores, groups, n)
    return torch.exp(scores - top[groups]) / summed[groups]


def test_each_group_is_normalised_on_its_own_like_torchs_softmax() -> None:
    scores = torch.tensor([0.5, -1.0, 2.0, 3.0, 0.0, 1.0, -2.0])
    groups = torch.tensor([0, 0, 0, 1, 1, 2, 2])
    top, summed = group_normalisers(scores, groups, 3)
    assert top.tolist() == [2.0, 3.0, 1.0]
    # by hand: the group (3, 0) sums e^0 + e^-3
    assert math.isclose(float(summed[1]), 1 + math.exp(-3), rel_tol=1e-6)
    expected = torch.cat([torch.softmax(scores[a:b], 0) for a, b in ((0, 3), (3, 5), (5, 7))])
    assert torch.allclose(softmax_within(scores, groups, 3), expected, atol=1e-6)
    log_normaliser = torch.log(summed) + top
    assert torch.allclose(scores - log_normaliser[groups], torch.log(expected), atol=1e-6)


def test_scores_far_beyond_exps_range_stay_finite() -> None:
    scores = torch.tensor([1000.0, 999.0, -1000.0])
    found = softmax_within(scores, torch.tensor([0, 0, 1]), 2)
    assert torch.isfinite(found).all()
    assert math.isclose(float(found[0]), 1 / (1 + math.exp(-1)), rel_tol=1e-5)
    assert float(found[2]) == 1.0  # a group of one is certain


def test_the_gradient_flows_to_every_score_of_the_group() -> None:
    scores = torch.tensor([0.0, 1.0, 2.0], requires_grad=True)
    torch.log(softmax_within(scores, torch.tensor([0, 0, 1]), 2))[0].backward()
    assert scores.grad is not None
    # d/ds of log softmax_0 over (s0, s1): 1 - p0 and -(1 - p0); the other group's score: 0
    p0 = 1 / (1 + math.e)
    assert torch.allclose(scores.grad, torch.tensor([1 - p0, -(1 - p0), 0.0]), atol=1e-6)
