"""Closed-loop simulation: NMPC (+ L1) controlling the true plant over a landing run, one ``lax.scan``.

The loop is a pipeline of named steps, each a function of the module that owns it. Per control
step ``Ts``:

1. control: :func:`quadjax.nmpc.nmpc_control` computes ``u_NMPC`` from the measured state (one
   warm-started real-time iteration of the NMPC with its ``prediction_model``);
2. ``l1_substeps`` times: L1 (:func:`quadjax.l1.l1_control`, 4.3.14-4.3.16) adds ``u_L1``; the
   command is saturated to the thrust box (4.2.11) and to the plant's own rotor box
   (:func:`saturate`);
3. plant, ``plant_substeps`` times: the rotors' lag (:func:`quadjax.plant.motor_step`,
   ``QuadParams.motor_time_constant``, 0 by default: instant thrust), :func:`quadjax.plant.plant_step` (rotor faults (5.5.1) and
   ground effect (3.1.9) on the command, section 5.2, then the plant's model ``Scenario.plant_model``
   with its own ``QuadParams``), then contact: :func:`quadjax.plant.contact` (landing, crash,
   divergence; see :mod:`quadjax.plant`);
4. the L1 predictor is propagated with the saturated command (:func:`quadjax.l1.l1_predict`, 4.3.17).

Progress of a long run is reported through a ``progress`` callback argument of :func:`simulate`.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .cooperative import deck_segment, ugv_plant_init, ugv_plant_step
from .environment import (
    Environment,
    apply_plant_effects,
    arrival_delay,
    measured_state,
    measured_ugv,
    reported_time,
    ugv_position,
)
from .l1 import L1Params, L1State, l1_control, l1_init
from .loop_controllers import (
    ControllerState,
    DelayLine,
    assumed_lag,
    loop_controller,
    over_the_delay,
    substep_times,
)
from .model import QuadrotorModel
from .nmpc import NMPCParams, NMPCState
from .ocp import SolverConfig
from .options import check as check_options
from .options import config_field, option, options
from .parallel import batch_devices, shard_batch, vmap_chunked, vmap_sharded
from .params import QuadParams, hover_thrust
from .plant import STATUS, Flight, contact, motor_step, plant_step, rotor_command, status_codes
from .reference import landing_target
from .touchdown import (
    CONTACT_STEP,
    MissionState,
    TouchdownParams,
    TouchRecord,
    mission_init,
    mission_reference,
    mission_step,
    touch_init,
)
from .touchdown import plant_step as contact_plant_step
from .validation import (
    TS_RULE,
    check_finite,
    check_float_dtype,
    check_range,
    check_shape,
    concrete,
    fail,
)

__all__ = [
    "Scenario",
    "SimConfig",
    "Trajectory",
    "STATUS",
    "LoopState",
    "VehicleState",
    "DelayLine",
    "ControllerState",
    "loop_controller_state",
    "StepOutput",
    "saturate",
    "observe",
    "over_the_delay",
    "assumed_lag",
    "plant_substep",
    "mission_command",
    "freeze_l1",
    "touchdown_command",
    "l1_substep",
    "fly_control_step",
    "control_step",
    "loop_step",
    "cooperative_step",
    "loop_init",
    "trajectory",
    "report_progress",
    "simulate_core",
    "fit_delay",
    "fit_contact",
    "simulate",
    "simulate_batch",
]


#: the closed loop's NMPC by default: one real-time iteration per step, the layout decided per batch
LOOP_SOLVER = SolverConfig(mode="rti", linearize="auto")
#: the solver options a ``SimConfig`` accepts as keywords of its own (shorthands into ``solver``)
SOLVER_SHORTHANDS = ("horizon", "rti_iters", "linearize", "integrator", "riccati")


class SimConfig(eqx.Module):
    """Static settings of a closed-loop run (shapes and loop counts only), composed with the NMPC's
    solver options.

    The loop's own options are declared once (:mod:`quadjax.options`): steps (NMPC steps;
    duration = steps * ts), l1_substeps (L1 samples per NMPC step), plant_substeps (RK4 plant steps
    per L1 sample), init_iters (iterations of the converged solve before the first step),
    progress_every (call the ``progress`` callback of :func:`simulate` every this many control
    steps; 0: never) and max_delay (the longest ``Environment.measurement_delay``, in control
    steps, the loop can hold: the length of the measurement ring buffer; :func:`simulate` and
    :func:`simulate_batch` raise it to the scenarios' largest delay, and a traced delay is clamped
    to ``[0, max_delay]``) and rti_split (each control step's real-time iteration split as
    acados' ``rti_phase``: the command from the feedback law prepared at the previous step,
    :func:`quadjax.nmpc.nmpc_feedback`, then the next law prepared from the predicted next state,
    :func:`quadjax.nmpc.nmpc_prepare`; off: the thesis' loop, solved from each measurement).

    solver: the NMPC's :class:`quadjax.SolverConfig` (default :data:`LOOP_SOLVER`: one real-time
    iteration per step, ``linearize="auto"``, which takes ``"stages"``, except for batches of
    :data:`quadjax.ocp.SWEEP_BATCH` scenarios or more when the native kernels are unavailable).
    Its options are not repeated here: ``SimConfig(horizon=50, rti_iters=2)`` is a shorthand for
    ``SimConfig(solver=SolverConfig(mode="rti", linearize="auto", horizon=50, rti_iters=2))``,
    and ``config.horizon`` reads ``config.solver.horizon`` (the shorthands are
    :data:`SOLVER_SHORTHANDS`). A ``"converge"`` solver solves every control step to its ``rtol``.
    """

    steps: int = option(1000, "NMPC steps of the run (duration = steps x ts)", low=1)
    l1_substeps: int = option(1, "L1 samples per NMPC step", low=1)
    plant_substeps: int = option(1, "RK4 plant steps per L1 sample", low=1)
    init_iters: int = option(40, "iterations of the converged solve at t = 0", low=1)
    progress_every: int = option(0, "control steps between progress reports (0: none)", low=0)
    max_delay: int = option(0, "the longest measurement delay the loop holds (control steps)",
                            low=0)
    rti_split: bool = option(False, "the real-time iteration split into a feedback phase at the "
                             "measurement and a preparation phase after the command")
    solver: SolverConfig = config_field(LOOP_SOLVER, "the NMPC's solver (quadjax.SolverConfig)")

    def __init__(self, *args, solver=LOOP_SOLVER, **kwargs):
        # the loop's options by position or name, their defaults from the declarations; the rest
        # are the solver's shorthands
        declared = options(SimConfig)
        if len(args) > len(declared):
            raise TypeError(f"SimConfig() takes at most {len(declared)} options by position "
                            f"({list(declared)}), {len(args)} given")
        given = dict(zip(declared, args, strict=False))
        twice = sorted(set(given) & set(kwargs))
        if twice:
            raise TypeError(f"SimConfig() got {twice[0]!r} by position and by name")
        shorthands = {k: v for k, v in kwargs.items() if k not in declared}
        given.update((k, v) for k, v in kwargs.items() if k in declared)
        unknown = sorted(set(shorthands) - set(SOLVER_SHORTHANDS))
        if unknown:
            raise TypeError(
                f"SimConfig() got an unexpected keyword {unknown[0]!r}; the loop's options are "
                f"{list(options(SimConfig))}, the solver's shorthands {list(SOLVER_SHORTHANDS)}"
            )
        if not isinstance(solver, SolverConfig):
            fail("SimConfig", "solver", solver, "a quadjax.SolverConfig", TypeError)
        if shorthands:
            solver = dataclasses.replace(solver, **shorthands)
        for name, spec in declared.items():
            setattr(self, name, given.get(name, spec.default))
        self.solver = solver

    def __check_init__(self):
        check_options(self)

    horizon = property(lambda self: self.solver.horizon, doc="``solver.horizon``")
    rti_iters = property(lambda self: self.solver.rti_iters, doc="``solver.rti_iters``")
    linearize = property(lambda self: self.solver.linearize, doc="``solver.linearize``")
    integrator = property(lambda self: self.solver.integrator, doc="``solver.integrator``")
    riccati = property(lambda self: self.solver.riccati, doc="``solver.riccati``")

    def resolve(self, model: QuadrotorModel | None = None, dtype=None,
                batch: int | None = None) -> SimConfig:
        """This config with its solver's ``"auto"`` choices decided for the NMPC's ``model``, the
        ``dtype`` and, in a vmapped batch, its size (:meth:`quadjax.SolverConfig.resolve`); call
        outside ``jit``."""
        solver = self.solver.resolve(model, dtype, batch)
        if solver is self.solver:
            return self
        return dataclasses.replace(self, solver=solver)


class Scenario(eqx.Module):
    """Everything that defines one run, as arrays (so a list of scenarios stacks and vmaps).

    x0 (13,): initial state. model: the NMPC's / L1's internal ``QuadParams``. plant: the true
    vehicle's ``QuadParams`` (equal to ``model`` but for the mass in the thesis' scenarios; any field
    may differ). env: the plant world (UGV, ground effect, faults). nmpc: ``NMPCParams``. l1:
    ``L1Params`` (``gain = 0`` switches it off). ts: control sample time (s). landing_height:
    reference height above the deck (m). crash_speed: touchdown speed (m/s) above which a contact
    is a crash. plant_model: the true vehicle's equations (:class:`quadjax.QuadrotorModel` by
    default; the NMPC's are ``nmpc.prediction_model``), integrated with ``plant``'s numbers.
    ugv0 (4,): the UGV's initial state ``[X, Y, psi, s]`` of a cooperative scenario (its NMPC
    predicts with :class:`quadjax.CooperativeModel` and commands the UGV too; ``env`` then holds
    the UGV's mission route); ``None`` (the thesis' leader-follower) otherwise.
    assumed_delay: ``None`` (the thesis' controller) or a scalar (s, >= 0, fractional: a
    delay-aware controller, ``scenario(name, delay_aware=True)``): the NMPC receives the
    measurement predicted over this assumed delay with the controller's model and its stored
    commands, and the L1's predictor runs on the assumed measurement timeline
    (docs/model_notes.md). The plant's delay (``env.measurement_delay``, ``env.delay_jitter``) is
    the world's: the controller never reads it.
    touchdown: ``None`` (the thesis' landing: a hover ``landing_height`` above the deck, contact
    an event) or a :class:`quadjax.touchdown.TouchdownParams` (``scenario(name,
    mission="touchdown")``: the landing ends on the deck, the plant's feet in compliant contact with
    it, the controller descending, settling and idling its rotors: :mod:`quadjax.touchdown`).
    """

    x0: jax.Array
    model: QuadParams
    plant: QuadParams
    env: Environment
    nmpc: NMPCParams
    l1: L1Params
    ts: jax.Array
    landing_height: jax.Array
    crash_speed: jax.Array
    plant_model: QuadrotorModel = QuadrotorModel()
    ugv0: jax.Array | None = None
    assumed_delay: jax.Array | None = None
    touchdown: TouchdownParams | None = None

    def __check_init__(self):
        if not isinstance(self.plant_model, QuadrotorModel):
            fail(
                "Scenario",
                "plant_model",
                self.plant_model,
                "a quadjax.QuadrotorModel (or a subclass)",
                TypeError,
            )
        n = self.plant_model.state_dim
        check_shape("Scenario", "x0", self.x0, (..., n), "(the plant model's state)")
        for name, rule, ok in (
            ("x0", None, None),
            ("ts", TS_RULE, lambda a: a > 0),
            ("crash_speed", "crash_speed > 0 (m/s)", lambda a: a > 0),
            ("landing_height", "landing_height >= 0 (m above the deck)", lambda a: a >= 0),
        ):
            a = getattr(self, name)
            check_float_dtype("Scenario", name, a)
            check_finite("Scenario", name, a)
            if ok is not None:
                check_range("Scenario", name, a, rule, ok)


class Trajectory(eqx.Module):
    """A closed-loop run. K = steps; arrays are per control step.

    t (K + 1,), x (K + 1, 13) states at the control instants, p_ref (K + 1, 3) target positions,
    u_nmpc (K, 4), u_l1 (K, 4) (last L1 sample of the step), u_applied (K, 4) saturated command,
    thrust (K, 4) thrust produced at the rotors (faults and ground effect), solver_result (K,) int
    (``RESULTS`` index of each RTI), status (K + 1,) ``STATUS`` codes, touchdown_speed (scalar m/s,
    NaN if no contact), event_time (scalar s of landing/crash/divergence, NaN if none),
    x_measured (K, 13) the state the NMPC received at each step (the noisy, delayed measurement;
    ``x[:-1]`` to the bit without sensor faults; ``None`` in hand-built trajectories). Of a
    cooperative run: ugv (K + 1, 4) the UGV's states ``[X, Y, psi, s]`` and u_ugv (K, 2) its
    commands ``[a, r]`` (``None`` otherwise). Of a touchdown run: touch, the final
    :class:`quadjax.touchdown.TouchRecord`, and phase (K,) the mission's phase of each step (an
    index into ``quadjax.touchdown.PHASES``; ``None`` otherwise).
    """

    t: jax.Array
    x: jax.Array
    p_ref: jax.Array
    u_nmpc: jax.Array
    u_l1: jax.Array
    u_applied: jax.Array
    thrust: jax.Array
    solver_result: jax.Array
    status: jax.Array
    touchdown_speed: jax.Array
    event_time: jax.Array
    x_measured: jax.Array | None = None
    ugv: jax.Array | None = None
    u_ugv: jax.Array | None = None
    touch: TouchRecord | None = None
    phase: jax.Array | None = None


def saturate(u, vehicle: QuadParams, plant: QuadParams):
    """The command box of the controller (4.2.11), then what the real rotors can give."""
    u_sat = jnp.clip(u, vehicle.t_min, vehicle.t_max)
    return u_sat, jnp.clip(u_sat, plant.t_min, plant.t_max)


class VehicleState(eqx.Module):
    """What the L1 and plant substeps carry between control instants: the plant's state ``x``,
    the L1's :class:`quadjax.l1.L1State`, the :class:`quadjax.plant.Flight` record, the rotors'
    thrusts (4,), the measurement ``y`` the controller sees next and ``buf``, the measurement
    path's memory (:class:`DelayLine`)."""

    x: jax.Array
    l1: L1State
    flight: Flight
    rotors: jax.Array
    y: jax.Array
    buf: DelayLine


