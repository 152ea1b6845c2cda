"""One declarative schema for every static option: name, type, default, rule and doc in one place.

A static config (``SolverConfig``, ``SimConfig``) declares each field with :func:`option`::

    horizon: int = option(100, "NMPC horizon N (shooting intervals)", kind="int", low=1)

and everything that reads options is derived from that declaration, never restated:

- validation: :func:`check` (called from ``__check_init__``) raises the house message
  ``SolverConfig.horizon = 0 violates the rule: an integer >= 1`` (``TypeError`` for a wrong type,
  ``ValueError`` for a value out of its rule);
- plain data: :func:`to_dict`;
- config files: :func:`parse` turns a TOML / JSON table into keyword arguments, naming an unknown key
  with the known ones and a bad value with its rule, under the file's own owner text
  (``sweep config: horizon = 0 violates the rule: an integer >= 1``);
- help text: :func:`describe` gives the one-line doc with the default (the CLI's ``--help``, the
  sweep and tune config references, ``quadjax list options``), and :func:`table` lists a schema.

Nothing here is traced: options fix shapes and loop counts, so they are Python values, checked on the
host before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import equinox as eqx
import numpy as np

from .validation import fail

__all__ = ["Option", "option", "option_like", "options", "check", "check_value", "is_int", "is_number", "to_dict", "parse", "describe",
           "table"]

_KINDS = ("int", "float", "bool", "str", "floats")


@dataclasses.dataclass(frozen=True)
class Option:
    """One option's declaration.

    kind: ``"int"``, ``"float"``, ``"bool"``, ``"str"`` or ``"floats"`` (a non-empty tuple of
    numbers, each within the bounds). default: its value when not given.
    doc: one line for users (what it is, its unit). choices: the allowed values (a ``str`` option
    is usually one of a few names). low / high: bounds of a number, inclusive unless
    ``low_open`` / ``high_open``. name: set from the field by :func:`options`.
    """

    kind: str
    default: Any
    doc: str
    choices: tuple | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    unit: str = ""
    name: str = ""

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"Option.kind = {self.kind!r} violates the rule: one of {_KINDS}")

    @property
    def rule(self) -> str:
        """The rule in words, as the error messages and the help text state it."""
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        text = {"int": "an integer", "float": "a finite number", "bool": "true or false",
                "str": "a name", "floats": "a non-empty tuple of numbers"}[self.kind]
        bounds = []
        if self.low is not None:
            bounds.append(f"{'>' if self.low_open else '>='} {_num(self.low)}")
        if self.high is not None:
            bounds.append(f"{'<' if self.high_open else '<='} {_num(self.high)}")
        return text + (" " + " and ".join(bounds) if bounds else "")


def _num(x) -> str:
    return repr(int(x)) if float(x).is_integer() and abs(x) < 1e15 else repr(x)


def option(default, doc: str, *, kind: str | None = None, choices=None, low=None, high=None,
           low_open: bool = False, high_open: bool = False, unit: str = "", static: bool = True):
    """A dataclass field of an ``eqx.Module`` carrying its :class:`Option` (static by default).

    ``kind`` is inferred from ``default`` when omitted (``bool`` before ``int``: a bool is an int).
    """
    if kind is None:
        kind = ("bool" if isinstance(default, bool) else "int" if isinstance(default, int)
                else "float" if isinstance(default, float) else "floats"
                if isinstance(default, tuple) else "str")
    spec = Option(kind=kind, default=default, doc=doc,
                  choices=None if choices is None else tuple(choices), low=low, high=high,
                  low_open=low_open, high_open=high_open, unit=unit)
    return eqx.field(static=static, default=default, metadata={"option": spec})


_SAME = object()


def option_like(schema, name: str, default=_SAME, doc: str | None = None, *, static: bool = True):
    """A field declared as ``schema``'s option ``name``: its kind, rule and unit (and its default
    and doc unless given). A config that composes another's options (``SolverConfig`` those of
    :class:`~quadjax.mpc.BoxDDP`) states each rule once, where the option is used."""
    spec = options(schema)[name]
    spec = dataclasses.replace(spec, name="", default=spec.default if default is _SAME else default,
                               doc=spec.doc if doc is None else doc)
    return eqx.field(static=static, default=spec.default, metadata={"option": spec})


def options(cls) -> dict:
    """``{name: Option}`` of a config class (or instance), in declaration order."""
    out = {}
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("option")
        if spec is not None:
            out[f.name] = dataclasses.replace(spec, name=f.name)
    return out


def is_int(v) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def is_number(v) -> bool:
    """A real Python or numpy number, not a bool."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def check_value(owner: str, name: str, value, spec: Option) -> None:
    """Raise ``TypeError`` / ``ValueError`` in the house format unless ``value`` fits ``spec``."""
    kind = spec.kind
    if kind == "bool":
        if not isinstance(value, (bool, np.bool_)):
            fail(owner, name, value, spec.rule, TypeError)
        return
    if kind == "floats":
        if not (isinstance(value, tuple) and all(is_number(v) for v in value)):
            fail(owner, name, value, spec.rule, TypeError)
        if not value or not all(math.isfinite(v) and _within(v, spec) for v in value):
            fail(owner, name, value, spec.rule)
        return
    if kind == "str":
        if not isinstance(value, str):
            fail(owner, name, value, spec.rule, TypeError if spec.choices is None else ValueError)
    elif kind == "int" and not is_int(value):
        fail(owner, name, value, spec.rule, TypeError)
    elif kind == "float":
        if not is_number(value):
            fail(owner, name, value, spec.rule, TypeError)
        if not math.isfinite(value):
            fail(owner, name, value, spec.rule)
    if spec.choices is not None and value not in spec.choices:
        fail(owner, name, value, spec.rule)
    if not _within(value, spec):
        fail(owner, name, value, spec.rule)


