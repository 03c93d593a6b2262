"""LoRA training on the real local model, tiny: it learns, it resumes exactly, and its split
forward is the model's own forward."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from ups import tasks
from ups.verify.adaptation.dataset import DataConfig, training_data
from ups.verify.adaptation.examples import Example
from ups.verify.adaptation.trainer import (
    AdapterConfig,
    EncodedExample,
    SplitModel,
    encode_examples,
    load_base_model,
    train_adapter,
)
from ups.verify.backends.base import Message
from ups.verify.backends.weights import converted_dir, resolve_source
from ups.verify.paths import ADAPTER_FILE
from ups.verify.prompts import PromptRole

TINY = AdapterConfig(top_layers=2, rank=4, epochs=3, accumulation=2, checkpoint_every=2)


@pytest.fixture(scope="module")
def base() -> Path:
    torch.set_num_threads(1)
    return converted_dir(resolve_source("smollm2"))


@pytest.fixture(scope="module")
def examples() -> list[Example]:
    data = training_data(
        tasks.verification_domains(),
        tasks.evaluation_instructions(),
        DataConfig(instructions=100, examples=8),
    )
    return data.examples


def _loss(
    base: Path, examples: list[Example], adapter: Path | None, dtype: str = "bfloat16"
) -> float:
    """Mean reply cross-entropy, with the adapter's deltas applied to the weights by hand."""
    model, tokenizer = load_base_model(base, dtype)
    if adapter is not None:
        with safe_open(str(adapter), "pt") as handle:
            scale = float(handle.metadata()["alpha"]) / float(handle.metadata()["rank"])
            for key in handle.keys():  # noqa: SIM118 (a safetensors handle, not a dict)
                if key.endswith(".lora_A"):
                    name = key.removesuffix(".lora_A")
                    a, b = handle.get_tensor(key), handle.get_tensor(f"{name}.lora_B")
                    weight = model.get_submodule(name).weight
                    weight.data = (weight.float() + scale * b @ a).to(weight.dtype)
    split = SplitModel(model, 0)
    encoded = encode_examples(tokenizer, examples)
    with torch.no_grad():
        losses = [-split.reply_logprobs(split.lower(e.ids), e).mean() for e in encoded]
    return float(torch.stack(losses).mean())


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_the_split_forward_is_the_models_forward(
    base: Path, examples: list[Example], dtype: str
) -> None:
    model, tokenizer = load_base_model(base, dtype)
    (example,) = encode_examples(tokenizer, examples[:1])
    split = SplitModel(model, 20)
    with torch.no_grad():
        ours = split.reply_logprobs(split.lower(example.ids), example)
        logits = model(input_ids=torch.tensor([example.ids])).logits[0].float()
    reference = torch.log_softmax(logits, -1)[example.prompt_length - 1 : -1]
    targets = torch.tensor(example.ids[example.prompt_length :])
    expected = reference.gather(1, targets[:, None])[:, 0]
    assert torch.allclose(ours, expected, atol=1e-4)


@pytest.mark.slow  # three tiny trainings of the real model: about 4 minutes on one core
def test_training_reduces_the_loss_and_resumes_exactly(
    base: Path, examples: list[Example], tmp_path: Path
) -> None:
    report = train_adapter(examples, TINY, base, tmp_path / "whole")
    assert report.steps == 12 and report.resumed_from == 0
    before = _loss(base, examples, None)
    after = _loss(base, examples, tmp_path / "whole" / ADAPTER_FILE)
    assert after < 0.7 * before, (before, after)

    # killed during step 6 (the last checkpoint is step 4), then rerun: the same adapter
    def interrupt(step: int, total: int, loss: float) -> None:
        if step == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_adapter(examples, TINY, base, tmp_path / "resumed", on_step=interrupt)
    saved = torch.load(tmp_path / "resumed" / "checkpoint.pt", weights_only=False)
    assert saved["step"] == 4
    resumed = train_adapter(examples, TINY, base, tmp_path / "resumed")
    assert resumed.resumed_from == 4 and resumed.steps == 12
    whole = (tmp_path / "whole" / ADAPTER_FILE).read_bytes()
    assert (tmp_path / "resumed" / ADAPTER_FILE).read_bytes() == whole


@pytest.mark.slow  # a tiny training of the real model in float32: about 40 seconds on one core
def test_a_float32_base_with_weighted_digits_learns_too(
    base: Path, examples: list[Example], tmp_path: Path
) -> None:
    config = replace(TINY, dtype="float32", value_weight=4.0, epochs=2)
    report = train_adapter(examples, config, base, tmp_path)
    assert report.steps == 8
    before = _loss(base, examples, None, "float32")
    after = _loss(base, examples, tmp_path / ADAPTER_FILE, "float32")
    assert after < 0.8 * before, (before, after)


def test_the_digit_tokens_are_those_of_the_reported_numbers(base: Path) -> None:
    _, tokenizer = load_base_model(base)
    answer = "A: .85\nB: .1\nC: 0"
    example = Example(PromptRole.VANILLA_SCORE, (Message("user", "?"),), answer, "t", "f")
    (encoded,) = encode_examples(tokenizer, [example])
    reply = encoded.ids[encoded.prompt_length :]
    assert len(encoded.digits) == len(reply) and not encoded.digits[-1]  # the end of turn
    flagged = "".join(
        tokenizer.decode([i]) for i, d in zip(reply, encoded.digits, strict=True) if d
    )
    assert flagged.replace(" ", "") == "8510"


def test_weighted_loss_by_hand() -> None:
    example = EncodedExample([7, 8, 9, 10], 1, [False, True, False])
    logprobs = torch.tensor([-1.0, -2.0, -3.0])
    assert float(example.loss(logprobs, 1.0)) == pytest.approx(2.0)
    assert float(example.loss(logprobs, 3.0)) == pytest.approx((1 + 3 * 2 + 3) / 5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"dtype": "float16"}, "dtype = 'float16': must be one of float32, bfloat16"),
        ({"value_weight": 0.0}, "value_weight = 0.0: must be positive"),
        ({"learning_rate": -1.0}, "learning_rate = -1.0: must be positive"),
    ],
)
def test_bad_adapter_configs(change: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        AdapterConfig(**change)  # type: ignore[arg-type]


def test_adapter_files_are_safetensors_with_stable_bytes(tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from ups.verify.adaptation.lora import safetensors_bytes

    tensors = {"b.lora_B": torch.arange(6.0).reshape(3, 2), "a.lora_A": torch.ones(2, 4)}
    first = safetensors_bytes(tensors, {"rank": "2", "alpha": "4"})
    again = safetensors_bytes(dict(reversed(tensors.items())), {"alpha": "4", "rank": "2"})
    assert first == again
    (tmp_path / "a.safetensors").write_bytes(first)
    loaded = load_file(str(tmp_path / "a.safetensors"))
    assert set(loaded) == set(tensors)
    for name, tensor in tensors.items():
        assert torch.equal(loaded[name], tensor)
    with safe_open(str(tmp_path / "a.safetensors"), "pt") as handle:
        assert handle.metadata() == {"rank": "2", "alpha": "4"}
