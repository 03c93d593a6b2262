"""Typed configurations: validation that names the setting, and overrides from JSON.

Every configuration of the project is a frozen dataclass that checks itself when it is built,
so a bad value is reported before any expensive work starts, as one line naming the setting,
the value and what is allowed (:class:`SettingError`). The command line derives its options
from the same dataclasses (:mod:`ups.cli.options`) and maps a setting's name back to its option.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import fields, is_dataclass, replace
from typing import Any, TypeVar

T = TypeVar("T")


class SettingError(ValueError):
    """A configuration value is out of range; ``setting`` is the dataclass field's name."""

    def __init__(self, setting: str, value: Any, allowed: str) -> None:
        super().__init__(f"{setting} = {value!r}: {allowed}")
        self.setting = setting
        self.value = value
        self.allowed = allowed


def at_least(setting: str, value: int | float, minimum: int | float) -> None:
    if not value >= minimum:
        raise SettingError(setting, value, f"must be at least {minimum}")


def open_unit(setting: str, value: float) -> None:
    """``0 < value < 1`` (an error budget, a rate that may be neither never nor always)."""
    if not 0.0 < value < 1.0:
        raise SettingError(setting, value, "must be strictly between 0 and 1")


def one_of(setting: str, value: Any, choices: Collection[Any]) -> None:
    if value not in choices:
        raise SettingError(setting, value, f"must be one of {', '.join(map(str, choices))}")


def all_of(setting: str, values: Collection[Any], choices: Collection[Any]) -> None:
    unknown = [v for v in values if v not in choices]
    if unknown or not values:
        raise SettingError(
            setting,
            ",".join(map(str, values)),
            f"must be a non-empty list of {', '.join(map(str, choices))}",
        )


def with_overrides(config: T, overrides: Mapping[str, Any]) -> T:
    """A copy of the dataclass ``config`` with (nested) fields replaced from a JSON mapping.

    Unknown field names raise, naming the valid ones, so a typo in a config file is not
    silently ignored; lists become tuples where the default is a tuple.
    """
    if not is_dataclass(config) or isinstance(config, type):
        raise TypeError(f"with_overrides needs a dataclass instance, got {type(config).__name__}")
    known = {f.name for f in fields(config)}
    changes: dict[str, Any] = {}
    for name, value in overrides.items():
        if name not in known:
            raise KeyError(
                f"{type(config).__name__} has no field '{name}' (fields: {', '.join(known)})"
            )
        current = getattr(config, name)
        if is_dataclass(current) and isinstance(value, Mapping):
            changes[name] = with_overrides(current, value)
        elif isinstance(current, tuple) and isinstance(value, list):
            changes[name] = tuple(value)
        else:
            changes[name] = value
    return replace(config, **changes)