class LoopState(eqx.Module):
    """The closed loop's state at a control instant: the ``vehicle`` (:class:`VehicleState`),
    the controller's memory ``nmpc`` (:class:`quadjax.nmpc.NMPCState`) and, of a cooperative
    run, the UGV plant's state ``ugv`` (5,) ``[X, Y, psi, s, a]`` (its drivetrain's acceleration
    last; :func:`quadjax.cooperative.ugv_plant_step`; ``None`` otherwise) and, of a
    touchdown run, the mission's memory ``mission`` (:class:`quadjax.touchdown.MissionState`)
    and, of a cooperative run whose loop holds a delay (``SimConfig.max_delay > 0``), the UGV's
    past states ``ugv_past`` (max_delay, 4) (newest first: row ``j`` is the state ``j + 1`` steps
    ago, the start's before the start), from which its late report is read
    (``Environment.ugv_delay``)."""

    vehicle: VehicleState
    nmpc: NMPCState
    ugv: jax.Array | None = None
    mission: MissionState | None = None
    ugv_past: jax.Array | None = None


class StepOutput(eqx.Module):
    """What one control step records (the rows of a :class:`Trajectory`): the state after the
    step ``x``, the reference ``p_ref``, ``u_nmpc``, the last L1 sample's ``u_l1``, ``u_applied``
    and ``thrust``, the solve's ``result`` code, the flight's ``status`` code after the step and
    the measurement ``x_measured`` the controller received; of a cooperative run the UGV's state
    after the step ``ugv`` and its command ``u_ugv``."""

    x: jax.Array
    p_ref: jax.Array
    u_nmpc: jax.Array
    u_l1: jax.Array
    u_applied: jax.Array
    thrust: jax.Array
    result: jax.Array
    status: jax.Array
    x_measured: jax.Array
    ugv: jax.Array | None = None
    u_ugv: jax.Array | None = None
    phase: jax.Array | None = None


def _delay_line(sc: Scenario, config: SimConfig):
    """``(ring, lag, jitter)``: the measurement ring buffer's length (L1 samples, static) and
    the plant's delay and its jitter in L1 samples (traced, clamped to the buffer)."""
    ring = config.max_delay * config.l1_substeps
    lag = jnp.clip(sc.env.measurement_delay, 0, config.max_delay).astype(jnp.int32)
    lag = lag * config.l1_substeps
    jitter = jnp.asarray(sc.env.delay_jitter * config.l1_substeps).astype(jnp.int32)
    jitter = jnp.clip(jitter, 0, ring - lag)
    return ring, lag, jitter


def observe(sc: Scenario, config: SimConfig, x, buf, i):
    """The measurement path at L1 sample ``i``: ``(the state the controller sees, buffer)``.

    Noise at every sample (:func:`quadjax.environment.measured_state`), then a ring buffer of
    ``config.max_delay`` control steps (of L1 samples); a slot not yet written holds ``x0``. With
    a jittered delay (``env.delay_jitter``) each sample's measurement arrives after its own delay
    (:func:`quadjax.environment.arrival_delay`) and the controller sees the newest that has
    arrived; without one, the measurement of ``env.measurement_delay`` steps ago."""
    ring, lag, jitter = _delay_line(sc, config)
    y = measured_state(x, i, sc.env)
    if ring == 0:
        return y, buf
    ybuf = buf.measured
    # ages 0 (this sample's y) to ring (the slot about to be overwritten); a sample before the
    # start (the x0 held) has always arrived
    ages = jnp.arange(ring + 1)
    delays = jax.vmap(lambda r: arrival_delay(i - r, lag, jitter, sc.env))(ages)
    arrived = (ages >= delays) | (i - ages < 0)
    age = jnp.where(jitter > 0, jnp.argmax(arrived), lag)
    seen = jnp.where(age == 0, y, ybuf[(i - age) % ring])
    ybuf = ybuf.at[i % ring].set(y)
    return seen, DelayLine(ybuf, buf.applied, buf.commands)


def plant_substep(sc: Scenario, env: Environment, x, flight: Flight, rotors, u_rotor, dt):
    """One plant step of length ``dt``: the rotors' lag (:func:`quadjax.plant.motor_step`), the
    plant (:func:`quadjax.plant.plant_step`) over ``env``, then contact
    (:func:`quadjax.plant.contact`). Returns ``(x, flight, rotors, thrust)``."""
    rotors, thrust_mean = motor_step(rotors, rotor_command(u_rotor, sc.plant), sc.plant, dt)
    if sc.touchdown is not None:  # the feet's contact is part of the plant's vector field
        thrust = apply_plant_effects(thrust_mean, x, flight.t, sc.plant, env)
        xn = contact_plant_step(x, thrust, flight.t, sc.plant_model, sc.plant, env, dt)
    else:
        xn, thrust = plant_step(x, thrust_mean, flight.t, sc.plant_model, sc.plant, env, dt)
    x_next, flight = contact(x, xn, flight, env, sc.crash_speed, dt, sc.plant)
    return x_next, flight, rotors, thrust


def l1_command(sc: Scenario, config: SimConfig, l1, y, u_mpc):
    """The controller's part of an L1 sample before the plant moves: the L1's input from its
    state ``l1`` and the measurement ``y`` (:func:`quadjax.l1.l1_control`), added to the NMPC's
    ``u_mpc`` and saturated (:func:`saturate`). Returns ``(l1 state, u_l1, u_sat, u_rotor)``:
    ``u_sat`` within the controller's box, ``u_rotor`` within the plant's too (the world's)."""
    dt_l1, _ = substep_times(sc, config)
    l1s = l1_control(l1, y, sc.model, sc.l1, dt_l1)
    u_l1 = sc.l1.gain * l1s.u_l1
    u_sat, u_rotor = saturate(u_mpc + u_l1, sc.model, sc.plant)
    return l1s, u_l1, u_sat, u_rotor


def l1_update(sc: Scenario, config: SimConfig, l1s, y, u_sat, u_mpc, buf, i):
    """The controller's part of an L1 sample ``i`` after the command went out: the L1's predictor
    (:func:`quadjax.l1.l1_predict`) stepped with the sent command (a delay-aware controller: with
    the command of the measurement's time, and its command memory in ``buf`` updated;
    :meth:`quadjax.loop_controllers.LeaderFollower.update`). Returns ``(l1 state, buf)``."""
    return loop_controller(sc, config).update(sc, config, l1s, y, u_sat, u_mpc, buf, i)


def mission_command(sc: Scenario, l1_prev: L1State, u_mpc, u_l1, u_sat, u_rotor, override):
    """The touchdown mission's say in an L1 sample's command (``override`` ``None``: none, the
    arguments back). Where ``on``: the L1's input held at its last one (``l1_prev``), the command
    faded into ``idle``, ``(1 - frac) (u_mpc + u_l1) + frac idle``, saturated (:func:`saturate`).
    Returns ``(u_l1, u_sat, u_rotor)``."""
    if override is None:
        return u_l1, u_sat, u_rotor
    on, frac, idle = override
    u_l1 = jnp.where(on, sc.l1.gain * l1_prev.u_l1, u_l1)
    faded = (1.0 - frac) * (u_mpc + u_l1) + frac * idle
    own_sat, own_rotor = saturate(faded, sc.model, sc.plant)
    return u_l1, jnp.where(on, own_sat, u_sat), jnp.where(on, own_rotor, u_rotor)


def freeze_l1(l1s: L1State, l1_prev: L1State, override) -> L1State:
    """The L1's state after a sample: ``l1_prev`` where the touchdown mission freezes it (the
    contact force is no disturbance to learn), ``l1s`` otherwise."""
    if override is None:
        return l1s
    return jax.tree.map(lambda new, old: jnp.where(override[0], old, new), l1s, l1_prev)


def touchdown_command(sc: Scenario, ms: MissionState, y, k, deck, hover=None, go=True):
    """The touchdown mission's part of control step ``k``: its phase from the measurement ``y``
    and the deck's reported position ``deck`` (:func:`quadjax.touchdown.mission_step`) and the
    reference the NMPC tracks. ``hover``, ``go``: a fleet's vehicle's point of its schedule
    while approaching (``deck`` is then its pad's position) and whether its turn has come
    (:func:`quadjax.touchdown.mission_reference`). Returns ``(mission state, p_ref,
    override)``."""
    t = k * sc.ts
    td, h = sc.touchdown, sc.landing_height
    now = mission_reference(ms, t, deck, h, sc.model, td, hover)
    ms, override = mission_step(ms, y, t, deck, now, h, sc.model, td, sc.ts, go)
    return ms, mission_reference(ms, t, deck, h, sc.model, td, hover), override


