"""MuJoCo as a second world: the scenario's vehicle, feet and deck in another physics engine, the
controller (:class:`quadjax.Controller`) flying in it unchanged, one ``step`` per control period.

Needs the optional extra ``[mujoco]`` (``pip install 'quadjax[mujoco]'``: MuJoCo
:data:`MUJOCO_VERSION`, pinned: its contact solver's defaults decide the touchdown's numbers).

* :func:`mjcf`: the model, generated from the scenario's own numbers (never a hand-copied file):
  the plant's mass and diagonal inertia at the centre of mass on a free joint; a site per rotor
  at :func:`quadjax.params.rotor_positions` whose motor's gear is ``(0, 0, 1, 0, 0, s_i c_tau)``
  (the thrust along body z at the rotor, and (3.1.4)'s yaw torque), so the actuators' wrench is
  the torque map ``P`` (a test checks it to round-off); four sphere feet of radius
  :data:`FOOT_RADIUS` whose lowest points are the plant's :func:`quadjax.params.feet`; the deck a
  box of ``platform_half_size`` and the deck's height on a dynamic body (two slide joints and a
  hinge) that the bridge drives along the UGV's path, position and velocity, every physics step
  (a mocap body has no velocity: friction could not carry a landed vehicle; a cooperative UGV's
  path is the chords its velocity setpoints drive, :meth:`MujocoWorld.follow`); a ground plane;
  the scenario's ``friction`` on every geom (MuJoCo combines a pair by the maximum). RK4 at
  ``timestep`` (1 ms by default; at most the control period).
* :class:`MujocoWorld`: the bridge applies what MuJoCo does not model, from the scenario's numbers
  with its own code: the rotors' first-order lag (``motor_time_constant``, spin-down ratio) and
  their thrust curve limits (:func:`quadjax.plant.rotor_command`), the rotor faults
  (``rotor_gain``), ground effect (3.1.9) on positive thrust at the centre of mass's height
  above the surface below it (the deck inside its footprint, the ground elsewhere), the linear
  drag ``-C_d v`` and the wind and gust as forces at the centre of mass (the mean
  ``wind_velocity`` as ``C_d w``; a turbulent one is refused). Not applied: sensor
  noise and measurement delay (the controller is handed MuJoCo's state), nor the UGV report's
  noise and delay (it is handed the deck's true position).
* Contact is MuJoCo's own (its soft constraints at their defaults, not quadjax's spring-damper):
  where the two engines agree (before contact, a test in the slow tier) and where they differ
  (after) is the point. :func:`fly` runs a scenario in lock-step and returns a
  :class:`quadjax.Trajectory` with the outcome and touchdown record read off MuJoCo's contacts by
  the rules of :mod:`quadjax.touchdown`.
"""

from __future__ import annotations

import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from ..closed_loop import Scenario, SimConfig, Trajectory
from ..params import feet, rotor_positions
from ..plant import STATUS, rotor_command
from ..touchdown import (
    BOUNCE_CLEARANCE,
    PHASES,
    REST_RATE,
    REST_SPEED,
    REST_TIME,
    TIP_TILT_DEG,
    TouchRecord,
    deck_frame,
    mission_reference,
)

__all__ = ["MUJOCO_VERSION", "FOOT_RADIUS", "require_mujoco", "mjcf", "MujocoWorld", "fly",
           "fly_fleet", "vehicle_count"]

#: the MuJoCo release the world is built and tested with (the extra pins it)
MUJOCO_VERSION = "3.3.7"
#: m: the feet's spheres (the Crazyflie's motor mounts end in rounded feet of a few mm)
FOOT_RADIUS = 0.002
#: kg: the deck's body (driven along the path every step; heavy, so a contact barely moves it
#: within one)
DECK_MASS = 1000.0
#: yaw torque sign of each rotor in (3.1.4) (``torque_map``'s third row over ``c_tau``)
_YAW_SIGNS = (-1.0, 1.0, -1.0, 1.0)
#: N: a foot whose contact force is below this is not touching (MuJoCo's soft contacts start
#: before the surfaces meet)
_TOUCH_FORCE = 1e-6


def require_mujoco():
    """The ``mujoco`` module, or an ``ImportError`` that names the extra to install; warns when
    the installed release is not :data:`MUJOCO_VERSION`."""
    try:
        import mujoco
    except ImportError:
        raise ImportError(
            "quadjax.worlds.mujoco needs MuJoCo: pip install 'quadjax[mujoco]' "
            f"(mujoco=={MUJOCO_VERSION})"
        ) from None
    if mujoco.__version__ != MUJOCO_VERSION:
        warnings.warn(f"MuJoCo {mujoco.__version__} is installed; quadjax's MuJoCo world is "
                      f"tested with {MUJOCO_VERSION} (its contact numbers may differ)",
                      stacklevel=2)
    return mujoco


