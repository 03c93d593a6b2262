"""``ups bench ...``: the experiments behind the paper's tables and figures."""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markdown import Markdown
from rich.markup import escape
from rich.table import Table

from ups import tasks
from ups.bench.audit import AuditGrid, audit_table, load_scored_pool, run_audit_grid, write_audit
from ups.bench.clarification import (
    ClarificationConfig,
    calibration_mismatch,
    run_clarification,
)
from ups.bench.compare import ComparisonError, find_runs, format_value, write_comparison
from ups.bench.figures import CATEGORIES
from ups.bench.learn import LearnBenchConfig, LearnBenchmark
from ups.bench.narration import NarrationConfig, NarrationResult, run_narration_benchmark
from ups.bench.scorers import LLM_PREFIX, build_episode_scorer
from ups.bench.sim import SimBenchConfig, SimBenchmark
from ups.bench.tables import metrics_rich_table
from ups.bench.uq import UQEvaluation, uq_notes
from ups.cli.console import console
from ups.config import with_overrides
from ups.options import config_options, fail, setting_errors
from ups.parallel import PARALLEL, Parallelism, from_options
from ups.records import read_records
from ups.steer.factory import open_verifier_backend
from ups.types import ScoredEpisode
from ups.verify.cache import check_cache
from ups.verify.config import VerifierConfig
from ups.verify.paths import default_verifier
from ups.verify.scores import (
    DEFAULT_INTENT_READING,
    DEFAULT_VALUE_READING,
    INTENT_READING_HELP,
    INTENT_READINGS,
    SCORE_FUNCTIONS,
    VALUE_READING_HELP,
    VALUE_READINGS,
    ScoreSettings,
)

app = typer.Typer(
    help="Benchmarks that reproduce the paper's tables and figures.", no_args_is_help=True
)

