"""Lowering a jaxpr to straight-line C++: the code generator behind the generated model kernels.

:func:`lower` takes a function of arrays of fixed shapes and dtypes (traced by
``jax.make_jaxpr``) and returns the body of a C++ function that computes its outputs from its
inputs with one scalar local per array element: every array of the jaxpr is a NumPy object array
of scalars, each either a constant (a NumPy scalar, known when the code is generated) or a
:class:`Sym` (a C++ local or an input element). Shape primitives (slice, reshape, broadcast,
concatenate, transpose, gather and scatter with constant indices, ...) only rearrange those
arrays; arithmetic emits one statement per element. Constants are folded, a zero factor or term
drops out (so a forward-mode Jacobian traced as ``jax.jacfwd`` keeps only its structural
non-zeros), and repeated expressions are emitted once. Calls (``jit``, ``custom_jvp_call``,
``custom_vjp_call``, ``checkpoint``) are inlined, ``cond`` becomes selects, ``scan`` is unrolled.

The C++ computes the jaxpr's operations in the jaxpr's order, so it agrees with XLA to round-off
(XLA's transcendental functions and summation orders are its own). A primitive without a lowering
raises :class:`NotLowerable` naming it, so that a caller can fall back to the JAX function.
This module knows nothing about models; :mod:`quadjax.generated_model` uses it.
"""

from __future__ import annotations

import math

import jax
import numpy as np
from jax.extend import core as jcore

__all__ = ["NotLowerable", "Sym", "lower", "c_type"]


class NotLowerable(ValueError):
    """The jaxpr holds something the generator cannot write as straight-line C++."""


class Sym:
    """A scalar known only at run time: a C++ expression (a local or an input element)."""

    __slots__ = ("name", "dtype")

    def __init__(self, name: str, dtype):
        self.name = name
        self.dtype = np.dtype(dtype)

    def __repr__(self):
        return f"Sym({self.name}, {self.dtype})"


_C_TYPES = {
    "float64": "double",
    "float32": "float",
    "bool": "bool",
    "int64": "int64_t",
    "int32": "int32_t",
    "int16": "int16_t",
    "int8": "int8_t",
    "uint32": "uint32_t",
    "uint8": "uint8_t",
}


def c_type(dtype) -> str:
    name = np.dtype(dtype).name
    if name not in _C_TYPES:
        raise NotLowerable(f"not lowerable: dtype {name}")
    return _C_TYPES[name]


def _literal(v) -> str:
    """A C++ literal of the NumPy scalar ``v`` that reads back to the same value."""
    dt = np.dtype(v.dtype)
    if dt == np.bool_:
        return "true" if bool(v) else "false"
    if dt.kind in "iu":
        return f"{c_type(dt)}({int(v)})"
    f = float(v)
    ct = c_type(dt)
    if math.isnan(f):
        return f"std::numeric_limits<{ct}>::quiet_NaN()"
    if math.isinf(f):
        return f"{'-' if f < 0 else ''}std::numeric_limits<{ct}>::infinity()"
    text = repr(f) + ("f" if ct == "float" else "")
    return f"({text})" if f < 0 else text


def _is_const(a):
    return not isinstance(a, Sym)


def _key(a):
    return a.name if isinstance(a, Sym) else (a.dtype.name, a.tobytes())


def _zero(a):
    return _is_const(a) and a.dtype.kind == "f" and a == 0


def _one(a):
    return _is_const(a) and a == 1


