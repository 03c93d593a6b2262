"""``ups task nut-square ...``: demonstrations, policy, rollouts, world model, evaluation.

Each command is one stage of :mod:`ups.tasks.nut_square.pipeline`: it writes into a run
directory under ``--root`` (default ``runs/nut-square``) with a manifest, shows progress, and
resumes when rerun with the same arguments. The commands that run episodes run ``--workers`` at
once (:mod:`ups.parallel`), with the same results whatever their number.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from ups.options import config_options, fail
from ups.parallel import PARALLEL, Parallelism, from_options
from ups.tasks.nut_square.demos import DART_ACTION_NOISE

if TYPE_CHECKING:  # the commands import their stages lazily, to start fast
    from ups.policies.runner import EvaluationSummary
    from ups.tasks.nut_square.pipeline import TrainingReport
    from ups.world_models.fidelity import PhaseFidelity

app = typer.Typer(
    help="robosuite NutAssemblySquare: place the nut with its handle facing left or right.",
    no_args_is_help=True,
)

Root = Annotated[Path, typer.Option(help="Folder holding this task's run directories.")]
ConfigFile = Annotated[
    Path | None,
    typer.Option(
        help='JSON file of overrides, e.g. {"train": {"steps": 100}, "policy": {...}}.',
        exists=True,
        dir_okay=False,
    ),
]
PolicySpec = Annotated[
    str | None, typer.Option(help="Policy directory or 'shipped' (default ROOT/policy).")
]
WorldModelSpec = Annotated[
    str | None,
    typer.Option(
        help="World-model directory or 'shipped' (default: ROOT's fine-tuned, else its base)."
    ),
]
ConditionSpec = Annotated[
    str, typer.Option(help="Deployment condition: where the nut starts (nominal, shifted).")
]
ResidualSpec = Annotated[
    Path | None,
    typer.Option(
        help="Residual + gate folder (`ups learn train`, or a `ups bench learn` run's "
        "residual/METHOD): run the policy with its gated correction."
    ),
]
DEFAULT_ROOT = Path("runs/nut-square")


def _overrides(
    config_file: Path | None, steps: int | None = None, seed: int | None = None
) -> dict[str, Any]:
    """The JSON overrides file, with --steps and --seed folded into its ``train`` part."""
    loaded: Any = {}
    if config_file is not None:
        try:
            loaded = json.loads(config_file.read_text())
        except json.JSONDecodeError as error:
            fail("--config", config_file, f"is not valid JSON ({error})")
        if not isinstance(loaded, dict):
            fail("--config", config_file, "must hold a JSON object of overrides")
    if steps is not None:
        at_least("--steps", steps, 1)
    train = dict(loaded.get("train", {}))
    if steps is not None:
        train["steps"] = steps
    if seed is not None:
        train["seed"] = seed
    return {**loaded, "train": train}


def at_least(option: str, value: float, minimum: float) -> None:
    if not value >= minimum:
        fail(option, value, f"must be at least {minimum}")


def _deployment(condition: str, residual: Path | None) -> None:
    """The condition is the task's and the residual folder holds a trained correction."""
    from ups.learn.training import corrections_problem
    from ups.tasks.nut_square.conditions import CONDITIONS

    if condition not in CONDITIONS:
        fail("--condition", condition, f"must be one of {', '.join(CONDITIONS)}")
    problem = corrections_problem(residual) if residual is not None else None
    if problem is not None:
        fail("--residual", residual, problem)


def _model_spec(option: str, spec: str | None) -> None:
    """A model option names an existing directory or 'shipped' (or is left out)."""
    from ups.tasks.nut_square.pipeline import SHIPPED

    if spec is not None and spec != SHIPPED and not Path(spec).is_dir():
        fail(option, spec, f"must be an existing model directory or '{SHIPPED}'")


def _existing(option: str, paths: list[Path]) -> None:
    for path in paths:
        if not path.exists():
            fail(option, path, "does not exist")


def _print_summary(summary: EvaluationSummary) -> None:
    from ups.tasks.nut_square.outcomes import MODES

    typer.echo(f"episodes: {summary.episodes}")
    typer.echo(f"success: {summary.success_rate:.1%}")
    for mode in MODES:
        typer.echo(
            f"  {mode}: {summary.rate(mode):.1%} of episodes, "
            f"{summary.share_of_successes(mode):.1%} of successes"
        )
    typer.echo(f"failure: {summary.rate('failure'):.1%}")


