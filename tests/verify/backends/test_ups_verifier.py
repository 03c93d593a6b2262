"""``local:ups-verifier``: the shipped adapter loads offline, answers every prompt of the
verifier in the format its parser reads, and its letter log-probabilities are the model's."""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
import sys
import textwrap
from dataclasses import asdict
from typing import Any

import pytest
import torch
from safetensors import safe_open

from ups import tasks
from ups.bench.train_verifier import VerifierTrainingConfig
from ups.types import Query
from ups.verify.backends.local import LocalBackend
from ups.verify.backends.weights import converted_dir, resolve_source
from ups.verify.clarify import generate_question, rewrite_instruction
from ups.verify.conversation import Usage
from ups.verify.intent_head import INTENT_HEAD_FILE
from ups.verify.item_head import ITEM_HEAD_FILE, ItemHead
from ups.verify.paths import ADAPTER_FILE, shipped_adapter_dir
from ups.verify.prompts import PromptRole, letters, option_values, render
from ups.verify.scores import score_function

PLACE = tasks.get("pnp_cup").outcomes.phase("place")
QUERY = Query.from_narrations(
    "Could you put the cup away?",
    [PLACE.outcome(k).text for k in ("right", "left", "drop")],
    outcomes=["right", "left", "drop"],
    phase="place",
)


@pytest.fixture(scope="module")
def backend() -> LocalBackend:
    return LocalBackend.open("ups-verifier")


@functools.cache
def adapted_reference() -> Any:
    """The base model in transformers with the shipped adapter merged by hand."""
    from transformers import AutoModelForCausalLM

    model = AutoModelForCausalLM.from_pretrained(
        converted_dir(resolve_source("smollm2")), dtype=torch.float32
    )
    with safe_open(str(shipped_adapter_dir() / ADAPTER_FILE), "pt") as handle:
        metadata = handle.metadata()
        scale = float(metadata["alpha"]) / float(metadata["rank"])
        for key in handle.keys():  # noqa: SIM118 (a safetensors handle, not a dict)
            if key.endswith(".lora_A"):
                name = key.removesuffix(".lora_A")
                delta = handle.get_tensor(f"{name}.lora_B") @ handle.get_tensor(key)
                model.get_submodule(name).weight.data += scale * delta
    return model


def test_the_shipped_adapter_is_the_one_its_manifest_describes() -> None:
    """The manifest names the file's sha256 and size, and the configuration it was trained with
    is the default one, so ``ups train-verifier`` without options is the command that made it."""
    directory = shipped_adapter_dir()
    manifest = json.loads((directory / "manifest.json").read_text())
    adapter = (directory / ADAPTER_FILE).read_bytes()
    assert manifest["adapter_sha256"] == hashlib.sha256(adapter).hexdigest()
    assert manifest["adapter_bytes"] == len(adapter) <= 20 * 2**20
    assert manifest["config"] == json.loads(json.dumps(asdict(VerifierTrainingConfig())))
    assert manifest["steps"] > 0 and manifest["data"]["max_jaccard_to_evaluation"] <= 0.8


def test_the_shipped_item_head_is_the_one_its_manifest_describes(backend: LocalBackend) -> None:
    directory = shipped_adapter_dir()
    manifest = json.loads((directory / "manifest.json").read_text())
    head = (directory / ITEM_HEAD_FILE).read_bytes()
    assert manifest["item_head_sha256"] == hashlib.sha256(head).hexdigest()
    assert manifest["item_head_examples"] == VerifierTrainingConfig().item_head.head_examples
    assert f"+item_head-{manifest['item_head_sha256'][:12]}" in backend.model


def test_the_shipped_intent_head_is_the_one_its_manifest_describes(backend: LocalBackend) -> None:
    directory = shipped_adapter_dir()
    manifest = json.loads((directory / "manifest.json").read_text())
    head = (directory / INTENT_HEAD_FILE).read_bytes()
    assert manifest["intent_head_sha256"] == hashlib.sha256(head).hexdigest()
    config = VerifierTrainingConfig().intent_head
    assert manifest["intent_head_examples"] == config.intent_examples
    assert 0 < manifest["intent_head_best_step"] <= config.intent_steps
    assert backend.model.endswith(f"+intent_head-{manifest['intent_head_sha256'][:12]}")
    assert backend.reads_intents


