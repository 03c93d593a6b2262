"""Score functions: their arithmetic against hand-computed values, and a real-model run.

The arithmetic tests script the model's replies with ``FakeScriptedBackend`` so that the
expected probabilities can be worked out by hand (Eq. 6 marginalisation, the temperature-4
softmax, the one-hot of a direct selection).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
import torch

from ups.types import Query
from ups.verify.backends.base import Completion, GeneratedToken, ReplyBranches
from ups.verify.backends.local import LocalModel
from ups.verify.cache import cached
from ups.verify.conversation import Usage
from ups.verify.errors import (
    NoChoiceProbabilityError,
    NotSupportedError,
    ReplyParseError,
    VerifierReplyError,
    VerifyError,
)
from ups.verify.parsing import parse_probabilities
from ups.verify.prompts import (
    PromptRole,
    letter_list,
    lettered,
    letters,
    option_values,
    probability_format,
    render,
)
from ups.verify.scores import (
    SCORE_FUNCTIONS,
    ScoreFunction,
    ScoreResult,
    ScoreSettings,
    build_score_function,
    intent_marginals,
    marginalise,
    score_function,
)

LEFT = "The robot places the cup in the left bin."
RIGHT = "The robot places the cup in the right bin."
PLACE = Query.from_narrations("put the cup in a bin", [LEFT, RIGHT], phase="place")
GRASP = Query.from_narrations(
    "put the cup in a bin",
    ["The robot grasps the cup and lifts it.", "The robot fails to grasp the cup."],
    phase="grasp",
)
TWO_INTENTS = "1. The cup goes in the left bin.\n2. The cup goes in the right bin."


def intent_reply(left: str, right: str, backend_cls: Any) -> Any:
    """A script entry answering an intent-conditioned prompt by the intent it names."""

    def answer(messages: Any) -> str:
        return left if "left" in backend_cls.intent_of(messages) else right

    return answer


def test_vanilla(scripted: Any) -> None:
    backend = scripted(["Here you go:\nA: 0.7\nB: 0.2\nC: 0.1"])
    result = score_function("vanilla", backend).score(PLACE)
    assert result.probs == pytest.approx((0.7, 0.2, 0.1))
    assert result.usage == Usage(1, 10, 3)
    assert result.details["reply"].endswith("C: 0.1")
    (request,) = backend.requests
    assert request == render(PromptRole.VANILLA_SCORE, **option_values(PLACE)).messages


def test_vanilla_counts_corrective_calls(scripted: Any) -> None:
    backend = scripted(["A: 0.5", "A: 0.6\nB: 0.4\nC: 0"])
    result = score_function("vanilla", backend).score(PLACE)
    assert result.probs == pytest.approx((0.6, 0.4, 0.0))
    assert result.usage == Usage(2, 20, 6)


def test_cot_scores_given_its_analysis(scripted: Any) -> None:
    analysis = "The instruction does not say which bin, so both bins are plausible."
    backend = scripted([analysis, "A: 0.45\nB: 0.45\nC: 0.1"])
    result = score_function("cot", backend).score(PLACE)
    assert result.probs == pytest.approx((0.45, 0.45, 0.1))
    assert result.usage.calls == 2
    assert result.details["analysis"] == analysis
    assert analysis in backend.user_text(backend.requests[1])
    assert "Do not give probabilities yet" in backend.user_text(backend.requests[0])


def test_bayesian_intent_marginalises_eq6(scripted: Any) -> None:
    # P(theta|L) = {left: 0.5, right: 0.5}; P(y|left) = (.8, .1, .1); P(y|right) = (.2, .6, .2)
    # => P(y|L) = (.5*.8 + .5*.2, .5*.1 + .5*.6, .5*.1 + .5*.2) = (0.5, 0.35, 0.15)
    backend = scripted([])
    left, right = "A: 0.8\nB: 0.1\nC: 0.1", "A: 0.2\nB: 0.6\nC: 0.2"
    backend.script = [TWO_INTENTS, "A: 0.5\nB: 0.5"] + [intent_reply(left, right, backend)] * 2
    result = score_function("bayesian_intent", backend).score(PLACE)
    assert result.probs == pytest.approx((0.5, 0.35, 0.15), abs=1e-12)
    assert result.usage.calls == 4
    assert result.details["intents"] == [
        "The cup goes in the left bin.",
        "The cup goes in the right bin.",
    ]
    assert result.details["intent_probs"] == pytest.approx([0.5, 0.5])
    assert result.details["conditionals"] == [
        pytest.approx([0.8, 0.1, 0.1]),
        pytest.approx([0.2, 0.6, 0.2]),
    ]
    assert result.details["intents_reused"] is False
    # Eq. 6 conditions the options on the intent alone, not on the instruction
    for request in backend.requests[2:]:
        assert "put the cup in a bin" not in backend.user_text(request)


def test_bayesian_intent_reuses_intents_across_phases(scripted: Any) -> None:
    backend = scripted([])
    place_left, place_right = "A: 0.8\nB: 0.1\nC: 0.1", "A: 0.2\nB: 0.6\nC: 0.2"
    grasp = "A: 0.9\nB: 0.05\nC: 0.05"
    backend.script = [TWO_INTENTS, "A: 0.6\nB: 0.4"]
    backend.script += [intent_reply(place_left, place_right, backend)] * 2
    backend.script += [grasp, grasp]
    scorer = score_function("bayesian_intent", backend)
    first = scorer.score(PLACE)
    # 0.6 * (.8, .1, .1) + 0.4 * (.2, .6, .2) = (0.56, 0.30, 0.14)
    assert first.probs == pytest.approx((0.56, 0.30, 0.14), abs=1e-12)
    second = scorer.score(GRASP)
    assert second.probs == pytest.approx((0.9, 0.05, 0.05), abs=1e-12)
    assert (first.usage.calls, second.usage.calls) == (4, 2)
    assert second.details["intents_reused"] is True
    assert second.usage.prompt_tokens == 2 * backend.prompt_tokens
    assert not backend.script


def test_bayesian_intent_skips_impossible_intents_and_single_hypotheses(scripted: Any) -> None:
    backend = scripted([TWO_INTENTS, "A: 1.0\nB: 0.0", "A: 0.3\nB: 0.3\nC: 0.4"])
    result = score_function("bayesian_intent", backend).score(PLACE)
    assert result.probs == pytest.approx((0.3, 0.3, 0.4))
    assert result.usage.calls == 3
    assert result.details["conditionals"][1] is None
    single = scripted(["1. The cup goes in the left bin.", "A: 0.7\nB: 0.2\nC: 0.1"])
    result = score_function("bayesian_intent", single).score(PLACE)
    assert result.probs == pytest.approx((0.7, 0.2, 0.1))
    assert result.usage.calls == 2  # P(theta | L) = 1 needs no request
    assert result.details["intent_probs"] == [1.0]


def graded(reply: str, digits: dict[int, dict[str, float]]) -> Completion:
    """``reply`` one character per token, with alternatives (probabilities) at some of them."""
    tokens = []
    for i, char in enumerate(reply):
        alternatives = digits.get(i, {char: 1.0})
        top = tuple((t, math.log(p)) for t, p in alternatives.items())
        tokens.append(GeneratedToken(char, math.log(alternatives[char]), top))
    return Completion(reply, 10, len(reply), "stop", tokens=tuple(tokens))


# A is written .8 but the model gave its tenths digit 0 a probability of .25:
# A = .75 (.8 + 0) + .25 (0 + .05) = .6125; B = .1, C = .1; sum .8125
UNSURE = graded("A: .8\nB: .1\nC: .1", {4: {"8": 0.75, "0": 0.25}})


def test_probabilities_are_read_from_the_digit_distribution(scripted: Any) -> None:
    backend = scripted([UNSURE])
    result = score_function("vanilla", backend).score(PLACE)
    assert result.probs == pytest.approx((0.6125 / 0.8125, 0.1 / 0.8125, 0.1 / 0.8125))
    assert result.details["text_probs"] == pytest.approx([0.8, 0.1, 0.1])
    assert backend.top_logprobs_asked == [20]
    text = scripted([UNSURE])
    read = score_function("vanilla", text, ScoreSettings(value_reading="text")).score(PLACE)
    assert read.probs == pytest.approx((0.8, 0.1, 0.1)) and text.top_logprobs_asked == [0]
    with pytest.raises(ValueError, match="unknown value reading 'digits'"):
        ScoreSettings(value_reading="digits")


def test_bayesian_intent_keeps_the_text_reading_beside_the_graded_one(scripted: Any) -> None:
    # intents .5/.5 as written and read; left's conditional graded as above, right's certain
    backend = scripted([])
    right = "A: .1\nB: .8\nC: .1"
    backend.script = [TWO_INTENTS, "A: .5\nB: .5"]
    backend.script += [lambda m: UNSURE if "left" in backend.intent_of(m) else right] * 2
    result = score_function("bayesian_intent", backend).score(PLACE)
    left = (0.6125 / 0.8125, 0.1 / 0.8125, 0.1 / 0.8125)
    mixed = [0.5 * a + 0.5 * b for a, b in zip(left, (0.1, 0.8, 0.1), strict=True)]
    assert result.probs == pytest.approx(mixed)
    assert result.details["text_probs"] == pytest.approx([0.45, 0.45, 0.1])
    assert result.details["text_conditionals"][0] == pytest.approx([0.8, 0.1, 0.1])


def test_a_backend_without_token_alternatives_is_read_from_its_text(scripted: Any) -> None:
    class FakeNoAlternativesBackend(scripted):  # type: ignore[misc, valid-type]
        def complete(self, prompt: Any, **options: Any) -> Any:
            if options.get("top_logprobs"):
                raise NotSupportedError("no logprobs here")
            return super().complete(prompt, **options)

    backend = FakeNoAlternativesBackend(["A: .8\nB: .1\nC: .1"] * 2)
    scorer = score_function("vanilla", backend)
    assert scorer.score(PLACE).probs == pytest.approx((0.8, 0.1, 0.1))
    assert scorer.score(PLACE).probs == pytest.approx((0.8, 0.1, 0.1))
    assert backend.top_logprobs_asked == [0, 0]  # asked once with, then never again


def item_logprobs(table: dict[str, list[float]]) -> Any:
    """An item reading by the text the prompt names: the first key found in the last message
    gives the probabilities (as log-probabilities)."""

    def read(messages: Any, labels: Any) -> list[float]:
        text = messages[-1].content
        probs = next(v for k, v in table.items() if k in text)
        assert len(probs) == len(labels)
        return [math.log(p) for p in probs]

    return read


def test_the_item_head_reads_the_vanilla_prompt_without_a_reply(item_reader: Any) -> None:
    backend = item_reader([], items=item_logprobs({"put the cup": [0.7, 0.2, 0.1]}))
    result = score_function("vanilla", backend).score(PLACE)
    assert result.probs == pytest.approx((0.7, 0.2, 0.1))
    assert backend.requests == [] and len(backend.item_requests) == 1
    assert (
        backend.item_requests[0]
        == render(PromptRole.VANILLA_SCORE, **option_values(PLACE)).messages
    )
    assert result.usage == Usage(1, 10, 0)


SIDES_READ = {
    "goal is: The cup goes in the left": [0.8, 0.1, 0.1],
    "goal is: The cup goes in the right": [0.2, 0.6, 0.2],
}
"""P(y | theta) the item head reads for each intent of TWO_INTENTS."""
THREE_LISTS = [
    (TWO_INTENTS, math.log(0.3)),
    ("1. The cup goes in the left bin.", math.log(0.15)),
    ("1. The cup goes in the right bin.", math.log(0.05)),
]
"""Hypothesis lists with probabilities .3 / .15 / .05: left .6, right .4 (see below)."""


def test_bayesian_intent_reads_the_options_with_the_item_head(item_reader: Any) -> None:
    # hypotheses and P(theta|L) = (.25, .75) from replies; P(y|theta) read by the head:
    # left (.8, .1, .1), right (.2, .6, .2) => (.25*.8 + .75*.2, .25*.1 + .75*.6, .25*.1 + .75*.2)
    backend = item_reader([TWO_INTENTS, "A: .25\nB: .75"], items=item_logprobs(SIDES_READ))
    result = score_function("bayesian_intent", backend).score(PLACE)
    assert result.probs == pytest.approx((0.35, 0.475, 0.175))
    assert len(backend.requests) == 2 and len(backend.item_requests) == 2
    assert result.details["intent_probs"] == pytest.approx([0.25, 0.75])


def test_intent_marginals_spread_each_list_over_its_intents() -> None:
    # lists with probabilities .3 / .15 / .05 (renormalised: .6 / .3 / .1), an unparsable
    # reply left out, intents matched up to case:
    # left = .6 / 2 + .3 = .6, right = .6 / 2 + .1 = .4
    branches = ReplyBranches(
        (TWO_INTENTS, "1. The cup goes in the LEFT bin.", "1. The cup goes in the right bin.", ""),
        (math.log(0.3), math.log(0.15), math.log(0.05), math.log(0.5)),
        prompt_tokens=10,
        completion_tokens=30,
    )
    intents, probs = intent_marginals(branches, max_intents=4)
    assert intents == ("The cup goes in the left bin.", "The cup goes in the right bin.")
    assert probs == pytest.approx((0.6, 0.4), abs=1e-12)
    nothing = ReplyBranches(("",), (0.0,), prompt_tokens=10, completion_tokens=0)
    assert intent_marginals(nothing, max_intents=4) == ((), ())


def test_bayesian_intent_reads_intents_from_the_reply_branches(reply_brancher: Any) -> None:
    # P(theta|L) = (.6, .4) from the branches as above; P(y|theta) by the head:
    # (.6*.8 + .4*.2, .6*.1 + .4*.6, .6*.1 + .4*.2) = (.56, .30, .14); no reply is asked for
    backend = reply_brancher(
        [],
        items=item_logprobs(SIDES_READ),
        branches=lambda m: THREE_LISTS,
    )
    settings = ScoreSettings(intent_reading="branches")
    result = score_function("bayesian_intent", backend, settings).score(PLACE)
    assert result.probs == pytest.approx((0.56, 0.30, 0.14), abs=1e-12)
    assert result.details["intent_probs"] == pytest.approx([0.6, 0.4])
    assert backend.requests == [] and len(backend.item_requests) == 2
    expected = render(PromptRole.INTENT_HYPOTHESES, instruction=PLACE.instruction, max_intents="4")
    assert backend.branch_requests == [(expected.messages, 180, 0.05, 4)]
    assert result.usage.calls == 3


def test_the_intent_head_weighs_the_intents_the_branches_list(intent_reader: Any) -> None:
    # the branches list left and right (as above); the head reads P(theta|L) = (.9, .1) on
    # the intent-probability prompt that lists them; P(y|theta) by the item head:
    # (.9*.8 + .1*.2, .9*.1 + .1*.6, .9*.1 + .1*.2) = (.74, .15, .11)
    backend = intent_reader(
        [],
        items=item_logprobs(SIDES_READ),
        branches=lambda m: [
            (TWO_INTENTS, math.log(0.3)),
            ("1. The cup goes in the left bin.", math.log(0.15)),
        ],
        intents=lambda m, i, c: [math.log(0.9), math.log(0.1)],
    )
    settings = ScoreSettings(intent_reading="head")
    chain = score_function("bayesian_intent", backend, settings)
    result = chain.score(PLACE)
    assert result.probs == pytest.approx((0.74, 0.15, 0.11), abs=1e-12)
    assert result.details["intent_probs"] == pytest.approx([0.9, 0.1])
    labels = letters(2)
    expected = render(
        PromptRole.INTENT_PROBABILITIES,
        instruction=PLACE.instruction,
        intents=lettered(["The cup goes in the left bin.", "The cup goes in the right bin."]),
        letters=letter_list(labels),
        format=probability_format(labels),
    )
    assert backend.intent_requests == [(expected.messages, PLACE.instruction)]
    assert backend.requests == [] and result.usage.calls == 4
    # one listed intent has all the mass: the head is not asked
    single = intent_reader(
        [],
        items=item_logprobs(SIDES_READ),
        branches=lambda m: [("1. The cup goes in the left bin.", 0.0)],
        intents=lambda m, i, c: [0.0],
    )
    score_function("bayesian_intent", single, settings).score(PLACE)
    assert single.intent_requests == []


def test_without_an_intent_head_the_head_reading_is_the_branch_reading(
    intent_reader: Any,
) -> None:
    backend = intent_reader(
        [],
        items=item_logprobs(SIDES_READ),
        branches=lambda m: THREE_LISTS,
        reads_intents=False,
    )
    result = score_function("bayesian_intent", backend, ScoreSettings(intent_reading="head"))
    assert result.score(PLACE).probs == pytest.approx((0.56, 0.30, 0.14), abs=1e-12)
    assert backend.intent_requests == []


def test_the_paper_reading_of_intents_asks_for_their_probabilities(reply_brancher: Any) -> None:
    left, right = "A: 0.8\nB: 0.1\nC: 0.1", "A: 0.2\nB: 0.6\nC: 0.2"
    chosen = reply_brancher([], branches=lambda m: [("1. never asked", 0.0)])
    chosen.script = [TWO_INTENTS, "A: 0.5\nB: 0.5"] + [intent_reply(left, right, chosen)] * 2
    settings = ScoreSettings(value_reading="text", intent_reading="reply")
    result = score_function("bayesian_intent", chosen, settings).score(PLACE)
    assert result.probs == pytest.approx((0.5, 0.35, 0.15), abs=1e-12)
    assert chosen.branch_requests == []
    # a backend that cannot enumerate its replies is asked the paper's way, under either setting
    unable = reply_brancher([], branches_replies=False)
    unable.script = [TWO_INTENTS, "A: 0.5\nB: 0.5"] + [intent_reply(left, right, unable)] * 2
    settings = ScoreSettings(value_reading="text", intent_reading="branches")
    result = score_function("bayesian_intent", unable, settings)
    assert result.score(PLACE).probs == pytest.approx((0.5, 0.35, 0.15), abs=1e-12)
    assert unable.branch_requests == []
    with pytest.raises(ValueError, match="unknown intent reading 'sampled'"):
        ScoreSettings(intent_reading="sampled")


def test_chain_of_thought_is_read_from_its_reply_not_the_head(item_reader: Any) -> None:
    # its analysis comes after the options, beyond what the options' line ends have seen
    analysis = "Both bins are plausible."
    backend = item_reader(
        [analysis, "A: 0.45\nB: 0.45\nC: 0.1"], items=item_logprobs({"": [0.9, 0.05, 0.05]})
    )
    result = score_function("cot", backend).score(PLACE)
    assert result.probs == pytest.approx((0.45, 0.45, 0.1))
    assert backend.item_requests == []


def test_without_an_item_head_the_reply_is_read(scripted: Any, item_reader: Any) -> None:
    backend = scripted(["A: 0.7\nB: 0.2\nC: 0.1"])
    assert score_function("vanilla", backend).score(PLACE).probs == pytest.approx((0.7, 0.2, 0.1))

    def refuse(messages: Any, labels: Any) -> list[float]:
        raise NotSupportedError("no item head")

    refusing = item_reader(["A: 0.6\nB: 0.3\nC: 0.1"] * 2, items=refuse)
    function = score_function("vanilla", refusing)
    assert function.score(PLACE).probs == pytest.approx((0.6, 0.3, 0.1))
    assert function.score(PLACE).probs == pytest.approx((0.6, 0.3, 0.1))
    assert len(refusing.item_requests) == 1  # asked once, refused, then never again


def test_a_replay_from_a_read_only_cache_takes_the_recorded_path(
    item_reader: Any, tmp_path: Path
) -> None:
    """A backend that says it has no item head is never asked for items, so a replay of its
    recorded replies needs no item record."""
    path = tmp_path / "c.sqlite3"
    recording = item_reader(["A: 0.7\nB: 0.2\nC: 0.1"], reads_items=False)
    first = score_function("vanilla", cached(recording, path)).score(PLACE)
    replay = item_reader([], reads_items=False)
    again = score_function("vanilla", cached(replay, path, "ro")).score(PLACE)
    assert again.probs == first.probs == pytest.approx((0.7, 0.2, 0.1))
    assert recording.item_requests == replay.item_requests == []


def test_marginalise_rejects_a_weighted_intent_without_distribution() -> None:
    assert marginalise([0.25, 0.75], [(1.0, 0.0), (0.0, 1.0)], 2) == pytest.approx((0.25, 0.75))
    with pytest.raises(ValueError, match="no option distribution"):
        marginalise([0.5, 0.5], [(1.0, 0.0), None], 2)


def test_logits_softmax_at_temperature_four(scripted: Any) -> None:
    backend = scripted([], logprobs={"A": math.log(0.5), "B": math.log(0.3), "C": math.log(0.2)})
    result = score_function("logits", backend).score(PLACE)
    # softmax(log p / 4) = p**0.25 / sum: 0.5**.25 = 0.840896, 0.3**.25 = 0.740083,
    # 0.2**.25 = 0.668740, sum 2.249719
    assert result.probs == pytest.approx((0.373778, 0.328967, 0.297255), abs=1e-6)
    assert result.usage.calls == 1 and result.usage.completion_tokens == 0
    assert result.details["temperature"] == 4.0
    one = score_function("logits", backend, ScoreSettings(logit_temperature=1.0)).score(PLACE)
    assert one.probs == pytest.approx((0.5, 0.3, 0.2))


def test_logits_count_unreported_letters_as_zero(scripted: Any) -> None:
    backend = scripted([], logprobs={"A": math.log(0.5), "B": math.log(0.3)})
    result = score_function("logits", backend).score(PLACE)
    a, b = 0.5**0.25, 0.3**0.25
    assert result.probs == pytest.approx((a / (a + b), b / (a + b), 0.0))
    assert result.details["missing"] == ["C"]


def test_logits_without_any_reported_letter_are_a_verifier_error(scripted: Any) -> None:
    # once a plain ValueError that crashed whole benchmarks: it must be the verifier's own
    # error, which a benchmark records as an unscorable episode and steering answers by help
    backend = scripted([], logprobs={"Z": math.log(0.9)})
    with pytest.raises(NoChoiceProbabilityError, match="fake:scripted on the 'forewarn_select'"):
        score_function("logits", backend).score(PLACE)
    assert issubclass(NoChoiceProbabilityError, VerifyError)


def test_logits_need_a_backend_with_logprobs(scripted: Any) -> None:
    class FakeTextOnlyBackend(scripted):  # type: ignore[misc, valid-type]
        def choice_distribution(self, prompt: Any, candidates: Any) -> Any:
            raise NotSupportedError("no logprobs here")

    with pytest.raises(NotSupportedError):
        score_function("logits", FakeTextOnlyBackend([])).score(PLACE)


def test_forewarn_is_one_hot(scripted: Any) -> None:
    result = score_function("forewarn", scripted(["B"])).score(PLACE)
    assert result.probs == (0.0, 1.0, 0.0)
    assert result.details["choice"] == 1


def test_unusable_replies_raise_instead_of_inventing(scripted: Any) -> None:
    backend = scripted(["A: 0.5", "A: 0.5", "A: 0.5"])
    with pytest.raises(VerifierReplyError, match="vanilla_score"):
        score_function("vanilla", backend).score(PLACE)


def test_score_result_validates() -> None:
    with pytest.raises(ValueError, match="sum to"):
        ScoreResult((0.5, 0.4))
    with pytest.raises(ValueError, match="outside"):
        ScoreResult((1.5, -0.5))


def test_build_rejects_unknown_names_before_loading_anything() -> None:
    with pytest.raises(ValueError, match="choose one of vanilla, cot, bayesian_intent"):
        build_score_function("magic")
    with pytest.raises(ValueError, match="unknown cache mode 'sometimes'"):
        build_score_function("vanilla", cache_mode="sometimes")
    assert SCORE_FUNCTIONS == ("vanilla", "cot", "bayesian_intent", "logits", "forewarn")


# --- the real local model -------------------------------------------------------------------


def reference_letter_probs(model: LocalModel, query: Query, temperature: float) -> list[float]:
    """Softmax(logits / T) over the option letters, computed directly with transformers."""
    tokenizer, network = model._tokenizer, model._model
    prompt = render(PromptRole.FOREWARN_SELECT, **option_values(query)).messages
    ids = tokenizer.apply_chat_template(
        [m.to_dict() for m in prompt], add_generation_prompt=True, return_dict=True
    )["input_ids"]
    with torch.inference_mode():
        logits = network(input_ids=torch.tensor([ids])).logits[0, -1].double()
    logprobs = torch.log_softmax(logits, dim=-1)
    letter_logprobs = []
    for letter in "ABC":
        ids_ = [tokenizer.convert_tokens_to_ids(t) for t in (letter, "Ġ" + letter)]
        letter_logprobs.append(float(torch.logsumexp(logprobs[ids_], dim=0)))
    scaled = torch.tensor(letter_logprobs) / temperature
    return torch.softmax(scaled, dim=0).tolist()


def test_logits_on_the_local_model_match_a_direct_computation(
    local_model: LocalModel, tmp_path: Path
) -> None:
    cache = tmp_path / "responses.sqlite3"
    scorer: ScoreFunction = build_score_function("logits", "local:smollm2", cache_path=cache)
    result = scorer.score(PLACE)
    assert result.probs == pytest.approx(reference_letter_probs(local_model, PLACE, 4.0), abs=1e-5)
    assert result.usage.cache_hits == 0
    replayed = build_score_function("logits", cache_path=cache, cache_mode="ro").score(PLACE)
    assert replayed.probs == pytest.approx(result.probs, abs=1e-12)
    assert replayed.usage.cache_hits == replayed.usage.calls == 1
    assert replayed.usage.prompt_tokens == result.usage.prompt_tokens


def test_self_reported_scores_on_the_local_model(local_model: LocalModel, tmp_path: Path) -> None:
    """SmolLM2 rarely writes a usable distribution: the outcome must be either a distribution
    read from its actual reply, or the documented error carrying that reply."""
    settings = ScoreSettings(max_corrections=0)
    scorer = build_score_function("vanilla", cache_path=tmp_path / "c.sqlite3", settings=settings)
    try:
        result = scorer.score(PLACE)
    except VerifierReplyError as error:
        assert error.role == "vanilla_score" and error.model == "local:smollm2"
        with pytest.raises(ReplyParseError):
            parse_probabilities(error.reply, ("A", "B", "C"))
        return
    assert result.details["text_probs"] == list(
        parse_probabilities(result.details["reply"], ("A", "B", "C"))
    )
    text = ScoreSettings(max_corrections=0, value_reading="text")
    again = build_score_function("vanilla", cache_path=tmp_path / "t.sqlite3", settings=text)
    assert again.score(PLACE).probs == pytest.approx(result.details["text_probs"])
