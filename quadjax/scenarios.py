"""The scenarios of chapter 5, with the thesis' tables as defaults (Tables 5.1-5.3, sections 5.1-5.5).

Values the thesis does not give are the defaults of ``DEFAULTS`` (see docs/model_notes.md).
Every scenario is a ``Scenario`` of arrays, so all of them stack into one vmapped run.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import Scenario
from .constraints import AboveDeck, MinAltitude, SpeedLimit, TiltLimit
from .cooperative import CooperativeModel, check_cooperative, ugv_model, ugv_start
from .dynamics import hover_state
from .environment import FAULT_FIELDS, ground_effect, ugv
from .l1 import MAX_A_TS, l1_params
from .model import DisturbedModel, GroundEffectModel, MotorLagModel, QuadrotorModel
from .nmpc import nmpc_params
from .params import QuadParams, crazyflie, hover_thrust
from .validation import (
    check_bool,
    check_finite,
    check_range,
    check_real_dtype,
    check_shape,
    concrete,
    fail,
)

__all__ = [
    "SCENARIOS",
    "FAULT_SCENARIOS",
    "DEFAULTS",
    "VEHICLE_FIELDS",
    "override_names",
    "override_table",
    "scenario",
    "scenarios",
    "stack",
]

#: Choices where the thesis is silent; each is an override of ``scenario()``.
DEFAULTS = dict(
    ts=0.01,  # Table 5.2
    speed=0.5,  # section 5.2
    deck_height=0.25,  # UGV deck above the ground (m); not given in the thesis
    platform_half_size=(0.5, 0.5),  # deck footprint (m); not given
    landing_height=0.05,  # reference above the deck (m): "slightly above the UGV platform"
    crash_speed=0.5,  # touchdown speed (m/s) beyond which contact is a crash
    r=1000.0,  # input weight (N^-2) on the deviation from hover thrust (docs/model_notes.md)
    u_ref="hover",
    terminal_scale=1.0,
    l1_a=1.0,
    l1_cutoff=15.0,  # rad/s; not overridden and a model rotor lag tau > 0: min(15, 0.3 / tau)
    start_offset=(0.0, 0.0, 0.0),  # m, added to the scenario's start position
    q_far=None,  # None: Table 5.2's Q_far (13,); e.g. a tuned.json's weights
    q_close=None,  # None: Table 5.2's Q_close (13,)
    q_scale=1.0,  # both Q sets times this (a scalar axis for sweeps over the weights' size)
    # faults beyond the thesis (quadjax.Environment; docs/model_notes.md, "Faults"), all off
    wind_force=(0.0, 0.0, 0.0),  # N, world frame (a scalar: along world x)
    gust_force=(0.0, 0.0, 0.0),  # N, world frame (a scalar: along world x)
    gust_start=0.0,  # s
    gust_duration=0.0,  # s
    noise_std=(0.0, 0.0, 0.0, 0.0),  # [m, rad, m/s, rad/s]
    noise_seed=0,  # an integer
    measurement_delay=0,  # control steps
    maneuver_time=0.0,  # s: the UGV brakes / turns from here on
    brake_decel=0.0,  # m/s^2
    turn_rate=0.0,  # rad/s
    # state constraints of the NMPC (quadjax.constraints; docs/model_notes.md), all off (None)
    tilt_limit=None,  # deg: the body z axis within this angle of the vertical
    min_altitude=None,  # m: an absolute altitude floor
    speed_limit=None,  # m/s: |v| at most this
    deck_margin=None,  # m: height above the moving deck >= margin + deck_slope x distance
    deck_slope=0.0,  # the corridor's slope (0: a floor moving with the deck)
    # the cooperative UGV (scenario(name, cooperative=True); quadjax.cooperative)
    ugv_accel_max=1.0,  # m/s^2: |a| of the UGV's command
    ugv_yaw_rate_max=0.5,  # rad/s: |r| of the UGV's command
    ugv_route_weight=1.0,  # weight on the UGV's deviation from its route ([X, Y, psi, s])
    ugv_effort_weight=1.0,  # weight on the UGV's commands [a, r]
)

#: the constraint overrides, off when None
_CONSTRAINT_NAMES = ("tilt_limit", "min_altitude", "speed_limit", "deck_margin")

#: ``QuadParams`` fields: ``name`` sets the vehicle (the NMPC's / L1's model and the plant alike),
#: ``model_<name>`` only the controller's model, ``plant_<name>`` only the true vehicle.
VEHICLE_FIELDS = tuple(f.name for f in dataclasses.fields(QuadParams))

#: the scenario's own settings (each table entry below sets some of them); also overrides
OWN_DEFAULTS = dict(ge=False, l1=False, speed=DEFAULTS["speed"], mass_factor=1.0, rotor4=1.0)


def override_names() -> list[str]:
    """Every keyword ``scenario()`` accepts (also every grid and Monte-Carlo name of a sweep)."""
    vehicle = [f"{pre}{f}" for f in VEHICLE_FIELDS for pre in ("", "model_", "plant_")]
    return sorted(set(DEFAULTS) | set(OWN_DEFAULTS) | set(vehicle))


#: unit of each non-vehicle override ("" for dimensionless or a switch); vehicle fields:
#: ``params.FIELD_UNITS``
OVERRIDE_UNITS = dict(
    ts="s",
    speed="m/s",
    deck_height="m",
    platform_half_size="m",
    landing_height="m",
    crash_speed="m/s",
    r="N^-2",
    u_ref="N",
    terminal_scale="",
    l1_a="1/s",
    l1_cutoff="rad/s",
    start_offset="m",
    q_far="",
    q_close="",
    q_scale="",
    wind_force="N",
    gust_force="N",
    gust_start="s",
    gust_duration="s",
    noise_std="m, rad, m/s, rad/s",
    noise_seed="",
    measurement_delay="control steps",
    maneuver_time="s",
    brake_decel="m/s^2",
    turn_rate="rad/s",
    tilt_limit="deg",
    min_altitude="m",
    speed_limit="m/s",
    deck_margin="m",
    deck_slope="",
    ugv_accel_max="m/s^2",
    ugv_yaw_rate_max="rad/s",
    ugv_route_weight="",
    ugv_effort_weight="",
    ge="",
    l1="",
    mass_factor="",
    rotor4="",
)


def override_table() -> list[tuple]:
    """``[(name, default, unit)]`` for every ``override_names()`` entry: the value a scenario has
    when nobody sets it (a scenario's own settings may differ: ``SCENARIOS``), and its unit."""
    from .params import FIELD_UNITS

    vehicle = crazyflie()
    rows = []
    for name in override_names():
        if name in DEFAULTS or name in OWN_DEFAULTS:
            default = DEFAULTS.get(name, OWN_DEFAULTS.get(name))
            rows.append((name, default, OVERRIDE_UNITS[name]))
            continue
        field = name.split("_", 1)[1] if name.startswith(("model_", "plant_")) else name
        value = np.asarray(getattr(vehicle, field)).tolist()
        rows.append((name, value, FIELD_UNITS[field]))
    return rows


#: name -> (description, settings)
SCENARIOS = {
    "hover": ("5.1 hover from the ground to [0, 0, 5], NMPC", dict(kind="hover")),
    "landing_nmpc": ("5.2 landing at 0.5 m/s, no ground effect, NMPC", dict(ge=False, l1=False)),
    "landing_nmpc_ge": ("5.2 landing at 0.5 m/s with ground effect, NMPC", dict(ge=True, l1=False)),
    "landing_l1_ge": (
        "5.2 landing at 0.5 m/s with ground effect, NMPC + L1",
        dict(ge=True, l1=True),
    ),
    "fast_nmpc_ge": (
        "5.3 landing at 1.5 m/s with ground effect, NMPC",
        dict(ge=True, l1=False, speed=1.5),
    ),
    "fast_l1_ge": (
        "5.3 landing at 1.5 m/s with ground effect, NMPC + L1",
        dict(ge=True, l1=True, speed=1.5),
    ),
    "heavy_nmpc_ge": (
        "5.4 plant mass 2 m, ground effect, NMPC",
        dict(ge=True, l1=False, mass_factor=2.0),
    ),
    "heavy_l1_ge": (
        "5.4 plant mass 2 m, ground effect, NMPC + L1",
        dict(ge=True, l1=True, mass_factor=2.0),
    ),
    "rotor_nmpc_ge": (
        "5.5 rotor 4 at 50 %, ground effect, NMPC",
        dict(ge=True, l1=False, rotor4=0.5),
    ),
    "rotor_l1_ge": (
        "5.5 rotor 4 at 50 %, ground effect, NMPC + L1",
        dict(ge=True, l1=True, rotor4=0.5),
    ),
}

#: ``crazyflie()``'s inertia (kg m^2), for the inertia-error scenarios (a test checks it)
_CRAZYFLIE_INERTIA = (2.4e-5, 2.4e-5, 3.2e-5)
#: the faults beyond the thesis, each at a size a 27 g Crazyflie meets: name -> (what, its settings)
_FAULTS = {
    "gust": (
        "a lateral gust of 0.1 N (0.37 g) for 0.2 s at t = 4 s",
        dict(gust_force=(0.0, 0.1, 0.0), gust_start=4.0, gust_duration=0.2),
    ),
    "wind": (
        "a steady crosswind force of 0.02 N (0.075 g) along y",
        dict(wind_force=(0.0, 0.02, 0.0)),
    ),
    "noise": (
        "measurement noise, std 2 mm, 0.5 deg, 5 mm/s, 0.05 rad/s (seed 0)",
        dict(noise_std=(0.002, float(np.deg2rad(0.5)), 0.005, 0.05), noise_seed=0),
    ),
    "delay10": ("the measurement 1 control step (10 ms) late", dict(measurement_delay=1)),
    "delay": ("the measurement 2 control steps (20 ms) late", dict(measurement_delay=2)),
    "delay50": ("the measurement 5 control steps (50 ms) late", dict(measurement_delay=5)),
    "delay10_aware": (
        "the measurement 10 ms late, a delay-aware controller",
        dict(measurement_delay=1, delay_aware=True),
    ),
    "wind_offset_free": (
        "the steady 0.02 N crosswind, an NMPC that predicts the L1's unmatched estimate",
        dict(wind_force=(0.0, 0.02, 0.0), offset_free=True),
    ),
    "delay_aware": (
        "the measurement 20 ms late, a delay-aware controller",
        dict(measurement_delay=2, delay_aware=True),
    ),
    "delay50_aware": (
        "the measurement 50 ms late, a delay-aware controller",
        dict(measurement_delay=5, delay_aware=True),
    ),
    "brake": (
        "the UGV brakes at 0.5 m/s^2 from t = 3 s (stops at 4 s)",
        dict(maneuver_time=3.0, brake_decel=0.5),
    ),
    "turn": ("the UGV turns at 0.3 rad/s from t = 3 s", dict(maneuver_time=3.0, turn_rate=0.3)),
    "inertia": (
        "the plant's inertia 30 % above the model's",
        dict(plant_inertia=tuple(1.3 * v for v in _CRAZYFLIE_INERTIA)),
    ),
    "rotor_loss": ("rotor 4 lost (0 % thrust)", dict(rotor4=0.0)),
}
#: name -> (description, settings): the faults beyond the thesis, with ground effect, with and
#: without the L1. Not in ``SCENARIOS`` (the thesis' chapter 5, whose claims ``reproduce`` checks);
#: ``scenario(name)`` builds both, ``quadjax reproduce --faults`` runs these too.
FAULT_SCENARIOS = {
    f"{fault}_{ctrl}_ge": (
        f"{what}, ground effect, {'NMPC + L1' if ctrl == 'l1' else 'NMPC'}",
        dict(ge=True, l1=ctrl == "l1", **settings),
    )
    for fault, (what, settings) in _FAULTS.items()
    for ctrl in ("l1", "nmpc")
}


#: override -> (shape, rule text, predicate) of the numeric settings ``scenario()`` checks itself
#: (each also finite and real); vehicle fields are checked by ``crazyflie`` / ``QuadParams``
_RULES = {
    "ts": ((), "ts > 0 (s)", lambda a: a > 0),
    "speed": ((), "speed >= 0 (m/s)", lambda a: a >= 0),
    "deck_height": ((), "deck_height >= 0 (m)", lambda a: a >= 0),
    "platform_half_size": ((2,), "every half size >= 0 (m)", lambda a: a >= 0),
    "landing_height": ((), "landing_height >= 0 (m above the deck)", lambda a: a >= 0),
    "crash_speed": ((), "crash_speed > 0 (m/s)", lambda a: a > 0),
    "r": ([(), (4,)], "every r >= 0 (N^-2)", lambda a: a >= 0),
    "terminal_scale": ((), "terminal_scale >= 0", lambda a: a >= 0),
    "l1_a": ((), "l1_a > 0 (As = -a I must be Hurwitz)", lambda a: a > 0),
    "l1_cutoff": ((), "l1_cutoff > 0 (rad/s)", lambda a: a > 0),
    "start_offset": ((3,), None, None),  # any finite offset (m)
    "mass_factor": ((), "mass_factor > 0 (plant mass = factor x mass)", lambda a: a > 0),
    "rotor4": ((), "rotor4 >= 0 (thrust efficiency of rotor 4)", lambda a: a >= 0),
    "q_far": ((13,), "every weight >= 0 ([p(3), q(4), v(3), omega(3)])", lambda a: a >= 0),
    "q_close": ((13,), "every weight >= 0 ([p(3), q(4), v(3), omega(3)])", lambda a: a >= 0),
    "q_scale": ((), "q_scale > 0 (Q_far and Q_close times this)", lambda a: a > 0),
    "wind_force": ([(), (3,)], None, None),  # any finite force (N)
    "gust_force": ([(), (3,)], None, None),
    "gust_start": ((), "gust_start >= 0 (s)", lambda a: a >= 0),
    "gust_duration": ((), "gust_duration >= 0 (s)", lambda a: a >= 0),
    "noise_std": ((4,), "every noise_std >= 0 ([m, rad, m/s, rad/s])", lambda a: a >= 0),
    "noise_seed": (
        (),
        "noise_seed an integer in [0, 2^32)",
        lambda a: (a >= 0) & (a < 2**32) & (a == np.round(a)),
    ),
    "measurement_delay": (
        (),
        "measurement_delay an integer >= 0 (control steps)",
        lambda a: (a >= 0) & (a == np.round(a)),
    ),
    "maneuver_time": ((), "maneuver_time >= 0 (s)", lambda a: a >= 0),
    "brake_decel": ((), "brake_decel >= 0 (m/s^2)", lambda a: a >= 0),
    "turn_rate": ((), None, None),  # any finite rate (rad/s)
    "tilt_limit": ((), "0 < tilt_limit <= 180 (deg; None: no limit)", lambda a: (a > 0) & (a <= 180)),
    "min_altitude": ((), None, None),  # any finite floor (m)
    "speed_limit": ((), "speed_limit > 0 (m/s; None: no limit)", lambda a: a > 0),
    "deck_margin": ((), None, None),  # checked against landing_height below
    "deck_slope": ((), "deck_slope >= 0", lambda a: a >= 0),
    "ugv_accel_max": ((), "ugv_accel_max > 0 (m/s^2)", lambda a: a > 0),
    "ugv_yaw_rate_max": ((), "ugv_yaw_rate_max > 0 (rad/s)", lambda a: a > 0),
    "ugv_route_weight": ((), "ugv_route_weight >= 0", lambda a: a >= 0),
    "ugv_effort_weight": ((), "ugv_effort_weight > 0 (the UGV's commands must pay)", lambda a: a > 0),
}

#: the overrides that become ``Environment`` fault fields (``ugv()`` keywords)
_FAULT_NAMES = FAULT_FIELDS


def _check_settings(own: dict, cfg: dict) -> None:
    """Check every non-vehicle setting of ``scenario()`` (whatever the scenario uses), by name."""
    owner = "scenario()"
    values = {**cfg, **own}
    for name, (shape, rule, ok) in _RULES.items():
        v = values[name]
        if v is None and name in ("q_far", "q_close", *_CONSTRAINT_NAMES):
            continue
        check_real_dtype(owner, name, v)
        check_shape(owner, name, v, shape)
        check_finite(owner, name, v)
        if rule is not None:
            check_range(owner, name, v, rule, ok)
    u_ref = cfg["u_ref"]
    if isinstance(u_ref, str):
        if u_ref not in ("hover", "zero"):
            fail(owner, "u_ref", u_ref, "'hover', 'zero' or (4,) thrusts (N)")
    else:
        check_real_dtype(owner, "u_ref", u_ref)
        check_shape(owner, "u_ref", u_ref, (4,), "(thrusts in N)")
        check_finite(owner, "u_ref", u_ref)
    for name in ("ge", "l1"):
        check_bool(owner, name, own[name], allow_01=True)
    margin, height = cfg["deck_margin"], concrete(cfg["landing_height"])
    margin = None if margin is None else concrete(margin)
    if margin is not None and height is not None and not margin <= height:
        fail(owner, "deck_margin", margin, f"deck_margin <= landing_height = {height.tolist()} m "
             "(the landing reference itself would violate it)")
    a, ts = concrete(cfg["l1_a"]), concrete(cfg["ts"])
    if a is not None and ts is not None and not a * ts < MAX_A_TS:
        fail(
            owner,
            "l1_a",
            a,
            f"l1_a * ts < {MAX_A_TS:.4f} (ts = {ts.tolist()}; stability of the L1's sampled "
            "prediction error)",
        )


def _vehicle(which: str, fields: dict) -> QuadParams:
    """``crazyflie(**fields)``, an error naming the overrides it came from (``plant_*``, ...)."""
    try:
        return crazyflie(**fields)
    except (ValueError, TypeError) as e:
        raise type(e)(
            f"scenario(): the {which} vehicle ({which}_<field> or <field> overrides): {e}"
        ) from None


def scenario(
    name: str,
    *,
    prediction_model: QuadrotorModel | None = None,
    plant_model: QuadrotorModel | None = None,
    predict_ground_effect: bool = False,
    lag_aware: bool = False,
    cooperative: bool = False,
    delay_aware: bool = False,
    offset_free: bool = False,
    **overrides,
) -> Scenario:
    """Build a named scenario of ``SCENARIOS`` or ``FAULT_SCENARIOS`` with ``overrides``.

    ``prediction_model`` / ``plant_model``: the equations of the NMPC's prediction
    (``Scenario.nmpc.prediction_model``) and of the true vehicle (``Scenario.plant_model``); the
    stock :class:`quadjax.QuadrotorModel` by default. They are values, not numbers: not sweep names.
    ``predict_ground_effect=True``: the NMPC predicts with :class:`quadjax.GroundEffectModel` above
    the deck (an NMPC that knows ground effect; not with ``prediction_model``), and ``u_ref =
    "hover"`` becomes the thrust that hovers at the landing reference in that model.
    ``lag_aware=True``: the NMPC predicts with :class:`quadjax.MotorLagModel` (the rotor thrusts
    as states, lagging by the model's ``motor_time_constant``: set it with
    ``motor_time_constant=`` (model and plant) or ``model_motor_time_constant=``); the weights of
    the four thrust states are 0 (13 weights are padded).
    ``cooperative=True``: the UGV helps (:mod:`quadjax.cooperative`): one NMPC plans the quadrotor
    relative to the deck and the UGV (:class:`quadjax.CooperativeModel`), whose route is the
    scenario's UGV motion, weighted by ``ugv_route_weight``, its commands by
    ``ugv_effort_weight``, within ``ugv_accel_max`` / ``ugv_yaw_rate_max``; landing scenarios
    only, not with another prediction model.
    ``offset_free=True``: the NMPC predicts with :class:`quadjax.model.DisturbedModel`, whose
    force the loop sets every step from the L1's unmatched estimate (offset-free MPC: a steady
    crosswind becomes a known force).
    ``delay_aware=True``: a controller that knows the measurement delay (``measurement_delay``
    control steps): its NMPC starts from the measurement predicted over the delay with its model
    and the commands it sent, its L1's predictor runs on the delayed timeline.

    Overrides (``override_names()`` lists them all): entries of ``DEFAULTS`` (e.g. ``r=0.5``,
    ``landing_height=0.1``, ``l1_cutoff=10.0``, ``start_offset=(0.1, 0, 0)``, ``q_far=...`` and
    ``q_close=...`` (13 weights each, e.g. ``**quadjax.load_weights("out/tune")``), ``q_scale``
    (both times a scalar)), the scenario's own
    settings (``ge``, ``l1``, ``speed``, ``mass_factor`` (plant mass = factor x the plant's
    ``mass``), ``rotor4``), the faults (``Environment``'s fields: ``wind_force`` / ``gust_force``
    (3,) N or a scalar along world x, ``gust_start``, ``gust_duration`` (s, >= 0), ``noise_std``
    (4,) >= 0, ``noise_seed`` and ``measurement_delay`` (integers >= 0), ``maneuver_time`` (s, >=
    0), ``brake_decel`` (m/s^2, >= 0), ``turn_rate`` (rad/s)), the NMPC's state constraints
    (``tilt_limit`` deg in (0, 180], ``min_altitude`` m, ``speed_limit`` m/s > 0, ``deck_margin``
    m <= ``landing_height`` with ``deck_slope`` >= 0: :mod:`quadjax.constraints`; ``None``, the
    default, is off; a sweep over one keeps it set in every run), and every ``QuadParams`` field: ``rho=4.0`` sets the vehicle (model and
    plant), ``model_drag=0.0`` only the NMPC's / L1's model, ``plant_inertia=...`` only the true
    vehicle. Raises ``ValueError`` for an unknown name or override (listing the known ones), or an
    invalid value (naming the override, its value and the rule). Every override is checked, also
    those the scenario does not use (``speed`` of ``"hover"``): real numbers (``TypeError`` for
    bools, complex, strings), finite, of the shape listed in ``_RULES`` (scalars; ``r`` scalar or
    (4,); ``platform_half_size`` (2,); ``start_offset`` (3,); ``q_far`` / ``q_close`` (13,);
    ``u_ref`` ``"hover"``, ``"zero"`` or (4,)), in range (``ts``, ``crash_speed``, ``l1_a``,
    ``l1_cutoff``, ``mass_factor`` > 0; ``speed``, ``deck_height``, ``landing_height``, ``r``,
    ``terminal_scale``, ``rotor4``, the weights >= 0), ``ge`` / ``l1`` bools (or 0 / 1), and the
    pair ``l1_a * ts < MAX_A_TS`` (the L1's sampled error is stable); vehicle fields by the rules of
    ``QuadParams``. A plant made heavier by ``mass_factor`` is not required to lift itself (it is
    an experiment, not a vehicle one would build). Traceable: overrides may be tracers
    (``quadjax.sensitivity`` differentiates through this function), whose values are then not
    checked (their shapes and dtypes are).

    Args:
      name: a name of ``SCENARIOS`` or ``FAULT_SCENARIOS`` (``quadjax list scenarios``).
      prediction_model: the NMPC's prediction equations (default: the stock model).
      plant_model: the true vehicle's equations (default: the stock model).
      predict_ground_effect: the NMPC predicts with ``GroundEffectModel`` above the deck.
      lag_aware: the NMPC predicts with ``MotorLagModel`` (rotor thrusts as states).
      cooperative: one NMPC plans the quadrotor and the UGV together (landing scenarios only).
      delay_aware: the NMPC and the L1 know the measurement delay.
      offset_free: the NMPC predicts the L1's unmatched force (``DisturbedModel``).
      **overrides: the overrides above, by name (``override_names()``).

    Returns:
      Scenario: the scenario, a pytree of arrays (stack several with ``quadjax.scenarios.stack``).

    Raises:
      ValueError: an unknown name or override, or an invalid value (naming it, its value and the rule).
      TypeError: a bool, complex or non-numeric value where a real number is expected.
    """
    if name not in SCENARIOS and name not in FAULT_SCENARIOS:
        raise ValueError(
            f"unknown scenario {name!r}; known: {', '.join(SCENARIOS)}; "
            f"fault scenarios: {', '.join(FAULT_SCENARIOS)}"
        )
    own = dict(OWN_DEFAULTS, kind="landing")
    settings = (SCENARIOS.get(name) or FAULT_SCENARIOS[name])[1]
    own.update({k: v for k, v in settings.items() if k in own})
    # a fault scenario may name a controller structure (the delay-aware one)
    delay_aware = delay_aware or bool(settings.get("delay_aware", False))
    offset_free = offset_free or bool(settings.get("offset_free", False))
    settings = {k: v for k, v in settings.items() if k not in ("delay_aware", "offset_free")}
    # a fault scenario's other settings are overrides the caller's own overrides replace
    overrides = {**{k: v for k, v in settings.items() if k not in own}, **overrides}
    cfg = dict(DEFAULTS)
    unknown = set(overrides) - set(override_names())
    if unknown:
        raise ValueError(
            f"scenario(): unknown override(s) {sorted(unknown)}; known: {', '.join(override_names())}"
        )
    both, model_kw, plant_kw = {}, {}, {}
    for k, v in overrides.items():
        if k in VEHICLE_FIELDS:
            both[k] = v
        elif k.startswith("model_") and k[6:] in VEHICLE_FIELDS:
            model_kw[k[6:]] = v
        elif k.startswith("plant_") and k[6:] in VEHICLE_FIELDS:
            plant_kw[k[6:]] = v
        else:
            (own if k in own else cfg)[k] = v
    _check_settings(own, cfg)
    weights = {k: cfg[k] for k in ("q_far", "q_close") if cfg[k] is not None}
    offset = cfg["start_offset"]

    model = _vehicle("model", {**both, **model_kw})
    # the plant is the model's vehicle unless told otherwise; its mass carries the payload factor
    plant = _vehicle("plant", {**both, **plant_kw}) if plant_kw or model_kw else model
    plant = eqx.tree_at(lambda p: p.mass, plant, own["mass_factor"] * plant.mass)
    dtype = model.mass.dtype
    faults = {k: cfg[k] for k in _FAULT_NAMES}
    for k in ("wind_force", "gust_force"):  # a scalar force acts along world x
        if np.ndim(faults[k]) == 0:
            faults[k] = jnp.asarray(faults[k], dtype) * jnp.array([1.0, 0.0, 0.0], dtype)
    if own["kind"] == "hover":
        # Table 5.2: from the origin at rest to [0, 0, 5]; a fixed target, no UGV motion, no ground
        # effect (the thesis introduces it in 5.2)
        env = ugv(model, speed=0.0, deck_height=0.0, ground_effect=False, **faults)
        start = np.array([0.0, 0.0, 0.0])
        landing_height = 5.0
    else:
        env = ugv(
            model,
            speed=own["speed"],
            deck_height=cfg["deck_height"],
            platform_half_size=cfg["platform_half_size"],
            ground_effect=bool(own["ge"]),
            rotor_gain=(1.0, 1.0, 1.0, own["rotor4"]),
            **faults,
        )
        start = np.array([2.0, 0.0, 5.0])  # Table 5.3
        landing_height = cfg["landing_height"]
    check_bool("scenario()", "lag_aware", lag_aware)
    check_bool("scenario()", "cooperative", cooperative)
    check_bool("scenario()", "delay_aware", delay_aware)
    check_bool("scenario()", "offset_free", offset_free)
    if offset_free:
        if lag_aware or predict_ground_effect or cooperative or prediction_model is not None:
            raise ValueError(
                "scenario(): offset_free=True is exclusive with lag_aware, predict_ground_effect, "
                "cooperative and prediction_model (it chooses quadjax.model.DisturbedModel)"
            )
        prediction_model = DisturbedModel()
    if delay_aware and cooperative:
        raise ValueError("scenario(): delay_aware=True is not implemented for cooperative=True")
    if cooperative:
        check_cooperative("scenario()", own["kind"])
        if lag_aware or predict_ground_effect or prediction_model is not None:
            raise ValueError(
                "scenario(): cooperative=True is exclusive with lag_aware, predict_ground_effect "
                "and prediction_model (it chooses quadjax.CooperativeModel)"
            )
        prediction_model = CooperativeModel(
            ugv=ugv_model(cfg["ugv_accel_max"], cfg["ugv_yaw_rate_max"])
        )
    check_bool("scenario()", "predict_ground_effect", predict_ground_effect)
    if lag_aware:
        if prediction_model is not None or predict_ground_effect:
            raise ValueError(
                "scenario(): lag_aware=True, predict_ground_effect=True and prediction_model are "
                "exclusive (lag_aware chooses quadjax.MotorLagModel)"
            )
        prediction_model = MotorLagModel()
    if predict_ground_effect:
        if prediction_model is not None:
            raise ValueError(
                "scenario(): predict_ground_effect=True and prediction_model are exclusive "
                "(predict_ground_effect chooses quadjax.GroundEffectModel above the deck)"
            )
        deck = jnp.asarray(0.0 if own["kind"] == "hover" else cfg["deck_height"], dtype)
        prediction_model = GroundEffectModel(surface_height=deck)
        if isinstance(cfg["u_ref"], str) and cfg["u_ref"] == "hover":
            # the input the prediction needs to hover at the reference: thrust the cushion carries
            # is not a deviation to penalise (else R pulls the vehicle below the reference)
            cushion = ground_effect(jnp.asarray(landing_height, dtype), model)
            cfg["u_ref"] = jnp.full(4, hover_thrust(model) / cushion, dtype)
    c = concrete(offset)
    if c is not None:
        c = c.astype(float)
        x0 = hover_state(tuple(start + c) if np.any(c) else tuple(start), dtype)
    else:
        x0 = hover_state(tuple(start), dtype).at[:3].add(jnp.asarray(offset, dtype))
    if cooperative:
        weights, r, u_ref = _cooperative_weights(cfg, weights, model, dtype)
    else:
        r, u_ref = cfg["r"], cfg["u_ref"]
    nmpc = nmpc_params(
        model,
        r=r,
        u_ref=u_ref,
        terminal_scale=cfg["terminal_scale"],
        prediction_model=prediction_model,
        constraints=_nmpc_constraints(cfg, landing_height, dtype),
        **weights,
    )
    if "q_scale" in overrides:
        scale = jnp.asarray(cfg["q_scale"], dtype)
        nmpc = eqx.tree_at(
            lambda n: (n.q_far, n.q_close), nmpc, (scale * nmpc.q_far, scale * nmpc.q_close)
        )
    return Scenario(
        x0=x0,
        model=model,
        plant=plant,
        env=env,
        nmpc=nmpc,
        l1=l1_params(
            a=cfg["l1_a"],
            # not overridden: the default for the model's rotor lag (15 rad/s without one)
            cutoff=cfg["l1_cutoff"] if "l1_cutoff" in overrides else None,
            gain=1.0 if own["l1"] else 0.0,
            model=model,
        ),
        ts=jnp.asarray(cfg["ts"], dtype),
        landing_height=jnp.asarray(landing_height, dtype),
        crash_speed=jnp.asarray(cfg["crash_speed"], dtype),
        plant_model=QuadrotorModel() if plant_model is None else plant_model,
        ugv0=ugv_start(env) if cooperative else None,
        delay_compensation=jnp.ones((), dtype) if delay_aware else None,
    )


def _cooperative_weights(cfg, weights, model, dtype):
    """The joint NMPC's weights (17 states, 6 inputs): Table 5.2's (or the overrides') on the
    relative quadrotor, ``ugv_route_weight`` on the UGV's four states; ``r`` on the thrusts,
    ``ugv_effort_weight`` on the UGV's commands; the thrusts measured from hover (or ``u_ref``),
    the UGV's commands from zero."""
    from .nmpc import TABLE_5_2_Q_CLOSE, TABLE_5_2_Q_FAR

    route = jnp.full(4, 1.0, dtype) * jnp.asarray(cfg["ugv_route_weight"], dtype)
    out = {}
    for name, table in (("q_far", TABLE_5_2_Q_FAR), ("q_close", TABLE_5_2_Q_CLOSE)):
        w = jnp.asarray(weights.get(name, table), dtype)
        out[name] = jnp.concatenate([w, route])
    r = jnp.broadcast_to(jnp.asarray(cfg["r"], dtype), (4,))
    effort = jnp.full(2, 1.0, dtype) * jnp.asarray(cfg["ugv_effort_weight"], dtype)
    u_ref = cfg["u_ref"]
    if isinstance(u_ref, str):
        u_ref = jnp.full(4, hover_thrust(model) if u_ref == "hover" else 0.0, dtype)
    u_ref = jnp.concatenate([jnp.asarray(u_ref, dtype), jnp.zeros(2, dtype)])
    return out, jnp.concatenate([r, effort]), u_ref


def _nmpc_constraints(cfg: dict, landing_height, dtype) -> tuple:
    """The NMPC's constraints of the overrides that are set (``None`` is off), in a fixed order."""
    as_array = lambda v: jnp.asarray(v, dtype)
    out = []
    if cfg["tilt_limit"] is not None:
        out.append(TiltLimit(as_array(cfg["tilt_limit"])))
    if cfg["min_altitude"] is not None:
        out.append(MinAltitude(as_array(cfg["min_altitude"])))
    if cfg["speed_limit"] is not None:
        out.append(SpeedLimit(as_array(cfg["speed_limit"])))
    if cfg["deck_margin"] is not None:
        out.append(AboveDeck(as_array(cfg["deck_margin"]), as_array(cfg["deck_slope"]),
                                as_array(landing_height)))
    return tuple(out)


def stack(items) -> Scenario:
    """Stack scenarios along a new leading axis (for ``simulate_batch`` / ``jax.vmap``)."""
    return jax.tree.map(lambda *a: jnp.stack(a), *items)


def scenarios(names=None, **overrides) -> Scenario:
    """The named scenarios (all of ``SCENARIOS`` by default) stacked, with shared ``overrides``."""
    names = list(SCENARIOS) if names is None else list(names)
    return stack([scenario(n, **overrides) for n in names])
