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

__all__ = ["Option", "option", "option_like", "config_field", "options", "configs", "check",
           "check_value", "check_fixed", "is_int", "is_number", "to_dict", "parse", "parse_tree",
           "nest_aliases", "differences", "describe", "alias_help", "table"]

_KINDS = ("int", "float", "bool", "str", "floats", "ints", "names", "table", "array")
#: a tuple kind and the kind of each of its values
_ELEMENT = {"ints": "int", "names": "str"}


@dataclasses.dataclass(frozen=True)
class Option:
    """One option's declaration.

    kind: ``"int"``, ``"float"``, ``"bool"``, ``"str"``, ``"floats"`` (a non-empty tuple of
    numbers, each within the bounds), ``"ints"`` / ``"names"`` (an axis: a non-empty tuple of
    distinct integers within the bounds / names among the choices; a config file gives one value
    or a list), ``"table"`` (a tuple of ``(key, value)`` pairs, whose keys and values the
    owning config's parser checks) or ``"array"`` (a traced parameter: a real, finite number or
    array of ``shape``, a list of shapes for one of several, each element passing ``ok``, e.g. a
    ``scenario()`` override or a fleet setting). default: its value when not given.
    doc: one line for users (what it is, its unit). choices: the allowed values (a ``str`` option
    is usually one of a few names). low / high: bounds of a number, inclusive unless
    ``low_open`` / ``high_open``. name: set from the field by :func:`options`. shape, text, ok
    (``"array"``): the shape, the rule in words and its predicate on the numpy value (``None``:
    any finite value). optional: ``None`` is allowed (the option off).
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
    shape: Any = ()
    text: str | None = None
    ok: Any = None
    optional: bool = False

    def __post_init__(self):
        if self.kind not in _KINDS:
            raise ValueError(f"Option.kind = {self.kind!r} violates the rule: one of {_KINDS}")

    @property
    def rule(self) -> str:
        """The rule in words, as the error messages and the help text state it."""
        if self.kind == "array":
            if self.text:
                return self.text
            shape = self.shape
            text = ("a finite number" if shape == () else "a finite array" if shape is None
                    else "a finite array of shape " + " or ".join(
                        str(tuple(s)) for s in (shape if isinstance(shape, list) else [shape])))
            return text + (", or None (off)" if self.optional else "")
        if self.kind in _ELEMENT:
            one = dataclasses.replace(self, kind=_ELEMENT[self.kind]).rule
            return f"{one}, or a non-empty list of distinct such values"
        if self.kind == "table":
            return "a table of key = value"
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


def config_field(default, doc: str):
    """A field holding a composed config (``SimConfig.solver``, ``SweepConfig.sim``): its options
    are declared by its own class, a config file sets them in a nested table (``[sim.solver]``),
    :func:`parse_tree` parses that table and :func:`differences` writes the canonical form."""
    return eqx.field(static=True, default=default, metadata={"config": doc})


def configs(cls) -> dict:
    """``{name: doc}`` of a config's composed-config fields (:func:`config_field`)."""
    return {f.name: f.metadata["config"] for f in dataclasses.fields(cls) if "config" in
            f.metadata}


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
    if kind == "array":
        _check_array(owner, name, value, spec)
        return
    if kind == "table":
        if not isinstance(value, tuple):
            fail(owner, name, value, spec.rule, TypeError)
        return
    if kind in _ELEMENT:
        if not isinstance(value, tuple):
            fail(owner, name, value, spec.rule, TypeError)
        if not value:
            fail(owner, name, list(value), spec.rule)
        one = dataclasses.replace(spec, kind=_ELEMENT[kind])
        for v in value:
            check_value(owner, name, v, one)
        if len(set(value)) < len(value):
            raise ValueError(f"{owner.rstrip(':')}: {name} = {list(value)!r} repeats a value "
                             f"(the rule: {spec.rule})")
        return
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


def _check_array(owner, name, value, spec: Option) -> None:
    if value is None and spec.optional:
        return
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        a = np.asarray(None)
    if a.dtype.kind not in "iuf":
        fail(owner, name, value, "a real number or array of numbers", TypeError)
    shapes = spec.shape if isinstance(spec.shape, list) else [spec.shape]
    if spec.shape is not None and a.shape not in [tuple(s) for s in shapes]:
        fail(owner, name, value, "shape " + " or ".join(str(tuple(s)) for s in shapes))
    if not np.all(np.isfinite(a)):
        fail(owner, name, value, "finite")
    if spec.ok is not None and not np.all(spec.ok(a)):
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


def parse(schema, table: Mapping, owner: str, only=None, prefix: str = "") -> dict:
    """Keyword arguments from a config-file table, checked against ``schema`` (a config class or a
    ``{name: Option}`` dict); keys outside ``only`` (default: all of the schema's) are left for the
    caller. ``owner`` starts the messages (``"sweep config"`` reads ``sweep config: horizon = 0
    ...``), ``prefix`` the key's name (``"sim.solver."``). An int where a float is declared is
    taken as a float (TOML writes ``1`` for ``1.0``); an axis (``"ints"``, ``"names"``) is one
    value or a list."""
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
        if spec.kind in _ELEMENT:
            value = tuple(value) if isinstance(value, (list, tuple)) else (value,)
        check_value(where, prefix + name, value, spec)
        out[name] = value
    return out


