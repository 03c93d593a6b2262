"""Resumable scoring: each scored episode is appended as soon as it exists.

Scoring with a real verifier is the slow, paid part of every experiment; an interrupted run
must not lose it. Records are keyed by episode id and carry the full episode, so a resumed run
can check that it is scoring the same episodes and not silently mixing two datasets.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from rich.progress import Progress

from ups.bench.scorers import EpisodeScorer
from ups.records import append_record, read_records
from ups.types import Episode, ScoredEpisode


class StaleRecordsError(RuntimeError):
    """Stored scores belong to different episodes than the ones being scored."""


def score_episodes(
    episodes: Sequence[Episode],
    scorer: EpisodeScorer,
    path: Path,
    *,
    progress: bool = True,
    description: str = "scoring",
) -> list[ScoredEpisode]:
    """Scored versions of ``episodes`` (in their order), reusing what ``path`` already holds."""
    stored: dict[str, ScoredEpisode] = {}
    for record in read_records(path):
        scored = ScoredEpisode.from_dict(record)
        stored[scored.episode.episode_id] = scored
    wanted = {e.episode_id for e in episodes}
    if len(wanted) != len(episodes):
        raise ValueError("episode ids must be unique to score resumably")
    for episode in episodes:
        previous = stored.get(episode.episode_id)
        if previous is not None and previous.episode != episode:
            raise StaleRecordsError(
                f"{path} holds a different episode under id '{episode.episode_id}': it was made "
                "with another seed or configuration; use a new run directory"
            )
    missing = [e for e in episodes if e.episode_id not in stored]
    if missing:
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"{description} ({scorer.name})", total=len(episodes))
            bar.update(task, completed=len(episodes) - len(missing))
            for episode in missing:
                scored = scorer.score(episode)
                append_record(path, scored.to_dict())
                stored[episode.episode_id] = scored
                bar.advance(task)
    return [stored[e.episode_id] for e in episodes]
