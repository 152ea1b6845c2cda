"""Physical parameters of the quadrotor: an arrays-only pytree, validated on construction.

``QuadParams`` holds every physical number as a JAX array, so a parameter can be vmapped (a sweep over
mass) or differentiated (a gradient with respect to ``rho``). ``crazyflie(**overrides)`` returns the
thesis' Crazyflie preset (Table 5.1, Table 5.2, section 3.1).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .validation import (
    check_finite,
    check_float_dtype,
    check_not_nan,
    check_range,
    check_shape,
    concrete,
    default_float,
    fail,
    to_float,
)

__all__ = [
    "QuadParams",
    "crazyflie",
    "torque_map",
    "rotor_positions",
    "feet",
    "hover_thrust",
    "RHO_MAX",
]

_NOMINAL_MASS = 0.027
_GRAVITY = 9.81
#: Table 5.2 / (4.2.10): each rotor delivers at most 2.6 m g / 4 (thrust-to-weight 2.6 of the nominal
#: Crazyflie, split equally). A property of the rotor, so it does not follow a mass override.
_T_MAX = 2.6 * _NOMINAL_MASS * _GRAVITY / 4.0
#: rad/s: the Crazyflie's maximum rotor speed (~24,000 rpm; ``rotor_speed_max`` of the
#: ``flightsim`` Crazyflie parameters); the thrust coefficient puts ``_T_MAX`` exactly there
#: (docs/model_notes.md).
_ROTOR_SPEED_AT_T_MAX = 2500.0
#: N / (rad/s)^2: ``T = k_f w |w|`` reaches the rotor box ``_T_MAX`` at ``_ROTOR_SPEED_AT_T_MAX``
_THRUST_COEFFICIENT = _T_MAX / _ROTOR_SPEED_AT_T_MAX**2


#: m: the Crazyflie 2.1's feet (the bottoms of its motor mounts) below its centre of mass. The
#: datasheet gives the frame's height, 29 mm from the feet to the top of the motors; the PCB and
#: the battery, most of the mass, sit about half of it above the feet (docs/model_notes.md).
_LEG_LENGTH = 0.015

#: (3.1.9) at the clamp ``z / r = 0.8`` (``environment.GROUND_EFFECT_MIN_RATIO``) is
#: ``1 / (1 - rho / (4 * 0.8)^2)``: finite and positive iff ``rho < 10.24``.
RHO_MAX = 10.24

#: kept for the modules that import it from here; the helper lives in ``quadjax.validation``
_concrete = concrete

_FIELDS = (
    "mass",
    "arm_length",
    "rotor_radius",
    "inertia",
    "c_tau",
    "drag",
    "gravity",
    "t_min",
    "t_max",
    "rho",
    "motor_time_constant",
    "motor_spin_down_ratio",
    "thrust_coefficient",
    "rotor_speed_min",
    "rotor_speed_max",
    "rotor_speed_step",
    "leg_length",
)
#: field -> SI unit ("" for dimensionless), as in ``QuadParams``' docstring
FIELD_UNITS = {
    "mass": "kg",
    "arm_length": "m",
    "rotor_radius": "m",
    "inertia": "kg m^2",
    "c_tau": "m",
    "drag": "kg/s",
    "gravity": "m/s^2",
    "t_min": "N",
    "t_max": "N",
    "rho": "",
    "motor_time_constant": "s",
    "motor_spin_down_ratio": "",
    "thrust_coefficient": "N/(rad/s)^2",
    "rotor_speed_min": "rad/s",
    "rotor_speed_max": "rad/s",
    "rotor_speed_step": "rad/s",
    "leg_length": "m",
}
#: fields whose infinities mean "no limit" (NaN is refused there too)
_INFINITE_OK = ("rotor_speed_min", "rotor_speed_max")
#: field -> (rule text, predicate) of the single-field ranges
_RANGES = {
    "mass": ("mass > 0", lambda a: a > 0),
    "arm_length": ("arm_length > 0", lambda a: a > 0),
    "rotor_radius": ("rotor_radius > 0", lambda a: a > 0),
    "inertia": ("every inertia entry > 0", lambda a: a > 0),
    "c_tau": (
        "c_tau > 0 (spin directions are fixed by the layout; c_tau = 0 leaves no yaw authority)",
        lambda a: a > 0,
    ),
    "drag": ("drag >= 0", lambda a: a >= 0),
    "gravity": ("gravity > 0", lambda a: a > 0),
    "rho": ("rho >= 0", lambda a: a >= 0),
    "motor_time_constant": (
        "motor_time_constant >= 0 (s; 0: thrust follows at once)",
        lambda a: a >= 0,
    ),
    "motor_spin_down_ratio": (
        "motor_spin_down_ratio > 0 (falling thrust lags with ratio * motor_time_constant)",
        lambda a: a > 0,
    ),
    "thrust_coefficient": ("thrust_coefficient > 0 (N / (rad/s)^2)", lambda a: a > 0),
    "rotor_speed_step": (
        "rotor_speed_step >= 0 (rad/s; 0: continuous speed commands)",
        lambda a: a >= 0,
    ),
    "leg_length": (
        "leg_length > 0 (m: the feet below the centre of mass)",
        lambda a: a > 0,
    ),
}
#: shapes a single instance has in ``crazyflie``; the container also allows batch dimensions
_SHAPES = {name: () for name in _FIELDS} | {
    "inertia": (3,),
    "t_min": [(), (4,)],
    "t_max": [(), (4,)],
}


class QuadParams(eqx.Module):
    """Quadrotor parameters (all arrays; vmap and differentiate freely).

    Fields, SI units:
      mass (kg), arm_length ``l`` (m, centre to rotor), rotor_radius ``r`` (m), inertia (3,) diagonal
      ``[Jx, Jy, Jz]`` (kg m^2), c_tau (m, yaw torque per newton of thrust, (3.1.4)), drag ``C_d`` (kg/s,
      linear drag force ``-C_d v``), gravity (m/s^2), t_min / t_max (N, per-rotor box, scalars or (4,)),
      rho (ground-effect coefficient of (3.1.9), dimensionless), motor_time_constant (s, the
      first-order lag of each rotor's thrust behind its command in the plant; 0, the default, is
      the thesis' instant thrust; the stock prediction model ignores it), motor_spin_down_ratio
      (dimensionless: a rotor whose thrust falls towards its command lags with
      ``ratio * motor_time_constant``, a rising one with ``motor_time_constant``; 1, the default, is
      the symmetric lag), thrust_coefficient ``k_f`` (N / (rad/s)^2 of the signed thrust curve
      ``T = k_f w |w|``; the Crazyflie's puts ``t_max`` at 2,500 rad/s), rotor_speed_min /
      rotor_speed_max (rad/s, signed speed limits of the plant's rotors; -inf / +inf, the defaults,
      are no limit), rotor_speed_step (rad/s, the resolution of a rotor speed command; 0, the
      default, is continuous). The last four act in the plant only
      (:func:`quadjax.plant.rotor_command`); the defaults leave the command untouched to the bit.
      leg_length (m): the landing gear's four feet lie this far below the centre of mass, each
      under its rotor (:func:`feet`); read only by the touchdown mission
      (:mod:`quadjax.touchdown`): the plant's feet touch the deck, the controller's model's
      tell it where its feet are.

    Rules, checked on construction with concrete values (``ValueError`` naming the field, its value
    and the rule): every field finite but ``rotor_speed_min`` / ``rotor_speed_max`` (+-inf allowed,
    NaN never); ``mass``, ``arm_length``, ``rotor_radius``, every ``inertia``
    entry, ``c_tau`` and ``gravity`` > 0; ``drag`` >= 0; ``0 <= rho < RHO_MAX = 10.24`` (above, (3.1.9)
    is infinite or negative at the ``z / r = 0.8`` clamp); ``t_min < t_max`` per rotor; the rotors
    lift the weight, ``sum(t_max) > mass * gravity`` (``4 t_max`` for a scalar box);
    ``motor_time_constant`` and ``rotor_speed_step`` >= 0; ``motor_spin_down_ratio`` and
    ``thrust_coefficient`` > 0; ``rotor_speed_min < rotor_speed_max``; and the speed limit lifts the
    weight, ``4 k_f w_max |w_max| > mass * gravity`` (``w_max = rotor_speed_max``). ``inertia`` has
    shape (..., 3); every field is a floating array (``TypeError`` otherwise: build from Python
    numbers with ``crazyflie``). Leading batch dimensions pass (a stacked batch); values that are
    tracers (inside ``jit``/``vmap``) are not checked.
    """

    mass: jax.Array
    arm_length: jax.Array
    rotor_radius: jax.Array
    inertia: jax.Array
    c_tau: jax.Array
    drag: jax.Array
    gravity: jax.Array
    t_min: jax.Array
    t_max: jax.Array
    rho: jax.Array
    motor_time_constant: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    motor_spin_down_ratio: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    thrust_coefficient: jax.Array = eqx.field(converter=jnp.asarray, default=_THRUST_COEFFICIENT)
    rotor_speed_min: jax.Array = eqx.field(converter=jnp.asarray, default=-math.inf)
    rotor_speed_max: jax.Array = eqx.field(converter=jnp.asarray, default=math.inf)
    rotor_speed_step: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    leg_length: jax.Array = eqx.field(converter=jnp.asarray, default=_LEG_LENGTH)

    def __check_init__(self):
        owner = "QuadParams"
        for name in _FIELDS:
            check_float_dtype(owner, name, getattr(self, name))
        check_shape(owner, "inertia", self.inertia, (..., 3), "diagonal [Jx, Jy, Jz]")
        for name in _FIELDS:
            check = check_not_nan if name in _INFINITE_OK else check_finite
            check(owner, name, getattr(self, name))
        for name, (rule, ok) in _RANGES.items():
            check_range(owner, name, getattr(self, name), rule, ok)
        check_range(
            owner,
            "rho",
            self.rho,
            f"rho < {RHO_MAX:.2f} ((3.1.9) must stay finite at the z / r = 0.8 clamp)",
            lambda a: a < RHO_MAX,
        )
        lo, hi = concrete(self.t_min), concrete(self.t_max)
        if lo is not None and hi is not None and not np.all(lo < hi):
            fail(owner, "t_min", lo, f"t_min < t_max (t_max = {hi.tolist()})")
        m, g = concrete(self.mass), concrete(self.gravity)
        if hi is not None and m is not None and g is not None:
            total = np.sum(hi, axis=-1) if np.shape(hi)[-1:] == (4,) else 4.0 * hi
            if not np.all(total > m * g):
                fail(
                    owner,
                    "t_max",
                    hi,
                    f"4 rotors must lift the weight: sum(t_max) > mass * gravity = {(m * g).tolist()}",
                )
        w_lo, w_hi = concrete(self.rotor_speed_min), concrete(self.rotor_speed_max)
        if w_lo is not None and w_hi is not None and not np.all(w_lo < w_hi):
            fail(
                owner,
                "rotor_speed_min",
                w_lo,
                f"rotor_speed_min < rotor_speed_max (rotor_speed_max = {w_hi.tolist()})",
            )
        k_f = concrete(self.thrust_coefficient)
        if w_hi is not None and k_f is not None and m is not None and g is not None:
            if not np.all(4.0 * k_f * w_hi * np.abs(w_hi) > m * g):
                fail(
                    owner,
                    "rotor_speed_max",
                    w_hi,
                    "4 rotors at rotor_speed_max must lift the weight: "
                    "4 * thrust_coefficient * rotor_speed_max^2 > mass * gravity = "
                    f"{(m * g).tolist()} (thrust_coefficient = {k_f.tolist()})",
                )


def crazyflie(**overrides) -> QuadParams:
    """The thesis' Crazyflie preset (Table 5.1; thrust box of Table 5.2; rho = 8.6 of section 3.1).

    ``t_min`` defaults to ``-t_max`` as in Table 5.2 (the thesis allows reversed thrust); a physical
    rotor is one argument away: ``crazyflie(t_min=0.0)``. Any field can be overridden by keyword, e.g.
    ``crazyflie(mass=0.054)``; rotors that are motors: ``crazyflie(motor_time_constant=0.05,
    motor_spin_down_ratio=2.0, rotor_speed_max=2500.0, rotor_speed_step=10.0)``. Values are real numbers (Python ints too), shaped as one vehicle:
    scalars, ``inertia`` (3,), ``t_min`` / ``t_max`` scalar or (4,) (batch with ``jax.vmap``); they
    become arrays of the default float dtype (float64 when ``jax_enable_x64`` is on). Raises
    ``ValueError`` for an unknown field, a wrong shape or a value breaking a rule of ``QuadParams``,
    ``TypeError`` for a bool, complex or non-numeric value.

    Args:
      **overrides: ``QuadParams`` fields by name (``mass=0.054``, ``t_min=0.0``, ...).

    Returns:
      QuadParams: the vehicle's parameters.

    Raises:
      ValueError: an unknown field, a wrong shape or a value breaking a rule of ``QuadParams``.
      TypeError: a bool, complex or non-numeric value.
    """
    values = dict(
        mass=_NOMINAL_MASS,
        arm_length=0.042,
        rotor_radius=0.023,
        inertia=(2.4e-5, 2.4e-5, 3.2e-5),
        c_tau=3.7e-3,
        drag=4e-4,
        gravity=_GRAVITY,
        t_min=None,
        t_max=_T_MAX,
        rho=8.6,
        motor_time_constant=0.0,
        motor_spin_down_ratio=1.0,
        thrust_coefficient=_THRUST_COEFFICIENT,
        rotor_speed_min=-math.inf,
        rotor_speed_max=math.inf,
        rotor_speed_step=0.0,
        leg_length=_LEG_LENGTH,
    )
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(
            f"crazyflie(): unknown field(s) {sorted(unknown)}; known: {sorted(values)}"
        )
    values.update(overrides)
    dtype = default_float()
    arrays = {
        k: to_float("QuadParams", k, v, _SHAPES[k], dtype, finite=k not in _INFINITE_OK)
        for k, v in values.items()
        if not (k == "t_min" and v is None)
    }
    if values["t_min"] is None:
        arrays["t_min"] = -arrays["t_max"]
    return QuadParams(**{k: arrays[k] for k in _FIELDS})


def rotor_positions(params: QuadParams):
    """Body-frame rotor positions (4, 2) ``[x_i, y_i]`` for the cross configuration, ``d = l / sqrt(2)``.

    Read off (3.1.4) with torque ``tau = sum_i p_i x (0, 0, T_i)``: rotor 0 at ``(-d, -d)`` (rear right),
    rotor 1 at ``(+d, -d)`` (front right), rotor 2 at ``(+d, +d)`` (front left), rotor 3 at ``(-d, +d)``
    (rear left), with x forward, y left, z up. Rotors 0 and 2 give yaw torque ``-c_tau T``, 1 and 3 ``+c_tau T``.
    """
    d = params.arm_length / math.sqrt(2.0)
    sx = jnp.array([-1.0, 1.0, 1.0, -1.0], dtype=jnp.result_type(d))
    sy = jnp.array([-1.0, -1.0, 1.0, 1.0], dtype=jnp.result_type(d))
    return jnp.stack([sx * d, sy * d], axis=-1)


def feet(params: QuadParams):
    """Body-frame positions (4, 3) of the landing gear's feet: under the rotors
    (:func:`rotor_positions`), ``leg_length`` below the centre of mass (the Crazyflie stands on
    its motor mounts). Differentiable in ``arm_length`` and ``leg_length``."""
    xy = rotor_positions(params)
    z = jnp.broadcast_to(-params.leg_length, xy.shape[:-1])[..., None]
    return jnp.concatenate([xy, z.astype(xy.dtype)], axis=-1)


def torque_map(params: QuadParams):
    """Torque map ``P`` (3, 4) of (3.1.4): body torque ``tau = P @ T`` for rotor thrusts ``T`` (N).

    Rows: roll ``[-d, -d, d, d]``, pitch ``[d, -d, -d, d]``, yaw ``c_tau [-1, 1, -1, 1]``; ``d = l/sqrt(2)``.
    Differentiable with respect to ``arm_length`` and ``c_tau``.
    """
    pos = rotor_positions(params)
    yaw = params.c_tau * jnp.array([-1.0, 1.0, -1.0, 1.0], dtype=jnp.result_type(params.c_tau))
    return jnp.stack([pos[:, 1], -pos[:, 0], yaw])


def hover_thrust(params: QuadParams):
    """Per-rotor thrust (N) that balances gravity: ``m g / 4``."""
    return params.mass * params.gravity / 4.0
