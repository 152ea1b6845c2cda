"""The world around the quadrotor: ground effect (3.1.8-3.1.9), the moving UGV, and plant faults.

All of it acts on the *plant* only, after input saturation (section 5.2): the NMPC's internal model
knows none of it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .params import QuadParams, _concrete

__all__ = [
    "ground_effect",
    "Environment",
    "ugv",
    "surface_height",
    "ugv_position",
    "apply_plant_effects",
]

#: The thesis stops (3.1.9) at z / r = 0.8 (ratio ~6 for rho = 8.6), below which it diverges.
GROUND_EFFECT_MIN_RATIO = 0.8


def ground_effect(height, params: QuadParams):
    """Thrust amplification ``T_out / T_in = 1 / (1 - rho (r / (4 z))^2)`` of (3.1.9).

    Args:
      height: rotor-plane height ``z`` (m) above the surface below; clamped to ``z / r >= 0.8``
        (section 3.1), which also covers ``z <= 0``.
      params: uses ``rotor_radius`` and ``rho`` (``rho = 1`` is Cheeseman-Bennett (3.1.8)).

    Returns the factor (>= 1). Differentiable in ``height`` (zero gradient inside the clamp), ``rho``
    and ``rotor_radius``; elementwise, so it broadcasts and vmaps.
    """
    r = params.rotor_radius
    z = jnp.maximum(jnp.asarray(height), GROUND_EFFECT_MIN_RATIO * r)
    return 1.0 / (1.0 - params.rho * (r / (4.0 * z)) ** 2)


class Environment(eqx.Module):
    """Plant-side world: the UGV, ground effect switch and faults. Arrays only (vmappable).

    Fields:
      ugv_position0 (3,): platform-centre position at t = 0 (m); its z is the deck height.
      ugv_velocity (3,): constant UGV velocity (m/s), in the flat plane (z component 0).
      platform_half_size (2,): half length and half width of the deck (m); outside it the surface
        below the quadrotor is the ground at z = 0.
      ground_effect_gain: 1.0 applies (3.1.9), 0.0 switches it off (scalars let scenarios vmap).
      rotor_gain (4,): per-rotor thrust efficiency, ``diag(rotor_gain)`` of (5.5.1).

    The plant's own vehicle parameters (its true mass, inertia, rho, ...) are ``Scenario.plant``.
    """

    ugv_position0: jax.Array
    ugv_velocity: jax.Array
    platform_half_size: jax.Array
    ground_effect_gain: jax.Array
    rotor_gain: jax.Array

    def __check_init__(self):
        for name in (
            "ugv_position0",
            "ugv_velocity",
            "platform_half_size",
            "ground_effect_gain",
            "rotor_gain",
        ):
            a = _concrete(getattr(self, name))
            if a is not None and not np.all(np.isfinite(a)):
                raise ValueError(f"Environment.{name} = {a.tolist()} must be finite")
        gain = _concrete(self.rotor_gain)
        if gain is not None and not np.all(gain >= 0):
            raise ValueError(f"Environment.rotor_gain = {gain.tolist()} violates: every gain >= 0")
        hs = _concrete(self.platform_half_size)
        if hs is not None and not np.all(hs >= 0):
            raise ValueError(f"Environment.platform_half_size = {hs.tolist()} violates: >= 0")


def ugv(
    params: QuadParams,
    *,
    speed=0.5,
    heading=(1.0, 0.0),
    deck_height=0.0,
    position0=(0.0, 0.0),
    platform_half_size=(0.5, 0.5),
    ground_effect=True,
    rotor_gain=(1.0, 1.0, 1.0, 1.0),
) -> Environment:
    """Build an ``Environment``: a UGV moving at ``speed`` (m/s) along ``heading`` in the plane.

    ``params`` fixes the dtype only. Raises ``ValueError`` for a negative speed or deck height, or a
    zero heading.
    """
    if _concrete(speed) is not None and np.any(np.asarray(speed) < 0):
        raise ValueError(
            f"ugv(): speed = {speed} violates the rule: speed >= 0 (use heading for direction)"
        )
    if _concrete(deck_height) is not None and np.any(np.asarray(deck_height) < 0):
        raise ValueError(f"ugv(): deck_height = {deck_height} violates the rule: deck_height >= 0")
    h = np.asarray(heading, dtype=float)
    if h.shape != (2,) or not np.linalg.norm(h) > 0:
        raise ValueError(f"ugv(): heading = {heading} must be a non-zero 2-vector")
    h = h / np.linalg.norm(h)
    dtype = jnp.zeros(()).dtype
    vel = jnp.asarray(speed, dtype) * jnp.asarray([h[0], h[1], 0.0], dtype)
    pos0 = jnp.asarray([position0[0], position0[1], deck_height], dtype)
    return Environment(
        ugv_position0=pos0,
        ugv_velocity=vel,
        platform_half_size=jnp.asarray(platform_half_size, dtype),
        ground_effect_gain=jnp.asarray(1.0 if ground_effect else 0.0, dtype),
        rotor_gain=jnp.asarray(rotor_gain, dtype),
    )


def ugv_position(t, env: Environment):
    """Platform-centre position (3,) at time ``t`` (s): ``p0 + t v``."""
    return env.ugv_position0 + t * env.ugv_velocity


def surface_height(position, t, env: Environment):
    """Height (m) of the surface below ``position``: the deck inside its footprint, else the ground (0)."""
    c = ugv_position(t, env)
    inside = jnp.all(jnp.abs(position[:2] - c[:2]) <= env.platform_half_size)
    return jnp.where(inside, c[2], jnp.zeros_like(c[2]))


def apply_plant_effects(thrust_sat, x, t, params: QuadParams, env: Environment):
    """Thrusts produced at the rotors from the saturated command (section 5.2, (5.5.1), (3.1.9)).

    Rotor faults scale the command, then ground effect multiplies *positive* thrust only (a reversed
    rotor pushes air upward, so the cushion of (3.1.9) does not apply to it; the model is lift
    amplification). Height is taken above the surface below the quadrotor.
    """
    t_rotor = env.rotor_gain * thrust_sat
    height = x[2] - surface_height(x[:3], t, env)
    factor = 1.0 + env.ground_effect_gain * (ground_effect(height, params) - 1.0)
    return jnp.where(t_rotor > 0, factor * t_rotor, t_rotor)
