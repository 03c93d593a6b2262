"""``ups demo``: uncertainty-aware steering of the simulated square-nut task, live.

With the shipped policy and world model and a verifier of the user's choice (offline: the local
model), the demo calibrates q-hat on the shipped calibration episodes (labelled in the simulator
by ``ups bench sim``), then steers three executions — a straightforward instruction, an
ambiguous one, and one the policy cannot do — showing every proposal, score, set, question and
outcome, and writes an HTML report with a picture of each option.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.panel import Panel
from rich.table import Table

from ups.bench.collect import score_episodes
from ups.bench.figures import plot_score_histograms
from ups.bench.html_report import DemoReport, ReportedExecution, save_image, write_report
from ups.bench.live import LiveSteeringView
from ups.bench.scorers import LanguageModelScorer
from ups.bench.sim import SEED_BASE, SimBenchConfig
from ups.bench.uq import informativeness
from ups.conformal.predictors import SequenceConformalPredictor
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.steer.clarifiers import Clarifier, FreeTextClarifier, StructuredClarifier
from ups.steer.steerer import ExecutionResult, ExecutionSpec, Steerer, SteeringConfig, Verifier
from ups.steer.users import ConsoleUser, SimulatedUser, User
from ups.types import Category, Episode
from ups.verify.backends.base import Backend

SHIPPED_EPISODES = ("nut_square", "benchmark")
LOCAL_PREFIX = "local:"


def default_score(llm: str) -> str:
    """The paper's score needs a model that reports probabilities; the small local models
    cannot (see the notes), so offline the demo uses the letter logits they do expose."""
    return "logits" if llm.startswith(LOCAL_PREFIX) else "bayesian_intent"


def default_clarifier(llm: str, backend: Backend) -> Clarifier:
    """The local models' questions and rewritten instructions are not usable (a rewrite
    replaces the user's instruction for the phases after it), so offline the demo asks the
    structured multiple-choice question, which needs no language model."""
    if llm.startswith(LOCAL_PREFIX):
        return StructuredClarifier()
    return FreeTextClarifier(backend)


@dataclass(frozen=True)
class DemoConfig:
    llm: str = "local:smollm2"
    score: str = ""
    """Score function ("" picks :func:`default_score`)."""
    epsilon: float = 0.15
    interactive: bool = False
    episodes_dir: Path | None = None
    """Folder with ``calibration.jsonl`` and ``test.jsonl`` (default: the shipped ones)."""
    run_dir: Path = Path("runs/demo")
    cache_path: Path | None = None
    seed: int = 0

    @property
    def score_name(self) -> str:
        return self.score or default_score(self.llm)


def load_episodes(directory: Path | None) -> dict[str, list[Episode]]:
    """Labelled simulator episodes, from ``directory`` or the package's assets."""
    root = resources.files("ups").joinpath("assets", *SHIPPED_EPISODES)
    with resources.as_file(root) as shipped:
        folder = directory or shipped
        result = {}
        for split in ("calibration", "test"):
            path = folder / f"{split}.jsonl"
            if not path.exists():
                raise FileNotFoundError(
                    f"no {split} episodes at {path}: collect them with `ups bench sim` and pass "
                    "its episodes/ folder with --episodes"
                )
            result[split] = [Episode.from_dict(r) for r in read_records(path)]
        return result


def pick_scenarios(
    test: Sequence[Episode], calibration: Sequence[Episode] = ()
) -> list[tuple[str, Episode]]:
    """A straightforward, an ambiguous and an incapable scenario (the first of each).

    Test scenarios come first. A capable policy with a faithful world model leaves few
    incapable ones among 40 test scenarios, so one from the calibration split stands in when
    the test split has none (the demo shows the machinery; it measures nothing).
    """
    wanted = [
        ("straightforward instruction", Category.STRAIGHTFORWARD),
        ("ambiguous instruction", Category.AMBIGUOUS),
        ("an instruction the policy cannot do", Category.INCAPABLE),
    ]
    picked = []
    for label, category in wanted:
        episode = next((e for e in [*test, *calibration] if e.category is category), None)
        if episode is not None:
            picked.append((label, episode))
    return picked


