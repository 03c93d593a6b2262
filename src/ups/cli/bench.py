"""``ups bench ...``: the experiments behind the paper's tables and figures."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markdown import Markdown

from ups.bench.audit import AuditGrid, audit_table, load_scored_pool, run_audit_grid, write_audit
from ups.bench.narration import NarrationConfig, NarrationResult, run_narration_benchmark
from ups.bench.scorers import LLM_PREFIX, build_episode_scorer
from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.bench.tables import metrics_rich_table
from ups.bench.uq import UQEvaluation, uq_notes
from ups.cli.console import console
from ups.conformal.scores import RULES, check_rule
from ups.tasks.instructions import TASKS
from ups.verify.scores import SCORE_FUNCTIONS

app = typer.Typer(
    help="Benchmarks that reproduce the paper's tables and figures.", no_args_is_help=True
)


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=-]+", "_", text).strip("_")


def default_run_dir(config: NarrationConfig, verifier: str) -> Path:
    """A stable directory per configuration, so rerunning the same command resumes it."""
    name = f"{config.task}-{_slug(verifier)}-eps{config.epsilon:g}-{config.rule}-seed{config.seed}"
    return Path("runs") / "bench-narration" / name


def print_uq(evaluation: UQEvaluation, title: str) -> None:
    if evaluation.metrics:
        console.print(metrics_rich_table(evaluation.metrics, title))
        qhat = ", ".join(f"{name} {value:.3f}" for name, value in evaluation.qhat.items())
        console.print(f"q-hat: {qhat}")
    else:
        console.print(f"[bold red]{title}: no metrics[/bold red]")
    for note in uq_notes(evaluation):
        console.print(f"[yellow]{note}[/yellow]")


def print_narration_result(result: NarrationResult, verifier: str) -> None:
    config = result.config
    title = (
        f"{config.task} | verifier {verifier} | 1-eps = {1 - config.epsilon:.2f} | "
        f"rule {config.rule} | test episodes"
    )
    evaluation = result.evaluation
    print_uq(evaluation, title)
    for split, summary in evaluation.composition.items():
        cost = summary["per_query_cost"]
        console.print(
            f"{split}: {summary['n']} scored episodes {summary['categories']}, "
            f"{summary['unscorable']} unscorable; phases with no correct option "
            f"(straightforward): {summary['straightforward_phase_failures']}; per query "
            f"{cost['calls']:.1f} calls, {cost['prompt_tokens']:.0f}+"
            f"{cost['completion_tokens']:.0f} tokens"
        )
    console.print(f"results, figures and scored episodes in [bold]{result.run_dir}[/bold]\n")


@app.command("narration")
def narration(
    task: Annotated[str, typer.Option(help=f"one of {', '.join(TASKS)}, or 'all'")] = "nut_square",
    verifier: Annotated[
        str,
        typer.Option(
            help="'llm:<backend>' (e.g. llm:local:smollm2) for the language-model verifier, or "
            "'noise-model[:key=value,...]', the calibration test model"
        ),
    ] = "noise-model",
    score: Annotated[
        str, typer.Option(help=f"score function of an llm verifier: {' | '.join(SCORE_FUNCTIONS)}")
    ] = "bayesian_intent",
    cache: Annotated[
        Path | None, typer.Option(help="response cache (default: $UPS_CACHE_DIR/responses.sqlite3)")
    ] = None,
    cache_mode: Annotated[str, typer.Option(help="rw | ro (misses are errors) | off")] = "rw",
    epsilon: Annotated[
        float, typer.Option(help="error budget; coverage target is 1 - epsilon")
    ] = 0.15,
    rule: Annotated[str, typer.Option(help=f"coverage rule: {' | '.join(RULES)}")] = "ups",
    seed: Annotated[
        int, typer.Option(help="seed of the episodes (instruction split, samples)")
    ] = 0,
    k: Annotated[int, typer.Option(help="policy samples per phase")] = 10,
    aps_randomized: Annotated[bool, typer.Option(help="randomised APS last-label rule")] = False,
    run_dir: Annotated[
        Path | None, typer.Option(help="output directory (default: runs/bench-narration/<config>)")
    ] = None,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
) -> None:
    """Calibrate and evaluate Simple Set, APS and CP (and Forewarn) on narrated episodes."""
    tasks = TASKS if task == "all" else (task,)
    if task != "all" and task not in TASKS:
        raise typer.BadParameter(f"unknown task '{task}': use one of {', '.join(TASKS)} or 'all'")
    try:
        coverage_rule = check_rule(rule)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    try:
        scorer = build_episode_scorer(
            verifier, score=score, cache_path=cache, cache_mode=cache_mode
        )
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    for name in tasks:
        config = NarrationConfig(
            task=name,
            epsilon=epsilon,
            rule=coverage_rule,
            seed=seed,
            k=k,
            aps_randomized=aps_randomized,
        )
        directory = run_dir / name if run_dir and len(tasks) > 1 else run_dir
        label = scorer.name if verifier.startswith(LLM_PREFIX) else verifier
        result = run_narration_benchmark(
            config, scorer, directory or default_run_dir(config, label), progress=progress
        )
        print_narration_result(result, label)


def _numbers(text: str, kind: type[float] | type[int]) -> list[float] | list[int]:
    try:
        return [kind(item) for item in text.split(",") if item.strip()]
    except ValueError:
        raise typer.BadParameter(f"expected comma-separated numbers, got '{text}'") from None


@app.command("audit")
def audit(
    n: Annotated[str, typer.Option(help="calibration sizes, comma-separated")] = "20,80,300",
    epsilon: Annotated[str, typer.Option(help="error budgets, comma-separated")] = "0.05,0.15,0.3",
    rule: Annotated[str, typer.Option(help="coverage rules, comma-separated")] = "ups,knowno",
    splits: Annotated[int, typer.Option(help="random calibration/test splits per cell")] = 1000,
    n_test: Annotated[int, typer.Option(help="test episodes per split")] = 400,
    scored: Annotated[
        list[Path] | None,
        typer.Option(help="JSONL of scored episodes to audit (default: synthetic i.i.d. data)"),
    ] = None,
    seed: Annotated[int, typer.Option()] = 0,
    out: Annotated[Path, typer.Option(help="directory for audit.json and audit.png")] = Path(
        "runs/audit"
    ),
) -> None:
    """Audit CP's test coverage over random splits against the conformal theorem's bounds."""
    try:
        rules = [check_rule(r.strip()) for r in rule.split(",") if r.strip()]
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    grid = AuditGrid(
        n_calibration=[int(v) for v in _numbers(n, int)],
        epsilons=[float(v) for v in _numbers(epsilon, float)],
        rules=rules,
        n_splits=splits,
        n_test=n_test,
        seed=seed,
    )
    pool = load_scored_pool(scored) if scored else None
    audits = run_audit_grid(grid, pool)
    source = "scored episodes" if scored else "synthetic exchangeable episodes"
    console.print(audit_table(audits, f"coverage audit on {source}, {splits} splits per cell"))
    json_path, png_path = write_audit(audits, out)
    console.print(f"wrote {json_path} and {png_path}")


@app.command("sim")
def sim(
    world_model: Annotated[
        str, typer.Option(help="latent | simulator (no model error)")
    ] = "latent",
    llm: Annotated[str, typer.Option(help="verifier backend spec")] = "local:smollm2",
    scores: Annotated[
        str, typer.Option(help="score functions compared for UQ, comma-separated")
    ] = "vanilla,cot,bayesian_intent,logits",
    steering_score: Annotated[str, typer.Option(help="score function of UPS in closed loop")] = (
        "bayesian_intent"
    ),
    methods: Annotated[str, typer.Option(help="closed-loop methods")] = "base,forewarn,ups",
    epsilon: Annotated[float, typer.Option(help="error budget (1 - coverage target)")] = 0.15,
    rule: Annotated[str, typer.Option(help=f"coverage rule: {' | '.join(RULES)}")] = "ups",
    seed: Annotated[int, typer.Option(help="seed of the scenarios")] = 0,
    k: Annotated[int, typer.Option(help="policy samples per phase")] = 10,
    n_calibration: Annotated[int, typer.Option(help="calibration pairs per category")] = 40,
    n_test: Annotated[int, typer.Option(help="test pairs per category")] = 20,
    oracle: Annotated[
        bool, typer.Option(help="replay every sample in the simulator (real outcomes)")
    ] = True,
    quick: Annotated[bool, typer.Option(help="a reduced run of every step (minutes)")] = False,
    cache: Annotated[Path | None, typer.Option(help="response cache")] = None,
    run_dir: Annotated[Path | None, typer.Option(help="output directory")] = None,
    progress: Annotated[bool, typer.Option(help="show progress bars")] = True,
) -> None:
    """Calibrate on the simulator and evaluate UQ and closed-loop steering (paper, Section V)."""
    settings: dict[str, Any] = {
        "world_model": world_model,
        "llm": llm,
        "uq_scores": tuple(s for s in scores.split(",") if s),
        "steering_score": steering_score,
        "methods": tuple(m for m in methods.split(",") if m),
        "epsilon": epsilon,
        "rule": rule,
        "seed": seed,
        "k": k,
        "n_calibration": n_calibration,
        "n_test": n_test,
        "oracle": oracle,
    }
    try:
        unknown = [s for s in (*settings["uq_scores"], steering_score) if s not in SCORE_FUNCTIONS]
        if unknown:
            raise ValueError(f"unknown score functions {unknown}: use {', '.join(SCORE_FUNCTIONS)}")
        if quick:
            defaults = SimBenchConfig()
            changed = {k: v for k, v in settings.items() if getattr(defaults, k) != v}
            config = SimBenchConfig.quick(**changed)
        else:
            config = SimBenchConfig(**settings)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from error
    directory = run_dir or Path("runs") / "bench-sim" / (
        f"{config.world_model}-{_slug(config.llm)}-seed{config.seed}" + ("-quick" if quick else "")
    )
    benchmark = SimBenchmark(config, directory, progress=progress, cache_path=cache)
    benchmark.run_all()
    console.print(Markdown((directory / "results.md").read_text()))
    console.print(f"results, figures, traces and intervention data in [bold]{directory}[/bold]")