def l1_substep(sc: Scenario, config: SimConfig, env: Environment, u_mpc, v: VehicleState, i,
               override=None):
    """One L1 sample ``i`` under the NMPC's command ``u_mpc``: the controller's
    :func:`l1_command`, ``config.plant_substeps`` plant steps (:func:`plant_substep`), the
    controller's :func:`l1_update` and the measurement for the next sample (the world's). Returns ``(VehicleState, (u_l1, u_sat, thrust))``.
    ``override``: ``None`` or ``(on, frac, idle)`` of the touchdown mission
    (:func:`quadjax.touchdown.mission_step`): where ``on``, the L1 is frozen and the command
    fades into ``idle``, ``(1 - frac) (u_mpc + u_l1) + frac idle``, saturated."""
    dtype = v.x.dtype
    _, dt = substep_times(sc, config)
    l1s, u_l1, u_sat, u_rotor = l1_command(sc, config, v.l1, v.y, u_mpc)
    u_l1, u_sat, u_rotor = mission_command(sc, v.l1, u_mpc, u_l1, u_sat, u_rotor, override)

    def fly(carry, _):
        x, flight, rotors, _ = carry
        return plant_substep(sc, env, x, flight, rotors, u_rotor, dt), None

    (xn, flight, rotors, thrust), _ = jax.lax.scan(
        fly, (v.x, v.flight, v.rotors, jnp.zeros(4, dtype)), None, length=config.plant_substeps
    )
    l1s, buf = l1_update(sc, config, l1s, v.y, u_sat, u_mpc, v.buf, i)
    l1s = freeze_l1(l1s, v.l1, override)
    # a frozen lane keeps finite numbers in its controller memory
    l1s = jax.tree.map(
        lambda a: jnp.where(flight.status == STATUS.diverged, jnp.zeros_like(a), a), l1s
    )
    y, buf = observe(sc, config, xn, buf, i + 1)  # for the next L1 sample
    return VehicleState(xn, l1s, flight, rotors, y, buf), (u_l1, u_sat, thrust)


def fly_control_step(sc: Scenario, config: SimConfig, env: Environment, v: VehicleState,
                     u_mpc, k, override=None):
    """The ``config.l1_substeps`` L1 samples of control step ``k`` (:func:`l1_substep`) under
    the held NMPC command ``u_mpc`` over the world ``env`` (``override``: the touchdown
    mission's, see :func:`l1_substep`). Returns ``(VehicleState, (u_l1, u_sat, thrust))`` of the
    step's last sample."""
    v = eqx.tree_at(lambda s: s.flight.t, v, k * sc.ts)
    samples = k * config.l1_substeps + jnp.arange(config.l1_substeps)
    v, (u_l1s, u_sats, thrusts) = jax.lax.scan(
        lambda s, i: l1_substep(sc, config, env, u_mpc, s, i, override), v, samples
    )
    return v, (u_l1s[-1], u_sats[-1], thrusts[-1])


def loop_controller_state(state: LoopState, k) -> ControllerState:
    """The controller's part of the loop's state at control step ``k``
    (:class:`quadjax.loop_controllers.ControllerState`)."""
    v = state.vehicle
    return ControllerState(state.nmpc, v.l1, v.buf, k, state.mission)


def control_step(sc: Scenario, config: SimConfig, state: LoopState, k, p_ref):
    """The NMPC's control step ``k`` towards ``p_ref`` (3,): the scenario's controller object
    (:func:`quadjax.loop_controllers.loop_controller`) stepped from the measurement (predicted
    over the delay by a delay-aware controller; the offset-free NMPC's force updated from the
    L1). Returns ``(u_mpc (4,), NMPCState, result)``."""
    law = loop_controller(sc, config)
    return law.step(sc, config, loop_controller_state(state, k), state.vehicle.y, p_ref)


def loop_step(sc: Scenario, config: SimConfig, state: LoopState, k, p_ref=None, env=None,
              pad=None, go=True):
    """One control step of the thesis' loop (leader-follower): :func:`control_step` towards
    ``p_ref`` (the landing target of ``sc.env`` when ``None``), then :func:`fly_control_step`
    over ``env`` (``sc.env`` when ``None``). Of a touchdown scenario ``p_ref`` is the approach's
    reference (``None``: the mission's own), ``pad`` (3,) the vehicle's pad's offset from the
    deck's centre (``None``: the centre) and ``go`` whether its turn has come
    (:func:`touchdown_command`). Returns ``(LoopState, StepOutput)``."""
    env = sc.env if env is None else env
    if state.mission is not None:
        return _touchdown_step(sc, config, state, k, env, p_ref, pad, go)
    p_seen = p_ref
    if p_ref is None:  # the target above the deck; the controller's from the UGV's late report
        p_ref = landing_target(k * sc.ts, sc.env, sc.landing_height)
        p_seen = landing_target(reported_time(k * sc.ts, sc.env, sc.ts), sc.env,
                                sc.landing_height)
    u_mpc, nm_next, result = control_step(sc, config, state, k, p_seen)
    v, (u_l1, u_sat, thrust) = fly_control_step(sc, config, env, state.vehicle, u_mpc, k)
    out = StepOutput(v.x, p_ref, u_mpc, u_l1, u_sat, thrust, result,
                     status_codes(v.flight.status), state.vehicle.y)
    return LoopState(v, nm_next), out


def _touchdown_step(sc: Scenario, config: SimConfig, state: LoopState, k, env, hover=None,
                    pad=None, go=True):
    """:func:`loop_step` of a touchdown scenario: the mission's phase
    (:func:`quadjax.touchdown.mission_step`) from the measurement and the deck's reported
    position (its pad's, of a fleet's vehicle), the NMPC towards the mission's reference, the
    mission's own command while settling and down."""
    y = state.vehicle.y
    deck = ugv_position(reported_time(k * sc.ts, sc.env, sc.ts), sc.env)  # its report
    deck = deck if pad is None else deck + pad
    ms, p_ref, override = touchdown_command(sc, state.mission, y, k, deck, hover, go)
    u_mpc, nm_next, result = control_step(sc, config, state, k, p_ref)
    v, (u_l1, u_sat, thrust) = fly_control_step(sc, config, env, state.vehicle, u_mpc, k,
                                                override)
    out = StepOutput(v.x, p_ref, u_mpc, u_l1, u_sat, thrust, result,
                     status_codes(v.flight.status), y, phase=ms.phase)
    return LoopState(v, nm_next, None, ms), out