def _spec(episode: Episode) -> ExecutionSpec:
    meta = episode.metadata
    return ExecutionSpec(
        execution_id=episode.episode_id,
        instruction=episode.queries[0].instruction,
        category=str(meta["instruction_category"]),
        user_intent=str(meta["user_intent"]),
        seed=int(meta["seed"]),
    )


class DemoRunner:
    def __init__(self, config: DemoConfig, console: Console) -> None:
        self.config = config
        self.console = console
        self.run = RunDir.open(
            config.run_dir,
            kind="demo",
            config={"llm": config.llm, "score": config.score_name, "epsilon": config.epsilon},
            seeds={"seed": config.seed},
        )

    def calibrate(
        self, calibration: list[Episode], scorer: LanguageModelScorer
    ) -> tuple[SequenceConformalPredictor, list[str]]:
        """q-hat from the scored calibration episodes, and each scored episode's category."""
        outcome = score_episodes(
            calibration,
            scorer,
            self.run.file("scored/calibration.jsonl"),
            description="calibrating",
        )
        if not outcome.scored:
            raise RuntimeError(
                f"{scorer.name} could not score any calibration episode "
                f"({len(outcome.failures)} failed), so there is no q-hat to steer with: use "
                "--score logits, or a capable model with --llm"
            )
        predictor = SequenceConformalPredictor(self.config.epsilon).fit(outcome.scored)
        info = informativeness(outcome.scored)
        self.console.print(
            f"calibrated on {len(outcome.scored)} episodes ({len(outcome.failures)} unscorable): "
            f"q-hat = {predictor.qhat:.3f} (keep options with p >= {1 - predictor.qhat:.3f})"
        )
        if not info["informative"]:
            self.console.print(
                "[yellow]this verifier's scores carry no measurable information about the true "
                f"options (mass on them {info['true_mass_over_uniform']:+.3f} above a uniform "
                "guess): expect large sets and many questions[/yellow]"
            )
        return predictor, [e.category.value for e in outcome.scored]

    def execute(
        self, steerer: Steerer, label: str, episode: Episode, index: int
    ) -> ExecutionResult:
        spec = _spec(episode)
        self.console.print(
            Panel(
                f"{spec.instruction}\n[dim]category: {spec.category}; the simulated user's hidden "
                f"intent: {spec.user_intent}; initial state seed {spec.seed}[/dim]",
                title=label,
            )
        )
        user: User = (
            ConsoleUser()
            if self.config.interactive
            else SimulatedUser("nut_square", spec.user_intent, np.random.default_rng([index, 3]))
        )
        # The generator the episode was collected with: the first proposals are the same ones.
        split, number = episode.episode_id.rsplit("/", 1)
        seed_bases: dict[str, int] = {str(name): seed for name, seed in SEED_BASE.items()}
        rng = np.random.default_rng([self.config.seed, 1, seed_bases[split], int(number)])
        result = steerer.run(spec, user, rng)
        append_record(self.run.file("traces.jsonl"), result.trace.to_dict())
        for record in result.interventions:
            record.save(self.run.file(f"interventions/{index}-{record.phase}.npz"))
        outcome = "[green]success[/green]" if result.trace.success else "[red]failure[/red]"
        self.console.print(f"result: {outcome} ({result.trace.final_outcome})\n")
        return result


