"""LoRA training on the real local model, tiny: it learns, it resumes exactly, and its split
forward is the model's own forward."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors import safe_open

from ups import tasks
from ups.verify.adaptation.dataset import DataConfig, training_data
from ups.verify.adaptation.examples import Example
from ups.verify.adaptation.trainer import (
    AdapterConfig,
    SplitModel,
    encode_examples,
    load_base_model,
    train_adapter,
)
from ups.verify.backends.weights import converted_dir, resolve_source
from ups.verify.paths import ADAPTER_FILE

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


def _loss(base: Path, examples: list[Example], adapter: Path | None) -> float:
    """Mean reply cross-entropy, with the adapter's deltas applied to the weights by hand."""
    model, tokenizer = load_base_model(base)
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


def test_the_split_forward_is_the_models_forward(base: Path, examples: list[Example]) -> None:
    model, tokenizer = load_base_model(base)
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
