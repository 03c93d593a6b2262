"""DAgger-style intervention data: the two baselines UPS is compared with (paper, Sec. V-B).

Both baselines collect data the same way (the paper's appendix on the residual policy): the
robot runs its base policy, and when an intervention is deemed necessary the human takes over,
teleoperates, and later hands control back. What differs is *who decides*:

- **HG-DAgger** (Kelly et al., 2019) is human-gated: a supervisor who watches every trajectory
  takes over when the robot deviates from what they want and hands back once that is resolved.
  A simulated supervisor needs privileged knowledge of the task, so it is a
  :class:`~ups.steer.supervision.DeviationMonitor` that the task implements
  (:class:`~ups.steer.supervision.HumanGate` drives it).
- **EnsembleDAgger** (Menda et al., 2019) is robot-gated: the robot asks for help when an
  ensemble of policies disagrees about what to do (:class:`EnsembleGate`, threshold from
  :func:`calibrate_threshold`). Menda et al. also hand control to the expert when the novice's
  action is far from the expert's; the UPS paper's baseline asks "when the policy ensemble
  disagreement is high", and querying the human at every step would defeat the point of a
  robot-gated method, so only the doubt rule is used.

The loop is :func:`ups.steer.supervision.run_supervised`, the same one UPS's supervised
intervention runs: the base policy plays chunks from the latest *real* observations, shadowed
while the human acts, and re-planned whenever control changes hands.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ups.conformal.quantile import conformal_quantile
from ups.imagine.protocols import Observation, Policy, SeededPolicy
from ups.steer.interventions import InterventionRecord
from ups.steer.supervision import Expert, Stepper, Supervisor, padded_window, run_supervised

DEFAULT_ALPHA = 0.05
"""Share of demonstration-like states at which :class:`EnsembleGate` may ask for help.

The threshold is the conformal (1 - alpha) quantile of the disagreement on demonstration
windows, so a state exchangeable with those windows exceeds it with probability at most alpha:
alpha is the gate's false-alarm rate on states the policy was taught, where a human is not
needed. 5% keeps that floor of wasted effort below the intervention rates being compared (the
paper reports 0.06-0.27 of steps), so what the gate asks for beyond it comes from states unlike
the demonstrations, which is the doubt EnsembleDAgger means to detect. The members were
trained on those very windows, so on fresh states of the same kind their disagreement runs a
little higher and the gate fires somewhat more often than alpha.
"""


PHASE = "trajectory"
"""The ``phase`` of every record: DAgger data covers whole trajectories, not a task's phases."""


class InteractiveEnv(Stepper, Protocol):
    """What the collection loop needs from a real environment (simulator or robot)."""

    def reset(self, seed: int) -> Observation:
        """Start a trajectory from the initial state of ``seed``."""
        ...

    def achieved(self, intent: str) -> bool:
        """Whether the current state fulfils ``intent``."""
        ...


def ensemble_disagreement(
    members: Sequence[SeededPolicy],
    histories: npt.NDArray[np.floating[Any]],
    noise: npt.NDArray[np.floating[Any]],
) -> npt.NDArray[np.float64]:
    """The doubt of an ensemble at each of ``histories`` ``(B, To, D)``: one number each.

    Every member plans its executable chunk ``(Ha, A)`` for the same history *from the same
    noise* ``(B, *noise_shape)``; the disagreement is the standard deviation across members
    (population, ddof = 0) of each action entry, averaged over the chunk's steps and action
    dimensions. Sharing the noise matters: a diffusion policy's noise picks one of its modes, so
    members drawn with independent noise would "disagree" wherever the task has two good ways
    of being done, which is not doubt. What remains is the members' own difference, including
    where differently seeded members send the same noise to different modes (the calibration
    on demonstrations absorbs the part of that which is normal). Actions are compared in the
    policy's own units (for a delta controller all in [-1, 1]).
    """
    if len(members) < 2:
        raise ValueError(f"an ensemble's disagreement needs at least 2 members, got {len(members)}")
    chunks = np.stack([member.sample_from_noise(histories, noise) for member in members])
    spread: npt.NDArray[np.float64] = chunks.astype(np.float64).std(axis=0).mean(axis=(1, 2))
    return spread


def chunk_start_histories(
    trajectories: Sequence[npt.NDArray[np.floating[Any]]], obs_horizon: int, every: int
) -> npt.NDArray[np.floating[Any]]:
    """The observation histories ``(N, To, D)`` at which a chunked policy replaying each
    trajectory ``(L, D)`` would plan: steps 0, ``every``, 2 ``every``, ..., padded like
    :func:`padded_window`. These are the states :class:`EnsembleGate` is checked at."""
    if obs_horizon < 1 or every < 1:
        raise ValueError(f"obs_horizon and every must be positive, got {obs_horizon}, {every}")
    windows = []
    for observations in trajectories:
        anchors = np.arange(0, len(observations), every)
        index = np.clip(anchors[:, None] + np.arange(1 - obs_horizon, 1)[None, :], 0, None)
        windows.append(np.asarray(observations)[index])
    return np.concatenate(windows)


