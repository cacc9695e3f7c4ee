"""Typed construction of spec dataclasses from plain dicts (TOML), with clear errors.

Every problem is reported as a :class:`SpecError` naming the dotted key, what was given and
what is allowed, before anything runs.
"""
from __future__ import annotations

import dataclasses
import difflib
import numbers
import types
import typing
from typing import Any, get_args, get_origin, get_type_hints


class SpecError(ValueError):
    """A program or spec value that cannot be run: the message names the key and the allowed range."""


def _type_name(tp) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp, key: str):
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except SpecError as exc:
                errors.append(str(exc))
        raise SpecError(errors[0] if errors else f"{key}: bad value {value!r}")
    if origin is typing.Literal:
        allowed = get_args(tp)
        if value not in allowed:
            raise SpecError(f"{key}: {value!r} is not one of {', '.join(map(repr, allowed))}")
        return value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise SpecError(f"{key}: expected a list, got {type(value).__name__} {value!r}")
        (inner, *rest) = get_args(tp) or (Any,)
        out = [_coerce(v, inner, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise SpecError(f"{key}: expected a table of {tp.__name__} settings, got {value!r}")
        return build(tp, value, key)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SpecError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise SpecError(f"{key}: expected an integer, got {type(value).__name__} {value!r}")
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise SpecError(f"{key}: expected true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise SpecError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
        return value
    if tp is Any:
        return value
    if tp is dict or origin is dict:
        if not isinstance(value, dict):
            raise SpecError(f"{key}: expected a table, got {value!r}")
        return dict(value)
    raise SpecError(f"{key}: unsupported type {_type_name(tp)}")


def unknown_key_error(key: str, name: str, allowed) -> SpecError:
    close = difflib.get_close_matches(name, list(allowed), n=1, cutoff=0.6)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    return SpecError(f"{key}: unknown key '{name}'{hint}; allowed keys: {', '.join(sorted(allowed))}")


def build(cls, data: dict, prefix: str = ""):
    """Instantiate dataclass ``cls`` from ``data``, checking keys and types, then ``validate()``."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in fields:
            raise unknown_key_error(prefix or cls.__name__, name, fields)
        kwargs[name] = _coerce(value, hints[name], key)
    try:
        obj = cls(**kwargs)
    except TypeError as exc:
        raise SpecError(f"{prefix or cls.__name__}: {exc}") from None
    if hasattr(obj, "validate"):
        obj.validate(prefix)
    return obj


def _num(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def check_range(key: str, value, lo=None, hi=None, lo_open=False, hi_open=False, unit: str = "",
                hint: str = "") -> None:
    """Raise SpecError unless lo (<|≤) value (<|≤) hi (``hint`` is appended, e.g. the expected unit).

    Also refuses non-numbers, so that specs built in Python (not from TOML) get the same message.
    """
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SpecError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    if value != value:
        raise SpecError(f"{key}: expected a number, got NaN")
    bad = (lo is not None and (value <= lo if lo_open else value < lo)) or \
          (hi is not None and (value >= hi if hi_open else value > hi))
    if bad:
        lo_s = "" if lo is None else f"{_num(lo)}{' <' if lo_open else ' ≤'} "
        hi_s = "" if hi is None else f" {'<' if hi_open else '≤'} {_num(hi)}"
        raise SpecError(f"{key} = {value}{unit} is out of range: allowed {lo_s}{key.split('.')[-1]}{hi_s}"
                        + (f" ({hint})" if hint else ""))


def to_dict(obj) -> Any:
    """Dataclass → plain dict (JSON-able), recursively."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)
                if not (f.metadata.get("omit_if_default") and getattr(obj, f.name) == f.default)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj
