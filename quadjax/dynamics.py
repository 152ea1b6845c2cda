"""Continuous-time quadrotor model (2.3.10) with rotor-thrust inputs (3.1.2-3.1.4) and linear drag (4.3.1)."""

from __future__ import annotations

import jax.numpy as jnp

from .params import QuadParams, torque_map
from .rotations import quat_multiply, quat_to_rotmat

__all__ = [
    "STATE_DIM",
    "INPUT_DIM",
    "dynamics",
    "split_state",
    "check_state",
    "check_input",
    "hover_state",
]

STATE_DIM = 13
INPUT_DIM = 4


def check_state(x, name="x"):
    """Raise ``ValueError`` at trace time unless ``x`` has shape (13,)."""
    if jnp.shape(x) != (STATE_DIM,):
        raise ValueError(
            f"{name} must have shape (13,) = [p(3), q(4) scalar first, v(3), omega(3)], got "
            f"{jnp.shape(x)}; batch with jax.vmap"
        )


def check_input(u, name="u"):
    """Raise ``ValueError`` at trace time unless ``u`` has shape (4,)."""
    if jnp.shape(u) != (INPUT_DIM,):
        raise ValueError(
            f"{name} must have shape (4,) = rotor thrusts [T0, T1, T2, T3] in N, got {jnp.shape(u)}; "
            "batch with jax.vmap"
        )


def split_state(x):
    """``x -> (p_w, quat_wb, v_w, omega_b)``."""
    return x[0:3], x[3:7], x[7:10], x[10:13]


def dynamics(x, u, params: QuadParams):
    """State derivative ``xdot = f(x, u)`` of the 13-state quadrotor (2.3.10), (3.1.2)-(3.1.4), (4.3.1).

    Args:
      x: (13,) state ``[p_w (m), quat_wb (unit, scalar first), v_w (m/s), omega_b (rad/s)]``.
      u: (4,) rotor thrusts ``T_i`` (N) as produced at the rotors (after saturation, ground effect and
        faults: this function applies no limits).
      params: ``QuadParams``.

    Returns:
      (13,) ``[v, 1/2 q o (0, omega), -g e3 + R(q) (0, 0, sum T)/m - C_d v / m,
      J^-1 (-omega x J omega + P T)]``.

    ``omega`` is the body-frame rate (the quaternion kinematics ``q o (0, omega)`` make it so).
    Drag reads Table 5.1's ``C_d`` in kg/s as a force ``-C_d v``, hence the ``1/m``.
    Differentiable in ``x``, ``u`` and every field of ``params``; vmap over any of them.
    """
    check_state(x)
    check_input(u)
    p, q, v, w = split_state(x)
    R = quat_to_rotmat(q)
    thrust = jnp.sum(u)
    acc = R[:, 2] * (thrust / params.mass) - params.drag / params.mass * v
    acc = acc.at[2].add(-params.gravity)
    qdot = 0.5 * quat_multiply(q, jnp.concatenate([jnp.zeros_like(w[:1]), w]))
    J = params.inertia
    tau = torque_map(params) @ u
    wdot = (tau - jnp.cross(w, J * w)) / J
    return jnp.concatenate([v, qdot, acc, wdot])


def hover_state(position=(0.0, 0.0, 0.0), dtype=None):
    """A level state at rest at ``position`` (m): ``[p, (1, 0, 0, 0), 0, 0]``."""
    dtype = dtype or jnp.zeros(()).dtype
    p = jnp.asarray(position, dtype=dtype)
    return jnp.concatenate([p, jnp.array([1.0, 0, 0, 0], dtype), jnp.zeros(6, dtype)])
