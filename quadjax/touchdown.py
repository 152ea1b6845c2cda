"""Touchdown: a landing that ends on the deck (the landing gear, its contact, the controller's
last phase and the landing's outcome).

The thesis' reference stops "slightly above the platform" (``landing_height``) and its plant
treats the deck as an event (:func:`quadjax.plant.contact`). A touchdown scenario
(``quadjax.scenario(name, mission="touchdown")``) replaces both, in the plant and in the
controller, and leaves the thesis' scenarios as they are:

* **Geometry** (:func:`deck_frame`, :func:`foot_states`): four feet ``leg_length`` below the
  centre of mass, under the rotors (:func:`quadjax.params.feet`); the deck a box of
  ``platform_half_size`` on the UGV's path, turning with its heading through a manoeuvre; the
  ground at ``z = 0`` elsewhere (a foot past the deck's edge falls to it).
* **Contact** (:func:`contact_wrench`): per foot a spring-damper normal force
  ``max(k d - c min(d / d_c, 1) d', 0)`` of the penetration ``d`` (the damping reaches its full
  value over ``d_c = CONTACT_DAMPING_DEPTH``, so the force is continuous at first touch) and a
  regularised Coulomb friction ``-mu F_n v_t / sqrt(|v_t|^2 + v_s^2)`` against the surface's own
  velocity (the moving, turning deck), ``v_s = FRICTION_SPEED``. It is part of the plant's vector
  field (:func:`plant_step`), integrated by RK4 at the plant's sub-steps (at most
  ``CONTACT_STEP``; ``simulate`` raises ``plant_substeps`` to it). Parameters are leaves of the
  ``Environment`` (``contact_stiffness``, ``contact_damping``, ``friction``): they sweep.
* **The controller's last phase** (:func:`mission_step`), from its own measurements only (the
  measured state, the deck's position and velocity as the UGV reports them, its own commands
  and its model's ``leg_length``): *approach* (the thesis' hover above the deck) until the
  vehicle is over the pad and at rest relative to it; *descend* at ``sink_rate`` towards a floor
  ``floor_depth`` below where its model's feet would rest; *settle* once the descent stalls near
  the deck (the measured height within ``contact_height`` of the model's rest height, the vertical
  speed relative to the deck below ``stall_speed``, the vehicle ``stall_error`` above its
  reference, for ``confirm`` s): the closed loop's command fades into ``idle_thrust`` over
  ``settle_time`` (the NMPC keeps the attitude while it fades) with the L1 frozen (it would
  otherwise integrate the contact force as a disturbance); a sink of more than ``fall_depth``
  below the height where it stalled means the vehicle was still flying (it stalled in the air,
  on a cushion of ground effect) and returns it to *descend*; *down* when the ramp ends: the
  rotors at idle. A take-off (``mission="takeoff"``, ``TouchdownParams.takeoff``) runs the other
  way: *spinup* from rest on the deck (the command fading in from idle, the L1 frozen) until
  the vehicle is airborne, then the closed loop to its hover; it never descends.
* **Outcome** (:func:`quadjax.plant.touch_update`, :data:`quadjax.plant.STATUS`): ``landed``
  (all four feet on the deck, at rest relative to it for ``REST_TIME``; a take-off starts so and
  lifts off to ``flying``), ``bounced`` (airborne by more than
  ``BOUNCE_CLEARANCE`` after a contact, not landed since), ``tipped_over`` (tilt past
  ``TIP_TILT_DEG`` in contact), ``slid_off`` (a landed vehicle's foot past the deck's edge),
  ``missed_deck`` (a foot on the ground) and ``crashed`` (first contact faster than
  ``crash_speed`` relative to the deck); the :class:`TouchRecord` holds the touchdown's speeds,
  attitude, peak contact force and pad error at rest.

Pure functions of arrays: the contact and the mission vmap over scenarios and differentiate
(the contact forces are continuous in the state; the phase switches are selections).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .dynamics import LAYOUT, position, quaternion, rates, velocity
from .environment import Environment, external_force, speed_heading, ugv_position, ugv_velocity_at
from .params import QuadParams, feet
from .rotations import quat_to_rotmat
from .validation import check_finite, check_float_dtype, check_range, check_shape

__all__ = [
    "CONTACT_STEP",
    "CONTACT_DAMPING_DEPTH",
    "FRICTION_SPEED",
    "REST_TIME",
    "REST_SPEED",
    "BOUNCE_CLEARANCE",
    "TIP_TILT_DEG",
    "PHASES",
    "TouchdownParams",
    "touchdown_params",
    "TouchRecord",
    "MissionState",
    "deck_frame",
    "foot_states",
    "normal_force",
    "contact_wrench",
    "plant_step",
    "touch_init",
    "mission_init",
    "mission_reference",
    "mission_step",
]

#: s: the longest plant step the contact is integrated with (its stiffest mode, the friction at
#: an impact, takes a few ms; RK4 at 1 ms resolves the 122 rad/s vertical mode to 0.1 %)
CONTACT_STEP = 1e-3
#: m: the penetration over which a foot's damping grows to its full value (a force continuous at
#: first touch)
CONTACT_DAMPING_DEPTH = 1e-3
#: m/s: the friction's regularisation: below this slip speed Coulomb friction is a steep viscous
#: one (a landed vehicle creeps at ``F v_s / (mu N)`` under a tangential force F: 1.7 mm/s on a
#: deck braking at 0.5 m/s^2)
FRICTION_SPEED = 0.02
#: s, m/s, rad/s: at rest means all four feet on the deck with the speed relative to it below
#: ``REST_SPEED`` and the body rates below ``REST_RATE``, for ``REST_TIME``
REST_TIME, REST_SPEED, REST_RATE = 0.5, 0.02, 0.2
#: m: a vehicle whose lowest foot rises this far above the surface after a contact bounced
BOUNCE_CLEARANCE = 0.005
#: deg: a tilt past this while a foot touches is a vehicle tipping over
TIP_TILT_DEG = 60.0

#: the mission's phases, in order (``MissionState.phase`` is an index)
PHASES = ("approach", "descend", "settle", "down", "spinup")

_TD_FIELDS = {
    "sink_rate": ("sink_rate > 0 (m/s)", lambda a: a > 0),
    "start_radius": ("start_radius > 0 (m)", lambda a: a > 0),
    "start_speed": ("start_speed > 0 (m/s)", lambda a: a > 0),
    "floor_depth": ("floor_depth > 0 (m)", lambda a: a > 0),
    "contact_height": ("contact_height > 0 (m)", lambda a: a > 0),
    "stall_speed": ("stall_speed > 0 (m/s)", lambda a: a > 0),
    "stall_error": ("stall_error >= 0 (m)", lambda a: a >= 0),
    "confirm": ("confirm >= 0 (s)", lambda a: a >= 0),
    "settle_time": ("settle_time > 0 (s)", lambda a: a > 0),
    "fall_depth": ("fall_depth > 0 (m)", lambda a: a > 0),
    "idle_thrust": ("idle_thrust >= 0 (N per rotor: real rotors cannot push down)",
                    lambda a: a >= 0),
    "takeoff": ("takeoff 0 (land on the deck) or 1 (take off from it)",
                lambda a: (a == 0) | (a == 1)),
}


class TouchdownParams(eqx.Module):
    """The touchdown mission's numbers (arrays: they vmap and sweep). See the module docstring
    for what each does; :func:`touchdown_params` gives the defaults and their reasons.

    sink_rate (m/s), start_radius (m, horizontal distance to the pad's centre below which the
    descent may start), start_speed (m/s, speed relative to the deck below which it may start),
    floor_depth (m, the descending reference's floor below the model's rest height),
    contact_height (m), stall_speed (m/s), stall_error (m), confirm (s), settle_time (s),
    fall_depth (m: a vehicle that sinks this far below where it stalled was flying),
    idle_thrust (N per rotor), takeoff (0: land on the deck; 1: take off from it, ``scenario(name,
    mission="takeoff")``: the vehicle starts at rest on the deck with its rotors idle, spins up,
    fading the closed loop's command in from idle over ``settle_time`` with the L1 frozen, then
    (or as soon as the measured height is 5 mm above the model's rest height: airborne, the L1
    on) flies to ``landing_height`` above the deck and never descends).
    """

    sink_rate: jax.Array
    start_radius: jax.Array
    start_speed: jax.Array
    floor_depth: jax.Array
    contact_height: jax.Array
    stall_speed: jax.Array
    stall_error: jax.Array
    confirm: jax.Array
    settle_time: jax.Array
    fall_depth: jax.Array
    idle_thrust: jax.Array
    takeoff: jax.Array

    def __check_init__(self):
        owner = "TouchdownParams"
        for name, (rule, ok) in _TD_FIELDS.items():
            a = getattr(self, name)
            check_float_dtype(owner, name, a)
            check_shape(owner, name, a, (...,))
            check_finite(owner, name, a)
            check_range(owner, name, a, rule, ok)


#: the defaults of :func:`touchdown_params` (docs/model_notes.md, "Touchdown")
TOUCHDOWN_DEFAULTS = dict(
    sink_rate=0.1,  # a touchdown at 0.1 m/s: a fifth of crash_speed
    start_radius=0.02,
    start_speed=0.05,
    floor_depth=0.03,  # below the rest height of legs 1 cm shorter than the model's, with margin
    contact_height=0.02,  # above the rest height of legs 1 cm longer than the model's
    stall_speed=0.05,
    stall_error=0.005,
    confirm=0.05,
    settle_time=0.2,
    fall_depth=0.02,  # more than the legs' uncertainty: a sink of up to 2 cm is a touchdown
    idle_thrust=0.0,  # the Crazyflie's firmware stops the motors at zero thrust by default
    takeoff=0.0,
)


def touchdown_params(dtype=None, **overrides) -> TouchdownParams:
    """:class:`TouchdownParams` from :data:`TOUCHDOWN_DEFAULTS` and ``overrides`` (by field
    name), as arrays of ``dtype`` (the default float). ``ValueError`` names an unknown field or a
    value breaking its rule."""
    from .validation import default_float

    unknown = set(overrides) - set(TOUCHDOWN_DEFAULTS)
    if unknown:
        raise ValueError(
            f"touchdown_params(): unknown field(s) {sorted(unknown)}; known: "
            f"{sorted(TOUCHDOWN_DEFAULTS)}"
        )
    dtype = default_float() if dtype is None else dtype
    values = {**TOUCHDOWN_DEFAULTS, **overrides}
    return TouchdownParams(**{k: jnp.asarray(v, dtype) for k, v in values.items()})


# ----------------------------------------------------------------------------------------------
# geometry and contact


def deck_frame(t, env: Environment):
    """The deck at time ``t``: ``(centre (3,), heading psi, velocity (3,), yaw rate)``.

    The centre and velocity are :func:`quadjax.environment.ugv_position` /
    :func:`~quadjax.environment.ugv_velocity_at` (the top surface's centre). The heading is the
    direction of travel at the start (0 at rest), turning at ``turn_rate`` from
    ``maneuver_time`` until the UGV stops (a stopped UGV does not spin)."""
    s0, hx, hy = speed_heading(env.ugv_velocity)
    psi0 = jnp.arctan2(hy, hx)
    a, r = env.brake_decel, env.turn_rate
    tau = jnp.maximum(t - env.maneuver_time, 0.0)
    braking = a > 0
    t_stop = jnp.where(braking, s0 / jnp.where(braking, a, 1.0), jnp.inf)
    turning = (tau > 0) & (tau < t_stop) & (s0 > 0)
    psi = psi0 + r * jnp.where(s0 > 0, jnp.minimum(tau, t_stop), 0.0)
    return ugv_position(t, env), psi, ugv_velocity_at(t, env), jnp.where(turning, r, 0.0)


def foot_states(x, t, vehicle: QuadParams, env: Environment):
    """The feet against the surface below them at time ``t``: a dict of per-foot (4,) arrays.

    ``position`` (4, 3) and ``velocity`` (4, 3) world frame; ``on_deck`` (bool: inside the deck's
    footprint in the deck's frame); ``depth`` (m, penetration into the surface below: the deck's
    top inside the footprint, the ground outside; negative above it); ``slip`` (4, 3) the foot's
    velocity relative to the surface's point under it (the deck translates and turns); and the
    ``rotation`` (3, 3) and body-frame feet ``body`` (4, 3) they were computed with."""
    p, q, v, w = position(x), quaternion(x), velocity(x), rates(x)
    R = quat_to_rotmat(q)
    b = feet(vehicle).astype(x.dtype)
    pf = p[None, :] + b @ R.T
    vf = v[None, :] + jnp.cross(jnp.broadcast_to(w, b.shape), b) @ R.T
    c, psi, vd, r = deck_frame(t, env)
    rel = pf[:, :2] - c[None, :2]
    cs, sn = jnp.cos(psi), jnp.sin(psi)
    local = jnp.stack([cs * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + cs * rel[:, 1]], -1)
    on_deck = jnp.all(jnp.abs(local) <= env.platform_half_size[None, :], axis=-1)
    surface = jnp.where(on_deck, c[2], jnp.zeros_like(c[2]))
    deck_point = vd[None, :] + r * jnp.stack([-rel[:, 1], rel[:, 0], jnp.zeros_like(rel[:, 0])], -1)
    slip = vf - jnp.where(on_deck[:, None], deck_point, 0.0)
    return dict(position=pf, velocity=vf, on_deck=on_deck, depth=surface - pf[:, 2], slip=slip,
                rotation=R, body=b)


def normal_force(states, env: Environment):
    """Each foot's normal force (4,) (N) from its :func:`foot_states`: the spring-damper of the
    module docstring, 0 off the surface, never pulling."""
    d, slip = states["depth"], states["slip"]
    ramp = jnp.clip(d / CONTACT_DAMPING_DEPTH, 0.0, 1.0)
    fn = env.contact_stiffness * d - env.contact_damping * ramp * slip[:, 2]
    return jnp.where(d > 0, jnp.maximum(fn, 0.0), 0.0)


def contact_wrench(x, t, vehicle: QuadParams, env: Environment):
    """The feet's contact forces at time ``t``: ``(force (3,) N world frame, torque (3,) N m body
    frame, normal (4,) N per foot)``; zero in the air. See the module docstring."""
    s = foot_states(x, t, vehicle, env)
    fn = normal_force(s, env)
    vt = s["slip"][:, :2]
    scale = env.friction * fn / jnp.sqrt(jnp.sum(vt**2, axis=-1) + FRICTION_SPEED**2)
    f = jnp.concatenate([-scale[:, None] * vt, fn[:, None]], axis=-1)  # (4, 3) world
    torque = jnp.sum(jnp.cross(s["body"], f @ s["rotation"]), axis=0)  # body frame: b x R^T f
    return jnp.sum(f, axis=0), torque, fn


def plant_step(x, thrust, t, model, plant: QuadParams, env: Environment, dt):
    """One RK4 step of length ``dt`` of the plant's model under the rotors' ``thrust`` (4,)
    (faults and ground effect applied, held) with the feet's contact, the wind and the gust in the
    vector field (the deck moves within the step), then the model's projection."""
    m = plant.mass

    def field(s, y):
        f = model.vector_field(y, thrust, plant)
        force, torque, _ = contact_wrench(y, t + s, plant, env)
        force = force + external_force(t, env, plant.drag)
        f = f.at[LAYOUT.velocity].add(force / m)
        return f.at[LAYOUT.rates].add(torque / plant.inertia)

    k1 = field(0.0, x)
    k2 = field(0.5 * dt, x + 0.5 * dt * k1)
    k3 = field(0.5 * dt, x + 0.5 * dt * k2)
    k4 = field(dt, x + dt * k3)
    return model.project(x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4))


