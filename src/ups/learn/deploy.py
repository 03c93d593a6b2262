"""Deploying what was learned: the proposer after learning (the paper's Appendix D).

UPS draws K/2 proposals from the combined policy (base + gated residual) and K/2 from the
frozen base policy, so that the verifier can still choose the base behaviour where the
residual over-corrects toward the modes its data showed. The DAgger baselines run the combined
policy alone. Either way only the steering parts change; the loop, the verifier and the
calibration are those of any other run (which is why recalibration is a new collection of
calibration episodes with these parts).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

from ups.config import SettingError
from ups.imagine.mixture import PolicyMix
from ups.imagine.protocols import Policy, SeededPolicy
from ups.learn.combined import CombinedPolicy
from ups.learn.training import corrections_problem, load_corrections
from ups.steer.factory import SteeringParts

COMBINED = "combined"
BASE = "base"


def learned_mix(combined: Policy, base: Policy) -> PolicyMix:
    """K/2 samples from the combined policy, then K/2 from the base policy."""
    return PolicyMix(((COMBINED, combined), (BASE, base)))


@dataclass(frozen=True)
class LearnedProposal:
    residual_dir: str = field(
        default="",
        metadata={"help": "residual + gate folder written by `ups learn train` (empty: none)"},
    )
    residual_mix: bool = field(
        default=True,
        metadata={
            "help": "K/2 proposals from the corrected policy and K/2 from the base policy "
            "(--no-residual-mix: all from the corrected one)"
        },
    )

    def __post_init__(self) -> None:
        problem = corrections_problem(Path(self.residual_dir)) if self.residual_dir else None
        if problem is not None:
            raise SettingError("residual_dir", self.residual_dir, problem)

    def apply(self, parts: SteeringParts) -> SteeringParts:
        """``parts`` with the learned correction in the proposer (unchanged without one)."""
        if not self.residual_dir:
            return parts
        base = parts.policy
        if not isinstance(base, SeededPolicy):
            raise ValueError(
                "the combined policy needs a base policy that samples from explicit noise "
                "(a SeededPolicy) so that a chosen sample can be executed closed loop"
            )
        corrections = load_corrections(Path(self.residual_dir))
        combined = CombinedPolicy(base, corrections.residual, corrections.gate)
        if self.residual_mix:
            return replace(parts, mix=learned_mix(combined, base))
        return replace(parts, policy=combined)
