"""``ups verify``: score one set of options against an instruction, from the command line."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from ups.conformal import prediction_set
from ups.options import fail, setting_errors
from ups.types import Decision, PredictionSet, Query
from ups.verify.cache import check_cache
from ups.verify.config import VerifierConfig
from ups.verify.errors import VerifyError
from ups.verify.paths import default_verifier
from ups.verify.scores import SCORE_FUNCTIONS, build_score_function

app = typer.Typer(no_args_is_help=True, subcommand_metavar="")


@app.callback(invoke_without_command=True)
def verify(
    instruction: Annotated[
        str, typer.Option("--instruction", "-i", help="The user's instruction.")
    ],
    option: Annotated[
        list[str],
        typer.Option(
            "--option", "-o", help="A narrated outcome (repeat; 'none of the above' is added)."
        ),
    ],
    score: Annotated[
        str, typer.Option(help=f"Score function: {', '.join(SCORE_FUNCTIONS)}.")
    ] = "bayesian_intent",
    llm: Annotated[
        str,
        typer.Option(
            help="Backend spec, e.g. local:ups-verifier (default when its adapter ships), "
            "local:smollm2, openai:URL#MODEL, gemini:MODEL."
        ),
    ] = default_verifier(),
    qhat: Annotated[
        float | None, typer.Option(help="Calibrated threshold: the set is {y : 1 - p_y <= qhat}.")
    ] = None,
    cache: Annotated[
        Path | None, typer.Option(help="Response cache (default: user cache).")
    ] = None,
    cache_mode: Annotated[str, typer.Option(help="rw, ro or off.")] = "rw",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Print the option probabilities, the prediction set and the decision."""
    if not instruction.strip():
        fail("--instruction", repr(instruction), "must not be empty")
    if not option or any(not o.strip() for o in option):
        fail("--option", option, "give at least one non-empty narrated outcome")
    if len(set(option)) != len(option):
        fail("--option", option, "options must differ (identical narrations are one option)")
    if qhat is not None and not 0.0 <= qhat <= 1.0:
        fail("--qhat", qhat, "must be between 0 and 1")
    with setting_errors():
        VerifierConfig(llm, score)
        check_cache(cache, cache_mode)
    query = Query.from_narrations(instruction, option)
    try:
        scorer = build_score_function(score, llm, cache_path=cache, cache_mode=cache_mode)
        result = scorer.score(query)
    except VerifyError as error:
        typer.echo(f"error: {error}", err=True)
        raise typer.Exit(1) from error
    members = None if qhat is None else prediction_set(result.probs, qhat)
    decision = None
    if members is not None:
        decision = Decision.from_set(PredictionSet(members, query.n_options))
    if as_json:
        payload = {
            "query": query.to_dict(),
            "score": score,
            "llm": llm,
            "probs": list(result.probs),
            **{k: v for k, v in result.usage.to_dict().items() if k != "cache_hits"},
            "details": {**result.details, "cache_hits": result.usage.cache_hits},
            "qhat": qhat,
            "prediction_set": None if members is None else sorted(members),
            "decision": None if decision is None else decision.to_dict(),
        }
        typer.echo(json.dumps(payload))
        return
    console = Console()
    table = Table(title=f"{score} on {llm}: {query.instruction}")
    table.add_column("")
    table.add_column("option")
    table.add_column("probability", justify="right")
    if members is not None:
        table.add_column("in set", justify="center")
    for opt, p in zip(query.options, result.probs, strict=True):
        row = [opt.letter, opt.text, f"{p:.3f}"]
        if members is not None:
            row.append("yes" if opt.index in members else "")
        table.add_row(*row)
    console.print(table)
    console.print(
        f"{result.usage.calls} call(s), {result.usage.prompt_tokens} prompt + "
        f"{result.usage.completion_tokens} completion tokens"
    )
    if decision is None:
        console.print("pass --qhat to get the prediction set and the decision")
        return
    letters = ", ".join(query.options[m].letter for m in sorted(members or ())) or "empty"
    console.print(f"prediction set (qhat={qhat}): {{{letters}}}")
    target = "" if decision.option is None else f" option {query.options[decision.option].letter}"
    console.print(f"decision: {decision.kind.value}{target}")