# ----------------------------------------------------------------------------------------------
# the landing's outcome


class TouchRecord(eqx.Module):
    """What the plant records of the contact (NaN or 0 before it).

    first_contact (s), liftoff (s: the last time a resting vehicle left the surface; NaN
    never), touchdown_vertical_speed / touchdown_horizontal_speed (m/s, of the centre
    of mass relative to the deck at first contact: sink speed positive), touchdown_tilt_deg,
    peak_force (N, the largest total normal force), rest_since (s: the start of the current
    stretch at rest on the deck; NaN when not at rest), pad_error (m, horizontal distance of the
    centre of mass to the deck's centre, while at rest), bounces (contacts lost by more than
    ``BOUNCE_CLEARANCE``), airborne (bool: no foot touches since the last contact), contacts
    (feet touching after the last step)."""

    first_contact: jax.Array
    liftoff: jax.Array
    touchdown_vertical_speed: jax.Array
    touchdown_horizontal_speed: jax.Array
    touchdown_tilt_deg: jax.Array
    peak_force: jax.Array
    rest_since: jax.Array
    pad_error: jax.Array
    bounces: jax.Array
    airborne: jax.Array
    contacts: jax.Array


def touch_init(dtype, resting=False) -> TouchRecord:
    """The record before any contact, or (``resting``: a take-off) of a vehicle at rest on the
    deck at ``t = 0`` (in contact since 0, at rest since 0)."""
    nan = jnp.full((), jnp.nan, dtype)
    zero = jnp.zeros((), dtype)
    since = jnp.where(resting, zero, nan)
    return TouchRecord(since, nan, nan, nan, nan, zero, since, nan, jnp.zeros((), jnp.int32),
                       jnp.zeros((), bool), jnp.where(resting, 4, 0).astype(jnp.int32))


