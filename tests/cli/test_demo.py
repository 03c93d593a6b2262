"""``ups demo``: bad values are reported on one line before anything is loaded."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest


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
def test_demo_rejects_bad_values(
    args: list[str], message: str, tmp_path: Path, one_line_error: Callable[[list[str], str], None]
) -> None:
    one_line_error(["demo", *args, "--run-dir", str(tmp_path / "run")], message)
    assert not (tmp_path / "run").exists()
