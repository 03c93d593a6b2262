"""The square-nut training pipeline, stage by stage, as library calls.

Demonstrations -> diffusion policy -> policy evaluation -> base-policy rollouts -> world-model
ensemble -> interleaved rollouts (the policy planning on imagined observations) -> fine-tuned
world model -> fidelity on held-out rollouts. ``ups task nut-square ...`` exposes each stage as
a command and ``ups reproduce sim`` chains them (:func:`pipeline_steps`), so both share these
functions.

Every stage writes into a run directory below one root (:class:`TaskRoot`) with a manifest and
resumes when called again with the same arguments. Training runs on one torch thread: that is
what makes a rerun reproduce the shipped weights byte for byte.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ups.config import with_overrides
from ups.learn.dagger import DEFAULT_ALPHA
from ups.parallel import SEQUENTIAL, Parallelism
from ups.policies.diffusion import DiffusionPolicy
from ups.policies.runner import EvaluationSummary
from ups.policies.training import TrainResult
from ups.tasks.base import FidelityMeasure
from ups.tasks.nut_square.demos import DART_ACTION_NOISE
from ups.world_models.loading import LearnedWorldModel

if TYPE_CHECKING:
    from ups.imagine.protocols import Policy
    from ups.runs import Step

SHIPPED = "shipped"
"""Name that selects the checkpoint shipped with the package instead of a directory."""


@dataclass(frozen=True)
class TaskRoot:
    """Where each stage of one pipeline run lives (default ``runs/nut-square``)."""

    path: Path

    @property
    def demos(self) -> Path:
        return self.path / "demos.hdf5"

    @property
    def policy(self) -> Path:
        return self.path / "policy"

    @property
    def evaluation(self) -> Path:
        return self.path / "eval"

    def evaluation_under(self, condition: str) -> Path:
        """Evaluation run of a deployment condition (the nominal one is :attr:`evaluation`)."""
        return self.evaluation if condition == "nominal" else self.path / f"eval-{condition}"

    @property
    def rollouts(self) -> Path:
        return self.path / "rollouts"

    @property
    def world_model(self) -> Path:
        """World model trained on the demonstrations and the base-policy rollouts."""
        return self.path / "world_model"

    @property
    def interleaved(self) -> Path:
        return self.path / "interleaved"

    @property
    def world_model_finetuned(self) -> Path:
        """The base world model fine-tuned with the interleaved rollouts added."""
        return self.path / "world_model_finetuned"

    @property
    def held_out(self) -> Path:
        return self.path / "held_out"

    @property
    def policy_ensemble(self) -> Path:
        """The extra policies of EnsembleDAgger's ensemble, one ``seed-N`` folder each."""
        return self.path / "policy_ensemble"

    def ensemble_member(self, seed: int) -> Path:
        return self.policy_ensemble / f"seed-{seed}"


@dataclass(frozen=True)
class TrainingReport:
    """What a training stage did in this call (it may have resumed an earlier one)."""

    path: Path
    trajectories: int
    steps: int
    final_loss: float
    seconds: float
    resumed_from: int

    @classmethod
    def of(
        cls, path: Path, trajectories: int, result: TrainResult, started: float
    ) -> TrainingReport:
        """The report of a training call that began at ``time.perf_counter() == started``."""
        return cls(
            path,
            trajectories,
            result.steps,
            result.final_loss,
            time.perf_counter() - started,
            result.resumed_from,
        )


def single_thread() -> None:
    """One torch thread: the machines are shared, and it makes training bit-reproducible."""
    import torch

    torch.set_num_threads(1)


def make_env(condition: str = "nominal") -> Any:
    """The task's environment; module-level (with ``functools.partial`` for a condition) so
    that episode workers can unpickle it."""
    from ups.tasks.nut_square.env import NutSquareEnv

    return NutSquareEnv(condition=condition)


