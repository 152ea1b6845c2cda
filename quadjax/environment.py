"""The world around the quadrotor: ground effect (3.1.8-3.1.9), the moving UGV, and plant faults.

All of it acts on the *plant* only, after input saturation (section 5.2): the NMPC's internal model
knows none of it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import LAYOUT
from .params import QuadParams
from .rotations import quat_multiply, quat_normalize
from .validation import (
    check_bool,
    check_finite,
    check_float_dtype,
    check_range,
    check_real_dtype,
    check_shape,
    concrete,
    default_float,
    fail,
    to_float,
)

__all__ = [
    "ground_effect",
    "Environment",
    "ugv",
    "surface_height",
    "ugv_position",
    "ugv_velocity_at",
    "apply_plant_effects",
    "external_force",
    "air_velocity",
    "turbulence",
    "measured_state",
    "measured_ugv",
    "reported_time",
    "arrival_delay",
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


#: the fault fields (``ugv()`` keywords and ``scenario()`` overrides of the same names)
FAULT_FIELDS = (
    "wind_force",
    "gust_force",
    "gust_start",
    "gust_duration",
    "noise_std",
    "noise_seed",
    "measurement_delay",
    "delay_jitter",
    "maneuver_time",
    "brake_decel",
    "turn_rate",
    "brake_to",
    "ugv_speed_max",
    "ugv_drive_lag",
    "wind_velocity",
    "turbulence_std",
    "turbulence_length",
    "ugv_noise_std",
    "ugv_delay",
)
#: the landing gear's contact with the deck and the ground (:mod:`quadjax.touchdown`; read only
#: by a touchdown scenario): ``ugv()`` keywords and ``scenario()`` overrides of the same names
CONTACT_FIELDS = ("contact_stiffness", "contact_damping", "friction")
#: per foot: a 27 g Crazyflie standing on four feet sinks mg / (4 k) = 0.66 mm into the deck, its
#: vertical mode rings at sqrt(4 k / m) = 122 rad/s with damping ratio
#: c / (2 sqrt(k m / 4)) = 0.61 (docs/model_notes.md, "Touchdown")
CONTACT_DEFAULTS = dict(contact_stiffness=100.0, contact_damping=1.0, friction=0.6)
_ENV_FIELDS = (
    "ugv_position0",
    "ugv_velocity",
    "platform_half_size",
    "ground_effect_gain",
    "rotor_gain",
    *FAULT_FIELDS,
    *CONTACT_FIELDS,
)
#: batch dimensions may lead (a stacked batch); ``ugv`` builds one instance
_ENV_SHAPES = {
    "ugv_position0": (..., 3),
    "ugv_velocity": (..., 3),
    "platform_half_size": (..., 2),
    "ground_effect_gain": (...,),
    "rotor_gain": (..., 4),
    "wind_force": (..., 3),
    "gust_force": (..., 3),
    "gust_start": (...,),
    "gust_duration": (...,),
    "noise_std": (..., 4),
    "noise_seed": (...,),
    "measurement_delay": (...,),
    "delay_jitter": (...,),
    "brake_to": (...,),
    "ugv_speed_max": (...,),
    "ugv_drive_lag": (...,),
    "wind_velocity": (..., 3),
    "turbulence_std": (...,),
    "turbulence_length": (...,),
    "ugv_noise_std": (..., 4),
    "ugv_delay": (...,),
    "maneuver_time": (...,),
    "brake_decel": (...,),
    "turn_rate": (...,),
    "contact_stiffness": (...,),
    "contact_damping": (...,),
    "friction": (...,),
}
#: m: the turbulence's length scale by default (Dryden's low-altitude scale is about the height
#: above the ground; a landing flies at 0.3-5 m)
TURBULENCE_LENGTH = 5.0
#: the turbulence's sinusoids, one in each of as many log bands over four decades around its
#: corner frequency
_TURBULENCE_MODES = 64
_TURBULENCE_STREAM = 0x7B0
#: the delay's jitter draws from ``fold_in(key(noise_seed), _JITTER_STREAM)``, apart from the noise's
_JITTER_STREAM = 0x6A17
#: ``noise_seed`` becomes a ``uint32`` key seed
_MAX_SEED = 2**32 - 1


class Environment(eqx.Module):
    """Plant-side world: the UGV, ground effect switch and faults. Arrays only (vmappable).

    Fields:
      ugv_position0 (3,): platform-centre position at t = 0 (m); its z is the deck height.
      ugv_velocity (3,): constant UGV velocity (m/s), in the flat plane (z component 0).
      platform_half_size (2,): half length and half width of the deck (m); outside it the surface
        below the quadrotor is the ground at z = 0.
      ground_effect_gain: 1.0 applies (3.1.9), 0.0 switches it off (scalars let scenarios vmap).
      rotor_gain (4,): per-rotor thrust efficiency, ``diag(rotor_gain)`` of (5.5.1).

    Faults beyond the thesis (docs/model_notes.md, "Faults"; every default leaves the thesis' runs
    bit-identical):

      wind_force (3,): steady force on the plant (N, world frame), 0 by default.
      wind_velocity (3,) (m/s, world frame), turbulence_std (m/s), turbulence_length (m): the air
        the plant flies in (0, 0 and 5 m by default: still air). The plant's linear drag acts on
        its airspeed, ``-C_d (v - w)``: the air moves it by ``C_d w`` (:func:`air_velocity`,
        :func:`external_force`); the turbulence is a Dryden-form random field of its own seed
        stream (``noise_seed``).
      gust_force (3,), gust_start (s), gust_duration (s): a force (N, world frame) acting on the
        plant for ``gust_start <= t < gust_start + gust_duration`` (t: the start of a plant step);
        duration 0 by default (no gust). See :func:`external_force`.
      noise_std (4,): standard deviations of the measurement noise on [position (m), attitude (rad,
        a random rotation), velocity (m/s), body rate (rad/s)]; 0 by default. noise_seed: an integer
        (held as a float) seeding it (:func:`measured_state`).
      measurement_delay: an integer (held as a float) number of control steps by which the
        controller's measurement lags the plant (0 by default; ``SimConfig.max_delay``).
      delay_jitter: an integer (held as a float) number of control steps the delay varies by:
        each L1 sample's measurement is late by ``measurement_delay`` plus a uniform draw of
        ``{0, ..., delay_jitter x l1_substeps}`` L1 samples, and the controller sees the newest
        measurement that has arrived (:func:`arrival_delay`; 0 by default: a fixed delay).
      maneuver_time (s), brake_decel (m/s^2), turn_rate (rad/s): from ``maneuver_time`` on, the
        UGV's speed falls at ``brake_decel`` until it stops and its heading turns at ``turn_rate``
        (both 0 by default: constant velocity; :func:`ugv_position`); brake_to (m/s): the speed
        the braking ends at, held from then on (0 by default: it stops).
      ugv_speed_max (m/s), ugv_drive_lag (s): the cooperative UGV's plant, unlike the joint
        NMPC's unicycle: a top speed (0 by default: none) and a drivetrain whose acceleration
        follows the command with a first-order lag (0 by default: at once;
        :func:`quadjax.cooperative.ugv_plant_step`). The leader-follower UGV's scripted motion
        does not read them. ugv_noise_std (4,): the noise (std of ``[X (m), Y (m), psi (rad),
        s (m/s)]``) on the state the cooperative UGV reports to the joint NMPC
        (:func:`measured_ugv`; 0 by default). ugv_delay: an integer (held as a float) number of
        control steps by which the UGV's report reaches the controller late: the deck's position
        the leader-follower controller and the touchdown mission read is the deck's of
        ``ugv_delay`` steps ago (:func:`reported_time`), the cooperative UGV's state the joint NMPC
        reads is its state of ``ugv_delay`` steps ago (its start before the start; 0 by default;
        ``SimConfig.max_delay`` holds it).

    The landing gear's contact (:mod:`quadjax.touchdown`; only a touchdown scenario's plant reads
    them): contact_stiffness (N/m) and contact_damping (N s/m) of each foot's spring-damper normal
    force, friction (Coulomb coefficient of a foot on the deck or the ground).

    Rules, checked on construction with concrete values (``ValueError`` naming the field, its value
    and the rule): every field finite and of the shape above (leading batch dimensions pass); deck
    height ``ugv_position0[2] >= 0``; ``ugv_velocity[2] == 0`` (the UGV drives on flat ground: the
    landed quadrotor rides the deck in the plane); ``platform_half_size >= 0``; ``0 <=
    ground_effect_gain <= 1``; every ``rotor_gain >= 0``; ``gust_duration >= 0``; every
    ``noise_std >= 0``; ``noise_seed`` an integer in ``[0, 2^32)``; ``measurement_delay`` and
    ``delay_jitter`` integers >= 0; ``maneuver_time >= 0``; ``brake_decel >= 0``; ``contact_stiffness > 0``;
    ``contact_damping >= 0``; ``friction >= 0``. Every field is a floating array
    (``TypeError`` otherwise; ``ugv`` converts Python numbers). Tracers are not checked.

    The plant's own vehicle parameters (its true mass, inertia, rho, ...) are ``Scenario.plant``.
    """

    ugv_position0: jax.Array
    ugv_velocity: jax.Array
    platform_half_size: jax.Array
    ground_effect_gain: jax.Array
    rotor_gain: jax.Array
    wind_force: jax.Array
    gust_force: jax.Array
    gust_start: jax.Array
    gust_duration: jax.Array
    noise_std: jax.Array
    noise_seed: jax.Array
    measurement_delay: jax.Array
    maneuver_time: jax.Array
    brake_decel: jax.Array
    turn_rate: jax.Array
    contact_stiffness: jax.Array = eqx.field(
        converter=jnp.asarray, default=CONTACT_DEFAULTS["contact_stiffness"])
    contact_damping: jax.Array = eqx.field(
        converter=jnp.asarray, default=CONTACT_DEFAULTS["contact_damping"])
    friction: jax.Array = eqx.field(converter=jnp.asarray, default=CONTACT_DEFAULTS["friction"])
    delay_jitter: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    brake_to: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    ugv_speed_max: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    ugv_drive_lag: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    wind_velocity: jax.Array = eqx.field(converter=jnp.asarray, default=(0.0, 0.0, 0.0))
    turbulence_std: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    turbulence_length: jax.Array = eqx.field(converter=jnp.asarray, default=TURBULENCE_LENGTH)
    ugv_noise_std: jax.Array = eqx.field(converter=jnp.asarray, default=(0.0, 0.0, 0.0, 0.0))
    ugv_delay: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)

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
        for name, rule, ok in (
            ("gust_duration", "gust_duration >= 0 (s)", lambda a: a >= 0),
            ("noise_std", "every noise_std >= 0 ([m, rad, m/s, rad/s])", lambda a: a >= 0),
            (
                "noise_seed",
                "noise_seed an integer in [0, 2^32) (held as a float)",
                lambda a: (a >= 0) & (a <= _MAX_SEED) & (a == np.round(a)),
            ),
            (
                "measurement_delay",
                "measurement_delay an integer >= 0 (control steps, held as a float)",
                lambda a: (a >= 0) & (a == np.round(a)),
            ),
            (
                "delay_jitter",
                "delay_jitter an integer >= 0 (control steps, held as a float)",
                lambda a: (a >= 0) & (a == np.round(a)),
            ),
            ("maneuver_time", "maneuver_time >= 0 (s)", lambda a: a >= 0),
            (
                "brake_decel",
                "brake_decel >= 0 (m/s^2; the UGV slows down and stops)",
                lambda a: a >= 0,
            ),
            ("contact_stiffness", "contact_stiffness > 0 (N/m per foot)", lambda a: a > 0),
            ("contact_damping", "contact_damping >= 0 (N s/m per foot)", lambda a: a >= 0),
            ("friction", "friction >= 0 (Coulomb coefficient)", lambda a: a >= 0),
            ("brake_to", "brake_to >= 0 (m/s; the braking ends at this speed)", lambda a: a >= 0),
            ("ugv_speed_max", "ugv_speed_max >= 0 (m/s; 0: no limit)", lambda a: a >= 0),
            ("ugv_drive_lag", "ugv_drive_lag >= 0 (s; 0: no lag)", lambda a: a >= 0),
            ("turbulence_std", "turbulence_std >= 0 (m/s)", lambda a: a >= 0),
            ("turbulence_length", "turbulence_length > 0 (m)", lambda a: a > 0),
            ("ugv_noise_std", "every ugv_noise_std >= 0 ([m, m, rad, m/s])", lambda a: a >= 0),
            (
                "ugv_delay",
                "ugv_delay an integer >= 0 (control steps, held as a float)",
                lambda a: (a >= 0) & (a == np.round(a)),
            ),
        ):
            check_range(owner, name, getattr(self, name), rule, ok)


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
    wind_force=(0.0, 0.0, 0.0),
    gust_force=(0.0, 0.0, 0.0),
    gust_start=0.0,
    gust_duration=0.0,
    noise_std=(0.0, 0.0, 0.0, 0.0),
    noise_seed=0,
    measurement_delay=0,
    delay_jitter=0,
    maneuver_time=0.0,
    brake_decel=0.0,
    turn_rate=0.0,
    brake_to=0.0,
    ugv_speed_max=0.0,
    ugv_drive_lag=0.0,
    wind_velocity=(0.0, 0.0, 0.0),
    turbulence_std=0.0,
    turbulence_length=None,
    ugv_noise_std=(0.0, 0.0, 0.0, 0.0),
    ugv_delay=0,
    contact_stiffness=CONTACT_DEFAULTS["contact_stiffness"],
    contact_damping=CONTACT_DEFAULTS["contact_damping"],
    friction=CONTACT_DEFAULTS["friction"],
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

    The faults (see :class:`Environment`): ``wind_force`` (3,) N; ``gust_force`` (3,) N,
    ``gust_start`` (s), ``gust_duration`` (s, >= 0); ``noise_std`` (4,) >= 0, ``noise_seed`` an
    integer >= 0; ``measurement_delay`` and ``delay_jitter`` integers >= 0 (control steps);
    ``maneuver_time`` (s, >= 0),
    ``brake_decel`` (m/s^2, >= 0), ``turn_rate`` (rad/s). All may be tracers but ``noise_seed``,
    ``measurement_delay`` and ``delay_jitter`` must then hold integers (unchecked).
    """
    owner = "ugv()"
    if not isinstance(params, QuadParams):
        fail(owner, "params", type(params).__name__, "a QuadParams", TypeError)
    check_bool(owner, "ground_effect", ground_effect)
    dtype = default_float()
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
    faults = {}
    for name, value, shape in (
        ("wind_force", wind_force, (3,)),
        ("gust_force", gust_force, (3,)),
        ("gust_start", gust_start, ()),
        ("gust_duration", gust_duration, ()),
        ("noise_std", noise_std, (4,)),
        ("noise_seed", noise_seed, ()),
        ("measurement_delay", measurement_delay, ()),
        ("delay_jitter", delay_jitter, ()),
        ("maneuver_time", maneuver_time, ()),
        ("brake_decel", brake_decel, ()),
        ("turn_rate", turn_rate, ()),
        ("brake_to", brake_to, ()),
        ("ugv_speed_max", ugv_speed_max, ()),
        ("ugv_drive_lag", ugv_drive_lag, ()),
        ("wind_velocity", wind_velocity, (3,)),
        ("turbulence_std", turbulence_std, ()),
        ("turbulence_length", TURBULENCE_LENGTH if turbulence_length is None
         else turbulence_length, ()),
        ("ugv_noise_std", ugv_noise_std, (4,)),
        ("ugv_delay", ugv_delay, ()),
        ("contact_stiffness", contact_stiffness, ()),
        ("contact_damping", contact_damping, ()),
        ("friction", friction, ()),
    ):
        faults[name] = to_float(owner, name, value, shape, dtype)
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
        **faults,
    )