# ----------------------------------------------------------------------------------------------
# the controller's last phase


class MissionState(eqx.Module):
    """The touchdown mission's memory in the controller: ``phase`` (an index into
    :data:`PHASES`), ``descent_start`` (s, NaN before), ``phase_start`` (s), ``count`` (s the
    stall condition has held), ``stall_height`` (m above the deck where settling began) and
    ``deck_prev`` (3,), the deck's last reported position (its velocity is the difference of two
    reports over the period, as the reference's is (4.2.13))."""

    phase: jax.Array
    descent_start: jax.Array
    phase_start: jax.Array
    count: jax.Array
    stall_height: jax.Array
    deck_prev: jax.Array


def mission_init(deck0, td: TouchdownParams, hold=False) -> MissionState:
    """Approaching (a landing) or spinning up (a take-off), the deck first reported at ``deck0``
    (3,). ``hold``: a take-off that rests, rotors idle, until its ``go``
    (:func:`mission_step`; a fleet's later slots)."""
    deck0 = jnp.asarray(deck0)
    zero = jnp.zeros((), deck0.dtype)
    rest = jnp.where(hold, PHASES.index("down"), PHASES.index("spinup"))
    phase = jnp.where(td.takeoff > 0, rest, 0).astype(jnp.int32)
    return MissionState(phase, jnp.full((), jnp.nan, deck0.dtype), zero, zero, zero, deck0)