def _num(a) -> float:
    """A scenario's scalar as a float (a fleet's stacked (n,) copies of it: the first)."""
    return float(np.asarray(a).reshape(-1)[0])


def _per(a, n: int, shape=()) -> np.ndarray:
    """A scenario's leaf as NumPy (n, *shape), each vehicle's: a single vehicle's (``n = 1``) or
    a fleet's (its leading axis the vehicles), broadcast over ``shape`` (a scalar per vehicle
    to four rotors)."""
    a = np.asarray(a, float)
    a = a[None] if n == 1 else a
    a = a.reshape(a.shape + (1,) * (len(shape) - (a.ndim - 1)))
    return np.broadcast_to(a, (n, *shape)).copy()


def vehicle_count(sc: Scenario) -> int:
    """How many vehicles ``sc`` holds: 1 (``x0`` (13,)) or a fleet's ``n`` (``x0`` (n, 13),
    ``FleetScenario.vehicles``)."""
    if np.ndim(sc.x0) == 1:
        return 1
    if np.ndim(sc.x0) == 2:
        return int(np.shape(sc.x0)[0])
    raise ValueError(f"mujoco world: scenario.x0 has shape {np.shape(sc.x0)}: one vehicle (13,) "
                     "or a fleet's vehicles (n, 13)")


def _names(n: int, i: int) -> tuple[str, str, str]:
    """The body, rotor and foot name prefixes of vehicle ``i`` of ``n`` (one vehicle: ``quad``,
    ``rotor``, ``foot``; a fleet's: ``quad{i}``, ``rotor{i}_``, ``foot{i}_``)."""
    return ("quad", "rotor", "foot") if n == 1 else (f"quad{i}", f"rotor{i}_", f"foot{i}_")


def _check_timestep(sc: Scenario, timestep) -> int:
    """Physics steps per control period (an integer), or a ``ValueError`` naming timestep."""
    ts = _num(sc.ts)
    if not (isinstance(timestep, (int, float)) and math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"mujoco world: timestep = {timestep!r} violates the rule: a number > 0 "
                         "(s)")
    if timestep > ts:
        raise ValueError(f"mujoco world: timestep = {timestep} violates the rule: timestep <= the "
                         f"control period ts = {ts} s")
    n = round(ts / timestep)
    if abs(n * timestep - ts) > 1e-9 * ts:
        raise ValueError(f"mujoco world: timestep = {timestep} violates the rule: ts = {ts} s is "
                         "a whole number of timesteps")
    return n


def mjcf(sc: Scenario, timestep: float = 1e-3) -> str:
    """The MJCF (XML text) of ``sc``'s plant, feet and deck (see the module docstring); of a
    fleet's vehicles (``FleetScenario.vehicles``, ``x0`` (n, 13)) one body per vehicle, each from
    its own plant's numbers, on the one deck (the first vehicle's world: the fleet shares it).

    Args:
      sc: one :class:`quadjax.Scenario`, or a fleet's stacked vehicles.
      timestep: MuJoCo's step (s), a whole fraction of the control period ``sc.ts``.

    Raises:
      ValueError: a timestep above the control period or not a whole fraction of it; a scenario
        batched otherwise.
    """
    n = vehicle_count(sc)
    _check_timestep(sc, timestep)
    first = sc if n == 1 else jax.tree.map(lambda a: a[0], sc)
    env = first.env
    f = lambda v: repr(float(v))  # noqa: E731  (a float's shortest round-trip text)
    g = _num(first.plant.gravity)
    hx, hy = (f(v) for v in np.asarray(env.platform_half_size, float))
    h = max(_num(env.ugv_position0[2]), 1e-3)
    fr = f'friction="{f(_num(env.friction))} 0.005 0.0001"'
    bodies, motors = [], []
    for i in range(n):
        p = first.plant if n == 1 else jax.tree.map(lambda a, i=i: a[i], sc.plant)
        body, rotor, foot_name = _names(n, i)
        m, J = f(_num(p.mass)), [f(v) for v in np.asarray(p.inertia, float)]
        c_tau = _num(p.c_tau)
        rotors = np.asarray(rotor_positions(p), float)
        foot = np.asarray(feet(p), float)
        sites = "\n".join(
            f'      <site name="{rotor}{j}" pos="{f(x)} {f(y)} 0" size="0.005"/>'
            for j, (x, y) in enumerate(rotors))
        feet_xml = "\n".join(
            f'      <geom name="{foot_name}{j}" type="sphere" size="{f(FOOT_RADIUS)}" '
            f'pos="{f(x)} {f(y)} {f(z + FOOT_RADIUS)}" {fr}/>'
            for j, (x, y, z) in enumerate(foot))
        frame = "frame" if n == 1 else f"frame{i}"
        bodies.append(f"""    <body name="{body}" pos="0 0 {1 + i}">
      <freejoint name="{body}"/>
      <inertial pos="0 0 0" mass="{m}" diaginertia="{J[0]} {J[1]} {J[2]}"/>
      <geom name="{frame}" type="box" size="0.03 0.03 0.004" contype="0" conaffinity="0"/>
{sites}
{feet_xml}
    </body>""")
        motors += [f'    <motor name="{rotor}{j}" site="{rotor}{j}" gear="0 0 1 0 0 {f(s * c_tau)}"/>'
                   for j, s in enumerate(_YAW_SIGNS)]
    bodies_xml, motors_xml = "\n".join(bodies), "\n".join(motors)
    return f"""<mujoco model="quadjax">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{f(timestep)}" gravity="0 0 {f(-g)}" integrator="RK4"/>
  <worldbody>
    <geom name="ground" type="plane" size="100 100 0.1" {fr}/>
    <body name="deck" pos="0 0 0">
      <joint name="deck_x" type="slide" axis="1 0 0"/>
      <joint name="deck_y" type="slide" axis="0 1 0"/>
      <joint name="deck_yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 {f(h / 2)}" mass="{f(DECK_MASS)}" diaginertia="100 100 100"/>
      <geom name="deck" type="box" size="{hx} {hy} {f(h / 2)}" pos="0 0 {f(h / 2)}" {fr}/>
    </body>
{bodies_xml}
  </worldbody>
  <actuator>
{motors_xml}
  </actuator>
</mujoco>
"""