# elementwise primitives: name -> (C++ expression, NumPy fold); {0}, {1}, ... are the operands
_UNARY_FLOAT = {
    "sin": "std::sin({0})",
    "cos": "std::cos({0})",
    "tan": "std::tan({0})",
    "asin": "std::asin({0})",
    "acos": "std::acos({0})",
    "atan": "std::atan({0})",
    "sinh": "std::sinh({0})",
    "cosh": "std::cosh({0})",
    "tanh": "std::tanh({0})",
    "asinh": "std::asinh({0})",
    "acosh": "std::acosh({0})",
    "atanh": "std::atanh({0})",
    "exp": "std::exp({0})",
    "exp2": "std::exp2({0})",
    "log": "std::log({0})",
    "log1p": "std::log1p({0})",
    "expm1": "std::expm1({0})",
    "sqrt": "std::sqrt({0})",
    "rsqrt": "({T}(1) / std::sqrt({0}))",
    "cbrt": "std::cbrt({0})",
    "abs": "std::abs({0})",
    "floor": "std::floor({0})",
    "ceil": "std::ceil({0})",
    "erf": "std::erf({0})",
    "erfc": "std::erfc({0})",
    "logistic": "({T}(1) / ({T}(1) + std::exp(-{0})))",
    "sign": "qj_sign({0})",
    "is_finite": "std::isfinite({0})",
    "square": "({0} * {0})",
    "neg": "(-{0})",
    "not": "qj_not({0})",
}
_BINARY = {
    "add": "({0} + {1})",
    "add_any": "({0} + {1})",
    "sub": "({0} - {1})",
    "mul": "({0} * {1})",
    "div": "({0} / {1})",
    "rem": "qj_rem({0}, {1})",
    "pow": "std::pow({0}, {1})",
    "atan2": "std::atan2({0}, {1})",
    "max": "qj_max({0}, {1})",
    "min": "qj_min({0}, {1})",
    "nextafter": "std::nextafter({0}, {1})",
    "eq": "({0} == {1})",
    "ne": "({0} != {1})",
    "lt": "({0} < {1})",
    "le": "({0} <= {1})",
    "gt": "({0} > {1})",
    "ge": "({0} >= {1})",
    "and": "({0} & {1})",
    "or": "({0} | {1})",
    "xor": "({0} ^ {1})",
}
_COMMUTATIVE = {"add", "add_any", "mul", "max", "min", "eq", "ne", "and", "or", "xor"}
_COMPARISON = {"eq", "ne", "lt", "le", "gt", "ge", "is_finite"}

#: in vector mode: infix operators stay, every function becomes ``qjv_<name>`` (VECTOR_PRELUDE)
_VECTOR_INFIX = (
    {"neg", "square", "add", "add_any", "sub", "mul", "div"}
    | (_COMPARISON - {"is_finite"})
    | {"and", "or", "xor"}
)

#: helpers the emitted expressions call (NaN-propagating max/min as XLA's, sign, remainder)
PRELUDE = """\
template <typename T> inline T qj_max(T a, T b) { return (a != a) ? a : ((b != b) ? b : (a > b ? a : b)); }
template <typename T> inline T qj_min(T a, T b) { return (a != a) ? a : ((b != b) ? b : (a < b ? a : b)); }
template <typename T> inline T qj_sign(T a) { return (a > T(0)) ? T(1) : ((a < T(0)) ? T(-1) : a); }
template <typename T> inline T qj_rem(T a, T b) { if constexpr (std::is_floating_point_v<T>) return std::fmod(a, b); else return a % b; }
inline bool qj_not(bool a) { return !a; }
template <typename T> inline T qj_not(T a) { return ~a; }
"""

