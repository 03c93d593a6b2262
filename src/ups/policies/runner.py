"""Run a chunked policy in a real environment: evaluation episodes and rollout collection.

The runner only needs a gymnasium-style environment (``reset(seed=...) -> (Observation, info)``,
the five-tuple ``step``) whose ``info`` names the episode's ``outcome``; the policy is any
:class:`ups.imagine.protocols.Policy`. Each episode draws its samples from a generator seeded
by (policy seed, episode seed), so an episode's result does not depend on which episodes ran
before it — an interrupted evaluation resumes with exactly the results it would have had.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ups.imagine.protocols import Observation, Policy
from ups.policies.training import make_progress
from ups.records import append_record, read_records


class EpisodicEnv(Protocol):
    def reset(
        self, *, seed: int | None = None, options: Any = None
    ) -> tuple[Observation, dict[str, Any]]: ...

    def step(self, action: np.ndarray) -> tuple[Observation, float, bool, bool, dict[str, Any]]: ...


@dataclass(frozen=True)
class Episode:
    """One real episode of the policy; ``observations[t]`` precedes ``actions[t]``."""

    seed: int
    outcome: str
    steps: int
    observations: np.ndarray
    actions: np.ndarray
    states: np.ndarray | None
    info: dict[str, Any]

    def record(self) -> dict[str, Any]:
        """The JSON-able summary written to evaluation logs."""
        return {"seed": self.seed, "outcome": self.outcome, "steps": self.steps, **self.info}


def episode_generator(policy_seed: int, episode_seed: int) -> np.random.Generator:
    return np.random.default_rng([policy_seed, episode_seed])


def run_episode(
    env: EpisodicEnv, policy: Policy, seed: int, generator: np.random.Generator
) -> Episode:
    """Reset to ``seed`` and run the policy chunk by chunk until the episode ends."""
    obs, info = env.reset(seed=seed)
    history = [obs] * policy.obs_horizon
    observations, actions, states = [], [], []
    ever_grasped = bool(info.get("grasped", False))
    done = False
    while not done:
        stacked = np.stack([o.low_dim for o in history[-policy.obs_horizon :]])
        chunk = policy.sample(stacked[None], 1, generator)[0, 0]
        for action in chunk:
            observations.append(obs.low_dim)
            states.append(obs.sim_state)
            actions.append(action)
            obs, _, terminated, truncated, info = env.step(action)
            ever_grasped = ever_grasped or bool(info.get("grasped", False))
            history.append(obs)
            if terminated or truncated:
                done = True
                break
    # The final observation closes the trajectory with a no-op row, so the outcome is in the data.
    observations.append(obs.low_dim)
    states.append(obs.sim_state)
    actions.append(np.zeros_like(actions[-1]))
    has_states = all(s is not None for s in states)
    return Episode(
        seed=seed,
        outcome=str(info["outcome"]),
        steps=len(actions) - 1,
        observations=np.asarray(observations, dtype=np.float32),
        actions=np.asarray(actions, dtype=np.float32),
        states=np.asarray(states) if has_states else None,
        info={"grasped": ever_grasped},
    )


@dataclass(frozen=True)
class EvaluationSummary:
    episodes: int
    outcomes: dict[str, int]

    def rate(self, outcome: str) -> float:
        return self.outcomes.get(outcome, 0) / self.episodes if self.episodes else 0.0

    @property
    def success_rate(self) -> float:
        return 1.0 - self.rate("failure")

    def share_of_successes(self, outcome: str) -> float:
        successes = self.episodes - self.outcomes.get("failure", 0)
        return self.outcomes.get(outcome, 0) / successes if successes else 0.0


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
) -> EvaluationSummary:
    """Run one episode per seed, appending each result to ``log`` (JSON lines) as it ends.

    Seeds already in ``log`` are skipped, so a rerun after an interruption continues where
    it stopped. ``on_episode`` receives every newly finished episode (e.g. to store it).
    """
    wanted = list(seeds)
    done = {int(r["seed"]) for r in read_records(log)}
    todo = [s for s in wanted if s not in done]
    env = make_env() if todo else None
    bar = make_progress() if progress else None
    task = (
        bar.add_task(description, total=len(wanted), completed=len(wanted) - len(todo), status="")
        if bar
        else None
    )
    if bar:
        bar.start()
    try:
        for seed in todo:
            assert env is not None
            episode = run_episode(env, policy, seed, episode_generator(policy_seed, seed))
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
