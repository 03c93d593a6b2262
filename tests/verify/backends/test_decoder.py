"""The local decoder against transformers on the real SmolLM2: next-token log-probabilities in
float32 and bfloat16, greedy generation token for token, LoRA adapters merged at load time, and
the errors for adapter files and checkpoints it cannot use.

The float32 reference is the transformers model the shared ``local_model`` fixture keeps (the
decoder reads its weight tensors in place, so both compute with identical weights).
"""

from __future__ import annotations

import copy
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import torch
from safetensors.torch import save_file
from transformers import AutoModelForCausalLM

from ups.verify.backends import decoder as decoder_module
from ups.verify.backends.base import Message, Prompt
from ups.verify.backends.decoder import LlamaDecoder, LlamaShape
from ups.verify.backends.local import LocalBackend, LocalModel, variant_name
from ups.verify.backends.weights import (
    KNOWN_MODELS,
    AdapterError,
    converted_dir,
    merge_lora,
)

PROMPTS: tuple[Prompt, ...] = (
    "1, 2, 3, 4, 5,",
    "The capital of France is",
    "Question: which letter comes first, A or B?\nAnswer:",
    (
        Message(
            "user",
            "Name a colour. Then say in one sentence why a robot should put the cup on the "
            "left shelf rather than the right one, if the user asked for the left.",
        ),
    ),
)

BFLOAT16_TOLERANCE = 0.15
"""Largest allowed |log p| error of the bfloat16 decoder, over the reference's 20 most likely
next tokens. Measured on PROMPTS: 0.049-0.084 after a prefill, 0.046-0.091 after a one-token
step. Rounding the weights alone to bfloat16 (a float32 decoder on rounded weights) already
gives 0.037-0.067, so most of the error is the weight type's, not the decoder's; 0.15 leaves
about 1.6x headroom. For comparison, a bfloat16 residual stream gave up to 0.14 and a bfloat16
output head up to 0.125 with reordered top fives, which is why both stay in float32."""


RANK_TIE = 0.2
"""Reference log-probabilities closer than this count as a tie for the ranking check: twice
the largest bfloat16 error measured on PROMPTS (0.091), since two tokens may err in opposite
directions. (Prompt 1's 5th and 6th tokens are 0.047 apart in float32 and swap in bfloat16
with transformers 5.27.1.)"""


def reference_logprobs(network: Any, ids: list[int]) -> torch.Tensor:
    """Next-token log-probabilities from a plain transformers forward pass."""
    with torch.inference_mode():
        logits = network(input_ids=torch.tensor([ids])).logits[0, -1].double()
    return torch.log_softmax(logits, dim=-1)


def stepped_logprobs(decoder: LlamaDecoder, ids: list[int]) -> torch.Tensor:
    """The same distribution reached the way generation does: prefill, then one step."""
    decoder.prefill(ids[:-1], reserve=len(ids))
    return torch.log_softmax(decoder.step(ids[-1]).double(), dim=-1)


@pytest.fixture(scope="module")
def bfloat16_model() -> LocalModel:
    return LocalBackend.open("smollm2", dtype="bfloat16").local_model


@pytest.fixture(scope="module")
def base_directory() -> Path:
    return converted_dir(KNOWN_MODELS["smollm2"])


@pytest.mark.parametrize("prompt", PROMPTS, ids=range(len(PROMPTS)))
def test_float32_logprobs_equal_transformers(local_model: LocalModel, prompt: Prompt) -> None:
    ids = local_model.encode(prompt)
    expected = reference_logprobs(local_model._model, ids)
    logprobs, length = local_model.next_token_logprobs(prompt)
    assert length == len(ids)
    assert float((logprobs.double() - expected).abs().max()) < 1e-3
    stepped = stepped_logprobs(local_model._decoder, ids)
    assert float((stepped - expected).abs().max()) < 1e-3


@pytest.mark.parametrize("prompt", PROMPTS, ids=range(len(PROMPTS)))
def test_bfloat16_ranks_like_float32_transformers(
    local_model: LocalModel, bfloat16_model: LocalModel, prompt: Prompt
) -> None:
    ids = local_model.encode(prompt)
    expected = reference_logprobs(local_model._model, ids)
    top20 = expected.topk(20).indices
    prefilled = bfloat16_model.next_token_logprobs(prompt)[0].double()
    stepped = stepped_logprobs(bfloat16_model._decoder, ids)
    reference = expected[top20]
    clearly_ahead = (reference[:, None] - reference[None, :]) > RANK_TIE
    for logprobs in (prefilled, stepped):
        # the order of every two likely tokens the reference separates by more than a tie
        ahead = logprobs[top20][:, None] > logprobs[top20][None, :]
        assert bool(ahead[clearly_ahead].all())
        assert logprobs.topk(1).indices.tolist() == expected.topk(1).indices.tolist()
        assert float((logprobs[top20] - expected[top20]).abs().max()) < BFLOAT16_TOLERANCE


