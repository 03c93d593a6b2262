"""The package layering of ``src/ups``, checked on the source itself.

Imports flow one way: the root modules (the shared vocabulary) -> conformal | verify | imagine |
policies | world_models -> steer | learn -> bench -> cli, with the tasks plugging in from the
side: a task may use any generic package, only bench and cli may use the tasks, and no generic
package so much as names a task.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import ups
from ups import tasks

SOURCE = Path(ups.__file__).parent

ROOT = "<root>"
"""The top-level modules (types, outcomes, users, config, options, records, runs, parallel)."""

ALLOWED: dict[str, set[str]] = {
    ROOT: set(),
    "conformal": {ROOT},
    "verify": {ROOT},
    "imagine": {ROOT},
    "policies": {ROOT, "imagine"},
    "world_models": {ROOT, "imagine", "policies"},
    "steer": {ROOT, "conformal", "verify", "imagine"},
    "learn": {ROOT, "conformal", "verify", "imagine", "policies", "world_models", "steer"},
    "tasks": {ROOT, "conformal", "verify", "imagine", "policies", "world_models", "steer", "learn"},
    "bench": {
        ROOT, "conformal", "verify", "imagine", "policies", "world_models", "steer", "learn",
        "tasks",
    },
    "cli": {
        ROOT, "conformal", "verify", "imagine", "policies", "world_models", "steer", "learn",
        "tasks", "bench",
    },
}  # fmt: skip
GENERIC = ("conformal", "verify", "imagine", "policies", "world_models", "steer", "learn")


def _package(module: str, source: Path) -> str:
    """``ups.steer.steerer`` -> ``steer``; ``ups.types`` -> the root layer."""
    parts = module.split(".")
    if parts[0] != "ups":
        raise ValueError(module)
    if len(parts) == 1:
        return ROOT
    return parts[1] if (source / parts[1]).is_dir() else ROOT


def _module_name(path: Path, source: Path) -> str:
    relative = path.relative_to(source.parent).with_suffix("")
    parts = list(relative.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path, source: Path) -> list[tuple[int, str]]:
    """Every ``ups`` module imported anywhere in a file (lazy and TYPE_CHECKING ones too)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    here = _module_name(path, source).split(".")
    if path.name != "__init__.py":
        here = here[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "ups"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the importing package
                base = here[: len(here) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            if module.split(".")[0] == "ups":
                if module == "ups":  # ``from ups import tasks``
                    found += [(node.lineno, f"ups.{a.name}") for a in node.names]
                else:
                    found.append((node.lineno, module))
    return found


def violations(source: Path = SOURCE) -> list[str]:
    wrong = []
    for path in sorted(source.rglob("*.py")):
        importer = _package(_module_name(path, source), source)
        for line, module in imports_of(path, source):
            imported = _package(module, source)
            if imported != importer and imported not in ALLOWED[importer]:
                wrong.append(f"{path.relative_to(source)}:{line} ({importer}) imports {module}")
    return wrong


def test_every_package_is_in_the_layering() -> None:
    packages = {p.name for p in SOURCE.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    packages |= {p.name for p in SOURCE.iterdir() if p.is_dir() and any(p.glob("*.py"))}
    assert packages <= set(ALLOWED), packages - set(ALLOWED)


def test_imports_flow_one_way() -> None:
    assert violations() == []


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    """A check that cannot fail proves nothing: plant backward imports and catch them."""
    fake = tmp_path / "ups"
    for package in ("verify", "steer", "tasks"):
        (fake / package).mkdir(parents=True)
        (fake / package / "__init__.py").write_text("")
    (fake / "__init__.py").write_text("")
    (fake / "types.py").write_text("")
    (fake / "verify" / "clarify.py").write_text(
        "from ups.steer.users import User\nfrom .. import tasks\nfrom ups.types import Query\n"
    )
    assert violations(fake) == [
        "verify/clarify.py:1 (verify) imports ups.steer.users",
        "verify/clarify.py:2 (verify) imports ups.tasks",
    ]


def test_no_generic_package_names_a_task() -> None:
    names = [*tasks.names(), *(n.replace("_", "-") for n in tasks.names())]
    pattern = re.compile(
        "|".join([*map(re.escape, names), r"NutSquare", r"NutAssembly", r"\bnuts?\b"]),
        re.IGNORECASE,
    )
    found = []
    for path in sorted(SOURCE.rglob("*.py")):
        relative = path.relative_to(SOURCE)
        if relative.parts[0] == "tasks":
            continue
        for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if pattern.search(line):
                found.append(f"{relative}:{number}: {line.strip()}")
    assert found == []
    # and nothing of a task's ships outside its folder
    assets = [p for p in SOURCE.rglob("*") if p.is_file() and p.suffix != ".py"]
    outside = [
        p.relative_to(SOURCE)
        for p in assets
        if pattern.search(str(p.relative_to(SOURCE))) and p.relative_to(SOURCE).parts[0] != "tasks"
    ]
    assert outside == []
