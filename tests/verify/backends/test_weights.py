"""Locating local weights and converting them once, safely under concurrency."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ups.verify.backends import weights
from ups.verify.backends.weights import (
    KNOWN_MODELS,
    SOURCE_FILE,
    GGUFSource,
    converted_dir,
    fingerprint,
    resolve_source,
)


def test_the_packaged_smollm2_file_is_found() -> None:
    path = KNOWN_MODELS["smollm2"].locate()
    assert path.name == "SmolLM2-135M-Instruct.Q4_1.gguf"
    assert path.read_bytes()[:4] == b"GGUF"


def test_missing_weights_say_how_to_install_them() -> None:
    absent = GGUFSource("nothing", "x.gguf", package="no_such_package_here", install_hint="pip x")
    with pytest.raises(FileNotFoundError, match="install them with `pip x`"):
        absent.locate()
    with pytest.raises(ValueError, match="unknown local model 'gpt5'"):
        resolve_source("gpt5")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        resolve_source("/nowhere/model.gguf").locate()


def test_fingerprint_sees_content_and_size(tmp_path: Path) -> None:
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    a.write_bytes(b"x" * 3_000_000)
    b.write_bytes(b"x" * 3_000_000)
    c.write_bytes(b"x" * 1_500_000 + b"y" + b"x" * 1_499_999)  # differs in the middle only
    assert fingerprint(a) == fingerprint(b)
    b.write_bytes(b"x" * 2_999_999 + b"y")
    assert fingerprint(a) != fingerprint(b)
    assert fingerprint(a) == fingerprint(c)  # by design: only the ends are hashed


def test_the_converted_copy_is_reused(local_model: object) -> None:
    source = KNOWN_MODELS["smollm2"]
    directory = converted_dir(source)
    assert (directory / "model.safetensors").is_file()
    recorded = json.loads((directory / SOURCE_FILE).read_text())
    assert recorded["fingerprint"] == fingerprint(source.locate())
    mtime = (directory / "model.safetensors").stat().st_mtime_ns
    assert converted_dir(source) == directory
    assert (directory / "model.safetensors").stat().st_mtime_ns == mtime  # not converted again


def test_a_conversion_finished_elsewhere_wins(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    gguf = tmp_path / "tiny.gguf"
    gguf.write_bytes(b"GGUF fake weights")
    source = resolve_source(str(gguf))
    target = tmp_path / "cache" / "models" / f"tiny-{fingerprint(gguf)}"

    def fake_convert_racing_another_process(_: Path, out: Path) -> None:
        (out / "model.safetensors").write_text("ours")
        target.mkdir(parents=True)  # the other process renames its copy into place first
        (target / "model.safetensors").write_text("theirs")
        (target / SOURCE_FILE).write_text("{}")

    monkeypatch.setattr(weights, "_convert", fake_convert_racing_another_process)
    assert converted_dir(source, tmp_path / "cache") == target
    assert (target / "model.safetensors").read_text() == "theirs"
    leftovers = [p.name for p in (tmp_path / "cache" / "models").iterdir()]
    assert leftovers == [target.name]  # our staging copy was cleaned up
