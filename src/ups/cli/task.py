"""``ups task nut-square ...``: demonstrations, policy, rollouts, world model, evaluation.

Every command writes into a run directory under ``--root`` (default ``runs/nut-square``) with a
manifest, shows progress, and resumes when rerun with the same arguments. Training runs on one
torch thread: that is what makes a rerun reproduce the shipped weights byte for byte.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Any

import typer

from ups.tasks.nut_square.demos import DART_ACTION_NOISE

app = typer.Typer(help="Simulated tasks.", no_args_is_help=True)
nut_square = typer.Typer(
    help="robosuite NutAssemblySquare: place the nut with its handle facing left or right.",
    no_args_is_help=True,
)
app.add_typer(nut_square, name="nut-square")

Root = Annotated[Path, typer.Option(help="Folder holding this task's run directories.")]
ConfigFile = Annotated[
    Path | None,
    typer.Option(
        help='JSON file of overrides, e.g. {"train": {"steps": 100}, "policy": {...}}.',
        exists=True,
        dir_okay=False,
    ),
]
DEFAULT_ROOT = Path("runs/nut-square")
DEMOS_FILE = "demos.hdf5"
SHIPPED = "shipped"


def _single_thread() -> None:
    import torch

    torch.set_num_threads(1)


def _overrides(config_file: Path | None) -> dict[str, Any]:
    if config_file is None:
        return {}
    try:
        loaded = json.loads(config_file.read_text())
    except json.JSONDecodeError as error:
        raise typer.BadParameter(f"{config_file} is not valid JSON: {error}") from error
    if not isinstance(loaded, dict):
        raise typer.BadParameter(f"{config_file} must hold a JSON object of overrides")
    return loaded


def _make_env() -> Any:
    from ups.tasks.nut_square.env import NutSquareEnv

    return NutSquareEnv()


def _load_policy(policy: str | None, root: Path) -> tuple[Any, str]:
    """The policy named on the command line: a directory, 'shipped', or the run's own."""
    from ups.policies.diffusion import WEIGHTS_FILE, DiffusionPolicy, load_shipped_policy

    if policy is None:
        policy = str(root / "policy") if (root / "policy" / WEIGHTS_FILE).exists() else SHIPPED
    if policy == SHIPPED:
        return load_shipped_policy(), SHIPPED
    return DiffusionPolicy.load(Path(policy)), policy


def _print_summary(summary: Any) -> None:
    from ups.tasks.nut_square.outcomes import MODES

    typer.echo(f"episodes: {summary.episodes}")
    typer.echo(f"success: {summary.success_rate:.1%}")
    for mode in MODES:
        typer.echo(
            f"  {mode}: {summary.rate(mode):.1%} of episodes, "
            f"{summary.share_of_successes(mode):.1%} of successes"
        )
    typer.echo(f"failure: {summary.rate('failure'):.1%}")


def _load_world_model(world_model: str | None, root: Path) -> tuple[Any, str]:
    """The world model named on the command line: a directory, 'shipped', or the run's own."""
    from ups.world_models.latent import WEIGHTS_FILE, LatentWorldModel, load_shipped_world_model

    if world_model is None:
        own = root / "world_model"
        world_model = str(own) if (own / WEIGHTS_FILE).exists() else SHIPPED
    if world_model == SHIPPED:
        return load_shipped_world_model(), SHIPPED
    return LatentWorldModel.load(Path(world_model)), world_model


def _short_labels() -> dict[str, str]:
    from ups.tasks.nut_square.narrator import TASK
    from ups.tasks.templates import task_phases

    return {o.text: o.key for t in task_phases(TASK) for o in t.outcomes}


def _print_fidelity(title: str, results: Any) -> None:
    typer.echo(title)
    for result in results:
        pairs = ", ".join(f"{pair}: {count}" for pair, count in sorted(result.confusion.items()))
        typer.echo(
            f"  {result.phase}: {result.cases} cases, narration agreement "
            f"{result.narration_agreement:.1%}, final nut position error "
            f"{result.nut_position_error * 100:.1f} cm, "
            f"yaw error {result.nut_yaw_error_deg:.1f} deg"
        )
        typer.echo(f"    real -> imagined: {pairs}")