def _arc_integrals(phi):
    """``f1 = int_0^1 exp(i phi u) du`` and ``f2 = int_0^1 u exp(i phi u) du`` as (re, im) pairs.

    Closed form away from 0, the Taylor series (to phi^7) for small ``|phi|`` where the closed form
    cancels; double-``where`` so both values and derivatives are finite at ``phi = 0`` (exactly
    ``f1 = 1``, ``f2 = 1/2`` there)."""
    small_at = 0.1 if jnp.asarray(phi).dtype == jnp.float64 else 0.5
    small = jnp.abs(phi) < small_at
    ps = jnp.where(small, 1.0, phi)
    c, s = jnp.cos(ps), jnp.sin(ps)
    f1r = jnp.where(small, 1.0 - phi**2 / 6 + phi**4 / 120 - phi**6 / 5040, s / ps)
    f1i = jnp.where(small, phi / 2 - phi**3 / 24 + phi**5 / 720 - phi**7 / 40320, (1.0 - c) / ps)
    f2r = jnp.where(
        small, 0.5 - phi**2 / 8 + phi**4 / 144 - phi**6 / 5760, s / ps + (c - 1.0) / ps**2
    )
    f2i = jnp.where(
        small, phi / 3 - phi**3 / 30 + phi**5 / 840 - phi**7 / 45360, -c / ps + s / ps**2
    )
    return (f1r, f1i), (f2r, f2i)