@pytest.mark.parametrize(
    "prompt",
    ["Once upon a time, a small robot", (Message("user", "Describe a kitchen in detail."),)],
    ids=["text", "chat"],
)
def test_greedy_decoding_equals_transformers_generate_for_40_tokens(
    local_model: LocalModel, prompt: Prompt
) -> None:
    ids = local_model.encode(prompt)
    with torch.inference_mode():
        reference = local_model._model.generate(
            torch.tensor([ids]), max_new_tokens=40, do_sample=False, eos_token_id=[0, 1, 2]
        )[0, len(ids) :].tolist()
    assert len(reference) == 40  # no end-of-turn token: the comparison covers all 40
    decoder = local_model._decoder
    logits = decoder.prefill(ids, reserve=len(ids) + 40)
    ours = []
    for _ in range(40):
        ours.append(int(torch.argmax(logits)))
        logits = decoder.step(ours[-1])
    assert ours == reference
    generation = local_model.generate(prompt, max_tokens=40)
    assert generation.text == local_model.decode(reference)
    assert len(generation.tokens) == 40 and generation.finish_reason == "length"


# --- LoRA adapters ---------------------------------------------------------------------------

RANK, ALPHA = 16, 32.0
ADAPTED = {  # module -> (in, out) features
    "model.layers.26.self_attn.q_proj": (576, 576),
    "model.layers.27.self_attn.v_proj": (576, 192),
    "model.layers.27.mlp.down_proj": (1536, 576),
}


def random_factors(seed: int) -> dict[str, torch.Tensor]:
    """A and B for every module of ADAPTED, large enough to move the log-probabilities."""
    generator = torch.Generator().manual_seed(seed)
    factors = {}
    for module, (inputs, outputs) in ADAPTED.items():
        factors[f"{module}.lora_A"] = torch.randn(RANK, inputs, generator=generator) * 0.05
        factors[f"{module}.lora_B"] = torch.randn(outputs, RANK, generator=generator) * 0.05
    return factors


def write_adapter(
    path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None
) -> Path:
    default = {"rank": str(RANK), "alpha": str(ALPHA)}
    save_file(tensors, str(path), metadata=default if metadata is None else metadata)
    return path


def test_a_merged_adapter_equals_the_delta_applied_by_hand(
    local_model: LocalModel, base_directory: Path, tmp_path: Path
) -> None:
    factors = random_factors(seed=3)
    adapted = LocalModel.load("smollm2", adapter=write_adapter(tmp_path / "a.safetensors", factors))
    by_hand: Any = AutoModelForCausalLM.from_pretrained(base_directory, dtype=torch.float32)
    with torch.no_grad():
        for module in ADAPTED:
            delta = factors[f"{module}.lora_B"] @ factors[f"{module}.lora_A"]
            by_hand.get_submodule(module).weight += ALPHA / RANK * delta
    for prompt in PROMPTS[1:3]:
        ids = local_model.encode(prompt)
        expected = reference_logprobs(by_hand, ids)
        logprobs = adapted.next_token_logprobs(prompt)[0].double()
        assert float((logprobs - expected).abs().max()) < 1e-3
        base = reference_logprobs(local_model._model, ids)
        assert float((base - expected).abs().max()) > 0.1  # the adapter does change the model
    assert adapted.name.startswith("smollm2+a-") and adapted.name != local_model.name


@pytest.fixture(scope="module")
def untouched_model(base_directory: Path) -> Any:
    """A float32 transformers model for the error cases, which must all leave it as it was."""
    return AutoModelForCausalLM.from_pretrained(base_directory, dtype=torch.float32)


def merge_failure(model: Any, path: Path) -> str:
    """The AdapterError message of merging ``path``, checking that the adapter's valid modules
    were left untouched (in most cases the faulty entry sorts after them, so they were checked
    first: a merge that wrote as it went would fail here)."""
    before = {module: model.get_submodule(module).weight.clone() for module in ADAPTED}
    with pytest.raises(AdapterError) as failure:
        merge_lora(model, path)
    for module, weight in before.items():
        assert torch.equal(model.get_submodule(module).weight, weight), module
    return str(failure.value)