@nut_square.command()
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
    from ups.tasks.nut_square.demos import generate_demos

    path = generate_demos(
        root / DEMOS_FILE, n_demos=n_demos, seed=seed, action_noise=action_noise, progress=True
    )
    typer.echo(f"demonstrations: {path}")


@nut_square.command("train-policy")
def train_policy(
    root: Root = DEFAULT_ROOT,
    demos: Annotated[Path | None, typer.Option(help="Dataset (default ROOT/demos.hdf5).")] = None,
    out: Annotated[Path | None, typer.Option(help="Run directory (default ROOT/policy).")] = None,
    steps: Annotated[int | None, typer.Option(help="Override the training steps.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override the training seed.")] = None,
    config: ConfigFile = None,
) -> None:
    """Train the diffusion policy on the demonstrations (resumes an interrupted run)."""
    from ups.policies.dataset import load_trajectories
    from ups.policies.presets import NUT_SQUARE_POLICY, NUT_SQUARE_POLICY_TRAINING, with_overrides
    from ups.policies.train_diffusion import train_diffusion_policy
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT

    _single_thread()
    overrides = _overrides(config)
    policy_config = with_overrides(NUT_SQUARE_POLICY, overrides.get("policy", {}))
    train_overrides = dict(overrides.get("train", {}))
    if steps is not None:
        train_overrides["steps"] = steps
    if seed is not None:
        train_overrides["seed"] = seed
    train_config = with_overrides(NUT_SQUARE_POLICY_TRAINING, train_overrides)
    data_path = demos or root / DEMOS_FILE
    run = RunDir.open(
        out or root / "policy",
        kind="nut-square/policy",
        config={
            "policy": asdict(policy_config),
            "train": asdict(train_config),
            "data": str(data_path),
        },
        seeds={"train": train_config.seed},
    )
    trajectories = load_trajectories(data_path, OBS_LAYOUT)
    started = time.perf_counter()
    _, result = train_diffusion_policy(
        trajectories, policy_config, train_config, run.path, progress=True
    )
    seconds = time.perf_counter() - started
    run.record_output("model.safetensors", "EMA weights and normalizers of the policy")
    run.record_output("config.json", "policy configuration and training metadata")
    typer.echo(
        f"policy: {run.path} ({result.steps} steps, final loss {result.final_loss:.4f}, "
        f"{seconds:.0f} s in this run, resumed from step {result.resumed_from})"
    )


@nut_square.command()
def rollouts(
    root: Root = DEFAULT_ROOT,
    policy: Annotated[
        str | None, typer.Option(help="Policy directory or 'shipped' (default ROOT/policy).")
    ] = None,
    n: Annotated[int, typer.Option(help="Number of rollouts.")] = 480,
    seed_start: Annotated[int, typer.Option(help="Seed of the first rollout.")] = 100_000,
    out: Annotated[Path | None, typer.Option(help="Run directory (default ROOT/rollouts).")] = None,
) -> None:
    """Collect base-policy rollouts (robomimic HDF5) for world-model training.

    Rollout i uses seed SEED_START + i, so rerunning with a larger --n extends the run.
    """
    from ups.policies.rollouts import ROLLOUTS_FILE, collect_rollouts
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT

    _single_thread()
    loaded, name = _load_policy(policy, root)
    seeds = range(seed_start, seed_start + n)
    run = RunDir.open(
        out or root / "rollouts",
        kind="nut-square/rollouts",
        config={"policy": name},
        seeds={"seed_start": seed_start},
    )
    summary = collect_rollouts(_make_env, loaded, OBS_LAYOUT, seeds, run.path, progress=True)
    run.record_output(ROLLOUTS_FILE, "policy rollouts in the robomimic layout")
    typer.echo(f"rollouts: {run.path / ROLLOUTS_FILE} (policy {name})")
    _print_summary(summary)


