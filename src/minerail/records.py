"""Frozen, validated parameter records built from TOML-like mappings.

Every record is a frozen dataclass whose fields carry their allowed range in ``metadata``
(declared with :func:`param`). :func:`build` turns a mapping into a record, rejecting unknown
keys by name and out-of-range values with one sentence naming field, value and allowed range.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

from minerail.errors import ConfigError

R = TypeVar("R")


def param(
    default: Any,
    lo: float | None = None,
    hi: float | None = None,
    doc: str = "",
    choices: tuple[Any, ...] | None = None,
    lo_open: bool = False,
) -> Any:
    """A record field with an allowed range ``[lo, hi]`` (``(lo, hi]`` if ``lo_open``)."""
    nan_ok = isinstance(default, float) and math.isnan(default)  # NaN means "derive it"
    meta = {"lo": lo, "hi": hi, "doc": doc, "choices": choices, "lo_open": lo_open,
            "nan_ok": nan_ok}
    if isinstance(default, list | dict):
        return dataclasses.field(default_factory=lambda: type(default)(default), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _range_text(meta: Mapping[str, Any]) -> str:
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    if lo is not None and hi is not None:
        return f"{left}{lo:g}, {hi:g}]"
    if lo is not None:
        return f">{'' if meta.get('lo_open') else '='} {lo:g}"
    if hi is not None:
        return f"<= {hi:g}"
    return "any finite number"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 40 else text[:30] + f"... ({len(text)} characters)"


def check_value(where: str, value: Any, meta: Mapping[str, Any], kind: type) -> Any:
    """Validate one value against its field's type and range; return it converted."""
    choices = meta.get("choices")
    if choices is not None:
        if value not in choices:
            allowed = ", ".join(repr(c) for c in choices)
            raise ConfigError(f"{where} = {_short(value)} is not allowed; choose one of {allowed}.")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {_short(value)} must be true or false.")
        return value
    if kind in (int, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where} = {_short(value)} must be a number.")
        if isinstance(value, float):
            if meta.get("nan_ok") and math.isnan(value) and kind is float:
                return value
            if not math.isfinite(value):
                raise ConfigError(f"{where} = {_short(value)} must be finite, in "
                                  f"{_range_text(meta)}.")
            if kind is int and not value.is_integer():
                raise ConfigError(f"{where} = {_short(value)} must be a whole number, in "
                                  f"{_range_text(meta)}.")
        elif kind is float and abs(value) > 1e308:
            raise ConfigError(f"{where} = {_short(value)} must be finite, in {_range_text(meta)}.")
        value = kind(value)
        lo, hi = meta.get("lo"), meta.get("hi")
        bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
        bad_hi = hi is not None and value > hi
        if bad_lo or bad_hi:
            raise ConfigError(f"{where} = {_short(value)} is out of range; allowed "
                              f"{_range_text(meta)}.")
        return value
    if kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {_short(value)} must be a string.")
        return value
    return value


def _base_kind(tp: Any) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return _base_kind(args[0]) if len(args) == 1 else object
    return tp


def build(cls: type[R], mapping: Mapping[str, Any] | None, where: str) -> R:
    """Build record ``cls`` from ``mapping``; unknown keys and bad values raise ConfigError."""
    mapping = dict(mapping or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(mapping) - set(fields))
    if unknown:
        allowed = ", ".join(sorted(fields))
        raise ConfigError(
            f"unknown key {where}.{unknown[0]}; allowed keys in [{where}] are: {allowed}."
        )
    kwargs: dict[str, Any] = {}
    for name, value in mapping.items():
        f = fields[name]
        kind = _base_kind(hints[name])
        sub = f"{where}.{name}"
        if isinstance(kind, type) and dataclasses.is_dataclass(kind):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{sub} must be a table of keys.")
            kwargs[name] = build(kind, value, sub)
        elif value is None and kind is not object:
            raise ConfigError(f"{sub} must not be empty.")
        else:
            kwargs[name] = check_value(sub, value, f.metadata, kind)
    record = cls(**kwargs)
    post = getattr(record, "validate", None)
    if post is not None:
        post(where)
    return record


def to_dict(record: Any) -> dict[str, Any]:
    """Plain nested dict of a record (for manifests and ``config show``)."""
    return dataclasses.asdict(record)
