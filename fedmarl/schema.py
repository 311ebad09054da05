"""Typed tables: build frozen dataclasses from TOML-like mappings, and write them back as TOML.

One generic validator serves the run config, the scenarios' and learners' own config classes
and the fault tables, so every bad key or value fails the same way: a :class:`ConfigError`
that names the dotted path (``scenario.n_defenderz``) and what was expected.

Supported field types: ``bool``, ``int``, ``float`` (ints accepted), ``str``, ``Literal[...]``,
``X | None`` (``None`` is written as an absent key, so such a field must default to ``None``),
unions, ``tuple[T, ...]`` / ``tuple[A, B]`` / ``list[T]`` (stored as tuples), ``dict[str, T]``,
nested dataclasses, and ``Any``. A ``dict`` field marked ``metadata={"free": True}`` collects
the keys of the table that are not fields (``[scenario]``'s scenario keywords, for example).

Hooks a dataclass may define: ``__config_pre__(value, path) -> mapping`` (turn a shorthand such
as a preset name into a table before validation) and ``__config_dump__(self) -> value`` (the
short form to write back). ``__post_init__`` may raise ``ConfigError("field", "why")``; the
builder prefixes the path.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, Union

__all__ = ["ConfigError", "Override", "build_dataclass", "to_plain", "dumps_toml", "parse_literal"]


class ConfigError(ValueError):
    """A config key or value is wrong; ``path`` is the dotted key, ``message`` says what was expected."""

    def __init__(self, path: str, message: str):
        self.path = path
        self.message = message
        super().__init__(f"{path}: {message}" if path else message)


@dataclasses.dataclass(frozen=True)
class Override:
    """A ``--set`` value: the raw text and its TOML-literal reading (the raw text if it is none).

    The builder picks the reading the field's type wants, so ``run.name=007`` stays a string
    while ``run.seed=007`` is rejected and ``run.seed=7`` is an int.
    """

    raw: str
    parsed: Any


def parse_literal(text: str) -> Any:
    """``text`` read as a TOML value (``3``, ``1e-3``, ``true``, ``["a", "b"]``), else the text itself."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError as exc:
        if text.lstrip()[:1] in ("[", "{"):  # meant as an array or a table: taken as a string it would mislead
            raise ConfigError("", f'{text!r} is not a TOML array or table ({exc}); e.g. ["actor", "critic"]') from None
        return text


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _tname(tp: Any) -> str:
    if tp is type(None):
        return "none"
    if isinstance(tp, type):
        if dataclasses.is_dataclass(tp):
            return f"a table ({tp.__name__})"
        return {"str": "string", "int": "integer", "float": "float", "bool": "boolean (true/false)"}.get(
            tp.__name__, tp.__name__
        )
    origin = typing.get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        args = typing.get_args(tp)
        inner = _tname(args[0]) if args else "values"
        return f"a list of {inner}"
    if origin is dict:
        return "a table"
    if origin in (Union, types.UnionType):
        return " or ".join(_tname(a) for a in typing.get_args(tp))
    return str(tp)


def _got(v: Any) -> str:
    text = repr(v)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({type(v).__name__})"


_HINTS: dict[type, dict[str, Any]] = {}


def _hints(cls: type) -> dict[str, Any]:
    h = _HINTS.get(cls)
    if h is None:
        h = _HINTS[cls] = typing.get_type_hints(cls)
    return h


def _free_field(cls: type) -> str | None:
    for f in dataclasses.fields(cls):
        if f.metadata.get("free"):
            return f.name
    return None