def resolve_policy(spec: str | None, root: TaskRoot) -> str:
    """The policy :func:`load_policy` loads for ``spec``, named without loading it, so that a
    recorded command can say which one a measurement used."""
    from ups.policies.diffusion import WEIGHTS_FILE

    if spec is None:
        return str(root.policy) if (root.policy / WEIGHTS_FILE).exists() else SHIPPED
    return spec


def load_policy(spec: str | None, root: TaskRoot) -> tuple[DiffusionPolicy, str]:
    """A policy from a directory, ``shipped``, or (``None``) the root's own if it has one."""
    from ups.tasks.nut_square.shipped import shipped_policy

    name = resolve_policy(spec, root)
    if name == SHIPPED:
        return shipped_policy(), SHIPPED
    return DiffusionPolicy.load(Path(name)), name


@dataclass(frozen=True)
class DeployedPolicy:
    """The policy a stage runs: the base policy, or it with a learned gated correction.

    Runs of a corrected policy are told apart from the base policy's by the correction's
    weights, in their manifests and default folders, so that neither resumes the other.
    """

    policy: Policy
    base_name: str
    """What :func:`load_policy` calls the base policy."""
    residual: dict[str, Any] | None = None
    """``{"path", "sha256": {part: digest}}`` of the correction, None for the base policy."""

    @property
    def name(self) -> str:
        if self.residual is None:
            return self.base_name
        return f"{self.base_name} + residual {self.residual['path']}"

    @property
    def suffix(self) -> str:
        """Appended to a stage's default folder name ("" for the base policy)."""
        if self.residual is None:
            return ""
        from ups.learn.training import RESIDUAL_DIR

        return f"-residual-{self.residual['sha256'][RESIDUAL_DIR][:8]}"

    def run_config(self, condition: str) -> dict[str, Any]:
        """Manifest configuration; nominal and uncorrected runs keep the keys they had before
        conditions and corrections existed, so those runs still resume."""
        config: dict[str, Any] = {"policy": self.base_name}
        if condition != "nominal":
            config["condition"] = condition
        if self.residual is not None:
            config["residual"] = self.residual
        return config


def load_deployed_policy(
    spec: str | None, root: TaskRoot, residual: Path | None = None
) -> DeployedPolicy:
    """:func:`load_policy`, with the gated correction of ``residual`` (a residual + gate
    folder of ``ups learn train``) when given."""
    from ups.learn.combined import CombinedPolicy
    from ups.learn.models import WEIGHTS_FILE
    from ups.learn.training import GATE_DIR, RESIDUAL_DIR, load_corrections
    from ups.runs import file_sha256

    loaded, name = load_policy(spec, root)
    if residual is None:
        return DeployedPolicy(loaded, name)
    corrections = load_corrections(residual)
    weights = {
        part: file_sha256(residual / part / WEIGHTS_FILE) for part in (RESIDUAL_DIR, GATE_DIR)
    }
    return DeployedPolicy(
        CombinedPolicy(loaded, corrections.residual, corrections.gate),
        name,
        {"path": str(residual), "sha256": weights},
    )


def load_world_model(spec: str | None, root: TaskRoot) -> tuple[LearnedWorldModel, str]:
    """A world model from a directory, ``shipped``, or (``None``) the root's newest one.

    The root's newest is its fine-tuned model if there is one, else its base model.
    """
    from ups.tasks.nut_square.shipped import shipped_world_model
    from ups.world_models.ensemble import WEIGHTS_FILE
    from ups.world_models.loading import load_learned_world_model

    if spec is None:
        own = [
            d for d in (root.world_model_finetuned, root.world_model) if (d / WEIGHTS_FILE).exists()
        ]
        spec = str(own[0]) if own else SHIPPED
    if spec == SHIPPED:
        return shipped_world_model(), SHIPPED
    return load_learned_world_model(Path(spec)), spec


def make_demos(
    root: TaskRoot, n_demos: int, seed: int, action_noise: float, progress: bool = True
) -> Path:
    from ups.tasks.nut_square.demos import generate_demos

    return generate_demos(
        root.demos, n_demos=n_demos, seed=seed, action_noise=action_noise, progress=progress
    )


