from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from ups.imagine.interleave import continue_samples, propose, realise
from ups.imagine.protocols import Observation
from ups.policies.denoisers import DenoiserConfig
from ups.policies.diffusion import DiffusionPolicy, DiffusionPolicyConfig
from ups.policies.normalizer import MinMaxNormalizer
from ups.world_models.latent import LatentWorldModel, LatentWorldModelConfig


class FakePolicy:
    """Chunk of ``(last obs + 1, last obs + 2, ...)``, plus the earlier obs times 10."""

    obs_horizon = 2
    action_horizon = 3

    def __init__(self) -> None:
        self.calls: list[tuple[int, ...]] = []

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        self.calls.append(obs_history.shape)
        last, earlier = obs_history[:, -1, 0], obs_history[:, -2, 0]
        base = last + 10 * earlier
        chunk = base[:, None] + np.arange(1, 4)[None, :]
        return np.repeat(chunk[:, None, :, None], k, axis=1)


class FakeSeededPolicy:
    """Chunk ``a_j = last obs + noise_j``: a sample's noise is its plan, the obs its feedback."""

    obs_horizon = 2
    action_horizon = 2
    noise_shape = (2, 1)

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        noise = generator.standard_normal((obs_history.shape[0] * k, *self.noise_shape))
        chunks = self.sample_from_noise(np.repeat(obs_history, k, axis=0), noise)
        return chunks.reshape(obs_history.shape[0], k, 2, 1)

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return obs_history[:, -1, :][:, None, :] + noise


@dataclass(frozen=True)
class FakeState:
    position: np.ndarray

    @property
    def batch_size(self) -> int:
        return int(self.position.shape[0])