#: the vector mode's helpers, for ``T`` (the float type) and ``kW`` lanes declared before it:
#: ``V`` (kW values of T, one per stage), ``VM`` (its comparison masks, -1 true / 0 false)
VECTOR_PRELUDE = r"""
typedef T V __attribute__((vector_size(sizeof(T) * kW)));
typedef decltype(V{} < V{}) VM;
inline V qjv_splat(T a) { return V{} + a; }
inline VM qjv_mask(bool a) { return a ? (V{} == V{}) : (V{} != V{}); }
inline V qjv_select(VM p, V a, V b) { return p ? b : a; }
inline V qjv_b2f(VM m) { return m ? qjv_splat(T(1)) : V{}; }
inline VM qjv_not(VM m) { return ~m; }
inline V qjv_max(V a, V b) { return (a != a) ? a : ((b != b) ? b : (a > b ? a : b)); }
inline V qjv_min(V a, V b) { return (a != a) ? a : ((b != b) ? b : (a < b ? a : b)); }
inline V qjv_sign(V a) { return a > T(0) ? qjv_splat(T(1)) : (a < T(0) ? qjv_splat(T(-1)) : a); }
#define QJV_UNARY(name, f)   inline V qjv_##name(V a) { V r; for (int i = 0; i < kW; ++i) r[i] = f(a[i]); return r; }
#define QJV_BINARY(name, f)   inline V qjv_##name(V a, V b) { V r; for (int i = 0; i < kW; ++i) r[i] = f(a[i], b[i]); return r; }
QJV_UNARY(sin, std::sin) QJV_UNARY(cos, std::cos) QJV_UNARY(tan, std::tan)
QJV_UNARY(asin, std::asin) QJV_UNARY(acos, std::acos) QJV_UNARY(atan, std::atan)
QJV_UNARY(sinh, std::sinh) QJV_UNARY(cosh, std::cosh) QJV_UNARY(tanh, std::tanh)
QJV_UNARY(asinh, std::asinh) QJV_UNARY(acosh, std::acosh) QJV_UNARY(atanh, std::atanh)
QJV_UNARY(exp, std::exp) QJV_UNARY(exp2, std::exp2) QJV_UNARY(log, std::log)
QJV_UNARY(log1p, std::log1p) QJV_UNARY(expm1, std::expm1) QJV_UNARY(sqrt, std::sqrt)
QJV_UNARY(cbrt, std::cbrt) QJV_UNARY(abs, std::abs) QJV_UNARY(floor, std::floor)
QJV_UNARY(ceil, std::ceil) QJV_UNARY(erf, std::erf) QJV_UNARY(erfc, std::erfc)
inline V qjv_rsqrt(V a) { return T(1) / qjv_sqrt(a); }
inline V qjv_logistic(V a) { return T(1) / (T(1) + qjv_exp(-a)); }
inline VM qjv_is_finite(V a) { return (a == a) & (qjv_abs(a) != std::numeric_limits<T>::infinity()); }
QJV_BINARY(pow, std::pow) QJV_BINARY(atan2, std::atan2) QJV_BINARY(rem, std::fmod)
QJV_BINARY(nextafter, std::nextafter)
"""


def _np_fold(name, args, out_dtype):
    """Evaluate an elementwise primitive on constants with NumPy at the operands' dtype."""
    with np.errstate(all="ignore"):
        a = [np.asarray(x) for x in args]
        f = {
            "add": np.add,
            "add_any": np.add,
            "sub": np.subtract,
            "mul": np.multiply,
            "div": (lambda x, y: np.trunc(x / y) if x.dtype.kind in "iu" else x / y),
            "rem": np.fmod,
            "pow": np.power,
            "atan2": np.arctan2,
            "max": np.maximum,
            "min": np.minimum,
            "nextafter": np.nextafter,
            "eq": np.equal,
            "ne": np.not_equal,
            "lt": np.less,
            "le": np.less_equal,
            "gt": np.greater,
            "ge": np.greater_equal,
            "and": np.bitwise_and,
            "or": np.bitwise_or,
            "xor": np.bitwise_xor,
            "sin": np.sin,
            "cos": np.cos,
            "tan": np.tan,
            "asin": np.arcsin,
            "acos": np.arccos,
            "atan": np.arctan,
            "sinh": np.sinh,
            "cosh": np.cosh,
            "tanh": np.tanh,
            "asinh": np.arcsinh,
            "acosh": np.arccosh,
            "atanh": np.arctanh,
            "exp": np.exp,
            "exp2": np.exp2,
            "log": np.log,
            "log1p": np.log1p,
            "expm1": np.expm1,
            "sqrt": np.sqrt,
            "rsqrt": lambda x: 1 / np.sqrt(x),
            "cbrt": np.cbrt,
            "abs": np.abs,
            "floor": np.floor,
            "ceil": np.ceil,
            "sign": np.sign,
            "is_finite": np.isfinite,
            "square": np.square,
            "neg": np.negative,
            "not": np.invert,
            "logistic": lambda x: 1 / (1 + np.exp(-x)),
        }.get(name)
        if f is None:  # erf and erfc: no NumPy ufunc; leave them to the C++
            return None
        return np.asarray(f(*a)).astype(out_dtype)[()]


