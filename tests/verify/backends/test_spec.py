"""Backend specs: the three kinds, and helpful errors for everything else."""

from __future__ import annotations

import pytest

from ups.verify.backends.spec import BackendSpec, parse_spec


@pytest.mark.parametrize(
    ("spec", "parsed"),
    [
        ("local:smollm2", BackendSpec("local", "smollm2")),
        ("local:/models/x.gguf", BackendSpec("local", "/models/x.gguf")),
        ("gemini:gemini-2.0-flash", BackendSpec("gemini", "gemini-2.0-flash")),
        (
            "openai:http://127.0.0.1:8000/v1/#smollm2",
            BackendSpec("openai", "smollm2", "http://127.0.0.1:8000/v1"),
        ),
        (
            "openai:https://api.together.xyz/v1#meta-llama/Llama-3-8b",
            BackendSpec("openai", "meta-llama/Llama-3-8b", "https://api.together.xyz/v1"),
        ),
    ],
)
def test_parse(spec: str, parsed: BackendSpec) -> None:
    assert parse_spec(spec) == parsed


def test_spec_string_round_trips() -> None:
    for spec in ("local:smollm2", "gemini:gemini-2.0-flash", "openai:http://h:1/v1#m"):
        assert str(parse_spec(spec)) == spec


@pytest.mark.parametrize(
    "spec", ["smollm2", "llama:x", "local:", "openai:http://h/v1", "openai:#m"]
)
def test_bad_specs(spec: str) -> None:
    with pytest.raises(ValueError, match="bad backend spec"):
        parse_spec(spec)
