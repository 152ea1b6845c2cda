"""The closed loop's controller as an object, called once per control period from a robot's loop.

``ctl = quadjax.Controller(scenario)`` compiles everything before it returns (ahead-of-time
lowering of one step, the initial converged solve done); ``u = ctl.step(x, deck, t)`` takes the
measured state (13,) in the documented layout (world position, unit quaternion w-x-y-z, world
velocity, body rates), the deck's position (3,) as the UGV reports it (the platform centre at its
top surface, :func:`quadjax.environment.ugv_position`) and the time (s), and returns the four rotor
thrusts (N, NumPy, after the controller's saturation): the NMPC's real-time iteration plus the L1's
input, exactly as :func:`quadjax.simulate` computes them (the same stage functions of
:mod:`quadjax.closed_loop` and the scenario's controller object of
:mod:`quadjax.loop_controllers`: its ``step``, ``feedback`` / ``prepare`` and ``update``, and
:func:`~quadjax.closed_loop.l1_command`).

What the object never does: read the plant. The scenario's plant, world and start are the
simulation's; the controller reads its own model (``scenario.model``, ``scenario.nmpc``,
``scenario.l1``), the measurement and the deck it is handed. A measurement of the wrong shape is a
``ValueError``; one with a NaN or an infinity is held (never passed to the solver): the plan's
input for the instant is applied and the sample counted (``ctl.stats["held"]``).

Variants that run through it: L1 on or off, the lag-aware NMPC and L1, the delay-aware controller
(its command memory is the controller's), the offset-free NMPC, state constraints, the touchdown
mission (``scenario(name, mission="touchdown")``: it descends, settles and idles its rotors on
the deck from the measurements and the deck's reports alone), the cooperative controller
(``scenario(name, cooperative=True)``: it is handed the UGV's state instead of the deck's
position and commands the UGV too, ``ctl.last["ugv_command"]``). A fleet's controllers are one
object of their own (:class:`quadjax.FleetController`). Each, the cooperative one included,
runs whole or split (``SimConfig(rti_split=True)``: :meth:`Controller.feedback`, then
:meth:`Controller.prepare`). Not yet: L1 samples between control instants (``l1_substeps >
1``): refused with a line saying so.
"""

from __future__ import annotations

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from .closed_loop import (
    LoopState,
    Scenario,
    SimConfig,
    fit_delay,
    freeze_l1,
    l1_command,
    loop_controller_state,
    loop_init,
    mission_command,
    touchdown_command,
)
from .cooperative import CooperativeModel
from .loop_controllers import ControllerState, loop_controller
from .model import QuadrotorModel
from .params import hover_thrust
from .rotations import quat_to_rpy
from .touchdown import PHASES

__all__ = ["Controller", "ControllerState", "Pending", "attitude_setpoint", "check_supported",
           "control_period", "controller_state", "feedback_period", "prepare_period",
           "with_age", "with_ages", "zeros_of"]

#: what :meth:`Controller.step` returns: the four rotor thrusts, or the firmware's setpoint
OUTPUTS = ("thrusts", "attitude")

#: the compiled (init, step) programs by scenario structure, array shapes and config
_COMPILED: dict = {}


def controller_state(s: LoopState) -> ControllerState:
    """The controller's part of the loop's state ``s`` (:func:`quadjax.closed_loop.loop_init`):
    what a :class:`Controller` (or a fleet's, :class:`quadjax.fleets.FleetController`) carries
    between periods (:class:`quadjax.loop_controllers.ControllerState`)."""
    return loop_controller_state(s, jnp.zeros(jnp.shape(s.vehicle.x)[:-1], jnp.int32))


def _init(sc: Scenario, config: SimConfig) -> ControllerState:
    return controller_state(loop_init(sc, config))


def _mission(sc: Scenario, cs: ControllerState, y, deck, hover=None, go=True):
    """``(mission state, p_ref, override)`` of the step: the touchdown mission's phase and
    reference from the measurement and the deck's report, else the thesis' target above the
    deck (``hover``: a fleet's vehicle's point of its schedule)."""
    k, ms = cs.k, cs.mission
    if ms is None:
        up = jnp.array([0.0, 0.0, 1.0], dtype=deck.dtype)
        return None, deck + up * sc.landing_height if hover is None else hover, None
    # the deck's velocity is the difference of its reports: none before the second
    ms = eqx.tree_at(lambda m: m.deck_prev, ms, jnp.where(k == 0, deck, ms.deck_prev))
    return touchdown_command(sc, ms, y, k, deck, hover, go)


