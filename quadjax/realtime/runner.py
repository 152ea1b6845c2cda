"""The plant and the controller as two loops exchanging ROS 2 messages, against a clock.

The plant's loop (:func:`plant_loop`) owns the world (quadjax's plant,
:class:`quadjax.worlds.native.PlantWorld`, or MuJoCo, :class:`quadjax.worlds.mujoco.MujocoWorld`).
Each control period ``k`` it publishes the vehicle's measured state (``/cf1/odom``) and the deck's
report (``/ugv/odom``) at the period's tick and integrates the period so that the command stamped
``k`` (``/cf1/rotor_thrust``) takes over from the first physics step after it arrived, the
command in force until then before: computation and transport delay act on the plant as they
would on a robot's. MuJoCo's world is stepped as its clock goes, one physics step at each step's
time (a step and its Python bridge cost about 0.15 ms); quadjax's plant integrates its period in
one compiled program (0.5-1 ms; 0.4 ms a physics step as separate calls) once the command arrived
or :data:`MARGIN_S` before the next tick. The controller's loop (:func:`controller_loop`) waits
for a state, calls :class:`quadjax.Controller` and publishes the command.

Clocks:

- ``"realtime"``: the plant's ticks are a wall clock's (``time.perf_counter``, Linux'
  ``CLOCK_MONOTONIC``, one clock for every process of the machine). A command that has not
  arrived before the period's last physics step (MuJoCo) or :data:`MARGIN_S` before the next tick
  (quadjax's plant) is *missed*: the period runs on the command in force, and the command, when
  it comes, takes over then (*late*; quadjax's plant: from the start of the period it arrives in).
  A newer measurement waiting when the controller is ready supersedes an older one (the older is
  *skipped*).
- ``"lockstep"``: the plant waits for each command (simulated time, as fast as both go): with
  quadjax's plant the run is :func:`quadjax.simulate`'s, to round-off (the tests).

Every step's times are logged (:data:`TIMES`) on the clock both processes share, and
:func:`timing_summary` reads latencies, misses and stalls off them.
"""

from __future__ import annotations

import collections
import contextlib
import gc
import math
import os
import queue as queue_mod
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from ..worlds.ugv import UGVDriving
from . import messages as msg
from .transport import SINGLE, bus, connect

__all__ = ["RunSpec", "TIMES", "plant_loop", "controller_loop", "run", "launch", "replay",
           "trajectory", "timing_summary", "MARGIN_S", "announce_ready"]

#: the part of a period quadjax's plant keeps for its own integration (s): a command later than
#: ``ts - MARGIN_S`` after its tick is missed for the period
MARGIN_S = 2e-3
_DIVERGED = 3  # quadjax.plant.STATUS.names.index("diverged"), checked by the tests
#: per step times (s, ``time.perf_counter``): the scheduled tick, the state sent (plant), received
#: (controller), the computation's start and end, the command sent (controller) and received
#: (plant), the plant's period done
TIMES = ("tick", "state_sent", "state_received", "compute_start", "compute_end", "command_sent",
         "command_received", "period_end")