class Emitter:
    """Straight-line C++ statements with constant folding and common-subexpression elimination."""

    def __init__(self, prefix="v", vector_dtype=None):
        self.lines: list[str] = []
        self._cse: dict = {}
        self._count = 0
        self._prefix = prefix
        # vector mode: every local is a V (the float type ``vector_dtype``) or a VM (a mask),
        # constants become splatted locals, functions the qjv_ helpers of VECTOR_PRELUDE
        self.vector = None if vector_dtype is None else np.dtype(vector_dtype)
        self._neg_of: dict = {}  # a negated local -> the local it negates

    def _new(self, expr: str, dtype) -> Sym:
        name = f"{self._prefix}{self._count}"
        self._count += 1
        self.lines.append(f"const {self.ctype(dtype)} {name} = {expr};")
        return Sym(name, dtype)

    def ctype(self, dtype) -> str:
        dtype = np.dtype(dtype)
        if self.vector is None:
            return c_type(dtype)
        if dtype == self.vector:
            return "V"
        if dtype == np.bool_:
            return "VM"
        raise NotLowerable(f"not vectorisable: dtype {dtype.name}")

    def op(self, name: str, args, out_dtype) -> Sym | np.generic:
        """One elementwise operation on scalars."""
        out_dtype = np.dtype(out_dtype)
        if all(_is_const(a) for a in args):
            folded = _np_fold(name, args, out_dtype)
            if folded is not None:
                return folded
        simple = self._simplify(name, args, out_dtype)
        if simple is not None:
            return simple
        if name in _COMMUTATIVE:
            args = sorted(args, key=lambda a: str(_key(a)))
        key = (name, out_dtype.name, *map(_key, args))
        if key in self._cse:
            return self._cse[key]
        if name not in _UNARY_FLOAT and name not in _BINARY:
            raise NotLowerable(f"not lowerable: primitive {name}")
        if self.vector is not None and name not in _VECTOR_INFIX:
            if any(a.dtype.kind in "iu" for a in args) or out_dtype.kind in "iu":
                raise NotLowerable(f"not vectorisable: integer {name}")
            operands = ", ".join(f"{{{i}}}" for i in range(len(args)))
            template = f"qjv_{name}({operands})"
        elif name in _UNARY_FLOAT:
            template = _UNARY_FLOAT[name]
        else:
            template = _BINARY[name]
        text = [self.text(a) for a in args]
        expr = template.format(*text, T=c_type(out_dtype))
        out = self._new(expr, out_dtype)
        self._cse[key] = out
        if name == "neg" and isinstance(args[0], Sym):
            self._neg_of[out.name] = args[0]
        return out

    def _simplify(self, name, args, out_dtype):
        if name == "neg" and isinstance(args[0], Sym) and args[0].name in self._neg_of:
            return self._neg_of[args[0].name]
        if len(args) != 2 or out_dtype.kind != "f":
            return None
        a, b = args
        if name in ("add", "add_any"):
            if _zero(a):
                return b
            if _zero(b):
                return a
        elif name == "sub":
            if _zero(b):
                return a
            if _zero(a):
                return self.neg(b)
        elif name == "mul":
            if _zero(a) or _zero(b):  # a zero factor (a zero tangent) annihilates
                return np.zeros((), out_dtype)[()]
            if _one(a):
                return b
            if _one(b):
                return a
            if _is_const(a) and a == -1:
                return self.neg(b)
            if _is_const(b) and b == -1:
                return self.neg(a)
        elif name == "div":
            if _one(b):
                return a
            if _zero(a):
                return np.zeros((), out_dtype)[()]
        return None

    def neg(self, a):
        return self.op("neg", [a], a.dtype)

    def select(self, pred, cases):
        """``cases[pred]`` (``select_n``: a boolean or integer predicate)."""
        if _is_const(pred):
            return cases[int(pred)]
        if all(_key(c) == _key(cases[0]) for c in cases):
            return cases[0]
        dtype = cases[0].dtype
        if len(cases) == 2 and pred.dtype == np.bool_:
            key = ("select", *map(_key, (pred, *cases)))
            if key not in self._cse:
                if self.vector is not None:
                    expr = f"qjv_select({pred.name}, {self.text(cases[0])}, {self.text(cases[1])})"
                else:
                    expr = f"({pred.name} ? {self.text(cases[1])} : {self.text(cases[0])})"
                self._cse[key] = self._new(expr, dtype)
            return self._cse[key]
        out = cases[-1]
        for i in range(len(cases) - 2, -1, -1):
            test = self.op("eq", [pred, np.asarray(i, pred.dtype)[()]], np.bool_)
            out = self.select(test, [out, cases[i]])
        return out

    def convert(self, a, dtype):
        dtype = np.dtype(dtype)
        if a.dtype == dtype:
            return a
        if _is_const(a):
            return np.asarray(a).astype(dtype)[()]
        key = ("convert", dtype.name, _key(a))
        if key not in self._cse:
            if self.vector is None:
                expr = f"static_cast<{c_type(dtype)}>({a.name})"
            elif a.dtype == np.bool_ and dtype == self.vector:
                expr = f"qjv_b2f({a.name})"
            else:
                raise NotLowerable(f"not vectorisable: {a.dtype.name} to {dtype.name}")
            self._cse[key] = self._new(expr, dtype)
        return self._cse[key]

    def text(self, a) -> str:
        """The C++ operand of a scalar (in vector mode a constant is a splatted local)."""
        if isinstance(a, Sym):
            return a.name
        if self.vector is None:
            return _literal(a)
        key = ("const", *_key(a))
        if key not in self._cse:
            if a.dtype == np.bool_:
                expr, dtype = f"qjv_mask({_literal(a)})", np.bool_
            else:
                expr, dtype = (
                    f"qjv_splat({_literal(np.asarray(a).astype(self.vector)[()])})",
                    self.vector,
                )
            self._cse[key] = self._new(expr, dtype)
        return self._cse[key].name