class FakeWorldModel:
    """x_{t+1} = x_t + a_t; future k starts at (last real obs + k)."""

    def __init__(self) -> None:
        self.calls = 0

    def start(self, obs_history: list[Observation], k: int) -> FakeState:
        return FakeState(obs_history[-1].low_dim[0] + np.arange(k, dtype=float))

    def imagine(
        self, state: FakeState, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[FakeState, np.ndarray]:
        self.calls += 1
        trajectory = state.position[:, None] + np.cumsum(actions[:, :, 0], axis=1)
        return FakeState(trajectory[:, -1]), trajectory[:, :, None]


def _reference(
    first: float, second: float, offset: float, horizon: int
) -> tuple[list[float], list[float]]:
    """The loop for one future, written out serially."""
    history = [first, second]
    x = second + offset
    actions, observations = [], []
    while len(actions) < horizon:
        base = history[-1] + 10 * history[-2]
        chunk = [base + 1, base + 2, base + 3][: horizon - len(actions)]
        for a in chunk:
            x = x + a
            actions.append(a)
            observations.append(x)
        history = [*history, *observations[-len(chunk) :]][-2:]
    return actions, observations


def test_interleaving_matches_hand_computation() -> None:
    policy, world = FakePolicy(), FakeWorldModel()
    history = [Observation(np.array([0.0])), Observation(np.array([1.0]))]
    proposals = propose(policy, world, history, k=2, horizon=5, generator=np.random.default_rng(0))
    assert proposals.actions.shape == (2, 5, 1) and proposals.observations.shape == (2, 5, 1)
    # future 0 by hand: chunk (2, 3, 4) -> x = 3, 6, 10; history (6, 10) -> base 70, cut to 2
    np.testing.assert_array_equal(proposals.actions[0, :, 0], [2, 3, 4, 71, 72])
    np.testing.assert_array_equal(proposals.observations[0, :, 0], [3, 6, 10, 81, 153])
    for k in range(2):
        actions, observations = _reference(0.0, 1.0, float(k), 5)
        np.testing.assert_array_equal(proposals.actions[k, :, 0], actions)
        np.testing.assert_array_equal(proposals.observations[k, :, 0], observations)
    # K futures are batched: one policy call and one world-model call per chunk
    assert policy.calls == [(2, 2, 1), (2, 2, 1)]
    assert world.calls == 2
    # a world model whose state reports no uncertainty records none
    assert proposals.uncertainty is None


def test_longer_history_uses_the_last_observations_and_short_history_is_refused() -> None:
    policy, world = FakePolicy(), FakeWorldModel()
    history = [Observation(np.array([v])) for v in (5.0, 0.0, 1.0)]
    proposals = propose(policy, world, history, k=1, horizon=3, generator=np.random.default_rng(0))
    np.testing.assert_array_equal(proposals.actions[0, :, 0], [2, 3, 4])
    with pytest.raises(ValueError, match="repeat the first observation"):
        propose(policy, world, history[:1], k=1, horizon=3, generator=np.random.default_rng(0))


def _tiny_policy(obs_dim: int, action_dim: int) -> DiffusionPolicy:
    config = DiffusionPolicyConfig(
        obs_dim=obs_dim,
        action_dim=action_dim,
        prediction_horizon=16,
        action_horizon=8,
        inference_steps=3,
        denoiser=DenoiserConfig(kind="mlp", step_embed_dim=8, mlp_hidden=(32, 32)),
    )
    rng = np.random.default_rng(0)
    return DiffusionPolicy.create(
        config,
        MinMaxNormalizer.fit(rng.normal(size=(50, obs_dim))),
        MinMaxNormalizer.fit(rng.uniform(-1, 1, size=(50, action_dim))),
        seed=0,
    )


def test_with_the_simulator_the_imagined_future_is_what_execution_gives() -> None:
    from ups.tasks.nut_square.env import NutSquareEnv
    from ups.tasks.nut_square.simulator import SimulatorWorldModel

    env = NutSquareEnv()
    first, _ = env.reset(seed=3)
    policy = _tiny_policy(env.obs_dim, env.action_dim)
    world = SimulatorWorldModel(NutSquareEnv())
    proposals = propose(
        policy, world, [first, first], k=3, horizon=20, generator=np.random.default_rng(0)
    )
    assert proposals.actions.shape == (3, 20, 7) and proposals.observations.shape == (3, 20, 28)
    assert not np.allclose(proposals.actions[0], proposals.actions[1])
    for k in range(3):
        env.reset(seed=3)
        real = [env.step(action)[0].low_dim for action in proposals.actions[k]]
        # restoring a state reproduces a reset one to about 1e-8, which contacts amplify a little
        np.testing.assert_allclose(proposals.observations[k], np.stack(real), rtol=0, atol=1e-5)


def _untrained_latent() -> LatentWorldModel:
    """A small latent world model, untrained: its imagination is stochastic."""
    return LatentWorldModel.create(
        LatentWorldModelConfig(
            obs_dim=5, action_dim=2, embed_dim=8, deter_dim=8, stoch_dim=4, hidden_dim=8
        ),
        MinMaxNormalizer.fit(np.random.default_rng(1).normal(size=(20, 5))),
        MinMaxNormalizer.fit(np.random.default_rng(2).uniform(-1, 1, size=(20, 2))),
        seed=0,
    )


def test_with_the_latent_world_model_shapes_and_reproducibility() -> None:
    world = _untrained_latent()
    policy = _tiny_policy(5, 2)
    history = [Observation(np.zeros(5)), Observation(np.ones(5))]
    first = propose(policy, world, history, k=4, horizon=12, generator=np.random.default_rng(9))
    again = propose(policy, world, history, k=4, horizon=12, generator=np.random.default_rng(9))
    assert first.actions.shape == (4, 12, 2) and first.observations.shape == (4, 12, 5)
    np.testing.assert_array_equal(first.observations, again.observations)
    np.testing.assert_array_equal(first.actions, again.actions)


def test_going_on_from_every_sample_in_order_is_the_longer_proposal() -> None:
    """With real models (a seeded diffusion policy, a stochastic latent world model), the
    continuation of every sample in order draws the same noise a longer proposal draws after
    its first chunk, so the two agree exactly: the final state carries all that matters."""
    world = _untrained_latent()
    policy = _tiny_policy(5, 2)
    history = [Observation(np.zeros(5)), Observation(np.ones(5))]
    whole = propose(policy, world, history, k=3, horizon=16, generator=np.random.default_rng(4))
    rng = np.random.default_rng(4)
    first = propose(policy, world, history, k=3, horizon=8, generator=rng)
    then = continue_samples(policy, world, first, [0, 1, 2], horizon=8, generator=rng)
    np.testing.assert_array_equal(then.observations, whole.observations[:, 8:])
    np.testing.assert_array_equal(then.actions, whole.actions[:, 8:])


class ShiftedWorldModel(FakeWorldModel):
    """The fake world, but every future starts 100 further on (a world model's error)."""

    def start(self, obs_history: list[Observation], k: int) -> FakeState:
        return FakeState(super().start(obs_history, k).position + 100.0)


def test_seeded_plans_keep_their_noise_and_replay_it_with_feedback() -> None:
    policy, world = FakeSeededPolicy(), FakeWorldModel()
    history = [Observation(np.array([0.0])), Observation(np.array([1.0]))]
    proposals = propose(policy, world, history, k=2, horizon=3, generator=np.random.default_rng(4))
    assert proposals.noises is not None and proposals.noises.shape == (2, 2, 2, 1)
    n = proposals.noises[0, :, :, 0]
    # future 0 starts at x = 1: chunk 0 is (1 + n00, 1 + n01) -> x1 = 2 + n00, x2 = x1 + 1 + n01
    x1 = 1 + (1 + n[0, 0])
    x2 = x1 + (1 + n[0, 1])
    np.testing.assert_allclose(proposals.observations[0, :2, 0], [x1, x2])
    # chunk 1 conditions on the imagined x2 and is cut to the one remaining step
    np.testing.assert_allclose(proposals.actions[0, 2, 0], x2 + n[1, 0])
    # replayed on the same world, the plans are reproduced exactly
    same = realise(policy, world, history, proposals, np.random.default_rng(0))
    np.testing.assert_allclose(same, proposals.observations)
    # replayed on a world 100 further on, the first chunk is the same (it saw the real history)
    # but the second follows what that world shows, not what was imagined
    shifted = realise(policy, ShiftedWorldModel(), history, proposals, np.random.default_rng(0))
    y2 = x2 + 100
    np.testing.assert_allclose(shifted[0, :2, 0], [x1 + 100, y2])
    np.testing.assert_allclose(shifted[0, 2, 0], y2 + (y2 + n[1, 0]))


def test_plans_of_unseeded_policies_are_replayed_open_loop() -> None:
    policy, world = FakePolicy(), FakeWorldModel()
    history = [Observation(np.array([0.0])), Observation(np.array([1.0]))]
    proposals = propose(policy, world, history, k=2, horizon=5, generator=np.random.default_rng(0))
    assert proposals.noises is None
    shifted = realise(policy, ShiftedWorldModel(), history, proposals, np.random.default_rng(0))
    np.testing.assert_allclose(shifted, proposals.observations + 100.0)
    with pytest.raises(ValueError, match="SeededPolicy"):
        propose(policy, world, history, 2, 5, np.random.default_rng(0), noises=np.zeros((2, 3)))


def test_diffusion_sampling_and_sampling_from_noise_agree() -> None:
    policy = _tiny_policy(5, 2)
    history = np.random.default_rng(3).normal(size=(4, 2, 5))
    drawn = policy.sample(history, 1, np.random.default_rng(8))[:, 0]
    noise = np.random.default_rng(8).standard_normal((4, *policy.noise_shape))
    np.testing.assert_allclose(policy.sample_from_noise(history, noise), drawn, rtol=1e-6)
    with pytest.raises(ValueError, match=r"\(4, 16, 2\)"):
        policy.sample_from_noise(history, noise[:, :8])


class HalvingPolicy(FakePolicy):
    """FakePolicy's plan, each action taken as ``plan - observation / 2`` at the observation
    in front of it (a step-adjusted policy)."""

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return actions - observations[:, :1] / 2


def test_a_step_adjusted_plan_is_adjusted_at_each_imagined_observation() -> None:
    policy, world = HalvingPolicy(), FakeWorldModel()
    history = [Observation(np.array([0.0])), Observation(np.array([2.0]))]
    proposals = propose(policy, world, history, k=1, horizon=3, generator=np.random.default_rng(0))
    # plan (3, 4, 5) from x = 2: 3 - 1 = 2 -> x = 4; 4 - 2 = 2 -> x = 6; 5 - 3 = 2 -> x = 8
    # (adjusted once at the chunk's start instead it would be 2, 3, 4)
    np.testing.assert_array_equal(proposals.actions[0, :, 0], [2, 2, 2])
    np.testing.assert_array_equal(proposals.observations[0, :, 0], [4, 6, 8])
    assert world.calls == 3  # one step at a time


class TiltedPolicy:
    """A tiny diffusion policy whose every action is nudged by the observation it is taken at
    (a step-adjusted policy, like a base policy with a learned correction)."""

    def __init__(self, obs_dim: int, action_dim: int) -> None:
        self.base = _tiny_policy(obs_dim, action_dim)
        self.obs_horizon, self.action_horizon = self.base.obs_horizon, self.base.action_horizon
        self.noise_shape = self.base.noise_shape

    def sample(self, obs_history: np.ndarray, k: int, generator: np.random.Generator) -> np.ndarray:
        return self.base.sample(obs_history, k, generator)

    def sample_from_noise(self, obs_history: np.ndarray, noise: np.ndarray) -> np.ndarray:
        return self.base.sample_from_noise(obs_history, noise)

    def adjust(self, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return actions + 0.5 * np.tanh(10 * observations[:, : actions.shape[1]])


def test_with_the_simulator_a_step_adjusted_plan_is_imagined_as_it_executes() -> None:
    from ups.steer.execution import execute_plan
    from ups.tasks.nut_square.env import NutSquareEnv
    from ups.tasks.nut_square.simulator import SimulatorWorldModel
    from ups.tasks.nut_square.steering import NutSquareSteeringEnv

    robot = NutSquareSteeringEnv()
    first = robot.reset(seed=3)
    policy = TiltedPolicy(robot.env.obs_dim, robot.env.action_dim)
    world = SimulatorWorldModel(NutSquareEnv())
    proposals = propose(
        policy, world, [first, first], k=2, horizon=20, generator=np.random.default_rng(0)
    )
    assert proposals.noises is not None
    plain = propose(
        policy.base, world, [first, first], 2, 20, np.random.default_rng(0), proposals.noises
    )
    assert not np.allclose(proposals.actions, plain.actions)  # the adjustment mattered
    for k in range(2):
        robot.reset(seed=3)
        run = execute_plan(robot, policy, [first, first], proposals.actions[k], proposals.noises[k])  # type: ignore[arg-type]
        # the robot took the imagined actions and saw the imagined observations
        np.testing.assert_allclose(run.actions, proposals.actions[k], rtol=0, atol=1e-5)
        real = np.stack([o.low_dim for o in run.observations])
        np.testing.assert_allclose(real, proposals.observations[k], rtol=0, atol=1e-5)


@dataclass(frozen=True)
class SelectableFakeState(FakeState):
    def select(self, samples: list[int]) -> SelectableFakeState:
        return SelectableFakeState(self.position[list(samples)])


class SelectableFakeWorldModel(FakeWorldModel):
    def start(self, obs_history: list[Observation], k: int) -> SelectableFakeState:
        return SelectableFakeState(super().start(obs_history, k).position)

    def imagine(
        self, state: FakeState, actions: np.ndarray, generator: np.random.Generator
    ) -> tuple[SelectableFakeState, np.ndarray]:
        following, observations = super().imagine(state, actions, generator)
        return SelectableFakeState(following.position), observations


def test_continuing_samples_goes_on_from_where_each_ended() -> None:
    history = [Observation(np.array([0.0])), Observation(np.array([1.0]))]
    rng = np.random.default_rng(0)
    world = SelectableFakeWorldModel()
    # 6 steps are two whole chunks, so going on for 4 more is the tail of a 10-step proposal
    short = propose(FakePolicy(), world, history, k=3, horizon=6, generator=rng)
    whole = propose(FakePolicy(), world, history, k=3, horizon=10, generator=rng)
    futures = continue_samples(FakePolicy(), world, short, [2, 0, 2], horizon=4, generator=rng)
    assert futures.k == 3 and futures.horizon == 4
    np.testing.assert_array_equal(futures.actions, whole.actions[[2, 0, 2], 6:])
    np.testing.assert_array_equal(futures.observations, whole.observations[[2, 0, 2], 6:])
    for k in (0, 2):  # and by hand, the serial loop of each future
        _, observations = _reference(0.0, 1.0, float(k), 10)
        row = [2, 0, 2].index(k)
        np.testing.assert_array_equal(futures.observations[row, :, 0], observations[6:])


def test_continuing_needs_a_selectable_final_state_and_samples_of_the_proposals() -> None:
    history = [Observation(np.array([0.0])), Observation(np.array([1.0]))]
    rng = np.random.default_rng(0)
    plain = propose(FakePolicy(), FakeWorldModel(), history, k=2, horizon=3, generator=rng)
    with pytest.raises(ValueError, match="SelectableState"):
        continue_samples(FakePolicy(), FakeWorldModel(), plain, [0], horizon=3, generator=rng)
    world = SelectableFakeWorldModel()
    proposals = propose(FakePolicy(), world, history, k=2, horizon=3, generator=rng)
    with pytest.raises(ValueError, match="indices among the 2 proposals"):
        continue_samples(FakePolicy(), world, proposals, [0, 2], horizon=3, generator=rng)
    with pytest.raises(ValueError, match="horizon must be positive"):
        continue_samples(FakePolicy(), world, proposals, [0], horizon=0, generator=rng)
    one_step = propose(FakePolicy(), world, history, k=2, horizon=1, generator=rng)
    with pytest.raises(ValueError, match="conditions on 2 observations"):
        continue_samples(FakePolicy(), world, one_step, [0], horizon=3, generator=rng)
