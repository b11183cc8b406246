"""TOML specs loaded into frozen dataclasses, validated at load time.

A spec class is a frozen dataclass whose fields carry their checks in ``metadata``::

    @dataclass(frozen=True)
    class Run:
        learning_rate: float = field(default=1e-3, metadata={"positive": True, "doc": "Adam step size"})

``load_spec(Run, path, table="run")`` reads the file, rejects unknown and missing keys, checks types,
positivity, ranges (``min``/``max``) and choices, and names the file, the key and what was expected.
Nested dataclass fields load from sub-tables; ``tuple[...]`` fields from arrays.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from hctrl_sumo.errors import SpecError
from hctrl_sumo.fileio import check_input

T = TypeVar("T")


def read_toml(path: str | Path, error: type[Exception] = SpecError) -> dict[str, Any]:
    """Read a TOML file, turning a missing, unreadable or malformed file into ``error`` naming the file."""
    p = check_input(path, error)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{p}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise error(f"{p}: not valid TOML (not UTF-8 text)") from None
    except ValueError as exc:  # tomllib parses integers with int(), which refuses more than 4300 digits
        raise error(f"{p}: not valid TOML ({exc})") from None
    except RecursionError:  # tomllib recurses once per level of nested arrays and inline tables
        raise error(f"{p}: not valid TOML (arrays or inline tables nested too deeply)") from None


def _check_scalar(value: Any, tp: Any, where: str, error: type[Exception]) -> Any:
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise error(f"{where}: expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:
            raise error(f"{where}: expected a finite number, got an integer too large for a float") from None
        if not math.isfinite(value):
            raise error(f"{where}: expected a finite number, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise error(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise error(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise error(f"{where}: expected a string, got {value!r}")
        return value
    raise TypeError(f"unsupported spec field type {tp!r}")


def _convert(value: Any, tp: Any, where: str, error: type[Exception]) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(value, args[0], where, error)
    if origin is tuple:
        if not isinstance(value, list):
            raise error(f"{where}: expected an array, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]", error) for i, v in enumerate(value))
        if len(value) != len(args):
            raise error(f"{where}: expected an array of {len(args)} values, got {len(value)}")
        return tuple(_convert(v, a, f"{where}[{i}]", error) for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise error(f"{where}: expected a table, got {value!r}")
        return from_dict(tp, value, where, error)
    return _check_scalar(value, tp, where, error)


def _validate(value: Any, meta: typing.Mapping[str, Any], where: str, error: type[Exception]) -> None:
    if value is None:  # an optional key left unset
        return
    items = value if isinstance(value, tuple) else (value,)
    for v in items:
        if meta.get("positive") and not v > 0:
            raise error(f"{where}: expected a positive value, got {v!r}")
        if meta.get("non_negative") and not v >= 0:
            raise error(f"{where}: expected a value >= 0, got {v!r}")
        if "min" in meta and v < meta["min"]:
            raise error(f"{where}: expected a value >= {meta['min']}, got {v!r}")
        if "max" in meta and v > meta["max"]:
            raise error(f"{where}: expected a value <= {meta['max']}, got {v!r}")
        if "choices" in meta and v not in meta["choices"]:
            raise error(f"{where}: expected one of {', '.join(map(str, meta['choices']))}, got {v!r}")
    if meta.get("non_empty") and isinstance(value, tuple) and not value:
        raise error(f"{where}: expected at least one value")


def from_dict(cls: type[T], data: dict[str, Any], where: str, error: type[Exception] = SpecError) -> T:
    """Build dataclass ``cls`` from ``data``; ``where`` prefixes every message (file and table)."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise error(f"{where}: unknown key {unknown[0]!r} (expected one of: {', '.join(fields)})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{where}.{name}" if where else name
        if name not in data:
            no_default = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
            if no_default:
                raise error(f"{key}: missing required key")
            continue
        value = _convert(data[name], hints[name], key, error)
        _validate(value, f.metadata, key, error)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise error(f"{where}: {exc}") from None


def load_spec(cls: type[T], path: str | Path, table: str | None = None, error: type[Exception] = SpecError) -> T:
    """Load ``cls`` from the TOML file ``path`` (from its ``[table]`` when given)."""
    data = read_toml(path, error)
    where = str(path)
    if table is not None:
        if table not in data or not isinstance(data[table], dict):
            raise error(f"{path}: missing table [{table}]")
        extra = sorted(set(data) - {table})
        if extra:
            raise error(f"{path}: unknown key {extra[0]!r} (expected only [{table}])")
        data = data[table]
        where = f"{path}: {table}"
    return from_dict(cls, data, where, error)
