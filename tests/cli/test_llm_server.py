"""``ups serve-llm``: bad values are reported on one line before the model is loaded."""

from __future__ import annotations

from collections.abc import Callable

import pytest


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--port", "70000"], "error: --port 70000: must be between 0 and 65535"),
        (["--threads", "0"], "error: --threads 0: must be at least 1"),
        (["--api-key-env", "UPS_UNSET_KEY_FOR_TEST"], "error: --api-key-env UPS_UNSET_KEY"),
    ],
)
def test_serve_llm_rejects_bad_values(
    args: list[str], message: str, one_line_error: Callable[[list[str], str], None]
) -> None:
    one_line_error(["serve-llm", *args], message)