def cooperative_step(sc: Scenario, config: SimConfig, state: LoopState, k):
    """One control step of the cooperative loop: the joint NMPC
    (:func:`quadjax.cooperative.cooperative_control`) commands the thrusts and the UGV, the UGV
    is integrated from its (boxed) command, and the vehicle flies over the deck's chord of the
    step (:func:`quadjax.cooperative.deck_segment`). Of a touchdown scenario the mission runs on
    the deck the UGV's state reports (its phase, the joint NMPC's reference height above the
    deck, the fade to idle). Returns ``(LoopState, StepOutput)``."""
    v, gp = state.vehicle, state.ugv
    g_true = gp[:4]  # the UGV's state; gp[4]: its drivetrain's acceleration
    past = state.ugv_past
    g_sent = g_true
    if past is not None:  # its report of ugv_delay steps ago (clamped to the loop's buffer)
        d = jnp.clip(sc.env.ugv_delay, 0, past.shape[0]).astype(jnp.int32)
        g_sent = jnp.where(d > 0, past[jnp.maximum(d - 1, 0)], g_true)
        past = jnp.concatenate([g_true[None], past[:-1]])
    g = measured_ugv(g_sent, k, sc.env)  # what reaches the joint NMPC
    t = k * sc.ts
    ugv = sc.nmpc.prediction_model.ugv
    height, ms, override = sc.landing_height, state.mission, None
    if ms is not None:
        deck = jnp.stack([g[0], g[1], sc.env.ugv_position0[2]]).astype(v.y.dtype)
        ms, p_mission, override = touchdown_command(sc, ms, v.y, k, deck)
        height = p_mission[2] - deck[2]
    cs = loop_controller_state(state, k)
    u_mpc, w, nm_next, result = loop_controller(sc, config).step(sc, config, cs, v.y, g, height)
    gp_next = ugv_plant_step(gp, w, sc.ts, sc.env, ugv)
    gp_next = jnp.where(jnp.all(jnp.isfinite(gp_next)), gp_next, gp)
    g_next = gp_next[:4]
    env_k = deck_segment(sc.env, g_true, g_next, t, sc.ts)
    p_ref = landing_target(t, env_k, height)
    v_next, (u_l1, u_sat, thrust) = fly_control_step(sc, config, env_k, v, u_mpc, k, override)
    out = StepOutput(v_next.x, p_ref, u_mpc, u_l1, u_sat, thrust, result,
                     status_codes(v_next.flight.status), v.y, g_next, w,
                     phase=None if ms is None else ms.phase)
    return LoopState(v_next, nm_next, gp_next, ms, past), out


def plant_init(sc: Scenario):
    """The plant's ``(Flight, rotor thrusts (4,))`` at ``t = 0``: flying with the rotors at the
    plant's hover thrust (the starts are at rest); a take-off at rest on the deck, its rotors
    idle."""
    dtype = sc.x0.dtype
    nan = jnp.full((), jnp.nan, dtype)
    rotors0 = jnp.full(4, hover_thrust(sc.plant), dtype)
    status0 = STATUS.flying
    if sc.touchdown is not None:  # a take-off starts at rest on the deck, its rotors idle
        resting = sc.touchdown.takeoff > 0
        rotors0 = jnp.where(resting, jnp.full(4, 1.0, dtype) * sc.touchdown.idle_thrust, rotors0)
        status0 = STATUS.where(resting, STATUS.landed, STATUS.flying)
    flight0 = Flight(
        status=status0, t=jnp.zeros((), dtype), touchdown_speed=nan, event_time=nan,
        touch=None if sc.touchdown is None else touch_init(dtype, sc.touchdown.takeoff > 0),
    )
    return flight0, rotors0


def loop_init(sc: Scenario, config: SimConfig, p_ref0=None) -> LoopState:
    """The loop's state at ``t = 0``: the plant at ``sc.x0`` flying, the rotors at the plant's
    hover thrust (the starts are at rest), the L1 at rest, the controller's memory from a
    converged solve (``config.init_iters`` iterations) towards the first reference ``p_ref0``
    (default: the landing target above the deck's centre; a fleet's vehicle passes its own) and
    the first measurement."""
    dtype = sc.x0.dtype
    law = loop_controller(sc, config)
    if p_ref0 is None and sc.ugv0 is None:
        p_ref0 = landing_target(jnp.zeros((), dtype), sc.env, sc.landing_height)
    nm0 = law.init(sc, config, p_ref0)
    # the L1 tracks the rotors' thrust through its model's lag (exactly the command at tau = 0)
    l10 = l1_init(sc.x0, thrust=hover_thrust(sc.model))
    flight0, rotors0 = plant_init(sc)
    ring = config.max_delay * config.l1_substeps
    buf0 = law.measurement.memory(
        sc, config, DelayLine(jnp.broadcast_to(sc.x0, (max(ring, 1), sc.x0.shape[0]))))
    y0, buf0 = observe(sc, config, sc.x0, buf0, 0)
    mission0 = (None if sc.touchdown is None
                else mission_init(ugv_position(jnp.zeros((), dtype), sc.env), sc.touchdown))
    ugv0 = past0 = None
    if sc.ugv0 is not None:
        ugv0 = ugv_plant_init(sc.ugv0)
        if config.max_delay > 0:  # before the start the UGV stood at its start
            past0 = jnp.broadcast_to(sc.ugv0, (config.max_delay, 4)).astype(sc.ugv0.dtype)
    return LoopState(VehicleState(sc.x0, l10, flight0, rotors0, y0, buf0), nm0, ugv0, mission0,
                     past0)