@dataclass(frozen=True)
class RunSpec:
    """What both processes build their side from (picklable).

    Attributes:
      scenario, mission, overrides: ``quadjax.scenario(scenario, mission=mission, **overrides)``.
      steps: control periods to run; horizon: the NMPC's.
      plant: ``"quadjax"`` or ``"mujoco"``; timestep: the physics step of either world (s; the
        plant applies a command from the first step after it arrived).
      clock: ``"realtime"`` or ``"lockstep"``.
      rti_split: the controller's real-time iteration split (``SimConfig.rti_split``): the
        command from the prepared feedback law, the next law prepared after it is sent.
      cache: JAX's compilation cache directory (``None``: none).
      answer_timeout: how long a lock-step plant waits for a command (s).
      dispatch: ``"sync"``: the controller's process runs JAX's CPU programs on its own thread
        (``jax_cpu_enable_async_dispatch`` off: no hand-over to a worker thread and back in
        each call); ``"async"``: JAX's default. A side run as a thread (transport ``"local"``)
        keeps the parent's setting.
      rehearse_lead: on the real-time clock, how long before the next state is due a split
        controller rehearses its feedback phase (``Controller.rehearse``; s; 0: never).
    """

    scenario: str
    mission: str = "hover_above"
    overrides: dict = field(default_factory=dict)
    steps: int = 1000
    horizon: int = 100
    plant: str = "quadjax"
    timestep: float = 1e-3
    clock: str = "realtime"
    rti_split: bool = True
    cache: str | None = None
    answer_timeout: float = 60.0
    dispatch: str = "sync"
    rehearse_lead: float = 0.0

    def __post_init__(self):
        if self.dispatch not in ("sync", "async"):
            raise ValueError(f"RunSpec.dispatch: 'sync' or 'async', not {self.dispatch!r}")
        if not 0 <= self.rehearse_lead < 1:
            raise ValueError(f"RunSpec.rehearse_lead = {self.rehearse_lead!r}: 0 <= lead < 1 s")

    def build(self):
        """``(scenario, SimConfig)`` of the run (float64)."""
        import jax

        jax.config.update("jax_enable_x64", True)
        if self.cache:
            jax.config.update("jax_compilation_cache_dir", self.cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        from ..closed_loop import SimConfig
        from ..scenarios import scenario

        sc = scenario(self.scenario, mission=self.mission, **self.overrides)
        substeps = max(1, round(float(sc.ts) / self.timestep))
        return sc, SimConfig(steps=self.steps, horizon=self.horizon, plant_substeps=substeps,
                             rti_split=self.rti_split)


def report_delay(scenario) -> int:
    """The periods by which the scenario's UGV report lags (``Environment.ugv_delay``)."""
    return int(round(float(np.asarray(scenario.env.ugv_delay))))


def measurement_delay(scenario) -> int:
    """The periods by which the vehicle's measurement reaches the controller late
    (``Environment.measurement_delay``, as :func:`quadjax.simulate` delays it); with a jittered
    delay (``delay_jitter``) the least of them."""
    return int(round(float(np.asarray(scenario.env.measurement_delay))))


def delay_jitter(scenario) -> int:
    """The periods by which the measurement's delay varies (``Environment.delay_jitter``)."""
    return int(round(float(np.max(np.asarray(scenario.env.delay_jitter)))))


class _MeasurementLine:
    """The measurement delay of :func:`quadjax.simulate` (``measurement_delay``,
    ``delay_jitter``): fed period ``k``'s measurement, it gives the one sent, the newest that
    has arrived (a fixed delay: of ``delay`` periods ago; jittered: each measurement late by
    its own draw, :func:`quadjax.environment.arrival_delay`; the start's state before the
    first), and its stamp (s): the measurement's time, and while the start's state is sent, 0 s
    plus the period's index in nanoseconds, so that the plant tells their answers apart
    (:class:`_PeriodOfStamp`)."""

    def __init__(self, scenario, ts: float):
        self.delay = measurement_delay(scenario)
        self.jitter = delay_jitter(scenario)
        self.ts = ts
        self._x0 = np.asarray(scenario.x0, float)
        self._ys = []
        self._arrival = None
        if self.jitter:
            import jax

            from ..environment import arrival_delay

            env = scenario.env
            self._late = jax.jit(jax.vmap(lambda i: arrival_delay(i, self.delay, self.jitter,
                                                                  env)))
            self._arrival = np.zeros(0, np.int32)
            self._more(1024)  # the draws of the first periods now, not in the loop

    def _more(self, n: int) -> None:
        """The arrival delays of the measurements 0 ... n - 1 (drawn in blocks)."""
        m = len(self._arrival)
        if n > m:
            self._arrival = np.concatenate([self._arrival, np.asarray(
                self._late(np.arange(m, max(n, 2 * m), dtype=np.int32)))])

    def age(self, k: int) -> int:
        """The age (periods) of the newest measurement arrived at period ``k``."""
        if not self.jitter:
            return self.delay
        self._more(k + 1)
        ages = np.arange(self.delay + self.jitter + 1)
        i = k - ages
        arrived = (i < 0) | (ages >= self._arrival[np.maximum(i, 0)])
        return int(np.argmax(arrived))

    def __call__(self, y, k: int):
        self._ys.append(np.asarray(y))
        i = k - self.age(k)
        if i == k:
            return self._ys[k], k * self.ts
        return (self._ys[i] if i >= 0 else self._x0), (i * self.ts if i > 0 else k * 1e-9)


class _PeriodOfStamp:
    """The plant's period a command answers, from the stamp it carries (the answered state's,
    :class:`_MeasurementLine`): the latest period whose state carried that stamp. A jittered
    delay may send one measurement in two periods; an answer to the first that arrives after
    the second went out then counts as the second's (the accounting of late and missed
    commands can be off by that one; the command applied is the newest either way)."""

    def __init__(self):
        self._period: dict = {}

    def sent(self, stamp: float, k: int) -> None:
        self._period[round(stamp * 1e9)] = k

    def __call__(self, t: float) -> int:
        return self._period.get(round(t * 1e9), -1)


def sleep_until(t: float) -> None:
    left = t - time.perf_counter()
    if left > 1e-3:
        time.sleep(left - 5e-4)
    while time.perf_counter() < t:
        pass


class _MujocoPlant(UGVDriving):
    """A :class:`quadjax.worlds.mujoco.MujocoWorld` with the run's record, as the plant loop
    reads a world; ``paced``: stepped one physics step at a time as the clock goes (a MuJoCo step
    and its Python bridge cost about 0.15 ms, a whole period after the command up to 5 ms). Of a
    cooperative scenario it drives the UGV from its ``Twist`` setpoints
    (:class:`quadjax.worlds.native.DrivenUGV`, the servo and plant of quadjax's world), MuJoCo's
    deck following each period's chord (:meth:`MujocoWorld.follow`)."""

    paced = True

    def __init__(self, sc, steps, timestep):
        from ..worlds.mujoco import MujocoWorld, Record

        self.world = MujocoWorld(sc, timestep)
        self.scenario = sc
        self.world.reserve(steps + 1)
        self.substeps = self.world.substeps
        self.ts = float(sc.ts)
        self._record = Record(self.world, steps)
        self.thrust = []
        self.cooperative = sc.ugv0 is not None
        if self.cooperative:
            from ..worlds.native import DrivenUGV

            self._driven = DrivenUGV(sc)
            self.world.compile_follow(self._driven.drive(0))  # before the clock starts
            self._driven.reset()
        self._k, self._sub = 0, 0  # the period, its physics steps done

    def measurement(self):
        return self.world.state()

    def deck(self, k):
        if self.cooperative:  # the UGV's own report, with its sensor noise
            return self._driven.deck(k)
        r = self._record
        return r.deck_reported[k], float(r.psi[k]), r.v[k], float(r.r[k])

    def _drive(self):
        """The period's start: a cooperative UGV stepped under its setpoint, the deck set on
        the period's chord."""
        if self.cooperative:
            self._record.moved(self._k + 1, self.world.follow(self._driven.drive(self._k)))
        self._k += 1

    def step(self, u, previous=None, switch=0):
        self._drive()
        self.world.step(u, previous, switch)
        self.thrust.append(np.asarray(u, float))
        return self._record.after(len(self._record.xs) - 1)

    def substep(self, u):
        if self._sub == 0:
            self._drive()
        self._sub += 1
        self.world.substep(u)
        self._last = u

    def finish(self):
        self.world.finish()
        self._sub = 0
        self.thrust.append(np.asarray(self._last, float))
        return self._record.after(len(self._record.xs) - 1)

    @property
    def xs(self):
        return self._record.xs

    @property
    def status(self):
        return self._record.status

    def outcome(self):
        o = self._record.outcome
        return dict(touchdown_speed=float(o.speed), event_time=float(o.event_time),
                    touch=self._record.touch())


def native_outcome(world):
    import jax

    f = world.flight
    return dict(touchdown_speed=float(f.touchdown_speed), event_time=float(f.event_time),
                touch=None if f.touch is None else jax.tree.map(np.asarray, f.touch))


def make_world(spec: RunSpec, sc, config):
    """The plant's world of ``spec`` (``"quadjax"``: :class:`quadjax.worlds.native.PlantWorld`;
    ``"mujoco"``: MuJoCo)."""
    if spec.plant == "mujoco":
        return _MujocoPlant(sc, spec.steps, spec.timestep)
    from ..worlds.native import PlantWorld

    w = PlantWorld(sc, config)
    w.reserve(spec.steps)
    w.outcome = lambda: native_outcome(w)
    return w


def plant_loop(world, end, steps: int, ts: float, clock: str, start: float,
               initial_command, answer_timeout: float = 60.0) -> dict:
    """Run ``steps`` control periods of ``world`` over the transport end ``end``; ``start``: the
    first tick (``time.perf_counter``). Returns the log: :data:`TIMES`' plant entries (arrays
    (steps,)), ``switch`` (the physics step each command took over), ``missed`` / ``late``
    (bools), ``previous`` / ``applied`` (the step of the command in force at the period's start
    and end, -1 the initial one), ``changes`` (m, 3) (period, physics step, command's step) of
    each change of the command in force (real time) and the world's record (``xs``, ``status``,
    ``thrust``, the outcome)."""
    nan = np.full(steps, np.nan)
    log = dict(tick=nan.copy(), state_sent=nan.copy(), command_received=nan.copy(),
               period_end=nan.copy(), switch=np.zeros(steps, np.int32),
               missed=np.zeros(steps, bool), late=np.zeros(steps, bool),
               previous=np.full(steps, -1, np.int32), applied=np.full(steps, -1, np.int32))
    n = world.substeps
    delay = report_delay(world.scenario)
    # the measurement of measurement_delay periods ago is the one sent, stamped with its time
    line = _MeasurementLine(world.scenario, ts)
    period_of = _PeriodOfStamp()
    coop = getattr(world, "cooperative", False)
    if coop:
        log.update(ugv_setpoint=np.full((steps, 2), np.nan), twists=np.zeros(steps, np.int32))
    twists = 0  # UGV commands received (a cooperative UGV's, on /ugv/cmd_vel)

    def ugv_command(topic, data) -> bool:
        """A cooperative UGV's velocity command: held from the next period on (the newest)."""
        nonlocal twists
        if topic != "/ugv/cmd_vel" or not coop:
            return False
        tw = msg.decode_twist(data)
        world.command_ugv(float(tw["linear"][0]), float(tw["angular"][2]))
        twists += 1
        return True

    def before_step(k):
        if coop:
            log["ugv_setpoint"][k], log["twists"][k] = world.setpoint, twists

    u_now, now = np.asarray(initial_command, float), -1  # the command in force, its step
    changes = []  # (period, physics step, command's step): the command in force changed
    realtime = clock == "realtime"
    for k in range(steps):
        tick = start + k * ts if realtime else time.perf_counter()
        if realtime:
            sleep_until(tick)
        log["tick"][k] = tick
        # the UGV's report of this period: the deck as it was ugv_delay periods ago (not before
        # the start), stamped with that time, as a robot's header stamp would be
        j = max(k - delay, 0)
        p, psi, v, r = world.deck(j)  # of a cooperative UGV: its own report
        end.publish("/ugv/odom", msg.deck_odometry(p, psi, v, r, j * ts))
        y, stamp = line(world.measurement(), k)
        period_of.sent(stamp, k)
        end.publish("/cf1/odom", msg.odometry_from_state(y, stamp))
        log["state_sent"][k] = time.perf_counter()
        if not realtime:
            command = None
            deadline = time.perf_counter() + answer_timeout
            # the period's command, and of a cooperative UGV its velocity command as well
            while command is None or (coop and twists <= k):
                left = deadline - time.perf_counter()
                if left <= 0:
                    what = "command" if command is None else "UGV command"
                    raise TimeoutError(f"the controller sent no {what} for the state of step {k} "
                                       f"within {answer_timeout} s")
                for topic, data, t_in in end.receive(left):
                    if ugv_command(topic, data):
                        continue
                    if topic == "/cf1/rotor_thrust":
                        c = msg.decode_command(data)
                        if period_of(c["t"]) == k:
                            command = (c["thrust"], t_in)
            log["previous"][k] = now
            log["command_received"][k] = command[1]
            before_step(k)
            world.step(command[0], u_now, 0)
            u_now, now = command[0], k
        elif not getattr(world, "paced", False):
            # the period integrated at once (one compiled program) when its command arrived or
            # MARGIN_S before the next tick: the command in force until then for the physics steps
            # before its arrival, the new one after
            log["previous"][k] = now
            deadline = tick + ts - MARGIN_S
            command = None
            while command is None:
                left = deadline - time.perf_counter()
                if left <= 0:
                    break
                for topic, data, t_in in end.receive(left):
                    if ugv_command(topic, data) or topic != "/cf1/rotor_thrust":
                        continue
                    c = msg.decode_command(data)
                    i = period_of(c["t"])
                    if i == k:
                        command = (c["thrust"], t_in)
                    elif now < i < k:  # a late answer: in force from the period's start
                        log["late"][i] = True
                        u_now, now = c["thrust"], i
                        log["previous"][k] = now
            before_step(k)
            if command is None:
                log["missed"][k] = True
                log["switch"][k] = n
                world.step(u_now, u_now, 0)
            else:
                switch = min(n, max(0, math.ceil((command[1] - tick) / ts * n - 1e-9)))
                log["command_received"][k], log["switch"][k] = command[1], switch
                world.step(command[0], u_now, switch)
                u_now, now = command[0], k
        else:
            # the period as the clock goes: physics step j at tick + j dt, under the command in
            # force then (a command that arrived before it takes over; each change is logged)
            log["previous"][k] = now
            log["missed"][k] = True
            log["switch"][k] = n
            for j in range(n):
                t_j = tick + j * ts / n
                while True:
                    for topic, data, t_in in end.receive(max(0.0, t_j - time.perf_counter())):
                        if ugv_command(topic, data) or topic != "/cf1/rotor_thrust":
                            continue
                        c = msg.decode_command(data)
                        i = period_of(c["t"])
                        if i == k and now < k:
                            log["command_received"][k], log["switch"][k] = t_in, j
                            log["missed"][k] = False
                        elif not now < i < k:
                            continue  # older than the command in force
                        else:  # a late answer to an earlier state: in force from now on
                            log["late"][i] = True
                        u_now, now = c["thrust"], i
                        changes.append((k, j, i))
                    if time.perf_counter() >= t_j:
                        break
                if j == 0:  # the UGV's setpoint its first physics step drives the period with
                    before_step(k)
                world.substep(u_now)
            world.finish()
        log["applied"][k] = now
        log["period_end"][k] = time.perf_counter()
        if world.status[-1] == _DIVERGED:  # the world's numbers are gone
            break
    if coop:
        log.update(ugv=np.array(world.ugv), ugv_command=np.array(world.ugv_commands))
    log.update(substeps=n, xs=np.array(world.xs), status=np.array(world.status, np.int32),
               thrust=np.array(world.thrust), changes=np.array(changes, np.int32).reshape(-1, 3),
               **world.outcome())
    return log


#: how late a timed wait on a transport wakes, at most (s; a pipe's and DDS' waits round to the
#: millisecond): the controller's loop polls the last of it before a rehearsal
WAKE_S = 1.2e-3


def controller_loop(ctl, end, steps: int, ts: float, stop, clock: str,
                    counted: bool = False, lead: float = 0.0) -> dict:
    """Answer the plant's states with ``ctl``'s commands until ``stop`` is set (or ``steps`` were
    answered): with a split controller its feedback phase, the command sent, then its preparation
    phase. Returns the log: :data:`TIMES`' controller entries and ``prepare_end`` (arrays
    (steps,)), ``skipped``
    (states superseded before they were computed), ``u_nmpc`` / ``u_l1`` / ``p_ref``
    / ``phase`` / ``result`` of each answered step and the controller's ``held`` count.
    ``counted``: a state's period is the count of states before it (a jittered delay, whose
    stamps do not tell the period; the transports lose no message), else its stamp's.
    ``lead`` (s, > 0; a split controller on the real-time clock): ``ctl.rehearse()`` runs
    ``lead`` before the next state is due (its tick plus the least of the last 16 states'
    arrivals after their ticks) if it has not come; ``rehearsal_end`` (steps,) logs when the
    last rehearsal before each period's state ended."""
    from ..touchdown import PHASES

    nan = np.full(steps, np.nan)
    log = dict(state_received=nan.copy(), compute_start=nan.copy(), compute_end=nan.copy(),
               command_sent=nan.copy(), prepare_end=nan.copy(), skipped=np.zeros(steps, bool),
               u_nmpc=np.full((steps, 4), np.nan), u_l1=np.full((steps, 4), np.nan),
               p_ref=np.full((steps, 3), np.nan), phase=np.zeros(steps, np.int32),
               result=np.zeros(steps, np.int32), deck_step=np.full(steps, -1, np.int32),
               deck_age=nan.copy(), age=nan.copy(), u=np.full((steps, 4), np.nan),
               u_ugv=np.full((steps, 2), np.nan), rehearsal_end=nan.copy())
    decks: dict = {}  # the deck reports by their stamp's step: (stamp, position)
    reports = 0  # deck reports received (the plant sends one a period, before the state)
    states = 0  # states received
    offset = None  # a period's index less its state's stamp (periods): the measurement delay
    pending = None  # the newest state not yet answered: (k, x, t, t_received)
    answered = 0
    coop = getattr(ctl, "cooperative", False)
    ages = not coop  # the UGV's own state has no deck age
    rehearse = lead > 0 and clock == "realtime" and getattr(ctl, "split", False)
    due = None  # when to rehearse (perf_counter s), once a state was answered
    # the states' arrivals less their periods' ticks, the last 16: the earliest tells the next
    arrivals: collections.deque = collections.deque(maxlen=16)
    rehearsed = math.nan  # when the last rehearsal ended
    while answered < steps and not stop.is_set():
        # a timed wait wakes up to a millisecond late: the last one to the rehearsal polled
        wait = 0.05 if due is None else min(0.05, max(0.0, due - WAKE_S - time.perf_counter()))
        for topic, data, t_in in end.receive(wait):
            if topic == "/ugv/odom":
                if coop:
                    m = msg.decode_odometry(data)
                    t_d, deck = m["t"], msg.ugv_state(m)
                else:
                    t_d, pose, _ = msg.odometry_pose_twist(data)
                    deck = np.array(pose[:3])
                decks[round(t_d / ts)] = (t_d, deck)
                reports += 1
            elif topic == "/cf1/odom":
                if pending is not None and 0 <= pending[0] < steps:
                    log["skipped"][pending[0]] = True  # superseded before it was computed
                x, t = msg.state_from_odometry(data)
                # its period: the plant sends one state a period, stamped with the measurement's
                # time (a late measurement's earlier than its period's); counted until a stamp
                # past the start tells the delay, then from the stamp (a lost message does not
                # shift the later periods)
                s = round(t / ts)
                if s > 0 and offset is None and not counted:
                    offset = states - s
                pending = (s + offset if s > 0 and offset is not None else states, x, t, t_in)
                states += 1
        if pending is None and due is not None and time.perf_counter() >= due:
            ctl.rehearse()  # the feedback program warm when the state comes
            due, rehearsed = None, time.perf_counter()
            continue
        if pending is None or (clock == "lockstep" and reports <= pending[0]):
            continue  # lock-step: the period's deck report first
        k, x, t, t_in = pending
        pending = None
        # the newest deck report stamped at or before the period (the UGV's own may lag); its
        # age, from the period's time and its stamp, leads the reference by the deck's motion
        known = [j for j in decks if j <= k]
        deck_step = max(known) if known else -1
        deck_t, deck = decks[deck_step] if known else (math.nan, np.full(4 if coop else 3,
                                                                             np.nan))
        now = t if round(t / ts) == k else k * ts  # the period's time (an undelayed stamp)
        deck_age = max(now - deck_t, 0.0) if known and ages else None  # no -1e-18
        # a measurement stamped before its period (past the start's): its age, from the stamp,
        # which a delay-aware controller predicts over instead of its assumption
        age = max(now - t, 0.0) if 0 < round(t / ts) != k else None
        for j in [j for j in decks if j < deck_step]:
            del decks[j]
        c0 = time.perf_counter()
        kw = {} if deck_age is None else dict(deck_age=deck_age)
        if age is not None:
            kw["age"] = age
        u = ctl.feedback(x, deck, t, **kw) if ctl.split else ctl.step(x, deck, t, **kw)
        c1 = time.perf_counter()
        if coop:  # the UGV's command first: a lock-step plant waits for both
            a, r = (ctl.last or {}).get("ugv_command", (0.0, 0.0))
            w = (float(a), float(r))
            end.publish("/ugv/cmd_vel", msg.encode_twist(*msg.ugv_velocity(deck, w, ts)))
        end.publish("/cf1/rotor_thrust", msg.encode_command(t, u))
        c2 = time.perf_counter()
        ctl.prepare()  # the next feedback law, while the plant flies the command (split only)
        c3 = time.perf_counter()
        if rehearse:
            arrivals.append(t_in - k * ts)
            due = min(arrivals) + (k + 1) * ts - lead
        if 0 <= k < steps:
            log["state_received"][k], log["compute_start"][k] = t_in, c0
            log["compute_end"][k], log["command_sent"][k] = c1, c2
            log["prepare_end"][k], log["rehearsal_end"][k] = c3, rehearsed
            log["deck_step"][k], log["u"][k] = deck_step, u
            if coop:
                log["u_ugv"][k] = w
            log["deck_age"][k] = math.nan if deck_age is None else deck_age
            log["age"][k] = math.nan if age is None else age
            last = ctl.last or {}
            log["u_nmpc"][k] = last.get("u_nmpc", u)
            log["u_l1"][k] = last.get("u_l1", np.zeros(4))
            log["p_ref"][k] = last.get("p_ref", np.full(3, np.nan))
            log["phase"][k] = PHASES.index(last.get("phase", "approach"))
            log["result"][k] = last.get("result", 0)
        answered += 1
    log["held"] = int(ctl.stats["held"])
    return log


def _startup_rate_check(ctl, x0, deck0, ts) -> str | None:
    """A warning line if the controller's measured compute time would not meet ``ts`` (20 steps
    from the start, then reset), else ``None``."""
    lat = []
    for _ in range(20):
        t0 = time.perf_counter()
        ctl.step(x0, deck0, 0.0)
        lat.append(time.perf_counter() - t0)
    ctl.reset()
    med = float(np.median(lat))
    if med > 0.8 * (ts - MARGIN_S):
        return (f"warning: the controller's compute time at start-up is {med * 1e3:.2f} ms "
                f"(median of 20 steps) against a period of {ts * 1e3:.1f} ms less the plant's "
                f"{MARGIN_S * 1e3:.0f} ms for the plant: expect missed commands (a lower --rate or "
                f"--horizon)")
    return None


@contextlib.contextmanager
def no_gc():
    """Python's cyclic garbage collector off while a loop runs against the clock (a collection
    stalls a process for milliseconds), one collection after."""
    gc.collect()
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()
        gc.collect()


def announce_ready(end, results, role, ready, info=None) -> None:
    """A side's start-up done: its transport matched its peers (DDS' discovery), ``info``
    reported to the parent, ``ready`` set."""
    end.wait_matched(30.0)
    results.put(("ready", role, info or {}))
    ready.set()


def orphan_watch(parent: int) -> None:
    """End this process when the one that started it is gone (killed: no ``stop`` will come)."""
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _side(role, spec: RunSpec, bus_spec, ready, go, stop, results, parent=None):
    """One process' (or thread's) side of the run; everything it reports goes to ``results``.
    ``parent``: the starting process' id (a process side ends itself when it is gone)."""
    if parent is not None:
        threading.Thread(target=orphan_watch, args=(parent,), daemon=True).start()
    try:
        sc, config = spec.build()
        end = connect(bus_spec, role)
        ts = float(sc.ts)
        if role == "controller":
            from ..controller import Controller

            if parent is not None:  # its own process: JAX's dispatch is its own
                import jax

                jax.config.update("jax_cpu_enable_async_dispatch", spec.dispatch == "async")
            t0 = time.perf_counter()
            ctl = Controller(sc, config)
            warning = None
            if spec.clock == "realtime":
                from ..environment import ugv_position

                deck0 = sc.ugv0 if ctl.cooperative else ugv_position(0.0, sc.env)
                warning = _startup_rate_check(ctl, np.asarray(sc.x0), np.asarray(deck0), ts)
            announce_ready(end, results, role, ready,
                           dict(startup_s=time.perf_counter() - t0, warning=warning))
            with no_gc():
                log = controller_loop(ctl, end, spec.steps, ts, stop, spec.clock,
                                      counted=delay_jitter(sc) > 0, lead=spec.rehearse_lead)
            log["latency_s"] = np.asarray(ctl.stats["latency_s"])
        else:
            world = make_world(spec, sc, config)
            from ..closed_loop import plant_init

            _, rotors0 = plant_init(sc)
            announce_ready(end, results, role, ready)
            go.wait()
            with no_gc():  # its collection first, then the clock's start
                start = time.perf_counter() + 0.05
                log = plant_loop(world, end, spec.steps, ts, spec.clock, start,
                                 np.asarray(rotors0), spec.answer_timeout)
        end.close()
        results.put(("log", role, log))
    except BaseException as e:  # reported to the parent as one line
        results.put(("error", role, f"{type(e).__name__}: {e}", traceback.format_exc()))
        ready.set()


def launch(side, roles, spec, transport: str, domain: int, layout, progress, timeout: float,
           raw: bool | None = None):
    """Run ``side(role, spec, bus_spec, ready, go, stop, results[, parent])`` for each of
    ``roles`` (the first the plant) in processes of their own (``transport`` ``"pipe"`` or
    ``"dds"``) or threads of this one (``"local"``): every side ready, then go; the plant's log,
    then stop. Returns what the sides reported, by ``(kind, role)``; a side's failure is a
    ``RuntimeError`` with its message. ``raw``: DDS' (:func:`quadjax.realtime.transport.bus`)."""
    if transport == "local":
        import queue

        results = queue.Queue()
        ready = [threading.Event() for _ in roles]
        go, stop = threading.Event(), threading.Event()
        bus_spec = bus("local", layout=layout)
        sides = [threading.Thread(target=side, args=(role, spec, bus_spec, r, go, stop,
                                                     results), daemon=True)
                 for role, r in zip(roles, ready, strict=True)]
    else:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # JAX's threads do not survive a fork
        results = ctx.Queue()
        ready = [ctx.Event() for _ in roles]
        go, stop = ctx.Event(), ctx.Event()
        bus_spec = bus(transport, domain, ctx, layout=layout, raw=raw)
        sides = [ctx.Process(target=side, args=(role, spec, bus_spec, r, go, stop, results,
                                                os.getpid()),
                             daemon=True, name=f"quadjax-{role}")
                 for role, r in zip(roles, ready, strict=True)]
    for s in sides:
        s.start()
    got: dict = {}
    limit = time.monotonic() + timeout

    def collect(until):
        while not until():
            try:
                item = results.get(timeout=0.2)
            except queue_mod.Empty:
                if time.monotonic() > limit:
                    raise TimeoutError("the real-time run did not finish in time") from None
                if transport != "local" and not all(s.is_alive() for s in sides) \
                        and not until():
                    dead = [s.name for s in sides if not s.is_alive()]
                    try:
                        item = results.get(timeout=1.0)
                    except queue_mod.Empty:
                        raise RuntimeError(f"{', '.join(dead)} exited without a report") from None
                else:
                    continue
            if item[0] == "error":
                raise RuntimeError(f"the {item[1]}: {item[2]}"
                                   + (f"\n{item[3]}" if os.environ.get("QUADJAX_TRACEBACK")
                                      else ""))
            got[(item[0], item[1])] = item[2]
            if progress is not None:
                progress(item[0], item[1])

    try:
        collect(lambda: all(("ready", r) in got for r in roles))
        go.set()
        collect(lambda: ("log", roles[0]) in got)
        stop.set()
        collect(lambda: all(("log", r) in got for r in roles))
    finally:
        stop.set()
        go.set()
        for s in sides:
            s.join(timeout=10)
            if transport != "local" and s.is_alive():
                s.terminate()
    return got


def run(spec: RunSpec, transport: str = "pipe", domain: int = 0, progress=None,
        timeout: float | None = None, raw: bool | None = None) -> dict:
    """Run ``spec`` with the plant and the controller in two processes (``transport`` ``"pipe"``
    or ``"dds"``) or two threads of this one (``"local"``). Returns ``dict(plant=log,
    controller=log, startup=..., warning=...)``; a side's failure is a ``RuntimeError`` with its
    message. ``raw``: DDS' CDR bytes as they are (``None``: where the binding allows it) or
    through its Python classes (``False``; :func:`quadjax.realtime.transport.connect`)."""
    got = launch(_side, ("plant", "controller"), spec, transport, domain, SINGLE, progress,
                 timeout or 600.0 + 3 * spec.steps * 0.01, raw)
    info = got[("ready", "controller")]
    return dict(plant=got[("log", "plant")], controller=got[("log", "controller")],
                startup_s=info["startup_s"], warning=info["warning"])


def _stats(a) -> dict:
    a = np.asarray(a, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return dict(median=math.nan, p99=math.nan, max=math.nan, n=0)
    return dict(median=float(np.median(a)), p99=float(np.percentile(a, 99)),
                max=float(a.max()), n=int(a.size))


def timing_summary(plant: dict, controller: dict, ts: float) -> dict:
    """Latencies (s: median, p99, max) and counts of a run's logs: ``compute`` (the controller's
    step, measurement in to command out: a split controller's feedback phase), ``prepare`` (a split
    controller's preparation phase, after the command was sent), ``state_transport`` / ``command_transport`` (sent to received), ``end_to_end`` (state
    sent to command received), ``missed`` / ``late`` commands, ``skipped`` states, plant
    ``overruns`` (periods whose state went out more than one physics step after its tick: the
    plant behind its clock), the ``longest_stall`` (the latest a state went out after its
    tick, s) and the controller's ``rehearsals`` (``Controller.rehearse`` calls before a
    state)."""
    p, c = plant, controller
    ran = np.isfinite(p["tick"])
    compute = c["compute_end"] - c["compute_start"]
    late_out = p["state_sent"] - p["tick"]
    step = ts / int(p.get("substeps", 1))
    prepare = c["prepare_end"] - c["command_sent"] if "prepare_end" in c else compute * np.nan
    overrun = late_out > step
    rehearsed = c.get("rehearsal_end", np.full(0, np.nan))
    return dict(
        steps=int(ran.sum()),
        compute=_stats(compute),
        prepare=_stats(prepare),
        state_transport=_stats(c["state_received"] - p["state_sent"]),
        command_transport=_stats(p["command_received"] - c["command_sent"]),
        end_to_end=_stats(p["command_received"] - p["state_sent"]),
        missed=int(p["missed"][ran].sum()),
        late=int(p["late"][ran].sum()),
        skipped=int(c["skipped"][ran].sum()),
        held=int(c.get("held", 0)),
        overruns=int(overrun[ran].sum()),
        longest_stall=float(np.nanmax(p["state_sent"] - p["tick"])) if ran.any() else math.nan,
        rehearsals=int(np.unique(rehearsed[np.isfinite(rehearsed)]).size),
    )


def replay(spec: RunSpec, plant: dict, controller: dict, ctl=None) -> dict:
    """The run of ``spec`` again, in this process and without a clock, with the delays a real-time
    run measured (its logs ``plant`` / ``controller``): each command takes over at the physics step
    it did (``switch``), a missed one leaves its period to the command in force, a skipped state is
    never computed, each step sees the deck report it saw. Deterministic; a run's own replay gives
    its states to round-off (the test of the accounting). Returns the plant log's record (``xs``,
    ``status``, ``thrust``, the outcome) and the commands ``u`` (steps, 4)."""
    sc, config = spec.build()
    if ctl is None:
        from ..controller import Controller

        ctl = Controller(sc, config)
    ctl.reset()
    world = make_world(spec, sc, config)
    from ..closed_loop import plant_init

    steps, ts = spec.steps, float(sc.ts)
    ran = int(np.isfinite(plant["tick"]).sum())
    commands = {-1: np.asarray(plant_init(sc)[1], float)}
    answered = np.isfinite(controller["compute_start"])
    changes: dict = {}
    for k, j, i in np.asarray(plant.get("changes", np.zeros((0, 3), np.int32))):
        changes.setdefault(int(k), []).append((int(j), int(i)))
    coop = getattr(world, "cooperative", False)
    line = _MeasurementLine(sc, ts)
    for k in range(ran):
        y, _ = line(world.measurement(), k)
        if coop:  # the UGV's setpoint the run's plant held this period (its log)
            world.command_ugv(*(float(v) for v in plant["ugv_setpoint"][k]))
        if answered[k]:
            j = int(controller["deck_step"][k])
            if coop:
                deck = world.ugv_report(j) if j >= 0 else np.full(4, np.nan)
            else:
                deck = world.deck(j)[0] if j >= 0 else np.full(3, np.nan)
            kw = {}
            for name in ("deck_age", "age"):  # what the run's controller was told
                a = controller.get(name, np.full(steps, np.nan))[k]
                if np.isfinite(a):
                    kw[name] = float(a)
            commands[k] = ctl.step(y, deck, k * ts, **kw)
        if spec.clock == "lockstep":
            world.step(commands[k], commands[int(plant["previous"][k])], 0)
            continue
        if not getattr(world, "paced", False):
            prev, now = int(plant["previous"][k]), int(plant["applied"][k])
            world.step(commands[now], commands[prev], int(plant["switch"][k]) if now == k else 0)
            continue
        now, todo = int(plant["previous"][k]), changes.get(k, [])
        for j in range(world.substeps):
            while todo and todo[0][0] == j:
                now = todo.pop(0)[1]
            world.substep(commands[now])
        world.finish()
    u = np.full((steps, 4), np.nan)
    for k, v in commands.items():
        if 0 <= k < steps:
            u[k] = v
    extra = dict(ugv=np.array(world.ugv)) if coop else {}
    return dict(xs=np.array(world.xs), status=np.array(world.status, np.int32),
                thrust=np.array(world.thrust), u=u, **extra, **world.outcome())


def trajectory(sc, steps: int, plant: dict, controller: dict):
    """The :class:`quadjax.Trajectory` (NumPy) of a run's logs: the plant's states, status and
    outcome, the controller's parts of each answered step (NaN where it answered none), the command
    in force at each period's end as ``u_applied``; ``x_measured`` is not logged (``None``)."""
    from ..closed_loop import Trajectory

    ran = len(plant["xs"]) - 1
    ts = float(sc.ts)
    xs = np.asarray(plant["xs"])
    status = np.asarray(plant["status"], np.int32)
    if ran < steps:  # a diverged world stops early: its last state holds
        xs = np.concatenate([xs, np.repeat(xs[-1:], steps - ran, 0)])
        status = np.concatenate([status, np.repeat(status[-1:], steps - ran)])
    thrust = np.zeros((steps, 4))
    thrust[:ran] = np.asarray(plant["thrust"]).reshape(-1, 4)[:ran]
    u = np.asarray(controller["u"])
    applied_idx = np.asarray(plant["applied"])
    u_applied = np.where((applied_idx >= 0)[:, None], u[np.maximum(applied_idx, 0)], thrust)
    p_ref = np.asarray(controller["p_ref"])
    p_ref = np.concatenate([p_ref, p_ref[-1:]])
    touch = plant.get("touch")
    extra = {}
    if "ugv" in plant:  # a cooperative UGV: its states and the commands it applied
        ugv = np.asarray(plant["ugv"])[:, :4]
        u_ugv = np.asarray(plant["ugv_command"]).reshape(-1, 2)
        if ran < steps:
            ugv = np.concatenate([ugv, np.repeat(ugv[-1:], steps - ran, 0)])
            u_ugv = np.concatenate([u_ugv, np.zeros((steps - ran, 2))])
        extra = dict(ugv=ugv, u_ugv=u_ugv)
    return Trajectory(
        t=np.arange(steps + 1) * ts, x=xs, p_ref=p_ref, u_nmpc=np.asarray(controller["u_nmpc"]),
        u_l1=np.asarray(controller["u_l1"]), u_applied=u_applied, thrust=thrust,
        solver_result=np.asarray(controller["result"], np.int32), status=status,
        touchdown_speed=np.asarray(plant["touchdown_speed"]),
        event_time=np.asarray(plant["event_time"]), touch=touch,
        phase=np.asarray(controller["phase"], np.int32) if sc.touchdown is not None else None,
        **extra,
    )