def train_policy(
    root: TaskRoot,
    overrides: dict[str, Any] | None = None,
    demos: Path | None = None,
    out: Path | None = None,
    progress: bool = True,
) -> TrainingReport:
    """Train the diffusion policy; ``overrides`` holds ``{"policy": {...}, "train": {...}}``."""
    from ups.policies.dataset import load_trajectories
    from ups.policies.train_diffusion import train_diffusion_policy
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.tasks.nut_square.presets import POLICY, POLICY_TRAINING

    single_thread()
    overrides = overrides or {}
    policy_config = with_overrides(POLICY, overrides.get("policy", {}))
    train_config = with_overrides(POLICY_TRAINING, overrides.get("train", {}))
    data_path = demos or root.demos
    run = RunDir.open(
        out or root.policy,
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
        trajectories, policy_config, train_config, run.path, progress=progress
    )
    run.record_output("model.safetensors", "EMA weights and normalizers of the policy")
    run.record_output("config.json", "policy configuration and training metadata")
    return TrainingReport.of(run.path, len(trajectories), result, started)


ENSEMBLE_SEEDS: tuple[int, ...] = (1, 2)
"""Training seeds of EnsembleDAgger's extra members. The base policy (seed 0, the shipped one)
is the first member, so the ensemble has three: the fewest whose spread means anything."""


def train_policy_ensemble(
    root: TaskRoot,
    seeds: tuple[int, ...] = ENSEMBLE_SEEDS,
    overrides: dict[str, Any] | None = None,
    demos: Path | None = None,
    progress: bool = True,
) -> list[TrainingReport]:
    """Train one policy per seed on the base policy's data and recipe, one after the other.

    Only the seed differs (weights initialisation and minibatch order), so the members disagree
    where the demonstrations leave the policy undetermined, which is what EnsembleDAgger's gate
    measures. Each member resumes like :func:`train_policy`.
    """
    overrides = overrides or {}
    return [
        train_policy(
            root,
            {**overrides, "train": {**overrides.get("train", {}), "seed": seed}},
            demos=demos,
            out=root.ensemble_member(seed),
            progress=progress,
        )
        for seed in seeds
    ]


def load_policy_ensemble(
    root: TaskRoot, base: str | None = None, seeds: tuple[int, ...] = ENSEMBLE_SEEDS
) -> list[DiffusionPolicy]:
    """The base policy (as :func:`load_policy` finds it) followed by the trained members."""
    first, _ = load_policy(base, root)
    return [first, *(DiffusionPolicy.load(root.ensemble_member(seed)) for seed in seeds)]


def export_policy_ensemble(
    root: TaskRoot,
    out: Path,
    *,
    base: str | None = None,
    demos: Path | None = None,
    seeds: tuple[int, ...] = ENSEMBLE_SEEDS,
    alpha: float = DEFAULT_ALPHA,
    command: str = "",
) -> dict[str, Any]:
    """Copy the trained members to ``out`` (``seed-N``: weights + config) with a
    ``threshold.json`` holding EnsembleDAgger's threshold for them and the base policy,
    calibrated on the demonstrations, and the sha256 of every model it holds for."""
    import shutil

    from ups.runs import file_sha256
    from ups.tasks.nut_square.takeover import calibrated_gate

    demos = demos or root.demos
    members = load_policy_ensemble(root, base, seeds)
    gate, scores = calibrated_gate(members, demos, alpha)
    names = [f"seed-{seed}" for seed in seeds]
    for seed, name in zip(seeds, names, strict=True):
        (out / name).mkdir(parents=True, exist_ok=True)
        for file in ("model.safetensors", "config.json"):
            shutil.copyfile(root.ensemble_member(seed) / file, out / name / file)
    _, base_name = load_policy(base, root)
    record = {
        "threshold": gate.threshold,
        "alpha": alpha,
        "demo_states": len(scores),
        "demos_sha256": file_sha256(demos),
        "base": base_name,
        "members": names,
        "weights_sha256": {n: file_sha256(out / n / "model.safetensors") for n in names},
        "command": command,
    }
    (out / "threshold.json").write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    return record