def speed_heading(v):
    """Planar speed ``s0 = |v_xy|`` and unit heading ``(hx, hy)`` ((1, 0) at rest), safe at 0."""
    sq = v[0] ** 2 + v[1] ** 2
    moving = sq > 0
    s0 = jnp.where(moving, jnp.sqrt(jnp.where(moving, sq, 1.0)), 0.0)
    safe = jnp.where(moving, s0, 1.0)
    return s0, jnp.where(moving, v[0] / safe, 1.0), jnp.where(moving, v[1] / safe, 0.0)


def maneuver_offsets(t, env: Environment):
    """What the manoeuvre adds to the constant-velocity motion: ``(dp (3,), dv (3,))`` at ``t``.

    With ``tau = max(t - maneuver_time, 0)``, speed ``s(tau) = max(s0 - a tau, v_f)`` (``v_f =
    min(brake_to, s0)``) and heading ``theta0 + r tau``, the displacement after
    ``maneuver_time`` is, in the complex plane of the initial heading, ``D = s0 T f1(r T) - a T^2
    f2(r T) + v_f (tau - T) exp(i r T) f1(r (tau - T))`` with ``T = min(tau, (s0 - v_f) / a)``
    (the braking ends at ``(s0 - v_f) / a``) and :func:`_arc_integrals`; ``dp = D - s0 tau``
    (rotated to the world). At
    ``a = r = 0`` both offsets are exactly 0, so the default motion is ``p0 + t v`` to the bit,
    and the derivatives in ``a`` and ``r`` there are the true ones."""
    v = env.ugv_velocity
    a, r = env.brake_decel, env.turn_rate
    s0, hx, hy = speed_heading(v)
    floor = jnp.minimum(env.brake_to, s0)  # the braking ends at this speed (0: it stops)
    tau = jnp.maximum(t - env.maneuver_time, 0.0)
    braking = a > 0
    stops = braking & (a * tau >= s0 - floor)
    big_t = jnp.where(stops, (s0 - floor) / jnp.where(braking, a, 1.0), tau)
    (f1r, f1i), (f2r, f2i) = _arc_integrals(r * big_t)
    dr = s0 * (big_t * f1r - tau) - a * big_t**2 * f2r
    di = s0 * big_t * f1i - a * big_t**2 * f2i
    # after the braking: on at the floor speed, turning on (an arc from the heading r T on)
    rest = tau - big_t
    (g1r, g1i), _ = _arc_integrals(r * rest)
    c0, s0_ = jnp.cos(r * big_t), jnp.sin(r * big_t)
    dr = dr + floor * rest * (c0 * g1r - s0_ * g1i)
    di = di + floor * rest * (s0_ * g1r + c0 * g1i)
    speed = jnp.maximum(s0 - a * tau, floor)
    c, s = jnp.cos(r * tau), jnp.sin(r * tau)
    zero = jnp.zeros_like(dr)
    dp = jnp.stack([dr * hx - di * hy, dr * hy + di * hx, zero])
    dv = jnp.stack([speed * (c * hx - s * hy) - s0 * hx, speed * (s * hx + c * hy) - s0 * hy, zero])
    return dp, dv