@jax.jit
def _deck_path(t, env):
    """The deck's ``(centre, psi, velocity, yaw rate)`` at the times ``t`` (n,)."""
    return jax.vmap(deck_frame, in_axes=(0, None))(t, env)


class MujocoWorld:
    """The scenario's world in MuJoCo, stepped one control period at a time.

    Args:
      scenario: one :class:`quadjax.Scenario`: its plant (``plant``: mass, inertia, arm,
        ``c_tau``, drag, legs, rotor lag and limits) and world (``env``: the UGV's path, the deck,
        friction, ground effect, rotor faults, wind and gust) are what MuJoCo and the bridge
        simulate; its controller is not read. Or a fleet's vehicles
        (``FleetScenario.vehicles``, ``x0`` (n, 13)): ``n`` vehicles on one deck, each with its
        own plant and faults; states (n, 13), commands (n, 4).
      timestep: MuJoCo's step (s), a whole fraction of ``scenario.ts`` (default 1 ms).

    Attributes:
      model, data: MuJoCo's ``MjModel`` / ``MjData``.
      t: the time (s).
      n: the number of vehicles.
    """

    def __init__(self, scenario: Scenario, timestep: float = 1e-3):
        mujoco = require_mujoco()
        self._mj = mujoco
        self.scenario = scenario
        self.n = n = vehicle_count(scenario)
        self.substeps = _check_timestep(scenario, timestep)
        self.timestep = float(timestep)
        self.model = mujoco.MjModel.from_xml_string(mjcf(scenario, timestep))
        self.data = mujoco.MjData(self.model)
        p, env = scenario.plant, scenario.env
        self._env = env if n == 1 else jax.tree.map(lambda a: a[0], env)  # the deck's path
        self._env0, self._block = self._env, 8192
        self._mass, self._drag = _per(p.mass, n), _per(p.drag, n)
        self._g = _per(p.gravity, n)
        self._r, self._rho = _per(p.rotor_radius, n), _per(p.rho, n)
        self._ge = _per(env.ground_effect_gain, n)
        self._gain = _per(env.rotor_gain, n, (4,))
        self._tau = _per(p.motor_time_constant, n)
        self._ratio = _per(p.motor_spin_down_ratio, n)
        self._half = np.asarray(self._env.platform_half_size, float)
        if np.any(np.asarray(env.turbulence_std) > 0):
            raise ValueError("MujocoWorld: turbulence_std > 0: the turbulence is not modelled in "
                             "the MuJoCo world (the mean wind_velocity is); fly it in quadjax's")
        # the mean wind on the airspeed drag: C_d w, a constant force
        self._wind = (_per(env.wind_force, n, (3,))
                      + self._drag[:, None] * _per(env.wind_velocity, n, (3,)))
        self._gust = (_per(env.gust_force, n, (3,)), _per(env.gust_start, n),
                      _per(env.gust_duration, n))
        body = mujoco.mjtObj.mjOBJ_BODY
        geom = mujoco.mjtObj.mjOBJ_GEOM
        names = [_names(n, i) for i in range(n)]
        self._quads = np.array([mujoco.mj_name2id(self.model, body, b) for b, _, _ in names])
        self._foot_ids = np.array([[mujoco.mj_name2id(self.model, geom, f"{ft}{j}")
                                    for j in range(4)] for _, _, ft in names])
        self._quad, self._feet = int(self._quads[0]), list(self._foot_ids[0])
        self._deck_geom = mujoco.mj_name2id(self.model, geom, "deck")
        self._ground = mujoco.mj_name2id(self.model, geom, "ground")
        # the plant's rotor limits and speed grid (quadjax.plant.rotor_command), when it has any
        # (with the defaults the command passes untouched)
        limited = (np.any(_per(p.rotor_speed_step, n) > 0)
                   or np.any(np.isfinite(_per(p.rotor_speed_min, n)))
                   or np.any(np.isfinite(_per(p.rotor_speed_max, n))))
        self._command = None
        if limited:
            self._command = jax.jit(rotor_command if n == 1 else jax.vmap(rotor_command))
        self._t_box = (_per(p.t_min, n, (4,)), _per(p.t_max, n, (4,)))
        self._path = (-1, None)
        self.reset()

    def _split(self, a, width):
        """A vehicle-wise array (n, width) from a single vehicle's (width,) or a fleet's."""
        return np.asarray(a, float).reshape(self.n, width)

    def reset(self, x0=None, t0: float = 0.0) -> None:
        """The vehicles at ``x0`` ((13,), a fleet's (n, 13); default: the scenario's start), the
        rotors at the plant's hover thrust (idle for a take-off; as
        :func:`quadjax.closed_loop.loop_init`), the deck where the UGV is at ``t0``."""
        self._mj.mj_resetData(self.model, self.data)
        x = self._split(self.scenario.x0 if x0 is None else x0, 13)
        q = np.concatenate([x[:, :3], x[:, 3:7] / np.linalg.norm(x[:, 3:7], axis=1,
                                                                  keepdims=True)], axis=1)
        self.data.qpos[3:] = q.reshape(-1)
        self.data.qvel[3:] = np.concatenate([x[:, 7:10], x[:, 10:13]], axis=1).reshape(-1)
        self.t = self._t0 = float(t0)
        self._k = 0  # timesteps since the reset
        self._j = 0  # timesteps into the current control period
        self._rotors = np.repeat((self._mass * self._g / 4.0)[:, None], 4, axis=1)
        td = self.scenario.touchdown
        if td is not None:  # a take-off starts with its rotors idle
            idle = _per(td.idle_thrust, self.n)[:, None]
            self._rotors = np.where(_per(td.takeoff, self.n)[:, None] > 0,
                                    np.repeat(idle, 4, axis=1), self._rotors)
        self._path = (-1, None)
        self._env = self._env0  # a cooperative run's chords start again from the scenario's
        self._block = 8192
        self._set_deck(*self._deck_at(0))
        self._mj.mj_forward(self.model, self.data)

    def reserve(self, periods: int) -> None:
        """Compute the deck's path for the next ``periods`` control periods now (a real-time plant
        calls it before its clock starts: the blocks computed on the way stall a period)."""
        self._deck_at(self._k, n=periods * self.substeps + 1)

    def follow(self, env):
        """The deck moves as ``env``'s UGV from the current physics step on (a cooperative UGV's
        period: its chord, :func:`quadjax.cooperative.deck_segment`, from
        :class:`quadjax.worlds.native.DrivenUGV`); the path is computed a period at a time.
        Returns the deck's ``(centre, psi, velocity, yaw rate)`` at the period's end."""
        self._env = env
        self._path = (-1, None)
        self._block = self.substeps + 1
        self._set_deck(*self._deck_at(self._k))  # its velocity from this step on
        return tuple(a[-1] for a in self._path[1])

    def compile_follow(self, env) -> None:
        """Compile what :meth:`follow` runs for a world like ``env`` now (a real-time plant
        calls it before its clock starts: a compile stalls a period)."""
        times = self._t0 + self.timestep * np.arange(self.substeps + 1)
        jax.block_until_ready(_deck_path(jnp.asarray(times), env))

    def _deck_at(self, j, n: int | None = None):
        """The deck's ``(centre, psi, velocity, yaw rate)`` ``j`` timesteps after the reset's
        time (computed by :func:`quadjax.touchdown.deck_frame` a block at a time)."""
        n = self._block if n is None else n
        start, block = self._path
        if block is None or not start <= j < start + len(block[0]) or (
                n != self._block and start + len(block[0]) < j + n):
            times = self._t0 + self.timestep * np.arange(j, j + n)
            block = tuple(np.asarray(a) for a in _deck_path(jnp.asarray(times), self._env))
            self._path = (start := j, block)
        return tuple(a[j - start] for a in block)

    def _set_deck(self, c, psi, v, r):
        self.data.qpos[0:3] = (c[0], c[1], psi)
        self.data.qvel[0:3] = (v[0], v[1], r)

    def states(self) -> np.ndarray:
        """Every vehicle's state (n, 13) in quadjax's layout: world position, unit quaternion
        w-x-y-z, world velocity, body rates (MuJoCo's free joint: world linear, body angular
        velocity)."""
        q = self.data.qpos[3:].reshape(self.n, 7)
        w = self.data.qvel[3:].reshape(self.n, 6)
        return np.concatenate([q, w], axis=1)

    def state(self) -> np.ndarray:
        """The vehicle's state (13,) (a fleet's: (n, 13), :meth:`states`)."""
        x = self.states()
        return x[0] if self.n == 1 else x

    def _over(self, xy) -> np.ndarray:
        """Whether each point of ``xy`` (m, 2) (world frame) is inside the deck's footprint, in
        the deck's frame (its heading from the hinge)."""
        c, psi = self.data.qpos[0:2], self.data.qpos[2]
        rel = np.asarray(xy, float).reshape(-1, 2) - c
        cs, sn = math.cos(psi), math.sin(psi)
        local = np.stack([cs * rel[:, 0] + sn * rel[:, 1], -sn * rel[:, 0] + cs * rel[:, 1]], 1)
        return np.all(np.abs(local) <= self._half, axis=1)

    def over_deck(self, xy) -> bool:
        """Whether the point ``xy`` (2,) (world frame) is inside the deck's footprint, in the
        deck's frame (its heading from the hinge)."""
        return bool(self._over(xy)[0])

    def _ground_effect(self, z_com, xy) -> np.ndarray:
        """The factor (n,) of (3.1.9) at each vehicle's height above the surface below it."""
        surface = np.where(self._over(xy), self._deck_top, 0.0)
        z = np.maximum(z_com - surface, 0.8 * self._r)  # (3.1.9), clamped at z / r = 0.8
        return 1.0 + self._ge * (1.0 / (1.0 - self._rho * (self._r / (4.0 * z)) ** 2) - 1.0)

    @property
    def _deck_top(self) -> float:
        return _num(self._env.ugv_position0[2])

    def _target(self, u):
        target = np.clip(self._split(u, 4), *self._t_box)
        if self._command is not None:
            plant = self.scenario.plant
            target = np.asarray(self._command(jnp.asarray(target if self.n > 1 else target[0]),
                                              plant), float).reshape(self.n, 4)
        return target

    def step(self, u, previous=None, switch: int = 0) -> np.ndarray:
        """Hold the command ``u`` (4,) (N, the controller's output; a fleet's (n, 4)) for one
        control period: ``substeps`` MuJoCo steps with the bridge's rotor lag, faults, ground
        effect, drag, wind and gust applied at each. Returns the state after it. ``previous``,
        ``switch``: the command in force before ``u`` arrived and the MuJoCo step at which it did
        (a real-time plant's; ``previous`` holds for the period's first ``switch`` steps)."""
        new = self._target(u)
        old = new if previous is None or switch <= 0 else self._target(previous)
        for j in range(self.substeps):
            self._advance(old if j < switch else new)
        return self.finish()

    def substep(self, u) -> None:
        """One MuJoCo step of the period under the command ``u`` (4,) (a real-time plant steps a
        period this way, one timestep at a time as its clock goes; :meth:`finish` ends it)."""
        if self._j >= self.substeps:
            raise ValueError(f"MujocoWorld.substep: the period's {self.substeps} steps are done; "
                             f"call finish()")
        self._advance(self._target(u))

    def _advance(self, target) -> None:
        dt = self.timestep
        tau = np.where(target < self._rotors, (self._ratio * self._tau)[:, None],
                       self._tau[:, None])
        lagged = tau > 0  # the exact first-order lag over the step, its mean applied
        tau = np.where(lagged, tau, 1.0)
        decay = np.exp(-dt / tau)
        mean = np.where(lagged, target + (self._rotors - target) * (tau / dt) * (1.0 - decay),
                        target)
        self._rotors = np.where(lagged, target + (self._rotors - target) * decay, target)
        thrust = self._gain * mean
        x = self.states()
        factor = self._ground_effect(x[:, 2], x[:, :2])[:, None]
        self.data.ctrl[:] = np.where(thrust > 0, factor * thrust, thrust).reshape(-1)
        force = -self._drag[:, None] * x[:, 7:10] + self._wind
        g_f, g_0, g_d = self._gust
        now = self.t + self._j * dt
        force = force + np.where(((g_0 <= now) & (now < g_0 + g_d))[:, None], g_f, 0.0)
        self.data.xfrc_applied[self._quads, :3] = force
        self._mj.mj_step(self.model, self.data)
        self._k += 1
        self._j += 1
        self._set_deck(*self._deck_at(self._k))  # the next step's forward pass reads it

    def finish(self) -> np.ndarray:
        """End the control period (after its ``substeps`` steps): the contacts of the state
        reached; returns the state."""
        self._mj.mj_forward(self.model, self.data)  # the contacts of the state reached
        self.t = self._t0 + self._k * self.timestep
        self._j = 0
        return self.state()

    def fleet_contacts(self):
        """Per vehicle and foot ``(on_deck, on_ground)`` contact (bools, (n, 4)) and each
        vehicle's total normal force (N, (n,))."""
        mj, d = self._mj, self.data
        on_deck, on_ground = np.zeros((self.n, 4), bool), np.zeros((self.n, 4), bool)
        total = np.zeros(self.n)
        f6 = np.zeros(6)
        where = {int(g): (i, j) for i, row in enumerate(self._foot_ids)
                 for j, g in enumerate(row)}
        for c in range(d.ncon):
            con = d.contact[c]
            pair = (con.geom1, con.geom2)
            for g in pair:
                if g not in where:
                    continue
                i, j = where[g]
                mj.mj_contactForce(self.model, d, c, f6)
                if f6[0] <= _TOUCH_FORCE:
                    continue
                total[i] += f6[0]
                if self._deck_geom in pair:
                    on_deck[i, j] = True
                elif self._ground in pair:
                    on_ground[i, j] = True
        return on_deck, on_ground, total

    def contacts(self):
        """Per foot ``(on_deck, on_ground)`` contact (bools) and the total normal force (N) of
        the first vehicle (:meth:`fleet_contacts`: every vehicle's)."""
        on_deck, on_ground, total = self.fleet_contacts()
        return on_deck[0], on_ground[0], float(total[0])