def evaluate_policy(
    root: TaskRoot,
    policy: str | None,
    episodes: int,
    seed_start: int,
    out: Path | None = None,
    progress: bool = True,
    condition: str = "nominal",
    residual: Path | None = None,
) -> tuple[EvaluationSummary, str]:
    """Closed-loop episodes on seeds ``seed_start ...``; the summary covers exactly those.

    ``condition`` names a deployment regime (:mod:`~ups.tasks.nut_square.conditions`); it is
    checked before anything is loaded, and recorded in the run's configuration unless nominal
    (so nominal evaluation runs made before conditions existed still resume). ``residual`` is a
    residual + gate folder (``ups learn train``): the policy then runs with its gated
    correction (:class:`~ups.learn.combined.CombinedPolicy`), the robot a user deploys after
    learning, judged by real outcomes rather than by held-out records; the run is kept apart
    from the base policy's, keyed by the two models' weights.
    """
    from ups.policies.runner import run_episodes
    from ups.runs import RunDir
    from ups.tasks.nut_square.conditions import get_condition

    get_condition(condition)
    single_thread()
    deployed = load_deployed_policy(policy, root, residual)
    default_out = root.evaluation_under(condition)
    run = RunDir.open(
        out or default_out.with_name(default_out.name + deployed.suffix),
        kind="nut-square/evaluation",
        config=deployed.run_config(condition),
        seeds={"seed_start": seed_start},
    )
    summary = run_episodes(
        partial(make_env, condition),
        deployed.policy,
        range(seed_start, seed_start + episodes),
        run.path / "episodes.jsonl",
        progress=progress,
        description="evaluation",
    )
    run.record_output("episodes.jsonl", "one line per evaluation episode")
    return summary, deployed.name


def collect_policy_rollouts(
    root: TaskRoot,
    policy: str | None,
    n: int,
    seed_start: int,
    out: Path | None = None,
    progress: bool = True,
    parallelism: Parallelism = SEQUENTIAL,
    condition: str = "nominal",
    residual: Path | None = None,
    action_noise: float = 0.0,
) -> tuple[EvaluationSummary, Path]:
    """Closed-loop policy rollouts stored in the robomimic layout (world-model data).

    With ``residual`` the policy runs with its learned correction, and with ``condition`` in
    another deployment regime: the states a world model must imagine once the robot has
    learned, which the base policy's rollouts never reach. With ``action_noise`` (a standard
    deviation in the action's units) every executed action is perturbed, DART-style: the
    policy's recoveries from its own drift (see
    :class:`~ups.policies.action_noise.ActionNoise`).
    """
    from ups.policies.action_noise import ActionNoise
    from ups.policies.rollouts import ROLLOUTS_FILE, collect_rollouts
    from ups.policies.runner import NoisedRunner
    from ups.runs import RunDir
    from ups.tasks.nut_square.conditions import get_condition
    from ups.tasks.nut_square.layout import OBS_LAYOUT

    get_condition(condition)
    noise = None if action_noise == 0 else ActionNoise(action_noise)
    single_thread()
    deployed = load_deployed_policy(policy, root, residual)
    config = deployed.run_config(condition)
    noised = ""
    if noise is not None:
        # only noised runs carry the key, so runs made before it existed still resume
        config["action_noise"] = noise.std
        noised = f"-noise{noise.std:g}"
    run = RunDir.open(
        out or root.rollouts.with_name(root.rollouts.name + deployed.suffix + noised),
        kind="nut-square/rollouts",
        config=config,
        seeds={"seed_start": seed_start},
    )
    seeds = range(seed_start, seed_start + n)
    source = "base policy rollout" if residual is None else "corrected policy rollout"
    summary = collect_rollouts(
        partial(make_env, condition),
        deployed.policy,
        OBS_LAYOUT,
        seeds,
        run.path,
        progress=progress,
        runner=None if noise is None else NoisedRunner(deployed.policy, noise),
        parallelism=parallelism,
        source=source if noise is None else f"{source}, action noise {noise.std:g}",
    )
    run.record_output(ROLLOUTS_FILE, "policy rollouts in the robomimic layout")
    return summary, run.path / ROLLOUTS_FILE


