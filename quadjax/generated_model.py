"""Compiled kernels for any model, generated from its JAX step (:mod:`quadjax.codegen`).

:meth:`quadjax.QuadrotorModel.kernels` returns these for every model but the stock class (which
keeps its hand-written ``quadrotor.cc``): the model's :meth:`~quadjax.QuadrotorModel.step` and
:meth:`~quadjax.QuadrotorModel.step_jacobian` (forward mode, ``jax.jacfwd`` over the states the
field reads) are traced for the kernel's dtype and the shapes of the model's array fields and
of ``QuadParams``, lowered to straight-line C++ (one scalar local per array element, the
Jacobian's structural zeros folded away), pasted in front of ``generated_harness.h`` (the FFI
handlers: the Jacobians of all stages, the DDP forward pass) and compiled by
:class:`quadjax.mpc.native.NativeLibrary` into the kernel cache, keyed by the source. The
model's array fields, every ``QuadParams`` leaf and ``ts`` are runtime inputs (packed per lane,
as :func:`quadjax.native_model.pack_params` does for the stock kernels), so one library serves
every parameter value and ``vmap`` over parameters and models works. Derivatives are the JAX
reference's (``jax.custom_jvp``, as in :mod:`quadjax.native_model`).

The kernels take ``(model, params, ts)`` (``ModelKernels(model_argument=True)``). A model whose
jaxpr holds a primitive the generator does not lower (a ``while_loop``, run-time indexing, ...)
gets the JAX path: :func:`unavailable_reason` names the primitive, and
:func:`quadjax.model.native_kernels` warns with it; so do kernels that disagree with the JAX step
at first use.
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import codegen
from .model import KERNEL_PROVIDERS, ModelKernels
from .mpc import ddp, native
from .native_model import call_ocp_step
from .validation import default_float

__all__ = ["kernels_for", "unavailable_reason", "generate_source", "probe_model", "ocp_step"]

HARNESS = Path(__file__).with_name("generated_harness.h")
#: the fused iteration's and the stand-alone handlers' templates, pasted in front of the harness
#: (``ocp_step.h`` includes ``riccati.h``, which includes ``ffi_parallel.h``)
FUSED_HEADERS = (native.RICCATI_HEADER, Path(__file__).with_name("ocp_step.h"),
                 Path(__file__).with_name("model_handlers.h"))
#: bytes of one SIMD vector of the Jacobian kernel (``kW`` stages at once)
VECTOR_BYTES = 64

_LOCK = threading.Lock()
_GENERATED: dict = {}  # structure key -> _Generated or the NotLowerable raised
_LIBRARIES: dict = {}  # source hash -> NativeLibrary


class _Generated:
    """One model structure's generated source, its library and how to pack its inputs."""

    def __init__(self, source: str, name: str, n_params: int):
        self.source = source
        self.digest = hashlib.sha256(source.encode()).hexdigest()[:16]
        self.n_params = n_params
        self.jacobians_target = f"quadjax_gen_{self.digest}_jacobians"
        self.rollout_target = f"quadjax_gen_{self.digest}_rollout"
        self.ocp_step_target = f"quadjax_gen_{self.digest}_ocp_step"
        self.name = name

    def library(self) -> native.NativeLibrary:
        with _LOCK:
            if self.digest not in _LIBRARIES:
                folder = native.cache_dir() / "generated"
                path = folder / f"{self.name}-{self.digest}.cc"
                if not path.exists():
                    folder.mkdir(parents=True, exist_ok=True)
                    tmp = path.with_name(f"{path.name}.tmp{os.getpid()}.{threading.get_ident()}")
                    tmp.write_text(self.source)
                    tmp.replace(path)
                _LIBRARIES[self.digest] = native.NativeLibrary(
                    f"generated-{self.name}",
                    [path],
                    {
                        self.jacobians_target: "QuadjaxGeneratedJacobians",
                        self.rollout_target: "QuadjaxGeneratedRollout",
                        self.ocp_step_target: "QuadjaxGeneratedOcpStep",
                    },
                )
            return _LIBRARIES[self.digest]


def _split(model):
    return eqx.partition(model, eqx.is_array)


def _leaves(dyn, params, ts):
    return jax.tree.flatten((dyn, params, jnp.asarray(ts)))


def _aval(leaf, dtype):
    kind = jnp.dtype(leaf.dtype).kind
    return jax.ShapeDtypeStruct(jnp.shape(leaf), dtype if kind == "f" else leaf.dtype)