# --------------------------------------------------------------------------------------------
# the jaxpr interpreter over object arrays


def _obj(a) -> np.ndarray:
    """A constant NumPy array as an object array of NumPy scalars."""
    a = np.asarray(a)
    out = np.empty(a.shape, dtype=object)
    flat = out.reshape(-1)
    for i, v in enumerate(a.reshape(-1)):
        flat[i] = v
    return out


def _elementwise(em: Emitter, name, arrays, out_dtype):
    arrays = np.broadcast_arrays(*arrays)
    out = np.empty(arrays[0].shape, dtype=object)
    for idx in np.ndindex(out.shape):
        out[idx] = em.op(name, [a[idx] for a in arrays], out_dtype)
    return out


def _map1(fn, a):
    out = np.empty(a.shape, dtype=object)
    for idx in np.ndindex(a.shape):
        out[idx] = fn(a[idx])
    return out


def _reduce(em, name, a, axes, dtype):
    a = np.moveaxis(a, axes, tuple(range(len(axes))))
    k = int(np.prod(a.shape[: len(axes)], dtype=np.int64))
    rest = a.shape[len(axes) :]
    a = a.reshape((k, *rest))
    if k == 0:
        raise NotLowerable(f"not lowerable: primitive {name} over an empty axis")
    out = np.empty(rest, dtype=object)
    for idx in np.ndindex(rest):
        acc = a[(0, *idx)]
        for j in range(1, k):
            acc = em.op(name, [acc, a[(j, *idx)]], dtype)
        out[idx] = acc
    return out


def _dot_general(em, lhs, rhs, params, out_dtype):
    (lc, rc), (lb, rb) = params["dimension_numbers"]
    lf = [d for d in range(lhs.ndim) if d not in lc and d not in lb]
    rf = [d for d in range(rhs.ndim) if d not in rc and d not in rb]
    L = np.transpose(lhs, (*lb, *lf, *lc))
    R = np.transpose(rhs, (*rb, *rf, *rc))
    nb = len(lb)
    bshape = L.shape[:nb]
    lfs, rfs = L.shape[nb : nb + len(lf)], R.shape[nb : nb + len(rf)]
    cshape = L.shape[nb + len(lf) :]
    out = np.empty((*bshape, *lfs, *rfs), dtype=object)
    for b in np.ndindex(bshape):
        for i in np.ndindex(lfs):
            for j in np.ndindex(rfs):
                acc = None
                for c in np.ndindex(cshape):
                    x = em.convert(L[(*b, *i, *c)], out_dtype)
                    y = em.convert(R[(*b, *j, *c)], out_dtype)
                    t = em.op("mul", [x, y], out_dtype)
                    acc = t if acc is None else em.op("add", [acc, t], out_dtype)
                out[(*b, *i, *j)] = np.zeros((), out_dtype)[()] if acc is None else acc
    return out


def _constant_indices(a, what):
    if any(isinstance(v, Sym) for v in a.reshape(-1)):
        raise NotLowerable(f"not lowerable: primitive {what} with run-time indices")
    return np.array([v for v in a.reshape(-1)]).reshape(a.shape)