def trajectory(sc: Scenario, config: SimConfig, outs: StepOutput, last: LoopState,
               p_ref_last=None) -> Trajectory:
    """The :class:`Trajectory` of a run from its stacked :class:`StepOutput` rows and final
    :class:`LoopState`; ``p_ref_last``: the reference at the end (``None``: the landing target
    of the last instant)."""
    dtype = sc.x0.dtype
    T = config.steps * sc.ts
    t_grid = jnp.arange(config.steps + 1, dtype=dtype) * sc.ts
    extra = {}
    if last.ugv is not None:
        extra = dict(ugv=jnp.concatenate([sc.ugv0[None], outs.ugv]), u_ugv=outs.u_ugv)
        env = deck_segment(sc.env, last.ugv[:4], last.ugv[:4], T, sc.ts)
    else:
        env = sc.env
    if p_ref_last is None and last.mission is not None:  # the mission's reference at the end
        p_ref_last = mission_reference(last.mission, T, ugv_position(T, sc.env),
                                       sc.landing_height, sc.model, sc.touchdown)
    if p_ref_last is None:
        p_ref_last = landing_target(T, env, sc.landing_height)
    flight = last.vehicle.flight
    return Trajectory(
        t=t_grid,
        x=jnp.concatenate([sc.x0[None], outs.x]),
        p_ref=jnp.concatenate([outs.p_ref, p_ref_last[None]]),
        u_nmpc=outs.u_nmpc,
        u_l1=outs.u_l1,
        u_applied=outs.u_applied,
        thrust=outs.thrust,
        solver_result=outs.result,
        status=jnp.concatenate([_status0(sc)[None], outs.status]),
        touchdown_speed=flight.touchdown_speed,
        event_time=flight.event_time,
        x_measured=outs.x_measured,
        touch=flight.touch,
        phase=outs.phase,
        **extra,
    )


def _status0(sc: Scenario):
    """The status code at ``t = 0``: flying, or landed for a take-off (at rest on the deck)."""
    flying = status_codes(STATUS.flying)
    if sc.touchdown is None:
        return flying
    return jnp.where(sc.touchdown.takeoff > 0, status_codes(STATUS.landed), flying)


def report_progress(progress, config: SimConfig, k):
    """Call ``progress(k)`` from the running computation every ``config.progress_every``-th
    control step (nothing without a callback or with ``progress_every = 0``)."""
    if progress is not None and config.progress_every:
        jax.lax.cond(
            k % config.progress_every == 0,
            lambda: jax.debug.callback(lambda k: progress(int(k)), k, ordered=False),
            lambda: None,
        )


def simulate_core(sc: Scenario, config: SimConfig, progress=None) -> Trajectory:
    """The closed loop as a traceable function (no checks, no kernel resolution: ``config``
    resolved, ``max_delay`` fitted): :func:`loop_init`, then ``config.steps`` of
    :func:`loop_step` (:func:`cooperative_step` of a cooperative scenario) in one ``lax.scan``.
    :func:`simulate` is it jitted behind the checks; differentiate or vmap it inside your own
    traced code (``quadjax.tune`` does)."""
    step = cooperative_step if sc.ugv0 is not None else loop_step

    def body(state, k):
        report_progress(progress, config, k)
        return step(sc, config, state, k)

    last, outs = jax.lax.scan(body, loop_init(sc, config), jnp.arange(config.steps))
    return trajectory(sc, config, outs, last)



def _lane(config, outputs, progress):
    if outputs is None:
        return lambda s: simulate_core(s, config, progress)
    return lambda s: outputs(simulate_core(s, config, progress), s)


@eqx.filter_jit
def _simulate_chunked(scenarios, config, chunk, outputs, progress):  # chunk: a static int
    return vmap_chunked(_lane(config, outputs, progress), chunk)(scenarios)


@eqx.filter_jit
def _simulate_sharded(scenarios, config, devices, chunk, outputs, progress):  # devices: static
    return vmap_sharded(_lane(config, outputs, progress), devices, chunk)(scenarios)


def simulate(scenario: Scenario, config: SimConfig = SimConfig(), progress=None) -> Trajectory:
    """Run one closed-loop scenario (jitted). See the module docstring for the loop's structure.

    Differentiable with respect to every array in ``scenario`` (through the RTI iterations and the
    plant). It runs the compiled program of :func:`simulate_batch` with one lane, so the run is,
    bit for bit, the same scenario's lane in any batch (``quadjax reproduce``'s included); to vmap
    or differentiate inside your own traced code, use :func:`simulate_core`.
    ``progress``: ``None`` or a function ``k -> None`` called (from the running computation) at
    every ``config.progress_every``-th control step ``k``; it is part of the compile cache key, so
    reuse one function object across calls.

    ``config.max_delay`` is raised to ``scenario.env.measurement_delay`` when that is concrete;
    ``ValueError`` naming ``measurement_delay`` unless it is an integer >= 0 shorter than the run
    (``< config.steps``). A traced delay is clamped to ``[0, config.max_delay]``.

    Args:
      scenario: one ``Scenario`` (``quadjax.scenario(name, ...)``).
      config: the static ``SimConfig`` (steps, horizon, iterations).
      progress: ``None`` or a callback ``k -> None``.

    Returns:
      Trajectory: the run, arrays per control step (``tr.x`` (K + 1, 13), ...).

    Raises:
      ValueError: a ``measurement_delay`` that is not an integer >= 0 below ``config.steps``.
    """
    _check_arguments("simulate", scenario, config)
    if np.ndim(scenario.x0) != 1:
        raise ValueError(
            f"simulate: scenario.x0 has shape {np.shape(scenario.x0)}: a stacked batch of "
            f"scenarios runs with simulate_batch"
        )
    # the run is the one-lane batch of simulate_batch: XLA compiles the vmapped loop to other
    # arithmetic than the unbatched one (one ulp apart from the first steps of a ground-effect
    # run), and a lane's bits do not depend on the batch around it, so this run is, bit for bit,
    # its lane in any batch (reproduce's included)
    one = jax.tree.map(lambda a: jnp.expand_dims(a, 0), scenario)
    return jax.tree.map(lambda a: a[0], simulate_batch(one, config, progress=progress))


def _check_arguments(where, scenario, config):
    if not isinstance(scenario, Scenario):
        raise TypeError(
            f"{where}: scenario is a {type(scenario).__name__}, not a Scenario "
            f"(quadjax.scenario(name, ...))"
        )
    if not isinstance(config, SimConfig):
        raise TypeError(
            f"{where}: config is a {type(config).__name__}, not a SimConfig "
            f"(quadjax.SimConfig(steps=..., horizon=...))"
        )