def _print_training(name: str, report: TrainingReport) -> None:
    typer.echo(
        f"{name}: {report.path} ({report.trajectories} trajectories, {report.steps} steps, "
        f"final loss {report.final_loss:.4f}, {report.seconds:.0f} s in this run, "
        f"resumed from step {report.resumed_from})"
    )


def _print_fidelity(title: str, results: list[PhaseFidelity]) -> None:
    typer.echo(title)
    for result in results:
        narration = result.narration
        pairs = ", ".join(f"{pair}: {n}" for pair, n in sorted(narration.confusion.items()))
        typer.echo(
            f"  {result.phase}: {result.cases} cases, narration agreement "
            f"{narration.agreement:.1%}, final nut position error "
            f"{result.errors['nut_position_m'] * 100:.1f} cm, "
            f"yaw error {result.errors['nut_yaw_deg']:.1f} deg"
        )
        typer.echo(f"    real -> imagined: {pairs}")


@app.command()
def demos(
    root: Root = DEFAULT_ROOT,
    n_demos: Annotated[int, typer.Option(help="Demonstrations, half per mode.")] = 120,
    seed: Annotated[int, typer.Option(help="Seed of the first episode.")] = 0,
    action_noise: Annotated[
        float,
        typer.Option(help="Std of the noise on the executed actions; labels stay clean (DART)."),
    ] = DART_ACTION_NOISE,
) -> None:
    """Generate scripted-expert demonstrations (robomimic HDF5) into ROOT/demos.hdf5."""
    from ups.tasks.nut_square.pipeline import TaskRoot, make_demos

    at_least("--n-demos", n_demos, 1)
    at_least("--action-noise", action_noise, 0.0)

    path = make_demos(TaskRoot(root), n_demos, seed, action_noise)
    typer.echo(f"demonstrations: {path}")


@app.command("train-policy")
def train_policy(
    root: Root = DEFAULT_ROOT,
    demos: Annotated[Path | None, typer.Option(help="Dataset (default ROOT/demos.hdf5).")] = None,
    out: Annotated[Path | None, typer.Option(help="Run directory (default ROOT/policy).")] = None,
    steps: Annotated[int | None, typer.Option(help="Override the training steps.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override the training seed.")] = None,
    config: ConfigFile = None,
) -> None:
    """Train the diffusion policy on the demonstrations (resumes an interrupted run)."""
    from ups.tasks.nut_square import pipeline

    _existing("--demos", [demos] if demos else [])
    report = pipeline.train_policy(
        pipeline.TaskRoot(root), _overrides(config, steps, seed), demos=demos, out=out
    )
    _print_training("policy", report)


