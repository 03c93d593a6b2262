"""The simulated side of the square-nut task, as the registry hands it out.

Every method imports what it needs when it is called: registering the task (importing
``ups.tasks.nut_square``) loads neither MuJoCo nor torch.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ups.tasks.base import Renderer, SimulatedTask
from ups.tasks.nut_square.conditions import CONDITIONS
from ups.tasks.nut_square.outcomes import PHASE_HORIZONS, check_mode

CONDITION_NAMES = tuple(CONDITIONS)

if TYPE_CHECKING:
    import typer

    from ups.imagine.protocols import Narrator, Policy, WorldModel
    from ups.learn.dagger import InteractiveEnv
    from ups.runs import Step
    from ups.steer.environment import SteeringEnv
    from ups.steer.supervision import DeviationMonitor, Expert


class NutSquareSimulation(SimulatedTask):
    """robosuite NutAssemblySquare with the shipped diffusion policy and world-model ensemble."""

    conditions = CONDITION_NAMES

    @property
    def horizons(self) -> Mapping[str, int]:
        return PHASE_HORIZONS

    def steering_env(
        self, horizons: Mapping[str, int] | None = None, condition: str = "nominal"
    ) -> SteeringEnv:
        from ups.tasks.nut_square.steering import NutSquareSteeringEnv

        return NutSquareSteeringEnv(horizons=horizons, condition=condition)

    def interactive_env(self, condition: str = "nominal") -> InteractiveEnv:
        from ups.tasks.nut_square.env import NutSquareEnv
        from ups.tasks.nut_square.takeover import DaggerEnv

        return DaggerEnv(NutSquareEnv(condition=condition))

    def human_expert(self, intent: str) -> Expert:
        from ups.tasks.nut_square.takeover import human_expert

        return human_expert(check_mode(intent))

    def deviation_monitor(self, intent: str) -> DeviationMonitor:
        from ups.tasks.nut_square.takeover import TakeoverMonitor

        return TakeoverMonitor(check_mode(intent))

    def shipped_ensemble(self) -> tuple[tuple[Path, ...], float]:
        from ups.tasks.nut_square.shipped import shipped_ensemble

        return shipped_ensemble()

    def ensemble_threshold(
        self, members: Sequence[Policy], demos: Path, alpha: float, seed: int
    ) -> float:
        from ups.imagine.protocols import SeededPolicy
        from ups.tasks.nut_square.takeover import calibrated_gate

        seeded = [m for m in members if isinstance(m, SeededPolicy)]
        if len(seeded) != len(members):
            raise ValueError("EnsembleDAgger's members must sample from explicit noise")
        gate, _ = calibrated_gate(seeded, demos, alpha, seed)
        return gate.threshold

    def narrator(self) -> Narrator:
        from ups.tasks.nut_square.narrator import NutSquareNarrator

        return NutSquareNarrator()

    def policy(self, directory: str = "") -> Policy:
        from ups.policies.diffusion import DiffusionPolicy
        from ups.tasks.nut_square.shipped import shipped_policy

        return DiffusionPolicy.load(Path(directory)) if directory else shipped_policy()

    def world_model(self, kind: str, directory: str = "") -> WorldModel[Any]:
        if kind not in self.world_model_kinds:
            raise ValueError(
                f"unknown world model '{kind}': use one of {', '.join(self.world_model_kinds)}"
            )
        if kind == "simulator":
            from ups.tasks.nut_square.simulator import SimulatorWorldModel

            return SimulatorWorldModel()
        from ups.tasks.nut_square.shipped import shipped_world_model
        from ups.world_models.loading import load_learned_world_model

        return load_learned_world_model(Path(directory)) if directory else shipped_world_model()

    def renderer(self, size: int) -> Renderer:
        from ups.tasks.nut_square.render import OutcomeRenderer

        return OutcomeRenderer(size=size)

    def shipped_models(self) -> Mapping[str, Path]:
        from ups.tasks.nut_square.shipped import POLICY_DIR, WORLD_MODEL_DIR, asset_path

        return {"policy": asset_path(POLICY_DIR), "world_model": asset_path(WORLD_MODEL_DIR)}

    def shipped_episodes(self) -> Path:
        from ups.tasks.nut_square.shipped import BENCHMARK_DIR, asset_path

        return asset_path(BENCHMARK_DIR)

    def shipped_fidelity(self) -> dict[str, Any] | None:
        from ups.tasks.nut_square.shipped import shipped_fidelity

        return shipped_fidelity()

    def commands(self) -> typer.Typer:
        from ups.tasks.nut_square.cli import app

        return app

    def pipeline_steps(self, root: Path, quick: bool, progress: bool) -> list[Step]:
        from ups.tasks.nut_square.pipeline import PipelineConfig, TaskRoot, pipeline_steps

        config = PipelineConfig.quick() if quick else PipelineConfig()
        return pipeline_steps(TaskRoot(root), config, progress)

    def trained_ensemble(self, root: Path) -> tuple[tuple[str, ...], str]:
        from ups.tasks.nut_square.pipeline import ENSEMBLE_SEEDS, TaskRoot

        task_root = TaskRoot(root)
        members = tuple(str(task_root.ensemble_member(seed)) for seed in ENSEMBLE_SEEDS)
        return members, str(task_root.demos)

    def trained_models(
        self, root: Path, finished: Mapping[str, Mapping[str, Any]]
    ) -> tuple[str, str]:
        from ups.tasks.nut_square.pipeline import TaskRoot

        return str(TaskRoot(root).policy), str(finished["fidelity"]["selected"])