def _command(sc, config, cs, y, u_mpc, override):
    """The L1's input added and the mission's say: ``(l1 state, u_l1, u_sat)``."""
    l1s, u_l1, u_sat, _ = l1_command(sc, config, cs.l1, y, u_mpc)
    u_l1, u_sat, _ = mission_command(sc, cs.l1, u_mpc, u_l1, u_sat, u_sat, override)
    return l1s, u_l1, u_sat


def _after(sc, config, cs, y, u_mpc, u_sat, l1s, override, nm_next, ms):
    """The controller's memory after the command went out: the L1's predictor stepped with it."""
    l1s, buf = loop_controller(sc, config).update(sc, config, l1s, y, u_sat, u_mpc, cs.buf,
                                                  cs.k * config.l1_substeps)
    l1s = freeze_l1(l1s, cs.l1, override)
    return ControllerState(nm_next, l1s, buf, cs.k + 1, ms)


def attitude_setpoint(sc: Scenario, cs: ControllerState, y, u_mpc, u_sat):
    """The setpoint a Crazyflie's firmware takes instead of four thrusts, from the plan one step
    ahead (as crazyflie_nmpc sends it): ``[roll, pitch, yaw]`` (deg, ZYX Euler angles of the
    attitude the prediction model reaches one period after ``y`` under the NMPC's command, world
    frame z up, body frame x forward, z up), ``[p, q, r]`` (deg/s, the body rates it reaches) and
    the collective thrust (N, the sum of the four rotor commands ``u_sat`` sent now), (7,)."""
    model = sc.nmpc.prediction_model
    if isinstance(model, CooperativeModel):  # its quadrotor part: the stock model off the deck
        model = QuadrotorModel()
    aug = y if model.state_dim == 13 else jnp.concatenate([y, cs.nmpc.model_states])
    nxt = model.step(aug, u_mpc, sc.model, sc.ts)
    deg = 180.0 / jnp.pi
    return jnp.concatenate([quat_to_rpy(nxt[3:7]) * deg, nxt[10:13] * deg,
                            jnp.sum(u_sat)[None]]).astype(y.dtype)


def zeros_of(shapes):
    """Arrays of zeros of a pytree of ``jax.ShapeDtypeStruct`` (to build ``ravel_pytree``'s
    unravel function of a structure without computing it)."""
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)


def _phase(ms):
    return jnp.zeros((), jnp.int32) if ms is None else ms.phase


def control_period(sc: Scenario, config: SimConfig, cs: ControllerState, y, deck, hover=None,
                   go=True):
    """One control period of the controller from its memory ``cs``, the measurement ``y`` (13,)
    and the deck's reported position ``deck`` (3,): ``(u_sat (4,), u_mpc (4,), u_l1 (4,), result,
    phase, p_ref (3,), next state)``. ``hover``, ``go``: a fleet's vehicle's point of its
    schedule and whether its turn has come, ``deck`` then its pad's position
    (:func:`quadjax.closed_loop.touchdown_command`)."""
    ms, p_ref, override = _mission(sc, cs, y, deck, hover, go)
    u_mpc, nm_next, result = loop_controller(sc, config).step(sc, config, cs, y, p_ref)
    l1s, u_l1, u_sat = _command(sc, config, cs, y, u_mpc, override)
    return (u_sat, u_mpc, u_l1, result, _phase(ms), p_ref,
            _after(sc, config, cs, y, u_mpc, u_sat, l1s, override, nm_next, ms))


