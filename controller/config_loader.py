"""Typed TOML loading: a table becomes a frozen dataclass, or a ``ConfigError`` says why not.

Every error names the file, the dotted key and what was expected. Supported field
types: ``bool``, ``int``, ``float``, ``str``, ``Path``, ``Enum`` subclasses, ``Literal``,
``tuple[T, ...]``, ``tuple[T1, T2]``, ``dict[str, T]``, ``T | None`` and nested
dataclasses. Ranges come from field metadata: ``field(metadata={"min": 0, "max": 10})``
(``"gt"``/``"lt"`` for open bounds). A dataclass's ``__post_init__`` may raise
``ValueError``; its message becomes the expected-text of the error.
"""

from __future__ import annotations

import dataclasses
import enum
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

from common.errors import ConfigError

T = TypeVar("T")


def read_toml(path: Path) -> dict[str, Any]:
    """Read one TOML file; unreadable or malformed files raise ``ConfigError``."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(str(path), "", "file not found") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:  # ValueError: a NUL in the path
        raise ConfigError(str(path), "", f"cannot read file ({exc.__class__.__name__})") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), "", f"not valid TOML: {exc}") from None


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    if tp is Path:
        return "a path string"
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "one of " + ", ".join(repr(m.value) for m in tp)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        return "a list"
    if origin in (dict, Mapping):
        return "a table"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return str(tp)


def _check_range(value: float, meta: Mapping[str, Any], file: str, key: str) -> None:
    lo, hi = meta.get("min"), meta.get("max")
    gt, lt = meta.get("gt"), meta.get("lt")
    unit = meta.get("unit", "")
    suffix = f" {unit}" if unit else ""
    if lo is not None and value < lo:
        raise ConfigError(file, key, f"expected ≥ {lo}{suffix}, got {value}")
    if hi is not None and value > hi:
        raise ConfigError(file, key, f"expected ≤ {hi}{suffix}, got {value}")
    if gt is not None and value <= gt:
        raise ConfigError(file, key, f"expected > {gt}{suffix}, got {value}")
    if lt is not None and value >= lt:
        raise ConfigError(file, key, f"expected < {lt}{suffix}, got {value}")


def convert(tp: Any, value: Any, file: str, key: str, meta: Mapping[str, Any] | None = None) -> Any:
    """Convert a TOML value to ``tp`` or raise ``ConfigError`` naming ``file`` and ``key``."""
    meta = meta or {}
    origin = get_origin(tp)
    args = get_args(tp)
    got = f"got {value!r}" if not isinstance(value, dict) else "got a table"

    if origin in (typing.Union, types.UnionType):
        non_none = [a for a in args if a is not type(None)]
        if value is None and len(non_none) < len(args):
            return None
        errors = []
        for a in non_none:
            try:
                return convert(a, value, file, key, meta)
            except ConfigError as exc:
                errors.append(exc.expected)
        raise ConfigError(file, key, " or ".join(errors))
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(file, key, f"expected true or false, {got}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(file, key, f"expected an integer, {got}")
        _check_range(value, meta, file, key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(file, key, f"expected a number, {got}")
        _check_range(float(value), meta, file, key)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(file, key, f"expected a string, {got}")
        return value
    if tp is Path:
        if not isinstance(value, str) or not value or "\x00" in value:
            raise ConfigError(file, key, f"expected a path string (not empty, no NUL), {got}")
        return Path(value)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value)
        except ValueError:
            raise ConfigError(file, key, f"expected {_type_name(tp)}, {got}") from None
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(file, key, f"expected {_type_name(tp)}, {got}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ConfigError(file, key, f"expected a list, {got}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(
                convert(args[0], v, file, f"{key}[{i}]", meta) for i, v in enumerate(value)
            )
        if len(value) != len(args):
            raise ConfigError(file, key, f"expected a list of {len(args)} values, got {len(value)}")
        return tuple(
            convert(a, v, file, f"{key}[{i}]", meta)
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin in (dict, Mapping):
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a table, {got}")
        key_tp, val_tp = args
        out = {}
        for k, v in value.items():
            ck = convert(key_tp, k, file, f"{key}.{k}")
            out[ck] = convert(val_tp, v, file, f"{key}.{k}", meta)
        return types.MappingProxyType(out)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        if not isinstance(value, dict):
            raise ConfigError(file, key, f"expected a table, {got}")
        return load_dataclass(tp, value, file, key)
    raise ConfigError(file, key, f"unsupported config type {tp!r}")


def load_dataclass(cls: type[T], data: Mapping[str, Any], file: str, prefix: str = "") -> T:
    """Build ``cls`` from a TOML table: unknown keys, missing keys and bad values are errors."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
    dotted = (prefix + ".") if prefix else ""
    unknown = sorted(set(data) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ConfigError(file, dotted + unknown[0], f"unknown key (allowed here: {allowed})")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = dotted + name
        if name not in data:
            has_default = (
                f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING
            )
            if has_default:
                continue
            raise ConfigError(file, key, f"missing key, expected {_type_name(hints[name])}")
        kwargs[name] = convert(hints[name], data[name], file, key, f.metadata)
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise ConfigError(file, prefix or "(top level)", str(exc)) from None