def _by_ids(prim, params, operands, index_positions, dtype):
    """Apply a data-movement primitive by running it on element ids (its indices constant), in
    the operands' own ``dtype`` (a scatter's update function is typed)."""
    if np.dtype(dtype) == np.bool_ or sum(a.size for a in operands) >= 2**24:
        raise NotLowerable(f"not lowerable: primitive {prim.name} of {np.dtype(dtype).name}")
    table, inputs, offset = [], [], 1
    for i, a in enumerate(operands):
        if i in index_positions:
            inputs.append(_constant_indices(a, prim.name))
            continue
        n = a.size
        inputs.append(np.arange(offset, offset + n).astype(dtype).reshape(a.shape))
        table.extend(a.reshape(-1))
        offset += n
    params = dict(params)
    if "fill_value" in params and params.get("fill_value") is None:
        params["fill_value"] = 0
    with jax.ensure_compile_time_eval():
        ids = np.asarray(prim.bind(*inputs, **params))
    out = np.empty(ids.shape, dtype=object)
    for idx in np.ndindex(ids.shape):
        k = int(ids[idx])
        if k == 0:
            raise NotLowerable(f"not lowerable: primitive {prim.name} reading out of bounds")
        out[idx] = table[k - 1]
    return out


def _scatter_add(em, prim, params, operand, indices, updates, out_dtype):
    """``scatter-add`` with constant indices: each update added, in order, to its target."""
    idx = _constant_indices(indices, prim.name)
    zeros = np.zeros(operand.shape, out_dtype)
    basis = np.eye(updates.size, dtype=out_dtype).reshape((updates.size, *updates.shape))
    with jax.ensure_compile_time_eval():
        hit = np.asarray(jax.vmap(lambda e: prim.bind(zeros, idx, e, **params))(basis))
    out = operand.copy()
    flat_u = updates.reshape(-1)
    for k in range(updates.size):
        for target in zip(*np.nonzero(hit[k]), strict=True):
            out[target] = em.op("add", [out[target], flat_u[k]], out_dtype)
    return out


def _iota(params):
    shape, dim = params["shape"], params["dimension"]
    a = np.arange(shape[dim], dtype=params["dtype"])
    view = [1] * len(shape)
    view[dim] = shape[dim]
    return _obj(np.broadcast_to(a.reshape(view), shape))


def _slice(a, params):
    strides = params["strides"] or (1,) * a.ndim
    sl = tuple(
        slice(s, e, st)
        for s, e, st in zip(params["start_indices"], params["limit_indices"], strides, strict=True)
    )
    return a[sl]


def _pad(em, a, value, config):
    out = a
    for axis, (lo, hi, interior) in enumerate(config):
        n = out.shape[axis]
        size = lo + hi + n + max(n - 1, 0) * interior
        shape = list(out.shape)
        shape[axis] = max(size, 0)
        new = np.empty(shape, dtype=object)
        new[...] = value
        for i in range(n):
            j = lo + i * (interior + 1)
            if 0 <= j < size:
                src = [slice(None)] * out.ndim
                dst = [slice(None)] * out.ndim
                src[axis], dst[axis] = i, j
                new[tuple(dst)] = out[tuple(src)]
        out = new
    return out


_CALL_PARAMS = ("jaxpr", "call_jaxpr", "fun_jaxpr")


def _sub_jaxpr(eqn):
    for k in _CALL_PARAMS:
        if k in eqn.params:
            j = eqn.params[k]
            if hasattr(j, "jaxpr") and hasattr(j, "consts"):
                return j.jaxpr, j.consts
            return j, ()
    raise NotLowerable(f"not lowerable: primitive {eqn.primitive.name}")


def _eval(em: Emitter, jaxpr, consts, args):
    env = {}

    def read(v):
        if isinstance(v, jcore.Literal):
            return _obj(np.asarray(v.val, dtype=v.aval.dtype))
        return env[v]

    for v, c in zip(jaxpr.constvars, consts, strict=True):
        env[v] = c if isinstance(c, np.ndarray) and c.dtype == object else _obj(np.asarray(c))
    for v, a in zip(jaxpr.invars, args, strict=True):
        env[v] = a
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        outs = _apply(em, eqn, ins)
        if not eqn.primitive.multiple_results:
            outs = [outs]
        for v, o in zip(eqn.outvars, outs, strict=True):
            if not isinstance(v, jcore.DropVar):
                env[v] = o
    return [read(v) for v in jaxpr.outvars]


