"""The console every command prints to.

Piped output (CI logs, ``| tee``) has no terminal width; rich would then wrap tables at 80
columns, which cuts the metric tables into unreadable fragments, so a wide fixed width is used.
"""

from __future__ import annotations

import sys

from rich.console import Console

console = Console() if sys.stdout.isatty() else Console(width=140)