def collect_interleaved_rollouts(
    root: TaskRoot,
    policy: str | None,
    world_model: str | None,
    n: int,
    seed_start: int,
    out: Path | None = None,
    progress: bool = True,
    parallelism: Parallelism = SEQUENTIAL,
) -> tuple[EvaluationSummary, Path]:
    """Rollouts that execute imagined plans open loop, phase by phase (fine-tuning data).

    They show the world model the states its own imagination leads the policy into, which
    closed-loop rollouts never visit.
    """
    from ups.policies.rollouts import ROLLOUTS_FILE, collect_rollouts
    from ups.policies.runner import InterleavedRunner
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.tasks.nut_square.outcomes import PHASE_HORIZONS
    from ups.tasks.nut_square.templates import PHASES

    single_thread()
    loaded, policy_name = load_policy(policy, root)
    model, model_name = load_world_model(world_model, root)
    horizons = tuple(PHASE_HORIZONS[phase] for phase in PHASES)
    run = RunDir.open(
        out or root.interleaved,
        kind="nut-square/interleaved-rollouts",
        config={"policy": policy_name, "world_model": model_name, "horizons": horizons},
        seeds={"seed_start": seed_start},
    )

    summary = collect_rollouts(
        make_env,
        loaded,
        OBS_LAYOUT,
        range(seed_start, seed_start + n),
        run.path,
        progress=progress,
        runner=InterleavedRunner(loaded, model, horizons),
        source="interleaved policy and world model",
        parallelism=parallelism,
    )
    run.record_output(ROLLOUTS_FILE, "executed imagined plans in the robomimic layout")
    return summary, run.path / ROLLOUTS_FILE


def train_world_model(
    root: TaskRoot,
    data: list[Path],
    overrides: dict[str, Any] | None = None,
    init: Path | None = None,
    out: Path | None = None,
    progress: bool = True,
) -> TrainingReport:
    """Train (or, from ``init``, fine-tune) the world-model ensemble on executed actions.

    ``overrides`` holds ``{"world_model": {...}, "train": {...}, "rollout_steps": n}``;
    a fine-tune keeps the architecture of ``init`` and starts from the fine-tuning recipe.
    """
    from ups.policies.dataset import load_trajectories
    from ups.runs import RunDir
    from ups.tasks.nut_square.layout import OBS_LAYOUT
    from ups.tasks.nut_square.presets import (
        ROLLOUT_STEPS,
        WORLD_MODEL,
        WORLD_MODEL_FINETUNING,
        WORLD_MODEL_TRAINING,
    )
    from ups.world_models.ensemble import EnsembleWorldModel
    from ups.world_models.ensemble_training import train_ensemble_world_model

    single_thread()
    overrides = overrides or {}
    initial = EnsembleWorldModel.load(init) if init is not None else None
    model_config = (
        initial.config
        if initial is not None
        else with_overrides(WORLD_MODEL, overrides.get("world_model", {}))
    )
    recipe = WORLD_MODEL_TRAINING if init is None else WORLD_MODEL_FINETUNING
    train_config = with_overrides(recipe, overrides.get("train", {}))
    rollout_steps = int(overrides.get("rollout_steps", ROLLOUT_STEPS))
    run = RunDir.open(
        out or (root.world_model if init is None else root.world_model_finetuned),
        kind="nut-square/world-model",
        config={
            "world_model": asdict(model_config),
            "train": asdict(train_config),
            "rollout_steps": rollout_steps,
            "data": [str(p) for p in data],
            "init": str(init) if init else None,
        },
        seeds={"train": train_config.seed},
    )
    # Dynamics are learned from what was executed (DART demos label other actions).
    trajectories = [
        t for path in data for t in load_trajectories(path, OBS_LAYOUT, executed_actions=True)
    ]
    started = time.perf_counter()
    _, result = train_ensemble_world_model(
        trajectories,
        model_config,
        train_config,
        rollout_steps,
        run.path,
        initial=initial,
        progress=progress,
    )
    run.record_output("model.safetensors", "world-model weights and scales")
    return TrainingReport.of(run.path, len(trajectories), result, started)