def parse_tree(base, table: Mapping, owner: str, prefix: str = "", hidden=()):
    """``base`` (a config instance) with the options of a config-file ``table`` set and its nested
    tables parsed into the composed configs, recursively (``[sim]`` then ``[sim.solver]``).

    An unknown key is named with the known ones; a bad value with its rule; a rule between
    options (the config's own check) under the table's name. ``hidden``: the dotted names the
    owning config sets itself, left out of the known ones (refusing them is the owner's check,
    :func:`check_fixed` from its ``__post_init__``).
    """
    where = owner if owner.endswith(("()", ":")) else f"{owner}:"
    if not isinstance(table, Mapping):
        raise TypeError(f"{where} {prefix.rstrip('.') or 'table'} = {table!r} must be a table of "
                        "option = value")
    specs, subs = options(base), configs(base)
    for key in table:
        if key not in specs and key not in subs:
            known = [prefix + k for k in (*specs, *subs) if prefix + k not in hidden]
            raise ValueError(f"{where} {prefix}{key} is not an option of {type(base).__name__}; "
                             f"known: {', '.join(known)}")
    kw = parse(specs, table, where, prefix=prefix)
    for name in subs:
        if name in table:
            kw[name] = parse_tree(getattr(base, name), table[name], where, f"{prefix}{name}.",
                                  hidden)
    if not kw:
        return base
    try:
        return dataclasses.replace(base, **kw)
    except (TypeError, ValueError) as e:  # a rule between options
        raise type(e)(f"{where} {prefix.rstrip('.') or type(base).__name__}: {e}") from None


def nest_aliases(flat: Mapping, table, aliases: Mapping, owner: str, name: str) -> dict:
    """A nested config's ``table`` (the ``[sim]`` of a config file) with its flat aliases of
    ``flat`` moved in: ``aliases`` maps a flat key to its dotted place in the table
    (``{"rti_iters": "solver.rti_iters"}``). An option given both ways is refused."""
    where = owner if owner.endswith(("()", ":")) else f"{owner}:"
    if not isinstance(table, Mapping):
        raise TypeError(f"{where} {name} = {table!r} must be a table of option = value")
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in table.items()}
    for key, path in aliases.items():
        if key not in flat:
            continue
        *parents, leaf = path.split(".")
        target = out
        for p in parents:
            target = target.setdefault(p, {})
            if not isinstance(target, dict):
                raise TypeError(f"{where} {name}.{p} = {target!r} must be a table of option = "
                                "value")
        if leaf in target:
            raise ValueError(f"{where} {key} = {flat[key]!r} is also set as {name}.{path}: give "
                             "it once")
        target[leaf] = flat[key]
    return out


def check_fixed(where: str, name: str, obj, base, fixed: Mapping) -> None:
    """``ValueError`` if a composed config ``obj`` (the ``name`` field of its owner) sets an option
    its owner sets itself: ``fixed`` maps a dotted name (``"solver.horizon"``) to why; the option
    must keep ``base``'s value (``sweep config: sim.steps = 3 is set by the sweep: ...``)."""
    for path, why in fixed.items():
        mine, theirs = obj, base
        for part in path.split("."):
            mine, theirs = getattr(mine, part), getattr(theirs, part)
        if mine != theirs:
            raise ValueError(f"{where} {name}.{path} = {mine!r} {why}")


def differences(obj, base, skip=()) -> dict:
    """The options of ``obj`` that differ from ``base``'s (same class), as plain data, composed
    configs as nested dicts (only where they differ), less the dotted names of ``skip``: the
    canonical form a fingerprint hashes, so a key given at its default and a key not given hash
    alike, and so do a flat alias (``skip``: written flat by the caller) and its nested table."""
    out = {n: getattr(obj, n) for n in options(obj)
           if n not in skip and getattr(obj, n) != getattr(base, n)}
    for name in configs(obj):
        inner = [s[len(name) + 1:] for s in skip if s.startswith(name + ".")]
        sub = differences(getattr(obj, name), getattr(base, name), inner)
        if sub:
            out[name] = sub
    return {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}


def alias_help(base, name: str, path: str, prefix: str) -> str:
    """The help line of a flat key ``name`` that sets the option at the dotted ``path`` of the
    composed config ``base`` (``"solver.rti_iters"`` of a sweep's ``SimConfig``): that option's
    doc and rule, ``base``'s value as its default, and where it lives (``prefix.path``)."""
    *parents, leaf = path.split(".")
    owner = base
    for p in parents:
        owner = getattr(owner, p)
    spec = dataclasses.replace(options(owner)[leaf], default=getattr(owner, leaf))
    return f"{describe({name: spec}, name)}; an alias of {prefix}.{path}"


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
