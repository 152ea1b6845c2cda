"""quadjax's own plant as a world stepped one control period at a time, outside ``simulate``.

:class:`PlantWorld` runs the stage functions :func:`quadjax.simulate` runs for the plant
(:func:`quadjax.closed_loop.plant_substep`: the rotors' lag and faults, ground effect, drag, wind,
the feet's contact; :func:`quadjax.environment.measured_state`: the sensor noise), compiled once,
with NumPy in and out: the plant of a real-time loop (:mod:`quadjax.realtime`), where the
controller is another process and its command arrives part way through a period. Held for a
whole period from its instant, the command gives ``simulate``'s plant to the bit.

What it leaves to the loop around it: the measurement delay (``env.measurement_delay``), which
the real-time plant (:func:`quadjax.realtime.runner.plant_loop`) applies to what it sends; the
transport's and the computation's delays come on top, measured, not simulated.

Of a cooperative scenario (``scenario(name, cooperative=True)``) the world drives the UGV too: it
holds the UGV's velocity setpoint (what a ``geometry_msgs/msg/Twist`` on ``/ugv/cmd_vel`` says:
the speed and the yaw rate, :meth:`PlantWorld.command_ugv`) as a UGV's velocity servo would, one
period's response: each period the acceleration ``(speed setpoint - speed) / ts`` within the UGV's
box, integrated by the cooperative UGV's plant (:func:`quadjax.cooperative.ugv_plant_step`: its
drivetrain lag and top speed), the deck moving over the period's chord
(:func:`quadjax.cooperative.deck_segment`) as in :func:`quadjax.simulate`. Its deck report is the
UGV's state with the UGV's sensor noise (:func:`quadjax.environment.measured_ugv`).
"""

from __future__ import annotations

import math
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from ..closed_loop import Scenario, SimConfig, fit_contact, plant_init, plant_substep
from ..cooperative import deck_segment, ugv_plant_init, ugv_plant_step
from ..environment import measured_state, measured_ugv, ugv_position
from ..plant import STATUS, status_codes
from ..touchdown import deck_frame
from .ugv import UGVDriving

__all__ = ["PlantWorld", "DrivenUGV", "ugv_period", "report_deck"]

#: the compiled (period, start, deck) programs by scenario structure, shapes and substeps
_COMPILED: dict = {}


def _period(sc: Scenario, env, substeps: int, x, flight, rotors, u_prev, u_new, switch, k):
    """Control period ``k`` in the world ``env`` (the scenario's, or of a cooperative UGV the
    period's chord): ``substeps`` plant steps, the first ``switch`` under ``u_prev``, the rest
    under ``u_new`` (both within the plant's thrust box), then the measurement of step ``k + 1``.
    Returns ``(x, flight, rotors, packed)``, ``packed`` the state (13,), measurement (13,), last
    thrust (4,) and status code (1,) in one array."""
    dtype = x.dtype
    dt = sc.ts / substeps
    flight = eqx.tree_at(lambda f: f.t, flight, k * sc.ts)

    def body(carry, j):
        x, flight, rotors, _ = carry
        u = jnp.clip(jnp.where(j < switch, u_prev, u_new), sc.plant.t_min, sc.plant.t_max)
        return plant_substep(sc, env, x, flight, rotors, u, dt), None

    (x, flight, rotors, thrust), _ = jax.lax.scan(
        body, (x, flight, rotors, jnp.zeros(4, dtype)), jnp.arange(substeps))
    # what the loop reads each period, one array (one transfer): state, measurement, thrust, status
    packed = jnp.concatenate([x, measured_state(x, k + 1, env), thrust,
                              status_codes(flight.status).astype(dtype)[None]])
    return x, flight, rotors, packed