def ugv_position(t, env: Environment):
    """Platform-centre position (3,) at time ``t`` (s).

    ``p0 + t v`` until ``env.maneuver_time``; after it the UGV brakes at ``brake_decel`` (speed
    ``max(s0 - a tau, 0)``, ``tau = t - maneuver_time``) and turns at ``turn_rate`` (heading
    ``theta0 + r tau``), and the position is the closed-form integral of that velocity (finite
    as ``r -> 0`` and after the stop, with finite derivatives in ``t`` and every field). With
    ``brake_decel = turn_rate = 0`` it is ``p0 + t v`` to the bit. Elementwise in ``t``: vmap it.
    """
    return env.ugv_position0 + t * env.ugv_velocity + maneuver_offsets(t, env)[0]


def ugv_velocity_at(t, env: Environment):
    """Platform velocity (3,) at time ``t`` (s): the derivative of :func:`ugv_position`.

    ``env.ugv_velocity`` before ``maneuver_time`` (and always, to the bit, without a manoeuvre);
    after it ``max(s0 - a tau, 0) (cos(theta0 + r tau), sin(theta0 + r tau), 0)``."""
    return env.ugv_velocity + maneuver_offsets(t, env)[1]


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
    p = x[LAYOUT.position]
    height = p[2] - surface_height(p, t, env)
    factor = 1.0 + env.ground_effect_gain * (ground_effect(height, params) - 1.0)
    return jnp.where(t_rotor > 0, factor * t_rotor, t_rotor)


