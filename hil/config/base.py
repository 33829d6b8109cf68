"""Typed, validated TOML configuration: one clear line per mistake, exit code 2, never a traceback.

Every program's configuration is a tree of `ConfigModel`s (pydantic, unknown keys forbidden). `load_toml`
turns the first validation error into `ConfigError("file: [section] key: problem")`; the command-line
entry points catch it through `exit_on_config_error` and exit with status 2.
"""

from __future__ import annotations

import functools
import sys
import tomllib
import types
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator

M = TypeVar("M", bound=BaseModel)
EXIT_CONFIG = 2


def _leaves(annotation: Any) -> set[Any]:
    """The scalar types (and Literal values) a field annotation accepts, through Annotated and unions."""
    origin = get_origin(annotation)
    if origin is Annotated:
        return _leaves(get_args(annotation)[0])
    if origin in (Union, types.UnionType):
        return set().union(*(_leaves(a) for a in get_args(annotation)))
    if origin is Literal:
        return set(get_args(annotation))
    return {annotation}


@functools.cache
def _bools_taken(model: type[BaseModel], name: str) -> tuple[bool, ...] | None:
    """The booleans a numeric field takes (its Literal values, e.g. `false` for "not judged"), or None when
    the field is not numeric or takes any boolean."""
    leaves = _leaves(model.model_fields[name].annotation)
    if bool in leaves or not leaves & {int, float}:
        return None
    return tuple(v for v in leaves if v is True or v is False)


class ConfigModel(BaseModel):
    """Base of every configuration section: strict keys, immutable once validated."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_for_a_number(cls, v: object, info: ValidationInfo) -> object:
        """`true`/`false` where a number belongs is a mistake, not 1/0 (pydantic's lax mode would take it:
        `max_rejected = false` meant "do not judge" and became "no rejection allowed")."""
        if isinstance(v, bool) and info.field_name is not None:
            taken = _bools_taken(cls, info.field_name)
            if taken is not None and v not in taken:
                raise ValueError(
                    "expected a number, not a boolean" + (" (false: not judged)" if taken else "")
                )
        return v


class ConfigError(Exception):
    """A configuration that cannot be used; the message is the one line shown to the user."""


def _path(loc: tuple[int | str, ...]) -> list[str]:
    """Key names with list indices attached as in TOML's arrays of tables: ('faults', 0) -> ['faults[0]']."""
    parts: list[str] = []
    for k in loc:
        if isinstance(k, int) and parts:
            parts[-1] += f"[{k}]"
        else:
            parts.append(str(k))
    return parts


def _location(loc: tuple[int | str, ...], section: bool = False) -> str:
    """`[section] key 'name'`, or `[section]` alone for a problem of a whole table (a cross-field check)."""
    parts = _path(loc)
    if not parts:
        return "(top level)"
    if section:
        return f"[{'.'.join(parts)}]"
    if len(parts) == 1:
        return f"key '{parts[0]}'"
    return f"[{'.'.join(parts[:-1])}] key '{parts[-1]}'"


def _problem(err: Mapping[str, Any]) -> str:
    kind = str(err.get("type", ""))
    given = err.get("input")
    if kind == "missing":
        return "missing (required)"
    if kind == "extra_forbidden":
        return "unknown key (not part of this configuration; check the spelling)"
    msg = str(err.get("msg", "invalid"))
    msg = msg.removeprefix("Value error, ")
    if kind in {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}:
        return f"out of range: {given!r} ({msg.lower()})"
    if kind.endswith("_type") or kind.endswith("_parsing") or kind in {"tuple_type", "list_type"}:
        return f"wrong type: {given!r} ({msg.lower()})"
    return f"{msg} (got {given!r})" if given is not None and not isinstance(given, dict) else msg


def format_validation_error(source: str, exc: ValidationError) -> str:
    """The first error of `exc` as one line naming the file, the key and the problem."""
    errors = exc.errors()
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    section = first.get("type") == "value_error" and isinstance(first.get("input"), dict)
    return f"{source}: {_location(tuple(first['loc']), section)}: {_problem(first)}{more}"


def parse_config(model: type[M], data: Mapping[str, Any], source: str) -> M:
    """Validate already-parsed data (e.g. a section of a scenario file) against `model`."""
    try:
        return model.model_validate(dict(data))
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None


def read_toml(path: str | Path) -> dict[str, Any]:
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{p}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected a TOML file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None


def load_toml(model: type[M], path: str | Path) -> M:
    """Read and validate one TOML file."""
    return parse_config(model, read_toml(path), str(path))


F = TypeVar("F", bound=Callable[..., Any])


def exit_on_config_error(fn: F) -> F:
    """Decorate a `main()` so a `ConfigError` prints its one line to stderr and exits with status 2."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except ConfigError as exc:
            print(f"config error: {exc}", file=sys.stderr)
            sys.exit(EXIT_CONFIG)

    return wrapper  # type: ignore[return-value]
