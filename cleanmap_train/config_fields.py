"""What each field of a config dataclass means and which values it takes, written once.

A field carries its help text in its metadata, ``field(default=..., metadata={"help": ...})``,
and its allowed values in its type (``Literal["paper", "clamped"]``) or, for a field whose type
is wider than its named values, in ``metadata["choices"]``. From these, :func:`document_fields`
writes the class docstring's ``Attributes:`` section, :func:`check_choices` validates an instance,
and the CLI generates its flags (:mod:`cleanmap_train.cli.flags`), so docstring, validation and
``--help`` cannot drift apart. Light: dataclasses and typing only.
"""

from __future__ import annotations

import dataclasses
import functools
import textwrap
import typing
from typing import Any


@functools.cache
def type_hints(cls: type) -> dict[str, Any]:
    """The evaluated annotations of dataclass ``cls`` (cached)."""
    return typing.get_type_hints(cls)


def config_field(cls: type, name: str) -> dataclasses.Field:
    """The dataclass field ``name`` of ``cls`` (a ``KeyError`` naming the known ones)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise KeyError(f"{cls.__name__} has no field {name!r} (fields: {', '.join(fields)})")
    return fields[name]


def field_help(cls: type, name: str) -> str:
    """``metadata["help"]`` of field ``name`` (a ``KeyError`` when the field has none)."""
    f = config_field(cls, name)
    if "help" not in f.metadata:
        raise KeyError(f"{cls.__name__}.{name}: no metadata['help']")
    return f.metadata["help"]


def _literal_args(tp) -> tuple | None:
    """The values of a ``Literal`` type, also inside ``Optional[...]``; None for any other type."""
    if typing.get_origin(tp) is typing.Literal:
        return typing.get_args(tp)
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if len(args) == 1 and typing.get_origin(args[0]) is typing.Literal:
        return typing.get_args(args[0])
    return None


def field_choices(cls: type, name: str) -> tuple | None:
    """The named values field ``name`` takes: ``metadata["choices"]``, else its ``Literal``'s
    values, else None (any value of its type)."""
    f = config_field(cls, name)
    if "choices" in f.metadata:
        return tuple(f.metadata["choices"])
    return _literal_args(type_hints(cls)[name])


def check_choices(obj) -> None:
    """Raise ``ValueError`` (``"<field> must be one of (...), got <value>"``) for a ``Literal``
    field of dataclass instance ``obj`` holding another value (``None`` passes an ``Optional``)."""
    hints = type_hints(type(obj))
    for f in dataclasses.fields(obj):
        allowed = _literal_args(hints[f.name])
        if allowed is None:
            continue
        value = getattr(obj, f.name)
        optional = type(None) in typing.get_args(hints[f.name])
        if value not in allowed and not (optional and value is None):
            raise ValueError(f"{f.name} must be one of {allowed}, got {value!r}")


def document_fields(cls: type) -> type:
    """Class decorator: append an ``Attributes:`` section built from the fields' help (and choices)
    to the docstring, so ``help(cls)`` and the docs show what ``--help`` shows."""
    lines = ["", "", "    Attributes:"]
    for f in dataclasses.fields(cls):
        if "help" not in f.metadata:
            continue
        text = f"{f.name}: {f.metadata['help'].rstrip('.')}."
        choices = field_choices(cls, f.name)
        if choices is not None:
            text += f" One of: {', '.join(map(str, choices))}."
        lines += textwrap.wrap(text, width=100, initial_indent="        ", subsequent_indent="            ")
    cls.__doc__ = (cls.__doc__ or "").rstrip() + "\n".join(lines) + "\n"
    return cls
