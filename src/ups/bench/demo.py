"""``ups demo``: uncertainty-aware steering of a simulated task, live.

With the task's shipped policy and world model and a verifier of the user's choice (offline:
the local model), the demo calibrates q-hat on the shipped calibration episodes (labelled in
the simulator by ``ups bench sim``), then steers three executions — a straightforward
instruction, an ambiguous one, and one the policy cannot do — showing every proposal, score,
set, question and outcome, and writes an HTML report with a picture of each option.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.panel import Panel
from rich.table import Table

from ups import tasks
from ups.bench.collect import score_episodes
from ups.bench.figures import plot_score_histograms
from ups.bench.html_report import DemoReport, ReportedExecution, save_image, write_report
from ups.bench.live import LiveSteeringView
from ups.bench.scorers import LanguageModelScorer
from ups.bench.sim import command_name, scenario_seeds
from ups.bench.uq import informativeness
from ups.config import SettingError, one_of, open_unit
from ups.conformal.predictors import SequenceConformalPredictor
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.steer.config import (
    CalibrationConfig,
    ClarifyMode,
    Method,
    ResolutionConfig,
    SteeringConfig,
)
from ups.steer.factory import make_steerer, open_verifier_backend
from ups.steer.steerer import ExecutionResult, ExecutionSpec, Steerer
from ups.tasks.base import Task
from ups.types import Category, Episode, ScoredEpisode
from ups.users import ConsoleUser, SimulatedUser, User
from ups.verify.config import VerifierConfig
from ups.verify.paths import ADAPTED_VERIFIER, default_verifier
from ups.verify.scores import SCORE_FUNCTIONS


def unadapted_local(llm: str) -> bool:
    """A small local model as it comes from its package (not the adapted verifier)."""
    return llm.startswith("local:") and llm != f"local:{ADAPTED_VERIFIER}"


def default_score(llm: str) -> str:
    """The paper's score needs a model that reports probabilities; the un-adapted local models
    cannot (see the notes), so with them the demo uses the letter logits they do expose."""
    return "logits" if unadapted_local(llm) else "bayesian_intent"


def default_clarify(llm: str) -> ClarifyMode:
    """The un-adapted local models' questions and rewritten instructions are not usable (a
    rewrite replaces the user's instruction for the phases after it), so with them the demo
    asks the structured multiple-choice question, which needs no language model."""
    return ClarifyMode.STRUCTURED if unadapted_local(llm) else ClarifyMode.FREE_TEXT


@dataclass(frozen=True)
class DemoConfig:
    task: str = field(default="", metadata={"help": "simulated task (empty: the first registered)"})
    llm: str = field(
        default_factory=default_verifier,
        metadata={
            "help": "verifier backend: local:NAME | openai:URL#MODEL | gemini:MODEL (default: "
            "local:ups-verifier when its adapter ships, else local:smollm2)"
        },
    )
    score: str = field(
        default="",
        metadata={
            "help": "score function (empty: bayesian_intent, or logits for an un-adapted local "
            "model)"
        },
    )
    epsilon: float = field(
        default=0.15, metadata={"help": "error budget; the coverage target is 1 - epsilon"}
    )
    interactive: bool = field(
        default=False, metadata={"help": "answer the robot's questions yourself at the terminal"}
    )
    episodes_dir: Path | None = field(
        default=None,
        metadata={"help": "folder of calibration.jsonl / test.jsonl (empty: the shipped ones)"},
    )
    run_dir: Path = field(
        default=Path("runs/demo"), metadata={"help": "where traces and the report go"}
    )

    def __post_init__(self) -> None:
        if not self.task:
            object.__setattr__(self, "task", tasks.default_simulated())
        one_of("task", self.task, tasks.simulated_names())
        VerifierConfig(self.llm, self.score_name)
        open_unit("epsilon", self.epsilon)
        if self.score:
            one_of("score", self.score, SCORE_FUNCTIONS)
        if self.episodes_dir is not None and not self.episodes_dir.is_dir():
            raise SettingError("episodes_dir", self.episodes_dir, "must be an existing folder")

    @property
    def score_name(self) -> str:
        return self.score or default_score(self.llm)

    def steering(self) -> SteeringConfig:
        return SteeringConfig(
            method=Method.UPS,
            verifier=VerifierConfig(self.llm, self.score_name),
            calibration=CalibrationConfig(epsilon=self.epsilon),
            resolution=ResolutionConfig(clarify=default_clarify(self.llm)),
        )


def load_episodes(directory: Path) -> dict[str, list[Episode]]:
    """The labelled simulator episodes of ``directory`` (calibration and test)."""
    result = {}
    for split in ("calibration", "test"):
        path = directory / f"{split}.jsonl"
        if not path.exists():
            raise FileNotFoundError(
                f"no {split} episodes at {path}: collect them with `ups bench sim` and pass "
                "its episodes/ folder with --episodes-dir"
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


def collection_generator(episode: Episode) -> np.random.Generator:
    """The generator the episode was collected with: the demo's first proposals are the
    episode's own (its metadata names the benchmark run seed, split and scenario)."""
    meta = episode.metadata
    seeds = scenario_seeds(int(meta["run_seed"]), meta["split"], int(meta["scenario"]))
    return np.random.default_rng(seeds.collection)