def cooperative_period(sc: Scenario, config: SimConfig, cs: ControllerState, y, g):
    """One control period of the cooperative controller (the joint NMPC plans the thrusts and
    the UGV's ``[a, r]``, :func:`quadjax.cooperative.cooperative_control`) from the measurement
    ``y`` (13,) and the UGV's reported state ``g`` (4,) ``[X, Y, psi, speed]``: as
    :func:`control_period`, with the UGV's command ``w`` (2,) (in its box) appended; of a
    touchdown scenario the mission runs on the deck the UGV reports."""
    deck = jnp.stack([g[0], g[1], sc.env.ugv_position0[2]]).astype(y.dtype)
    ms, p_mission, override = _mission(sc, cs, y, deck)
    height = sc.landing_height if ms is None else p_mission[2] - deck[2]
    u_mpc, w, nm_next, result = loop_controller(sc, config).step(sc, config, cs, y, g, height)
    l1s, u_l1, u_sat = _command(sc, config, cs, y, u_mpc, override)
    p_ref = deck + jnp.array([0.0, 0.0, 1.0], dtype=y.dtype) * height
    return (u_sat, u_mpc, u_l1, result, _phase(ms), p_ref,
            _after(sc, config, cs, y, u_mpc, u_sat, l1s, override, nm_next, ms), w)


class Pending(eqx.Module):
    """What a split step's feedback phase leaves for its preparation phase: the NMPC's part
    (:meth:`quadjax.loop_controllers.LeaderFollower.feedback`), the measurement, the commands, the L1's state
    after the command, the mission's state, reference and override, and the ages (2,) of the
    measurement and of the deck's report (s; negative: none given, :func:`with_ages`)."""

    nmpc: tuple
    y: jax.Array
    u_mpc: jax.Array
    u_sat: jax.Array
    l1: object
    mission: object
    p_ref: jax.Array
    override: object
    age: jax.Array


def with_age(sc: Scenario, age) -> Scenario:
    """``sc`` whose delay-aware controller predicts over ``age`` (s, the measurement's age from
    its time stamp) instead of its ``assumed_delay`` where ``age >= 0`` (a negative age: no
    stamp, the assumption stands); ``sc`` itself for a controller that is not delay-aware."""
    if sc.assumed_delay is None:
        return sc
    return eqx.tree_at(lambda s: s.assumed_delay, sc,
                       jnp.where(age >= 0, age, sc.assumed_delay).astype(sc.assumed_delay.dtype))


def with_ages(sc: Scenario, ages) -> Scenario:
    """``sc`` told the period's ages ``ages`` (2,) (s; negative: none given): the measurement's
    (:func:`with_age`) and the deck report's, which a leader-follower NMPC leads the report by
    instead of its ``assumed_ugv_delay`` (``NMPCParams.reference_lead``) where it is >= 0."""
    sc = with_age(sc, ages[0])
    lead = sc.nmpc.reference_lead
    return eqx.tree_at(lambda s: s.nmpc.reference_lead, sc,
                       jnp.where(ages[1] >= 0, ages[1], lead).astype(lead.dtype))


def feedback_period(sc: Scenario, config: SimConfig, cs: ControllerState, y, deck,
                    ages=(-1.0, -1.0), hover=None, go=True):
    """The feedback phase of a split period (``config.rti_split``) from the memory ``cs``, the
    measurement ``y`` and the deck's report ``deck``: the command from the law the last
    preparation left, ``(u_sat, u_mpc, u_l1, phase, p_ref, Pending)``; ``ages`` (2,) as
    :func:`with_ages`'; ``hover``, ``go``: a fleet's vehicle's, as :func:`control_period`'s."""
    age = jnp.asarray(ages, y.dtype)
    sc = with_ages(sc, age)
    ms, p_ref, override = _mission(sc, cs, y, deck, hover, go)
    u_mpc, nmpc_part = loop_controller(sc, config).feedback(sc, config, cs, y)
    l1s, u_l1, u_sat = _command(sc, config, cs, y, u_mpc, override)
    return (u_sat, u_mpc, u_l1, _phase(ms), p_ref,
            Pending(nmpc_part, y, u_mpc, u_sat, l1s, ms, p_ref, override, age))