def calibrate_threshold(
    members: Sequence[SeededPolicy],
    histories: npt.NDArray[np.floating[Any]],
    generator: np.random.Generator,
    alpha: float = DEFAULT_ALPHA,
    batch_size: int = 1024,
) -> tuple[float, npt.NDArray[np.float64]]:
    """EnsembleDAgger's threshold from demonstration histories, and their disagreements.

    The threshold is the conformal (1 - alpha) quantile (:func:`conformal_quantile`: the
    ceil((n+1)(1-alpha))-th smallest of the n disagreements), so that a state like the
    demonstrations triggers the gate with probability at most ``alpha`` (see
    :data:`DEFAULT_ALPHA`).
    """
    shape = members[0].noise_shape
    scores = [
        ensemble_disagreement(members, batch, generator.standard_normal((batch.shape[0], *shape)))
        for batch in np.array_split(histories, max(1, -(-len(histories) // batch_size)))
    ]
    disagreements = np.concatenate(scores)
    return conformal_quantile(disagreements, alpha), disagreements


@dataclass
class EnsembleGate:
    """EnsembleDAgger's supervisor: the human is in control while the ensemble's disagreement
    exceeds ``threshold``.

    The doubt is measured once per chunk (every ``check_every`` steps, the base policy's action
    horizon): a chunked policy commits to that many actions at once, so that is the doubt it can
    act on, and a human who takes over keeps control for at least one chunk instead of
    flickering in and out step by step. Handing back is the same test: the human lets go at the
    first check where the ensemble agrees again.
    """

    members: Sequence[SeededPolicy]
    threshold: float
    check_every: int
    last_disagreement: float = field(default=0.0, init=False)
    _generator: np.random.Generator = field(default_factory=np.random.default_rng, init=False)
    _steps: int = field(default=0, init=False)
    _doubtful: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if self.check_every < 1:
            raise ValueError(f"check_every must be positive, got {self.check_every}")
        horizons = {member.obs_horizon for member in self.members}
        if len(horizons) != 1:
            raise ValueError(f"ensemble members see different obs horizons: {sorted(horizons)}")

    def reset(self, generator: np.random.Generator) -> None:
        self._generator = generator
        self._steps = 0
        self._doubtful = False

    def human_in_control(self, history: Sequence[Observation], human: bool) -> bool:
        if self._steps % self.check_every == 0:
            window = padded_window(history, self.members[0].obs_horizon)[None]
            noise = self._generator.standard_normal((1, *self.members[0].noise_shape))
            self.last_disagreement = float(ensemble_disagreement(self.members, window, noise)[0])
            self._doubtful = self.last_disagreement > self.threshold
        self._steps += 1
        return self._doubtful


@dataclass(frozen=True)
class TrajectorySummary:
    """What one collected trajectory cost the human and what it achieved (its effort rate, as
    the paper counts it, is :func:`ups.learn.effort.record_effort` of the record)."""

    seed: int
    steps: int
    intervention_steps: int
    interventions: int
    """Number of takeovers."""
    success: bool


def collect_trajectory(
    env: InteractiveEnv,
    policy: Policy,
    supervisor: Supervisor,
    expert: Expert,
    *,
    seed: int,
    intent: str,
    generator: np.random.Generator,
    max_steps: int,
    execution_id: str | None = None,
) -> tuple[InterventionRecord, TrajectorySummary]:
    """Run one trajectory from ``seed`` with the human stepping in as ``supervisor`` decides.

    The record has one row per step: the observation before it, the base policy's action
    (executed or shadowed), the executed action (the human's where flagged, else the base
    action) and the flag. ``generator`` feeds the policy's and the supervisor's randomness
    through two independent children, so a trajectory depends on its own generator only.
    """
    if max_steps < 1:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    first = env.reset(seed)
    run = run_supervised(
        env, policy, supervisor, expert, [first], steps=max_steps, generator=generator
    )
    record = InterventionRecord(
        execution_id=execution_id or f"seed-{seed}",
        phase=PHASE,
        observations=np.stack([o.low_dim for o in run.observations]),
        base_actions=run.base_actions,
        human_actions=run.executed,
        flags=run.flags,
        monitored=True,  # the supervisor (a person, or the ensemble's trigger) decides every step
    )
    summary = TrajectorySummary(
        seed=seed,
        steps=len(run.flags),
        intervention_steps=record.steps,
        interventions=run.takeovers,
        success=env.achieved(intent),
    )
    return record, summary
