"""The true vehicle in the closed loop: one plant step (rotor effects, then its model) and contact.

Three named steps of the closed-loop pipeline (``quadjax.closed_loop``):

* :func:`rotor_command` and :func:`motor_step`: the saturated command becomes the thrust the rotors
  are driven to (thrust curve ``T = k_f w |w|``, speed limits, speed command resolution) and the
  rotors follow it with a first-order lag (separate spin-up and spin-down constants).
* :func:`plant_step`: the rotors' thrust becomes the thrust on the body (faults (5.5.1) and ground effect
  (3.1.9), :func:`quadjax.environment.apply_plant_effects`) and the plant's own model
  (``Scenario.plant_model``, with its own ``QuadParams``) is integrated over one step.
* :func:`contact`: contact is detected, never integrated through. When the quadrotor reaches the
  surface below it, a touchdown at most ``crash_speed`` (relative to the UGV) is a landing (it then
  rides on the deck), a faster one is a crash (frozen where it hit). A non-finite state or a tilt
  past 90 degrees is a divergence (frozen). A frozen lane never poisons a vmapped batch.

The flight's outcome is :class:`STATUS`, an ``equinox.Enumeration`` carried through the loop;
``Trajectory.status`` stores its codes (indices into ``STATUS.names``).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from .dynamics import LAYOUT, motor_step, position, quaternion, rates, velocity
from .environment import (
    Environment,
    apply_plant_effects,
    external_force,
    maneuver_offsets,
    surface_height,
    ugv_velocity_at,
)
from .model import QuadrotorModel
from .params import QuadParams
from .touchdown import (
    BOUNCE_CLEARANCE,
    REST_RATE,
    REST_SPEED,
    REST_TIME,
    TIP_TILT_DEG,
    TouchRecord,
    deck_frame,
    foot_states,
    normal_force,
)

__all__ = [
    "STATUS",
    "Flight",
    "speed_to_thrust",
    "thrust_to_speed",
    "rotor_command",
    "motor_step",
    "plant_step",
    "contact",
    "touch_update",
    "status_codes",
]


class STATUS(eqx.Enumeration):
    """Outcome of a closed-loop flight so far."""

    flying = "in the air"
    landed = "touched down at most crash_speed and rides on the deck"
    crashed = "touched down faster than crash_speed"
    diverged = "a non-finite state or a tilt past 90 degrees"
    collided = "came closer than the collision distance to another vehicle (quadjax.fleet)"
    # a touchdown scenario's outcomes (quadjax.touchdown); "landed" there means at rest on the deck
    bounced = "left the deck again after a contact (touchdown) and has not landed since"
    tipped_over = "tilted past 60 degrees with a foot on a surface (touchdown)"
    slid_off = "landed, then a foot slid past the deck's edge (touchdown)"
    missed_deck = "a foot touched the ground beside the deck (touchdown)"


#: the names in code order: ``Trajectory.status == STATUS.names.index("landed")``
STATUS.names = tuple(STATUS._name_to_item)


def status_codes(status: STATUS) -> jax.Array:
    """The integer codes (indices into ``STATUS.names``) of a ``STATUS`` value of any shape."""
    return jnp.asarray(status._value, jnp.int32)


class Flight(eqx.Module):
    """What the contact step tracks: ``status`` (STATUS), ``t`` (s), ``touchdown_speed`` (m/s,
    NaN before contact), ``event_time`` (s of the last status change, NaN before) and, of a
    touchdown scenario, ``touch`` (:class:`quadjax.touchdown.TouchRecord`; ``None`` otherwise:
    contact is then the event of :func:`contact`)."""

    status: STATUS
    t: jax.Array
    touchdown_speed: jax.Array
    event_time: jax.Array
    touch: object = None


def speed_to_thrust(w, params: QuadParams):
    """Rotor thrust (N) at the signed rotor speed ``w`` (rad/s): ``T = k_f w |w|``.

    ``k_f = params.thrust_coefficient``; a reversed rotor (``w < 0``) gives reversed thrust, as
    the thesis' box ``t_min = -t_max`` allows. Elementwise (any shape), differentiable in ``w`` and
    ``k_f`` everywhere.
    """
    return params.thrust_coefficient * (w * jnp.abs(w))


def thrust_to_speed(thrust, params: QuadParams):
    """The signed rotor speed (rad/s) that gives ``thrust`` (N): ``w = sign(T) sqrt(|T| / k_f)``.

    The inverse of :func:`speed_to_thrust` on the whole real line. Elementwise; differentiable,
    with a finite (zero) derivative at ``T = 0`` where the square root's is infinite: the root is
    taken of a safe argument and selected away (a double ``where``).
    """
    zero = thrust == 0
    safe = jnp.where(zero, 1.0, jnp.abs(thrust))
    return jnp.where(zero, 0.0, jnp.sign(thrust) * jnp.sqrt(safe / params.thrust_coefficient))


def rotor_command(u, params: QuadParams):
    """The thrust (N) a rotor is driven to under the saturated thrust command ``u`` (4,).

    The command's speed ``w = thrust_to_speed(u)`` is rounded to the speed command resolution
    (``w = rotor_speed_step * round(w / rotor_speed_step)``, an ESC's command grid; skipped for a
    step of 0), then clipped to ``[rotor_speed_min, rotor_speed_max]`` (the motor cannot spin
    faster, whatever it is told), and turned back into thrust (:func:`speed_to_thrust`). With the
    defaults (step 0, limits +-inf) it returns ``u`` to the bit: the round trip through the speed
    is selected only where a limit acts or the grid is on. Differentiable in ``u`` and in the
    parameters (the rounding has zero derivative, a clipped rotor none in ``u``); elementwise,
    vmaps over parameters.
    """
    w = thrust_to_speed(u, params)
    step = params.rotor_speed_step
    quantised = step > 0
    safe = jnp.where(quantised, step, 1.0)
    w_q = jnp.where(quantised, jnp.round(w / safe) * safe, w)
    lo, hi = params.rotor_speed_min, params.rotor_speed_max
    limited = (w_q < lo) | (w_q > hi)
    w_c = jnp.clip(w_q, lo, hi)
    return jnp.where(quantised | limited, speed_to_thrust(w_c, params), u)


def plant_step(x, u, t, model: QuadrotorModel, plant: QuadParams, env: Environment, dt):
    """One plant step of length ``dt`` from ``x`` under the saturated command ``u`` (4,).

    Returns ``(x_next, thrust)``: the integrated state (contact not yet applied) and the thrust
    the rotors produced.

    The wind, the gust and the moving air's push on the drag (:func:`quadjax.environment.
    external_force` at the step's start ``t``, held over the step) are a split step after the model's: the exact flow of ``p'' = F / m``
    (``m = plant.mass``) over ``dt``, ``p += F dt^2 / (2 m)``, ``v += F dt / m``. The split is exact
    for the force alone and first order in its coupling with the rest of the field (drag acting on
    the velocity the force adds: an error ``O(C_d F dt^2 / m^2)`` per step). It acts only while
    flying: :func:`contact` puts a landed vehicle on the deck. Without a force (the default) the
    state is the model's, to the bit (selected, not added)."""
    thrust = apply_plant_effects(u, x, t, plant, env)
    xn = model.step(x, thrust, plant, dt)
    force = external_force(t, env, plant.drag)
    pushed = (
        xn.at[LAYOUT.position].add(force * (dt**2 / (2.0 * plant.mass)))
        .at[LAYOUT.velocity].add(force * (dt / plant.mass))
    )
    return jnp.where(jnp.any(force != 0), pushed, xn), thrust


def contact(x, xn, flight: Flight, env: Environment, crash_speed, dt, vehicle=None):
    """Apply contact and divergence to a plant step ``x -> xn`` ending at ``flight.t + dt``.

    Returns ``(x_next, flight)``: the state after contact (``xn`` while flying; on the deck, at
    rest on the surface, or frozen) and the updated flight record. A touchdown scenario's flight
    (``flight.touch`` set) integrated its contact in the step: its outcome is
    :func:`quadjax.touchdown.touch_update` with the plant's ``vehicle`` (its feet)."""
    if flight.touch is not None:
        return touch_update(x, xn, flight, vehicle, env, crash_speed, dt)
    dtype = x.dtype
    status = flight.status
    tn = flight.t + dt
    height = position(xn)[2] - surface_height(position(xn), tn, env)
    flying = status == STATUS.flying
    touch = flying & (height <= 0.0)
    deck_velocity = ugv_velocity_at(tn, env)
    speed = jnp.sqrt(jnp.sum((velocity(xn) - deck_velocity) ** 2))
    finite = jnp.all(jnp.isfinite(xn))
    q = quaternion(xn)
    tilted = finite & (1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2) < 0.0)  # R33 < 0: past 90 deg
    diverged = flying & (~finite | tilted)
    crashed = touch & ~diverged & (speed > crash_speed)
    landed = touch & ~diverged & ~crashed
    new_status = STATUS.where(
        diverged,
        STATUS.diverged,
        STATUS.where(crashed, STATUS.crashed, STATUS.where(landed, STATUS.landed, status)),
    )
    # landed: ride on the deck (position follows the UGV, velocity equals its velocity); the
    # manoeuvre's offsets are exactly 0 without one, so this is ``x + dt v`` to the bit then
    turned = maneuver_offsets(tn, env)[0] - maneuver_offsets(flight.t, env)[0]
    floor = surface_height(position(x), tn, env)[None]
    deck = LAYOUT.pack(
        position=jnp.concatenate([position(x)[:2] + dt * env.ugv_velocity[:2] + turned[:2], floor]),
        quaternion=jnp.array([1.0, 0, 0, 0], dtype),
        velocity=deck_velocity,
        rates=jnp.zeros(3, dtype),
    )
    # crashed: frozen where it hit the surface, at rest
    wreck = LAYOUT.pack(
        position=jnp.concatenate([position(x)[:2], floor]),
        quaternion=x[LAYOUT.quaternion],
        velocity=jnp.zeros(3, dtype),
        rates=jnp.zeros(3, dtype),
    )
    x_next = jnp.where(
        flying & ~touch & ~diverged,
        xn,
        jnp.where((status == STATUS.landed) | landed, deck, jnp.where(crashed, wreck, x)),
    )
    changed = status_codes(new_status) != status_codes(status)
    return x_next, Flight(
        status=new_status,
        t=tn,
        touchdown_speed=jnp.where(touch, speed, flight.touchdown_speed),
        event_time=jnp.where(changed, tn, flight.event_time),
    )


def _tilt_deg(q):
    c = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
    return jnp.degrees(jnp.arccos(jnp.clip(c, -1.0, 1.0)))


def touch_update(x, xn, flight, vehicle: QuadParams, env: Environment, crash_speed, dt):
    """The flight's status and its :class:`TouchRecord` (``flight.touch``) after a plant step
    ``x -> xn`` ending at ``flight.t + dt`` (a :class:`quadjax.plant.Flight`). Returns
    ``(x_next, flight)``:
    the state is the integrated one (contact is physics here, never a teleport), frozen only when
    it diverges (non-finite)."""
    tn = flight.t + dt
    status, rec = flight.status, flight.touch
    finite = jnp.all(jnp.isfinite(xn))
    xs = jnp.where(finite, xn, x)
    s = foot_states(xs, tn, vehicle, env)
    fn = normal_force(s, env)
    touching = s["depth"] > 0
    n_touch = jnp.sum(touching).astype(jnp.int32)
    any_touch = n_touch > 0
    c, _, vd, yaw_rate = deck_frame(tn, env)
    rel_v = velocity(xs) - vd
    first = any_touch & jnp.isnan(rec.first_contact)
    speed = jnp.sqrt(jnp.sum(rel_v**2))
    tilt = _tilt_deg(quaternion(xs))
    clearance = jnp.min(-s["depth"])
    clear = (~any_touch) & (clearance > BOUNCE_CLEARANCE)
    # a resting vehicle that leaves the surface lifts off; one that had not come to rest bounced
    lifted = (status == STATUS.landed) & finite & clear
    bounced_now = (~jnp.isnan(rec.first_contact)) & clear & (status != STATUS.landed)
    R = s["rotation"]
    rel_w = rates(xs) - R[2] * yaw_rate  # the body rates relative to the turning deck's
    at_rest = (
        jnp.all(touching & s["on_deck"])
        & (jnp.sqrt(jnp.sum(rel_v**2)) < REST_SPEED)
        & (jnp.sqrt(jnp.sum(rel_w**2)) < REST_RATE)
    )
    rest_since = jnp.where(at_rest, jnp.where(jnp.isnan(rec.rest_since), tn, rec.rest_since),
                           jnp.nan)
    pad = jnp.sqrt(jnp.sum((position(xs)[:2] - c[:2]) ** 2))
    rested = at_rest & (tn - rest_since >= REST_TIME - 0.5 * dt)
    ground = jnp.any(touching & ~s["on_deck"])

    flying, landed, bounced = (status == STATUS.flying, status == STATUS.landed,
                               status == STATUS.bounced)
    open_ = flying | landed | bounced  # the statuses a later event may still change
    diverged = open_ & ~finite
    crashed = open_ & finite & first & (speed > crash_speed)
    tipped = open_ & finite & any_touch & (tilt > TIP_TILT_DEG)
    missed = open_ & finite & ground & ~landed
    slid = landed & finite & jnp.any(~s["on_deck"])
    new_landed = (flying | bounced) & finite & rested
    new_bounced = flying & finite & bounced_now & ~rec.airborne
    new = status
    for cond, value in ((lifted, STATUS.flying), (new_bounced, STATUS.bounced),
                        (new_landed, STATUS.landed),
                        (slid, STATUS.slid_off), (missed, STATUS.missed_deck),
                        (tipped, STATUS.tipped_over), (crashed, STATUS.crashed),
                        (diverged, STATUS.diverged)):  # the later, the stronger
        new = STATUS.where(cond, value, new)
    changed = status_codes(new) != status_codes(status)
    rec = TouchRecord(
        first_contact=jnp.where(first, tn, rec.first_contact),
        liftoff=jnp.where(lifted, tn, rec.liftoff),
        touchdown_vertical_speed=jnp.where(first, -rel_v[2], rec.touchdown_vertical_speed),
        touchdown_horizontal_speed=jnp.where(first, jnp.sqrt(jnp.sum(rel_v[:2] ** 2)),
                                             rec.touchdown_horizontal_speed),
        touchdown_tilt_deg=jnp.where(first, tilt, rec.touchdown_tilt_deg),
        peak_force=jnp.maximum(rec.peak_force, jnp.where(finite, jnp.sum(fn), 0.0)),
        rest_since=rest_since,
        pad_error=jnp.where(at_rest, pad, rec.pad_error),
        bounces=rec.bounces + (bounced_now & ~rec.airborne).astype(jnp.int32),
        airborne=jnp.where(any_touch, False, rec.airborne | bounced_now | lifted),
        contacts=n_touch,
    )
    flight = Flight(
        status=new,
        t=tn,
        touchdown_speed=jnp.where(first, speed, flight.touchdown_speed),
        event_time=jnp.where(changed, tn, flight.event_time),
        touch=rec,
    )
    return xs, flight
