"""Validation at the boundary: the checks every public constructor and entry point runs.

Each check raises with one message format, naming where the value went, the value and the rule::

    QuadParams.mass = -1.0 violates the rule: mass > 0
    ugv(): speed = -0.1 violates the rule: speed >= 0 (m/s; use heading for direction)

``owner`` is a class name (``"QuadParams"``: the message reads ``QuadParams.mass``), a function
written with its parentheses (``"ugv()"``: the message reads ``ugv(): speed``) or a config file's
table ending in a colon (``"sweep config:"``: the message reads ``sweep config: horizon``). Dtype errors are
``TypeError``, every other rule ``ValueError``.

What is checked when: shapes and dtypes are static, so they are checked always, also for tracers
(inside ``jit``/``vmap``/``grad`` they are the per-instance shape and dtype). Values (finiteness,
ranges, consistency between fields) are checked only when concrete: a tracer, or a tuple holding
one, passes unchecked. Nothing here is traced or jitted; the checks run on the host, in numpy.

Two dtype rules, for two kinds of caller: a ``*Params`` container holds floating arrays only
(``check_float_dtype``: an int leaf cannot be differentiated and would be truncated by an update),
while the builders (``crazyflie``, ``l1_params``, ``ugv``, ``scenario``) take any real number,
Python ints included, and convert it to the default float dtype (``check_real_dtype``, ``to_float``).
Booleans, complex numbers, strings and ``None`` are ``TypeError`` in both.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NoReturn

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "TS_RULE",
    "check_steps",
    "concrete",
    "is_traced",
    "fail",
    "check_float_dtype",
    "check_real_dtype",
    "check_shape",
    "check_finite",
    "check_not_nan",
    "check_range",
    "check_bool",
    "to_float",
    "default_float",
]

#: arrays with more entries than this are shown by shape and dtype in messages, not listed
_MAX_SHOWN = 16


def is_traced(x) -> bool:
    """Whether ``x`` is a JAX tracer or a (nested) tuple / list holding one."""
    if isinstance(x, jax.core.Tracer):
        return True
    if isinstance(x, (tuple, list)):
        return any(is_traced(v) for v in x)
    return False


#: the control sample time's rule, as every entry point (a scenario, a solve, the L1) states it
TS_RULE = "ts > 0 (s)"


def check_steps(where: str, name: str, duration, ts) -> None:
    """``ValueError`` unless ``duration`` (s) holds at least one control step of ``ts`` (s): the
    rule between a run's duration and its step, stated once (a sweep, a tuning, the commands).
    ``where``: the message's start (``"sweep config:"``, ``""`` for a flag)."""
    if round(duration / ts) < 1:
        head = f"{where} {name}" if where else name
        raise ValueError(f"{head} = {duration!r} violates the rule: at least one control step "
                         f"(ts = {ts} s)")


def concrete(x) -> np.ndarray | None:
    """Return a numpy view of ``x`` when it is concrete, or ``None`` under tracing.

    ``None`` also for values numpy cannot turn into an array (ragged nests, abstract values of other
    kinds): the builders reject those through ``check_real_dtype``.
    """
    if is_traced(x):
        return None
    try:
        return np.asarray(x)
    except Exception:  # ragged lists, abstract values of other kinds
        return None


def _show(value) -> str:
    """The value as it appears in a message: a list for small arrays, shape and dtype otherwise."""
    if isinstance(value, jax.core.Tracer):
        return f"<traced {value.dtype}{list(value.shape)}>"
    if isinstance(value, (str, bool, int, float, complex)) or value is None:
        return repr(value)
    a = concrete(value)
    if a is None:
        return repr(value)
    if a.size > _MAX_SHOWN:
        return f"<array shape {a.shape} dtype {a.dtype}>"
    return repr(a.tolist())


def _where(owner: str, field: str) -> str:
    if not owner:  # a command-line flag: "--horizon"
        return field
    if owner.endswith(":"):  # a config file's table: "sweep config: horizon"
        return f"{owner} {field}"
    return f"{owner}: {field}" if owner.endswith("()") else f"{owner}.{field}"


def fail(owner: str, field: str, value, rule: str, error: type[Exception] = ValueError) -> NoReturn:
    """Raise ``error("{owner}.{field} = {value} violates the rule: {rule}")``."""
    raise error(f"{_where(owner, field)} = {_show(value)} violates the rule: {rule}")


def _shape_and_dtype(owner, field, value):
    """``(shape, dtype)`` of an array-like, tracers included; ``TypeError`` for non-arrays."""
    if isinstance(value, (jax.Array, np.ndarray, np.generic)):
        return np.shape(value), value.dtype
    c = concrete(value)
    if c is not None:
        return c.shape, c.dtype
    try:
        a = jnp.asarray(value)  # a tuple holding tracers (inside jit / vmap)
    except (TypeError, ValueError):
        fail(owner, field, value, "a number or a rectangular array of numbers", TypeError)
    return a.shape, a.dtype


