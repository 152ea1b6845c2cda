"""The stock quadrotor model's RK4 step Jacobians and closed-loop rollouts as compiled CPU kernels.

These are the kernels of :class:`quadjax.QuadrotorModel` (its ``kernels()``; a subclass does not
inherit them). ``quadrotor.cc`` holds the model of :func:`quadjax.dynamics.dynamics` integrated by
:func:`quadjax.integrate.rk4_step` in C++, for the two places where the NMPC solver spends its time
outside the Riccati sweep: the step Jacobians of every stage (forward mode, 14 tangent rows pushed
through the RK4 stages by the field's written-out Jacobian) and
the rollouts of the DDP forward pass. The JAX functions stay the model and the reference: these
kernels compute the same numbers to round-off (``tests/test_native.py`` holds them to it), and every
derivative of their results is the derivative of the JAX reference (``jax.custom_jvp``), so ``grad``,
``jacfwd`` and ``vmap`` of a solve behave as without them. This module declares their library
(:class:`quadjax.mpc.native.NativeLibrary`: same cache as the Riccati sweep, same
``QUADJAX_NATIVE=0`` switch); they are used by ``SolverConfig(integrator="auto")`` on the CPU
once :func:`quadjax.model.native_kernels` has checked them.

Only the prediction model of the OCP is here (no ground effect, no rotor fault, no disturbance: the
NMPC does not know them); the closed-loop plant stays in JAX.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .model import KERNEL_PROVIDERS, ModelKernels, QuadrotorModel
from .mpc import ddp, native
from .params import QuadParams, torque_map

__all__ = [
    "pack_params",
    "step_jacobian",
    "stage_jacobians",
    "policy_rollout",
    "stage_jacobians_reference",
    "policy_rollout_reference",
    "ocp_step",
    "OCP_STEP_SCALARS",
    "call_ocp_step",
]

N_PACKED = 19

#: The compiled library of this module's kernels (``quadrotor.cc``).
LIBRARY = native.NativeLibrary(
    "quadrotor",
    [Path(__file__).with_name("quadrotor.cc"), Path(__file__).with_name("ocp_step.cc")],
    {
        "quadjax_rk4_jacobians": "QuadjaxRk4Jacobians",
        "quadjax_policy_rollout": "QuadjaxPolicyRollout",
        "quadjax_ocp_step": "QuadjaxOcpStep",
    },
    headers=[
        native.PARALLEL_HEADER,
        native.RICCATI_HEADER,
        Path(__file__).with_name("quadrotor.h"),
        Path(__file__).with_name("ocp_step.h"),
        Path(__file__).with_name("model_handlers.h"),
    ],
)


def _stock():
    return QuadrotorModel()


def pack_params(params: QuadParams, ts, dtype):
    """``[m, g, C_d, Jx, Jy, Jz, P (3 x 4 row-major), ts]`` (19,) as the kernels read them."""
    scalars = jnp.stack([params.mass, params.gravity, params.drag]).astype(dtype)
    P = torque_map(params).astype(dtype)
    return jnp.concatenate(
        [scalars, params.inertia.astype(dtype), P.reshape(12), jnp.asarray(ts, dtype)[None]]
    )


def _step(x, u, args):
    params, ts = args
    return _stock().step(x, u, params, ts)


def step_jacobian(x, u, args):
    """The stock model's step Jacobian ``(f_x (13, 13), f_u (13, 4))``, ``args = (params, ts)``
    (:meth:`quadjax.QuadrotorModel.step_jacobian`: no tangents through the position)."""
    params, ts = args
    return _stock().step_jacobian(x, u, params, ts)


def stage_jacobians_reference(xs, us, args):
    """``F`` (N, 13, 17) ``[f_x f_u]`` of every stage, in JAX (the reference)."""
    return ddp.stage_jacobians(step_jacobian, xs, us, args)


def policy_rollout_reference(xs, us, ks, Ks, lower, upper, alpha, args):
    """The DDP forward pass of the quadrotor (``ddp.policy_rollout``), in JAX (the reference)."""
    return ddp.policy_rollout(_step, xs, us, ks, Ks, lower, upper, alpha, args)


def _require():
    LIBRARY.require("the native quadrotor kernels")


def _check(name, a, shape):
    if a.shape != shape:
        raise ValueError(f"{name}: operand of shape {a.shape}, expected {shape}")


@jax.custom_jvp
def _jacobians(xs, us, args):
    _require()
    params, ts = args
    dtype = xs.dtype
    N = xs.shape[0]
    _check("xs", xs, (N, 13))
    _check("us", us, (N, 4))
    out = jax.ShapeDtypeStruct((N, 13, 17), dtype)
    return jax.ffi.ffi_call("quadjax_rk4_jacobians", out, vmap_method="broadcast_all")(
        xs, us.astype(dtype), pack_params(params, ts, dtype)
    )


@_jacobians.defjvp
def _jacobians_jvp(primals, tangents):
    # primal outputs from the kernel: see native._sweep_jvp (a jax batching pitfall)
    _, t_out = jax.jvp(stage_jacobians_reference, primals, tangents)
    return _jacobians(*primals), t_out


@jax.custom_jvp
def _rollout(xs, us, ks, Ks, lower, upper, alpha, args):
    _require()
    params, ts = args
    dtype = xs.dtype
    N = us.shape[0]
    for name, a, shape in (
        ("xs", xs, (N + 1, 13)),
        ("us", us, (N, 4)),
        ("ks", ks, (N, 4)),
        ("Ks", Ks, (N, 4, 13)),
        ("lower", lower, (N, 4)),
        ("upper", upper, (N, 4)),
        ("alpha", jnp.asarray(alpha), ()),
    ):
        _check(name, a, shape)
    out = (jax.ShapeDtypeStruct((N + 1, 13), dtype), jax.ShapeDtypeStruct((N, 4), dtype))
    ops = [jnp.asarray(a).astype(dtype) for a in (xs, us, ks, Ks, lower, upper, alpha)]
    return jax.ffi.ffi_call("quadjax_policy_rollout", out, vmap_method="broadcast_all")(
        *ops, pack_params(params, ts, dtype)
    )


@_rollout.defjvp
def _rollout_jvp(primals, tangents):
    _, t_out = jax.jvp(policy_rollout_reference, primals, tangents)
    return _rollout(*primals), t_out


def stage_jacobians(xs, us, args):
    """:func:`stage_jacobians_reference` computed by the C++ kernel (``args = (params, ts)``).

    Differentiable (through the reference) and vmappable; ``RuntimeError`` when the kernels are
    unavailable (``LIBRARY.unavailable_reason()``)."""
    return _jacobians(xs, us, args)


def policy_rollout(xs, us, ks, Ks, lower, upper, alpha, args):
    """:func:`policy_rollout_reference` computed by the C++ kernel (``args = (params, ts)``)."""
    return _rollout(xs, us, ks, Ks, lower, upper, alpha, args)


#: the scalar outputs of :func:`ocp_step` (``ocp_step.cc``), in order
OCP_STEP_SCALARS = ("cost", "mu", "pred", "step_norm", "done", "nonfinite", "ls_dead", "iters")


def ocp_step(xs, us, cost, mu, K, lower, upper, args, xref, xref_terminal, q, r, u_ref, q_terminal,
             options, boxqp_iters):
    """One Gauss-Newton iteration of the quadrotor OCP on the stock model as one C++ kernel
    (``ocp_step.cc``): the linearisation, the cost terms, the Riccati sweep, the line search and
    the regularisation update of ``ddp.BoxDDP.step`` for the residual of ``ocp._stage_residual``.

    ``xs`` (N + 1, 13), ``us`` (N, 4), ``cost``, ``mu``, ``K`` (N, 4, 13): the iterate;
    ``lower``/``upper`` (N, 4); ``args = (params, ts)``; ``xref`` (N, 13) and
    ``xref_terminal`` (13,) (the stages' and the last reference state), ``q`` (N, 13),
    ``r``/``u_ref`` (N, 4), ``q_terminal`` (13,): the cost; ``options``: ``[armijo, rtol, atol,
    mu_factor, mu_min, mu_max, stall, *steps]`` (``ocp`` packs them). Returns ``(xs, us, K,
    scalars)``, ``scalars`` (8,) ordered as :data:`OCP_STEP_SCALARS` (flags as 0 / 1). No
    derivative rule: ``ddp`` differentiates the unfused iteration instead."""
    _require()
    params, ts = args
    return call_ocp_step(
        "quadjax_ocp_step", 13, 4, lambda dtype: pack_params(params, ts, dtype), xs, us, cost, mu,
        K, lower, upper, xref, xref_terminal, q, r, u_ref, q_terminal, options, boxqp_iters,
    )


#: the options ahead of the line search's steps (``[armijo, rtol, atol, mu_factor, mu_min,
#: mu_max, stall]``, ``kStepsOpt`` of ``ocp_step.h``)
N_OCP_STEP_OPTIONS = 7


def call_ocp_step(target, n, m, packed, xs, us, cost, mu, K, lower, upper, xref, xref_terminal,
                  q, r, u_ref, q_terminal, options, boxqp_iters):
    """The FFI call of a fused-iteration kernel (``ocp_step.h``) for ``n`` states and ``m``
    inputs: the operands checked and cast to ``xs``'s dtype, ``packed(dtype)`` the kernel's packed
    parameters. What :func:`ocp_step` and the generated models' kernels share."""
    dtype = xs.dtype
    N = us.shape[0]
    shapes = (("xs", xs, (N + 1, n)), ("us", us, (N, m)), ("cost", cost, ()), ("mu", mu, ()),
              ("K", K, (N, m, n)), ("lower", lower, (N, m)), ("upper", upper, (N, m)),
              ("xref", xref, (N, n)), ("xref_terminal", xref_terminal, (n,)),
              ("q", q, (N, n)), ("r", r, (N, m)),
              ("u_ref", u_ref, (N, m)), ("q_terminal", q_terminal, (n,)))
    for name, a, shape in shapes:
        _check(name, jnp.asarray(a), shape)
    ops = [jnp.asarray(a).astype(dtype) for _, a, _ in shapes]
    ops.insert(7, packed(dtype))
    ops.append(jnp.asarray(options, dtype))
    out = (
        jax.ShapeDtypeStruct((N + 1, n), dtype),
        jax.ShapeDtypeStruct((N, m), dtype),
        jax.ShapeDtypeStruct((N, m, n), dtype),
        jax.ShapeDtypeStruct((len(OCP_STEP_SCALARS),), dtype),
    )
    nsteps = ops[-1].shape[0] - N_OCP_STEP_OPTIONS
    return jax.ffi.ffi_call(target, out, vmap_method="broadcast_all")(
        *ops, boxqp_iters=np.int64(boxqp_iters), nsteps=np.int64(nsteps)
    )


def _kernels():
    return ModelKernels(
        stage_jacobians=stage_jacobians,
        policy_rollout=policy_rollout,
        unavailable_reason=LIBRARY.unavailable_reason,
        ocp_step=ocp_step,
        identity=LIBRARY.library_path,
    )


#: What :meth:`quadjax.QuadrotorModel.kernels` returns.
KERNELS = _kernels()
KERNEL_PROVIDERS["stock"] = KERNELS
