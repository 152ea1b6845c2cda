"""The world around the quadrotor: ground effect (3.1.8-3.1.9), the moving UGV, and plant faults.

All of it acts on the *plant* only, after input saturation (section 5.2): the NMPC's internal model
knows none of it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .params import QuadParams
from .validation import (
    check_bool,
    check_finite,
    check_float_dtype,
    check_range,
    check_real_dtype,
    check_shape,
    concrete,
    fail,
    to_float,
)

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


_ENV_FIELDS = (
    "ugv_position0",
    "ugv_velocity",
    "platform_half_size",
    "ground_effect_gain",
    "rotor_gain",
)
#: batch dimensions may lead (a stacked batch); ``ugv`` builds one instance
_ENV_SHAPES = {
    "ugv_position0": (..., 3),
    "ugv_velocity": (..., 3),
    "platform_half_size": (..., 2),
    "ground_effect_gain": (...,),
    "rotor_gain": (..., 4),
}


class Environment(eqx.Module):
    """Plant-side world: the UGV, ground effect switch and faults. Arrays only (vmappable).

    Fields:
      ugv_position0 (3,): platform-centre position at t = 0 (m); its z is the deck height.
      ugv_velocity (3,): constant UGV velocity (m/s), in the flat plane (z component 0).
      platform_half_size (2,): half length and half width of the deck (m); outside it the surface
        below the quadrotor is the ground at z = 0.
      ground_effect_gain: 1.0 applies (3.1.9), 0.0 switches it off (scalars let scenarios vmap).
      rotor_gain (4,): per-rotor thrust efficiency, ``diag(rotor_gain)`` of (5.5.1).

    Rules, checked on construction with concrete values (``ValueError`` naming the field, its value
    and the rule): every field finite and of the shape above (leading batch dimensions pass); deck
    height ``ugv_position0[2] >= 0``; ``ugv_velocity[2] == 0`` (the UGV drives on flat ground: the
    landed quadrotor rides the deck in the plane); ``platform_half_size >= 0``; ``0 <=
    ground_effect_gain <= 1``; every ``rotor_gain >= 0``. Every field is a floating array
    (``TypeError`` otherwise; ``ugv`` converts Python numbers). Tracers are not checked.

    The plant's own vehicle parameters (its true mass, inertia, rho, ...) are ``Scenario.plant``.
    """

    ugv_position0: jax.Array
    ugv_velocity: jax.Array
    platform_half_size: jax.Array
    ground_effect_gain: jax.Array
    rotor_gain: jax.Array

    def __check_init__(self):
        owner = "Environment"
        for name in _ENV_FIELDS:
            check_float_dtype(owner, name, getattr(self, name))
            check_shape(owner, name, getattr(self, name), _ENV_SHAPES[name])
            check_finite(owner, name, getattr(self, name))
        check_range(
            owner,
            "ugv_position0",
            self.ugv_position0,
            "deck height ugv_position0[2] >= 0 (m)",
            lambda a: a[..., 2] >= 0,
        )
        check_range(
            owner,
            "ugv_velocity",
            self.ugv_velocity,
            "ugv_velocity[2] == 0 (the UGV drives in the plane)",
            lambda a: a[..., 2] == 0,
        )
        check_range(
            owner,
            "platform_half_size",
            self.platform_half_size,
            "every platform_half_size >= 0",
            lambda a: a >= 0,
        )
        check_range(
            owner,
            "ground_effect_gain",
            self.ground_effect_gain,
            "0 <= ground_effect_gain <= 1 (1.0 = (3.1.9) on, 0.0 = off)",
            lambda a: (a >= 0) & (a <= 1),
        )
        check_range(owner, "rotor_gain", self.rotor_gain, "every rotor_gain >= 0", lambda a: a >= 0)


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

    ``params`` (a ``QuadParams``) is the vehicle the world is built for; values become arrays of
    the default float dtype. Arguments (real numbers, Python ints too): ``speed`` scalar >= 0;
    ``heading`` (2,) non-zero (normalised here; concrete); ``deck_height`` scalar >= 0 (m);
    ``position0`` (2,) platform centre at t = 0 (m); ``platform_half_size`` (2,) >= 0 (m);
    ``ground_effect`` a bool; ``rotor_gain`` (4,) >= 0. ``speed``, ``deck_height``, ``position0``
    and ``rotor_gain`` may be tracers (their values are then not checked). Raises ``ValueError``
    naming the argument, its value and the rule (non-finite, wrong shape, out of range);
    ``TypeError`` for a bool, complex or non-numeric number, a non-bool ``ground_effect`` or
    ``params`` that is not a ``QuadParams``.
    """
    owner = "ugv()"
    if not isinstance(params, QuadParams):
        fail(owner, "params", type(params).__name__, "a QuadParams", TypeError)
    check_bool(owner, "ground_effect", ground_effect)
    dtype = jnp.zeros(()).dtype
    speed = to_float(owner, "speed", speed, (), dtype)
    check_range(
        owner, "speed", speed, "speed >= 0 (m/s; use heading for direction)", lambda a: a >= 0
    )
    deck_height = to_float(owner, "deck_height", deck_height, (), dtype)
    check_range(owner, "deck_height", deck_height, "deck_height >= 0 (m)", lambda a: a >= 0)
    position0 = to_float(owner, "position0", position0, (2,), dtype, "(x, y in m)")
    half = to_float(owner, "platform_half_size", platform_half_size, (2,), dtype)
    check_range(owner, "platform_half_size", half, "every half size >= 0 (m)", lambda a: a >= 0)
    gain = to_float(owner, "rotor_gain", rotor_gain, (4,), dtype)
    check_range(owner, "rotor_gain", gain, "every rotor_gain >= 0", lambda a: a >= 0)
    check_real_dtype(owner, "heading", heading)
    h = concrete(heading)
    if h is None:
        fail(owner, "heading", heading, "a concrete 2-vector (it is normalised on the host)")
    h = h.astype(float)
    check_shape(owner, "heading", h, (2,))
    check_finite(owner, "heading", h)
    if not np.linalg.norm(h) > 0:
        fail(owner, "heading", h, "a non-zero 2-vector (the direction of travel)")
    h = h / np.linalg.norm(h)
    vel = speed * jnp.asarray([h[0], h[1], 0.0], dtype)
    pos0 = jnp.stack([position0[0], position0[1], deck_height])
    return Environment(
        ugv_position0=pos0,
        ugv_velocity=vel,
        platform_half_size=half,
        ground_effect_gain=jnp.asarray(1.0 if ground_effect else 0.0, dtype),
        rotor_gain=gain,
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