def _apply(em: Emitter, eqn, ins):
    name = eqn.primitive.name
    p = eqn.params
    outs = [v.aval for v in eqn.outvars]
    dtype = np.dtype(outs[0].dtype) if hasattr(outs[0], "dtype") else None
    if name in _BINARY or name in _UNARY_FLOAT:
        if name == "mul" and p.get("out_dtype") is not None:
            ins = [_map1(lambda s: em.convert(s, dtype), a) for a in ins]
        return _elementwise(em, name, ins, dtype)
    if name == "integer_pow":
        return _map1(lambda s: _integer_pow(em, s, p["y"]), ins[0])
    if name == "select_n":
        pred, *cases = np.broadcast_arrays(*ins)
        out = np.empty(pred.shape, dtype=object)
        for idx in np.ndindex(pred.shape):
            out[idx] = em.select(pred[idx], [c[idx] for c in cases])
        return out
    if name == "clamp":
        lo, x, hi = np.broadcast_arrays(*ins)
        return _elementwise(em, "min", [_elementwise(em, "max", [x, lo], dtype), hi], dtype)
    if name == "convert_element_type":
        return _map1(lambda s: em.convert(s, dtype), ins[0])
    if name in ("copy", "copy_p", "optimization_barrier"):
        return ins if eqn.primitive.multiple_results else ins[0]
    if name == "iota":
        return _iota(p)
    if name == "broadcast_in_dim":
        a = ins[0]
        shape = p["shape"]
        view = [1] * len(shape)
        for i, d in enumerate(p["broadcast_dimensions"]):
            view[d] = a.shape[i]
        return np.broadcast_to(a.reshape(view), shape).copy()
    if name == "reshape":
        if p.get("dimensions"):
            raise NotLowerable("not lowerable: primitive reshape with dimensions")
        return ins[0].reshape(p["new_sizes"])
    if name == "squeeze":
        return np.squeeze(ins[0], axis=tuple(p["dimensions"]))
    if name == "expand_dims":
        return np.expand_dims(ins[0], tuple(p["dimensions"]))
    if name == "transpose":
        return np.transpose(ins[0], p["permutation"]).copy()
    if name == "rev":
        return np.flip(ins[0], axis=tuple(p["dimensions"])).copy()
    if name == "slice":
        return _slice(ins[0], p).copy()
    if name == "concatenate":
        return np.concatenate(ins, axis=p["dimension"])
    if name == "stack":
        return np.stack(ins, axis=p["axis"])
    if name == "split":
        cuts = np.cumsum([int(s) for s in p["sizes"]])[:-1]
        return [s.copy() for s in np.split(ins[0], cuts, axis=p["axis"])]
    if name == "pad":
        return _pad(em, ins[0], ins[1].reshape(()).item(), p["padding_config"])
    if name == "reduce_sum":
        return _reduce(em, "add", ins[0], tuple(p["axes"]), dtype)
    if name == "reduce_max":
        return _reduce(em, "max", ins[0], tuple(p["axes"]), dtype)
    if name == "reduce_min":
        return _reduce(em, "min", ins[0], tuple(p["axes"]), dtype)
    if name == "reduce_prod":
        return _reduce(em, "mul", ins[0], tuple(p["axes"]), dtype)
    if name == "dot_general":
        return _dot_general(em, ins[0], ins[1], p, dtype)
    if name in ("dynamic_slice", "dynamic_update_slice", "gather"):
        first = 1 if name != "dynamic_update_slice" else 2
        return _by_ids(eqn.primitive, p, ins, set(range(first, len(ins))), eqn.invars[0].aval.dtype)
    if name == "scatter":
        return _by_ids(eqn.primitive, p, ins, {1}, dtype)
    if name == "scatter-add":
        return _scatter_add(em, eqn.primitive, p, ins[0], ins[1], ins[2], dtype)
    if name == "cumsum":
        a = np.moveaxis(ins[0], p["axis"], 0).copy()
        order = range(a.shape[0] - 1, 0, -1) if p.get("reverse") else range(1, a.shape[0])
        for i in order:
            prev = i + 1 if p.get("reverse") else i - 1
            a[i] = _elementwise(em, "add", [a[prev], a[i]], dtype)
        return np.moveaxis(a, 0, p["axis"])
    if name == "cond":
        index, *operands = ins
        branches = [_eval(em, b.jaxpr, b.consts, operands) for b in p["branches"]]
        if index.size != 1:
            raise NotLowerable("not lowerable: primitive cond with a batched index")
        pred = index.reshape(-1)[0]
        if _is_const(pred):
            return branches[int(pred)]
        result = []
        for k in range(len(branches[0])):
            cases = [br[k] for br in branches]
            out = np.empty(cases[0].shape, dtype=object)
            for idx in np.ndindex(out.shape):
                out[idx] = em.select(pred, [c[idx] for c in cases])
            result.append(out)
        return result
    if name == "scan":
        return _scan(em, p, ins)
    if name in (
        "jit",
        "pjit",
        "closed_call",
        "core_call",
        "remat",
        "checkpoint",
    ) or name.startswith("custom_"):
        jaxpr, consts = _sub_jaxpr(eqn)
        n = len(jaxpr.invars)
        return _eval(em, jaxpr, [_obj(np.asarray(c)) for c in consts], ins[:n])
    raise NotLowerable(f"not lowerable: primitive {name}")