def _cooperative_feedback(sc: Scenario, config: SimConfig, cs: ControllerState, y, g,
                          ages=(-1.0, -1.0)):
    """The feedback phase of a cooperative controller's split period, from the UGV's reported
    state ``g`` (4,): ``((u_sat, u_mpc, u_l1, phase, p_ref, Pending), w)``."""
    age = jnp.asarray(ages, y.dtype)
    sc = with_ages(sc, age)
    deck = jnp.stack([g[0], g[1], sc.env.ugv_position0[2]]).astype(y.dtype)
    ms, p_mission, override = _mission(sc, cs, y, deck)
    height = sc.landing_height if ms is None else p_mission[2] - deck[2]
    u_mpc, w, nmpc_part = loop_controller(sc, config).feedback(sc, config, cs, y, g, height)
    l1s, u_l1, u_sat = _command(sc, config, cs, y, u_mpc, override)
    p_ref = deck + jnp.array([0.0, 0.0, 1.0], dtype=y.dtype) * height
    return (u_sat, u_mpc, u_l1, _phase(ms), p_ref,
            Pending(nmpc_part, y, u_mpc, u_sat, l1s, ms, p_ref, override, age)), w


def prepare_period(sc: Scenario, config: SimConfig, cs: ControllerState, p: Pending):
    """The preparation phase of a split period, after the command of :func:`feedback_period`
    went out, from the memory ``cs`` of before the period and what the feedback left ``p``:
    ``(result, next state)``. The two are :func:`control_period` (split) to round-off."""
    sc = with_ages(sc, p.age)
    nm_next, result = loop_controller(sc, config).prepare(sc, config, cs.nmpc, p.nmpc, p.p_ref)
    return result, _after(sc, config, cs, p.y, p.u_mpc, p.u_sat, p.l1, p.override, nm_next,
                          p.mission)


