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

__all__ = ["QuadParams", "crazyflie", "torque_map", "rotor_positions", "hover_thrust"]

_NOMINAL_MASS = 0.027
_GRAVITY = 9.81
#: Table 5.2 / (4.2.10): each rotor delivers at most 2.6 m g / 4 (thrust-to-weight 2.6 of the nominal
#: Crazyflie, split equally). A property of the rotor, so it does not follow a mass override.
_T_MAX = 2.6 * _NOMINAL_MASS * _GRAVITY / 4.0


def _concrete(x):
    """Return a numpy view of ``x`` when it is concrete, or ``None`` under tracing."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x)
    except Exception:  # pragma: no cover - abstract values of other kinds
        return None


def _fail(field, value, rule):
    raise ValueError(f"QuadParams.{field} = {value!r} violates the rule: {rule}")


class QuadParams(eqx.Module):
    """Quadrotor parameters (all arrays; vmap and differentiate freely).

    Fields, SI units:
      mass (kg), arm_length ``l`` (m, centre to rotor), rotor_radius ``r`` (m), inertia (3,) diagonal
      ``[Jx, Jy, Jz]`` (kg m^2), c_tau (m, yaw torque per newton of thrust, (3.1.4)), drag ``C_d`` (kg/s,
      linear drag force ``-C_d v``), gravity (m/s^2), t_min / t_max (N, per-rotor box, scalars or (4,)),
      rho (ground-effect coefficient of (3.1.9), dimensionless).

    Construction with concrete values validates every field and raises ``ValueError`` naming the field,
    its value and the rule. Values that are tracers (inside ``jit``/``vmap``) are not checked.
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

    def __check_init__(self):
        checks = {
            "mass": (lambda a: a > 0, "mass > 0"),
            "arm_length": (lambda a: a > 0, "arm_length > 0"),
            "rotor_radius": (lambda a: a > 0, "rotor_radius > 0"),
            "inertia": (lambda a: a > 0, "every inertia entry > 0"),
            "gravity": (lambda a: a > 0, "gravity > 0"),
            "drag": (lambda a: a >= 0, "drag >= 0"),
            "rho": (lambda a: a >= 0, "rho >= 0"),
        }
        for name in (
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
        ):
            a = _concrete(getattr(self, name))
            if a is not None and not np.all(np.isfinite(a)):
                _fail(name, a.tolist(), "must be finite")
        for name, (ok, rule) in checks.items():
            a = _concrete(getattr(self, name))
            if a is not None and not np.all(ok(a)):
                _fail(name, a.tolist(), rule)
        if _concrete(self.inertia) is not None and np.shape(self.inertia)[-1:] != (3,):
            _fail(
                "inertia", np.asarray(self.inertia).tolist(), "shape (..., 3) diagonal [Jx, Jy, Jz]"
            )
        lo, hi = _concrete(self.t_min), _concrete(self.t_max)
        if lo is not None and hi is not None and not np.all(lo < hi):
            _fail("t_min", lo.tolist(), f"t_min < t_max (t_max = {hi.tolist()})")
        m, g = _concrete(self.mass), _concrete(self.gravity)
        if hi is not None and m is not None and g is not None:
            total = np.sum(hi, axis=-1) if np.shape(hi)[-1:] == (4,) else 4.0 * hi
            if not np.all(total > m * g):
                _fail(
                    "t_max",
                    hi.tolist(),
                    f"4 rotors must lift the weight: sum(t_max) > mass * gravity = {(m * g).tolist()}",
                )


def crazyflie(**overrides) -> QuadParams:
    """The thesis' Crazyflie preset (Table 5.1; thrust box of Table 5.2; rho = 8.6 of section 3.1).

    ``t_min`` defaults to ``-t_max`` as in Table 5.2 (the thesis allows reversed thrust); a physical
    rotor is one argument away: ``crazyflie(t_min=0.0)``. Any field can be overridden by keyword, e.g.
    ``crazyflie(mass=0.054)``. Values become arrays of the default float dtype (float64 when
    ``jax_enable_x64`` is on). Raises ``ValueError`` for an unknown field or an invalid value.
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
    )
    unknown = set(overrides) - set(values)
    if unknown:
        raise ValueError(
            f"crazyflie(): unknown field(s) {sorted(unknown)}; known: {sorted(values)}"
        )
    values.update(overrides)
    if values["t_min"] is None:
        values["t_min"] = (
            -np.asarray(values["t_max"])
            if _concrete(values["t_max"]) is not None
            else -values["t_max"]
        )
    dtype = jnp.zeros(()).dtype
    return QuadParams(**{k: jnp.asarray(v, dtype=dtype) for k, v in values.items()})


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
