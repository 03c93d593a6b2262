"""Where does the base policy need help? Its success and the expert's, per deployment condition.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_shifted_regime.py [--states 20] [--k 10]
        [--conditions nominal shifted] [--seed-start 5000000] [--out runs/bench-shifted]

For each deployment condition (:mod:`ups.tasks.nut_square.conditions`), initial states of seeds
``SEED_START + i`` (5_000_000 on: disjoint from the demos, rollouts, held-out and benchmark seed
ranges) each get K closed-loop episodes of the shipped diffusion policy, whole episodes as
``ups task nut-square evaluate`` runs them, each sample with its own policy noise; and the
scripted expert, as the simulated teleoperator runs it (``complete_phase`` phase by phase),
places the nut from the same initial state in each mode. Learning from interventions is worth
measuring only where the policy fails often (states where none of K samples succeeds cannot be
fixed by choosing among samples) and the expert still succeeds.

Steering picks a mode, so the table also says in how many states some sample ends in each mode,
and the *intent ceiling*: the share of (state, intended mode) pairs in which at least one of the
K samples achieves the intent, the success a perfect verifier choosing among these K whole
episodes would reach on a straightforward instruction whose two intents are equally likely.
(The steering benchmarks choose per phase among fresh interleaved proposals, which can reach
more; this is the policy's diversity from the initial state alone.)

Every episode is appended to ``OUT/episodes.jsonl`` as it ends, so a rerun resumes (and a rerun
with a larger ``--states`` extends); the table goes to ``OUT/table.md`` and ``OUT/table.json``.
A policy episode takes 5-15 s on one shared core (a failure runs to the 400-step limit).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.table import Table

from ups.policies.runner import run_episode
from ups.policies.training import make_progress
from ups.records import append_record, read_records
from ups.runs import RunDir
from ups.tasks.nut_square.conditions import CONDITIONS, get_condition
from ups.tasks.nut_square.env import NutSquareEnv
from ups.tasks.nut_square.expert import complete_phase
from ups.tasks.nut_square.layout import obs_field
from ups.tasks.nut_square.outcomes import MODES, Mode, nut_yaw, place_outcome
from ups.tasks.nut_square.shipped import shipped_policy
from ups.tasks.nut_square.templates import PHASES

SEED_START = 5_000_000
EPISODES_FILE = "episodes.jsonl"
EXPERT_MAX_STEPS = 300
"""Per phase, as the simulated teleoperator (:class:`~ups.tasks.nut_square.steering`)."""


@dataclass(frozen=True)
class Job:
    """One episode to run: a policy sample (``sample`` >= 0) or the expert of ``mode``."""

    condition: str
    seed: int
    sample: int | None
    mode: Mode | None

    @property
    def key(self) -> tuple[str, int, str]:
        who = f"sample-{self.sample}" if self.mode is None else self.mode
        return self.condition, self.seed, who


def _record_key(record: dict[str, Any]) -> tuple[str, int, str]:
    who = record["mode"] if record["kind"] == "expert" else f"sample-{record['sample']}"
    return str(record["condition"]), int(record["seed"]), str(who)


def _jobs(conditions: list[str], states: int, k: int, seed_start: int) -> Iterator[Job]:
    """State by state, the conditions in turn, so an interrupted run leaves whole states of
    every condition behind it."""
    for seed in range(seed_start, seed_start + states):
        for condition in conditions:
            for sample in range(k):
                yield Job(condition, seed, sample, None)
            for mode in MODES:
                yield Job(condition, seed, None, mode)


def _start(env: NutSquareEnv, seed: int) -> dict[str, float]:
    observation, _ = env.reset(seed=seed)
    nut = obs_field(observation.low_dim, "nut_pos")
    yaw = float(np.degrees(nut_yaw(observation.low_dim)))
    return {"nut_x": float(nut[0]), "nut_y": float(nut[1]), "nut_yaw_deg": yaw}


def _expert_outcome(env: NutSquareEnv, seed: int, mode: Mode) -> tuple[str, int]:
    """The expert of ``mode`` from the reset of ``seed``, phase by phase as a teleoperator
    would take over: the outcome after release and retreat, and the steps it took."""
    env.reset(seed=seed)
    for _ in PHASES:
        run = complete_phase(env, mode, max_steps=EXPERT_MAX_STEPS)
        if not run.completed or run.phase == "place":
            break
    return place_outcome(env.low_dim(), require_release=True), env.elapsed_steps


def _run(job: Job, envs: dict[str, NutSquareEnv], policy: Any, policy_seed: int) -> dict[str, Any]:
    env = envs[job.condition]
    record: dict[str, Any] = {"condition": job.condition, "seed": job.seed, **_start(env, job.seed)}
    if job.mode is None:
        assert job.sample is not None
        generator = np.random.default_rng([policy_seed, job.seed, job.sample])
        episode = run_episode(env, policy, job.seed, generator)
        record.update(kind="policy", sample=job.sample)
        return {**record, "outcome": episode.outcome, "steps": episode.steps}
    outcome, steps = _expert_outcome(env, job.seed, job.mode)
    return {**record, "kind": "expert", "mode": job.mode, "outcome": outcome, "steps": steps}


def summarise(
    records: list[dict[str, Any]], condition: str, k: int, seeds: range
) -> dict[str, Any]:
    """One table row: the policy's success and the expert's, over the same initial states
    (those of ``seeds`` whose K samples have all run; samples beyond K are left out)."""
    ours = [
        r
        for r in records
        if r["condition"] == condition
        and int(r["seed"]) in seeds
        and (r["kind"] == "expert" or int(r["sample"]) < k)
    ]
    policy = [r for r in ours if r["kind"] == "policy"]
    expert = [r for r in ours if r["kind"] == "expert"]
    per_state: dict[int, list[str]] = {}
    for record in policy:
        per_state.setdefault(int(record["seed"]), []).append(str(record["outcome"]))
    complete = {seed: outcomes for seed, outcomes in per_state.items() if len(outcomes) == k}
    successes = {mode: sum(o.count(mode) for o in complete.values()) for mode in MODES}
    episodes = k * len(complete)
    expert_done = [r for r in expert if int(r["seed"]) in complete]
    expert_ok = sum(r["outcome"] == r["mode"] for r in expert_done)
    starts = [r for r in policy if int(r["seed"]) in complete]
    return {
        "condition": condition,
        "why": get_condition(condition).why,
        "states": len(complete),
        "episodes": episodes,
        "success_rate": sum(successes.values()) / episodes if episodes else float("nan"),
        "successes": successes,
        "states_with_no_success": sum(
            all(o == "failure" for o in outcomes) for outcomes in complete.values()
        ),
        "successes_per_state": {str(s): k - o.count("failure") for s, o in complete.items()},
        "states_reaching": {
            **{mode: sum(mode in o for o in complete.values()) for mode in MODES},
            "both": sum(all(mode in o for mode in MODES) for o in complete.values()),
        },
        "intent_ceiling": (
            sum(mode in o for o in complete.values() for mode in MODES)
            / (len(MODES) * len(complete))
            if complete
            else float("nan")
        ),
        "expert_episodes": len(expert_done),
        "expert_success_rate": expert_ok / len(expert_done) if expert_done else float("nan"),
        "nut_x_range_seen": _span(starts, "nut_x"),
        "nut_y_range_seen": _span(starts, "nut_y"),
    }


def _span(records: list[dict[str, Any]], key: str) -> list[float]:
    values = [float(r[key]) for r in records]
    return [min(values), max(values)] if values else []


HEADER = (
    "condition",
    "states",
    "episodes",
    "success",
    "left / right successes",
    "states with 0 of K",
    "states reaching left / right / both",
    "intent ceiling",
    "expert success",
)


def _cells(row: dict[str, Any], k: int) -> tuple[str, ...]:
    return (
        row["condition"],
        str(row["states"]),
        str(row["episodes"]),
        f"{row['success_rate']:.0%}",
        f"{row['successes']['left']} / {row['successes']['right']}",
        f"{row['states_with_no_success']} of {row['states']} (K={k})",
        "{left} / {right} / {both}".format(**row["states_reaching"]),
        f"{row['intent_ceiling']:.0%}",
        f"{row['expert_success_rate']:.0%} of {row['expert_episodes']} (both modes)",
    )


def markdown(rows: list[dict[str, Any]], k: int, command: str) -> str:
    lines = [
        "| " + " | ".join(HEADER) + " |",
        "|" + "---|" * len(HEADER),
        *("| " + " | ".join(_cells(row, k)) + " |" for row in rows),
        "",
        f"Command: `{command}`",
        "",
        *(f"- `{row['condition']}`: {row['why']}" for row in rows),
    ]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=20, help="initial states per condition")
    parser.add_argument("--k", type=int, default=10, help="policy samples per initial state")
    parser.add_argument(
        "--conditions", nargs="+", default=list(CONDITIONS), help="deployment conditions"
    )
    parser.add_argument("--seed-start", type=int, default=SEED_START)
    parser.add_argument("--policy-seed", type=int, default=0, help="seed of the policy noise")
    parser.add_argument("--out", type=Path, default=Path("runs/bench-shifted"))
    args = parser.parse_args()
    if args.states < 1 or args.k < 1:
        parser.error("--states and --k must be at least 1")
    for name in args.conditions:
        if name not in CONDITIONS:
            parser.error(f"unknown condition {name!r} (known: {', '.join(CONDITIONS)})")
    torch.set_num_threads(1)
    run = RunDir.open(
        args.out,
        kind="bench/shifted-regime",
        # Sample i's noise does not depend on K, so a larger --k extends a run; a changed
        # condition definition must not mix with episodes of the old one.
        config={
            "policy": "shipped",
            "policy_seed": args.policy_seed,
            "conditions": {name: [c.x_range, c.y_range] for name, c in CONDITIONS.items()},
        },
        seeds={"seed_start": args.seed_start},
    )
    log = run.file(EPISODES_FILE)
    done = {_record_key(r) for r in read_records(log)}
    jobs = list(_jobs(args.conditions, args.states, args.k, args.seed_start))
    todo = [job for job in jobs if job.key not in done]
    if todo:
        policy = shipped_policy()
        envs = {name: NutSquareEnv(condition=name) for name in args.conditions}
        bar = make_progress()
        task = bar.add_task("episodes", total=len(jobs), completed=len(jobs) - len(todo), status="")
        with bar:
            for job in todo:
                record = _run(job, envs, policy, args.policy_seed)
                append_record(log, record)
                who = record["mode"] if job.mode else f"sample {job.sample}"
                status = f"{job.condition} {job.seed} {who}: {record['outcome']}"
                bar.update(task, advance=1, status=status)
        for env in envs.values():
            env.close()
    records = list(read_records(log))
    seeds = range(args.seed_start, args.seed_start + args.states)
    rows = [summarise(records, name, args.k, seeds) for name in args.conditions]
    command = " ".join(["python", *sys.argv])
    run.file("table.md").write_text(markdown(rows, args.k, command))
    record = {"command": command, "k": args.k, "seed_start": args.seed_start, "rows": rows}
    run.file("table.json").write_text(json.dumps(record, indent=2) + "\n")
    run.record_output("table.md", "success of the base policy and the expert per condition")
    run.record_output("table.json", "the same table, with per-state success counts")
    table = Table(title=f"base policy (K={args.k} per state) vs scripted expert, per condition")
    for column in HEADER:
        table.add_column(column, justify="left" if column == "condition" else "right")
    for row in rows:
        table.add_row(*_cells(row, args.k))
    Console().print(table)
    Console().print(f"written: {run.file('table.md')}, {run.file('table.json')}")


if __name__ == "__main__":
    main()