class DemoRunner:
    def __init__(self, config: DemoConfig, task: Task, console: Console) -> None:
        self.config = config
        self.task = task
        self.console = console
        self.run = RunDir.open(
            config.run_dir,
            kind="demo",
            config={
                "task": config.task,
                "llm": config.llm,
                "score": config.score_name,
                "epsilon": config.epsilon,
            },
        )

    def calibrate(
        self, calibration: list[Episode], scorer: LanguageModelScorer
    ) -> list[ScoredEpisode]:
        """The scored calibration episodes, after saying what q-hat they give."""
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
        info = informativeness(outcome.scored)
        self.console.print(
            f"calibrated on {len(outcome.scored)} episodes ({len(outcome.failures)} unscorable)"
        )
        if not info["informative"]:
            self.console.print(
                "[yellow]this verifier's scores carry no measurable information about the true "
                f"options (mass on them {info['true_mass_over_uniform']:+.3f} above a uniform "
                "guess): expect large sets and many questions[/yellow]"
            )
        return outcome.scored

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
            else SimulatedUser(
                self.task.outcomes, spec.user_intent, np.random.default_rng([index, 3])
            )
        )
        result = steerer.run(spec, user, collection_generator(episode))
        append_record(self.run.file("traces.jsonl"), result.trace.to_dict())
        for record in result.interventions:
            record.save(self.run.file(f"interventions/{index}-{record.phase}.npz"))
        outcome = "[green]success[/green]" if result.trace.success else "[red]failure[/red]"
        self.console.print(f"result: {outcome} ({result.trace.final_outcome.text})\n")
        return result