def _substep(sc: Scenario, env, substeps: int, x, flight, rotors, u, j, k):
    """Plant step ``j`` of control period ``k`` under ``u`` (within the plant's thrust box): one
    step of :func:`_period`'s scan. Returns ``(x, flight, rotors, thrust)``."""
    flight = eqx.tree_at(lambda f: f.t, flight, jnp.where(j == 0, k * sc.ts, flight.t))
    u = jnp.clip(u, sc.plant.t_min, sc.plant.t_max)
    return plant_substep(sc, env, x, flight, rotors, u, sc.ts / substeps)


def _finish(env, x, flight, thrust, k):
    """The end of period ``k``: :func:`_period`'s ``packed``."""
    return jnp.concatenate([x, measured_state(x, k + 1, env), thrust,
                            status_codes(flight.status).astype(x.dtype)[None]])


def ugv_period(sc: Scenario, gp, setpoint, k):
    """A cooperative UGV's period ``k`` under its velocity setpoint ``[speed, yaw rate]``: the
    servo's acceleration ``(speed - s) / ts`` and the yaw rate, boxed as the joint NMPC's command
    is (:meth:`quadjax.cooperative.UGVModel.input_bounds`), integrated from ``gp`` (5,) (a
    non-finite result keeps ``gp``, as :func:`quadjax.closed_loop.cooperative_step`). Returns
    ``(gp_next, w, env of the period's chord, the report of step k + 1)``."""
    ugv = sc.nmpc.prediction_model.ugv
    lo, hi = ugv.input_bounds()
    w = jnp.clip(jnp.stack([(setpoint[0] - gp[3]) / sc.ts, setpoint[1]]).astype(gp.dtype), lo, hi)
    gp_next = ugv_plant_step(gp, w, sc.ts, sc.env, ugv)
    gp_next = jnp.where(jnp.all(jnp.isfinite(gp_next)), gp_next, gp)
    env = deck_segment(sc.env, gp[:4], gp_next[:4], k * sc.ts, sc.ts)
    return gp_next, w, env, measured_ugv(gp_next[:4], k + 1, sc.env)


def report_deck(sc: Scenario, g, w_prev=None):
    """A cooperative UGV's report ``g`` (4,) ``[X, Y, psi, s]`` as a deck's ``(position (3,),
    heading, velocity (3,), yaw rate)`` (NumPy; the position the platform centre at its top
    surface), its yaw rate the command in force ``w_prev`` (2,) (``None`` before the first: 0)."""
    r = float(w_prev[1]) if w_prev is not None else 0.0
    z = float(np.asarray(sc.env.ugv_position0)[2])
    c, s_ = math.cos(float(g[2])), math.sin(float(g[2]))
    return (np.array([g[0], g[1], z]), float(g[2]), np.array([g[3] * c, g[3] * s_, 0.0]), r)