def turbulence(t, env: Environment):
    """The turbulent part (3,) (m/s, world frame) of the air's velocity at time ``t`` (s).

    Each axis a sum of 64 sinusoids (the spectral representation of a stationary random
    process: amplitudes ``sqrt(2 S(w_k) dw_k)``, phases uniform and one frequency uniform in each
    of 64 log bands, per axis, from a stream of ``noise_seed``'s own) of the Dryden form's first-order spectrum ``S(w) = sigma^2 (2 T /
    pi) / (1 + (T w)^2)``, ``sigma = turbulence_std``, ``T = turbulence_length / V`` with ``V``
    the mean wind's speed (at least 1 m/s: the field the mean wind carries past the vehicle;
    Taylor's frozen turbulence), frequencies log-spaced from ``0.01 / T`` to ``100 / T`` (98.7 %
    of the variance). Its variance is ``sigma^2`` and its autocorrelation ``exp(-|lag| / T)``
    (to the truncation); isotropic. Stateless in ``t``: vmaps, differentiates, and a run's
    turbulence is the same whatever its step. 0 at ``turbulence_std = 0``."""
    std = env.turbulence_std
    speed = jnp.maximum(jnp.sqrt(jnp.sum(env.wind_velocity**2)), 1.0)
    tc = env.turbulence_length / speed
    dtype = jnp.result_type(std)
    k = jnp.arange(_TURBULENCE_MODES, dtype=dtype)
    span = jnp.log(1e4) / _TURBULENCE_MODES
    key = jax.random.key(env.noise_seed.astype(jnp.uint32))
    k_phase, k_freq = jax.random.split(jax.random.fold_in(key, _TURBULENCE_STREAM))
    phase = 2.0 * jnp.pi * jax.random.uniform(k_phase, (3, _TURBULENCE_MODES), dtype=dtype)
    # one frequency drawn in each log band, per axis: the axes share no frequency, so their
    # cross-correlation averages out over time (it would not with common frequencies)
    band = k[None] + jax.random.uniform(k_freq, (3, _TURBULENCE_MODES), dtype=dtype)
    w = (0.01 / tc) * jnp.exp(span * band)
    spectrum = std**2 * (2.0 * tc / jnp.pi) / (1.0 + (tc * w) ** 2)
    amp = jnp.sqrt(2.0 * spectrum * w * span)
    return jnp.sum(amp * jnp.cos(w * t + phase), axis=-1)


