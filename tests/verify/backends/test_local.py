"""The embedded local model, for real: decoding against transformers' own generate, logits
against a direct forward pass, sampling reproducibility, stop sequences, limits.

Every test shares one loaded SmolLM2 and keeps replies to a few tokens.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from ups.verify.backends.base import Message, ReplyBranches
from ups.verify.backends.drafting import DraftSettings
from ups.verify.backends.local import Generation, LocalBackend, LocalModel
from ups.verify.errors import NotSupportedError
from ups.verify.intent_head import IntentHead
from ups.verify.item_head import ItemHead

CHAT = (Message("user", "Name a colour."),)


def chat_ids(model: LocalModel, messages: tuple[Message, ...]) -> list[int]:
    return list(
        model._tokenizer.apply_chat_template(
            [m.to_dict() for m in messages], add_generation_prompt=True, return_dict=True
        )["input_ids"]
    )


def test_greedy_decoding_matches_transformers_generate(
    local_model: LocalModel, local_backend: LocalBackend
) -> None:
    ids = chat_ids(local_model, CHAT)
    with torch.inference_mode():
        reference = local_model._model.generate(
            torch.tensor([ids]), max_new_tokens=8, do_sample=False, eos_token_id=[0, 1, 2]
        )[0, len(ids) :].tolist()
    expected = local_model._tokenizer.decode(reference, skip_special_tokens=True)
    completion = local_backend.complete(CHAT, max_tokens=8)
    assert completion.text == expected
    assert completion.prompt_tokens == len(ids)
    assert completion.completion_tokens == len(reference)
    assert local_backend.name == "local:smollm2" and local_backend.model == "smollm2"


def test_choice_distribution_matches_a_direct_forward_pass(
    local_model: LocalModel, local_backend: LocalBackend
) -> None:
    tokenizer = local_model._tokenizer
    ids = chat_ids(local_model, CHAT)
    with torch.inference_mode():
        logits = local_model._model(input_ids=torch.tensor([ids])).logits[0, -1].double()
    logprobs = torch.log_softmax(logits, dim=-1)
    dist = local_backend.choice_distribution(CHAT, ["A", "B", "Red"])
    for candidate, value in zip(dist.candidates, dist.logprobs, strict=True):
        variants = [tokenizer.convert_tokens_to_ids(t) for t in (candidate, "Ġ" + candidate)]
        assert value == pytest.approx(float(torch.logsumexp(logprobs[variants], 0)), abs=1e-4)
    assert dist.prompt_tokens == len(ids)
    assert dist.missing == ()
    with pytest.raises(ValueError, match="not a single token"):
        local_backend.choice_distribution(CHAT, ["Aquamarine-ish"])


def test_seeded_sampling_is_reproducible(local_backend: LocalBackend) -> None:
    def sample(seed: int) -> str:
        return local_backend.complete(CHAT, temperature=1.5, max_tokens=6, seed=seed).text

    assert sample(1) == sample(1)
    assert len({sample(1), sample(2), sample(3)}) > 1
    with pytest.raises(ValueError, match="needs a seed"):
        local_backend.complete(CHAT, temperature=0.7, max_tokens=4)


def test_stop_sequences_end_the_reply(local_model: LocalModel) -> None:
    prompt = "1, 2, 3, 4, 5, 6,"
    free = local_model.generate(prompt, max_tokens=8)
    assert " 8" in free.text, free.text  # the model counts on
    stopped = local_model.generate(prompt, max_tokens=8, stop=[" 8"])
    assert free.text.startswith(stopped.text) and " 8" not in stopped.text
    assert stopped.finish_reason == "stop" and stopped.stopped_by_text
    assert free.finish_reason == "length"
    assert stopped.completion_tokens < free.completion_tokens


def test_generated_tokens_carry_logprobs_and_alternatives(local_model: LocalModel) -> None:
    generation = local_model.generate(CHAT, max_tokens=3, top_logprobs=5)
    for token in generation.tokens:
        values = [lp for _, lp in token.top]
        assert len(token.top) == 5 and values == sorted(values, reverse=True)
        assert token.top[0] == (token.text, pytest.approx(token.logprob))  # greedy = top-1
        assert math.fsum(math.exp(v) for v in values) <= 1.0 + 1e-6
    assert "".join(t.text for t in generation.tokens).startswith(generation.text)


def test_the_backend_reports_tokens_only_when_asked(local_backend: LocalBackend) -> None:
    plain = local_backend.complete(CHAT, max_tokens=4)
    graded = local_backend.complete(CHAT, max_tokens=4, top_logprobs=3)
    assert plain.tokens == () and graded.text == plain.text
    assert len(graded.tokens) == graded.completion_tokens - int(graded.finish_reason == "stop")
    assert all(len(t.top) == 3 and t.top[0][0] == t.text for t in graded.tokens)
    with pytest.raises(ValueError, match="top_logprobs must be 0-20"):
        local_backend.complete(CHAT, top_logprobs=21)


def test_limits_are_explained(local_model: LocalModel) -> None:
    with pytest.raises(ValueError, match="exceeds smollm2's context"):
        local_model.generate("word " * 10, max_tokens=local_model.context_length)
    with pytest.raises(ValueError, match="at least one message"):
        local_model.generate((), max_tokens=2)


def test_a_bfloat16_model_is_a_separate_shared_model(local_backend: LocalBackend) -> None:
    halved = LocalBackend.open("smollm2", dtype="bfloat16")
    assert halved.local_model is LocalBackend.open("smollm2", dtype="bfloat16").local_model
    assert halved.local_model is not local_backend.local_model
    # the spec that opens it again, and a model name that keeps its cached replies apart
    assert (halved.name, local_backend.name) == ("local:smollm2@bfloat16", "local:smollm2")
    assert (halved.model, local_backend.model) == ("smollm2@bfloat16", "smollm2")
    completion = halved.complete(CHAT, max_tokens=4)
    assert completion.prompt_tokens == local_backend.complete(CHAT, max_tokens=4).prompt_tokens
    assert completion.completion_tokens > 0
    # bfloat16 rounds a pass over several positions too differently from a step to draft
    assert halved.local_model.drafting is None and local_backend.local_model.drafting


ITEMS = (Message("user", "Goal: left.\nA) The cup goes left.\nB) The cup goes right.\nAnswer:"),)


def test_item_features_are_the_states_after_the_blocks_at_each_line_end(
    local_model: LocalModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    ids = local_model.encode(ITEMS)
    tokens = [local_model.decode([i]) for i in ids]
    # the chat's lines ending in "." are the goal's and then the two items'
    ends = [i for i in range(len(ids) - 1) if tokens[i] == "." and tokens[i + 1] == "\n"]
    assert len(ends) == 3
    with torch.inference_mode():
        states = local_model._model(input_ids=torch.tensor([ids]), output_hidden_states=True)
    expected = states.hidden_states[7][0, ends[1:]]
    passed: list[int] = []
    hidden_states = local_model._decoder.hidden_states

    def recorded(ids: list[int], blocks: int) -> torch.Tensor:
        passed.append(len(ids))
        return hidden_states(ids, blocks)

    monkeypatch.setattr(local_model._decoder, "hidden_states", recorded)
    features = local_model.item_features(ITEMS, ["A", "B"], 7)
    assert passed == [ends[-1] + 1]  # causal: what follows the last item line changes nothing
    assert features.shape == (2, expected.shape[1])
    assert float((torch.from_numpy(features) - expected).abs().max()) < 1e-3


def test_the_item_head_reads_the_features(local_model: LocalModel) -> None:
    features = local_model.item_features(ITEMS, ["A", "B"], 4)
    width = features.shape[1]
    weight = np.zeros(width, dtype=np.float32)
    weight[11] = 1.0
    head = ItemHead(4, np.zeros(width, np.float32), np.ones(width, np.float32), weight)
    model = LocalModel("with-head", local_model._decoder, local_model._tokenizer, item_head=head)
    assert LocalBackend(model).reads_items
    distribution = LocalBackend(model).item_distribution(ITEMS, ["A", "B"])
    logits = features[:, 11].astype(np.float64)
    expected = logits - np.log(np.exp(logits).sum())
    assert distribution.logprobs == pytest.approx(expected.tolist(), abs=1e-5)
    assert distribution.prompt_tokens == len(local_model.encode(ITEMS))


def test_a_model_without_an_item_head_says_so(local_backend: LocalBackend) -> None:
    assert not local_backend.reads_items
    with pytest.raises(NotSupportedError, match="no item head"):
        local_backend.item_distribution(ITEMS, ["A", "B"])


INTENTS = (
    Message(
        "user",
        'Instruction: "put the cup in the bin"\n'
        "A) The cup goes left.\nB) The cup goes right.\nWhich?",
    ),
)


def test_intent_features_are_the_instructions_mean_state_and_each_line_end(
    local_model: LocalModel,
) -> None:
    ids = local_model.encode(INTENTS)
    text = local_model._chat_text(INTENTS)
    encoded = local_model._tokenizer(text, add_special_tokens=False, return_offsets_mapping=True)
    assert list(encoded["input_ids"]) == ids
    first = text.index("put the cup in the bin")
    last = first + len("put the cup in the bin")
    inside = [k for k, (a, b) in enumerate(encoded["offset_mapping"]) if first <= a and b <= last]
    tokens = [local_model.decode([i]) for i in ids]
    ends = [i for i in range(len(ids) - 1) if tokens[i] == "." and tokens[i + 1] == "\n"]
    assert len(ends) == 2 and len(inside) >= 5
    with torch.inference_mode():
        states = local_model._model(input_ids=torch.tensor([ids]), output_hidden_states=True)
    hidden = states.hidden_states[5][0]
    features = local_model.intent_features(INTENTS, "put the cup in the bin", ["A", "B"], 5)
    assert float((torch.from_numpy(features.lines) - hidden[ends]).abs().max()) < 1e-3
    mean = hidden[inside].mean(dim=0)
    assert float((torch.from_numpy(features.instruction) - mean).abs().max()) < 1e-3
    with pytest.raises(ValueError, match="does not quote the instruction"):
        local_model.intent_features(INTENTS, "put the mug away", ["A", "B"], 5)


def test_the_intent_head_reads_the_features(local_model: LocalModel) -> None:
    features = local_model.intent_features(INTENTS, "put the cup in the bin", ["A", "B"], 3)
    width = features.instruction.shape[0]
    projection = np.zeros((width, 1), np.float32)
    projection[7, 0] = 1.0
    head = IntentHead(
        3,
        *(np.zeros(width, np.float32), np.ones(width, np.float32)) * 2,
        projection,
        projection,
        np.zeros(width, np.float32),
        np.array([-1.0], np.float32),
    )
    model = LocalModel(
        "with-intents", local_model._decoder, local_model._tokenizer, intent_head=head
    )
    backend = LocalBackend(model)
    assert backend.reads_intents and not LocalBackend(local_model).reads_intents
    distribution = backend.intent_distribution(INTENTS, "put the cup in the bin", ["A", "B"])
    scores = features.lines[:, 7].astype(np.float64) * float(features.instruction[7])
    matched = np.exp(scores - scores.max()) / np.exp(scores - scores.max()).sum()
    gate = 1 / (1 + math.exp(1.0))
    expected = (1 - gate) * matched + gate / 2
    assert distribution.probabilities() == pytest.approx(expected.tolist(), abs=1e-5)
    with pytest.raises(NotSupportedError, match="no intent head"):
        LocalBackend(local_model).intent_distribution(INTENTS, "put the cup in the bin", ["A"])


def test_reply_branches_are_scored_like_a_teacher_forced_forward_pass(
    local_model: LocalModel, local_backend: LocalBackend
) -> None:
    """Each branch's log-probability is its tokens' plus the end of turn's (every end token
    together) under transformers' own forward pass of prompt + reply; the first branch is the
    greedy reply, and the others leave it at one step by a token at least that likely."""
    ids = chat_ids(local_model, CHAT)
    branches = local_backend.reply_branches(
        CHAT, max_tokens=6, min_probability=0.05, max_branches=3
    )
    assert branches.texts[0] == local_backend.complete(CHAT, max_tokens=6).text
    assert 2 <= len(branches.texts) <= 4
    assert branches.prompt_tokens == len(ids)
    tokenizer = local_model._tokenizer
    greedy = tokenizer.encode(branches.texts[0], add_special_tokens=False)
    for text, logprob in zip(branches.texts, branches.logprobs, strict=True):
        reply = tokenizer.encode(text, add_special_tokens=False)
        with torch.inference_mode():
            logits = local_model._model(input_ids=torch.tensor([ids + reply])).logits[0].double()
        steps = torch.log_softmax(logits[len(ids) - 1 :], dim=-1)
        expected = sum(float(steps[i, t]) for i, t in enumerate(reply))
        ended = len(reply) < 6  # before the budget: the end of turn is part of the reply
        if ended:
            expected += float(torch.logsumexp(steps[len(reply), [0, 1, 2]], 0))
        assert logprob == pytest.approx(expected, abs=2e-3)
        if reply == greedy:
            continue
        # where the branch leaves the greedy path, its token (or its end) had p >= 0.05
        paths = zip([*reply, -1], [*greedy, -1], strict=False)
        split = next(i for i, (a, b) in enumerate(paths) if a != b)
        if split < len(reply):
            assert math.exp(float(steps[split, reply[split]])) >= 0.05
        else:
            assert ended and math.exp(float(torch.logsumexp(steps[split, [0, 1, 2]], 0))) >= 0.05
    with pytest.raises(ValueError, match="min_probability"):
        local_backend.reply_branches(CHAT, max_tokens=6, min_probability=1.5, max_branches=3)


REPEATING = (
    "Copy these two lines exactly, then stop.\n"
    "put the red cup in the left bin, the clean one\n"
    "put the red cup in the right bin, the dirty one\n"
)
"""A prompt the base model's continuations partly repeat, so that some drafts are right."""