def _pack(dyn, params, ts, dtype):
    """Every array field of the model, every ``QuadParams`` leaf and ``ts``, flat, at ``dtype``."""
    leaves, _ = _leaves(dyn, params, ts)
    return jnp.concatenate([jnp.ravel(jnp.asarray(a)).astype(dtype) for a in leaves])


def generate_source(model, params, ts, dtype) -> str:
    """The C++ source of ``model``'s kernels for ``dtype`` (shapes from the arguments, which may
    be tracers). Raises :class:`quadjax.codegen.NotLowerable` when a primitive does not lower."""
    return _generated(model, params, ts, jnp.dtype(dtype)).source


def _structure_key(static, dyn, params, ts, dtype):
    leaves, treedef = _leaves(dyn, params, ts)
    avals = tuple((jnp.shape(a), jnp.dtype(a.dtype).name) for a in leaves)
    try:
        hash(static)
    except TypeError:
        static = id(static)
    return (type(static), static, treedef, avals, jnp.dtype(dtype).name)


def _generated(model, params, ts, dtype) -> _Generated:
    dyn, static = _split(model)
    key = _structure_key(static, dyn, params, ts, dtype)
    if key not in _GENERATED:
        try:
            _GENERATED[key] = _generate(static, dyn, params, ts, dtype)
        except codegen.NotLowerable as e:
            _GENERATED[key] = e
        except Exception as e:  # a trace that fails for these shapes: not lowerable either
            _GENERATED[key] = codegen.NotLowerable(f"tracing failed: {type(e).__name__}: {e}")
    found = _GENERATED[key]
    if isinstance(found, Exception):
        raise found
    return found


def _generate(static, dyn, params, ts, dtype) -> _Generated:
    leaves, treedef = _leaves(dyn, params, ts)
    n, m = static.state_dim, static.input_dim
    avals = [_aval(a, dtype) for a in leaves]
    offsets = np.cumsum([0] + [int(np.prod(a.shape, dtype=np.int64)) for a in avals])
    ct = codegen.c_type(dtype)

    def rebuild(flat):
        d, p, t = jax.tree.unflatten(treedef, flat)
        return eqx.combine(d, static), p, t

    def step(x, u, *flat):
        model, p, t = rebuild(flat)
        return model.step(x, u, p, t)

    def jacobian(x, u, *flat):
        model, p, t = rebuild(flat)
        fx, fu = model.step_jacobian(x, u, p, t)
        return jnp.concatenate([fx, fu], axis=1)

    def reader(k, aval):
        if aval.dtype == dtype:
            return lambda i: f"p[{offsets[k] + i}]"
        return lambda i: f"static_cast<{codegen.c_type(aval.dtype)}>(p[{offsets[k] + i}])"

    x_aval, u_aval = jax.ShapeDtypeStruct((n,), dtype), jax.ShapeDtypeStruct((m,), dtype)
    in_names = [lambda i: f"x[{i}]", lambda i: f"u[{i}]"]
    in_names += [reader(k, a) for k, a in enumerate(avals)]
    all_avals = [x_aval, u_aval, *avals]
    bodies = {}
    for name, fn, out in (("step", step, "xn"), ("jacobian", jacobian, "F")):
        bodies[name] = codegen.lower(fn, all_avals, in_names, [lambda i, o=out: f"{o}[{i}]"])
    # the Jacobian again, kW stages at once in SIMD lanes, when every value is a float or a mask
    v_names = [lambda i: f"X[{i}]", lambda i: f"U[{i}]"]
    v_names += [lambda i, k=k: f"P[{offsets[k] + i}]" for k in range(len(avals))]
    try:
        if any(a.dtype != dtype for a in avals):
            raise codegen.NotLowerable("not vectorisable: a non-float input")
        vector = codegen.lower(
            jacobian, all_avals, v_names, [lambda i: f"F[{i}]"], vector_dtype=dtype
        )
    except codegen.NotLowerable:
        vector = None
    cls = type(static).__name__
    header = (
        f"// Generated by quadjax.generated_model from {cls}.step and {cls}.step_jacobian\n"
        f"// ({jnp.dtype(dtype).name}, {n} states, {m} inputs, {int(offsets[-1])} packed inputs).\n"
        "// Do not edit: regenerated from the model's jaxpr when the model changes.\n"
    )
    parallel = native.PARALLEL_HEADER.read_text()
    ffi_type = {"float64": "F64", "float32": "F32"}[jnp.dtype(dtype).name]
    sig = f"const {ct}* __restrict x, const {ct}* __restrict u, const {ct}* __restrict p"
    src = [
        header,
        "#include <cmath>\n#include <cstdint>\n#include <limits>\n#include <string>\n"
        "#include <type_traits>\n",
        parallel,
        '#include "xla/ffi/api/ffi.h"\nnamespace ffi = xla::ffi;\n',
        "namespace {\n",
        f"using T = {ct};\n",
        f"constexpr int64_t kStates = {n}, kInputs = {m}, kParams = {max(int(offsets[-1]), 1)};\n",
        f"constexpr ffi::DataType kType = ffi::DataType::{ffi_type};\n",
        codegen.PRELUDE,
        f"void step({sig}, T* __restrict xn) {{\n  " + "\n  ".join(bodies["step"]) + "\n}\n",
        f"void jacobian({sig}, T* __restrict F) {{\n  " + "\n  ".join(bodies["jacobian"]) + "\n}\n",
        f"constexpr int kW = {VECTOR_BYTES} / sizeof(T);\n",
        codegen.VECTOR_PRELUDE,
        f"constexpr bool kVectorJacobian = {'true' if vector else 'false'};\n",
        "void jacobian_v(const V* __restrict X, const V* __restrict U, const V* __restrict P, "
        "V* __restrict F) {\n  " + "\n  ".join(vector or []) + "\n}\n",
        "}  // namespace\n",
        *(_pasted(h) for h in FUSED_HEADERS),
        HARNESS.read_text(),
    ]
    name = f"{cls.lower()}-{jnp.dtype(dtype).name}"
    return _Generated("\n".join(src), name, int(offsets[-1]))