def check_supported(scenario: Scenario, config: SimConfig = SimConfig()) -> None:
    """A ``TypeError`` / ``ValueError`` (one line) if :class:`Controller` cannot run ``scenario``
    with ``config``: a fleet, ``l1_substeps > 1``."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"Controller: scenario is a {type(scenario).__name__}, not a Scenario "
                        f"(quadjax.scenario(name, ...))")
    if not isinstance(config, SimConfig):
        raise TypeError(f"Controller: config is a {type(config).__name__}, not a SimConfig")
    if np.ndim(scenario.x0) != 1:
        raise ValueError(f"Controller: scenario.x0 has shape {np.shape(scenario.x0)}: one "
                         f"vehicle's scenario (a fleet's controllers are not objects yet)")
    if config.l1_substeps != 1:
        raise ValueError(f"Controller: l1_substeps = {config.l1_substeps}: the object runs the "
                         f"L1 once per control period (l1_substeps = 1); between periods it "
                         f"would need measurements it is not given")


class Controller:
    """The NMPC + L1 of a scenario as an object stepped once per control period.

    Args:
      scenario: a :class:`quadjax.Scenario` (``quadjax.scenario(name, ...)``): its controller
        (``model``, ``nmpc``, ``l1``, ``ts``, ``landing_height``) is what runs; its start ``x0`` is
        the default of :meth:`reset` (and the solver's fallback).
      config: the :class:`quadjax.SimConfig` whose solver options, ``init_iters``,
        ``max_delay`` and ``rti_split`` apply (``steps`` is not used: the object runs until you
        stop calling it). With ``rti_split=True`` a period is :meth:`feedback` (the command) then
        :meth:`prepare` (the next law, after the command is sent); a loop that sleeps until the
        next measurement calls :meth:`rehearse` just before it is due.
      output: what :meth:`step` returns: ``"thrusts"`` (default, the four rotor thrusts, N) or
        ``"attitude"`` (the firmware's setpoint, :func:`attitude_setpoint`: roll, pitch, yaw
        (deg), body rates (deg/s), collective thrust (N)).

    Attributes:
      ts: the control period (s).
      law: the scenario's controller variant (:func:`quadjax.loop_controllers.loop_controller`:
        e.g. ``LeaderFollower(DelayAware(), OffsetFree())``), whose methods the compiled
        programs run, the same :func:`quadjax.simulate` runs.
      stats: per-call latencies (``"latency_s"``, a list: measurement in to command out),
        ``"feedback_s"`` / ``"prepare_s"`` (a split controller's phases), ``"calls"``,
        ``"misses"`` (calls whose compute took longer than ``ts``), ``"held"`` (measurements
        refused), ``"compile_s"``.
      last: the last step's parts as NumPy (``u_nmpc``, ``u_l1``, ``u``, ``result`` code,
        ``phase``: the touchdown mission's, ``"approach"`` for the thesis' landing; ``p_ref``,
        the reference position the NMPC tracked; ``attitude``, the firmware's setpoint).

    Raises:
      TypeError: a scenario or config of another type.
      ValueError: a scenario the object cannot run (a fleet, ``l1_substeps > 1``).
    """

    def __init__(self, scenario: Scenario, config: SimConfig = SimConfig(),
                 output: str = "thrusts"):
        check_supported(scenario, config)
        if output not in OUTPUTS:
            raise ValueError(f"Controller: output = {output!r}: one of {OUTPUTS}")
        self.output = output
        self.scenario = scenario
        self.config = fit_delay(config, scenario).resolve(
            scenario.nmpc.prediction_model, scenario.x0.dtype
        )
        self.ts = float(scenario.ts)
        self.dtype = scenario.x0.dtype
        self.law = loop_controller(scenario, self.config)
        t0 = time.perf_counter()
        # the scenario's arrays are arguments of the compiled programs (so reset(x0) and a new
        # measurement never recompile), its structure and the config their constants. The
        # arrays, the controller's memory and what a split step's feedback leaves for its
        # preparation each cross a program's boundary as one flat vector (ravel_pytree): a
        # pytree of modules costs a Python flatten on every call (0.3 ms a call measured)
        arrays, static = eqx.partition(scenario, eqx.is_array)
        cfg = self.config
        flat_arrays, unravel_arrays = ravel_pytree(arrays)

        def sc_of(flat):
            return eqx.combine(unravel_arrays(flat), static)

        def pack(sc, cs, y, u_sat, u_mpc, u_l1, result, phase, p_ref):
            # the command and its parts packed into one array: one transfer per call
            parts = [u_sat, u_mpc, u_l1, result.astype(u_sat.dtype)[None],
                     phase.astype(u_sat.dtype)[None], p_ref.astype(u_sat.dtype),
                     attitude_setpoint(sc, cs, y, u_mpc, u_sat)]
            return jnp.concatenate(parts)

        self.cooperative = coop = scenario.ugv0 is not None

        def feedback(sc, cs, y, deck, age):
            if coop:  # deck: the UGV's state; its command appended to the packed parts
                (u_sat, u_mpc, u_l1, phase, p_ref, pending), w = _cooperative_feedback(
                    sc, cfg, cs, y, deck, age)
            else:
                u_sat, u_mpc, u_l1, phase, p_ref, pending = feedback_period(sc, cfg, cs, y, deck,
                                                                            age)
            packed = pack(sc, cs, y, u_sat, u_mpc, u_l1, jnp.zeros((), jnp.int32), phase, p_ref)
            return (jnp.concatenate([packed, w.astype(y.dtype)]) if coop else packed), pending

        # a scenario of the same structure and shapes reuses the programs (another vehicle of a
        # Monte-Carlo set, another world for the same controller): they take the arrays
        key = (jax.tree.structure(scenario),
               tuple((x.shape, str(x.dtype)) for x in jax.tree.leaves(arrays)), cfg,
               tuple(jax.tree.leaves(static)))
        try:
            compiled = _COMPILED.get(key)
        except TypeError:  # an unhashable constant: compile for this object alone
            key, compiled = None, None
        y0, d0 = jnp.asarray(scenario.x0), jnp.zeros(4 if coop else 3, self.dtype)
        # the measurement's and the deck report's ages (s); negative: none given
        a0 = jnp.full(2, -1.0, self.dtype)
        if compiled is None:
            _, unravel_state = ravel_pytree(zeros_of(jax.eval_shape(
                lambda f: _init(sc_of(f), cfg), flat_arrays)))

            def init(fa):
                return ravel_pytree(_init(sc_of(fa), cfg))[0]

            init_c = jax.jit(init).lower(flat_arrays).compile()
            flat_state = init_c(flat_arrays)
            if cfg.rti_split:
                flat_pending, unravel_pending = ravel_pytree(zeros_of(jax.eval_shape(
                    lambda fa, fs: feedback(sc_of(fa), unravel_state(fs), y0, d0, a0)[1],
                    flat_arrays, flat_state)))

                def prepare(fa, fs, fp):
                    result, nxt = prepare_period(sc_of(fa), cfg, unravel_state(fs),
                                           unravel_pending(fp))
                    return result, ravel_pytree(nxt)[0]

                step_c = (jax.jit(prepare, donate_argnums=1)
                          .lower(flat_arrays, flat_state, flat_pending).compile())
            else:
                def step(fa, fs, y, deck, age):
                    sc, cs = with_ages(sc_of(fa), age), unravel_state(fs)
                    if coop:  # deck: the UGV's state; its command appended to the packed parts
                        *parts, nxt, w = cooperative_period(sc, cfg, cs, y, deck)
                        packed = jnp.concatenate([pack(sc, cs, y, *parts), w.astype(y.dtype)])
                        return packed, ravel_pytree(nxt)[0]
                    u_sat, u_mpc, u_l1, result, phase, p_ref, nxt = control_period(sc, cfg, cs, y,
                                                                                   deck)
                    return (pack(sc, cs, y, u_sat, u_mpc, u_l1, result, phase, p_ref),
                            ravel_pytree(nxt)[0])

                step_c = (
                    jax.jit(step, donate_argnums=1)  # the memory is replaced every period
                    .lower(flat_arrays, flat_state, y0, d0, a0)
                    .compile()
                )
            compiled = (init_c, step_c, unravel_state)
            if key is not None:
                _COMPILED[key] = compiled
        self._init, program, self._unravel = compiled
        self.split = cfg.rti_split
        self._arrays, self._unravel_arrays = flat_arrays, unravel_arrays
        self._step = self._prepare = self._feedback = None
        if self.split:
            self._prepare = program
            # the feedback phase's program is this object's own: the scenario's numbers are its
            # constants (folded by XLA: a quarter of the time of the same program taking them)
            unravel_state = self._unravel

            def feedback_flat(fs, y, deck, age):
                packed, pending = feedback(sc_of(flat_arrays), unravel_state(fs), y, deck, age)
                return packed, ravel_pytree(pending)[0]

            self._feedback = (jax.jit(feedback_flat)
                              .lower(self._init(flat_arrays), y0, d0, a0).compile())
        else:
            self._step = program
        self._pending = None
        self._rehearsal = None  # the last feedback's inputs, for rehearse()
        self._initial = self._init(flat_arrays)
        self._state = jnp.copy(self._initial)  # the step donates its memory
        self.stats = dict(latency_s=[], feedback_s=[], prepare_s=[], calls=0, misses=0, held=0,
                          compile_s=time.perf_counter() - t0)
        # what a call checks, read once (a scenario's attribute costs microseconds per call)
        self._n = int(scenario.plant_model.state_dim)
        self._no_ages = np.full(2, -1.0, self.dtype)
        self._out = self._last = None
        self.t = None

    def reset(self, x0=None, t0: float = 0.0) -> None:
        """Start a new run: the controller's memory from a converged solve at ``x0`` (default: the
        scenario's start; compiled, so no recompilation), the statistics cleared."""
        if x0 is None:
            self._state = jnp.copy(self._initial)
        else:
            x0 = self._measurement(x0, "reset: x0")
            if x0 is None:
                raise ValueError("Controller.reset: x0 has a NaN or an infinity")
            arrays = eqx.tree_at(lambda s: s.x0, self._unravel_arrays(self._arrays),
                                 jnp.asarray(x0))
            self._state = self._init(ravel_pytree(arrays)[0])
        self.stats.update(latency_s=[], feedback_s=[], prepare_s=[], calls=0, misses=0, held=0)
        self._out = self._last = None
        self._pending = self._rehearsal = None
        self.t = float(t0)

    def _measurement(self, x, what):
        a = np.asarray(x, dtype=self.dtype)
        n = self._n
        if a.shape != (n,):
            raise ValueError(f"Controller.{what} has shape {a.shape}, not ({n},): the measured "
                             f"state [position (3), quaternion w-x-y-z (4), velocity (3), body rates "
                             f"(3)]")
        return a if np.isfinite(a).all() else None

    def _inputs(self, x, deck, what):
        y = self._measurement(x, f"{what}: x")
        d = np.asarray(deck, dtype=self.dtype)
        if self.cooperative and d.shape != (4,):
            raise ValueError(f"Controller.{what}: ugv has shape {d.shape}, not (4,): the UGV's "
                             f"state [X, Y, psi, speed] (m, m, rad, m/s) a cooperative controller "
                             f"plans from")
        if not self.cooperative and d.shape != (3,):
            raise ValueError(f"Controller.{what}: deck has shape {d.shape}, not (3,): the "
                             f"platform centre's world position (m)")
        return (None, d) if y is None or not np.isfinite(d).all() else (y, d)

    def _unpack(self, packed):
        out = self._out = np.asarray(packed)
        self._last = None  # built when read (the call's latency does not pay for it)
        return out[17:24] if self.output == "attitude" else out[0:4]

    @property
    def last(self) -> dict | None:
        """The last step's parts as NumPy (see the class's attributes); ``None`` before the
        first step."""
        if self._last is None and self._out is not None:
            out = self._out
            self._last = dict(u=out[0:4], u_nmpc=out[4:8], u_l1=out[8:12], result=int(out[12]),
                              phase=PHASES[int(out[13])], p_ref=out[14:17],
                              attitude=out[17:24])
            if self.cooperative:
                self._last["ugv_command"] = out[24:26]
        return self._last

    def _account(self, t_start, t):
        dt = time.perf_counter() - t_start
        self.stats["latency_s"].append(dt)
        self.stats["calls"] += 1
        self.stats["misses"] += dt > self.ts
        self.t = None if t is None else float(t)

    def step(self, x, deck, t: float | None = None, age: float | None = None,
             deck_age: float | None = None) -> np.ndarray:
        """The rotor thrusts (4,) (N, after saturation) for the measured state ``x`` (13,) and the
        deck's position ``deck`` (3,) at time ``t`` (s; recorded, the step index is the object's
        own count); of a cooperative controller ``deck`` is the UGV's state (4,) ``[X, Y, psi,
        speed]`` and its command ``[a, r]`` is ``last["ugv_command"]`` (in its box; the speed to
        send a UGV is ``speed + a ts``, its yaw rate ``r``). A non-finite ``x`` or ``deck`` is
        held: the plan's input for this instant is
        returned and nothing is solved. With ``config.rti_split``: :meth:`feedback`, then
        :meth:`prepare` (a robot's loop calls the two itself, sending the command between).
        ``age``: the measurement's age (s: the time the command will act minus the measurement's
        time stamp); a delay-aware controller predicts over it instead of its ``assumed_delay``
        for this period (within ``config.max_delay`` steps); ``None``: the assumption.
        ``deck_age``: the deck report's age (s: now minus its time stamp); the leader-follower
        NMPC leads the report by it instead of its ``assumed_ugv_delay`` for this period;
        ``None``: the assumption (a cooperative controller refuses it)."""
        t_start = time.perf_counter()
        if self.split:
            u = self.feedback(x, deck, t, _account=False, age=age, deck_age=deck_age)
            self.prepare()
        else:
            y, d = self._inputs(x, deck, "step")
            if y is None:
                u = self._held()
            else:
                packed, self._state = self._step(self._arrays, self._state, y, d,
                                                 self._ages(age, deck_age))
                u = self._unpack(packed)
        self._account(t_start, t)
        return u

    def _ages(self, age, deck_age):
        """The period's ``[age, deck_age]`` (s) for the compiled programs (-1: none given)."""
        if age is None and deck_age is None:
            return self._no_ages
        if deck_age is not None and self.cooperative:
            raise ValueError("Controller: deck_age with a cooperative controller: the joint "
                             "NMPC reads the UGV's state as reported (no lead)")
        out = []
        for name, a, what in (("age", age, "a measurement's"),
                              ("deck_age", deck_age, "a deck report's")):
            v = -1.0 if a is None else float(a)
            if a is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Controller: {name} = {a!r}: {what} age is >= 0 (s)")
            out.append(v)
        return np.asarray(out, self.dtype)

    def feedback(self, x, deck, t: float | None = None, _account: bool = True,
                 age: float | None = None, deck_age: float | None = None) -> np.ndarray:
        """The feedback phase of a split real-time iteration (``SimConfig(rti_split=True)``):
        the command for the measurement from the law the last :meth:`prepare` left (a few small
        products, no solve); send it, then call :meth:`prepare`. A preparation not yet run runs
        first. Arguments and held measurements as :meth:`step`."""
        if not self.split:
            raise ValueError("Controller.feedback: this controller solves each step whole "
                             "(build it with SimConfig(rti_split=True) to split it)")
        if self._pending is not None:
            self.prepare()
        t_start = time.perf_counter()
        y, d = self._inputs(x, deck, "feedback")
        if y is None:
            u = self._held()
        else:
            ages = self._ages(age, deck_age)
            packed, self._pending = self._feedback(self._state, y, d, ages)
            u = self._unpack(packed)
            self._rehearsal = (y, d, ages)
        self.stats["feedback_s"].append(time.perf_counter() - t_start)
        if _account:
            self._account(t_start, t)
        return u

    def rehearse(self) -> None:
        """The feedback phase run once more on the last measurement, its result discarded: the
        controller's memory, plan, ``last`` and statistics are untouched, so the next
        :meth:`feedback` gives the command it would have given. A loop that sleeps between
        periods calls it just before the next measurement is due: a compiled program called
        after milliseconds idle costs several times what it costs back to back (JAX's runtime
        and the caches gone cold; docs/realtime.md, "Rehearsal"), and the rehearsal pays that
        instead of the command. A pending preparation runs first (as :meth:`feedback`'s).
        Nothing to rehearse before the first feedback or without ``rti_split``."""
        if not self.split:
            return
        if self._pending is not None:
            self.prepare()
        if self._rehearsal is None:
            return
        y, d, ages = self._rehearsal
        y, d = self._inputs(y, d, "rehearse")  # the checks as well: the feedback's whole path
        if y is not None:
            np.asarray(self._feedback(self._state, y, d, ages)[0])

    def prepare(self) -> None:
        """The preparation phase of a split real-time iteration, after the command of
        :meth:`feedback` went out: the L1's predictor stepped with it, the next state predicted,
        the real-time iteration solved from it (the next feedback law). Nothing to do without a
        pending feedback."""
        if self._pending is None:
            return
        t_start = time.perf_counter()
        result, self._state = self._prepare(self._arrays, self._state, self._pending)
        self._pending = None
        if self._out is not None:  # the preparation's solve is the step's result
            self._out = self._out.copy()
            self._out[12] = int(result)
            if self._last is not None:
                self._last["result"] = int(result)
        self.stats["prepare_s"].append(time.perf_counter() - t_start)

    def _held(self) -> np.ndarray:
        self.stats["held"] += 1
        if self.output == "attitude":
            if self.last is not None:
                return self.last["attitude"]
            thrust = float(np.sum(np.clip(np.full(4, 1.0) * float(hover_thrust(
                self.scenario.model)), *(float(np.asarray(b).min()) for b in (
                    self.scenario.model.t_min, self.scenario.model.t_max)))))
            return np.array([0.0] * 6 + [thrust])
        return self.plan_input()

    def plan_input(self) -> np.ndarray:
        """The plan's input for the coming instant (the shifted warm start's first row), within
        the controller's thrust box: what a held step applies."""
        m = self.scenario.model
        nmpc = self.state.nmpc
        u = np.asarray(nmpc.u_guess[0] if nmpc.prepared is None else nmpc.prepared.u0)[:4]
        return np.clip(u, np.asarray(m.t_min), np.asarray(m.t_max))

    @property
    def plan(self) -> np.ndarray:
        """The plan's inputs (N, 4): the last solution shifted one node (the next warm start)."""
        return np.asarray(self.state.nmpc.u_guess)

    @property
    def state(self) -> ControllerState:
        """The controller's memory (a :class:`ControllerState` of arrays)."""
        return self._unravel(self._state)

    def latency(self) -> dict:
        """Median, p99 and max of the per-call latency (s) so far (NaN before the first call)."""
        lat = np.asarray(self.stats["latency_s"])
        if lat.size == 0:
            return dict(median=math.nan, p99=math.nan, max=math.nan)
        return dict(median=float(np.median(lat)), p99=float(np.percentile(lat, 99)),
                    max=float(lat.max()))

    def __repr__(self):
        return (f"Controller(ts={self.ts}, horizon={self.config.horizon}, "
                f"calls={self.stats['calls']})")