class DrivenUGV:
    """A cooperative UGV driven by velocity setpoints period by period: the servo and plant of
    :func:`ugv_period`, the record of its states, commands and reports. :class:`PlantWorld`
    drives its UGV with one, and so does the MuJoCo world (which moves its deck along the
    period's chord, :meth:`quadjax.worlds.mujoco.MujocoWorld.follow`).

    Args:
      scenario: a cooperative scenario.
      period: the compiled period ``(gp, setpoint, k) -> (gp, w, world, report)`` (default:
        :func:`ugv_period` with the scenario's numbers as its constants; ``world`` is what
        :meth:`drive` returns: :class:`PlantWorld`'s own program gives it as a flat vector).

    Attributes:
      ugv: the UGV plant's states so far ((5,) each: ``[X, Y, psi, s, a]``).
      ugv_commands: the boxed ``[a, r]`` of each period driven.
      setpoint: the velocity setpoint in force ``[speed, yaw rate]``.
    """

    def __init__(self, scenario: Scenario, period=None):
        if scenario.ugv0 is None:
            raise ValueError("DrivenUGV: the scenario has no cooperative UGV "
                             "(scenario(name, cooperative=True))")
        self.scenario = scenario
        # the scenario's numbers are the program's constants: a call passes three small arrays
        # (a real-time plant calls it every period; a scenario's flatten costs 0.3 ms)
        self._period = period or jax.jit(lambda gp, sp, k: ugv_period(scenario, gp, sp, k))
        self._report0 = np.asarray(measured_ugv(jnp.asarray(scenario.ugv0), 0, scenario.env))
        self.reset()
        self._period(self._gp, self.setpoint, np.int32(0))  # compiled now

    def reset(self) -> None:
        """The UGV at the scenario's start, cruising at its speed until the first command."""
        g0 = jnp.asarray(self.scenario.ugv0)
        self._gp = ugv_plant_init(g0)
        self.setpoint = np.array([float(g0[3]), 0.0], np.dtype(g0.dtype))
        self.ugv = [np.asarray(self._gp)]
        self.ugv_commands = []
        self._reports = [self._report0]

    def command(self, speed: float, yaw_rate: float) -> None:
        """The velocity setpoint from the next period on (a ``Twist``'s ``linear.x``,
        ``angular.z``)."""
        self.setpoint = np.array([speed, yaw_rate], self.setpoint.dtype)

    def drive(self, k: int):
        """Period ``k``: the UGV stepped under the setpoint in force; returns the period's world
        (:class:`quadjax.Environment` whose deck moves along the period's chord,
        :func:`quadjax.cooperative.deck_segment`; as ``period`` gives it)."""
        self._gp, w, env, report = self._period(self._gp, self.setpoint, np.int32(k))
        self.ugv.append(np.asarray(self._gp))
        self.ugv_commands.append(np.asarray(w))
        self._reports.append(np.asarray(report))
        return env

    def report(self, k: int) -> np.ndarray:
        """The UGV's report of step ``k`` (4,): its state with its sensor noise."""
        return self._reports[k]

    def deck(self, k: int):
        """The deck as the report of step ``k`` says (:func:`report_deck`)."""
        return report_deck(self.scenario, self._reports[k],
                           self.ugv_commands[k - 1] if k > 0 else None)


def _deck(sc: Scenario, t):
    """The deck's reported position (:func:`quadjax.environment.ugv_position`), heading,
    velocity and yaw rate at ``t``."""
    _, psi, v, r = deck_frame(t, sc.env)
    return ugv_position(t, sc.env), psi, v, r


