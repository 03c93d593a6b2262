"""``ups reproduce sim``: a bad root is reported on one line before any step runs (the steps
themselves: tests/bench/test_reproduce.py)."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from ups.cli.main import app


def test_reproduce_rejects_a_file_as_its_root(tmp_path: Path) -> None:
    root = tmp_path / "a-file"
    root.write_text("not a folder")
    result = CliRunner().invoke(app, ["reproduce", "sim", "--quick", "--root", str(root)])
    assert result.exit_code == 2, result.output
    assert result.output.strip() == f"error: --root {root}: must be a folder (or not exist yet)"
