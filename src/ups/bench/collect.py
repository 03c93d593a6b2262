"""Resumable scoring: each scored episode is appended as soon as it exists.

Scoring with a real verifier is the slow, paid part of every experiment; an interrupted run
must not lose it. Records are keyed by episode id and carry the full episode, so a resumed run
can check that it is scoring the same episodes and not silently mixing two datasets. Episodes
the verifier could not score are recorded too (with the reason), so a resumed run neither retries
them forever nor forgets that they were dropped.

:class:`ScoringRecords` is the bookkeeping alone, so that the episodes still to score may be
scored anywhere (in this process by :func:`score_episodes`, or on worker processes, each
result handed back as a :data:`ScoringResult`) and recorded here in episode order.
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


@dataclass(frozen=True)
class Unscorable:
    """An episode the verifier could not score, as a value: a worker process hands it back
    like a score (an :class:`UnscorableEpisodeError` raised there would end the whole step)."""

    episode_id: str
    reason: str


ScoringResult = ScoredEpisode | Unscorable


def score_one(scorer: EpisodeScorer, episode: Episode) -> ScoringResult:
    """The scores of ``episode``, or why it could not be scored."""
    try:
        return scorer.score(episode)
    except UnscorableEpisodeError as error:
        return Unscorable(episode.episode_id, error.reason)


class ScoringRecords:
    """The scores (and failures) ``path`` holds for ``episodes``, and those still missing.

    Opening checks that every stored score belongs to the episode asked for under its id, so
    a resumed run never mixes two datasets; :meth:`record` appends each new result at once.
    """

    def __init__(
        self, episodes: Sequence[Episode], path: Path, failures_path: Path | None = None
    ) -> None:
        if len({e.episode_id for e in episodes}) != len(episodes):
            raise ValueError("episode ids must be unique to score resumably")
        self.episodes = list(episodes)
        self.path = path
        self.failures_path = failures_path or path.with_name(path.stem + ".failures.jsonl")
        self._stored: dict[str, ScoredEpisode] = {}
        for record in read_records(path):
            scored = ScoredEpisode.from_dict(record)
            self._stored[scored.episode.episode_id] = scored
        self._failures = {
            str(r["episode_id"]): str(r["reason"]) for r in read_records(self.failures_path)
        }
        for episode in self.episodes:
            previous = self._stored.get(episode.episode_id)
            if previous is not None and previous.episode != episode:
                raise StaleRecordsError(
                    f"{path} holds a different episode under id '{episode.episode_id}': it was "
                    "made with another seed or configuration; use a new run directory"
                )

    @property
    def missing(self) -> list[Episode]:
        """The episodes neither scored nor recorded as unscorable, in order."""
        done = self._stored.keys() | self._failures.keys()
        return [e for e in self.episodes if e.episode_id not in done]

    def record(self, result: ScoringResult) -> None:
        if isinstance(result, Unscorable):
            append_record(
                self.failures_path, {"episode_id": result.episode_id, "reason": result.reason}
            )
            self._failures[result.episode_id] = result.reason
        else:
            append_record(self.path, result.to_dict())
            self._stored[result.episode.episode_id] = result

    def outcome(self) -> ScoringOutcome:
        ids = [e.episode_id for e in self.episodes]
        return ScoringOutcome(
            scored=[self._stored[i] for i in ids if i in self._stored],
            failures={i: self._failures[i] for i in ids if i in self._failures},
        )


def score_episodes(
    episodes: Sequence[Episode],
    scorer: EpisodeScorer,
    path: Path,
    *,
    failures_path: Path | None = None,
    progress: bool = True,
    description: str = "scoring",
) -> ScoringOutcome:
    """Scores of ``episodes`` in this process, reusing what ``path`` (and ``failures_path``)
    already hold."""
    records = ScoringRecords(episodes, path, failures_path)
    missing = records.missing
    if missing:
        with Progress(disable=not progress, transient=True) as bar:
            task = bar.add_task(f"{description} ({scorer.name})", total=len(episodes))
            bar.update(task, completed=len(episodes) - len(missing))
            for episode in missing:
                records.record(score_one(scorer, episode))
                bar.advance(task)
    return records.outcome()