class _Outcome:
    """The touchdown rules of :mod:`quadjax.touchdown` read off MuJoCo's contacts, one control
    period at a time (NumPy)."""

    def __init__(self, crash_speed, resting=False):
        self.crash = float(crash_speed)
        self.status = STATUS.names.index("landed" if resting else "flying")
        self.event_time = math.nan
        self.first = 0.0 if resting else math.nan
        self.speed = math.nan
        self.rec = dict(vz=math.nan, vh=math.nan, tilt=math.nan, peak=0.0,
                        rest=0.0 if resting else math.nan, pad=math.nan, bounces=0,
                        airborne=False, contacts=4 if resting else 0, liftoff=math.nan)

    def update(self, t, x, deck_c, deck_v, yaw_rate, on_deck, on_ground, force, clearance):
        S = STATUS.names
        rec = self.rec
        touching = on_deck | on_ground
        any_touch = bool(touching.any())
        rel_v = x[7:10] - deck_v
        q = x[3:7]
        tilt = math.degrees(math.acos(max(-1.0, min(1.0, 1 - 2 * (q[1] ** 2 + q[2] ** 2)))))
        first = any_touch and math.isnan(self.first)
        if first:
            self.first, self.speed = t, float(np.linalg.norm(rel_v))
            rec.update(vz=-rel_v[2], vh=float(np.linalg.norm(rel_v[:2])), tilt=tilt)
        rec["peak"] = max(rec["peak"], force)
        R3 = np.array([2 * (q[1] * q[3] - q[0] * q[2]), 2 * (q[2] * q[3] + q[0] * q[1]),
                       1 - 2 * (q[1] ** 2 + q[2] ** 2)])
        rel_w = x[10:13] - R3 * yaw_rate
        at_rest = (bool(on_deck.all()) and np.linalg.norm(rel_v) < REST_SPEED
                   and np.linalg.norm(rel_w) < REST_RATE)
        rec["rest"] = (t if math.isnan(rec["rest"]) else rec["rest"]) if at_rest else math.nan
        if at_rest:
            rec["pad"] = float(np.linalg.norm(x[:2] - deck_c[:2]))
        clear = not any_touch and clearance > BOUNCE_CLEARANCE
        lifted = S[self.status] == "landed" and clear
        if lifted:
            rec["liftoff"] = t
        bounced_now = (not math.isnan(self.first)) and clear and not lifted and \
            S[self.status] != "landed"
        was_airborne = rec["airborne"]
        rec["bounces"] += int(bounced_now and not was_airborne)
        rec["airborne"] = False if any_touch else (was_airborne or bounced_now or lifted)
        rec["contacts"] = int(touching.sum())
        name = S[self.status]
        new = name
        if name in ("flying", "landed", "bounced"):
            finite = bool(np.all(np.isfinite(x)))
            rested = at_rest and t - rec["rest"] >= REST_TIME - 1e-9
            if name in ("flying", "bounced") and rested:
                new = "landed"
            if name == "flying" and bounced_now and not was_airborne:
                new = "bounced"
            if lifted:
                new = "flying"
            if name == "landed" and not bool(on_deck.all()) and any_touch and on_ground.any():
                new = "slid_off"
            if name != "landed" and on_ground.any():
                new = "missed_deck"
            if any_touch and tilt > TIP_TILT_DEG:
                new = "tipped_over"
            if first and self.speed > self.crash:
                new = "crashed"
            if not finite:
                new = "diverged"
        if new != name:
            self.status, self.event_time = S.index(new), t
        return self.status


