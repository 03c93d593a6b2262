"""Test-wide settings.

Hypothesis deadlines are off: these machines share two cores with other jobs, so wall-clock
time per example says nothing about the code (speed is measured in benchmarks/ instead).
"""

from __future__ import annotations

from collections.abc import Callable

import pytest
from hypothesis import settings

settings.register_profile("ups", deadline=None, print_blob=True)
settings.load_profile("ups")


@pytest.fixture
def one_line_error() -> Callable[[list[str], str], None]:
    """Runs ``ups ARGS`` and checks it fails as every command must on a bad value: exit code 2
    and one line, starting with ``message``, that names the option, the value and what is
    allowed (no traceback, no usage box)."""
    from typer.testing import CliRunner

    from ups.cli.main import app

    def check(args: list[str], message: str) -> None:
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 2, result.output
        text = result.output.strip()
        assert text.startswith(message), text
        assert len(text.splitlines()) == 1 and "Traceback" not in text, text

    return check