def measure_fidelity(
    root: TaskRoot,
    world_model: str | None,
    policy: str | None,
    held_out: Path | None,
    starts: int,
    k: int,
    seed: int,
    parallelism: Parallelism = SEQUENTIAL,
    residual: Path | None = None,
) -> FidelityMeasure:
    """Imagined vs real outcomes on held-out trajectories, per phase (models as in
    :func:`load_deployed_policy` / :func:`load_world_model`): with ``residual``, of the
    corrected policy's proposals, which steering after learning imagines."""
    from ups.policies.rollouts import ROLLOUTS_FILE
    from ups.tasks.nut_square import fidelity
    from ups.tasks.nut_square.simulator import SimulatorWorldModel

    single_thread()
    model, model_name = load_world_model(world_model, root)
    deployed = load_deployed_policy(policy, root, residual)
    path = held_out or root.held_out / ROLLOUTS_FILE
    return fidelity.measure_fidelity(
        model,
        deployed.policy,
        SimulatorWorldModel,
        path,
        starts,
        k,
        seed,
        names=(model_name, deployed.name),
        parallelism=parallelism,
    )


# ---------------------------------------------------------------------- the whole pipeline
# First seeds of each stage, disjoint so that no initial state is reused across stages (the
# simulated benchmark's own scenarios start at 3_000_000).
EVALUATION_SEED = 10_000
ROLLOUT_SEED = 100_000
INTERLEAVED_SEED = 300_000
HELD_OUT_SEED = 900_000

TINY_POLICY: dict[str, Any] = {
    "policy": {"denoiser": {"kind": "mlp", "mlp_hidden": [64, 64]}, "inference_steps": 4},
    "train": {"steps": 20, "batch_size": 16, "warmup_steps": 2, "checkpoint_every": 10},
}
TINY_WORLD_MODEL: dict[str, Any] = {
    "world_model": {"members": 2, "hidden_dim": 16, "layers": 1},
    "train": {"steps": 6, "batch_size": 2, "warmup_steps": 1, "checkpoint_every": 3},
    "rollout_steps": 4,
}


@dataclass(frozen=True)
class PipelineConfig:
    """Sizes of every training stage; the defaults are the paper's (Section V, Appendix D)."""

    n_demos: int = 120
    demo_noise: float = DART_ACTION_NOISE
    policy: dict[str, Any] | None = None
    """Overrides of the shipped policy recipe (``{"policy": ..., "train": ...}``)."""
    evaluation_episodes: int = 100
    n_rollouts: int = 480
    world_model: dict[str, Any] | None = None
    """Overrides of the shipped world-model recipe."""
    n_interleaved: int = 100
    finetune: dict[str, Any] | None = None
    """Overrides of the shipped fine-tuning recipe."""
    n_held_out: int = 30
    fidelity_starts: int = 10
    fidelity_k: int = 10

    @classmethod
    def quick(cls) -> PipelineConfig:
        """Every stage on a toy scale (a few minutes): what the tests run."""
        return cls(
            n_demos=2,
            policy=TINY_POLICY,
            evaluation_episodes=1,
            n_rollouts=2,
            world_model=TINY_WORLD_MODEL,
            n_interleaved=1,
            finetune={"train": {**TINY_WORLD_MODEL["train"], "steps": 3}},
            n_held_out=1,
            fidelity_starts=1,
            fidelity_k=2,
        )


def _evaluation_record(summary: EvaluationSummary) -> dict[str, Any]:
    return {
        "episodes": summary.episodes,
        "success_rate": summary.success_rate,
        "outcomes": summary.outcomes,
    }