class Record:
    """A run in a :class:`MujocoWorld`, period by period: the deck's path over ``K`` periods (its
    reported positions ``deck_reported`` (K + 1, 3), heading ``psi``, velocity ``v``, yaw rate
    ``r``) and the outcome read off MuJoCo's contacts after each period (:meth:`after`), each
    vehicle's by its own rules: the states ``xs`` and status codes ``status`` so far (a fleet's
    (n, 13) and (n,) a period)."""

    def __init__(self, world: MujocoWorld, K: int):
        from ..environment import ugv_position

        sc, n = world.scenario, world.n
        self.world, ts = world, _num(sc.ts)
        times = jnp.arange(K + 1) * ts
        # copies: a cooperative UGV's deck is written as it moves (moved)
        self.c, self.psi, self.v, self.r = (np.array(a) for a in _deck_path(times, world._env))
        self.deck_reported = np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(times,
                                                                               world._env))
        td = sc.touchdown
        resting = np.zeros(n, bool) if td is None else _per(td.takeoff, n) > 0
        crash = _per(sc.crash_speed, n)
        self.outcomes = [_Outcome(crash[i], bool(resting[i])) for i in range(n)]
        self.outcome = self.outcomes[0]
        self.xs, self.status = [world.state()], [self._codes()]
        plants = [sc.plant] if n == 1 else [jax.tree.map(lambda a, i=i: a[i], sc.plant)
                                            for i in range(n)]
        self._foot = np.stack([np.asarray(feet(p), float) for p in plants])
        self._ts = ts

    def moved(self, k: int, frame) -> None:
        """The deck at control step ``k`` is ``frame`` ``(centre, psi, velocity, yaw rate)``
        (a cooperative UGV's period ending there: what :meth:`MujocoWorld.follow` returns):
        what the outcome's rules read."""
        self.c[k], self.psi[k], self.v[k], self.r[k] = frame

    def _codes(self):
        codes = [o.status for o in self.outcomes]
        return codes[0] if self.world.n == 1 else np.array(codes, np.int32)

    def after(self, k: int) -> np.ndarray:
        """Read the world after period ``k``: its state (returned) and the outcome's rules."""
        world, c = self.world, self.c
        x = world.states()
        on_deck, on_ground, force = world.fleet_contacts()
        over = world._over(x[:, :2])
        for i, outcome in enumerate(self.outcomes):
            R = world.data.xmat[world._quads[i]].reshape(3, 3)  # MuJoCo's own, of the state
            low = x[i, 2] + (self._foot[i] @ R.T)[:, 2].min()
            clearance = low - (c[k + 1][2] if over[i] else 0.0)
            outcome.update((k + 1) * self._ts, x[i], c[k + 1], self.v[k + 1], self.r[k + 1],
                           on_deck[i], on_ground[i], float(force[i]), clearance)
        self.xs.append(world.state())
        self.status.append(self._codes())
        return self.xs[-1]

    def touch(self):
        """The run's :class:`quadjax.touchdown.TouchRecord` (``None`` without a touchdown; a
        fleet's: each field (n,))."""
        if self.world.scenario.touchdown is None:
            return None
        records = [_touch_record(o) for o in self.outcomes]
        if self.world.n == 1:
            return records[0]
        return jax.tree.map(lambda *a: np.stack(a), *records)


