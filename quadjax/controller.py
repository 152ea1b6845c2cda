"""The closed loop's controller as an object, called once per control period from a robot's loop.

``ctl = quadjax.Controller(scenario)`` compiles everything before it returns (ahead-of-time
lowering of one step, the initial converged solve done); ``u = ctl.step(x, deck, t)`` takes the
measured state (13,) in the documented layout (world position, unit quaternion w-x-y-z, world
velocity, body rates), the deck's position (3,) as the UGV reports it (the platform centre at its
top surface, :func:`quadjax.environment.ugv_position`) and the time (s), and returns the four rotor
thrusts (N, NumPy, after the controller's saturation): the NMPC's real-time iteration plus the L1's
input, exactly as :func:`quadjax.simulate` computes them (the same stage functions of
:mod:`quadjax.closed_loop`: :func:`~quadjax.closed_loop.control_step`,
:func:`~quadjax.closed_loop.l1_command`, :func:`~quadjax.closed_loop.l1_update`).

What the object never does: read the plant. The scenario's plant, world and start are the
simulation's; the controller reads its own model (``scenario.model``, ``scenario.nmpc``,
``scenario.l1``), the measurement and the deck it is handed. A measurement of the wrong shape is a
``ValueError``; one with a NaN or an infinity is held (never passed to the solver): the plan's
input for the instant is applied and the sample counted (``ctl.stats["held"]``).

Variants that run through it: L1 on or off, the lag-aware NMPC and L1, the delay-aware controller
(its command memory is the controller's), the offset-free NMPC, state constraints, the touchdown
mission (``scenario(name, mission="touchdown")``: it descends, settles and idles its rotors on
the deck from the measurements and the deck's reports alone). Not yet: the
cooperative controller (it commands the UGV too), fleets, and L1 samples between control instants
(``l1_substeps > 1``): each is refused with a line saying so.
"""

from __future__ import annotations

import math
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import (
    LoopState,
    Scenario,
    SimConfig,
    VehicleState,
    control_step,
    fit_delay,
    freeze_l1,
    l1_command,
    l1_update,
    loop_init,
    mission_command,
    touchdown_command,
)
from .touchdown import PHASES

__all__ = ["Controller", "ControllerState", "check_supported"]

#: the compiled (init, step) programs by scenario structure, array shapes and config
_COMPILED: dict = {}


class ControllerState(eqx.Module):
    """What the controller carries between periods: the NMPC's memory, the L1's state, the
    delay-aware controller's command memory (the loop's ``VehicleState.buf``; its measurement
    slots are the world's and unused here), the control step's index ``k`` and, of a touchdown
    scenario, the mission's memory (:class:`quadjax.touchdown.MissionState`; ``None``
    otherwise)."""

    nmpc: object
    l1: object
    buf: object
    k: jax.Array
    mission: object = None


def _init(sc: Scenario, config: SimConfig) -> ControllerState:
    s = loop_init(sc, config)
    v = s.vehicle
    return ControllerState(s.nmpc, v.l1, v.buf, jnp.zeros((), jnp.int32), s.mission)


def _step(sc: Scenario, config: SimConfig, cs: ControllerState, y, deck):
    """One control period: ``(u_sat (4,), u_mpc (4,), u_l1 (4,), result, phase, p_ref (3,), next
    state)``."""
    k = cs.k
    ms, override = cs.mission, None
    if ms is not None:
        # the deck's velocity is the difference of its reports: none before the second
        ms = eqx.tree_at(lambda m: m.deck_prev, ms, jnp.where(k == 0, deck, ms.deck_prev))
        ms, p_ref, override = touchdown_command(sc, ms, y, k, deck)
    else:
        p_ref = deck + jnp.array([0.0, 0.0, 1.0], dtype=deck.dtype) * sc.landing_height
    # the loop's own state at the control instant, less the plant (the controller never reads it)
    v = VehicleState(x=y, l1=cs.l1, flight=None, rotors=None, y=y, buf=cs.buf)
    u_mpc, nm_next, result = control_step(sc, config, LoopState(v, cs.nmpc), k, p_ref)
    i = k * config.l1_substeps
    l1s, u_l1, u_sat, _ = l1_command(sc, config, cs.l1, y, u_mpc)
    u_l1, u_sat, _ = mission_command(sc, cs.l1, u_mpc, u_l1, u_sat, u_sat, override)
    l1s, buf = l1_update(sc, config, l1s, y, u_sat, u_mpc, cs.buf, i)
    l1s = freeze_l1(l1s, cs.l1, override)
    phase = jnp.zeros((), jnp.int32) if ms is None else ms.phase
    return (u_sat, u_mpc, u_l1, result, phase, p_ref,
            ControllerState(nm_next, l1s, buf, k + 1, ms))


