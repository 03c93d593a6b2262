"""Command-line options derived from configuration dataclasses, in one place.

A command declares the configuration dataclass it builds; :func:`config_options` turns each of
its fields (nested dataclasses flattened, each leaf named ``--field-name``) into a typer option
whose help comes from the field's ``metadata["help"]`` and whose default is shown from the
dataclass. The command receives only the options the user actually gave, as nested overrides,
and applies them to whichever base configuration it starts from (the defaults, or a quick
preset), so a value given on the command line always wins, even one equal to the default.

Bad values are reported by :func:`setting_errors` as one line naming the option, the value and
what is allowed, with exit code 2 and no traceback, before the command does any work.
"""

from __future__ import annotations

import functools
import inspect
import types
import typing
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import MISSING, Field, fields, is_dataclass
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, NoReturn, TypeVar

import typer

from ups.config import SettingError

F = TypeVar("F", bound=Callable[..., Any])
OVERRIDES = "overrides"
"""Name of the parameter through which a decorated command receives the given options."""


def option_name(setting: str) -> str:
    return "--" + setting.replace("_", "-")


def fail(option: str, value: Any, allowed: str) -> NoReturn:
    """Report one bad command-line value on one line and exit with code 2."""
    typer.echo(f"error: {option} {value}: {allowed}", err=True)
    raise typer.Exit(2)


@contextmanager
def setting_errors() -> Iterator[None]:
    """Turn a :class:`~ups.config.SettingError` raised while building a configuration into the
    one-line error of the option behind it."""
    try:
        yield
    except SettingError as error:
        fail(option_name(error.setting), error.value, error.allowed)


def _unwrap_optional(hint: Any) -> tuple[Any, bool]:
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return rest[0], True
    return hint, False


def _cli_type(hint: Any) -> tuple[Any, Callable[[Any], Any]]:
    """The type typer parses and how to turn it into the field's value."""
    hint, _ = _unwrap_optional(hint)
    origin = typing.get_origin(hint)
    if hint in (int, float, str, bool, Path):
        return hint, lambda value: value
    # Choices are parsed as text and checked by the dataclass, so a bad choice is reported
    # like every other bad value.
    if origin is typing.Literal or (isinstance(hint, type) and issubclass(hint, Enum)):
        return str, lambda value: value
    if origin is tuple:
        args = typing.get_args(hint)
        if args == (tuple[str, int], Ellipsis):
            return str, _pairs
        if len(args) == 2 and args[1] is Ellipsis and args[0] in (str, int, float):
            return str, functools.partial(_items, args[0])
    raise TypeError(f"no command-line form for fields of type {hint!r}")


def _items(kind: type, value: str) -> tuple[Any, ...]:
    """``"a,b"`` -> ``("a", "b")`` (or numbers, for numeric fields)."""
    items = [v.strip() for v in value.split(",") if v.strip()]
    try:
        return tuple(kind(item) for item in items)
    except ValueError:
        raise SettingError("", value, f"expected comma-separated {kind.__name__} values") from None


def _pairs(value: str) -> tuple[tuple[str, int], ...]:
    """``"grasp=64,place=96"`` -> ``(("grasp", 64), ("place", 96))``."""
    pairs = []
    for item in filter(None, (v.strip() for v in value.split(","))):
        name, sep, number = item.partition("=")
        if not sep or not number.strip().lstrip("-").isdigit():
            raise SettingError("", item, "expected name=integer pairs, e.g. grasp=64")
        pairs.append((name.strip(), int(number)))
    return tuple(pairs)


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return (
            ",".join(f"{v[0]}={v[1]}" if isinstance(v, tuple) else str(v) for v in value)
            or "(none)"
        )
    if isinstance(value, Enum):
        return str(value.value)
    return str(value)