Edit = Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]
V27 = "model.layers.27.self_attn.v_proj"  # 576 -> 192; the last module of ADAPTED


def keep(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return tensors


def put(key: str, *size: int) -> Edit:
    return lambda tensors: {**tensors, key: torch.zeros(size)}


def pair(module: str, inputs: int, outputs: int) -> Edit:
    return lambda tensors: {
        **tensors,
        f"{module}.lora_A": torch.zeros(RANK, inputs),
        f"{module}.lora_B": torch.zeros(outputs, RANK),
    }


def drop(key: str) -> Edit:
    return lambda tensors: {k: v for k, v in tensors.items() if k != key}


@pytest.mark.parametrize(
    ("edit", "metadata", "message"),
    [
        (
            pair("model.layers.99.self_attn.q_proj", 576, 576),
            None,
            "the base model has no module 'model.layers.99.self_attn.q_proj'",
        ),
        (
            put(f"{V27}.lora_A", RANK, 100),
            None,
            rf"{V27} needs lora_A \[16, 576\] and lora_B \[192, 16\] \(rank 16\), got \[16, 100\]",
        ),
        (put(f"{V27}.lora_B", 192, 8), None, r"got \[16, 576\] and \[192, 8\]"),
        (
            pair("model.layers.29.input_layernorm", 576, 576),
            None,
            "'model.layers.29.input_layernorm' is a LlamaRMSNorm, not a linear layer",
        ),
        (
            pair("model.norm_head", 576, 576),
            None,
            "the base model has no module 'model.norm_head'",
        ),
        (
            pair("lm_head", 576, 49152),
            None,
            "'lm_head' shares its weight with model.embed_tokens.weight",
        ),
        (put(f"{V27}.weight", 192, 576), None, f"unexpected tensor '{V27}.weight'"),
        (drop(f"{V27}.lora_B"), None, f"{V27}.lora_B is missing"),
        (keep, {"rank": "16"}, "needs safetensors metadata rank .an integer. and alpha"),
        (keep, {"rank": "sixteen", "alpha": "32"}, "needs safetensors metadata rank"),
        (keep, {"rank": "0", "alpha": "32"}, "rank must be >= 1, got 0"),
    ],
    ids=[
        "unknown-module",
        "A-shape",
        "B-rank",
        "not-linear",
        "unknown-leaf",
        "tied-head",
        "stray-key",
        "unpaired",
        "no-alpha",
        "bad-rank",
        "zero-rank",
    ],
)
def test_bad_adapters_are_refused_before_anything_changes(
    untouched_model: Any,
    tmp_path: Path,
    edit: Edit,
    metadata: dict[str, str] | None,
    message: str,
) -> None:
    path = write_adapter(tmp_path / "bad.safetensors", edit(random_factors(seed=1)), metadata)
    text = merge_failure(untouched_model, path)
    assert re.search(message, text) and str(path) in text, text


def test_unreadable_adapters_and_options_are_explained(tmp_path: Path) -> None:
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a safetensors file" * 10)
    with pytest.raises(AdapterError, match=r"garbage\.safetensors is not a safetensors file"):
        LocalModel.load("smollm2", adapter=garbage)
    with pytest.raises(FileNotFoundError, match=r"absent\.safetensors does not exist"):
        LocalModel.load("smollm2", adapter=tmp_path / "absent.safetensors")
    with pytest.raises(ValueError, match="unknown dtype 'float16': use one of float32, bfloat16"):
        LocalModel.load("smollm2", dtype="float16")


def test_model_names_tell_variants_apart(tmp_path: Path) -> None:
    adapter = write_adapter(tmp_path / "intent.safetensors", random_factors(seed=2))
    assert variant_name("smollm2", "float32", None) == "smollm2"
    assert variant_name("smollm2", "bfloat16", None) == "smollm2@bfloat16"
    named = variant_name("smollm2", "bfloat16", adapter)
    assert named.startswith("smollm2+intent-") and named.endswith("@bfloat16")
    write_adapter(adapter, random_factors(seed=4))
    assert variant_name("smollm2", "bfloat16", adapter) != named  # new weights, new name


# --- checkpoints and sequences the decoder refuses -------------------------------------------


def test_unsupported_llama_variants_are_refused(local_model: LocalModel) -> None:
    config = copy.deepcopy(local_model._model.config)
    config.attention_bias = True
    config.rope_parameters = {"rope_type": "llama3", "rope_theta": 500000.0}
    with pytest.raises(ValueError, match=r"attention_bias=True; rotary embedding of type 'llama3'"):
        LlamaShape.from_config(config)
    config.model_type = "mistral"
    with pytest.raises(ValueError, match="model_type 'mistral'"):
        LlamaShape.from_config(config)


def test_steps_stay_within_the_reserved_positions(
    local_model: LocalModel, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(decoder_module, "_CAPACITY_STEP", 16)  # a short sequence fills it
    network = local_model._model
    decoder = LlamaDecoder.from_state_dict(network.config, network.state_dict(), torch.float32)
    with pytest.raises(RuntimeError, match="call prefill"):
        decoder.step(13)
    ids = local_model.encode(PROMPTS[0])
    short = decoder.prefill(ids, reserve=len(ids))
    longer = decoder.prefill(ids, reserve=40)  # a larger cache gives the same logits
    assert torch.equal(short, longer) and decoder.length == len(ids)
    while decoder.length < 48:  # 40 rounded up to a multiple of 16
        decoder.step(13)
    with pytest.raises(ValueError, match="fills the 48 positions reserved"):
        decoder.step(13)
    with pytest.raises(ValueError, match="exceed the model's context of 8192"):
        decoder.prefill(ids, reserve=9000)


def test_a_rewound_sequence_continues_as_it_was_computed_the_first_time(
    local_model: LocalModel,
) -> None:
    network = local_model._model
    decoder = LlamaDecoder.from_state_dict(network.config, network.state_dict(), torch.float32)
    ids = local_model.encode(PROMPTS[1])
    decoder.prefill(ids, reserve=len(ids) + 4)
    first = [decoder.step(token) for token in (11, 12, 13)]
    assert decoder.tokens == (*ids, 11, 12, 13)
    decoder.rewind(len(ids) + 1)  # back to the prompt and the first token
    assert decoder.tokens == (*ids, 11) and decoder.length == len(ids) + 1
    assert torch.equal(decoder.step(12), first[1])  # bit for bit: nothing depends on history
    other = decoder.step(14)  # a different continuation from there
    expected = reference_logprobs(network, [*ids, 11, 12, 14])
    assert float((torch.log_softmax(other.double(), -1) - expected).abs().max()) < 1e-3
    for wrong in (0, len(ids) + 4):
        with pytest.raises(ValueError, match="can rewind to"):
            decoder.rewind(wrong)


def test_no_step_follows_hidden_states(local_model: LocalModel) -> None:
    """Hidden states run only the first blocks: the later ones hold nothing to continue."""
    network = local_model._model
    decoder = LlamaDecoder.from_state_dict(network.config, network.state_dict(), torch.float32)
    ids = local_model.encode(PROMPTS[1])
    decoder.prefill(ids, reserve=len(ids) + 2)
    decoder.hidden_states(ids, 7)
    with pytest.raises(RuntimeError, match="call prefill"):
        decoder.step(13)


def test_extending_by_several_tokens_gives_each_positions_logits(
    local_model: LocalModel,
) -> None:
    """``extend`` appends tokens in one pass: row i is the distribution after the i-th of
    them, as transformers computes it for the whole sequence, and stepping on continues it."""
    network = local_model._model
    decoder = LlamaDecoder.from_state_dict(network.config, network.state_dict(), torch.float32)
    with pytest.raises(RuntimeError, match="call prefill"):
        decoder.extend([11, 12])
    ids = local_model.encode(PROMPTS[2])
    appended = [11, 12, 13, 14, 15]
    decoder.prefill(ids, reserve=len(ids) + 6)
    rows = decoder.extend(appended)
    assert rows.shape == (5, network.config.vocab_size)
    assert decoder.tokens == (*ids, *appended) and decoder.length == len(ids) + 5
    for i in range(len(appended)):
        expected = reference_logprobs(network, [*ids, *appended[: i + 1]])
        gap = (torch.log_softmax(rows[i].double(), -1) - expected).abs().max()
        assert float(gap) < 1e-3
    following = decoder.step(16)  # the cache holds the extended positions
    expected = reference_logprobs(network, [*ids, *appended, 16])
    assert float((torch.log_softmax(following.double(), -1) - expected).abs().max()) < 1e-3
    with pytest.raises(ValueError, match="overflow the"):
        decoder.extend([1] * 300)