def air_velocity(t, env: Environment):
    """The air's velocity (3,) (m/s, world frame) at time ``t``: ``wind_velocity`` plus
    :func:`turbulence`."""
    return env.wind_velocity + turbulence(t, env)


def external_force(t, env: Environment, drag=None):
    """The force (3,) (N, world frame) the wind and the gust apply to the plant at time ``t`` (s).

    ``wind_force``, plus ``gust_force`` while ``gust_start <= t < gust_start + gust_duration``,
    plus, given the plant's linear ``drag`` (N s/m), the air's push ``drag x air_velocity(t)``
    (its drag acts on the airspeed ``v - w``; selected only where the air moves, so still air is
    the force of the first two to the bit). Differentiable in the forces and the wind (not in the
    window's edges: a step in time)."""
    gusting = (t >= env.gust_start) & (t < env.gust_start + env.gust_duration)
    base = env.wind_force + jnp.where(gusting, env.gust_force, jnp.zeros_like(env.gust_force))
    if drag is None:
        return base
    moving = jnp.any(env.wind_velocity != 0) | (env.turbulence_std > 0)
    return jnp.where(moving, base + drag * air_velocity(t, env), base)


def _rotation_quat(delta):
    """The unit quaternion (4,) of the rotation vector ``delta`` (3,) rad (the exponential map)."""
    sq = jnp.sum(delta**2)
    turned = sq > 0
    angle = jnp.sqrt(jnp.where(turned, sq, 1.0))
    half_sinc = jnp.where(turned, jnp.sin(angle / 2) / angle, 0.5)
    w = jnp.where(turned, jnp.cos(angle / 2), 1.0)
    return jnp.concatenate([w[None], half_sinc * delta])


