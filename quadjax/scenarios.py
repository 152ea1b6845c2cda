"""The scenarios of chapter 5, with the thesis' tables as defaults (Tables 5.1-5.3, sections 5.1-5.5).

Values the thesis does not give are the defaults of ``SETTINGS`` (see docs/model_notes.md).
Every scenario is a ``Scenario`` of arrays, so all of them stack into one vmapped run.

``scenario(name, **kw)`` validates once into a :class:`ScenarioSpec` (:func:`scenario_spec`), then
:func:`build` composes small builders: :func:`build_vehicles`, :func:`build_environment`,
:func:`build_start` and :func:`build_controllers`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import Scenario
from .constraints import AboveDeck, MinAltitude, SpeedLimit, TiltLimit
from .cooperative import CooperativeModel, check_cooperative, ugv_start
from .dynamics import hover_state
from .environment import CONTACT_DEFAULTS, CONTACT_FIELDS, FAULT_FIELDS, Environment, ugv
from .l1 import MAX_A_TS, L1Params, l1_params
from .model import QuadrotorModel
from .nmpc import NMPCParams, nmpc_params
from .options import Option
from .params import QuadParams, crazyflie, hover_thrust
from .predictions import PREDICTIONS, PredictionRequest, prediction_names
from .touchdown import TOUCHDOWN_DEFAULTS, touchdown_params
from .validation import (
    TS_RULE,
    check_bool,
    check_finite,
    check_range,
    check_real_dtype,
    check_shape,
    concrete,
    fail,
)

__all__ = [
    "structure_groups",
    "SCENARIOS",
    "FAULT_SCENARIOS",
    "DEFAULTS",
    "SETTINGS",
    "MISSIONS",
    "OWN_SETTINGS",
    "Setting",
    "VEHICLE_FIELDS",
    "ScenarioSpec",
    "scenario_spec",
    "build",
    "build_vehicles",
    "build_environment",
    "build_start",
    "build_controllers",
    "override_names",
    "override_table",
    "scenario",
    "scenarios",
    "stack",
]


def Setting(default, unit: str, doc: str, shape=(), rule: str | None = None, ok=None,  # noqa: N802
            optional: bool = False) -> Option:
    """One scenario override, declared once: an :class:`quadjax.options.Option` of kind
    ``"array"`` (a traced parameter) with its default, unit, shape, rule and doc.

    shape: the shape it must have (a list: one of several); rule / ok: the rule's text and its
    predicate on the numpy value (``None``: any finite value); optional: ``None`` is allowed (off).
    ``DEFAULTS``, ``OVERRIDE_UNITS`` and the checks of ``scenario()`` are read from
    :data:`SETTINGS`.
    """
    return Option(kind="array", default=default, doc=doc, unit=unit, shape=shape, text=rule,
                  ok=ok, optional=optional)


_GE0 = lambda a: a >= 0  # noqa: E731
_GT0 = lambda a: a > 0  # noqa: E731
_WEIGHTS = "every weight >= 0 ([p(3), q(4), v(3), omega(3)])"

#: every non-vehicle override of ``scenario()``: the choices where the thesis is silent (each with
#: its reason in docs/model_notes.md), the faults beyond the thesis, the constraints and the
#: cooperative UGV
SETTINGS = {
    "ts": Setting(0.01, "s", "control sample time (Table 5.2)", (), TS_RULE, _GT0),
    "speed": Setting(0.5, "m/s", "UGV speed (section 5.2)", (), "speed >= 0 (m/s)", _GE0),
    "deck_height": Setting(0.25, "m", "UGV deck above the ground; not given in the thesis", (),
                           "deck_height >= 0 (m)", _GE0),
    "platform_half_size": Setting((0.5, 0.5), "m", "deck footprint (half sizes); not given",
                                  (2,), "every half size >= 0 (m)", _GE0),
    "landing_height": Setting(0.05, "m", "reference above the deck: 'slightly above the UGV "
                              "platform'", (), "landing_height >= 0 (m above the deck)", _GE0),
    "crash_speed": Setting(0.5, "m/s", "touchdown speed beyond which contact is a crash", (),
                           "crash_speed > 0 (m/s)", _GT0),
    "r": Setting(1000.0, "N^-2", "input weight on the deviation from hover thrust "
                 "(docs/model_notes.md)", [(), (4,)], "every r >= 0 (N^-2)", _GE0),
    "u_ref": Setting("hover", "N", "the input reference: 'hover', 'zero' or (4,) thrusts",
                     (4,)),
    "terminal_scale": Setting(1.0, "", "terminal weight = this x Q", (), "terminal_scale >= 0",
                              _GE0),
    "l1_a": Setting(1.0, "1/s", "the L1 predictor's As = -a I", (),
                    "l1_a > 0 (As = -a I must be Hurwitz)", _GT0),
    "l1_cutoff": Setting(15.0, "rad/s", "the L1 filter's cutoff (not overridden and a model rotor "
                         "lag tau > 0: min(15, 0.3 / tau))", (), "l1_cutoff > 0 (rad/s)", _GT0),
    "start_offset": Setting((0.0, 0.0, 0.0), "m", "added to the scenario's start position",
                            (3,)),
    "q_far": Setting(None, "", "Q_far (13,); None: Table 5.2's (e.g. a tuned.json's weights)",
                     (13,), _WEIGHTS, _GE0, optional=True),
    "q_close": Setting(None, "", "Q_close (13,); None: Table 5.2's", (13,), _WEIGHTS, _GE0,
                       optional=True),
    "q_scale": Setting(1.0, "", "both Q sets times this (a scalar axis for sweeps)", (),
                       "q_scale > 0 (Q_far and Q_close times this)", _GT0),
    # faults beyond the thesis (quadjax.Environment; docs/model_notes.md, "Faults"), all off
    "wind_force": Setting((0.0, 0.0, 0.0), "N", "steady wind, world frame (a scalar: along x)",
                          [(), (3,)]),
    "gust_force": Setting((0.0, 0.0, 0.0), "N", "gust, world frame (a scalar: along x)",
                          [(), (3,)]),
    "wind_velocity": Setting((0.0, 0.0, 0.0), "m/s", "the air's mean velocity, world frame (a "
                             "scalar: along x); the plant's drag acts on its airspeed", [(), (3,)]),
    "turbulence_std": Setting(0.0, "m/s", "Dryden-form turbulence of the air, per axis", (),
                              "turbulence_std >= 0 (m/s)", _GE0),
    "turbulence_length": Setting(5.0, "m", "the turbulence's length scale", (),
                                 "turbulence_length > 0 (m)", _GT0),
    "ugv_noise_std": Setting((0.0, 0.0, 0.0, 0.0), "m, m, rad, m/s", "noise on the state the "
                             "cooperative UGV reports [X, Y, psi, s]", (4,),
                             "every ugv_noise_std >= 0 ([m, m, rad, m/s])", _GE0),
    "ugv_delay": Setting(0, "control steps", "how late the UGV's report (the deck's position, "
                         "the cooperative UGV's state) reaches the controller", (),
                         "ugv_delay an integer >= 0 (control steps)",
                         lambda a: (a >= 0) & (a == np.round(a))),
    "gust_start": Setting(0.0, "s", "the gust's start", (), "gust_start >= 0 (s)", _GE0),
    "gust_duration": Setting(0.0, "s", "the gust's duration", (), "gust_duration >= 0 (s)",
                             _GE0),
    "noise_std": Setting((0.0, 0.0, 0.0, 0.0), "m, rad, m/s, rad/s", "sensor noise std",
                         (4,), "every noise_std >= 0 ([m, rad, m/s, rad/s])", _GE0),
    "noise_seed": Setting(0, "", "seed of the sensor noise", (),
                          "noise_seed an integer in [0, 2^32)",
                          lambda a: (a >= 0) & (a < 2**32) & (a == np.round(a))),
    "measurement_delay": Setting(0, "control steps", "measurement delay", (),
                                 "measurement_delay an integer >= 0 (control steps)",
                                 lambda a: (a >= 0) & (a == np.round(a))),
    "delay_jitter": Setting(0, "control steps", "the measurement delay's variation: each sample "
                            "late by measurement_delay + U{0..delay_jitter} steps", (),
                            "delay_jitter an integer >= 0 (control steps)",
                            lambda a: (a >= 0) & (a == np.round(a))),
    "assumed_delay": Setting(None, "s", "the delay the delay-aware controller predicts over "
                             "(fractional; None: measurement_delay x ts as configured)", (),
                             "assumed_delay >= 0 (s; None: the configured delay)", _GE0,
                             optional=True),
    "assumed_ugv_delay": Setting(0.0, "s", "the age the controller assumes the UGV's report "
                                 "has: it leads the reported target by the reference velocity "
                                 "over it (not cooperative)", (),
                                 "assumed_ugv_delay >= 0 (s)", _GE0),
    "maneuver_time": Setting(0.0, "s", "the UGV brakes / turns from here on", (),
                             "maneuver_time >= 0 (s)", _GE0),
    "brake_decel": Setting(0.0, "m/s^2", "the UGV's braking", (), "brake_decel >= 0 (m/s^2)",
                           _GE0),
    "turn_rate": Setting(0.0, "rad/s", "the UGV's turn rate"),
    "brake_to": Setting(0.0, "m/s", "the speed the UGV's braking ends at (0: it stops)", (),
                        "brake_to >= 0 (m/s)", _GE0),
    "ugv_speed_max": Setting(0.0, "m/s", "the cooperative UGV plant's top speed (0: none; its "
                             "NMPC's model has none)", (), "ugv_speed_max >= 0 (m/s; 0: no limit)",
                             _GE0),
    "ugv_drive_lag": Setting(0.0, "s", "the cooperative UGV plant's drivetrain lag: its "
                             "acceleration follows the command, first order (0: at once)", (),
                             "ugv_drive_lag >= 0 (s)", _GE0),
    # state constraints of the NMPC (quadjax.constraints; docs/model_notes.md), all off (None)
    "tilt_limit": Setting(None, "deg", "the body z axis within this angle of the vertical", (),
                          "0 < tilt_limit <= 180 (deg; None: no limit)",
                          lambda a: (a > 0) & (a <= 180), optional=True),
    "min_altitude": Setting(None, "m", "an absolute altitude floor", optional=True),
    "speed_limit": Setting(None, "m/s", "|v| at most this", (),
                           "speed_limit > 0 (m/s; None: no limit)", _GT0, optional=True),
    "deck_margin": Setting(None, "m", "height above the moving deck >= margin + deck_slope x "
                           "distance (<= landing_height)", optional=True),
    "deck_slope": Setting(0.0, "", "the corridor's slope (0: a floor moving with the deck)", (),
                          "deck_slope >= 0", _GE0),
    # the cooperative UGV (scenario(name, prediction="cooperative"); quadjax.cooperative)
    "ugv_accel_max": Setting(1.0, "m/s^2", "|a| of the UGV's command", (),
                             "ugv_accel_max > 0 (m/s^2)", _GT0),
    "ugv_yaw_rate_max": Setting(0.5, "rad/s", "|r| of the UGV's command", (),
                                "ugv_yaw_rate_max > 0 (rad/s)", _GT0),
    "ugv_route_weight": Setting(1.0, "", "weight on the UGV's deviation from its route", (),
                                "ugv_route_weight >= 0", _GE0),
    "ugv_effort_weight": Setting(1.0, "", "weight on the UGV's commands [a, r]", (),
                                 "ugv_effort_weight > 0 (the UGV's commands must pay)", _GT0),
    # the touchdown mission (scenario(name, mission="touchdown"); quadjax.touchdown)
    "sink_rate": Setting(TOUCHDOWN_DEFAULTS["sink_rate"], "m/s", "the touchdown's descent speed",
                         (), "sink_rate > 0 (m/s)", _GT0),
    "idle_thrust": Setting(TOUCHDOWN_DEFAULTS["idle_thrust"], "N", "each rotor's thrust after "
                           "touchdown", (), "idle_thrust >= 0 (N: real rotors cannot push down)",
                           _GE0),
    "contact_stiffness": Setting(CONTACT_DEFAULTS["contact_stiffness"], "N/m", "each foot's "
                                 "contact spring", (), "contact_stiffness > 0 (N/m)", _GT0),
    "contact_damping": Setting(CONTACT_DEFAULTS["contact_damping"], "N s/m", "each foot's "
                               "contact damper", (), "contact_damping >= 0 (N s/m)", _GE0),
    "friction": Setting(CONTACT_DEFAULTS["friction"], "", "Coulomb friction of a foot on the "
                        "deck or the ground", (), "friction >= 0", _GE0),
}

#: the missions of ``scenario(name, mission=...)``: the thesis' hover above the deck, or a
#: landing that ends on it (:mod:`quadjax.touchdown`)
MISSIONS = ("hover_above", "touchdown", "takeoff")
#: m: a touchdown's approach reference above the deck (``landing_height`` unless set): the
#: thesis' 5 cm leaves the feet 3.5 cm above the deck, inside the approach's overshoot (rotor 4
#: at 50 % touches the deck at 0.96 m/s before its descent begins); from 20 cm the descent at
#: ``sink_rate`` starts clear of it (docs/model_notes.md, "Touchdown")
TOUCHDOWN_APPROACH_HEIGHT = 0.2
#: m: a take-off's hover above the deck (``landing_height`` unless set)
TAKEOFF_HEIGHT = 1.0
#: the share of the feet's friction a cooperative touchdown's UGV may use: its acceleration is
#: boxed to ``BRAKE_SHARE * friction * g`` (with ``ugv_accel_max``), so that a vehicle landed on
#: the deck is carried by friction with a margin of 2 (docs/model_notes.md, "Touchdown")
BRAKE_SHARE = 0.5

#: the scenario's own settings (each table entry below sets some of them); also overrides
OWN_SETTINGS = {
    "ge": Setting(False, "", "ground effect in the plant (a bool, or 0 / 1)"),
    "l1": Setting(False, "", "the L1 on (a bool, or 0 / 1)"),
    "speed": SETTINGS["speed"],
    "mass_factor": Setting(1.0, "", "plant mass = factor x mass", (),
                           "mass_factor > 0 (plant mass = factor x mass)", _GT0),
    **{f"rotor{i}": Setting(1.0, "", f"thrust efficiency of rotor {i}", (),
                            f"rotor{i} >= 0 (thrust efficiency of rotor {i})", _GE0)
       for i in (1, 2, 3, 4)},
}

#: every override's default (the choices where the thesis is silent, read from :data:`SETTINGS`)
DEFAULTS = {name: s.default for name, s in SETTINGS.items()}

#: the constraint overrides, off when None
_CONSTRAINT_NAMES = ("tilt_limit", "min_altitude", "speed_limit", "deck_margin")

#: ``QuadParams`` fields: ``name`` sets the vehicle (the NMPC's / L1's model and the plant alike),
#: ``model_<name>`` only the controller's model, ``plant_<name>`` only the true vehicle.
VEHICLE_FIELDS = tuple(f.name for f in dataclasses.fields(QuadParams))

#: the scenario's own settings' defaults (:data:`OWN_SETTINGS`)
OWN_DEFAULTS = {name: s.default for name, s in OWN_SETTINGS.items()}


def override_names() -> list[str]:
    """Every keyword ``scenario()`` accepts (also every grid and Monte-Carlo name of a sweep)."""
    vehicle = [f"{pre}{f}" for f in VEHICLE_FIELDS for pre in ("", "model_", "plant_")]
    return sorted(set(DEFAULTS) | set(OWN_DEFAULTS) | set(vehicle))


#: unit of each non-vehicle override ("" for dimensionless or a switch); vehicle fields:
#: ``params.FIELD_UNITS``
OVERRIDE_UNITS = {name: s.unit for name, s in {**SETTINGS, **OWN_SETTINGS}.items()}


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
    name: (st.shape, st.text, st.ok)
    for name, st in {**SETTINGS, **OWN_SETTINGS}.items()
    if name not in ("u_ref", "ge", "l1")  # a name or thrusts; switches: checked below
}

#: the overrides that become ``Environment`` fault fields (``ugv()`` keywords)
_FAULT_NAMES = FAULT_FIELDS


def _check_settings(own: dict, cfg: dict) -> None:
    """Check every non-vehicle setting of ``scenario()`` (whatever the scenario uses), by name."""
    owner = "scenario()"
    values = {**cfg, **own}
    for name, (shape, rule, ok) in _RULES.items():
        v = values[name]
        if v is None and {**SETTINGS, **OWN_SETTINGS}[name].optional:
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
    prediction: str = "stock",
    prediction_model: QuadrotorModel | None = None,
    plant_model: QuadrotorModel | None = None,
    predict_ground_effect: bool = False,
    lag_aware: bool = False,
    cooperative: bool = False,
    delay_aware: bool = False,
    offset_free: bool = False,
    mission: str = "hover_above",
    **overrides,
) -> Scenario:
    """Build a named scenario of ``SCENARIOS`` or ``FAULT_SCENARIOS`` with ``overrides``.

    ``prediction``: the NMPC's model structure by name, a factory of
    :data:`quadjax.predictions.PREDICTIONS` (``"stock"``, ``"lag_aware"``, ``"ground_effect"``,
    ``"cooperative"``, ``"offset_free"``, or one added with :func:`quadjax.register_prediction`;
    the module's docstring says what each builds). ``lag_aware=True``, ``predict_ground_effect=
    True``, ``cooperative=True`` and ``offset_free=True`` are shorthands for the names
    ``"lag_aware"``, ``"ground_effect"``, ``"cooperative"`` and ``"offset_free"``; one structure
    per scenario. ``"lag_aware"``: the rotor thrusts as states, lagging by the model's
    ``motor_time_constant`` (set it with ``motor_time_constant=`` (model and plant) or
    ``model_motor_time_constant=``); the weights of the four thrust states are 0 (13 weights are
    padded). ``"cooperative"``: the UGV helps (:mod:`quadjax.cooperative`): one NMPC plans the
    quadrotor relative to the deck and the UGV, whose route is the scenario's UGV motion, weighted
    by ``ugv_route_weight``, its commands by ``ugv_effort_weight``, within ``ugv_accel_max`` /
    ``ugv_yaw_rate_max``; landing scenarios only.
    ``prediction_model`` / ``plant_model``: the equations of the NMPC's prediction given as a value
    (``Scenario.nmpc.prediction_model``; instead of ``prediction``) and of the true vehicle
    (``Scenario.plant_model``); the stock :class:`quadjax.QuadrotorModel` by default. They are
    values, not numbers: not sweep names.
    ``delay_aware=True``: a controller that assumes a measurement delay (``assumed_delay`` s,
    fractional; by default the configured ``measurement_delay`` control steps): its NMPC starts
    from the measurement predicted over that delay with its model and the commands it sent, its
    L1's predictor runs on the assumed delayed timeline. The plant's delay (``measurement_delay``,
    ``delay_jitter``) is the world's and may differ.
    ``mission``: ``"hover_above"`` (the thesis' reference, ``landing_height`` above the deck, and
    contact as an event) or ``"touchdown"`` (the landing ends on the deck: the plant's feet in
    compliant contact, the controller descends at ``sink_rate``, detects the touchdown from its
    measurements and idles its rotors at ``idle_thrust``; :mod:`quadjax.touchdown`). A touchdown
    flies a physical thrust box: ``t_min`` is 0 unless set, and must be >= 0; its approach
    reference is ``landing_height`` = :data:`TOUCHDOWN_APPROACH_HEIGHT` (0.2 m) unless set;
    landing scenarios of the leader-follower controller only. ``"takeoff"``: the reverse, from
    rest on the deck (the plant's feet on it at ``t = 0``, moving with the UGV, rotors at
    ``idle_thrust``; plus ``start_offset``) to a hover ``landing_height`` = :data:`TAKEOFF_HEIGHT`
    (1 m) above the deck unless set: the command fades in from idle over the mission's
    ``settle_time`` with the L1 frozen, then the closed loop flies.

    Overrides (``override_names()`` lists them all): entries of ``DEFAULTS`` (e.g. ``r=0.5``,
    ``landing_height=0.1``, ``l1_cutoff=10.0``, ``start_offset=(0.1, 0, 0)``, ``q_far=...`` and
    ``q_close=...`` (13 weights each, e.g. ``**quadjax.load_weights("out/tune")``), ``q_scale``
    (both times a scalar)), the scenario's own
    settings (``ge``, ``l1``, ``speed``, ``mass_factor`` (plant mass = factor x the plant's
    ``mass``), ``rotor4``), the faults (``Environment``'s fields: ``wind_force`` / ``gust_force``
    (3,) N or a scalar along world x, ``gust_start``, ``gust_duration`` (s, >= 0), ``noise_std``
    (4,) >= 0, ``noise_seed``, ``measurement_delay`` and ``delay_jitter`` (integers >= 0),
    ``assumed_delay`` (s >= 0, with ``delay_aware``), ``maneuver_time`` (s, >=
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
      delay_aware: the NMPC and the L1 assume a measurement delay (``assumed_delay``).
      offset_free: the NMPC predicts the L1's unmatched force (``DisturbedModel``).
      mission: ``"hover_above"`` or ``"touchdown"`` (:data:`MISSIONS`).
      **overrides: the overrides above, by name (``override_names()``).

    Returns:
      Scenario: the scenario, a pytree of arrays (stack several with ``quadjax.scenarios.stack``).

    Raises:
      ValueError: an unknown name or override, or an invalid value (naming it, its value and the rule).
      TypeError: a bool, complex or non-numeric value where a real number is expected.
    """
    return build(scenario_spec(
        name, prediction=prediction, prediction_model=prediction_model, plant_model=plant_model,
        predict_ground_effect=predict_ground_effect, lag_aware=lag_aware, cooperative=cooperative,
        delay_aware=delay_aware, offset_free=offset_free, mission=mission, **overrides,
    ))


@dataclasses.dataclass(frozen=True)
class ScenarioSpec:
    """A scenario as a validated description, before any array is built: what :func:`build`
    turns into a :class:`quadjax.Scenario` (``scenario(name, **kw)`` is
    ``build(scenario_spec(name, **kw))``).

    name: the table entry. own: the scenario's own settings (``kind``, ``ge``, ``l1``, ``speed``,
    ``mass_factor``, ``rotor4``). settings: every entry of :data:`SETTINGS` with its value.
    vehicle / model_vehicle / plant_vehicle: ``QuadParams`` fields for both vehicles, the NMPC's
    model only and the plant only. prediction: a name of :data:`quadjax.PREDICTIONS` (or
    ``"value"`` when prediction_model is given). plant_model: the plant's equations (``None``:
    stock). delay_aware: the controller knows the measurement delay. overridden: the names set by
    the table entry or the caller (an unset ``l1_cutoff`` follows the rotor lag).
    """

    name: str
    own: Mapping
    settings: Mapping
    vehicle: Mapping
    model_vehicle: Mapping
    plant_vehicle: Mapping
    prediction: str
    prediction_model: QuadrotorModel | None
    plant_model: QuadrotorModel | None
    delay_aware: bool
    overridden: frozenset
    mission: str = "hover_above"


def scenario_spec(name: str, *, prediction: str = "stock",
                  prediction_model: QuadrotorModel | None = None,
                  plant_model: QuadrotorModel | None = None, predict_ground_effect: bool = False,
                  lag_aware: bool = False, cooperative: bool = False, delay_aware: bool = False,
                  offset_free: bool = False, mission: str = "hover_above",
                  **overrides) -> ScenarioSpec:
    """The validated :class:`ScenarioSpec` of ``scenario(name, ...)`` (same arguments, same
    errors); every check runs here, once."""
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
    chosen = _chosen_prediction(prediction, prediction_model, lag_aware=lag_aware,
                                ground_effect=predict_ground_effect, cooperative=cooperative,
                                offset_free=offset_free)
    check_bool("scenario()", "delay_aware", delay_aware)
    if delay_aware and chosen == "cooperative":
        raise ValueError("scenario(): delay_aware=True is not implemented for cooperative=True")
    if cfg["assumed_delay"] is not None and not delay_aware:
        fail("scenario()", "assumed_delay", cfg["assumed_delay"],
             "set only with delay_aware=True (it is the delay-aware controller's assumption; "
             "the plant's delay is measurement_delay)")
    if chosen == "cooperative":
        check_cooperative("scenario()", own["kind"])
        lead = concrete(cfg["assumed_ugv_delay"])
        if lead is None or np.any(lead != 0):  # its UGV's report is a state, not a reference
            fail("scenario()", "assumed_ugv_delay", cfg["assumed_ugv_delay"],
                 "0 with cooperative=True (the joint NMPC reads the UGV's reported state "
                 "as it is; the lead is the leader-follower controller's)")
        for key in ("min_altitude", "speed_limit"):
            if cfg.get(key) is not None:  # the joint state holds p - c and v - v_deck
                raise ValueError(
                    f"scenario(): {key} is a world-frame constraint and cooperative=True plans "
                    "the position and velocity relative to the deck; use deck_margin / tilt_limit, "
                    "or the leader-follower prediction"
                )
    if not isinstance(mission, str) or mission not in MISSIONS:
        fail("scenario()", "mission", mission, f"one of {list(MISSIONS)}")
    if mission in ("touchdown", "takeoff"):
        _check_touchdown(own["kind"], chosen, both, model_kw, plant_kw, mission)
        if "landing_height" not in overrides:
            cfg["landing_height"] = (TOUCHDOWN_APPROACH_HEIGHT if mission == "touchdown"
                                     else TAKEOFF_HEIGHT)
    return ScenarioSpec(name, own, cfg, both, model_kw, plant_kw, chosen, prediction_model,
                        plant_model, bool(delay_aware), frozenset(overrides), mission)


def _check_deck(half_size, plant: QuadParams) -> None:
    """The vehicle's feet fit on the deck: every half size above the feet's half span."""
    half, arm = concrete(half_size), concrete(plant.arm_length)
    if half is None or arm is None:
        return
    span = float(np.max(arm)) / np.sqrt(2.0)
    if not np.all(np.asarray(half) > span):
        fail("scenario()", "platform_half_size", np.asarray(half).tolist(),
             f"every platform_half_size > {span:.4f} m with mission='touchdown' (the feet's "
             "half span: the vehicle must fit on the deck)")


def _check_touchdown(kind, chosen, both, model_kw, plant_kw, mission="touchdown") -> None:
    """A touchdown's structure and thrust box: a landing of the leader-follower controller with
    rotors that cannot push down (``t_min`` 0 unless set, >= 0); fills in ``t_min``."""
    owner = "scenario()"
    if kind != "landing":
        fail(owner, "mission", mission, "a landing scenario (the hover has no deck)")
    if chosen == "cooperative" and mission == "takeoff":
        raise ValueError("scenario(): mission='takeoff' is not implemented for cooperative=True "
                         "(the leader-follower controller takes off from the deck)")
    for prefix, kw in (("", both), ("model_", model_kw), ("plant_", plant_kw)):
        if "t_min" in kw:
            lo = concrete(kw["t_min"])
            if lo is not None and not np.all(lo >= 0):
                fail(owner, f"{prefix}t_min", lo.tolist(), f"{prefix}t_min >= 0 with "
                     f"mission='{mission}' (real rotors cannot push down)")
    if "t_min" not in both:
        both["t_min"] = 0.0


def build_vehicles(spec: ScenarioSpec) -> tuple[QuadParams, QuadParams]:
    """The NMPC's / L1's model and the plant's ``QuadParams``: the plant is the model's vehicle
    unless told otherwise, its mass times ``mass_factor`` (the payload)."""
    model = _vehicle("model", {**spec.vehicle, **spec.model_vehicle})
    plant = (_vehicle("plant", {**spec.vehicle, **spec.plant_vehicle})
             if spec.plant_vehicle or spec.model_vehicle else model)
    plant = eqx.tree_at(lambda p: p.mass, plant, spec.own["mass_factor"] * plant.mass)
    return model, plant


def build_environment(spec: ScenarioSpec, vehicle: QuadParams) -> tuple[Environment, np.ndarray, Any]:
    """The plant's world (``Environment``), the scenario's start position and landing height."""
    cfg, own, dtype = spec.settings, spec.own, vehicle.mass.dtype
    faults = {k: cfg[k] for k in (*_FAULT_NAMES, *CONTACT_FIELDS)}
    for k in ("wind_force", "gust_force", "wind_velocity"):  # a scalar acts along world x
        if np.ndim(faults[k]) == 0:
            faults[k] = jnp.asarray(faults[k], dtype) * jnp.array([1.0, 0.0, 0.0], dtype)
    if own["kind"] == "hover":
        # Table 5.2: from the origin at rest to [0, 0, 5]; a fixed target, no UGV motion, no ground
        # effect (the thesis introduces it in 5.2)
        env = ugv(vehicle, speed=0.0, deck_height=0.0, ground_effect=False, **faults)
        return env, np.array([0.0, 0.0, 0.0]), 5.0
    env = ugv(
        vehicle,
        speed=own["speed"],
        deck_height=cfg["deck_height"],
        platform_half_size=cfg["platform_half_size"],
        ground_effect=bool(own["ge"]),
        rotor_gain=tuple(own[f"rotor{i}"] for i in (1, 2, 3, 4)),
        **faults,
    )
    return env, np.array([2.0, 0.0, 5.0]), cfg["landing_height"]  # Table 5.3


def build_start(spec: ScenarioSpec, start: np.ndarray, dtype) -> jax.Array:
    """The initial state: hover at ``start`` moved by ``start_offset`` (traceable)."""
    offset = spec.settings["start_offset"]
    c = concrete(offset)
    if c is not None:
        c = c.astype(float)
        return hover_state(tuple(start + c) if np.any(c) else tuple(start), dtype)
    return hover_state(tuple(start), dtype).at[:3].add(jnp.asarray(offset, dtype))


def build_controllers(spec: ScenarioSpec, vehicle: QuadParams, landing_height,
                      dtype) -> tuple[NMPCParams, L1Params]:
    """The NMPC's parameters (its prediction structure from the registry, weights, constraints)
    and the L1's."""
    cfg = dict(spec.settings)
    weights = {k: cfg[k] for k in ("q_far", "q_close") if cfg[k] is not None}
    if spec.prediction_model is not None:
        prediction_model = spec.prediction_model
    else:
        built = PREDICTIONS[spec.prediction](
            PredictionRequest(spec.own["kind"], cfg, vehicle, landing_height, dtype))
        prediction_model = built.model
        if built.u_ref is not None:
            cfg["u_ref"] = built.u_ref
    if isinstance(prediction_model, CooperativeModel) and spec.mission == "touchdown":
        # the UGV may not brake (or speed up) harder than friction carries a landed vehicle
        held = BRAKE_SHARE * jnp.asarray(cfg["friction"], dtype) * vehicle.gravity
        prediction_model = eqx.tree_at(lambda m: m.ugv.accel_max, prediction_model,
                                       jnp.minimum(prediction_model.ugv.accel_max, held))
    if isinstance(prediction_model, CooperativeModel):
        weights, r, u_ref = _cooperative_weights(cfg, weights, vehicle, dtype)
    else:
        r, u_ref = cfg["r"], cfg["u_ref"]
    nmpc = nmpc_params(
        vehicle,
        r=r,
        u_ref=u_ref,
        terminal_scale=cfg["terminal_scale"],
        prediction_model=prediction_model,
        constraints=_nmpc_constraints(cfg, landing_height, dtype),
        reference_lead=jnp.asarray(cfg["assumed_ugv_delay"], dtype),
        **weights,
    )
    if "q_scale" in spec.overridden:
        scale = jnp.asarray(cfg["q_scale"], dtype)
        nmpc = eqx.tree_at(
            lambda n: (n.q_far, n.q_close), nmpc, (scale * nmpc.q_far, scale * nmpc.q_close)
        )
    l1 = l1_params(
        a=cfg["l1_a"],
        # not overridden: the default for the model's rotor lag (15 rad/s without one)
        cutoff=cfg["l1_cutoff"] if "l1_cutoff" in spec.overridden else None,
        gain=1.0 if spec.own["l1"] else 0.0,
        vehicle=vehicle,
    )
    return nmpc, l1


def build(spec: ScenarioSpec) -> Scenario:
    """The :class:`quadjax.Scenario` of a spec: vehicles, environment, start and controllers."""
    model, plant = build_vehicles(spec)
    dtype = model.mass.dtype
    if spec.mission in ("touchdown", "takeoff"):
        _check_deck(spec.settings["platform_half_size"], plant)
    env, start, landing_height = build_environment(spec, model)
    x0 = build_start(spec, start, dtype)
    if spec.mission == "takeoff":  # at rest on the deck, moving with it, on the plant's legs
        sink = plant.mass * plant.gravity / (4.0 * env.contact_stiffness)
        on_deck = env.ugv_position0 + jnp.stack([0.0, 0.0, 1.0]).astype(dtype) * (
            plant.leg_length - sink)
        offset = jnp.asarray(spec.settings["start_offset"], dtype)
        x0 = (hover_state((0.0, 0.0, 0.0), dtype).at[:3].set(on_deck + offset)
              .at[7:10].set(env.ugv_velocity))
    nmpc, l1 = build_controllers(spec, model, landing_height, dtype)
    cfg = spec.settings
    return Scenario(
        x0=x0,
        model=model,
        plant=plant,
        env=env,
        nmpc=nmpc,
        l1=l1,
        ts=jnp.asarray(cfg["ts"], dtype),
        landing_height=jnp.asarray(landing_height, dtype),
        crash_speed=jnp.asarray(cfg["crash_speed"], dtype),
        plant_model=QuadrotorModel() if spec.plant_model is None else spec.plant_model,
        ugv0=ugv_start(env) if isinstance(nmpc.prediction_model, CooperativeModel) else None,
        assumed_delay=_assumed_delay(cfg, dtype) if spec.delay_aware else None,
        touchdown=(touchdown_params(dtype, sink_rate=cfg["sink_rate"],
                                    idle_thrust=cfg["idle_thrust"],
                                    takeoff=float(spec.mission == "takeoff"))
                   if spec.mission in ("touchdown", "takeoff") else None),
    )


def _assumed_delay(cfg, dtype):
    """The delay-aware controller's assumed delay (s): ``assumed_delay``, or the configured
    ``measurement_delay x ts`` (a calibration the scenario states, fixed when it is built: a
    Monte-Carlo draw of the plant's delay does not move it, ``quadjax.sweeps``)."""
    if cfg["assumed_delay"] is not None:
        return jnp.asarray(cfg["assumed_delay"], dtype)
    return jnp.asarray(cfg["measurement_delay"], dtype) * jnp.asarray(cfg["ts"], dtype)


#: the boolean shorthands of ``scenario()`` and the prediction each names
_SHORTHANDS = {"lag_aware": "lag_aware", "ground_effect": "ground_effect",
               "cooperative": "cooperative", "offset_free": "offset_free"}


def _chosen_prediction(name, value, **flags) -> str:
    """The prediction's name from ``prediction=``, a model value (``"value"``) or the boolean
    shorthands: one of them."""
    for flag, on in flags.items():
        check_bool("scenario()", "predict_ground_effect" if flag == "ground_effect" else flag, on)
    if not isinstance(name, str) or name not in PREDICTIONS:
        raise ValueError(
            f"scenario(): prediction = {name!r} violates the rule: one of {prediction_names()}"
        )
    chosen = [f"prediction={name!r}"] if name != "stock" else []
    chosen += [f"{'predict_ground_effect' if f == 'ground_effect' else f}=True"
               for f, on in flags.items() if on]
    if value is not None:
        chosen.append("prediction_model")
    if len(chosen) > 1:
        raise ValueError(
            f"scenario(): {', '.join(chosen)} are exclusive: one prediction structure per "
            "scenario (prediction names it, prediction_model gives it as a value)"
        )
    if value is not None:
        return "cooperative" if isinstance(value, CooperativeModel) else "value"
    for flag, on in flags.items():
        if on:
            name = _SHORTHANDS[flag]
    return name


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


def structure_groups(items) -> list:
    """The indices of ``items`` (scenarios, or any pytrees) grouped by pytree structure, in order
    of first appearance: each group can be stacked into one batch (a delay-aware controller's
    scenario is another program than the thesis' controller's)."""
    groups = {}
    for i, sc in enumerate(items):
        groups.setdefault(jax.tree.structure(sc), []).append(i)
    return list(groups.values())


def scenarios(names=None, **overrides) -> Scenario:
    """The named scenarios (all of ``SCENARIOS`` by default) stacked, with shared ``overrides``."""
    names = list(SCENARIOS) if names is None else list(names)
    return stack([scenario(n, **overrides) for n in names])
