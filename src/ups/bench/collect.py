"""Resumable scoring: each scored episode is appended as soon as it exists.

Scoring with a real verifier is the slow, paid part of every experiment; an interrupted run
must not lose it. Records are keyed by episode id and carry the full episode, so a resumed run
can check that it is scoring the same episodes and not silently mixing two datasets. Episodes
the verifier could not score are recorded too (with the reason), so a resumed run neither retries
them forever nor forgets that they were dropped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rich.progress import Progress

from ups.bench.scorers import EpisodeScorer, UnscorableEpisodeError
from ups.records import append_record, read_records
from ups.types import Episode, ScoredEpisode


class StaleRecordsError(RuntimeError):
    """Stored scores belong to different episodes than the ones being scored."""


@dataclass(frozen=True)
class ScoringOutcome:
    scored: list[ScoredEpisode]
    """Scored episodes, in the order they were asked for (unscorable ones left out)."""
    failures: dict[str, str]
    """Episode id -> why the verifier could not score it."""


def score_episodes(
    episodes: Sequence[Episode],
    scorer: EpisodeScorer,
    path: Path,
    *,
    failures_path: Path | None = None,
    progress: bool = True,
    description: str = "scoring",
) -> ScoringOutcome:
    """Scores of ``episodes``, reusing what ``path`` (and ``failures_path``) already hold."""
    failures_file = failures_path or path.with_name(path.stem + ".failures.jsonl")
    stored: dict[str, ScoredEpisode] = {}
    for record in read_records(path):
        scored = ScoredEpisode.from_dict(record)
        stored[scored.episode.episode_id] = scored
    failures = {str(r["episode_id"]): str(r["reason"]) for r in read_records(failures_file)}
    if len({e.episode_id for e in episodes}) != len(episodes):
        raise ValueError("episode ids must be unique to score resumably")
    for episode in episodes:
        previous = stored.get(episode.episode_id)
        if previous is not None and previous.episode != episode:
            raise StaleRecordsError(
                f"{path} holds a different episode under id '{episode.episode_id}': it was made "
                "with another seed or configuration; use a new run directory"
            )
    missing = [e for e in episodes if e.episode_id not in stored and e.episode_id not in failures]
    if missing:
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"{description} ({scorer.name})", total=len(episodes))
            bar.update(task, completed=len(episodes) - len(missing))
            for episode in missing:
                try:
                    scored = scorer.score(episode)
                except UnscorableEpisodeError as error:
                    append_record(
                        failures_file, {"episode_id": episode.episode_id, "reason": error.reason}
                    )
                    failures[episode.episode_id] = error.reason
                else:
                    append_record(path, scored.to_dict())
                    stored[episode.episode_id] = scored
                bar.advance(task)
    return ScoringOutcome(
        scored=[stored[e.episode_id] for e in episodes if e.episode_id in stored],
        failures={
            e.episode_id: failures[e.episode_id] for e in episodes if e.episode_id in failures
        },
    )