def _pasted(header: Path) -> str:
    """A header's text without its includes of the project's own headers (pasted before it)."""
    lines = header.read_text().splitlines(keepends=True)
    own = ('#include "mpc/', '#include "ffi_parallel.h"', '#include "riccati.h"')
    return "".join(line for line in lines if not line.startswith(own))


def _ready(model, params, ts, dtype) -> _Generated:
    gen = _generated(model, params, ts, dtype)
    gen.library().require(f"the generated kernels of {type(model).__name__}")
    return gen


def _pack_for(gen, dyn, params, ts, dtype):
    prm = _pack(dyn, params, ts, dtype)
    return prm if gen.n_params else jnp.zeros((1,), dtype)


def _check(name, a, shape):
    if a.shape != shape:
        raise ValueError(f"{name}: operand of shape {a.shape}, expected {shape}")


def _jacobians_reference(static, xs, us, dargs):
    dyn, params, ts = dargs
    model = eqx.combine(dyn, static)
    jac = lambda x, u, a: model.step_jacobian(x, u, *a)  # noqa: E731
    return ddp.stage_jacobians(jac, xs, us, (params, ts))


def _rollout_reference(static, xs, us, ks, Ks, lower, upper, alpha, dargs):
    dyn, params, ts = dargs
    model = eqx.combine(dyn, static)
    step = lambda x, u, a: model.step(x, u, *a)  # noqa: E731
    return ddp.policy_rollout(step, xs, us, ks, Ks, lower, upper, alpha, (params, ts))


@functools.cache
def _custom(static):
    """The ``custom_jvp`` kernels for one static part of a model (its array fields are inputs)."""
    n, m = static.state_dim, static.input_dim

    @jax.custom_jvp
    def jacobians(xs, us, dargs):
        dyn, params, ts = dargs
        dtype = xs.dtype
        N = xs.shape[0]
        _check("xs", xs, (N, n))
        _check("us", us, (N, m))
        gen = _ready(eqx.combine(dyn, static), params, ts, dtype)
        out = jax.ShapeDtypeStruct((N, n, n + m), dtype)
        return jax.ffi.ffi_call(gen.jacobians_target, out, vmap_method="broadcast_all")(
            xs, us.astype(dtype), _pack_for(gen, dyn, params, ts, dtype)
        )

    @jacobians.defjvp
    def _(primals, tangents):
        # primal outputs from the kernel: see quadjax.mpc.native._sweep_jvp
        ref = functools.partial(_jacobians_reference, static)
        _, t_out = jax.jvp(ref, primals, tangents)
        return jacobians(*primals), t_out

    @jax.custom_jvp
    def rollout(xs, us, ks, Ks, lower, upper, alpha, dargs):
        dyn, params, ts = dargs
        dtype = xs.dtype
        N = us.shape[0]
        for name, a, shape in (
            ("xs", xs, (N + 1, n)),
            ("us", us, (N, m)),
            ("ks", ks, (N, m)),
            ("Ks", Ks, (N, m, n)),
            ("lower", lower, (N, m)),
            ("upper", upper, (N, m)),
            ("alpha", jnp.asarray(alpha), ()),
        ):
            _check(name, a, shape)
        gen = _ready(eqx.combine(dyn, static), params, ts, dtype)
        out = (jax.ShapeDtypeStruct((N + 1, n), dtype), jax.ShapeDtypeStruct((N, m), dtype))
        ops = [jnp.asarray(a).astype(dtype) for a in (xs, us, ks, Ks, lower, upper, alpha)]
        return jax.ffi.ffi_call(gen.rollout_target, out, vmap_method="broadcast_all")(
            *ops, _pack_for(gen, dyn, params, ts, dtype)
        )

    @rollout.defjvp
    def _(primals, tangents):
        ref = functools.partial(_rollout_reference, static)
        _, t_out = jax.jvp(ref, primals, tangents)
        return rollout(*primals), t_out

    def ocp_step(xs, us, cost, mu, K, lower, upper, dargs, xref, xref_terminal, q, r, u_ref,
                 q_terminal, options, boxqp_iters):
        # no derivative rule: quadjax.mpc.ddp differentiates the unfused iteration instead
        dyn, params, ts = dargs
        gen = _ready(eqx.combine(dyn, static), params, ts, xs.dtype)
        return call_ocp_step(
            gen.ocp_step_target, n, m, lambda dtype: _pack_for(gen, dyn, params, ts, dtype), xs,
            us, cost, mu, K, lower, upper, xref, xref_terminal, q, r, u_ref, q_terminal, options,
            boxqp_iters,
        )

    return jacobians, rollout, ocp_step


