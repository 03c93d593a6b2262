"""Collect base-policy rollouts into a robomimic-layout HDF5 file (world-model training data).

Each finished episode is appended to the HDF5 file (with its seed and outcome as attributes)
and then to the JSON-lines log. A rerun skips seeds already logged; an episode that reached
the HDF5 file but not the log (killed in between) is not stored twice.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import h5py

from ups.imagine.protocols import Policy
from ups.parallel import SEQUENTIAL, Parallelism
from ups.policies.dataset import ObsLayout, append_trajectory
from ups.policies.runner import (
    Episode,
    EpisodeRunner,
    EpisodicEnv,
    EvaluationSummary,
    run_episodes,
)

ROLLOUTS_FILE = "rollouts.hdf5"
EPISODES_LOG = "episodes.jsonl"


def stored_seeds(path: Path) -> set[int]:
    if not path.exists():
        return set()
    with h5py.File(path, "r") as handle:
        data = handle.get("data")
        if data is None:
            return set()
        return {int(group.attrs["seed"]) for group in data.values() if "seed" in group.attrs}


def collect_rollouts(
    make_env: Callable[[], EpisodicEnv],
    policy: Policy,
    layout: ObsLayout,
    seeds: Iterable[int],
    out_dir: Path,
    *,
    policy_seed: int = 0,
    progress: bool = False,
    runner: EpisodeRunner | None = None,
    source: str = "base policy rollout",
    parallelism: Parallelism = SEQUENTIAL,
) -> EvaluationSummary:
    """Run the policy once per seed and store every episode in ``out_dir/rollouts.hdf5``.

    ``runner`` replaces the closed-loop episode and ``parallelism`` runs several at once (see
    :func:`~ups.policies.runner.run_episodes`); episodes are stored in seed order whatever the
    number of workers. ``source`` is recorded in each trajectory's attributes.
    """
    path = out_dir / ROLLOUTS_FILE
    already = stored_seeds(path)

    def store(episode: Episode) -> None:
        if episode.seed in already:
            return
        append_trajectory(
            path,
            layout,
            episode.observations,
            episode.actions,
            states=episode.states,
            attrs={
                "seed": episode.seed,
                "outcome": episode.outcome,
                "source": source,
                **episode.info,
            },
        )

    return run_episodes(
        make_env,
        policy,
        seeds,
        out_dir / EPISODES_LOG,
        policy_seed=policy_seed,
        on_episode=store,
        progress=progress,
        description="rollouts",
        runner=runner,
        parallelism=parallelism,
    )
