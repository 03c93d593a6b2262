"""A human watching the robot and correcting it: the per-step loop of supervised execution.

Two parts of the project hand control to a person *during* a robot's execution instead of
before it:

- UPS's intervention (paper, Sec. IV-C): when the prediction set holds only "none of the
  above", "the robot randomly selects a trajectory and explicitly asks human supervision to
  correct potential failures"; the person teleoperates "before handing back authority"
  (Appendix D). The robot runs one of its own samples and the person steps in only where it
  goes wrong, so a sample that would have succeeded costs no human step.
- The DAgger baselines (:mod:`ups.learn.dagger`), which watch every trajectory.

Both are this module's :func:`run_supervised`: the base policy plays chunks of
``action_horizon`` actions planned from the latest *real* observations, a :class:`Supervisor`
decides before every step who is in control, and while the human acts the policy's chunks are
shadowed, not executed (the base action a residual policy learns against). A chunk is
re-planned whenever control changes hands: the human starts from the state they took over, and
so does the robot when it gets control back (the shadowed chunk was planned for states the
human has since left). Until the first change of hands the robot may follow a given sample's
own noise, so a supervised sample that needs no correction is executed exactly as
:func:`ups.steer.execution.execute_plan` would execute it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from ups.imagine.protocols import Observation, Policy, SeededPolicy, adjusted


class Stepper(Protocol):
    """A real environment stepped one action at a time."""

    def step(self, action: npt.NDArray[np.floating[Any]]) -> tuple[Observation, bool]:
        """Execute one action: the observation after it, and whether the task is over (done
        successfully or not; not a time limit, which the caller keeps)."""
        ...


class Expert(Protocol):
    """The human's controller (a teleoperator, or a scripted expert in simulation)."""

    def reset(self) -> None:
        """Forget the past: called at every takeover, which may start from any state."""
        ...

    def act(self, observation: Observation) -> npt.NDArray[np.floating[Any]]: ...


class Supervisor(Protocol):
    """Decides, before every step, whether the human is in control for that step."""

    def reset(self, generator: np.random.Generator) -> None:
        """Start a trajectory; ``generator`` is the only randomness the supervisor may use."""
        ...

    def human_in_control(self, history: Sequence[Observation], human: bool) -> bool:
        """``history``: every real observation of the trajectory so far, the latest last;
        ``human``: who had control at the previous step (False at the first)."""
        ...


class DeviationMonitor(Protocol):
    """A privileged observer of the task: what a human watching the robot would judge.

    It is called once per step with the current observation, :meth:`deviates` while the robot
    acts and :meth:`resolved` while the human does, so it may keep memory between calls (e.g.
    whether the object was ever lifted).
    """

    def reset(self) -> None: ...

    def deviates(self, observation: Observation) -> bool:
        """The robot's behaviour departs from the user's intent: take over."""
        ...

    def resolved(self, observation: Observation) -> bool:
        """The departure is undone and the robot can carry on: hand back."""
        ...


@dataclass(frozen=True)
class Human:
    """A person who watches (``monitor``) and, when they step in, acts (``expert``)."""

    monitor: DeviationMonitor
    expert: Expert


@dataclass
class HumanGate:
    """A human-gated supervisor (HG-DAgger's, and UPS's supervised sample): the human decides,
    here through a :class:`DeviationMonitor`."""

    monitor: DeviationMonitor

    def reset(self, generator: np.random.Generator) -> None:
        self.monitor.reset()

    def human_in_control(self, history: Sequence[Observation], human: bool) -> bool:
        latest = history[-1]
        return not self.monitor.resolved(latest) if human else self.monitor.deviates(latest)


def padded_window(history: Sequence[Observation], length: int) -> npt.NDArray[np.floating[Any]]:
    """The latest ``length`` observation vectors ``(length, D)``, the first one repeated before
    the trajectory began: the padding the policy's training windows use."""
    window = list(history[-length:])
    window = [window[0]] * (length - len(window)) + window
    return np.stack([o.low_dim for o in window])