def build_dataclass(cls: type, mapping: Any, path: str = "") -> Any:
    """Build ``cls`` (a dataclass) from ``mapping``, validating every key and value.

    Args:
        cls: the dataclass to build (frozen, keyword-only is the convention).
        mapping: a dict as read from TOML (values may be :class:`Override` from ``--set``).
        path: the dotted path of the table, used in error messages (``"scenario"``).

    Raises:
        ConfigError: naming ``path.key`` and what was expected.
    """
    pre = getattr(cls, "__config_pre__", None)
    if pre is not None:
        mapping = pre(mapping.parsed if isinstance(mapping, Override) else mapping, path)
    if isinstance(mapping, Override):
        mapping = mapping.parsed
    if not isinstance(mapping, Mapping):
        raise ConfigError(path, f"expected a table ({cls.__name__}), got {_got(mapping)}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _hints(cls)
    free = _free_field(cls)
    kwargs: dict[str, Any] = {}
    extra: dict[str, Any] = {}
    for key, value in mapping.items():
        if not isinstance(key, str):
            raise ConfigError(path, f"keys must be strings, got {_got(key)}")
        if key in fields and key != free:
            kwargs[key] = coerce(hints[key], value, _join(path, key))
        elif free is not None:
            extra[key] = _unwrap(value)
        else:
            known = sorted(k for k in fields)
            close = difflib.get_close_matches(key, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(_join(path, key), f"unknown key{hint}; expected one of: {', '.join(known)}")
    if free is not None:
        kwargs[free] = extra
    for name, f in fields.items():
        if name not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(_join(path, name), f"missing required key ({_tname(hints[name])})")
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise ConfigError(_join(path, e.path) if e.path else path, e.message) from None
    except (TypeError, ValueError) as e:
        raise ConfigError(path, str(e)) from None


def _unwrap(v: Any) -> Any:
    if isinstance(v, Override):
        return v.parsed
    if isinstance(v, dict):
        return {k: _unwrap(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_unwrap(x) for x in v]
    return v


def coerce(tp: Any, v: Any, path: str) -> Any:
    """``v`` checked (and mildly converted: int → float, list → tuple) against type ``tp``."""
    if tp is Any or tp is object:
        return _unwrap(v)
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return _coerce_union(tp, v, path)
    if isinstance(v, Override):
        v = _pick_reading(tp, v)
    if origin is Literal:
        allowed = typing.get_args(tp)
        if any(v == a and type(v) is type(a) for a in allowed):
            return v
        raise ConfigError(path, f"expected {_tname(tp)}, got {_got(v)}")
    if tp is bool:
        if isinstance(v, bool):
            return v
    elif tp is int:
        if isinstance(v, int) and not isinstance(v, bool):
            return v
    elif tp is float:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    elif tp is str:
        if isinstance(v, str):
            return v
    elif origin in (tuple, list):
        if isinstance(v, (list, tuple)):
            args = typing.get_args(tp)
            if origin is tuple and args and (len(args) != 2 or args[1] is not Ellipsis):
                if len(v) != len(args):
                    raise ConfigError(path, f"expected a list of {len(args)} values, got {_got(v)}")
                return tuple(coerce(a, x, _join(path, i)) for i, (a, x) in enumerate(zip(args, v)))
            inner = args[0] if args else Any
            return tuple(coerce(inner, x, _join(path, i)) for i, x in enumerate(v))
    elif origin is dict or tp is dict:
        if isinstance(v, Mapping):
            args = typing.get_args(tp)
            inner = args[1] if len(args) == 2 else Any
            out = {}
            for k, x in v.items():
                if not isinstance(k, str):
                    raise ConfigError(path, f"keys must be strings, got {_got(k)}")
                out[k] = coerce(inner, x, _join(path, k))
            return out
    elif dataclasses.is_dataclass(tp):
        return build_dataclass(tp, v, path)
    else:
        raise ConfigError(path, f"unsupported field type {tp!r}")
    raise ConfigError(path, f"expected {_tname(tp)}, got {_got(v)}")


def _pick_reading(tp: Any, ov: Override) -> Any:
    """The reading of a ``--set`` value that type ``tp`` wants."""
    p = ov.parsed
    origin = typing.get_origin(tp)
    if tp is str and not isinstance(p, str):
        return ov.raw
    if origin is Literal and p not in typing.get_args(tp) and ov.raw in typing.get_args(tp):
        return ov.raw
    if tp is float and isinstance(p, str):
        try:
            return float(ov.raw)
        except ValueError:
            return p
    if origin in (tuple, list) and isinstance(p, str):
        # `--set fed.params=actor,critic` without TOML brackets and quotes.
        return [parse_literal(x.strip()) if x.strip() else x for x in ov.raw.split(",")]
    return p


def _coerce_union(tp: Any, v: Any, path: str) -> Any:
    args = typing.get_args(tp)
    raw = v.parsed if isinstance(v, Override) else v
    if raw is None or (isinstance(v, Override) and v.raw.strip().lower() in ("none", "null")):
        if type(None) in args:
            return None
    # A table goes to the dataclass arm, so its own error (the inner path) is reported.
    if isinstance(raw, Mapping):
        for a in args:
            if dataclasses.is_dataclass(a):
                return build_dataclass(a, raw, path)
    errors = []
    for a in args:
        if a is type(None):
            continue
        try:
            return coerce(a, v, path)
        except ConfigError as e:
            errors.append(e)
    if len(errors) == 1:
        raise errors[0]
    raise ConfigError(path, f"expected {_tname(tp)}, got {_got(raw)}")


# --------------------------------------------------------------------------- writing TOML


def to_plain(obj: Any) -> Any:
    """A dataclass as nested dicts/lists of TOML values (``None`` fields left out, free keys inlined)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        dump = getattr(obj, "__config_dump__", None)
        if dump is not None:
            return to_plain(dump())
        out: dict[str, Any] = {}
        free = _free_field(type(obj))
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name == free:
                for k, x in value.items():
                    out[k] = to_plain(x)
            elif value is not None:
                out[f.name] = to_plain(value)
        return out
    if isinstance(obj, Mapping):
        return {k: to_plain(x) for k, x in obj.items() if x is not None}
    if isinstance(obj, (list, tuple)):
        return [to_plain(x) for x in obj]
    return obj


_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _toml_string(s: str) -> str:
    # JSON escapes are TOML escapes, but JSON leaves DEL (0x7f) raw, which TOML forbids.
    return json.dumps(s, ensure_ascii=False).replace("\x7f", "\\u007f")


def _key(k: str) -> str:
    return k if _BARE.match(k) else _toml_string(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML: {v!r}")


def _is_table_list(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dumps_toml(data: Mapping[str, Any], _prefix: str = "") -> str:
    """Nested dicts as TOML text: scalars first, then sub-tables, then arrays of tables."""
    lines: list[str] = []
    scalars = [(k, v) for k, v in data.items() if not isinstance(v, dict) and not _is_table_list(v)]
    tables = [(k, v) for k, v in data.items() if isinstance(v, dict)]
    arrays = [(k, v) for k, v in data.items() if _is_table_list(v)]
    for k, v in scalars:
        lines.append(f"{_key(k)} = {_value(v)}")
    for k, v in tables:
        name = f"{_prefix}{_key(k)}"
        body = dumps_toml(v, name + ".")
        lines.append("")
        lines.append(f"[{name}]")
        if body:
            lines.append(body)
    for k, v in arrays:
        name = f"{_prefix}{_key(k)}"
        for item in v:
            lines.append("")
            lines.append(f"[[{name}]]")
            body = dumps_toml(item, name + ".")
            if body:
                lines.append(body)
    return "\n".join(lines).strip("\n")