def simulate_batch(
    scenarios: Scenario,
    config: SimConfig = SimConfig(),
    shard: bool = True,
    chunk: int | None = None,
    outputs=None,
    progress=None,
):
    """Run a stacked batch of scenarios (leading axis on every array) in one compiled, vmapped call.

    With several local devices (GPUs, or host devices from ``XLA_FLAGS=
    --xla_force_host_platform_device_count=<cores>``) the batch is split over as many of them as
    divide it, each device running its block of lanes (``quadjax.parallel.vmap_sharded``);
    ``shard=False`` keeps it on one device. ``chunk``: lanes per block of
    ``quadjax.parallel.vmap_chunked`` on each device (smaller working set, same results); ``None``
    picks 32 above 64 lanes a device, ``0`` one vmap. ``outputs``: ``None`` returns the stacked
    ``Trajectory``; a function ``(Trajectory, Scenario) -> pytree`` of one lane (e.g. its metrics)
    is applied inside the compiled call, so only its result leaves the device (pass the same
    function object each time: it is part of the compile cache key). ``progress``: as for
    :func:`simulate` (called per lane). ``config.max_delay`` is raised to the batch's largest
    ``measurement_delay`` (checked as in :func:`simulate`).

    Args:
      scenarios: a stacked ``Scenario`` (leading batch axis B on every array:
        ``quadjax.scenarios.stack`` or ``quadjax.scenarios()``).
      config: the static ``SimConfig``, shared by every lane.
      shard: split the batch over the local devices (``False``: one device).
      chunk: lanes per ``vmap_chunked`` block on each device (``None``: automatic, ``0``: one vmap).
      outputs: ``None`` or a function ``(Trajectory, Scenario) -> pytree`` of one lane.
      progress: ``None`` or a callback ``k -> None`` (per lane).

    Returns:
      Trajectory: the stacked runs (``tr.x`` (B, K + 1, 13), ...), or the stacked pytree of
        ``outputs``.

    Raises:
      ValueError: a ``measurement_delay`` that is not an integer >= 0 below ``config.steps``.
    """
    _check_arguments("simulate_batch", scenarios, config)
    if np.ndim(scenarios.x0) != 2:
        raise ValueError(
            f"simulate_batch: scenarios.x0 has shape {np.shape(scenarios.x0)}, not (B, state): "
            f"stack the scenarios first (quadjax.scenarios([...]) or quadjax.scenarios.stack); "
            f"one scenario runs with simulate"
        )
    batch = jax.tree.leaves(scenarios)[0].shape[0]
    model, dtype = scenarios.nmpc.prediction_model, scenarios.x0.dtype
    config = fit_delay(config, scenarios).resolve(model, dtype, batch)
    config = fit_contact(config, scenarios)
    devices = batch_devices(batch) if shard else []
    if chunk is None:
        chunk = _CHUNK if batch // max(len(devices), 1) > _CHUNK_FROM else 0
    if len(devices) > 1:
        scenarios = shard_batch(scenarios, devices)
        return _simulate_sharded(scenarios, config, tuple(devices), chunk, outputs, progress)
    return _simulate_chunked(scenarios, config, chunk, outputs, progress)


def fit_contact(config: SimConfig, scenarios: Scenario) -> SimConfig:
    """``config`` with ``plant_substeps`` raised so that a touchdown scenario's plant steps at
    most :data:`quadjax.touchdown.CONTACT_STEP` (the feet's contact is stiff); unchanged for the
    thesis' scenarios or a traced ``ts``."""
    ts = concrete(scenarios.ts)
    if scenarios.touchdown is None or ts is None:
        return config
    per_sample = float(np.max(ts)) / config.l1_substeps
    need = int(np.ceil(per_sample / CONTACT_STEP - 1e-9))
    if need <= config.plant_substeps:
        return config
    return dataclasses.replace(config, plant_substeps=need)


def fit_delay(config: SimConfig, scenarios: Scenario) -> SimConfig:
    """``config`` with ``max_delay`` raised to what the concrete delays of ``scenarios`` (one or
    a stacked batch) need: the plant's ``measurement_delay + delay_jitter`` and the delay-aware
    controller's ``ceil(assumed_delay / ts)`` (control steps). Checks the plant's delay against
    the run (a traced one passes and is clamped in the loop)."""
    env = scenarios.env
    d, jit = concrete(env.measurement_delay), concrete(env.delay_jitter)
    if d is None or d.size == 0:
        return config
    bad = ~np.isfinite(d) | (d < 0) | (d != np.round(d))
    if np.any(bad):
        fail(
            "simulate()",
            "measurement_delay",
            d[bad].ravel()[0].item(),
            "an integer >= 0 (control steps)",
        )
    if jit is not None:
        d = d + np.broadcast_to(jit, np.shape(d))
    longest = int(np.max(d))
    if longest >= config.steps:
        fail(
            "simulate()",
            "measurement_delay",
            longest,
            f"measurement_delay + delay_jitter < config.steps = {config.steps} (shorter than "
            "the run)",
        )
    ugv_d = None if scenarios.ugv0 is None else concrete(env.ugv_delay)
    if ugv_d is not None and ugv_d.size:  # the cooperative UGV's late report
        if int(np.max(ugv_d)) >= config.steps:
            fail("simulate()", "ugv_delay", int(np.max(ugv_d)),
                 f"ugv_delay < config.steps = {config.steps} (shorter than the run)")
        longest = max(longest, int(np.max(ugv_d)))
    assumed = None if scenarios.assumed_delay is None else concrete(scenarios.assumed_delay)
    ts = concrete(scenarios.ts)
    if assumed is not None and ts is not None and assumed.size:
        steps = np.ceil(np.asarray(assumed / ts) - 1e-9)
        longest = max(longest, int(np.max(steps)))
    if longest <= config.max_delay:
        return config
    return dataclasses.replace(config, max_delay=longest)


#: lanes per block of simulate_batch(chunk=None), from this many lanes a device on
_CHUNK, _CHUNK_FROM = 32, 64