@nut_square.command("interleaved-rollouts")
def interleaved_rollouts(
    root: Root = DEFAULT_ROOT,
    policy: Annotated[
        str | None, typer.Option(help="Policy directory or 'shipped' (default ROOT/policy).")
    ] = None,
    world_model: Annotated[
        str | None,
        typer.Option(help="World-model directory or 'shipped' (default ROOT/world_model)."),
    ] = None,
    n: Annotated[int, typer.Option(help="Number of rollouts.")] = 100,
    seed_start: Annotated[int, typer.Option(help="Seed of the first rollout.")] = 300_000,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default ROOT/interleaved).")
    ] = None,
) -> None:
    """Rollouts that execute imagined plans: per phase, the policy plans on the world model's
    imagined observations and the plan runs open loop in the simulator (fine-tuning data).

    Rollout i uses seed SEED_START + i, so rerunning with a larger --n extends the run.
    """
    from ups.policies.rollouts import ROLLOUTS_FILE, collect_rollouts
    from ups.policies.runner import EpisodicEnv, run_interleaved_episode
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.tasks.nut_square.narrator import PHASES
    from ups.tasks.nut_square.outcomes import PHASE_HORIZONS

    _single_thread()
    loaded, policy_name = _load_policy(policy, root)
    model, model_name = _load_world_model(world_model, root)
    horizons = [PHASE_HORIZONS[phase] for phase in PHASES]
    run = RunDir.open(
        out or root / "interleaved",
        kind="nut-square/interleaved-rollouts",
        config={"policy": policy_name, "world_model": model_name, "horizons": horizons},
        seeds={"seed_start": seed_start},
    )

    def interleaved(env: EpisodicEnv, seed: int, generator: Any) -> Any:
        return run_interleaved_episode(env, loaded, model, seed, generator, horizons)

    summary = collect_rollouts(
        _make_env,
        loaded,
        OBS_LAYOUT,
        range(seed_start, seed_start + n),
        run.path,
        progress=True,
        runner=interleaved,
        source="interleaved policy and world model",
    )
    run.record_output(ROLLOUTS_FILE, "executed imagined plans in the robomimic layout")
    typer.echo(
        f"interleaved rollouts: {run.path / ROLLOUTS_FILE} "
        f"(policy {policy_name}, world model {model_name})"
    )
    _print_summary(summary)