Cache = Annotated[
    Path | None, typer.Option(help="response cache (default: $UPS_CACHE_DIR/responses.sqlite3)")
]
Progress = Annotated[bool, typer.Option(help="show progress bars")]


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
@config_options(NarrationConfig, exclude=("task",))
def narration(
    task: Annotated[
        str, typer.Option(help=f"one of {', '.join(tasks.names())}, or 'all'")
    ] = tasks.names()[0],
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
    value_reading: Annotated[
        str, typer.Option(help=f"of an llm verifier: {VALUE_READING_HELP}")
    ] = DEFAULT_VALUE_READING,
    intent_reading: Annotated[
        str, typer.Option(help=f"of an llm verifier: {INTENT_READING_HELP}")
    ] = DEFAULT_INTENT_READING,
    cache: Cache = None,
    cache_mode: Annotated[str, typer.Option(help="rw | ro (misses are errors) | off")] = "rw",
    run_dir: Annotated[
        Path | None, typer.Option(help="output directory (default: runs/bench-narration/<config>)")
    ] = None,
    progress: Progress = True,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Calibrate and evaluate Simple Set, APS and CP (and Forewarn) on narrated episodes."""
    names = tasks.names() if task == "all" else (task,)
    if task != "all" and task not in tasks.names():
        fail("--task", task, f"must be one of {', '.join(tasks.names())}, or 'all'")
    configs = [with_overrides(NarrationConfig(task=name), overrides or {}) for name in names]
    if score not in SCORE_FUNCTIONS:
        fail("--score", score, f"must be one of {', '.join(SCORE_FUNCTIONS)}")
    if value_reading not in VALUE_READINGS:
        fail("--value-reading", value_reading, f"must be one of {', '.join(VALUE_READINGS)}")
    if intent_reading not in INTENT_READINGS:
        fail("--intent-reading", intent_reading, f"must be one of {', '.join(INTENT_READINGS)}")
    if verifier.startswith(LLM_PREFIX):
        check_cache(cache, cache_mode)
    try:
        scorer = build_episode_scorer(
            verifier,
            score=score,
            cache_path=cache,
            cache_mode=cache_mode,
            settings=ScoreSettings(value_reading=value_reading, intent_reading=intent_reading),
        )
    except ValueError as error:
        fail("--verifier", verifier, str(error))
    for config in configs:
        directory = run_dir / config.task if run_dir and len(configs) > 1 else run_dir
        label = scorer.name if verifier.startswith(LLM_PREFIX) else verifier
        result = run_narration_benchmark(
            config, scorer, directory or default_run_dir(config, label), progress=progress
        )
        print_narration_result(result, label)


@app.command("audit")
@config_options(AuditGrid)
def audit(
    scored: Annotated[
        list[Path] | None,
        typer.Option(help="JSONL of scored episodes to audit (default: synthetic i.i.d. data)"),
    ] = None,
    out: Annotated[Path, typer.Option(help="directory for audit.json and audit.png")] = Path(
        "runs/audit"
    ),
    overrides: dict[str, Any] | None = None,
) -> None:
    """Audit CP's test coverage over random splits against the conformal theorem's bounds."""
    grid = with_overrides(AuditGrid(), overrides or {})
    for path in scored or ():
        if not path.is_file():
            fail("--scored", path, "must be an existing JSONL file of scored episodes")
    pool = load_scored_pool(scored) if scored else None
    audits = run_audit_grid(grid, pool)
    source = "scored episodes" if scored else "synthetic exchangeable episodes"
    console.print(audit_table(audits, f"coverage audit on {source}, {grid.splits} splits per cell"))
    json_path, png_path = write_audit(audits, out)
    console.print(f"wrote {json_path} and {png_path}")


@app.command("sim")
@config_options(SimBenchConfig, exclude=("method",))
@config_options(Parallelism, into=PARALLEL)
def sim(
    quick: Annotated[bool, typer.Option(help="a reduced run of every step (minutes)")] = False,
    cache: Cache = None,
    run_dir: Annotated[Path | None, typer.Option(help="output directory")] = None,
    export_episodes: Annotated[
        Path | None,
        typer.Option(help="also write the labelled episodes, with their manifest, to this folder"),
    ] = None,
    progress: Progress = True,
    overrides: dict[str, Any] | None = None,
    parallel: dict[str, Any] | None = None,
) -> None:
    """Calibrate on the simulator and evaluate UQ and closed-loop steering (paper, Section V).

    With --quick, every option given still applies on top of the reduced run. Scenarios are
    collected and steered --workers at a time, with the same records whatever their number.
    """
    base = SimBenchConfig.quick() if quick else SimBenchConfig()
    config = with_overrides(base, overrides or {})
    parallelism = from_options(parallel or {})
    check_cache(cache, "rw")
    if export_episodes is not None and export_episodes.exists() and not export_episodes.is_dir():
        fail("--export-episodes", export_episodes, "must be a folder (or not exist yet)")
    steering = config.steering
    directory = run_dir or Path("runs") / "bench-sim" / (
        f"{config.task}-{steering.proposer.world_model}-{_slug(steering.verifier.llm)}"
        f"-seed{config.seed}" + ("-quick" if quick else "")
    )
    benchmark = SimBenchmark(
        config, directory, progress=progress, cache_path=cache, parallelism=parallelism
    )
    benchmark.run_all()
    console.print(Markdown((directory / "results.md").read_text()))
    console.print(f"results, figures, traces and intervention data in [bold]{directory}[/bold]")
    if export_episodes is not None:
        command = " ".join(["ups", *sys.argv[1:]])
        manifest = benchmark.export_episodes(export_episodes, command)
        console.print(f"labelled episodes and their manifest: [bold]{manifest.parent}[/bold]")


@app.command("learn")
@config_options(LearnBenchConfig, exclude=("method", "condition"))
@config_options(Parallelism, into=PARALLEL)
def learn(
    quick: Annotated[bool, typer.Option(help="a reduced run of every step")] = False,
    cache: Cache = None,
    run_dir: Annotated[Path | None, typer.Option(help="output directory")] = None,
    progress: Progress = True,
    overrides: dict[str, Any] | None = None,
    parallel: dict[str, Any] | None = None,
) -> None:
    """Collect interventions with UPS, HG-DAgger and EnsembleDAgger, learn a residual policy
    from each, and re-deploy (paper, Sections V-B and V-C); resumes in the same --run-dir."""
    base = LearnBenchConfig.quick() if quick else LearnBenchConfig()
    config = with_overrides(base, overrides or {})
    parallelism = from_options(parallel or {})
    check_cache(cache, "rw")
    directory = run_dir or Path("runs") / "bench-learn" / (
        f"{config.task}-{config.collection_condition}-{_slug(config.steering.verifier.llm)}"
        f"-seed{config.seed}" + ("-quick" if quick else "")
    )
    with setting_errors():
        benchmark = LearnBenchmark(
            config, directory, progress=progress, cache_path=cache, parallelism=parallelism
        )
    benchmark.run_all()
    console.print(Markdown((directory / "results.md").read_text()))
    console.print(f"results, figures, records and models in [bold]{directory}[/bold]")


@app.command("clarification")
@config_options(ClarificationConfig)
def clarification(
    calibration: Annotated[
        Path,
        typer.Option(
            help="the task's calibration episodes scored by the same verifier and score "
            "(e.g. a narration run's scored/calibration.jsonl)"
        ),
    ],
    llm: Annotated[str, typer.Option(help="verifier backend spec")] = default_verifier(),
    cache: Cache = None,
    run_dir: Annotated[Path | None, typer.Option(help="output directory")] = None,
    overrides: dict[str, Any] | None = None,
) -> None:
    """Free-text clarification of the ambiguous test instructions: does the question name the
    alternatives, and does the rewritten instruction give a singleton of the user's intent?"""
    config = with_overrides(ClarificationConfig(), overrides or {})
    with setting_errors():
        VerifierConfig(llm, config.score)
        check_cache(cache, "rw")
    if not calibration.is_file():
        fail("--calibration", calibration, "must be a JSONL file of scored calibration episodes")
    scored = [ScoredEpisode.from_dict(r) for r in read_records(calibration)]
    if not scored:
        fail("--calibration", calibration, "holds no scored episodes")
    manifest = calibration.parent.parent / "manifest.json"
    if manifest.is_file():
        mismatch = calibration_mismatch(config, llm, manifest)
        if mismatch is not None:
            fail("--calibration", calibration, mismatch)
    directory = run_dir or Path("runs") / "bench-clarification" / (
        f"{config.task}-{_slug(llm)}-{config.score}-seed{config.seed}"
    )
    summary = run_clarification(config, open_verifier_backend(llm, cache), scored, directory)
    for key, value in summary.items():
        console.print(f"{key}: {value:.3f}" if isinstance(value, float) else f"{key}: {value}")
    console.print(f"every case with its question, answer and rewrite in [bold]{directory}[/bold]")


@app.command("compare")
def compare(
    runs: Annotated[
        list[Path], typer.Argument(help="narration run directories (searched for results.json)")
    ],
    out: Annotated[Path, typer.Option(help="where the table, JSON and figure go")] = Path(
        "runs/bench-compare"
    ),
) -> None:
    """Side-by-side table of narration runs: every verifier, score function, UQ method, task."""
    for path in runs:
        if not path.is_dir():
            fail("RUNS", path, "must be a directory of ups bench narration results")
    try:
        found = find_runs(runs)
    except ComparisonError as error:
        fail("RUNS", error.path, error.reason)
    if not found:
        fail("RUNS", " ".join(map(str, runs)), "hold no results.json of ups bench narration")
    written = write_comparison(found, out)
    table = Table(title="CP per run (every method in the markdown table)")
    for header in (
        "task",
        "verifier",
        "inform.",
        "unscorable",
        "q-hat",
        "coverage S/A/I",
        "size S/A/I",
    ):
        table.add_column(header)
    for run in found:
        per_category = [
            "/".join(format_value(run.value("CP", c, metric)) for c in CATEGORIES)
            for metric in ("coverage", "episode_set_size")
        ]
        table.add_row(
            run.task,
            escape(run.verifier),  # a reading label such as "[head]" is text, not markup
            f"{run.informativeness:+.3f}",
            f"{run.unscorable}/{run.episodes}",
            f"{run.qhat:.3f}",
            *per_category,
        )
    console.print(table)
    console.print(f"{len(found)} runs compared: [bold]{', '.join(map(str, written))}[/bold]")
