"""Fixed-step RK4 (4.1.5) with zero-order-hold input and quaternion renormalisation; scan rollouts."""

from __future__ import annotations

import jax.numpy as jnp

from .dynamics import LAYOUT, check_input, check_state, dynamics
from .mpc import ddp
from .params import QuadParams
from .rotations import quat_normalize

__all__ = ["rk4_step", "rk4_increment", "rollout", "renormalize"]


def renormalize(x):
    """Project the quaternion block (``LAYOUT.quaternion``) of a state (n,) of any model's
    layout onto the unit sphere; the other blocks are copied."""
    q = LAYOUT.quaternion
    return jnp.concatenate([x[: q.start], quat_normalize(x[q]), x[q.stop :]])


def rk4_step(x, u, params: QuadParams, ts, vector_field=dynamics):
    """One classical Runge-Kutta step (4.1.5) of length ``ts`` (s) with ``u`` held constant.

    Args:
      x: (13,) state; u: (4,) rotor thrusts (N); params: ``QuadParams``; ts: step (s), may be traced.
      vector_field: ``(x, u, params) -> xdot``; the quadrotor model by default.

    Returns the (13,) next state with its quaternion renormalised (the discrete model ``f_k`` of (4.1.6)).
    Local error O(ts^5), global O(ts^4). Differentiable in every argument but ``vector_field``.
    """
    check_state(x)
    check_input(u)
    return renormalize(rk4_increment(lambda y: vector_field(y, u, params), x, ts))


def rk4_increment(f, x, ts):
    """``x + ts/6 (k1 + 2 k2 + 2 k3 + k4)`` of ``dx/dt = f(x)`` (no projection): the classical
    Runge-Kutta step shared by :func:`rk4_step` and :meth:`quadjax.QuadrotorModel.step`."""
    k1 = f(x)
    k2 = f(x + 0.5 * ts * k1)
    k3 = f(x + 0.5 * ts * k2)
    k4 = f(x + ts * k3)
    return x + (ts / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(x0, us, params: QuadParams, ts, vector_field=dynamics):
    """Open-loop RK4 rollout of a control sequence with ``lax.scan``.

    Args: x0 (13,); us (N, 4) thrusts held for ``ts`` each. Returns (N + 1, 13) states, ``x0`` first:
    the solver's :func:`quadjax.mpc.ddp.rollout` of :func:`rk4_step` (the one rollout;
    :meth:`quadjax.QuadrotorModel.rollout` is the same of the model's step).
    """
    check_state(x0, "x0")
    if us.ndim != 2 or us.shape[1] != 4:
        raise ValueError(f"us must have shape (N, 4), got {us.shape}")
    step = lambda x, u, a: rk4_step(x, u, *a, vector_field)  # noqa: E731
    return ddp.rollout(step, x0, us, (params, ts))
