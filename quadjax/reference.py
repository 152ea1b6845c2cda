"""Reference generation for the landing NMPC: target above the platform, (4.2.13) and (4.2.14)."""

from __future__ import annotations

import jax.numpy as jnp

from .environment import Environment, ugv_position

__all__ = ["landing_target", "estimate_velocity", "lead_reference", "extrapolate_reference"]


def landing_target(t, env: Environment, landing_height):
    """Reference position (3,): the platform centre at time ``t`` raised by ``landing_height`` (m)."""
    return (
        ugv_position(t, env)
        + jnp.array([0.0, 0.0, 1.0], dtype=env.ugv_position0.dtype) * landing_height
    )


def estimate_velocity(p_ref, p_ref_prev, ts):
    """Finite-difference reference velocity ``(p_ref(k) - p_ref(k-1)) / Ts`` (4.2.13)."""
    return (p_ref - p_ref_prev) / ts


def lead_reference(p_ref, v_ref, lead):
    """The target now (3,) from a report ``lead`` s old (the UGV's report reaching the controller
    late): ``p_ref + lead v_ref``, with ``v_ref`` the reference velocity estimate (4.2.13);
    ``p_ref`` itself, to the bit, when ``lead`` is 0 (:attr:`quadjax.nmpc.NMPCParams.reference_lead`)."""
    return jnp.where(lead != 0, p_ref + lead * v_ref, p_ref)


def extrapolate_reference(p_ref, v_ref, ts, horizon: int, quat_ref=None):
    """Horizon reference (horizon + 1, 13) by (4.2.14): ``p_hat(k + j) = p_ref(k) + j Ts v_hat(k)``.

    (4.2.14) as printed reads ``p_ref(k) + j v_hat(k)``; the sample time is restored so the units agree.
    ``v_ref`` (3,) is also the velocity reference at every node; the attitude reference is ``quat_ref``
    (identity ``(1, 0, 0, 0)`` by default, scalar first) and the rate reference is zero.
    ``horizon`` is static (it fixes the shape); everything else may be traced.
    """
    dtype = jnp.result_type(p_ref, v_ref)
    j = jnp.arange(horizon + 1, dtype=dtype)[:, None]
    ps = p_ref[None, :] + j * ts * v_ref[None, :]
    q = jnp.array([1.0, 0.0, 0.0, 0.0], dtype) if quat_ref is None else jnp.asarray(quat_ref, dtype)
    qs = jnp.broadcast_to(q, (horizon + 1, 4))
    vs = jnp.broadcast_to(v_ref, (horizon + 1, 3))
    ws = jnp.zeros((horizon + 1, 3), dtype)
    return jnp.concatenate([ps, qs, vs, ws], axis=1)