@nut_square.command("train-world-model")
def train_world_model(
    root: Root = DEFAULT_ROOT,
    data: Annotated[
        list[Path] | None,
        typer.Option(help="Datasets (default ROOT/demos.hdf5 and ROOT/rollouts/rollouts.hdf5)."),
    ] = None,
    init: Annotated[
        Path | None, typer.Option(help="Fine-tune this world model instead of starting afresh.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Run directory (default ROOT/world_model).")
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Override the training steps.")] = None,
    seed: Annotated[int | None, typer.Option(help="Override the training seed.")] = None,
    config: ConfigFile = None,
) -> None:
    """Train the latent world model on demonstrations and rollouts (resumes)."""
    from ups.policies.dataset import load_trajectories
    from ups.policies.presets import with_overrides
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.world_models.latent import LatentWorldModel
    from ups.world_models.latent_presets import (
        NUT_SQUARE_SEQUENCE_LENGTH,
        NUT_SQUARE_WORLD_MODEL,
        NUT_SQUARE_WORLD_MODEL_TRAINING,
    )
    from ups.world_models.latent_training import train_latent_world_model

    _single_thread()
    overrides = _overrides(config)
    initial = LatentWorldModel.load(init) if init is not None else None
    model_config = (
        initial.config
        if initial is not None
        else with_overrides(NUT_SQUARE_WORLD_MODEL, overrides.get("world_model", {}))
    )
    train_overrides = dict(overrides.get("train", {}))
    if steps is not None:
        train_overrides["steps"] = steps
    if seed is not None:
        train_overrides["seed"] = seed
    train_config = with_overrides(NUT_SQUARE_WORLD_MODEL_TRAINING, train_overrides)
    sequence_length = int(overrides.get("sequence_length", NUT_SQUARE_SEQUENCE_LENGTH))
    paths = data or [root / DEMOS_FILE, root / "rollouts" / "rollouts.hdf5"]
    run = RunDir.open(
        out or root / "world_model",
        kind="nut-square/world-model",
        config={
            "world_model": asdict(model_config),
            "train": asdict(train_config),
            "sequence_length": sequence_length,
            "data": [str(p) for p in paths],
            "init": str(init) if init else None,
        },
        seeds={"train": train_config.seed},
    )
    # Dynamics are learned from what was executed (DART demos label other actions).
    trajectories = [
        t for path in paths for t in load_trajectories(path, OBS_LAYOUT, executed_actions=True)
    ]
    started = time.perf_counter()
    _, result = train_latent_world_model(
        trajectories,
        model_config,
        train_config,
        sequence_length,
        run.path,
        initial=initial,
        progress=True,
    )
    run.record_output("model.safetensors", "world-model weights and normalizers")
    typer.echo(
        f"world model: {run.path} ({len(trajectories)} trajectories, {result.steps} steps, "
        f"final loss {result.final_loss:.3f}, {time.perf_counter() - started:.0f} s in this run)"
    )


@nut_square.command()
def evaluate(
    root: Root = DEFAULT_ROOT,
    policy: Annotated[
        str | None, typer.Option(help="Policy directory or 'shipped' (default ROOT/policy).")
    ] = None,
    episodes: Annotated[int, typer.Option(help="Evaluation episodes.")] = 50,
    seed_start: Annotated[int, typer.Option(help="Seed of the first episode.")] = 10_000,
    out: Annotated[Path | None, typer.Option(help="Run directory (default ROOT/eval).")] = None,
) -> None:
    """Run the policy on fresh seeds and print its success and mode rates.

    Episode i uses seed SEED_START + i; a rerun with a larger --episodes extends the run and
    the rates printed are those of the first --episodes episodes.
    """
    from ups.policies.runner import run_episodes
    from ups.runs import RunDir

    _single_thread()
    loaded, name = _load_policy(policy, root)
    run = RunDir.open(
        out or root / "eval",
        kind="nut-square/evaluation",
        config={"policy": name},
        seeds={"seed_start": seed_start},
    )
    summary = run_episodes(
        _make_env,
        loaded,
        range(seed_start, seed_start + episodes),
        run.path / "episodes.jsonl",
        progress=True,
        description="evaluation",
    )
    run.record_output("episodes.jsonl", "one line per evaluation episode")
    typer.echo(f"policy: {name}")
    _print_summary(summary)


@nut_square.command()
def fidelity(
    root: Root = DEFAULT_ROOT,
    world_model: Annotated[
        str | None,
        typer.Option(help="World-model directory or 'shipped' (default ROOT/world_model)."),
    ] = None,
    policy: Annotated[
        str | None, typer.Option(help="Policy directory or 'shipped' (default ROOT/policy).")
    ] = None,
    held_out: Annotated[
        Path | None,
        typer.Option(help="Held-out trajectories (default ROOT/held_out/rollouts.hdf5)."),
    ] = None,
    starts: Annotated[int, typer.Option(help="Trajectories to start proposals from.")] = 10,
    k: Annotated[int, typer.Option(help="Proposals per start.")] = 10,
    seed: Annotated[int, typer.Option(help="Seed of the imagination noise.")] = 0,
) -> None:
    """Imagined vs real outcomes: open-loop replay and interleaved proposals, per phase."""
    import numpy as np

    from ups.imagine.protocols import Observation
    from ups.policies.dataset import load_trajectories
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.tasks.nut_square.narrator import NutSquareNarrator
    from ups.world_models.latent_fidelity import (
        phase_windows,
        proposal_comparisons,
        replay_comparisons,
        score,
    )
    from ups.world_models.simulator import SimulatorWorldModel

    _single_thread()
    model, model_name = _load_world_model(world_model, root)
    loaded_policy, policy_name = _load_policy(policy, root)
    path = held_out or root / "held_out" / "rollouts.hdf5"
    trajectories = load_trajectories(path, OBS_LAYOUT, with_states=True)
    narrator = NutSquareNarrator()
    generator = np.random.default_rng(seed)
    typer.echo(f"world model: {model_name}; policy: {policy_name}; held-out: {path}")
    replay = score(replay_comparisons(model, trajectories, generator), narrator, _short_labels())
    _print_fidelity("open-loop replay of held-out trajectories", replay)

    # Any: the protocol types imagine() on WorldState, which a concrete state type cannot match.
    simulator: Any = SimulatorWorldModel()
    histories: list[tuple[str, list[Observation]]] = []
    for trajectory in trajectories[:starts]:
        assert trajectory.states is not None
        for phase, (start, _) in phase_windows(trajectory.observations).items():
            history = [
                Observation(trajectory.observations[i], sim_state=trajectory.states[i])
                for i in (max(start - 1, 0), start)
            ]
            histories.append((phase, history))
    proposals = score(
        proposal_comparisons(loaded_policy, model, simulator, histories, k, generator),
        narrator,
        _short_labels(),
    )
    _print_fidelity(f"interleaved proposals (K={k}) executed in the simulator", proposals)