def _touch_record(outcome: _Outcome) -> TouchRecord:
    rec = outcome.rec
    return TouchRecord(
        first_contact=np.asarray(outcome.first), liftoff=np.asarray(rec["liftoff"]),
        touchdown_vertical_speed=np.asarray(rec["vz"]),
        touchdown_horizontal_speed=np.asarray(rec["vh"]),
        touchdown_tilt_deg=np.asarray(rec["tilt"]), peak_force=np.asarray(rec["peak"]),
        rest_since=np.asarray(rec["rest"]), pad_error=np.asarray(rec["pad"]),
        bounces=np.asarray(rec["bounces"], np.int32), airborne=np.asarray(rec["airborne"]),
        contacts=np.asarray(rec["contacts"], np.int32))


def fly(scenario: Scenario, config: SimConfig = SimConfig(), timestep: float = 1e-3,
        controller=None, progress=None) -> Trajectory:
    """Fly ``scenario`` in MuJoCo in lock-step: each control period the controller
    (:class:`quadjax.Controller` of the scenario, compiled once; or ``controller``) is handed
    MuJoCo's state and the deck's position, and MuJoCo steps the period under its command.

    Returns a :class:`quadjax.Trajectory` (NumPy; ``config.steps`` periods) whose status, touchdown
    speed, event time and (of a touchdown scenario) ``touch`` record come from MuJoCo's contacts;
    ``x_measured`` is the state the controller was handed. ``progress``: ``None`` or ``k ->
    None`` called every period.
    """
    from ..controller import Controller

    world = MujocoWorld(scenario, timestep)
    ctl = Controller(scenario, config) if controller is None else controller
    ctl.reset()
    K, ts = config.steps, _num(scenario.ts)
    run = Record(world, K)
    deck_reported = run.deck_reported
    x = world.state()
    us, u_mpc, u_l1, phase, refs = [], [], [], [], []
    for k in range(K):
        u = ctl.step(x, deck_reported[k], k * ts)
        us.append(u)
        last = ctl.last or {}
        u_mpc.append(last.get("u_nmpc", u))
        u_l1.append(last.get("u_l1", np.zeros(4)))
        refs.append(last.get("p_ref", deck_reported[k] + np.array([0.0, 0.0, 1.0])
                             * _num(scenario.landing_height)))
        phase.append(PHASES.index(last.get("phase", "approach")))
        world.step(u)
        x = run.after(k)
        if progress is not None:
            progress(k)
    # the reference the controller tracked, and at the end the one it would track next
    end = deck_reported[K] + np.array([0.0, 0.0, 1.0]) * _num(scenario.landing_height)
    ms = getattr(ctl.state, "mission", None)
    if ms is not None:
        end = np.asarray(mission_reference(ms, K * ts, jnp.asarray(deck_reported[K]),
                                           scenario.landing_height, scenario.model,
                                           scenario.touchdown))
    return Trajectory(
        t=np.arange(K + 1) * ts, x=np.array(run.xs), p_ref=np.array([*refs, end]),
        u_nmpc=np.array(u_mpc), u_l1=np.array(u_l1), u_applied=np.array(us),
        thrust=np.array(us), solver_result=np.zeros(K, np.int32),
        status=np.array(run.status, np.int32), touchdown_speed=np.asarray(run.outcome.speed),
        event_time=np.asarray(run.outcome.event_time), x_measured=np.array(run.xs[:-1]),
        touch=run.touch(),
        phase=np.array(phase, np.int32) if scenario.touchdown is not None else None,
    )