def test_the_item_head_reads_the_adapted_models_states(backend: LocalBackend) -> None:
    """The backend's item reading against the head applied by hand to transformers' hidden
    states of the same weights at the options' line ends (found from the decoded tokens)."""
    prompt = render(PromptRole.VANILLA_SCORE, **option_values(QUERY)).messages
    labels = letters(QUERY.n_options)
    ours = backend.item_distribution(prompt, labels)
    head = ItemHead.load(shipped_adapter_dir() / ITEM_HEAD_FILE)
    model = adapted_reference()
    ids = backend.local_model.encode(prompt)
    tokens = [backend.local_model.decode([i]) for i in ids]
    text = "".join(tokens)
    ends = []
    for label in labels:
        line = f"\n{label}) "
        start = text.index(line) + len(line)
        end = text.index("\n", start)  # the item's line ends before this newline
        covered = 0
        for index, token in enumerate(tokens):
            covered += len(token)
            if covered >= end:
                ends.append(index)
                break
    with torch.no_grad():
        states = model(input_ids=torch.tensor([ids]), output_hidden_states=True).hidden_states
    expected = head.log_probabilities(states[head.blocks][0, ends].numpy())
    assert ours.logprobs == pytest.approx(expected.tolist(), abs=1e-3)


@pytest.mark.parametrize("score", ["vanilla", "cot", "bayesian_intent", "logits", "forewarn"])
def test_every_score_function_gets_a_usable_reply(backend: LocalBackend, score: str) -> None:
    result = score_function(score, backend).score(QUERY)
    assert len(result.probs) == QUERY.n_options and sum(result.probs) == pytest.approx(1.0)


def test_questions_and_rewrites_come_back_as_text(backend: LocalBackend) -> None:
    from ups.types import PredictionSet

    usage = Usage()
    both = PredictionSet(frozenset({0, 1}), QUERY.n_options)
    question = generate_question(backend, QUERY, both, usage=usage)
    assert question.strip()
    rewritten = rewrite_instruction(
        backend, QUERY.instruction, question, "The left one, please.", usage=usage
    )
    assert rewritten.strip() and usage.calls >= 2


def test_letter_logprobs_are_the_models_own(backend: LocalBackend) -> None:
    """The backend's choice distribution against a forward pass of the same weights in
    transformers, the adapter merged by hand."""
    prompt = render(PromptRole.FOREWARN_SELECT, **option_values(QUERY)).messages
    labels = letters(QUERY.n_options)
    ours = backend.choice_distribution(prompt, labels)
    model = adapted_reference()
    ids = backend.local_model.encode(prompt)
    with torch.no_grad():
        logits = model(input_ids=torch.tensor([ids])).logits[0, -1]
    reference = torch.log_softmax(logits.double(), -1)
    for label, logprob in zip(labels, ours.logprobs, strict=True):
        token_ids = backend.local_model.candidate_token_ids(label)
        expected = float(torch.logsumexp(reference[list(token_ids)], 0))
        # both in float32: the decoder's float32 tolerance
        assert logprob == pytest.approx(expected, abs=1e-3)


def test_it_loads_with_the_network_cut() -> None:
    """No hub, no socket: everything comes from the installed packages and the user cache."""
    code = textwrap.dedent(
        """
        import socket
        def refuse(*args, **kwargs):
            raise OSError("network access attempted")
        socket.socket.connect = refuse
        socket.create_connection = refuse
        from ups.verify.backends.spec import open_backend
        backend = open_backend("local:ups-verifier")
        print(backend.complete("Say yes.", max_tokens=3).text is not None)
        """
    )
    env = {"HF_HUB_OFFLINE": "1", "TRANSFORMERS_OFFLINE": "1", "PATH": "/usr/bin:/bin"}
    import os

    env.update({k: v for k, v in os.environ.items() if k in ("UPS_CACHE_DIR", "HOME")})
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip().endswith("True")