@app.command("train-policy-ensemble")
def train_policy_ensemble(
    root: Root = DEFAULT_ROOT,
    demos: Annotated[Path | None, typer.Option(help="Dataset (default ROOT/demos.hdf5).")] = None,
    seed: Annotated[
        list[int] | None,
        typer.Option(help="Seed of a member, repeatable (default 1 and 2; seed 0 is the base)."),
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Override the training steps.")] = None,
    config: ConfigFile = None,
) -> None:
    """Train EnsembleDAgger's extra policies into ROOT/policy_ensemble/seed-N, one at a time:
    the base policy's recipe and data with another seed (each resumes)."""
    from ups.tasks.nut_square import pipeline

    _existing("--demos", [demos] if demos else [])
    seeds = tuple(seed) if seed else pipeline.ENSEMBLE_SEEDS
    reports = pipeline.train_policy_ensemble(
        pipeline.TaskRoot(root), seeds, _overrides(config, steps), demos=demos
    )
    for member, report in zip(seeds, reports, strict=True):
        _print_training(f"member seed {member}", report)


@app.command("export-ensemble")
def export_ensemble(
    out: Annotated[Path, typer.Option(help="Folder to write the members and threshold.json to.")],
    root: Root = DEFAULT_ROOT,
    demos: Annotated[Path | None, typer.Option(help="Dataset (default ROOT/demos.hdf5).")] = None,
    policy: PolicySpec = None,
    alpha: Annotated[
        float, typer.Option(help="False-alarm rate of the gate on demonstration states.")
    ] = 0.05,
) -> None:
    """Calibrate EnsembleDAgger's threshold for the base policy and the trained members
    (ROOT/policy_ensemble) on the demonstrations, and write members + threshold to --out."""
    import sys

    from ups.tasks.nut_square import pipeline

    _existing("--demos", [demos] if demos else [])
    _model_spec("--policy", policy)
    if not 0.0 < alpha < 1.0:
        fail("--alpha", alpha, "must be strictly between 0 and 1")
    root_dir = pipeline.TaskRoot(root)
    missing = [s for s in pipeline.ENSEMBLE_SEEDS if not root_dir.ensemble_member(s).is_dir()]
    if missing:
        fail("--root", root, f"has no trained members {missing}: run train-policy-ensemble")
    pipeline.single_thread()
    record = pipeline.export_policy_ensemble(
        root_dir,
        out,
        base=policy,
        demos=demos,
        alpha=alpha,
        command=" ".join(["ups", *sys.argv[1:]]),
    )
    typer.echo(
        f"threshold {record['threshold']:.4f} (alpha {alpha}, {record['demo_states']} demo "
        f"states) for {record['base']} + {', '.join(record['members'])}: {out}"
    )


@app.command()
@config_options(Parallelism, into=PARALLEL)
def rollouts(
    root: Root = DEFAULT_ROOT,
    policy: PolicySpec = None,
    n: Annotated[int, typer.Option(help="Number of rollouts.")] = 480,
    seed_start: Annotated[int, typer.Option(help="Seed of the first rollout.")] = 100_000,
    out: Annotated[
        Path | None,
        typer.Option(help="Run directory (default ROOT/rollouts, suffixed by a residual's)."),
    ] = None,
    condition: ConditionSpec = "nominal",
    residual: ResidualSpec = None,
    action_noise: Annotated[
        float,
        typer.Option(
            help="Std of Gaussian noise on every executed action (DART); the noised action "
            "is recorded. Default directory suffix -noise<STD>."
        ),
    ] = 0.0,
    parallel: dict[str, Any] | None = None,
) -> None:
    """Collect policy rollouts (robomimic HDF5) for world-model training.

    Rollout i uses seed SEED_START + i, so rerunning with a larger --n extends the run. With
    --residual the policy runs corrected: data for a world model that imagines the robot after
    learning. With --action-noise it is pushed off its own path and shows its recoveries.
    """
    from ups.tasks.nut_square.pipeline import TaskRoot, collect_policy_rollouts

    at_least("--n", n, 1)
    at_least("--action-noise", action_noise, 0.0)
    _model_spec("--policy", policy)
    _deployment(condition, residual)
    parallelism = from_options(parallel or {})
    summary, path = collect_policy_rollouts(
        TaskRoot(root),
        policy,
        n,
        seed_start,
        out,
        parallelism=parallelism,
        condition=condition,
        residual=residual,
        action_noise=action_noise,
    )
    typer.echo(f"rollouts: {path}")
    _print_summary(summary)


@app.command("interleaved-rollouts")
@config_options(Parallelism, into=PARALLEL)
def interleaved_rollouts(
    root: Root = DEFAULT_ROOT,
    policy: PolicySpec = None,
    world_model: WorldModelSpec = None,
    n: Annotated[int, typer.Option(help="Number of rollouts.")] = 100,
    seed_start: Annotated[int, typer.Option(help="Seed of the first rollout.")] = 300_000,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default ROOT/interleaved).")
    ] = None,
    parallel: dict[str, Any] | None = None,
) -> None:
    """Rollouts that execute imagined plans: per phase, the policy plans on the world model's
    imagined observations and the plan runs open loop in the simulator (fine-tuning data).

    Rollout i uses seed SEED_START + i, so rerunning with a larger --n extends the run.
    """
    from ups.tasks.nut_square.pipeline import TaskRoot, collect_interleaved_rollouts

    at_least("--n", n, 1)
    _model_spec("--policy", policy)
    _model_spec("--world-model", world_model)
    parallelism = from_options(parallel or {})
    summary, path = collect_interleaved_rollouts(
        TaskRoot(root), policy, world_model, n, seed_start, out, parallelism=parallelism
    )
    typer.echo(f"interleaved rollouts: {path}")
    _print_summary(summary)


