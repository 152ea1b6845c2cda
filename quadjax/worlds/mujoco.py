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
  (a mocap body has no velocity: friction could not carry a landed vehicle); a ground plane;
  the scenario's ``friction`` on every geom (MuJoCo combines a pair by the maximum). RK4 at
  ``timestep`` (1 ms by default; at most the control period).
* :class:`MujocoWorld`: the bridge applies what MuJoCo does not model, from the scenario's numbers
  with its own code: the rotors' first-order lag (``motor_time_constant``, spin-down ratio) and
  their thrust curve limits (:func:`quadjax.plant.rotor_command`), the rotor faults
  (``rotor_gain``), ground effect (3.1.9) on positive thrust at the centre of mass's height
  above the surface below it (the deck inside its footprint, the ground elsewhere), the linear
  drag ``-C_d v`` and the wind and gust as forces at the centre of mass. Not applied: sensor
  noise and measurement delay (the controller is handed MuJoCo's state).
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

__all__ = ["MUJOCO_VERSION", "FOOT_RADIUS", "require_mujoco", "mjcf", "MujocoWorld", "fly"]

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
    return float(np.asarray(a))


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
    """The MJCF (XML text) of ``sc``'s plant, feet and deck (see the module docstring).

    Args:
      sc: one :class:`quadjax.Scenario` (no batch axis).
      timestep: MuJoCo's step (s), a whole fraction of the control period ``sc.ts``.

    Raises:
      ValueError: a timestep above the control period or not a whole fraction of it; a batched
        scenario.
    """
    if np.ndim(sc.x0) != 1:
        raise ValueError(f"mujoco world: scenario.x0 has shape {np.shape(sc.x0)}: one vehicle")
    _check_timestep(sc, timestep)
    p, env = sc.plant, sc.env
    f = lambda v: repr(float(v))  # noqa: E731  (a float's shortest round-trip text)
    m, J = f(_num(p.mass)), [f(v) for v in np.asarray(p.inertia, float)]
    g, c_tau = _num(p.gravity), _num(p.c_tau)
    rotors = np.asarray(rotor_positions(p), float)
    foot = np.asarray(feet(p), float)
    hx, hy = (f(v) for v in np.asarray(env.platform_half_size, float))
    h = max(_num(env.ugv_position0[2]), 1e-3)
    fr = f'friction="{f(_num(env.friction))} 0.005 0.0001"'
    sites = "\n".join(
        f'      <site name="rotor{i}" pos="{f(x)} {f(y)} 0" size="0.005"/>'
        for i, (x, y) in enumerate(rotors))
    feet_xml = "\n".join(
        f'      <geom name="foot{i}" type="sphere" size="{f(FOOT_RADIUS)}" '
        f'pos="{f(x)} {f(y)} {f(z + FOOT_RADIUS)}" {fr}/>'
        for i, (x, y, z) in enumerate(foot))
    motors = "\n".join(
        f'    <motor name="rotor{i}" site="rotor{i}" gear="0 0 1 0 0 {f(s * c_tau)}"/>'
        for i, s in enumerate(_YAW_SIGNS))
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
    <body name="quad" pos="0 0 1">
      <freejoint name="quad"/>
      <inertial pos="0 0 0" mass="{m}" diaginertia="{J[0]} {J[1]} {J[2]}"/>
      <geom name="frame" type="box" size="0.03 0.03 0.004" contype="0" conaffinity="0"/>
{sites}
{feet_xml}
    </body>
  </worldbody>
  <actuator>
{motors}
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
        simulate; its controller is not read.
      timestep: MuJoCo's step (s), a whole fraction of ``scenario.ts`` (default 1 ms).

    Attributes:
      model, data: MuJoCo's ``MjModel`` / ``MjData``.
      t: the time (s).
    """

    def __init__(self, scenario: Scenario, timestep: float = 1e-3):
        mujoco = require_mujoco()
        self._mj = mujoco
        self.scenario = scenario
        self.substeps = _check_timestep(scenario, timestep)
        self.timestep = float(timestep)
        self.model = mujoco.MjModel.from_xml_string(mjcf(scenario, timestep))
        self.data = mujoco.MjData(self.model)
        p, env = scenario.plant, scenario.env
        self._mass = _num(p.mass)
        self._drag = _num(p.drag)
        self._r, self._rho = _num(p.rotor_radius), _num(p.rho)
        self._ge = _num(env.ground_effect_gain)
        self._gain = np.asarray(env.rotor_gain, float)
        self._tau = _num(p.motor_time_constant)
        self._ratio = _num(p.motor_spin_down_ratio)
        self._half = np.asarray(env.platform_half_size, float)
        self._wind = np.asarray(env.wind_force, float)
        self._gust = (np.asarray(env.gust_force, float), _num(env.gust_start),
                      _num(env.gust_duration))
        self._quad = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "quad")
        self._feet = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"foot{i}")
                      for i in range(4)]
        self._deck_geom = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "deck")
        self._ground = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
        # the plant's rotor limits and speed grid (quadjax.plant.rotor_command), when it has any
        # (with the defaults the command passes untouched)
        limited = (_num(p.rotor_speed_step) > 0 or math.isfinite(_num(p.rotor_speed_min))
                   or math.isfinite(_num(p.rotor_speed_max)))
        self._command = jax.jit(rotor_command) if limited else None
        self._t_box = (np.asarray(p.t_min, float), np.asarray(p.t_max, float))
        self._path = (-1, None)
        self.reset()

    def reset(self, x0=None, t0: float = 0.0) -> None:
        """The vehicle at ``x0`` (13,) (default: the scenario's start), the rotors at the plant's
        hover thrust (idle for a take-off; as :func:`quadjax.closed_loop.loop_init`), the deck
        where the UGV is at ``t0``."""
        self._mj.mj_resetData(self.model, self.data)
        x = np.asarray(self.scenario.x0 if x0 is None else x0, float)
        self.data.qpos[3:10] = np.concatenate([x[:3], x[3:7] / np.linalg.norm(x[3:7])])
        self.data.qvel[3:9] = np.concatenate([x[7:10], x[10:13]])
        self.t = self._t0 = float(t0)
        self._k = 0  # timesteps since the reset
        self._j = 0  # timesteps into the current control period
        self._rotors = np.full(4, self._mass * _num(self.scenario.plant.gravity) / 4.0)
        td = self.scenario.touchdown
        if td is not None and _num(td.takeoff) > 0:  # a take-off starts with its rotors idle
            self._rotors = np.full(4, _num(td.idle_thrust))
        self._path = (-1, None)
        self._set_deck(*self._deck_at(0))
        self._mj.mj_forward(self.model, self.data)

    def reserve(self, periods: int) -> None:
        """Compute the deck's path for the next ``periods`` control periods now (a real-time plant
        calls it before its clock starts: the blocks computed on the way stall a period)."""
        self._deck_at(self._k, n=periods * self.substeps + 1)

    def _deck_at(self, j, n: int = 8192):
        """The deck's ``(centre, psi, velocity, yaw rate)`` ``j`` timesteps after the reset's
        time (computed by :func:`quadjax.touchdown.deck_frame` a block at a time)."""
        start, block = self._path
        if block is None or not start <= j < start + len(block[0]) or (
                n != 8192 and start + len(block[0]) < j + n):
            times = self._t0 + self.timestep * np.arange(j, j + n)
            block = tuple(np.asarray(a) for a in _deck_path(jnp.asarray(times),
                                                             self.scenario.env))
            self._path = (start := j, block)
        return tuple(a[j - start] for a in block)

    def _set_deck(self, c, psi, v, r):
        self.data.qpos[0:3] = (c[0], c[1], psi)
        self.data.qvel[0:3] = (v[0], v[1], r)

    def state(self) -> np.ndarray:
        """The vehicle's state (13,) in quadjax's layout: world position, unit quaternion w-x-y-z,
        world velocity, body rates (MuJoCo's free joint: world linear, body angular velocity)."""
        q = self.data.qpos[3:10]
        w = self.data.qvel[3:9]
        return np.concatenate([q[:3], q[3:7], w[:3], w[3:6]])

    def over_deck(self, xy) -> bool:
        """Whether the point ``xy`` (2,) (world frame) is inside the deck's footprint, in the
        deck's frame (its heading from the hinge)."""
        c, psi = self.data.qpos[0:2], self.data.qpos[2]
        rel = np.asarray(xy) - c
        local = np.array([math.cos(psi) * rel[0] + math.sin(psi) * rel[1],
                          -math.sin(psi) * rel[0] + math.cos(psi) * rel[1]])
        return bool(np.all(np.abs(local) <= self._half))

    def _ground_effect(self, z_com, xy) -> float:
        surface = self._deck_top if self.over_deck(xy) else 0.0
        z = max(z_com - surface, 0.8 * self._r)  # (3.1.9), clamped at z / r = 0.8
        return 1.0 + self._ge * (1.0 / (1.0 - self._rho * (self._r / (4.0 * z)) ** 2) - 1.0)

    @property
    def _deck_top(self) -> float:
        return float(np.asarray(self.scenario.env.ugv_position0[2]))

    def _target(self, u):
        target = np.clip(np.asarray(u, float), *self._t_box)
        if self._command is not None:
            target = np.asarray(self._command(jnp.asarray(target), self.scenario.plant), float)
        return target

    def step(self, u, previous=None, switch: int = 0) -> np.ndarray:
        """Hold the command ``u`` (4,) (N, the controller's output) for one control period:
        ``substeps`` MuJoCo steps with the bridge's rotor lag, faults, ground effect, drag, wind
        and gust applied at each. Returns the state after it. ``previous``, ``switch``: the
        command in force before ``u`` arrived and the MuJoCo step at which it did (a real-time
        plant's; ``previous`` holds for the period's first ``switch`` steps)."""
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
        if self._tau > 0:  # the exact first-order lag over the step, its mean applied
            tau = np.where(target < self._rotors, self._ratio * self._tau, self._tau)
            decay = np.exp(-dt / tau)
            mean = target + (self._rotors - target) * (tau / dt) * (1.0 - decay)
            self._rotors = target + (self._rotors - target) * decay
        else:
            mean = self._rotors = target
        thrust = self._gain * mean
        pos = self.data.qpos[3:6]
        factor = self._ground_effect(pos[2], pos[:2])
        self.data.ctrl[:] = np.where(thrust > 0, factor * thrust, thrust)
        force = -self._drag * self.data.qvel[3:6] + self._wind
        g_f, g_0, g_d = self._gust
        if g_0 <= self.t + self._j * dt < g_0 + g_d:
            force = force + g_f
        self.data.xfrc_applied[self._quad, :3] = force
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

    def contacts(self):
        """Per foot ``(on_deck, on_ground)`` contact (bools) and the total normal force (N)."""
        mj, d = self._mj, self.data
        on_deck, on_ground = np.zeros(4, bool), np.zeros(4, bool)
        total = 0.0
        f6 = np.zeros(6)
        for i in range(d.ncon):
            con = d.contact[i]
            pair = (con.geom1, con.geom2)
            for k, fg in enumerate(self._feet):
                if fg in pair:
                    mj.mj_contactForce(self.model, d, i, f6)
                    if f6[0] <= _TOUCH_FORCE:
                        continue
                    total += f6[0]
                    if self._deck_geom in pair:
                        on_deck[k] = True
                    elif self._ground in pair:
                        on_ground[k] = True
        return on_deck, on_ground, total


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
    ``r``) and the outcome read off MuJoCo's contacts after each period (:meth:`after`): the states
    ``xs`` and status codes ``status`` so far."""

    def __init__(self, world: MujocoWorld, K: int):
        from ..environment import ugv_position

        sc = world.scenario
        self.world, ts = world, _num(sc.ts)
        times = jnp.arange(K + 1) * ts
        self.c, self.psi, self.v, self.r = (np.asarray(a) for a in _deck_path(times, sc.env))
        self.deck_reported = np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(times, sc.env))
        resting = sc.touchdown is not None and _num(sc.touchdown.takeoff) > 0
        self.outcome = _Outcome(sc.crash_speed, resting)
        self.xs, self.status = [world.state()], [self.outcome.status]
        self._foot = np.asarray(feet(sc.plant), float)
        self._ts = ts

    def after(self, k: int) -> np.ndarray:
        """Read the world after period ``k``: its state (returned) and the outcome's rules."""
        world, c = self.world, self.c
        x = world.state()
        on_deck, on_ground, force = world.contacts()
        R = world.data.xmat[world._quad].reshape(3, 3)  # MuJoCo's own, of the state reached
        low = x[2] + (self._foot @ R.T)[:, 2].min()
        clearance = low - (c[k + 1][2] if world.over_deck(x[:2]) else 0.0)
        self.outcome.update((k + 1) * self._ts, x, c[k + 1], self.v[k + 1], self.r[k + 1],
                            on_deck, on_ground, force, clearance)
        self.xs.append(x)
        self.status.append(self.outcome.status)
        return x

    def touch(self):
        """The run's :class:`quadjax.touchdown.TouchRecord` (``None`` without a touchdown)."""
        if self.world.scenario.touchdown is None:
            return None
        outcome = self.outcome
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
