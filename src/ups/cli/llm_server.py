"""``ups serve-llm``: the local model as an OpenAI-compatible HTTP API."""

from __future__ import annotations

import os
from typing import Annotated

import typer

from ups.options import fail
from ups.verify.backends.local import set_torch_threads, shared_local_model
from ups.verify.server import OpenAICompatibleServer

app = typer.Typer(subcommand_metavar="")


@app.callback(invoke_without_command=True)
def serve_llm(
    model: Annotated[str, typer.Option(help="Local model name or .gguf path.")] = "smollm2",
    host: Annotated[
        str, typer.Option(help="Interface to bind (loopback by default).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port; 0 picks a free one.")] = 8000,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 1,
    api_key_env: Annotated[
        str | None, typer.Option(help="Require the key in this environment variable.")
    ] = None,
) -> None:
    """Serve /v1/models, /v1/chat/completions and /v1/completions until interrupted."""
    if not 0 <= port <= 65535:
        fail("--port", port, "must be between 0 and 65535")
    if threads < 1:
        fail("--threads", threads, "must be at least 1")
    api_key = None
    if api_key_env is not None:
        api_key = os.environ.get(api_key_env)
        if not api_key:
            fail("--api-key-env", api_key_env, "that environment variable is not set")
    set_torch_threads(threads)
    server = OpenAICompatibleServer(
        shared_local_model(model), host=host, port=port, api_key=api_key
    )
    typer.echo(f"serving {server.model_id} at {server.url}", err=False)
    typer.echo(f"use it with --llm 'openai:{server.url}#{server.model_id}'")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