@app.command("train-world-model")
def train_world_model(
    root: Root = DEFAULT_ROOT,
    data: Annotated[
        list[Path] | None,
        typer.Option(
            help="Datasets (default ROOT/demos.hdf5 and ROOT/rollouts/rollouts.hdf5, plus "
            "ROOT/interleaved/rollouts.hdf5 with --init)."
        ),
    ] = None,
    init: Annotated[
        Path | None, typer.Option(help="Fine-tune this world model instead of starting afresh.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            help="Run directory (default ROOT/world_model, or ROOT/world_model_finetuned "
            "with --init)."
        ),
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Override the training steps.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override the training seed.")] = None,
    config: ConfigFile = None,
) -> None:
    """Train the world-model ensemble on demonstrations and rollouts (resumes)."""
    from ups.policies.rollouts import ROLLOUTS_FILE
    from ups.tasks.nut_square import pipeline

    _existing("--data", data or [])
    _existing("--init", [init] if init else [])
    task_root = pipeline.TaskRoot(root)
    paths = data or [
        task_root.demos,
        task_root.rollouts / ROLLOUTS_FILE,
        *([task_root.interleaved / ROLLOUTS_FILE] if init is not None else []),
    ]
    report = pipeline.train_world_model(
        task_root, paths, _overrides(config, steps, seed), init=init, out=out
    )
    _print_training("world model", report)


@app.command()
def evaluate(
    root: Root = DEFAULT_ROOT,
    policy: PolicySpec = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes.")] = 50,
    seed_start: Annotated[int, typer.Option(help="Seed of the first episode.")] = 10_000,
    out: Annotated[
        Path | None,
        typer.Option(help="Run directory (default ROOT/eval, or ROOT/eval-CONDITION)."),
    ] = None,
    condition: ConditionSpec = "nominal",
    residual: ResidualSpec = None,
) -> None:
    """Run the policy on fresh seeds and print its success and mode rates.

    Episode i uses seed SEED_START + i; a rerun with a larger --episodes extends the run and
    the rates printed are those of the first --episodes episodes.
    """
    from ups.tasks.nut_square.pipeline import TaskRoot, evaluate_policy

    at_least("--episodes", episodes, 1)
    _model_spec("--policy", policy)
    _deployment(condition, residual)
    summary, name = evaluate_policy(
        TaskRoot(root), policy, episodes, seed_start, out, condition=condition, residual=residual
    )
    typer.echo(f"policy: {name}" + ("" if condition == "nominal" else f"; condition: {condition}"))
    _print_summary(summary)


@app.command()
@config_options(Parallelism, into=PARALLEL)
def fidelity(
    root: Root = DEFAULT_ROOT,
    world_model: WorldModelSpec = None,
    policy: PolicySpec = None,
    held_out: Annotated[
        Path | None,
        typer.Option(help="Held-out trajectories (default ROOT/held_out/rollouts.hdf5)."),
    ] = None,
    starts: Annotated[int, typer.Option(help="Trajectories to start proposals from.")] = 10,
    k: Annotated[int, typer.Option(help="Proposals per start.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the imagination noise.")] = 0,
    out: Annotated[
        Path | None, typer.Option(help="Also write the measurement to this JSON file.")
    ] = None,
    residual: ResidualSpec = None,
    parallel: dict[str, Any] | None = None,
) -> None:
    """Imagined vs real outcomes: open-loop replay and interleaved proposals, per phase (the
    proposals' starts --workers at a time); with --residual, of the corrected policy's."""
    from ups.tasks.nut_square.pipeline import TaskRoot, measure_fidelity, resolve_policy

    at_least("--starts", starts, 1)
    at_least("--k", k, 1)
    _model_spec("--policy", policy)
    _model_spec("--world-model", world_model)
    _deployment("nominal", residual)
    _existing("--held-out", [held_out] if held_out else [])
    if out is not None and not out.parent.is_dir():
        fail("--out", out, "its folder does not exist")
    parallelism = from_options(parallel or {})
    report = measure_fidelity(
        TaskRoot(root), world_model, policy, held_out, starts, k, seed, parallelism, residual
    )
    if out is not None:
        corrected = f" --residual {residual}" if residual else ""
        command = (
            f"ups task nut-square fidelity --root {root} --world-model {report.world_model} "
            f"--policy {resolve_policy(policy, TaskRoot(root))} "
            f"--held-out {report.held_out} --starts {starts} --k {k} --seed {seed}{corrected}"
        )
        record = {"command": command, **report.to_dict()}
        out.write_text(json.dumps(record, indent=2) + "\n")
    typer.echo(
        f"world model: {report.world_model}; policy: {report.policy}; held-out: {report.held_out}"
    )
    _print_fidelity("open-loop replay of held-out trajectories", report.replay)
    _print_fidelity(f"interleaved proposals (K={k}) executed in the simulator", report.proposals)
