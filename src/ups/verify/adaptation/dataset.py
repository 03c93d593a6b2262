"""The training set of the adapted verifier: generated instructions, then examples per role.

Deterministic given the seed: the same configuration always yields the same examples in the
same order (the instructions come from one generator, the examples from another).
"""

from __future__ import annotations

import random
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

from ups.config import at_least, open_unit
from ups.verify.adaptation.examples import Domain, Example, ExampleMaker
from ups.verify.adaptation.grammar import GeneratedInstruction, generate
from ups.verify.adaptation.guard import EvaluationGuard, normalise
from ups.verify.prompts import PromptRole

ROLE_MIX: tuple[tuple[PromptRole, float], ...] = (
    (PromptRole.INTENT_HYPOTHESES, 0.20),
    (PromptRole.INTENT_PROBABILITIES, 0.12),
    (PromptRole.INTENT_OPTION_SCORE, 0.18),
    (PromptRole.VANILLA_SCORE, 0.20),
    (PromptRole.FOREWARN_SELECT, 0.10),
    (PromptRole.COT_ANALYSE, 0.04),
    (PromptRole.COT_SCORE, 0.04),
    (PromptRole.CLARIFY_QUESTION, 0.06),
    (PromptRole.REWRITE_INSTRUCTION, 0.06),
)
"""Share of the examples per prompt role: the Bayesian-intent chain's three prompts and the
vanilla score carry most of the weight, since they score every query."""


@dataclass(frozen=True)
class DataConfig:
    seed: int = field(default=0, metadata={"help": "seed of the generated data"})
    instructions: int = field(
        default=8000, metadata={"help": "distinct generated instructions to draw examples from"}
    )
    examples: int = field(default=6000, metadata={"help": "training examples"})
    ambiguous_share: float = field(
        default=0.4, metadata={"help": "share of ambiguous generated instructions"}
    )

    def __post_init__(self) -> None:
        at_least("instructions", self.instructions, 10)
        at_least("examples", self.examples, 1)
        open_unit("ambiguous_share", self.ambiguous_share)


@dataclass(frozen=True)
class TrainingData:
    config: DataConfig
    instructions: list[GeneratedInstruction]
    examples: list[Example]
    rejected: int
    """Generated instructions the evaluation guard dropped."""
    closest: float
    """The highest Jaccard similarity of a kept instruction to an evaluation instruction."""


def instruction_pool(
    domains: Sequence[Domain], guard: EvaluationGuard, config: DataConfig
) -> list[GeneratedInstruction]:
    """``config.instructions`` distinct instructions, none of them held out by the guard."""
    rng = random.Random(config.seed)
    books = [d.phrasebook for d in domains]
    pool: list[GeneratedInstruction] = []
    seen: set[str] = set()
    attempts = 0
    while len(pool) < config.instructions:
        attempts += 1
        if attempts > 50 * config.instructions:
            raise RuntimeError(
                f"the grammar yields only {len(pool)} distinct admissible instructions; ask "
                "for fewer"
            )
        (instruction,) = generate(rng, books, 1, p_ambiguous=config.ambiguous_share)
        key = normalise(instruction.text)
        if key in seen or not guard.accept(instruction.text):
            continue
        seen.add(key)
        pool.append(instruction)
    return pool


def build_examples(
    domains: Sequence[Domain], pool: Sequence[GeneratedInstruction], config: DataConfig
) -> list[Example]:
    """``config.examples`` examples, roles drawn by :data:`ROLE_MIX`."""
    rng = random.Random(config.seed + 1)
    makers = {d.task: ExampleMaker(d) for d in domains}
    ambiguous = [i for i in pool if len(i.intents) > 1]
    roles = [role for role, _ in ROLE_MIX]
    weights = [weight for _, weight in ROLE_MIX]
    examples = []
    for _ in range(config.examples):
        role = rng.choices(roles, weights)[0]
        if role in (PromptRole.CLARIFY_QUESTION, PromptRole.REWRITE_INSTRUCTION) and ambiguous:
            spec = ambiguous[rng.randrange(len(ambiguous))]
        else:
            spec = pool[rng.randrange(len(pool))]
        maker = makers[spec.task]
        if role is PromptRole.INTENT_HYPOTHESES:
            examples.append(maker.hypotheses(rng, spec))
        elif role is PromptRole.INTENT_PROBABILITIES:
            examples.append(maker.intent_probabilities(rng, spec))
        elif role is PromptRole.INTENT_OPTION_SCORE:
            examples.append(maker.option_score(rng))
        elif role is PromptRole.CLARIFY_QUESTION:
            examples.append(maker.clarify_question(rng, spec))
        elif role is PromptRole.REWRITE_INSTRUCTION:
            examples.append(maker.rewrite(rng, spec))
        else:
            examples.append(maker.scored(rng, spec, role))
    return examples


def training_data(
    domains: Sequence[Domain], held_out: Sequence[str], config: DataConfig
) -> TrainingData:
    if not domains:
        raise ValueError("no task provides a phrasebook: there is nothing to generate from")
    guard = EvaluationGuard(held_out)
    pool = instruction_pool(domains, guard, config)
    examples = build_examples(domains, pool, config)
    return TrainingData(config, pool, examples, guard.rejected, guard.closest)


def continued_pool(
    domains: Sequence[Domain], held_out: Sequence[str], data: TrainingData, n: int
) -> list[GeneratedInstruction]:
    """``n`` instructions of the generator that made ``data``'s pool, gone on past it: the
    pool's instructions first (the generator is one stream of draws), then new ones under the
    same evaluation guard. For what needs more instructions than the adapter was trained on."""
    return instruction_pool(
        domains, EvaluationGuard(held_out), replace(data.config, instructions=n)
    )