def _leaves(
    cls: type, default: Any, path: tuple[str, ...], exclude: frozenset[str]
) -> Iterator[tuple[tuple[str, ...], Field[Any], Any, Any]]:
    """``(path, field, hint, default value)`` of every leaf field, nested ones flattened; a
    class's own fields before those it inherits, so that ``--help`` opens a section with what
    the section is about (the verifier's backend and score, then the readings it shares)."""
    hints = typing.get_type_hints(cls)
    own = set(vars(cls).get("__annotations__", {}))
    for item in sorted(fields(cls), key=lambda field: field.name not in own):
        if item.name in exclude or not item.init:
            continue
        value = getattr(default, item.name) if default is not None else item.default
        hint = hints[item.name]
        inner, _ = _unwrap_optional(hint)
        if is_dataclass(inner) and isinstance(inner, type):
            yield from _leaves(inner, value, (*path, item.name), exclude)
        else:
            yield (*path, item.name), item, hint, value


def config_options(
    cls: type, *, default: Any = None, exclude: tuple[str, ...] = (), into: str = OVERRIDES
) -> Callable[[F], F]:
    """Decorate a typer command: add one option per (leaf) field of dataclass ``cls``.

    The command must take a parameter named ``overrides`` (or ``into``); it receives a nested
    dict of the options the user gave (``{"steering": {"k": 10}}``), ready for
    :func:`ups.config.with_overrides`. ``default`` is the instance whose values the help shows
    (``cls()`` when omitted); ``exclude`` names fields that get no option. A command built from
    two dataclasses (an experiment's and the execution's, say) stacks two decorators with
    different ``into`` names.
    """
    shown_default = default if default is not None else cls()
    leaves = list(_leaves(cls, shown_default, (), frozenset(exclude)))
    names = [path[-1] for path, *_ in leaves]
    duplicated = {n for n in names if names.count(n) > 1}
    if duplicated:
        raise TypeError(f"{cls.__name__}: nested fields share option names {sorted(duplicated)}")

    def decorate(command: F) -> F:
        signature = inspect.signature(command)
        # the command's own annotations are strings under `from __future__ import annotations`;
        # typer would read them in this module's namespace and lose their typer.Option metadata
        hints = typing.get_type_hints(command, include_extras=True)
        own = [
            p.replace(annotation=hints.get(p.name, p.annotation))
            for p in signature.parameters.values()
            if p.name != into
        ]
        converters: dict[str, tuple[tuple[str, ...], Callable[[Any], Any]]] = {}
        generated = []
        for path, item, hint, value in leaves:
            cli_type, convert = _cli_type(hint)
            help_text = str(item.metadata.get("help", ""))
            shown = _shown(value) if value is not MISSING else "required"
            flag = option_name(path[-1])
            info = typer.Option(
                f"{flag}/--no-{flag[2:]}" if cli_type is bool else flag,
                help=f"{help_text} (default: {shown})".strip(),
                show_default=False,
            )
            generated.append(
                inspect.Parameter(
                    path[-1],
                    inspect.Parameter.KEYWORD_ONLY,
                    default=None,
                    annotation=Annotated[cli_type | None, info],
                )
            )
            converters[path[-1]] = (path, convert)

        @functools.wraps(command)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            overrides: dict[str, Any] = {}
            given = {name: kwargs.pop(name) for name in converters if name in kwargs}
            for name, raw in given.items():
                if raw is None:
                    continue
                path, convert = converters[name]
                try:
                    value = convert(raw)
                except SettingError as error:
                    fail(option_name(name), raw, error.allowed)
                target = overrides
                for part in path[:-1]:
                    target = target.setdefault(part, {})
                target[path[-1]] = value
            with setting_errors():
                return command(*args, **kwargs, **{into: overrides})

        parameters = [*own, *generated]
        wrapper.__signature__ = signature.replace(parameters=parameters)  # type: ignore[attr-defined]
        wrapper.__annotations__ = {p.name: p.annotation for p in parameters}
        return typing.cast(F, wrapper)

    return decorate
