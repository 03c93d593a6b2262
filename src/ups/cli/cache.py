"""``ups cache stats|export|import``: inspect and share recorded language-model replies."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ups.options import fail
from ups.verify.cache import ResponseCache
from ups.verify.paths import default_response_cache_path

app = typer.Typer(no_args_is_help=True, help="Inspect and share the response cache.")

PathOption = Annotated[
    Path | None, typer.Option("--path", help="Cache database (default: the user cache).")
]


def _open(path: Path | None, *, read_only: bool) -> ResponseCache:
    """The cache at ``path``, or the one-line error of ``--path``."""
    target = path or default_response_cache_path()
    if read_only and not target.is_file():
        fail("--path", target, "no response cache there (record replies first, or import them)")
    try:
        return ResponseCache(target, read_only=read_only)
    except ValueError as error:
        fail("--path", target, f"not a usable response cache: {error}")


def _when(timestamp: float | None) -> str:
    if timestamp is None:
        return "-"
    return datetime.fromtimestamp(timestamp, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


@app.command()
def stats(path: PathOption = None) -> None:
    """Entries and tokens per backend, model and operation."""
    with _open(path, read_only=True) as cache:
        summary = cache.stats()
    table = Table()
    for column in ("backend", "model", "op", "entries", "prompt tokens", "completion tokens"):
        table.add_column(
            column, justify="right" if "tok" in column or column == "entries" else "left"
        )
    for group in summary.groups:
        table.add_row(
            group.backend,
            group.model,
            group.op,
            str(group.entries),
            str(group.prompt_tokens),
            str(group.completion_tokens),
        )
    console = Console()
    console.print(
        f"{summary.path}: {summary.entries} entries, {summary.size_bytes} bytes", soft_wrap=True
    )
    console.print(table)
    console.print(f"recorded from {_when(summary.oldest)} to {_when(summary.newest)}")


@app.command("export")
def export(
    out: Annotated[Path, typer.Argument(help="JSONL file to write.")], path: PathOption = None
) -> None:
    """Write every recorded reply as one JSON line."""
    if not out.parent.is_dir():
        fail("OUT", out, "its folder does not exist")
    with _open(path, read_only=True) as cache, out.open("w", encoding="utf-8") as handle:
        count = cache.export_jsonl(handle)
    typer.echo(f"exported {count} entries to {out}")


@app.command("import")
def import_(
    source: Annotated[Path, typer.Argument(help="JSONL file from `ups cache export`.")],
    path: PathOption = None,
) -> None:
    """Add recorded replies; entries already present keep their stored reply."""
    if not source.is_file():
        fail("SOURCE", source, "must be an existing JSONL file from `ups cache export`")
    with _open(path, read_only=False) as cache, source.open(encoding="utf-8") as handle:
        try:
            report = cache.import_jsonl(handle)
        except ValueError as error:
            fail("SOURCE", source, str(error))
    typer.echo(
        f"imported {report.inserted} entries; {report.already_present} were already present, "
        f"{report.conflicting} differed from the stored reply (kept the stored one)"
    )