class _ChunkRunner:
    """The base policy as the robot runs it: one chunk at a time from the real observations,
    re-planned when the chunk runs out or control changes hands.

    Until the first re-plan the robot may follow one given sample: chunk ``i`` denoised from
    ``noises[i]`` (closed loop), or, for a policy that cannot sample from noise, the sample's
    ``plan`` itself (open loop). After it, or once the sample is used up, chunks are drawn
    fresh from ``generator``.
    """

    def __init__(
        self,
        policy: Policy,
        generator: np.random.Generator,
        noises: npt.NDArray[np.float64] | None = None,
        plan: npt.NDArray[np.floating[Any]] | None = None,
    ) -> None:
        if noises is not None and not isinstance(policy, SeededPolicy):
            raise ValueError("noises were given but the policy cannot sample from noise")
        self.policy = policy
        self.generator = generator
        self._noises = noises
        self._plan = None if plan is None or noises is not None else list(plan)
        self._chunks = 0
        self._queue: list[npt.NDArray[np.floating[Any]]] = []

    def replan(self) -> None:
        self._queue = []
        self._noises = None
        self._plan = None

    def next_action(self, history: Sequence[Observation]) -> npt.NDArray[np.floating[Any]]:
        if self._plan:
            return np.asarray(self._plan.pop(0))
        if not self._queue:
            window = padded_window(history, self.policy.obs_horizon)[None]
            if self._noises is not None and self._chunks < len(self._noises):
                assert isinstance(self.policy, SeededPolicy)
                noise = self._noises[self._chunks][None]
                self._queue = list(self.policy.sample_from_noise(window, noise)[0])
            else:
                self._queue = list(self.policy.sample(window, 1, self.generator)[0, 0])
            self._chunks += 1
        latest = np.asarray(history[-1].low_dim)[None]
        return np.asarray(adjusted(self.policy, latest, self._queue.pop(0)[None])[0])


@dataclass(frozen=True)
class SupervisedSteps:
    """One supervised stretch of execution, a row per step."""

    observations: list[Observation]
    """The real observation before each step."""
    after: list[Observation]
    """The real observation after each step."""
    base_actions: npt.NDArray[np.floating[Any]]
    """The policy's action at each step, executed or shadowed, ``(T, A)``."""
    executed: npt.NDArray[np.floating[Any]]
    """The executed action: the human's where flagged, else the policy's."""
    flags: npt.NDArray[np.bool_]
    """Whether the human was in control at each step."""
    takeovers: int
    done: bool
    """The environment said the task was over."""


def run_supervised(
    env: Stepper,
    policy: Policy,
    supervisor: Supervisor,
    expert: Expert,
    history: Sequence[Observation],
    *,
    steps: int,
    generator: np.random.Generator,
    noises: npt.NDArray[np.float64] | None = None,
    plan: npt.NDArray[np.floating[Any]] | None = None,
) -> SupervisedSteps:
    """Run ``steps`` steps from the real ``history`` with the human stepping in as
    ``supervisor`` decides. ``generator`` feeds the policy and the supervisor through two
    independent children (in that order), so the run depends on its own generator only.

    ``noises`` ``(chunks, ...)`` (or, without them, the ``plan`` ``(T, A)``): the robot follows
    that sample until control first changes hands.
    """
    if steps < 1:
        raise ValueError(f"steps must be positive, got {steps}")
    policy_rng, supervisor_rng = generator.spawn(2)
    runner = _ChunkRunner(policy, policy_rng, noises, plan)
    supervisor.reset(supervisor_rng)
    seen = list(history)
    before: list[Observation] = []
    base_actions, executed, flags = [], [], []
    human, takeovers, done = False, 0, False
    for _ in range(steps):
        take = supervisor.human_in_control(seen, human)
        if take != human:
            runner.replan()
            if take:
                expert.reset()
                takeovers += 1
        human = take
        now = seen[-1]
        base = runner.next_action(seen)
        action = np.asarray(expert.act(now)) if human else base
        before.append(now)
        base_actions.append(base)
        executed.append(action)
        flags.append(human)
        observation, done = env.step(action)
        seen.append(observation)
        if done:
            break
    return SupervisedSteps(
        observations=before,
        after=seen[len(history) :],
        base_actions=np.asarray(base_actions),
        executed=np.asarray(executed),
        flags=np.asarray(flags, dtype=bool),
        takeovers=takeovers,
        done=done,
    )