def _within(value, spec: Option) -> bool:
    if spec.low is not None and not (value > spec.low if spec.low_open else value >= spec.low):
        return False
    return spec.high is None or (value < spec.high if spec.high_open else value <= spec.high)


def check(obj) -> None:
    """Check every declared option of a config instance (call it from ``__check_init__``)."""
    owner = type(obj).__name__
    for name, spec in options(obj).items():
        check_value(owner, name, getattr(obj, name), spec)


def to_dict(obj) -> dict:
    """The declared options of a config instance as plain data, in declaration order."""
    return {name: getattr(obj, name) for name in options(obj)}


def parse(schema, table: Mapping, owner: str, only=None) -> dict:
    """Keyword arguments from a config-file table, checked against ``schema`` (a config class or a
    ``{name: Option}`` dict); keys outside ``only`` (default: all of the schema's) are left for the
    caller. ``owner`` starts the messages (``"sweep config"`` reads ``sweep config: horizon = 0
    ...``). An int where a float is declared is taken as a float (TOML writes ``1`` for ``1.0``)."""
    specs = schema if isinstance(schema, Mapping) else options(schema)
    names = specs if only is None else [n for n in only if n in specs]
    where = owner if owner.endswith(("()", ":")) else f"{owner}:"
    out = {}
    for name in names:
        if name not in table:
            continue
        value = table[name]
        spec = specs[name]
        if spec.kind == "float" and is_int(value):
            value = float(value)
        if spec.kind == "floats" and isinstance(value, list):
            value = tuple(float(v) if is_int(v) else v for v in value)
        check_value(where, name, value, spec)
        out[name] = value
    return out


def describe(schema, name: str) -> str:
    """The help line of one option: its doc, its rule and its default."""
    specs = schema if isinstance(schema, Mapping) else options(schema)
    spec = specs[name]
    default = spec.default
    shown = f"{default!r}" if spec.kind == "str" else str(default).lower() if spec.kind == "bool" \
        else repr(default)
    return f"{spec.doc} ({spec.rule}; default {shown})"


def table(schema) -> list:
    """``[(name, kind, default, rule, doc)]`` of a schema, in declaration order."""
    specs = schema if isinstance(schema, Mapping) else options(schema)
    return [(n, s.kind, s.default, s.rule, s.doc) for n, s in specs.items()]