def _bound(static):
    try:
        return _custom(static)
    except TypeError:  # an unhashable static part: no cache
        return _custom.__wrapped__(static)


def stage_jacobians(xs, us, args):
    """``F`` (N, n, n + m) of every stage by the generated kernel, ``args = (model, params, ts)``;
    the reference is :func:`quadjax.mpc.ddp.stage_jacobians` of ``model.step_jacobian``."""
    model, params, ts = args
    dyn, static = _split(model)
    return _bound(static)[0](xs, us, (dyn, params, ts))


def policy_rollout(xs, us, ks, Ks, lower, upper, alpha, args):
    """The DDP forward pass (:func:`quadjax.mpc.ddp.policy_rollout` of ``model.step``) by the
    generated kernel, ``args = (model, params, ts)``."""
    model, params, ts = args
    dyn, static = _split(model)
    return _bound(static)[1](xs, us, ks, Ks, lower, upper, alpha, (dyn, params, ts))


def ocp_step(xs, us, cost, mu, K, lower, upper, args, xref, xref_terminal, q, r, u_ref, q_terminal,
             options, boxqp_iters):
    """One Gauss-Newton iteration of the OCP on a generated model as one kernel (``ocp_step.h``),
    ``args = (model, params, ts)``; otherwise :func:`quadjax.native_model.ocp_step` for ``n``
    states and ``m`` inputs (the state error of :func:`quadjax.ocp.state_error`)."""
    model, params, ts = args
    dyn, static = _split(model)
    return _bound(static)[2](xs, us, cost, mu, K, lower, upper, (dyn, params, ts), xref,
                             xref_terminal, q, r, u_ref, q_terminal, options, boxqp_iters)


def probe_model(model):
    """The instance the first-use check runs on: ``type(model)()`` (unbatched, concrete), else
    ``model`` itself (which must then be one unbatched, concrete model)."""
    try:
        return type(model)()
    except Exception:
        return model


def unavailable_reason(model, dtype=None) -> str | None:
    """``None`` when ``model``'s kernels generate for ``dtype`` (default: JAX's default float),
    else why not (``"not lowerable: primitive while"``, ``"disabled by QUADJAX_NATIVE=0"``).
    Generates (Python only); the compiler runs at the kernels' first call."""
    import os

    from .params import crazyflie

    if os.environ.get("QUADJAX_NATIVE", "1") == "0":
        return "disabled by QUADJAX_NATIVE=0"
    dtype = jnp.dtype(dtype or default_float())
    probe = probe_model(model)
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), crazyflie())
    try:
        with jax.ensure_compile_time_eval():
            _generated(probe, params, jnp.asarray(0.01, dtype), dtype)
    except codegen.NotLowerable as e:
        return str(e)
    return None


def kernels_for(model):
    """The generated :class:`quadjax.ModelKernels` of ``model``'s class (built lazily)."""
    return ModelKernels(
        stage_jacobians=stage_jacobians,
        policy_rollout=policy_rollout,
        unavailable_reason=functools.partial(unavailable_reason, model),
        model_argument=True,
        ocp_step=ocp_step,
    )


KERNEL_PROVIDERS["generated"] = kernels_for
KERNEL_PROVIDERS["probe"] = probe_model