def test_drafted_greedy_replies_are_the_one_token_at_a_time_replies(
    local_model: LocalModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Drafting only changes how many tokens a pass checks: the text, every token's
    log-probability and alternatives, and the reply branches stay those of one token per
    pass (up to float rounding), in fewer passes."""
    passes = {"count": 0}
    for name in ("_step", "_extend"):
        inner = getattr(local_model, name)

        def counted(*args: object, _inner: object = inner) -> object:
            passes["count"] += 1
            return _inner(*args)  # type: ignore[operator]

        monkeypatch.setattr(local_model, name, counted)

    def decoded(drafting: DraftSettings | None) -> tuple[Generation, ReplyBranches, int]:
        monkeypatch.setattr(local_model, "drafting", drafting)
        passes["count"] = 0
        generation = local_model.generate(REPEATING, max_tokens=40, top_logprobs=3)
        branches = local_model.reply_branches(
            REPEATING, max_tokens=24, min_probability=0.05, max_branches=3
        )
        return generation, branches, passes["count"]

    plain, plain_branches, plain_passes = decoded(None)
    drafted, drafted_branches, drafted_passes = decoded(DraftSettings())
    assert drafted.text == plain.text and drafted.finish_reason == plain.finish_reason
    for ours, theirs in zip(drafted.tokens, plain.tokens, strict=True):
        assert ours.text == theirs.text
        assert ours.logprob == pytest.approx(theirs.logprob, abs=1e-3)
        assert [t for t, _ in ours.top] == [t for t, _ in theirs.top]
    assert drafted_branches.texts == plain_branches.texts
    assert drafted_branches.logprobs == pytest.approx(plain_branches.logprobs, abs=1e-3)
    assert drafted_passes < plain_passes  # drafts were checked and some were kept