def _integer_pow(em, x, y):
    if y == 0:
        return np.ones((), x.dtype)[()]
    acc, base, k = None, x, abs(y)
    while k:
        if k & 1:
            acc = base if acc is None else em.op("mul", [acc, base], x.dtype)
        k >>= 1
        if k:
            base = em.op("mul", [base, base], x.dtype)
    return em.op("div", [np.ones((), x.dtype)[()], acc], x.dtype) if y < 0 else acc


def _scan(em, p, ins):
    body = p["jaxpr"]
    nc, ncarry, length = p["num_consts"], p["num_carry"], p["length"]
    consts, carry, xs = ins[:nc], list(ins[nc : nc + ncarry]), ins[nc + ncarry :]
    ys = []
    steps = range(length - 1, -1, -1) if p["reverse"] else range(length)
    for i in steps:
        out = _eval(em, body.jaxpr, body.consts, [*consts, *carry, *(x[i] for x in xs)])
        carry, y = out[:ncarry], out[ncarry:]
        ys.append(y)
    if p["reverse"]:
        ys = ys[::-1]
    n_y = len(body.jaxpr.outvars) - ncarry
    stacked = [np.stack([y[k] for y in ys]) for k in range(n_y)]
    return [*carry, *stacked]


def lower(fn, in_avals, in_names, out_names, prefix="v", vector_dtype=None):
    """Straight-line C++ statements computing ``fn`` (arrays in, arrays out).

    ``in_avals``: ``jax.ShapeDtypeStruct`` of each input; ``in_names``: for each input a function
    ``flat index -> C++ expression`` reading that element (``lambda i: f"x[{i}]"``);
    ``out_names``: for each output a function ``flat index -> C++ lvalue``. Returns the list of
    statements (the outputs written last, every element of every output). Raises
    :class:`NotLowerable` (naming the primitive) when the jaxpr cannot be lowered.

    ``vector_dtype``: emit the vector mode instead, for ``VECTOR_PRELUDE``'s ``V`` of that float
    dtype: the same statements on ``kW`` independent instances at once (one per SIMD lane), for
    jaxprs whose run-time values are all of that dtype or boolean (``NotLowerable`` otherwise).
    """
    closed = jax.make_jaxpr(fn)(*in_avals)
    em = Emitter(prefix, vector_dtype)
    args = []
    for aval, name in zip(in_avals, in_names, strict=True):
        a = np.empty(aval.shape, dtype=object)
        flat = a.reshape(-1)
        for i in range(flat.size):
            flat[i] = Sym(name(i), aval.dtype)
        args.append(a)
    outs = _eval(em, closed.jaxpr, closed.consts, args)
    if len(outs) != len(out_names):
        raise NotLowerable(f"{len(outs)} outputs, expected {len(out_names)}")
    stores = []
    for out, name in zip(outs, out_names, strict=True):
        for i, v in enumerate(np.asarray(out).reshape(-1)):
            stores.append(f"{name(i)} = {em.text(v)};")  # may declare a constant local first
    return [*em.lines, *stores]