def _training_record(report: TrainingReport) -> dict[str, Any]:
    return {
        "path": str(report.path),
        "trajectories": report.trajectories,
        "steps": report.steps,
        "final_loss": report.final_loss,
    }


def pipeline_steps(root: TaskRoot, config: PipelineConfig, progress: bool) -> list[Step]:
    """Demos, policy, evaluation, rollouts, world model, interleaved rollouts, fine-tune,
    held-out rollouts and fidelity (which keeps the more faithful of the two world models)."""
    from ups.policies.rollouts import ROLLOUTS_FILE
    from ups.runs import Step

    policy = str(root.policy)
    rollouts = root.rollouts / ROLLOUTS_FILE

    def demos() -> dict[str, Any]:
        path = make_demos(root, config.n_demos, 0, config.demo_noise, progress=progress)
        return {"path": str(path), "demos": config.n_demos}

    def train() -> dict[str, Any]:
        return _training_record(train_policy(root, config.policy, progress=progress))

    def ensemble() -> dict[str, Any]:
        train_policy_ensemble(root, ENSEMBLE_SEEDS, config.policy, progress=progress)
        return {"path": str(root.policy_ensemble)}

    def evaluate() -> dict[str, Any]:
        summary, _ = evaluate_policy(
            root, policy, config.evaluation_episodes, EVALUATION_SEED, progress=progress
        )
        return _evaluation_record(summary)

    def collect() -> dict[str, Any]:
        summary, _ = collect_policy_rollouts(
            root, policy, config.n_rollouts, ROLLOUT_SEED, progress=progress
        )
        return _evaluation_record(summary)

    def world_model() -> dict[str, Any]:
        data = [root.demos, rollouts]
        return _training_record(
            train_world_model(root, data, config.world_model, progress=progress)
        )

    def interleaved() -> dict[str, Any]:
        summary, _ = collect_interleaved_rollouts(
            root,
            policy,
            str(root.world_model),
            config.n_interleaved,
            INTERLEAVED_SEED,
            progress=progress,
        )
        return _evaluation_record(summary)

    def finetune() -> dict[str, Any]:
        data = [root.demos, rollouts, root.interleaved / ROLLOUTS_FILE]
        return _training_record(
            train_world_model(root, data, config.finetune, init=root.world_model, progress=progress)
        )

    def held_out() -> dict[str, Any]:
        summary, _ = collect_policy_rollouts(
            root, policy, config.n_held_out, HELD_OUT_SEED, root.held_out, progress=progress
        )
        return _evaluation_record(summary)

    def fidelity() -> dict[str, Any]:
        measures = {
            name: measure_fidelity(
                root, str(path), policy, None, config.fidelity_starts, config.fidelity_k, 0
            )
            for name, path in (
                ("base", root.world_model),
                ("finetuned", root.world_model_finetuned),
            )
        }
        # Held-out model selection: steering trusts imagined narrations, so the model whose
        # proposals narrate like their real outcomes most often is the one to use.
        best = max(measures, key=lambda name: measures[name].proposal_agreement())
        return {
            "selected": measures[best].world_model,
            "measures": {name: measure.to_dict() for name, measure in measures.items()},
        }

    return [
        Step("demos", "scripted-expert demonstrations, half per mode", demos),
        Step("policy", "diffusion policy trained on the demonstrations", train),
        Step("evaluation", "closed-loop success and mode rates of the policy", evaluate),
        Step(
            "policy_ensemble",
            "EnsembleDAgger's extra policies: the policy's recipe with other seeds",
            ensemble,
        ),
        Step("rollouts", "base-policy rollouts for the world model", collect),
        Step("world_model", "world-model ensemble on demos + rollouts", world_model),
        Step("interleaved", "executed imagined plans (fine-tuning data)", interleaved),
        Step("finetune", "world model fine-tuned on interleaved rollouts", finetune),
        Step("held_out", "held-out rollouts for the fidelity benchmark", held_out),
        Step(
            "fidelity", "imagined vs real outcomes; the more faithful world model is kept", fidelity
        ),
    ]
