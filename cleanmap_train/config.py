"""Typed configs: strict dataclass <-> dict/YAML conversion and dotted ``key=value`` overrides.

Every component (vision tower, projector, LLM + LoRA, data, optimisation, scoring, fusion) has
one dataclass config. :func:`from_dict` builds it from plain data and fails on an unknown key
or a wrong type with an error that names the dotted key (and the file, when one is given).

A YAML file is untrusted input: :func:`parse_yaml`, the one reader of every YAML the package
loads (recipes, configs, architecture files, overrides), refuses anchors and aliases, since
1 KB of nested aliases expands to gigabytes, and an error quotes at most :data:`QUOTE_LIMIT`
characters of a value (:func:`quote`).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from pathlib import Path
from typing import Any, TypeVar, Union

import yaml

from . import atomic

T = TypeVar("T")


#: The most characters of a value that a config error quotes.
QUOTE_LIMIT = 300


class ConfigError(ValueError):
    """A config value or key is wrong; the message names the dotted key and the source."""


def quote(value: Any, limit: int = QUOTE_LIMIT) -> str:
    """``repr(value)``, cut to ``limit`` characters: an error names a value, it does not print a file."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


class _AliasRefused(yaml.YAMLError):
    def __init__(self, mark):
        super().__init__()
        self.line = mark.line + 1


class _NoAliasLoader(yaml.SafeLoader):
    """``yaml.safe_load``'s loader that refuses anchors and aliases (``&name``, ``*name``, ``<<:``)."""

    def compose_node(self, parent, index):
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent) or getattr(event, "anchor", None) is not None:
            raise _AliasRefused(event.start_mark)
        return super().compose_node(parent, index)


def parse_yaml(text: str, where: str) -> Any:
    """``text`` parsed as YAML (safe types only, no anchors or aliases); ``ConfigError`` naming
    ``where`` (and the line) otherwise."""
    loader = _NoAliasLoader(text)
    try:
        return loader.get_single_data()
    except _AliasRefused as e:
        raise ConfigError(f"{where}: line {e.line}: YAML anchors and aliases (&name, *name) are not read; "
                          "write the value out") from None
    except yaml.YAMLError as e:
        # one line: the problem and where it is (PyYAML's own text spans lines, with a caret drawing)
        mark, problem = getattr(e, "problem_mark", None), getattr(e, "problem", None)
        if problem:
            message = (f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else "") + problem
            if getattr(e, "context", None):
                message += f" ({e.context})"
        else:
            message = " ".join(str(e).split())
        if len(message) > QUOTE_LIMIT:
            message = f"{message[:QUOTE_LIMIT]}... ({len(message)} characters)"
        raise ConfigError(f"{where}: not valid YAML: {message}") from None
    finally:
        loader.dispose()


def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if isinstance(value, float) and not math.isfinite(value):  # YAML's .nan, .inf: range checks let NaN by
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(value, arg, where)
            except ConfigError:
                continue  # try the union's next member
        raise ConfigError(f"{where}: {quote(value)} does not match {_type_name(tp)}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {quote(value)} is not one of {list(args)}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping for {tp.__name__}, got {type(value).__name__}")
        return from_dict(tp, value, _prefix=where)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {quote(value)}")
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if origin is tuple and args:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} items, got {len(value)}")
            return tuple(_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True)))
        item = args[0] if args else Any
        out = [_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a mapping, got {type(value).__name__}")
        kt, vt = args if args else (Any, Any)
        return {_convert(k, kt, f"{where}.{k}"): _convert(v, vt, f"{where}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {type(value).__name__} {quote(value)}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {type(value).__name__} {quote(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {type(value).__name__} {quote(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {type(value).__name__} {quote(value)}")
        return value
    if tp is Path:
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"{where}: expected a path, got {type(value).__name__} {quote(value)}")
        return Path(value)
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {tp.__name__}, got {type(value).__name__} {quote(value)}")
    return value


def from_dict(cls: type[T], data: dict, *, source: str | None = None, _prefix: str = "") -> T:
    """Build dataclass ``cls`` from ``data`` strictly (unknown keys and wrong types are errors)."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    try:
        for key, value in data.items():
            where = f"{_prefix}.{key}" if _prefix else str(key)
            if key not in fields:
                raise ConfigError(f"{where}: unknown key (known: {', '.join(fields)})")
            kwargs[key] = _convert(value, hints[key], where)
        missing = [n for n, f in fields.items()
                   if n not in kwargs and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ConfigError(f"{_prefix + '.' if _prefix else ''}{missing[0]}: required key is missing")
        obj = cls(**kwargs)
    except ConfigError as e:
        if source and not _prefix:
            raise ConfigError(f"{source}: {e}") from None
        raise
    except (TypeError, ValueError) as e:  # raised by a dataclass __post_init__ check
        raise ConfigError(f"{source + ': ' if source and not _prefix else ''}{_prefix or cls.__name__}: {e}") from None
    return obj


def to_dict(obj) -> dict:
    """Plain-data form of a config dataclass (paths as strings, tuples as lists)."""

    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        return v

    return plain(obj)


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"optim.lr=3e-4"`` -> (["optim", "lr"], 3e-4); the value is parsed as YAML."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise ConfigError(f"override {quote(text)}: expected dotted.key=value")
    return key.strip().split("."), parse_yaml(raw, f"override {quote(text)}") if raw.strip() else ""


def apply_overrides(data: dict, overrides: list[str]) -> dict:
    """Set dotted keys in a nested dict (a copy); the typed build later validates them.

    Creates missing intermediate mappings, so an unknown top-level key is still reported by
    :func:`from_dict` with its dotted name.
    """
    import copy

    out = copy.deepcopy(data)
    for text in overrides:
        path, value = parse_override(text)
        node = out
        for i, part in enumerate(path[:-1]):
            nxt = node.get(part)
            if nxt is None:
                nxt = node[part] = {}
            if not isinstance(nxt, dict):
                raise ConfigError(f"override {quote(text)}: {'.'.join(path[: i + 1])} is not a mapping")
            node = nxt
        node[path[-1]] = value
    return out


def read_json(path: str | Path, error: type[Exception] = ValueError) -> Any:
    """Parse a JSON file with the package's JSON reader (:func:`cleanmap_train.jsonl.read_json`:
    a regular UTF-8 file, nesting and integer size bounded); a file that cannot be read or is not
    valid JSON raises ``error`` with one line naming the file and the line."""
    from .jsonl import JsonlError
    from .jsonl import read_json as read_json_file

    try:
        return read_json_file(path)
    except JsonlError as e:
        raise error(str(e)) from None


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or a non-mapping is a ``ConfigError`` naming the file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such config file")
    data = parse_yaml(p.read_text(), str(p))
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(data).__name__}")
    return data


def load_config(cls: type[T], path: str | Path, overrides: list[str] | None = None) -> T:
    """YAML file + dotted overrides -> typed config ``cls`` (errors name the file and the key)."""
    return from_dict(cls, apply_overrides(load_yaml(path), overrides or []), source=str(path))


class _NoAliasDumper(yaml.SafeDumper):
    """``yaml.safe_dump``'s dumper writing a value seen twice out again (no ``&id001`` anchors,
    which :func:`parse_yaml` refuses)."""

    def ignore_aliases(self, data) -> bool:
        return True


def save_yaml(obj, path: str | Path) -> None:
    """Write a config dataclass (or a dict) as YAML, e.g. the resolved config beside a run."""
    data = to_dict(obj) if dataclasses.is_dataclass(obj) else obj
    atomic.write_text(path, yaml.dump(data, Dumper=_NoAliasDumper, sort_keys=False))
