"""Rollouts on worker processes: the same records, in seed order, as one process, and a resumed
collection skips what is stored. Real (short) episodes of the shipped policy in the simulator:
two workers must reproduce each episode exactly as a direct run of it does."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from ups.parallel import Parallelism
from ups.policies.dataset import Trajectory, load_trajectories
from ups.policies.diffusion import DiffusionPolicy
from ups.policies.rollouts import EPISODES_LOG, ROLLOUTS_FILE, collect_rollouts
from ups.policies.runner import InterleavedRunner, episode_generator, run_episode
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.layout import OBS_LAYOUT
from ups.tasks.nut_square.shipped import shipped_policy, shipped_world_model

SEEDS = (5, 6, 7)
STEPS = 24
"""Episodes truncated after this many steps: three of the policy's action chunks."""
short_env = functools.partial(NutSquareEnv, max_steps=STEPS)


@pytest.fixture(scope="module")
def policy() -> DiffusionPolicy:
    return shipped_policy()


def _collect(out: Path, policy: DiffusionPolicy, workers: int, seeds: tuple[int, ...]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    collect_rollouts(
        short_env, policy, OBS_LAYOUT, seeds, out, parallelism=Parallelism(workers=workers)
    )
    return out


def _trajectories(out: Path) -> list[Trajectory]:
    return load_trajectories(out / ROLLOUTS_FILE, OBS_LAYOUT, with_states=True)


def _same(a: list[Trajectory], b: list[Trajectory]) -> None:
    assert [t.attrs for t in a] == [t.attrs for t in b]
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.observations, y.observations)
        assert np.array_equal(x.actions, y.actions)
        assert x.states is not None and y.states is not None
        assert np.array_equal(x.states, y.states)


@pytest.fixture(scope="module")
def one_and_two(
    tmp_path_factory: pytest.TempPathFactory, policy: DiffusionPolicy
) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("rollouts")
    return (
        _collect(root / "one", policy, 1, SEEDS),
        _collect(root / "two", policy, 2, SEEDS),
    )


def test_two_workers_store_the_records_of_one(
    one_and_two: tuple[Path, Path], policy: DiffusionPolicy
) -> None:
    one, two = one_and_two
    assert (one / EPISODES_LOG).read_bytes() == (two / EPISODES_LOG).read_bytes()
    stored = _trajectories(two)
    _same(_trajectories(one), stored)
    assert [t.attrs["seed"] for t in stored] == list(SEEDS)  # stored in seed order
    # and each is the episode a direct run of that seed gives
    env = short_env()
    for trajectory, seed in zip(stored, SEEDS, strict=True):
        episode = run_episode(env, policy, seed, episode_generator(0, seed))
        assert episode.steps == STEPS
        assert np.array_equal(trajectory.observations, episode.observations)
        assert np.array_equal(trajectory.actions, episode.actions)
    env.close()


def test_a_resumed_collection_skips_the_stored_episodes(
    one_and_two: tuple[Path, Path], policy: DiffusionPolicy, tmp_path: Path
) -> None:
    """Interrupted after the first episode: the rerun on two workers runs only the others (the
    stored record, marked here, stays as it was) and appends them in seed order."""
    _collect(tmp_path, policy, 1, SEEDS[:1])
    log = tmp_path / EPISODES_LOG
    marked = {**json.loads(log.read_text()), "marked": True}
    log.write_text(json.dumps(marked, sort_keys=True) + "\n")
    _collect(tmp_path, policy, 2, SEEDS)
    lines = log.read_text().splitlines()
    full = (one_and_two[1] / EPISODES_LOG).read_text().splitlines()
    assert json.loads(lines[0]) == marked and lines[1:] == full[1:]
    _same(_trajectories(tmp_path), _trajectories(one_and_two[1]))


def test_interleaved_rollouts_on_two_workers_match_one(
    policy: DiffusionPolicy, tmp_path: Path
) -> None:
    runner = InterleavedRunner(policy, shipped_world_model(), (8, 8))
    for workers in (1, 2):
        (tmp_path / str(workers)).mkdir()
        collect_rollouts(
            NutSquareEnv,
            policy,
            OBS_LAYOUT,
            SEEDS[:2],
            tmp_path / str(workers),
            runner=runner,
            parallelism=Parallelism(workers=workers),
        )
    one, two = (_trajectories(tmp_path / str(w)) for w in (1, 2))
    _same(one, two)
    assert [list(t.attrs["phase_starts"]) for t in two] == [[0, 8], [0, 8]]
    assert all(len(t) == 17 for t in two)  # two phases of 8 steps, then the closing row
