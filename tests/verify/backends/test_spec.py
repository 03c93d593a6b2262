"""Backend specs: the three kinds, and helpful errors for everything else."""

from __future__ import annotations

import pytest

from ups.verify.backends.spec import LOCAL_DTYPES, BackendSpec, parse_spec


@pytest.mark.parametrize(
    ("spec", "parsed"),
    [
        ("local:smollm2", BackendSpec("local", "smollm2")),
        ("local:/models/x.gguf", BackendSpec("local", "/models/x.gguf")),
        ("local:ups-verifier@bfloat16", BackendSpec("local", "ups-verifier", dtype="bfloat16")),
        ("local:smollm2@float32", BackendSpec("local", "smollm2")),
        ("local:/models/x@v2.gguf", BackendSpec("local", "/models/x@v2.gguf")),
        ("local:/models@2/x.gguf", BackendSpec("local", "/models@2/x.gguf")),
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
    for spec in (
        "local:smollm2",
        "local:smollm2@bfloat16",
        "gemini:gemini-2.0-flash",
        "openai:http://h:1/v1#m",
    ):
        assert str(parse_spec(spec)) == spec


@pytest.mark.parametrize(
    "spec",
    [
        "smollm2",
        "llama:x",
        "local:",
        "local:smollm2@float16",
        "local:@bfloat16",
        "openai:http://h/v1",
        "openai:#m",
    ],
)
def test_bad_specs(spec: str) -> None:
    with pytest.raises(ValueError, match="bad backend spec"):
        parse_spec(spec)


def test_the_local_dtypes_are_the_decoders() -> None:
    from ups.verify.backends.decoder import DTYPES

    assert tuple(DTYPES) == LOCAL_DTYPES