class PlantWorld(UGVDriving):
    """The scenario's world in quadjax's plant, stepped one control period at a time.

    Args:
      scenario: one :class:`quadjax.Scenario`: its plant (``plant``, ``plant_model``) and world
        (``env``) are simulated; its controller is not read.
      config: a :class:`quadjax.SimConfig` whose ``plant_substeps`` (x ``l1_substeps``) is the
        number of plant steps a period (raised to the touchdown's contact step,
        :func:`quadjax.closed_loop.fit_contact`).

    Attributes:
      substeps: plant steps a control period.
      k: control periods since the reset.
      cooperative: the world drives a cooperative UGV (:meth:`command_ugv`); then ``ugv`` is the
        UGV plant's states (``[X, Y, psi, s, a]``, one a period and the start) and
        ``ugv_commands`` the boxed ``[a, r]`` each period applied.
    """

    def __init__(self, scenario: Scenario, config: SimConfig = SimConfig()):
        if np.ndim(scenario.x0) != 1:
            raise ValueError(f"PlantWorld: scenario.x0 has shape {np.shape(scenario.x0)}: one "
                             f"vehicle's scenario")
        config = fit_contact(config, scenario)
        self.scenario = scenario
        self.substeps = int(config.plant_substeps * config.l1_substeps)
        self.ts = float(scenario.ts)
        arrays, static = eqx.partition(scenario, eqx.is_array)
        self._arrays = arrays
        n = self.substeps
        self.cooperative = scenario.ugv0 is not None
        env_arrays, env_static = eqx.partition(scenario.env, eqx.is_array)

        key = (jax.tree.structure(scenario),
               tuple((a.shape, str(a.dtype)) for a in jax.tree.leaves(arrays)), n,
               tuple(jax.tree.leaves(static)))
        try:
            programs = _COMPILED.get(key)
        except TypeError:  # an unhashable constant: compile for this object alone
            key, programs = None, None
        if programs is None:
            _, unravel_env = ravel_pytree(env_arrays)

            def period(arrays, fe, *args):  # fe: the period's world, a flat vector
                return _period(eqx.combine(arrays, static),
                               eqx.combine(unravel_env(fe), env_static), n, *args)

            def start(arrays):
                sc = eqx.combine(arrays, static)
                flight, rotors = plant_init(sc)
                return (flight, rotors, measured_state(sc.x0, 0, sc.env),
                        status_codes(flight.status))

            def deck(arrays, t):
                return _deck(eqx.combine(arrays, static), t)

            def ugv(arrays, gp, setpoint, k):
                gp, w, env, report = ugv_period(eqx.combine(arrays, static), gp, setpoint, k)
                return gp, w, ravel_pytree(eqx.filter(env, eqx.is_array))[0], report

            # the sub-step programs take the scenario and the plant's state as flat vectors (a
            # real-time plant calls them every millisecond: a pytree's flatten costs 0.1 ms)
            flat0, unravel_arrays = ravel_pytree(arrays)
            flight0, rotors0 = plant_init(scenario)
            _, unravel_state = ravel_pytree((scenario.x0, flight0, rotors0,
                                             jnp.zeros(4, scenario.x0.dtype)))

            def one(fa, fe, fs, u, j, k):
                sc = eqx.combine(unravel_arrays(fa), static)
                env = eqx.combine(unravel_env(fe), env_static)
                x, flight, rotors, _ = unravel_state(fs)
                return ravel_pytree(_substep(sc, env, n, x, flight, rotors, u, j, k))[0]

            def finish(fe, fs, k):
                env = eqx.combine(unravel_env(fe), env_static)
                x, flight, _, thrust = unravel_state(fs)
                return _finish(env, x, flight, thrust, k)

            programs = (jax.jit(period), jax.jit(start), jax.jit(deck), jax.jit(one),
                        jax.jit(finish), unravel_state, jax.jit(ugv))
            if key is not None:
                _COMPILED[key] = programs
        (self._period, self._start, self._deck, self._one, self._finish,
         self._unravel_state, self._ugv) = programs
        self._flat_arrays = ravel_pytree(arrays)[0]
        self._flat_env0 = ravel_pytree(env_arrays)[0]
        if self.cooperative:  # its programs compiled now, not in the first period
            self._driven = DrivenUGV(scenario, partial(self._ugv, arrays))
        self._decks = None
        self.reset()
        # compiled now, not in the first period
        self._period(arrays, self._flat_env0, self._x, self._flight, self._rotors, self._rotors,
                     self._rotors, np.int32(0), np.int32(0))
        fs = ravel_pytree((self._x, self._flight, self._rotors, self._rotors))[0]
        fs = self._one(self._flat_arrays, self._flat_env0, fs, self._rotors, np.int32(0),
                       np.int32(0))
        self._finish(self._flat_env0, fs, np.int32(0))
        self.deck(0)

    def reset(self) -> None:
        """The plant at the scenario's start (as :func:`quadjax.closed_loop.loop_init`)."""
        self._x = jnp.asarray(self.scenario.x0)
        self._flight, self._rotors, y, status = self._start(self._arrays)
        self._y = np.asarray(y)
        self.k = 0
        self._j = 0
        self.xs = [np.asarray(self._x)]
        self.status = [int(status)]
        self.thrust = []
        if self.cooperative:  # cruising at its start's speed until the first command
            self._driven.reset()
        self._flat_env = self._flat_env0

    def state(self) -> np.ndarray:
        """The true state (13,)."""
        return self.xs[-1]

    def measurement(self) -> np.ndarray:
        """What the vehicle's sensors report now (13,): the state with the scenario's noise."""
        return self._y

    def _drive(self) -> None:
        """The period's UGV (cooperative): its step under the setpoint in force, the period's
        world (the deck's chord, a flat vector) and the report of the next step."""
        if self.cooperative:
            self._flat_env = self._driven.drive(self.k)

    def reserve(self, periods: int) -> None:
        """Compute the deck at the control instants ``0 ... periods`` now, in one call (a
        real-time plant reads it every period; a cooperative UGV's deck is its own record)."""
        if self.cooperative:
            return
        t = jnp.arange(periods + 1, dtype=self._x.dtype) * self.ts
        p, psi, v, r = jax.vmap(self._deck, in_axes=(None, 0))(self._arrays, t)
        self._decks = (np.asarray(p), np.asarray(psi), np.asarray(v), np.asarray(r))

    def deck(self, k: int):
        """The deck at control step ``k``: ``(position (3,), heading, velocity (3,), yaw rate)``,
        NumPy (the position as the UGV reports it: the platform centre at its top surface). Of a
        cooperative UGV: its report of step ``k`` (``k`` at most the periods run), the state
        ``[X, Y, psi, s]`` with its sensor noise, its yaw rate the command in force then."""
        if self.cooperative:
            return self._driven.deck(k)
        if self._decks is not None and k < len(self._decks[0]):
            p, psi, v, r = (a[k] for a in self._decks)
            return p, float(psi), v, float(r)
        p, psi, v, r = self._deck(self._arrays, jnp.asarray(k * self.ts, self._x.dtype))
        return np.asarray(p), float(psi), np.asarray(v), float(r)

    def step(self, u, previous=None, switch: int = 0) -> np.ndarray:
        """Hold the command ``u`` (4,) (N) for one control period; ``previous`` held for its first
        ``switch`` plant steps (the command in force until ``u`` arrived). Returns the state."""
        dtype = np.dtype(self._x.dtype)
        u = np.asarray(u, dtype)
        prev = u if previous is None else np.asarray(previous, dtype)
        self._drive()
        self._x, self._flight, self._rotors, packed = self._period(
            self._arrays, self._flat_env, self._x, self._flight, self._rotors, prev, u,
            np.int32(min(max(int(switch), 0), self.substeps)), np.int32(self.k))
        self.k += 1
        return self._record(packed)

    def substep(self, u) -> None:
        """One plant step of the period under the command ``u`` (4,) (a real-time plant steps a
        period this way, one step at a time as its clock goes; :meth:`finish` ends it). The same
        arithmetic as :meth:`step`, in other compiled programs (equal to round-off)."""
        if self._j >= self.substeps:
            raise ValueError(f"PlantWorld.substep: the period's {self.substeps} steps are done; "
                             f"call finish()")
        if self._j == 0:
            self._drive()
            self._flat = ravel_pytree((self._x, self._flight, self._rotors,
                                       jnp.zeros(4, self._x.dtype)))[0]
        self._flat = self._one(self._flat_arrays, self._flat_env, self._flat,
                               np.asarray(u, np.dtype(self._x.dtype)), np.int32(self._j),
                               np.int32(self.k))
        self._j += 1

    def finish(self) -> np.ndarray:
        """End the control period after its :meth:`substep` calls; returns the state."""
        packed = np.asarray(self._finish(self._flat_env, self._flat, np.int32(self.k)))
        self._x, self._flight, self._rotors, _ = self._unravel_state(self._flat)
        self._j = 0
        self.k += 1
        return self._record(packed)

    def _record(self, packed) -> np.ndarray:
        """Keep a period's state, measurement, thrust and status (``_finish``'s packing)."""
        packed = np.asarray(packed)
        self.xs.append(packed[:13])
        self._y = packed[13:26]
        self.thrust.append(packed[26:30])
        self.status.append(int(packed[30]))
        return packed[:13]

    @property
    def flight(self):
        """The plant's :class:`quadjax.plant.Flight` record (status, touchdown speed, event time,
        touchdown record)."""
        return self._flight

    @property
    def diverged(self) -> bool:
        return self.status[-1] == int(STATUS.diverged)
