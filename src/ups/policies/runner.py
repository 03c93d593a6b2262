"""Run a chunked policy in a real environment: evaluation episodes and rollout collection.

The runner only needs a gymnasium-style environment (``reset(seed=...) -> (Observation, info)``,
the five-tuple ``step``) whose ``info`` names the episode's ``outcome``; the policy is any
:class:`ups.imagine.protocols.Policy`. Each episode draws its samples from a generator seeded
by (policy seed, episode seed), so an episode's result does not depend on which episodes ran
before it — an interrupted evaluation resumes with exactly the results it would have had, and
episodes run on several workers (:mod:`ups.parallel`) give the results of one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ups.imagine.interleave import propose
from ups.imagine.protocols import Observation, Policy, WorldModel, adjusted
from ups.parallel import SEQUENTIAL, Parallelism, run_in_order
from ups.policies.action_noise import ActionNoise
from ups.policies.training import make_progress
from ups.records import append_record, read_records


class EpisodicEnv(Protocol):
    def reset(
        self, *, seed: int | None = None, options: Any = None
    ) -> tuple[Observation, dict[str, Any]]: ...

    def step(
        self, action: npt.NDArray[np.floating[Any]]
    ) -> tuple[Observation, float, bool, bool, dict[str, Any]]: ...


@dataclass(frozen=True)
class Episode:
    """One real episode of the policy; ``observations[t]`` precedes ``actions[t]``."""

    seed: int
    outcome: str
    steps: int
    observations: npt.NDArray[np.float32]
    actions: npt.NDArray[np.float32]
    states: npt.NDArray[np.float64] | None
    info: dict[str, Any]

    def record(self) -> dict[str, Any]:
        """The JSON-able summary written to evaluation logs."""
        return {"seed": self.seed, "outcome": self.outcome, "steps": self.steps, **self.info}


def episode_generator(policy_seed: int, episode_seed: int) -> np.random.Generator:
    return np.random.default_rng([policy_seed, episode_seed])


class _Recorder:
    """Steps an environment and keeps what a trajectory file needs (shared by both runners)."""

    def __init__(self, env: EpisodicEnv, seed: int) -> None:
        self.env = env
        self.seed = seed
        self.obs, self.info = env.reset(seed=seed)
        self.history: list[Observation] = [self.obs]
        self.observations: list[npt.NDArray[np.floating[Any]]] = []
        self.states: list[npt.NDArray[np.float64] | None] = []
        self.actions: list[npt.NDArray[np.floating[Any]]] = []
        self.ever_grasped = bool(self.info.get("grasped", False))
        self.done = False

    def step(self, action: npt.NDArray[np.floating[Any]]) -> bool:
        """Execute ``action``; True once the episode has ended."""
        self.observations.append(self.obs.low_dim)
        self.states.append(self.obs.sim_state)
        self.actions.append(action)
        self.obs, _, terminated, truncated, self.info = self.env.step(action)
        self.ever_grasped = self.ever_grasped or bool(self.info.get("grasped", False))
        self.history.append(self.obs)
        self.done = bool(terminated or truncated)
        return self.done

    def padded_history(self, length: int) -> list[Observation]:
        """The last ``length`` observations, the first one repeated before the episode began
        (the padding the policy was trained with)."""
        missing = max(length - len(self.history), 0)
        return [self.history[0]] * missing + self.history[-length:]

    def episode(self, info: dict[str, Any] | None = None) -> Episode:
        # The final observation closes the trajectory with a no-op row, so the outcome is in
        # the data.
        observations = [*self.observations, self.obs.low_dim]
        states = [*self.states, self.obs.sim_state]
        actions = [*self.actions, np.zeros_like(self.actions[-1])]
        has_states = all(s is not None for s in states)
        return Episode(
            seed=self.seed,
            outcome=str(self.info["outcome"]),
            steps=len(actions) - 1,
            observations=np.asarray(observations, dtype=np.float32),
            actions=np.asarray(actions, dtype=np.float32),
            states=np.asarray(states) if has_states else None,
            info={"grasped": self.ever_grasped, **(info or {})},
        )


def run_episode(
    env: EpisodicEnv,
    policy: Policy,
    seed: int,
    generator: np.random.Generator,
    noise: ActionNoise | None = None,
) -> Episode:
    """Reset to ``seed`` and run the policy chunk by chunk until the episode ends; with
    ``noise``, every action is perturbed (from ``generator``, after the policy's own draw for
    its chunk) before it is executed."""
    recorder = _Recorder(env, seed)
    while not recorder.done:
        history = recorder.padded_history(policy.obs_horizon)
        stacked = np.stack([o.low_dim for o in history])
        for planned in policy.sample(stacked[None], 1, generator)[0, 0]:
            action = adjusted(policy, recorder.obs.low_dim[None], planned[None])[0]
            if noise is not None:
                action = noise.perturb(action, generator)
            if recorder.step(action):
                break
    return recorder.episode()


def run_interleaved_episode(
    env: EpisodicEnv,
    policy: Policy,
    world_model: WorldModel[Any],
    seed: int,
    generator: np.random.Generator,
    horizons: Sequence[int],
) -> Episode:
    """Reset to ``seed``; per phase, imagine one plan and execute it open loop in ``env``.

    Each phase's plan comes from :func:`~ups.imagine.interleave.propose`: the policy sees the
    world model's imagined observations, not the real ones, exactly as a plan that steering
    chose would be executed. The next phase starts from the real state the plan led to. Such
    episodes visit the states the world model's own errors lead to, which is the data that
    fine-tunes it (the paper's 100 interleaved rollouts). ``info["phase_starts"]`` gives the
    step each phase began at.
    """
    if not horizons or min(horizons) < 1:
        raise ValueError(f"horizons must be positive phase lengths, got {list(horizons)}")
    recorder = _Recorder(env, seed)
    starts = []
    for horizon in horizons:
        if recorder.done:
            break
        starts.append(len(recorder.actions))
        history = recorder.padded_history(policy.obs_horizon)
        plan = propose(policy, world_model, history, 1, horizon, generator).actions[0]
        for action in plan:
            if recorder.step(action):
                break
    return recorder.episode({"phase_starts": starts})


EpisodeRunner = Callable[[EpisodicEnv, int, np.random.Generator], Episode]
"""Runs one episode of a given seed with a given generator (see :func:`run_episodes`)."""


@dataclass(frozen=True)
class NoisedRunner:
    """:func:`run_episode` with :class:`ActionNoise`, as an :data:`EpisodeRunner` that
    pickles, so noised episodes can run on worker processes."""

    policy: Policy
    noise: ActionNoise

    def __call__(self, env: EpisodicEnv, seed: int, generator: np.random.Generator) -> Episode:
        return run_episode(env, self.policy, seed, generator, self.noise)


@dataclass(frozen=True)
class InterleavedRunner:
    """:func:`run_interleaved_episode` as an :data:`EpisodeRunner` that pickles (a closure
    would not), so interleaved episodes can run on worker processes."""

    policy: Policy
    world_model: WorldModel[Any]
    horizons: tuple[int, ...]

    def __call__(self, env: EpisodicEnv, seed: int, generator: np.random.Generator) -> Episode:
        return run_interleaved_episode(
            env, self.policy, self.world_model, seed, generator, self.horizons
        )


@dataclass(frozen=True)
class EpisodeJob:
    """Episodes by seed, as a :class:`~ups.parallel.Job`: each worker makes its environment
    once; the generator of an episode comes from its own seed."""

    make_env: Callable[[], EpisodicEnv]
    policy: Policy
    policy_seed: int
    runner: EpisodeRunner | None = None

    def start(self) -> Callable[[int], Episode]:
        env = self.make_env()

        def run(seed: int) -> Episode:
            generator = episode_generator(self.policy_seed, seed)
            if self.runner is not None:
                return self.runner(env, seed, generator)
            return run_episode(env, self.policy, seed, generator)

        return run


@dataclass(frozen=True)
class EvaluationSummary:
    episodes: int
    outcomes: dict[str, int]

    def rate(self, outcome: str) -> float:
        """Share of episodes that ended in ``outcome``; a rate over no episode is an error."""
        if self.episodes < 1:
            raise ValueError("no episodes were run, so there is no rate to report")
        return self.outcomes.get(outcome, 0) / self.episodes

    @property
    def success_rate(self) -> float:
        return 1.0 - self.rate("failure")

    def share_of_successes(self, outcome: str) -> float:
        """Share of the successful episodes that ended in ``outcome`` (NaN without one)."""
        successes = self.episodes - self.outcomes.get("failure", 0)
        return self.outcomes.get(outcome, 0) / successes if successes else float("nan")


def summarise(records: Iterable[dict[str, Any]]) -> EvaluationSummary:
    counts = Counter(str(r["outcome"]) for r in records)
    return EvaluationSummary(episodes=sum(counts.values()), outcomes=dict(counts))


def run_episodes(
    make_env: Callable[[], EpisodicEnv],
    policy: Policy,
    seeds: Iterable[int],
    log: Path,
    *,
    policy_seed: int = 0,
    on_episode: Callable[[Episode], None] | None = None,
    progress: bool = False,
    description: str = "episodes",
    runner: EpisodeRunner | None = None,
    parallelism: Parallelism = SEQUENTIAL,
) -> EvaluationSummary:
    """Run one episode per seed, appending each result to ``log`` (JSON lines) in seed order.

    Seeds already in ``log`` are skipped, so a rerun after an interruption continues where
    it stopped. ``on_episode`` receives every newly finished episode, in seed order (e.g. to
    store it). ``runner`` replaces the closed-loop :func:`run_episode` of ``policy`` (e.g. with
    :class:`InterleavedRunner`). With several workers in ``parallelism``, ``make_env``,
    ``policy`` and ``runner`` must pickle (a module-level function, a model, no closure).
    """
    wanted = list(seeds)
    done = {int(r["seed"]) for r in read_records(log)}
    todo = [s for s in wanted if s not in done]
    episodes = run_in_order(EpisodeJob(make_env, policy, policy_seed, runner), todo, parallelism)
    bar = make_progress() if progress else None
    task = (
        bar.add_task(description, total=len(wanted), completed=len(wanted) - len(todo), status="")
        if bar
        else None
    )
    if bar:
        bar.start()
    try:
        for episode in episodes:
            if on_episode is not None:
                on_episode(episode)
            append_record(log, episode.record())
            if bar is not None and task is not None:
                bar.update(task, advance=1, status=episode.outcome)
    finally:
        if bar is not None:
            bar.stop()
    wanted_set = set(wanted)
    return summarise(r for r in read_records(log) if int(r["seed"]) in wanted_set)
