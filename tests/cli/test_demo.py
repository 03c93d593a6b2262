"""``ups demo``: bad values are reported on one line before anything is loaded."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from ups.cli.main import app

runner = CliRunner()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--epsilon", "1.5"], "error: --epsilon 1.5: must be strictly between 0 and 1"),
        (["--llm", "nonsense:thing"], "error: --llm nonsense:thing: expected one of"),
        (["--score", "magic"], "error: --score magic: must be one of vanilla"),
        (["--task", "pnp_cup"], "error: --task pnp_cup: must be one of nut_square"),
        (["--episodes-dir", "/missing"], "error: --episodes-dir /missing: must be an existing"),
    ],
)
def test_demo_rejects_bad_values(args: list[str], message: str, tmp_path: Path) -> None:
    result = runner.invoke(app, ["demo", *args, "--run-dir", str(tmp_path / "run")])
    assert result.exit_code == 2, result.output
    assert result.output.strip().startswith(message) and len(result.output.splitlines()) == 1
    assert not (tmp_path / "run").exists()