def run_demo(config: DemoConfig, console: Console) -> Path:
    from ups.policies.diffusion import load_shipped_policy
    from ups.tasks.nut_square.narrator import NutSquareNarrator
    from ups.tasks.nut_square.render import OutcomeRenderer
    from ups.tasks.nut_square.steering import NutSquareSteeringEnv
    from ups.verify.backends.spec import open_backend
    from ups.verify.cache import CacheMode, cached
    from ups.verify.scores import score_function
    from ups.world_models.latent import load_shipped_world_model

    runner = DemoRunner(config, console)
    episodes = load_episodes(config.episodes_dir)
    backend = cached(open_backend(config.llm), config.cache_path, CacheMode.READ_WRITE)
    score = score_function(config.score_name, backend)
    predictor, categories = runner.calibrate(
        episodes["calibration"], LanguageModelScorer(score, config.llm)
    )
    env = NutSquareSteeringEnv()
    steerer = Steerer(
        env=env,
        policy=load_shipped_policy(),
        world_model=load_shipped_world_model(),
        narrator=NutSquareNarrator(),
        verifier=Verifier(score, predictor, default_clarifier(config.llm, backend)),
        method="ups",
        config=SteeringConfig(k=SimBenchConfig().k),
        observer=LiveSteeringView(console),
    )
    renderer = OutcomeRenderer(size=128)
    reported = []
    for index, (label, episode) in enumerate(
        pick_scenarios(episodes["test"], episodes["calibration"])
    ):
        result = runner.execute(steerer, label, episode, index)
        images = []
        for number, proposal in enumerate(result.proposals):
            pictures = {}
            for option in proposal.query.options[:-1]:
                final = proposal.imagined[option.samples[0]][-1]
                name = f"{index}-{number}-{option.letter}"
                pictures[option.index] = save_image(runner.run.path, name, renderer.render(final))
            images.append(pictures)
        final = save_image(runner.run.path, f"{index}-final", env.env.render("agentview", 192))
        reported.append(ReportedExecution(label, result, images, final))
    renderer.close()
    assert predictor.calibration_scores_ is not None
    histogram = plot_score_histograms(
        predictor.calibration_scores_.tolist(),
        categories,
        predictor.qhat,
        runner.run.file("calibration_scores.png"),
        title=f"calibration scores ({config.score_name}, {config.llm})",
    )
    summary_table(console, reported)
    report = DemoReport(
        title="ups demo: uncertainty-aware steering of NutAssemblySquare",
        notes=demo_notes(config),
        summary={
            "verifier": f"{config.score_name} on {config.llm}",
            "calibration episodes": str(predictor.n_calibration),
            "q-hat (1 - eps = %.2f)" % (1 - config.epsilon): f"{predictor.qhat:.3f}",
        },
        figures=[histogram.name],
        executions=reported,
    )
    path = write_report(report, runner.run.file("report.html"))
    runner.run.record_output("report.html", "the demo report (open in a browser)")
    console.print(f"report: [bold]{path}[/bold]")
    return path


def demo_notes(config: DemoConfig) -> list[str]:
    notes = [
        "Policy and world model: the diffusion policy and latent world model shipped with ups. "
        "A chosen sample runs closed loop on its own diffusion noise; interventions are "
        "performed by the scripted expert of the user's intended mode acting as the "
        "teleoperator.",
        "The learned world model is pessimistic: from held-out states, the imagined outcome of "
        "a proposal narrates like its real outcome in about 40% of grasp and 25% of place "
        "cases, most often by imagining a failure the robot would not make. Many options read "
        "'fails' and many executions are labelled incapable; `ups bench sim --world-model "
        "simulator` shows the same loop without this error.",
    ]
    if config.llm.startswith(LOCAL_PREFIX):
        notes.append(
            "The verifier is the small offline model. It cannot follow the probability-reporting "
            "prompts of the paper's score functions, so the demo scores with its letter logits, "
            "which barely depend on the instruction, and asks structured multiple-choice "
            "questions instead of free-text ones: the sets, questions and decisions below show "
            "the machinery, not a capable verifier. Run `ups demo --llm gemini:gemini-2.0-flash` "
            "or `--llm openai:<url>#<model>` for a real one."
        )
    return notes


def summary_table(console: Console, executions: list[ReportedExecution]) -> None:
    table = Table(title="demo summary")
    for column in ("scenario", "decisions", "questions", "human steps", "result"):
        table.add_column(column)
    for execution in executions:
        trace = execution.result.trace
        decisions = ", ".join(f"{p.phase}: {p.decision.kind.value}" for p in trace.phases)
        table.add_row(
            execution.label,
            decisions,
            str(trace.questions),
            str(trace.intervention_steps),
            "success" if trace.success else "failure",
        )
    console.print(table)