def check_supported(scenario: Scenario, config: SimConfig = SimConfig()) -> None:
    """A ``TypeError`` / ``ValueError`` (one line) if :class:`Controller` cannot run ``scenario``
    with ``config``: a cooperative scenario, a fleet, ``l1_substeps > 1``."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"Controller: scenario is a {type(scenario).__name__}, not a Scenario "
                        f"(quadjax.scenario(name, ...))")
    if not isinstance(config, SimConfig):
        raise TypeError(f"Controller: config is a {type(config).__name__}, not a SimConfig")
    if np.ndim(scenario.x0) != 1:
        raise ValueError(f"Controller: scenario.x0 has shape {np.shape(scenario.x0)}: one "
                         f"vehicle's scenario (a fleet's controllers are not objects yet)")
    if scenario.ugv0 is not None:
        raise ValueError("Controller: a cooperative scenario (the NMPC also commands the UGV) "
                         "is not supported yet; run it with quadjax.simulate")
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
      config: the :class:`quadjax.SimConfig` whose solver options, ``init_iters`` and
        ``max_delay`` apply (``steps`` is not used: the object runs until you stop calling it).

    Attributes:
      ts: the control period (s).
      stats: per-call latencies (``"latency_s"``, a list), ``"calls"``, ``"misses"`` (calls whose
        compute took longer than ``ts``), ``"held"`` (measurements refused), ``"compile_s"``.
      last: the last step's parts as NumPy (``u_nmpc``, ``u_l1``, ``u``, ``result`` code,
        ``phase``: the touchdown mission's, ``"approach"`` for the thesis' landing; ``p_ref``,
        the reference position the NMPC tracked).

    Raises:
      TypeError: a scenario or config of another type.
      ValueError: a scenario the object cannot run (cooperative, a fleet, ``l1_substeps > 1``).
    """

    def __init__(self, scenario: Scenario, config: SimConfig = SimConfig()):
        check_supported(scenario, config)
        self.scenario = scenario
        self.config = fit_delay(config, scenario.env.measurement_delay).resolve(
            scenario.nmpc.prediction_model, scenario.x0.dtype
        )
        self.ts = float(scenario.ts)
        self.dtype = scenario.x0.dtype
        t0 = time.perf_counter()
        # the scenario's arrays are arguments of the two compiled programs (so reset(x0) and a
        # new measurement never recompile), its structure and the config their constants
        arrays, static = eqx.partition(scenario, eqx.is_array)
        cfg = self.config
        self._arrays = arrays

        def init(arrays):
            return _init(eqx.combine(arrays, static), cfg)

        def step(arrays, cs, y, deck):
            # the command and its parts packed into one array: one transfer per call
            u_sat, u_mpc, u_l1, result, phase, p_ref, nxt = _step(eqx.combine(arrays, static),
                                                                  cfg, cs, y, deck)
            parts = [u_sat, u_mpc, u_l1, result.astype(u_sat.dtype)[None],
                     phase.astype(u_sat.dtype)[None], p_ref.astype(u_sat.dtype)]
            return jnp.concatenate(parts), nxt

        # a scenario of the same structure and shapes reuses the programs (another vehicle of a
        # Monte-Carlo set, another world for the same controller): they take the arrays
        key = (jax.tree.structure(scenario),
               tuple((x.shape, str(x.dtype)) for x in jax.tree.leaves(arrays)), cfg,
               tuple(jax.tree.leaves(static)))
        try:
            compiled = _COMPILED.get(key)
        except TypeError:  # an unhashable constant: compile for this object alone
            key, compiled = None, None
        if compiled is None:
            init_c = jax.jit(init).lower(arrays).compile()
            state = init_c(arrays)
            step_c = (
                jax.jit(step, donate_argnums=1)  # the memory is replaced every period
                .lower(arrays, state, jnp.asarray(scenario.x0), jnp.zeros(3, self.dtype))
                .compile()
            )
            compiled = (init_c, step_c)
            if key is not None:
                _COMPILED[key] = compiled
        self._init, self._step = compiled
        self._state = self._init(arrays)
        self._initial = self._state
        self._state = jax.tree.map(jnp.copy, self._initial)  # the step donates its memory
        self.stats = dict(latency_s=[], calls=0, misses=0, held=0,
                          compile_s=time.perf_counter() - t0)
        self.last = None
        self.t = None

    def reset(self, x0=None, t0: float = 0.0) -> None:
        """Start a new run: the controller's memory from a converged solve at ``x0`` (default: the
        scenario's start; compiled, so no recompilation), the statistics cleared."""
        if x0 is None:
            self._state = jax.tree.map(jnp.copy, self._initial)
        else:
            x0 = self._measurement(x0, "reset: x0")
            if x0 is None:
                raise ValueError("Controller.reset: x0 has a NaN or an infinity")
            self._state = self._init(eqx.tree_at(lambda s: s.x0, self._arrays, jnp.asarray(x0)))
        self.stats.update(latency_s=[], calls=0, misses=0, held=0)
        self.last = None
        self.t = float(t0)

    def _measurement(self, x, what):
        a = np.asarray(x, dtype=self.dtype)
        n = self.scenario.plant_model.state_dim
        if a.shape != (n,):
            raise ValueError(f"Controller.{what} has shape {a.shape}, not ({n},): the measured "
                             f"state [position (3), quaternion w-x-y-z (4), velocity (3), body rates "
                             f"(3)]")
        return a if np.all(np.isfinite(a)) else None

    def step(self, x, deck, t: float | None = None) -> np.ndarray:
        """The rotor thrusts (4,) (N, after saturation) for the measured state ``x`` (13,) and the
        deck's position ``deck`` (3,) at time ``t`` (s; recorded, the step index is the object's
        own count). A non-finite ``x`` or ``deck`` is held: the plan's input for this instant is
        returned and nothing is solved."""
        t_start = time.perf_counter()
        y = self._measurement(x, "step: x")
        d = np.asarray(deck, dtype=self.dtype)
        if d.shape != (3,):
            raise ValueError(f"Controller.step: deck has shape {d.shape}, not (3,): the platform "
                             f"centre's world position (m)")
        if y is None or not np.all(np.isfinite(d)):
            self.stats["held"] += 1
            u = self.plan_input()
        else:
            packed, self._state = self._step(self._arrays, self._state, y, d)
            out = np.asarray(packed)
            u = out[0:4]
            self.last = dict(u=u, u_nmpc=out[4:8], u_l1=out[8:12], result=int(out[12]),
                             phase=PHASES[int(out[13])], p_ref=out[14:17])
        dt = time.perf_counter() - t_start
        self.stats["latency_s"].append(dt)
        self.stats["calls"] += 1
        self.stats["misses"] += dt > self.ts
        self.t = None if t is None else float(t)
        return u

    def plan_input(self) -> np.ndarray:
        """The plan's input for the coming instant (the shifted warm start's first row), within
        the controller's thrust box: what a held step applies."""
        m = self.scenario.model
        u = np.asarray(self._state.nmpc.u_guess[0])
        return np.clip(u, np.asarray(m.t_min), np.asarray(m.t_max))

    @property
    def plan(self) -> np.ndarray:
        """The plan's inputs (N, 4): the last solution shifted one node (the next warm start)."""
        return np.asarray(self._state.nmpc.u_guess)

    @property
    def state(self) -> ControllerState:
        """The controller's memory (a pytree of arrays)."""
        return self._state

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