def mission_reference(ms: MissionState, t, deck, landing_height, vehicle: QuadParams,
                      td: TouchdownParams, hover=None):
    """The reference position (3,) at ``t``: ``hover`` while approaching (default: above the
    deck's reported centre ``deck`` (3,) by ``landing_height``; a fleet's vehicle passes its own
    schedule's point), then sinking at ``sink_rate`` from ``landing_height`` above ``deck`` to
    ``floor_depth`` below the model's rest height (``leg_length``). A take-off (which never
    descends) tracks ``hover`` in every phase."""
    up = jnp.stack([0.0, 0.0, 1.0]).astype(deck.dtype)
    hover = deck + up * landing_height if hover is None else hover
    descending = (ms.phase >= 1) & (ms.phase <= 3) & (td.takeoff <= 0)
    t0 = jnp.where(descending, ms.descent_start, t)
    height = jnp.maximum(landing_height - td.sink_rate * (t - t0),
                         vehicle.leg_length - td.floor_depth)
    return jnp.where(descending, deck + up * height, hover)


def mission_step(ms: MissionState, y, t, deck, p_ref, landing_height, vehicle: QuadParams,
                 td: TouchdownParams, ts, go=True):
    """The phase at control instant ``t`` from the measurement ``y`` (13,), the deck's reported
    position ``deck`` (3,) (its velocity: the difference to the last report over ``ts``) and the
    reference at ``t`` of the phase so far ``p_ref``. Returns the updated
    state and the mission's say in the command, ``(on, frac, idle)``: while settling or down
    (``on``) the L1 is frozen and the command is ``(1 - frac) u + frac idle`` of the closed
    loop's ``u`` (the NMPC's, with the frozen L1's), ``frac`` ramping from 0 to 1 over
    ``settle_time`` (1 when down). ``go``: whether the vehicle's turn has come (a fleet's
    schedule; ``True`` alone): a landing's descent starts, and a held take-off
    (:func:`mission_init`) spins up, only then."""
    p, v = position(y), velocity(y)
    rel_v = v - (deck - ms.deck_prev) / ts
    height = p[2] - deck[2]
    over_pad = jnp.sqrt(jnp.sum((p[:2] - deck[:2]) ** 2)) < td.start_radius
    still = jnp.sqrt(jnp.sum(rel_v**2)) < td.start_speed
    at_hover = jnp.abs(height - landing_height) < td.start_radius
    phase = ms.phase
    # approach -> descend (a landing's)
    start = (phase == 0) & over_pad & still & at_hover & (td.takeoff <= 0) & go
    # descend -> settle: the descent stalls near the deck
    stalled = (
        (height < vehicle.leg_length + td.contact_height)
        & (jnp.abs(rel_v[2]) < td.stall_speed)
        & (p[2] - p_ref[2] > td.stall_error)
    )
    count = jnp.where((phase == 1) & stalled, ms.count + ts, 0.0)
    settle = (phase == 1) & stalled & (count >= td.confirm - 0.5 * ts)
    # settle -> descend (still flying) or -> down (the ramp is over)
    falling = (phase == 2) & (height < ms.stall_height - td.fall_depth)
    done = (phase == 2) & ~falling & (t - ms.phase_start >= td.settle_time - 0.5 * ts)
    # spinup -> approach (a take-off's): the command faded in, or the vehicle off the deck (the
    # L1 then learns what the rotors really give, a weak rotor's included)
    airborne = height > vehicle.leg_length + 0.25 * td.contact_height
    spun = (phase == 4) & ((t - ms.phase_start >= td.settle_time - 0.5 * ts) | airborne)
    # down -> spinup (a held take-off's turn)
    launch = (phase == 3) & (td.takeoff > 0) & go
    new_phase = jnp.where(start, 1, jnp.where(settle, 2, jnp.where(falling, 1, jnp.where(
        done, 3, jnp.where(spun, 0, jnp.where(launch, 4, phase)))))).astype(jnp.int32)
    moved = new_phase != phase
    ms = MissionState(
        phase=new_phase,
        descent_start=jnp.where(start, t, ms.descent_start),
        phase_start=jnp.where(moved, t, ms.phase_start),
        count=jnp.where(moved, 0.0, count),
        stall_height=jnp.where(settle, height, ms.stall_height),
        deck_prev=deck,
    )
    elapsed = jnp.clip((t - ms.phase_start) / td.settle_time, 0.0, 1.0)
    frac = jnp.where(new_phase == 3, 1.0, jnp.where(new_phase == 4, 1.0 - elapsed, elapsed))
    return ms, (new_phase >= 2, frac.astype(y.dtype), td.idle_thrust)
