"""The dynamics ensemble: hand-computed imagination, forced disagreement, and real training."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pytest
import torch

from ups.imagine.interleave import propose
from ups.imagine.protocols import Observation
from ups.policies.dataset import Trajectory
from ups.policies.normalizer import MinMaxNormalizer
from ups.policies.training import TrainConfig
from ups.world_models.ensemble import (
    CONFIG_FILE,
    WEIGHTS_FILE,
    EnsembleDynamics,
    EnsembleLinear,
    EnsembleWorldModel,
    EnsembleWorldModelConfig,
    Scales,
    TiedChange,
)
from ups.world_models.ensemble_training import (
    fit_scales,
    moved,
    rollout_loss,
    train_ensemble_world_model,
)
from world_models.point_mass import point_mass, ten_step_errors

SCALES = Scales(
    obs=MinMaxNormalizer(np.array([2.0, 0.5, 1.0], np.float32), np.zeros(3, np.float32)),
    action=MinMaxNormalizer(np.ones(2, np.float32), np.zeros(2, np.float32)),
    delta_std=np.array([0.1, 0.2, 0.4], np.float32),
)


def _constant_model(
    biases: list[list[float]],
    ties: tuple[TiedChange, ...] = (),
    units: tuple[tuple[int, ...], ...] = (),
    chunk_steps: int = 1,
    moving: tuple[tuple[int, ...], ...] = (),
) -> EnsembleWorldModel:
    """Every weight zero; member m predicts the normalised change ``biases[m]`` everywhere (one
    change of 3 values, then one logit per moving group, per step of the chunk)."""
    config = EnsembleWorldModelConfig(
        obs_dim=3,
        action_dim=2,
        members=len(biases),
        hidden_dim=4,
        tied_changes=ties,
        unit_vectors=units,
        chunk_steps=chunk_steps,
        moving_groups=moving,
    )
    model = EnsembleWorldModel.create(config, SCALES, seed=0)
    with torch.no_grad():
        for parameter in model.network.parameters():
            parameter.zero_()
        model.network.out.bias.copy_(torch.tensor(biases, dtype=torch.float32)[:, None, :])
    return model


HISTORY = [Observation(np.array([0.0, 0.0, 0.0])), Observation(np.array([1.0, 2.0, 3.0]))]


def test_ensemble_linear_applies_each_members_own_weights() -> None:
    layer = EnsembleLinear(members=2, in_dim=3, out_dim=2)
    x = torch.randn(2, 5, 3)
    for member in range(2):
        expected = x[member] @ layer.weight[member] + layer.bias[member]
        torch.testing.assert_close(layer(x)[member], expected)


def test_imagination_starts_at_the_last_observation_and_adds_the_predicted_change() -> None:
    model = _constant_model([[1.0, 0.0, -1.0], [1.0, 0.0, -1.0]])
    state = model.start(HISTORY, k=2)
    _, imagined = model.imagine(state, np.zeros((2, 3, 2)), np.random.default_rng(0))
    # change per step = bias x delta_std = (0.1, 0, -0.4) from (1, 2, 3)
    expected = np.array([[1.1, 2.0, 2.6], [1.2, 2.0, 2.2], [1.3, 2.0, 1.8]])
    np.testing.assert_allclose(imagined[0], expected, rtol=1e-6)
    np.testing.assert_allclose(imagined[1], expected, rtol=1e-6)


def test_a_tied_dimension_changes_by_its_sources_changes_not_by_its_own_prediction() -> None:
    # raw changes (0.1, 0.2, 2.0); dimension 2 tied to dim 0 - dim 1 -> -0.1 a step
    model = _constant_model([[1.0, 1.0, 5.0]], ties=((2, ((0, 1.0), (1, -1.0))),))
    _, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 3, 2)), rng())
    expected = np.array([[1.1, 2.2, 2.9], [1.2, 2.4, 2.8], [1.3, 2.6, 2.7]])
    np.testing.assert_allclose(imagined[0], expected, rtol=1e-6)
    # the relation x2 - x0 + x1 = 4 of the start holds at every imagined step
    relation = imagined[0, :, 2] - imagined[0, :, 0] + imagined[0, :, 1]
    np.testing.assert_allclose(relation, 4.0, rtol=1e-6)


def test_ties_compose_in_order_and_leave_the_tied_outputs_without_gradient() -> None:
    # dim 1 := 2 x dim 0 (0.2), then dim 2 := dim 1 + dim 0 (0.3); own predictions ignored
    ties: tuple[TiedChange, ...] = ((1, ((0, 2.0),)), (2, ((1, 1.0), (0, 1.0))))
    model = _constant_model([[1.0, -3.0, -3.0]], ties=ties)
    _, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 2, 2)), rng())
    np.testing.assert_allclose(imagined[0], [[1.1, 2.2, 3.3], [1.2, 2.4, 3.6]], rtol=1e-6)
    obs = torch.from_numpy(np.arange(5, dtype=np.float32)[:, None].repeat(3, axis=1))[None, None]
    rollout_loss(model.network, SCALES, obs, torch.zeros(1, 1, 5, 2)).backward()
    gradient = model.network.out.bias.grad
    assert gradient is not None
    assert gradient[0, 0, 0].item() != 0.0
    assert gradient[0, 0, 1:].abs().max().item() == 0.0


@pytest.mark.parametrize(
    ("ties", "message"),
    [
        (((2, ((0, 1.0),)), (2, ((1, 1.0),))), "twice"),
        (((2, ((3, 1.0),)),), "within"),
        (((2, ()),), "at least one source"),
        (((1, ((2, 1.0),)), (2, ((0, 1.0),))), "tied at or after it"),
    ],
)
def test_ties_that_cannot_be_applied_in_order_are_refused(
    ties: tuple[TiedChange, ...], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        EnsembleWorldModelConfig(obs_dim=3, action_dim=2, tied_changes=ties)


def test_unit_vectors_are_projected_back_onto_the_sphere_after_every_step() -> None:
    # (1, 2) + (0.1, 0.2) = (1.1, 2.2), which points the same way: (1, 2) / sqrt(5) each step
    model = _constant_model([[1.0, 1.0, 1.0]], units=((0, 1),))
    _, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 2, 2)), rng())
    unit = np.array([1.0, 2.0]) / np.sqrt(5.0)
    np.testing.assert_allclose(imagined[0, :, :2], [unit, unit], rtol=1e-6)
    # dimension 2 is not in a unit vector: 3 + 0.4 per step
    np.testing.assert_allclose(imagined[0, :, 2], [3.4, 3.8], rtol=1e-6)


@pytest.mark.parametrize(
    ("units", "message"),
    [(((0,),), "at least two"), (((0, 3),), "within"), (((0, 1), (1, 2)), "share")],
)
def test_unit_vectors_that_are_not_disjoint_groups_are_refused(
    units: tuple[tuple[int, ...], ...], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        EnsembleWorldModelConfig(obs_dim=3, action_dim=2, unit_vectors=units)


def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def test_members_forced_to_differ_cancel_in_the_mean_and_show_as_disagreement() -> None:
    model = _constant_model([[1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    state, imagined = model.imagine(
        model.start(HISTORY, k=1), np.zeros((1, 4, 2)), np.random.default_rng(0)
    )
    np.testing.assert_allclose(imagined[0], np.tile([1.0, 2.0, 3.0], (4, 1)), rtol=1e-6)
    # spread per step: (0.1, 0.2, 0) in raw units, (0.2, 0.1, 0) normalised -> sqrt(0.05)
    assert state.disagreement.item() == pytest.approx(4 * np.sqrt(0.05), rel=1e-5)
    agreeing = _constant_model([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0]])
    state, _ = agreeing.imagine(
        agreeing.start(HISTORY, k=1), np.zeros((1, 4, 2)), np.random.default_rng(0)
    )
    assert state.disagreement.item() == pytest.approx(0.0, abs=1e-7)


class StillPolicy:
    """Zero actions, chunks of 2 steps, conditioned on the last observation only."""

    obs_horizon, action_horizon = 1, 2

    def sample(
        self, obs_history: npt.NDArray[np.floating[Any]], k: int, generator: np.random.Generator
    ) -> npt.NDArray[np.float64]:
        return np.zeros((obs_history.shape[0], k, 2, 2))


def test_the_proposer_records_each_plans_disagreement_over_the_whole_phase() -> None:
    model = _constant_model([[1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    proposals = propose(StillPolicy(), model, HISTORY, 3, 4, np.random.default_rng(0))
    # two chunks of two steps, each step adding sqrt(0.05) as in the test above
    assert proposals.uncertainty is not None
    np.testing.assert_allclose(proposals.uncertainty, [4 * np.sqrt(0.05)] * 3, rtol=1e-5)


def test_a_selected_state_goes_on_as_those_samples_would_have() -> None:
    """Selecting samples (repeats and reordering allowed) keeps each one's observations and
    accumulated spread, so imagining on from it is imagining on from those samples."""
    model = _constant_model([[1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    rng = np.random.default_rng(0)
    state, _ = model.imagine(model.start(HISTORY, k=3), np.zeros((3, 2, 2)), rng)
    nudged = replace(state, current=state.current + torch.arange(3.0)[:, None])
    picked = nudged.select([2, 0, 2])
    np.testing.assert_array_equal(picked.current, nudged.current[[2, 0, 2]])
    np.testing.assert_array_equal(picked.previous, nudged.previous[[2, 0, 2]])
    np.testing.assert_array_equal(picked.uncertainty, nudged.uncertainty[[2, 0, 2]])
    _, on_picked = model.imagine(picked, np.zeros((3, 2, 2)), rng)
    _, on_all = model.imagine(nudged, np.zeros((3, 2, 2)), rng)
    np.testing.assert_array_equal(on_picked, on_all[[2, 0, 2]])


def test_rollout_loss_is_zero_for_a_model_that_predicts_the_true_motion() -> None:
    """A trajectory moving (0.1, 0.2, 0.4) a step; a model predicting exactly that change."""
    model = _constant_model([[1.0, 1.0, 1.0]])
    steps = np.arange(6, dtype=np.float32)[:, None] * np.array([0.1, 0.2, 0.4], np.float32)
    obs = torch.from_numpy(steps)[None, None]
    actions = torch.zeros(1, 1, 6, 2)
    assert rollout_loss(model.network, SCALES, obs, actions, one_step_scale=1.0).item() == (
        pytest.approx(0.0, abs=1e-10)
    )
    wrong = _constant_model([[0.0, 0.0, 0.0]])
    # standing still: after t steps the error is t x (0.2, 0.1, 0.4) normalised -> t^2 x 0.21
    expected = np.mean([t**2 * 0.21 for t in range(1, 5)])
    assert rollout_loss(wrong.network, SCALES, obs, actions).item() == pytest.approx(expected)


def test_a_chunk_transition_imagines_each_of_its_steps_and_cuts_a_short_last_piece() -> None:
    # per chunk: +0.1 on dimension 0, then +0.2 on dimension 1 (normalised 1 x delta_std)
    model = _constant_model([[1.0, 0.0, 0.0, 0.0, 1.0, 0.0]], chunk_steps=2)
    state, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 3, 2)), rng())
    expected = [[1.1, 2.0, 3.0], [1.1, 2.2, 3.0], [1.2, 2.2, 3.0]]
    np.testing.assert_allclose(imagined[0], expected, rtol=1e-6)
    # the state after a one-step piece: the step before it and the step it imagined
    np.testing.assert_allclose(state.previous[0], expected[1], rtol=1e-6)
    np.testing.assert_allclose(state.current[0], expected[2], rtol=1e-6)


def test_a_short_last_piece_is_filled_with_its_last_action_not_with_zeros() -> None:
    model = _constant_model([[0.0] * 6], chunk_steps=2)
    # the first step's change of dimension 0 reads the chunk's *second* action's first value
    # (inputs: obs 3, velocity 3, action 1, action 2)
    assert model.network.linear is not None
    with torch.no_grad():
        model.network.linear.weight[0, 8, 0] = 1.0
    actions = np.array([[[0.0, 0.0], [0.5, 0.0], [-0.3, 0.0]]])
    _, imagined = model.imagine(model.start(HISTORY, k=1), actions, rng())
    # steps 1-2 read 0.5 (x delta_std 0.1); step 3's piece is [-0.3] filled to [-0.3, -0.3]
    np.testing.assert_allclose(imagined[0, :, 0], [1.05, 1.05, 1.02], rtol=1e-6)


def test_rollout_loss_unrolls_chunks_and_refuses_windows_that_do_not_split_into_them() -> None:
    steps = np.arange(6, dtype=np.float32)[:, None] * np.array([0.1, 0.2, 0.4], np.float32)
    obs, actions = torch.from_numpy(steps)[None, None], torch.zeros(1, 1, 6, 2)
    exact = _constant_model([[1.0] * 6], chunk_steps=2)
    assert rollout_loss(exact.network, SCALES, obs, actions, one_step_scale=1.0).item() == (
        pytest.approx(0.0, abs=1e-10)
    )
    # standing still is as wrong after t steps whatever the chunk: t^2 x 0.21
    still = _constant_model([[0.0] * 6], chunk_steps=2)
    expected = np.mean([t**2 * 0.21 for t in range(1, 5)])
    assert rollout_loss(still.network, SCALES, obs, actions).item() == pytest.approx(expected)
    # 5 imagined steps are not whole chunks of 2
    with pytest.raises(ValueError, match="multiple of the world model's chunk_steps"):
        rollout_loss(still.network, SCALES, torch.zeros(1, 1, 7, 3), torch.zeros(1, 1, 7, 2))


def test_scales_are_the_data_range_and_the_spread_of_per_step_changes() -> None:
    trajectories = point_mass(4, 20, seed=0)
    scales = fit_scales(trajectories)
    deltas = np.concatenate([np.diff(t.observations, axis=0) for t in trajectories])
    np.testing.assert_allclose(scales.delta_std, deltas.std(axis=0), rtol=1e-5)
    normalised = scales.obs.normalize(np.concatenate([t.observations for t in trajectories]))
    np.testing.assert_allclose(normalised.min(axis=0), -1.0, atol=1e-5)
    np.testing.assert_allclose(normalised.max(axis=0), 1.0, atol=1e-5)


def _train(out: Path, steps: int, chunk_steps: int = 1) -> EnsembleWorldModel:
    config = EnsembleWorldModelConfig(
        obs_dim=4, action_dim=2, members=3, hidden_dim=32, layers=2, chunk_steps=chunk_steps
    )
    train_config = TrainConfig(
        steps=steps,
        batch_size=16,
        learning_rate=3e-3,
        warmup_steps=10,
        seed=0,
        checkpoint_every=max(steps // 2, 1),
        log_every=max(steps // 5, 1),
    )
    model, _ = train_ensemble_world_model(
        point_mass(24, 30, seed=0), config, train_config, 8, out, one_step_scale=0.1
    )
    return model


@pytest.mark.parametrize("chunk_steps", [1, 2])
def test_trained_ensemble_imagines_ten_steps_far_better_than_standing_still(
    tmp_path: Path, chunk_steps: int
) -> None:
    model_error, still_error = ten_step_errors(_train(tmp_path, 300, chunk_steps))
    assert model_error < 0.2 * still_error


def test_training_is_reproducible_and_save_load_round_trips(tmp_path: Path) -> None:
    first = _train(tmp_path / "a", 6)
    _train(tmp_path / "b", 6)
    digest = [hashlib.sha256((tmp_path / d / WEIGHTS_FILE).read_bytes()).hexdigest() for d in "ab"]
    assert digest[0] == digest[1]
    loaded = EnsembleWorldModel.load(tmp_path / "a")
    assert loaded.config == first.config
    history = [Observation(np.zeros(4))] * 2
    actions = np.ones((2, 3, 2))
    np.testing.assert_array_equal(
        loaded.imagine(loaded.start(history, 2), actions, np.random.default_rng(3))[1],
        first.imagine(first.start(history, 2), actions, np.random.default_rng(3))[1],
    )


def test_ties_and_unit_vectors_are_saved_and_applied_after_loading(tmp_path: Path) -> None:
    ties: tuple[TiedChange, ...] = ((2, ((0, 1.0), (1, -1.0))),)
    model = _constant_model([[1.0, 1.0, 5.0]], ties=ties, units=((0, 1),))
    model.save(tmp_path)
    loaded = EnsembleWorldModel.load(tmp_path)
    assert (loaded.config.tied_changes, loaded.config.unit_vectors) == (ties, ((0, 1),))
    _, imagined = loaded.imagine(loaded.start(HISTORY, k=1), np.zeros((1, 1, 2)), rng())
    np.testing.assert_allclose(imagined[0], [[0.4472136, 0.8944272, 2.9]], rtol=1e-6)


def test_loading_another_kind_of_world_model_says_which_it_is(tmp_path: Path) -> None:
    _constant_model([[0.0, 0.0, 0.0]]).save(tmp_path)
    document = json.loads((tmp_path / CONFIG_FILE).read_text())
    (tmp_path / CONFIG_FILE).write_text(json.dumps({**document, "kind": "latent"}))
    with pytest.raises(ValueError, match="holds a 'latent' world model"):
        EnsembleWorldModel.load(tmp_path)


def test_members_alone_follow_their_own_prediction() -> None:
    model = _constant_model([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    rollouts = model.imagine_members(model.start(HISTORY, k=2), np.zeros((2, 3, 2)))
    assert rollouts.shape == (2, 2, 3, 3)
    np.testing.assert_allclose(rollouts[0, 1, :, 0], [1.1, 1.2, 1.3], rtol=1e-6)
    np.testing.assert_allclose(rollouts[1, 1, :, 0], [0.9, 0.8, 0.7], rtol=1e-6)


def test_plans_of_the_wrong_shape_are_refused_before_imagining() -> None:
    model = _constant_model([[0.0, 0.0, 0.0]])
    state = model.start(HISTORY, k=2)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, H, 2\), got \(2, 3, 5\)"):
        model.imagine(state, np.zeros((2, 3, 5)), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"got \(1, 3, 2\)"):
        model.imagine_members(state, np.zeros((1, 3, 2)))


@pytest.mark.parametrize(("logit", "moving_change"), [(0.0, 0.5), (-40.0, 0.0), (40.0, 1.0)])
def test_a_moving_group_changes_by_its_prediction_times_the_probability_that_it_moves(
    logit: float, moving_change: float
) -> None:
    # normalised change (1, 1, 1) -> raw (0.1, 0.2, 0.4); dimensions 1 and 2 gated together
    model = _constant_model([[1.0, 1.0, 1.0, logit]], moving=((1, 2),))
    _, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 2, 2)), rng())
    step = np.array([0.1, 0.2 * moving_change, 0.4 * moving_change])
    start = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(imagined[0], [start + step, start + 2 * step], rtol=1e-6, atol=1e-9)


def test_a_tied_dimension_follows_a_resting_source() -> None:
    # dimension 2 := dimension 1's change; dimension 1 at rest, so both stay
    model = _constant_model([[1.0, 1.0, 5.0, -40.0]], ties=((2, ((1, 1.0),)),), moving=((1,),))
    _, imagined = model.imagine(model.start(HISTORY, k=1), np.zeros((1, 1, 2)), rng())
    np.testing.assert_allclose(imagined[0], [[1.1, 2.0, 3.0]], rtol=1e-6)


@pytest.mark.parametrize(
    ("moving", "message"),
    [(((0, 1), (1,)), "share"), (((3,),), "within"), (((),), "within"), (((2,),), "tied")],
)
def test_moving_groups_that_overlap_leave_the_range_or_hold_a_tied_dimension_are_refused(
    moving: tuple[tuple[int, ...], ...], message: str
) -> None:
    with pytest.raises(ValueError, match=message):
        EnsembleWorldModelConfig(
            obs_dim=3, action_dim=2, tied_changes=((2, ((0, 1.0),)),), moving_groups=moving
        )


def test_a_group_moved_when_a_dimension_changed_by_over_a_twentieth_of_its_typical_change() -> None:
    network = EnsembleDynamics(
        EnsembleWorldModelConfig(obs_dim=3, action_dim=2, moving_groups=((0,), (1, 2)))
    )
    before = torch.zeros(3, 3)
    # delta_std (0.1, 0.2, 0.4): 0.004 is 0.04 of dimension 0's, 0.006 is 0.06; 0.03 is 0.075
    # of dimension 2's and 0.015 is 0.0375 of dimension 2's
    after = torch.tensor([[0.004, 0.0, 0.0], [0.006, 0.0, 0.03], [0.0, 0.0, 0.015]])
    np.testing.assert_array_equal(
        moved(network, SCALES, before, after).numpy(), [[0, 0], [1, 1], [0, 0]]
    )


def test_the_moving_loss_adds_the_cross_entropy_of_the_probability_against_what_moved() -> None:
    """Dimension 0 moves 0.1 a step, 1 and 2 stand still; the model moves 1 and 2 with
    probability p = 1/2 of their predicted change (0.2, 0.4)."""
    steps = np.arange(6, dtype=np.float32)[:, None] * np.array([0.1, 0.0, 0.0], np.float32)
    obs, actions = torch.from_numpy(steps)[None, None], torch.zeros(1, 1, 6, 2)
    model = _constant_model([[1.0, 1.0, 1.0, 0.0]], moving=((1, 2),))
    # after t steps the error is t x (0, 0.1, 0.2) in observation units x (2, 0.5, 1) scale
    # -> t^2 x 0.17 x p^2; the groups never moved, so each step costs -log(1 - p)
    squared = np.mean([t**2 * 0.17 * 0.25 for t in range(1, 5)])
    assert rollout_loss(model.network, SCALES, obs, actions).item() == pytest.approx(squared)
    assert rollout_loss(model.network, SCALES, obs, actions, moving_scale=2.0).item() == (
        pytest.approx(squared + 2.0 * np.log(2.0))
    )
    plain = _constant_model([[1.0, 1.0, 1.0]])
    with pytest.raises(ValueError, match="needs a model with moving_groups"):
        rollout_loss(plain.network, SCALES, obs, actions, moving_scale=1.0)


def _pushed_block(count: int, length: int, seed: int) -> list[Trajectory]:
    """obs = (hand x, block x); action = hand velocity. The hand pushes the block along while
    it is within 0.1 to its left; otherwise the block rests where it is."""
    rng = np.random.default_rng(seed)
    trajectories = []
    for index in range(count):
        hand, block = rng.uniform(-1.0, 0.0), rng.uniform(0.0, 0.5)
        commands = np.repeat(rng.uniform(-0.5, 1.0, size=(length // 5 + 1, 1)), 5, axis=0)
        observations = []
        for command in commands[:length]:
            observations.append([hand, block])
            hand = hand + 0.1 * float(command[0])
            if block - 0.1 < hand < block:
                block = hand + 0.1
        trajectories.append(
            Trajectory(
                f"push_{index}",
                np.asarray(observations, np.float32),
                commands[:length].astype(np.float32),
            )
        )
    return trajectories


def _block_drift(out: Path, moving_scale: float) -> tuple[float, float]:
    """Where the hand ends and how far the block strays while the trained model imagines the
    hand, to the block's left, moving away from it for 10 steps (0.05 a step)."""
    config = EnsembleWorldModelConfig(
        obs_dim=2,
        action_dim=1,
        members=2,
        hidden_dim=32,
        layers=2,
        moving_groups=((1,),) if moving_scale else (),
    )
    train_config = TrainConfig(
        steps=300,
        batch_size=16,
        learning_rate=3e-3,
        warmup_steps=10,
        seed=0,
        checkpoint_every=300,
        log_every=100,
    )
    model, _ = train_ensemble_world_model(
        _pushed_block(48, 30, seed=0), config, train_config, 8, out, moving_scale=moving_scale
    )
    history = [Observation(np.array([-0.3, 0.4])), Observation(np.array([-0.35, 0.4]))]
    _, imagined = model.imagine(model.start(history, 1), -0.5 * np.ones((1, 10, 1)), rng())
    return float(imagined[0, -1, 0]), float(np.abs(imagined[0, :, 1] - 0.4).max())


def test_a_trained_moving_probability_keeps_a_block_at_rest_while_the_hand_moves_away(
    tmp_path: Path,
) -> None:
    hand, drift = _block_drift(tmp_path / "moving", moving_scale=1.0)
    _, plain_drift = _block_drift(tmp_path / "plain", moving_scale=0.0)
    assert hand < -0.6  # the hand did move away
    assert drift < 0.005
    assert drift < 0.1 * plain_drift