def run_demo(config: DemoConfig, console: Console, cache_path: Path | None = None) -> Path:
    from ups.verify.scores import score_function

    task = tasks.get(config.task)
    simulation = task.simulated()
    runner = DemoRunner(config, task, console)
    episodes = load_episodes(config.episodes_dir or simulation.shipped_episodes())
    steering = config.steering()
    backend = open_verifier_backend(config.llm, cache_path)
    function = score_function(config.score_name, backend, steering.verifier.settings())
    scorer = LanguageModelScorer(function, config.llm)
    calibration = runner.calibrate(episodes["calibration"], scorer)
    steerer = make_steerer(
        steering,
        task,
        calibration=calibration,
        backend=backend,
        observer=LiveSteeringView(console),
    )
    assert steerer.verifier is not None
    predictor = steerer.verifier.predictor
    assert isinstance(predictor, SequenceConformalPredictor)
    assert predictor.calibration_scores_ is not None
    qhat = predictor.qhat
    console.print(f"q-hat = {qhat:.3f} (keep options with p >= {1 - qhat:.3f})")
    renderer = simulation.renderer(128)
    reported = []
    for index, (label, episode) in enumerate(
        pick_scenarios(episodes["test"], episodes["calibration"])
    ):
        result = runner.execute(steerer, label, episode, index)
        images = []
        for number, proposal in enumerate(result.proposals):
            pictures = {}
            for option in proposal.query.options[:-1]:
                final = proposal.plans.observations[option.samples[0]][-1]
                name = f"{index}-{number}-{option.letter}"
                pictures[option.index] = save_image(runner.run.path, name, renderer.render(final))
            images.append(pictures)
        reals = [
            save_image(runner.run.path, f"{index}-{number}-real", renderer.render(end))
            for number, end in enumerate(result.phase_ends)
        ]
        final = save_image(runner.run.path, f"{index}-final", steerer.env.render(192))
        reported.append(ReportedExecution(label, result, images, final, reals))
    renderer.close()
    histogram = plot_score_histograms(
        predictor.calibration_scores_.tolist(),
        [e.category.value for e in calibration],
        qhat,
        runner.run.file("calibration_scores.png"),
        title=f"calibration scores ({config.score_name}, {config.llm})",
    )
    summary_table(console, reported)
    report = DemoReport(
        title=f"ups demo: uncertainty-aware steering of {task.title}",
        notes=demo_notes(config, task),
        summary={
            "verifier": f"{config.score_name} on {config.llm}",
            "calibration episodes": str(len(calibration)),
            "q-hat (1 - eps = %.2f)" % (1 - config.epsilon): f"{qhat:.3f}",
        },
        figures=[histogram.name],
        executions=reported,
    )
    path = write_report(report, runner.run.file("report.html"))
    runner.run.record_output("report.html", "the demo report (open in a browser)")
    console.print(f"report: [bold]{path}[/bold]")
    return path


def fidelity_note(task: Task) -> str | None:
    """What the shipped fidelity measurement says of the shipped world model, if shipped."""
    measured = task.simulated().shipped_fidelity()
    if measured is None:
        return None
    parts = [
        f"{phase['agreement']:.0%} of {phase['phase']} cases ({phase['compared']})"
        for phase in measured["proposals"]
    ]
    return (
        "Measured fidelity of the shipped world model: from held-out states, the imagined "
        "outcome of a proposal narrates like its real outcome (the same plan replayed in the "
        f"simulator) in {' and '.join(parts)} (`ups task {command_name(task)} fidelity`, "
        "shipped beside the model). Where they differ, an option can describe a failure the "
        "robot would not make, or the reverse; `ups bench sim --world-model simulator` runs "
        "the same loop without this error."
    )


def demo_notes(config: DemoConfig, task: Task) -> list[str]:
    notes = [
        "Policy and world model: the diffusion policy and world model shipped with ups. "
        "A chosen sample runs closed loop on its own diffusion noise. An intervention runs "
        "a randomly drawn sample the same way while a simulated person (the scripted expert "
        "of the user's intended mode) watches, takes over where it goes wrong and hands back "
        "once that is undone; the human steps are the steps they were in control.",
    ]
    fidelity = fidelity_note(task)
    if fidelity is not None:
        notes.append(fidelity)
    if unadapted_local(config.llm):
        notes.append(
            "The verifier is the small offline model. It cannot follow the probability-reporting "
            "prompts of the paper's score functions, so the demo scores with its letter logits, "
            "which barely depend on the instruction, and asks structured multiple-choice "
            "questions instead of free-text ones: the sets, questions and decisions below show "
            "the machinery, not a capable verifier. Run `ups demo --llm gemini:gemini-2.0-flash` "
            "or `--llm openai:<url>#<model>` for a real one."
        )
    elif config.llm == f"local:{ADAPTED_VERIFIER}":
        notes.append(
            "The verifier is the small offline model adapted by this project to the paper's "
            "prompts (local:ups-verifier). It reads the options right but often misreads the "
            "instruction: it may execute one side of an ambiguous request where it should ask, "
            "or ask where the instruction was clear; the README ('The adapted verifier') has "
            "its measured quality. Run `ups demo --llm gemini:gemini-2.0-flash` or "
            "`--llm openai:<url>#<model>` for a capable one."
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
