"""A self-contained HTML report of steering executions: options, pictures, sets, decisions.

Pictures are PNG files beside the HTML (relative links), so the folder can be copied or served
as it is.
"""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib.image
import numpy as np
import numpy.typing as npt

from ups.steer.steerer import ExecutionResult
from ups.steer.trace import PhaseTrace
from ups.types import DecisionKind

STYLE = """
body { font-family: sans-serif; max-width: 1100px; margin: 2em auto; color: #222; }
table { border-collapse: collapse; margin: 0.5em 0 1em; }
td, th { border: 1px solid #ccc; padding: 4px 8px; vertical-align: middle; }
th { background: #f3f3f3; }
.in { background: #e8f5e9; font-weight: bold; }
.execute { color: #1b5e20; } .clarify { color: #e65100; } .intervene { color: #b71c1c; }
.note { background: #fff8e1; padding: 0.6em; border-left: 4px solid #ffb300; }
img { image-rendering: pixelated; }
"""


@dataclass(frozen=True)
class ReportedExecution:
    label: str
    result: ExecutionResult
    option_images: Sequence[Mapping[int, str]]
    """Per phase: option index -> picture of an imagined outcome (path relative to the HTML)."""
    final_image: str = ""
    """Picture of the real final state."""
    real_images: Sequence[str] = ()
    """Per phase: picture of the real state at the phase's end, drawn by the same renderer as
    the imagined outcomes, so the two can be compared side by side."""


@dataclass(frozen=True)
class DemoReport:
    title: str
    notes: Sequence[str]
    summary: Mapping[str, str]
    """Key facts shown first (verifier, q-hat, calibration size, ...)."""
    figures: Sequence[str]
    executions: Sequence[ReportedExecution] = field(default_factory=list)


def save_image(report_dir: Path, name: str, image: npt.NDArray[np.uint8]) -> str:
    """Write ``images/<name>.png`` under the report folder; the link the HTML uses."""
    relative = f"images/{name}.png"
    target = report_dir / relative
    target.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(target, image)
    return relative


def _phase_html(phase: PhaseTrace, images: Mapping[int, str], real_image: str = "") -> str:
    e = html.escape
    members = phase.prediction_set.members
    rows = []
    for option in phase.query.options:
        p = f"{phase.probs[option.index]:.3f}" if phase.probs else "-"
        picture = images.get(option.index)
        image = f'<img src="{e(picture)}" width="128">' if picture else ""
        css = ' class="in"' if option.index in members else ""
        samples = "" if option.is_none else str(len(option.samples))
        rows.append(
            f"<tr{css}><td>{option.letter}</td><td>{e(option.text)}</td><td>{samples}</td>"
            f"<td>{p}</td><td>{'yes' if option.index in members else ''}</td><td>{image}</td></tr>"
        )
    parts = [
        f"<h3>phase: {e(phase.phase)}</h3>",
        f"<p>instruction: <i>{e(phase.query.instruction)}</i></p>",
        "<table><tr><th>option</th><th>imagined outcome</th><th>samples</th><th>p</th>"
        "<th>in set</th><th>picture</th></tr>" + "".join(rows) + "</table>",
    ]
    if phase.verifier_error:
        parts.append(f'<p class="note">verifier gave no scores: {e(phase.verifier_error)}</p>')
    for round_ in phase.rounds:
        kind = "multiple choice" if round_.structured else "question"
        parts.append(
            f"<p><b>robot ({kind}):</b> {e(round_.question)}<br><b>user:</b> "
            f"{e(round_.answer)}<br>instruction now: <i>{e(round_.instruction)}</i>, set "
            f"{sorted(round_.prediction_set.members)}</p>"
        )
    kind = phase.decision.kind
    if kind is DecisionKind.EXECUTE:
        assert phase.decision.option is not None
        letter = phase.query.options[phase.decision.option].letter
        action = f"executed option {letter} (sample {phase.executed_sample})"
    else:
        action = f"asked for an intervention ({phase.intervention_steps} teleoperated steps)"
        if phase.executed_sample is not None:
            action = (
                f"asked for an intervention: sample {phase.executed_sample} ran under "
                f"supervision, {phase.intervention_steps} of its {phase.steps} steps teleoperated"
            )
    parts.append(
        f'<p class="{kind.value}"><b>decision: {kind.value}</b> &mdash; {e(action)}. '
        f"Real outcome: <b>{e(phase.real_outcome.text if phase.real_outcome else '')}</b></p>"
    )
    if real_image:
        chosen = phase.decision.option
        imagined = images.get(chosen) if chosen is not None else None
        pictures = []
        if chosen is not None and imagined:
            pictures.append((f"imagined (option {phase.query.options[chosen].letter})", imagined))
        pictures.append(("real, at the end of the phase", real_image))
        parts.append(
            '<table class="compare"><tr>'
            + "".join(f"<th>{e(label)}</th>" for label, _ in pictures)
            + "</tr><tr>"
            + "".join(f'<td><img src="{e(src)}" width="192"></td>' for _, src in pictures)
            + "</tr></table>"
        )
    return "\n".join(parts)


def write_report(report: DemoReport, path: Path) -> Path:
    e = html.escape
    body = [f"<h1>{e(report.title)}</h1>"]
    body += [f'<p class="note">{e(note)}</p>' for note in report.notes]
    body.append(
        "<table>"
        + "".join(f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in report.summary.items())
        + "</table>"
    )
    body += [f'<img src="{e(figure)}" style="max-width:100%">' for figure in report.figures]
    for execution in report.executions:
        trace = execution.result.trace
        verdict = "success" if trace.success else "failure"
        body.append(
            f"<h2>{e(execution.label)}</h2><p>instruction: <i>{e(trace.instruction)}</i> "
            f"({e(trace.category)}); the user's hidden intent: <b>{e(trace.user_intent)}</b>; "
            f"questions asked: {trace.questions}; result: <b>{verdict}</b> "
            f"&mdash; {e(trace.final_outcome.text)}</p>"
        )
        reals = list(execution.real_images) or [""] * len(trace.phases)
        for phase, images, real in zip(trace.phases, execution.option_images, reals, strict=True):
            body.append(_phase_html(phase, images, real))
        if execution.final_image:
            body.append(
                f'<p>real final state:<br><img src="{e(execution.final_image)}" width="192"></p>'
            )
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{e(report.title)}</title>"
        f"<style>{STYLE}</style></head><body>{''.join(body)}</body></html>\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(page, encoding="utf-8")
    return path