def fly_fleet(fl, config: SimConfig = SimConfig(), timestep: float = 1e-3, controller=None,
              progress=None) -> Trajectory:
    """Fly a fleet (:func:`quadjax.fleet`) in MuJoCo in lock-step: its vehicles are bodies of
    one MuJoCo model on one deck (they touch each other, the deck and the ground as MuJoCo
    computes), each with the bridge's rotor lag, faults, ground effect, drag and wind of its own
    plant; each control period the fleet's controllers (:class:`quadjax.fleets.FleetController`,
    compiled once; or ``controller``) are handed MuJoCo's states (n, 13) and the deck's
    position, and MuJoCo steps the period under their commands.

    Returns every vehicle's :class:`quadjax.Trajectory` stacked on the vehicle axis (as
    :func:`quadjax.simulate_fleet`: ``tr.x`` (n, K + 1, 13); NumPy), its status, touchdown
    record and event times read off MuJoCo's contacts by :mod:`quadjax.touchdown`'s rules;
    :func:`quadjax.fleet_metrics` reads it. The vehicles do not collide by distance here (MuJoCo's
    contacts are the collision).
    """
    from ..fleets import FleetController, final_references, vehicle_targets

    world = MujocoWorld(fl.vehicles, timestep)
    ctl = FleetController(fl, config) if controller is None else controller
    ctl.reset()
    K, ts, n = config.steps, _num(fl.vehicles.ts), fl.size
    run = Record(world, K)
    x = world.states()
    us, u_mpc, u_l1, phase, refs = [], [], [], [], []
    for k in range(K):
        u = ctl.step(x, run.deck_reported[k], k * ts)
        last = ctl.last
        us.append(u)
        u_mpc.append(last["u_nmpc"])
        u_l1.append(last["u_l1"])
        refs.append(last["p_ref"])
        phase.append(last["phase"])
        world.step(u)
        run.after(k)
        x = world.states()
        if progress is not None:
            progress(k)
    T = K * ts
    end = vehicle_targets(fl, T)
    if fl.contact:
        end = final_references(fl, ctl.state.mission, T, end)
    xs = np.array(run.xs).reshape(K + 1, n, 13)
    status = np.array(run.status, np.int32).reshape(K + 1, n)
    by_vehicle = lambda a: np.swapaxes(np.asarray(a), 0, 1)  # noqa: E731
    outcomes = run.outcomes
    return Trajectory(
        t=np.tile(np.arange(K + 1) * ts, (n, 1)), x=by_vehicle(xs),
        p_ref=by_vehicle(np.concatenate([np.array(refs), np.asarray(end)[None]])),
        u_nmpc=by_vehicle(u_mpc), u_l1=by_vehicle(u_l1), u_applied=by_vehicle(us),
        thrust=by_vehicle(us), solver_result=np.zeros((n, K), np.int32),
        status=by_vehicle(status), touchdown_speed=np.array([o.speed for o in outcomes]),
        event_time=np.array([o.event_time for o in outcomes]), x_measured=by_vehicle(xs[:-1]),
        touch=run.touch(),
        phase=by_vehicle(np.array(phase, np.int32)) if fl.contact else None,
    )