def _has_bool(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return True
    if isinstance(value, (tuple, list)):
        return any(_has_bool(v) for v in value)
    return False


def check_float_dtype(owner: str, field: str, value) -> None:
    """``TypeError`` unless ``value`` has a floating dtype (any width: float16 ... float64).

    For the leaves of ``*Params`` containers. Python floats pass; Python ints do not (the builders
    convert them).
    """
    _, dtype = _shape_and_dtype(owner, field, value)
    if not jnp.issubdtype(dtype, jnp.floating):
        fail(owner, field, value, f"a floating-point array (got dtype {dtype})", TypeError)


def check_real_dtype(owner: str, field: str, value) -> None:
    """``TypeError`` unless ``value`` is real: int or float numbers / arrays, not bool or complex.

    For builder arguments that are then converted to floats. ``True`` is rejected even inside a
    tuple, where numpy would quietly promote it to ``1.0``.
    """
    _, dtype = _shape_and_dtype(owner, field, value)
    real = jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)
    got = "a bool" if _has_bool(value) else dtype
    if _has_bool(value) or not real:
        fail(owner, field, value, f"a real number or array (int or float; got {got})", TypeError)


def _shape_text(shape) -> str:
    if shape and shape[0] is Ellipsis:
        return "(..., " + ", ".join(map(str, shape[1:])) + ")" if len(shape) > 1 else "(...)"
    return str(tuple(shape))


def _shape_ok(got, shape) -> bool:
    if shape and shape[0] is Ellipsis:
        tail = tuple(shape[1:])
        return len(got) >= len(tail) and tuple(got[len(got) - len(tail) :]) == tail
    return tuple(got) == tuple(shape)


def check_shape(owner: str, field: str, value, shape, note: str = "") -> None:
    """``ValueError`` unless ``value``'s shape is ``shape``, or one of several.

    ``shape``: a tuple such as ``()`` or ``(3,)``; a leading ``...`` allows any batch dimensions in
    front (``(..., 3)``; ``(...,)`` allows any shape); a list of tuples allows each of them.
    ``note`` is appended to the rule (what the entries are, how to batch). Checked for tracers too.
    """
    got, _ = _shape_and_dtype(owner, field, value)
    options = shape if isinstance(shape, list) else [shape]
    if not any(_shape_ok(got, s) for s in options):
        text = " or ".join(_shape_text(s) for s in options)
        rule = f"shape {text}{' ' + note if note else ''} (got shape {tuple(got)})"
        fail(owner, field, value, rule)


def check_finite(owner: str, field: str, value) -> None:
    """``ValueError`` if a concrete ``value`` holds NaN or +-inf; tracers pass."""
    a = concrete(value)
    if a is not None and not np.all(np.isfinite(a)):
        fail(owner, field, value, "finite (no NaN or inf)")


def check_not_nan(owner: str, field: str, value) -> None:
    """``ValueError`` if a concrete ``value`` holds NaN; +-inf pass (a limit that is no limit)."""
    a = concrete(value)
    if a is not None and np.any(np.isnan(a)):
        fail(owner, field, value, "not NaN (+-inf: no limit)")


def check_range(owner: str, field: str, value, rule: str, predicate: Callable) -> None:
    """``ValueError`` unless ``predicate(a)`` holds for every entry of the concrete ``value``.

    ``predicate`` maps the numpy array to a boolean array (``lambda a: a > 0``); ``rule`` is its
    text (``"mass > 0"``). Run ``check_finite`` first: a NaN fails any comparison. Tracers pass.
    """
    a = concrete(value)
    if a is not None and not np.all(predicate(a)):
        fail(owner, field, value, rule)


def check_bool(owner: str, field: str, value, allow_01: bool = False) -> None:
    """``TypeError`` unless ``value`` is a Python or numpy boolean (a switch, not a number).

    ``allow_01``: also accept the numbers 0 and 1 (a switch read from a config file).
    """
    if isinstance(value, (bool, np.bool_)):
        return
    if allow_01 and isinstance(value, (int, float, np.integer, np.floating)) and value in (0, 1):
        return
    fail(owner, field, value, f"a bool (True or False{'; 0 or 1' if allow_01 else ''})", TypeError)


def to_float(owner: str, field: str, value, shape, dtype=None, note: str = "", finite: bool = True):
    """Check a builder argument (real dtype, ``shape``, finite) and return it as a float array.

    ``dtype`` defaults to the default float dtype (float64 with ``jax_enable_x64``). Tracers are
    converted (and their shape checked) but their values are not. ``finite=False`` lets +-inf
    through (a limit that is no limit), never NaN.
    """
    check_real_dtype(owner, field, value)
    check_shape(owner, field, value, shape, note)
    (check_finite if finite else check_not_nan)(owner, field, value)
    dtype = default_float() if dtype is None else dtype
    if isinstance(value, jax.Array) or is_traced(value):
        return jnp.asarray(value, dtype)
    # a host value: converted by numpy (the same rounding), then one transfer, which costs a
    # third of jnp.asarray's conversion (the builders make ~40 of these per scenario)
    return jnp.asarray(np.asarray(value, dtype))


def default_float():
    """JAX's default float dtype here (float64 with ``jax_enable_x64``, else float32), without
    creating an array."""
    return jax.dtypes.canonicalize_dtype(jnp.float64)