#: the UGV's report's noise draws from ``fold_in(key(noise_seed), _UGV_NOISE_STREAM)``
_UGV_NOISE_STREAM = 0x0C0A


def reported_time(t, env: Environment, ts):
    """The time (s) of the deck's state the UGV's report at time ``t`` carries: ``t - ugv_delay
    ts``, not before 0 (before the start the report is the start's). ``t`` itself, to the bit,
    without a delay."""
    return jnp.where(env.ugv_delay > 0, jnp.maximum(t - env.ugv_delay * ts, 0.0), t)


def measured_ugv(g, index, env: Environment):
    """The state (4,) ``[X, Y, psi, s]`` the cooperative UGV reports at control step ``index``:
    its true ``g`` plus Gaussian noise of std ``env.ugv_noise_std`` from a stream of
    ``noise_seed``'s own (independent of the quadrotor's). ``g`` itself, to the bit, without
    noise."""
    key = jax.random.key(env.noise_seed.astype(jnp.uint32))
    key = jax.random.fold_in(jax.random.fold_in(key, _UGV_NOISE_STREAM), index)
    noisy = g + env.ugv_noise_std * jax.random.normal(key, (4,), g.dtype)
    return jnp.where(env.ugv_noise_std > 0, noisy, g)


def measured_state(x, index, env: Environment):
    """The measurement (13,) of the true state ``x`` (13,) at sample ``index`` (an integer).

    Gaussian noise of standard deviations ``env.noise_std`` = [position (m), attitude (rad),
    velocity (m/s), body rate (rad/s)]: ``p + s_p n_p``, ``v + s_v n_v``, ``omega + s_w n_w`` and the
    attitude ``q o exp(s_q n_q / 2)`` (a body-frame rotation by the vector ``s_q n_q``),
    renormalised; ``n_*`` are independent N(0, I_3) draws from ``fold_in(key(noise_seed), index)``
    (``noise_seed`` rounded to a uint32). A block whose std is 0 is ``x``'s own, to the bit.
    Vmaps over seeds and states; differentiable in ``x`` and ``noise_std``."""
    key = jax.random.fold_in(jax.random.key(env.noise_seed.astype(jnp.uint32)), index)
    std = env.noise_std
    n = jax.random.normal(key, (4, 3), x.dtype) * std[:, None]
    b = LAYOUT.unpack(x)
    q = quat_normalize(quat_multiply(b["quaternion"], _rotation_quat(n[1])))
    return LAYOUT.pack(
        position=jnp.where(std[0] > 0, b["position"] + n[0], b["position"]),
        quaternion=jnp.where(std[1] > 0, q, b["quaternion"]),
        velocity=jnp.where(std[2] > 0, b["velocity"] + n[2], b["velocity"]),
        rates=jnp.where(std[3] > 0, b["rates"] + n[3], b["rates"]),
    )


def arrival_delay(index, lag, jitter, env: Environment):
    """The delay (L1 samples, int32) of the measurement of sample ``index``: ``lag`` plus a
    uniform integer draw of ``{0, ..., jitter}`` from a stream of ``noise_seed``'s own
    (independent of the noise's draws; exactly ``lag`` at ``jitter = 0``). Vmaps over indices."""
    key = jax.random.key(env.noise_seed.astype(jnp.uint32))
    key = jax.random.fold_in(jax.random.fold_in(key, _JITTER_STREAM), index)
    extra = jax.random.randint(key, (), 0, jnp.maximum(jitter, 0) + 1)
    return lag + jnp.where(jitter > 0, extra, 0)
