"""A fleet as processes: the plant and one controller a vehicle, exchanging plans over ROS 2's
topics (the distributed MPC distributed).

The plant's loop (:func:`fleet_plant_loop`) owns one :class:`quadjax.worlds.native.PlantWorld` a
vehicle (quadjax's plant; the vehicles meet only through their controllers' separation
constraints: a fleet whose ``downwash_gain`` is not 0 is refused, and vehicles that come closer
than ``collision_distance`` are *counted*, not frozen as :func:`quadjax.simulate_fleet` freezes
them). Each period it publishes the deck (``/ugv/odom``) and every vehicle's state
(``/cf{i}/odom``) and integrates the period, each vehicle's command (``/cf{i}/rotor_thrust``)
taking over from the physics step after it arrived, as :func:`quadjax.realtime.runner.plant_loop`
does for one.

Vehicle ``i``'s controller (:func:`vehicle_loop`, role ``cf{i}``, a
:class:`quadjax.fleets.VehicleController`) answers its state: it publishes its plan
(``/cf{i}/plan``, ``nav_msgs/msg/Path``: :func:`quadjax.realtime.messages.encode_plan`) first,
then solves with its neighbours' plans of the period and publishes its command (split, its
command goes out from its prepared law first, and the plans go into its preparation of the next
law). In lock-step it waits for every neighbour's plan of the period: the run is
:func:`quadjax.simulate_fleet`'s, to round-off (the tests). In real time it waits up to
``plan_wait`` s for them, then takes each neighbour's newest plan, shifted to the period by its
stamp (its first nodes dropped, its last repeated, as a warm start is shifted); a plan older
than the horizon is none.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from . import messages as msg
from .runner import (
    MARGIN_S,
    announce_ready,
    launch,
    native_outcome,
    no_gc,
    orphan_watch,
    sleep_until,
    timing_summary,
)
from .transport import connect, fleet_layout

__all__ = ["FleetRunSpec", "fleet_plant_loop", "vehicle_loop", "run_fleet", "replay_fleet",
           "fleet_worlds", "shift_plan", "fleet_timing", "WORLD_PERIOD_S"]

#: the plans kept of each neighbour (their newest periods): a controller behind its neighbours
#: still finds the plan of its own period
_KEEP = 4
#: what the plant keeps of a period for each vehicle's world beyond the first (s; one
#: ``PlantWorld`` period costs 0.66 ms median here): the commands' deadline is
#: ``ts - MARGIN_S - (n - 1) WORLD_PERIOD_S`` after the tick
WORLD_PERIOD_S = 1e-3


@dataclass(frozen=True)
class FleetRunSpec:
    """What every process of a fleet's run builds its side from (picklable).

    Attributes:
      scenario, n, fleet: ``quadjax.fleet(scenario, n=n, **fleet)``.
      steps, horizon, timestep, clock, cache, answer_timeout, dispatch: as
        :class:`quadjax.realtime.runner.RunSpec`'s (``dispatch``: each vehicle's process').
      plan_wait: in real time, how long a vehicle's controller waits for its neighbours' plans
        of the period before it solves with the newest it has (s).
      rti_split: each controller's real-time iteration split (``SimConfig.rti_split``): its
        command from its prepared law at once, its next law prepared with the plans after.
    """

    scenario: str = "landing_l1_ge"
    n: int = 2
    fleet: dict = field(default_factory=dict)
    steps: int = 1000
    horizon: int = 100
    timestep: float = 1e-3
    clock: str = "realtime"
    cache: str | None = None
    answer_timeout: float = 60.0
    plan_wait: float = 2e-3
    rti_split: bool = False
    dispatch: str = "sync"

    def __post_init__(self):
        if self.dispatch not in ("sync", "async"):
            raise ValueError(f"FleetRunSpec.dispatch: 'sync' or 'async', not {self.dispatch!r}")

    def build(self):
        """``(fleet, SimConfig)`` of the run (float64); a fleet the runner cannot run is a
        ``ValueError``."""
        import jax

        jax.config.update("jax_enable_x64", True)
        if self.cache:
            jax.config.update("jax_compilation_cache_dir", self.cache)
            jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
        from ..closed_loop import SimConfig
        from ..fleets import fleet

        fl = fleet(self.scenario, n=self.n, **self.fleet)
        check_fleet(fl)
        ts = float(np.asarray(fl.vehicles.ts)[0])
        substeps = max(1, round(ts / self.timestep))
        return fl, SimConfig(steps=self.steps, horizon=self.horizon, plant_substeps=substeps,
                             rti_split=self.rti_split)


def check_fleet(fl) -> None:
    """A ``ValueError`` (one line) for what a fleet's real-time run does not model."""
    gain = float(np.asarray(fl.downwash_gain))
    if gain > 0:
        raise ValueError(f"downwash_gain = {gain}: the real-time fleet has no downwash between "
                         f"its vehicles (one world each); fly it with 'quadjax fleet'")
    env = fl.vehicles.env
    for name in ("measurement_delay", "ugv_delay", "delay_jitter"):
        v = float(np.max(np.asarray(getattr(env, name))))
        if v > 0:
            raise ValueError(f"{name} = {v}: the real-time fleet runs without a simulated "
                             f"delay (its delays are the transport's and the computation's, "
                             f"measured)")


def _lane(tree, i):
    import jax

    return jax.tree.map(lambda a: a[i], tree)


def shift_plan(plan, m: int, horizon: int):
    """A plan (N + 1, 3) published ``m`` periods ago, as of now: its first ``m`` nodes dropped
    and its last repeated (``m > N`` or no plan: NaN, none)."""
    plan = np.asarray(plan, float)
    if plan.shape != (horizon + 1, 3) or m > horizon or m < 0:
        return np.full((horizon + 1, 3), np.nan)
    if m == 0:
        return plan
    return np.concatenate([plan[m:], np.repeat(plan[-1:], m, 0)])


def fleet_plant_loop(worlds, end, steps: int, ts: float, clock: str, start: float,
                     initial_commands, collision_distance: float,
                     answer_timeout: float = 60.0) -> dict:
    """Run ``steps`` control periods of the vehicles' ``worlds`` over the transport end ``end``
    (``start``: the first tick, ``time.perf_counter``). Returns ``vehicles``, one log a vehicle
    with :func:`quadjax.realtime.runner.plant_loop`'s entries, and ``min_distance`` (steps + 1,)
    (the closest pair's distance at each period's end, m; a diverged vehicle where it was last
    finite) and ``collisions`` (periods that ended with a pair closer than
    ``collision_distance``). A diverged vehicle's world stops, alone: its state goes out as NaN
    (its controller holds) and the others fly on. A command is missed when it is not there
    ``MARGIN_S + (n - 1) WORLD_PERIOD_S`` before the next tick (the worlds' periods after it)."""
    n = len(worlds)
    nan = np.full((n, steps), np.nan)
    log = dict(tick=np.full(steps, np.nan), state_sent=nan.copy(), command_received=nan.copy(),
               period_end=np.full(steps, np.nan), switch=np.zeros((n, steps), np.int32),
               missed=np.zeros((n, steps), bool), late=np.zeros((n, steps), bool),
               previous=np.full((n, steps), -1, np.int32),
               applied=np.full((n, steps), -1, np.int32))
    sub = worlds[0].substeps
    topic_of = {f"/cf{i + 1}/rotor_thrust": i for i in range(n)}
    u_now = [np.asarray(u, float) for u in initial_commands]
    now = np.full(n, -1)
    alive = np.ones(n, bool)
    realtime = clock == "realtime"
    where = np.array([w.state()[:3] for w in worlds], float)
    positions = [where.copy()]
    for k in range(steps):
        tick = start + k * ts if realtime else time.perf_counter()
        if realtime:
            sleep_until(tick)
        log["tick"][k] = tick
        p, psi, v, r = worlds[0].deck(k)  # one deck: every vehicle's world has the same UGV
        end.publish("/ugv/odom", msg.deck_odometry(p, psi, v, r, k * ts))
        for i, w in enumerate(worlds):
            y = w.measurement() if alive[i] else np.full(13, np.nan)
            end.publish(f"/cf{i + 1}/odom", msg.odometry_from_state(y, k * ts))
            log["state_sent"][i, k] = time.perf_counter()
        log["previous"][:, k] = now
        command: list = [None] * n
        deadline = (time.perf_counter() + answer_timeout if not realtime
                    else tick + ts - MARGIN_S - (n - 1) * WORLD_PERIOD_S)
        while any(command[i] is None for i in range(n) if alive[i]):
            left = deadline - time.perf_counter()
            if left <= 0:
                if not realtime:
                    missing = [f"cf{i + 1}" for i in range(n) if alive[i] and command[i] is None]
                    raise TimeoutError(f"{', '.join(missing)} sent no command for the state of "
                                       f"step {k} within {answer_timeout} s")
                break
            for topic, data, t_in in end.receive(left):
                i = topic_of.get(topic)
                if i is None:
                    continue
                c = msg.decode_command(data)
                j = round(c["t"] / ts)
                if j == k:
                    command[i] = (c["thrust"], t_in)
                elif now[i] < j < k:  # a late answer: in force from the period's start
                    log["late"][i, j] = True
                    u_now[i], now[i] = c["thrust"], j
                    log["previous"][i, k] = j
        for i, w in enumerate(worlds):
            if not alive[i]:
                continue
            if command[i] is None:
                log["missed"][i, k] = True
                log["switch"][i, k] = sub
                w.step(u_now[i], u_now[i], 0)
            else:
                switch = 0 if not realtime else min(
                    sub, max(0, math.ceil((command[i][1] - tick) / ts * sub - 1e-9)))
                log["command_received"][i, k], log["switch"][i, k] = command[i][1], switch
                w.step(command[i][0], u_now[i], switch)
                u_now[i], now[i] = command[i][0], k
            log["applied"][i, k] = now[i]
            if w.status[-1] == 3:  # diverged (the runner's code): its world stops, alone
                alive[i] = False
        for i, w in enumerate(worlds):  # a wreck (NaN) stays where it was last seen
            p_i = w.state()[:3]
            if np.all(np.isfinite(p_i)):
                where[i] = p_i
        positions.append(where.copy())
        log["period_end"][k] = time.perf_counter()
    d = np.linalg.norm(np.stack(positions)[:, :, None] - np.stack(positions)[:, None], axis=-1)
    d[:, np.arange(n), np.arange(n)] = np.inf
    closest = d.min(axis=(1, 2))
    vehicles = []
    for i, w in enumerate(worlds):
        one = {key: (a[i] if key not in ("tick", "period_end") else a) for key, a in log.items()}
        one.update(substeps=sub, xs=np.array(w.xs), status=np.array(w.status, np.int32),
                   thrust=np.array(w.thrust), changes=np.zeros((0, 3), np.int32), **w.outcome())
        vehicles.append(one)
    return dict(vehicles=vehicles, min_distance=closest,
                collisions=int(np.sum(closest[1:] < collision_distance)))


def vehicle_loop(vc, end, steps: int, ts: float, stop, clock: str, plan_wait: float,
                 answer_timeout: float = 60.0) -> dict:
    """Vehicle ``vc.i``'s controller (a :class:`quadjax.fleets.VehicleController`) over the
    transport end ``end`` until ``stop`` is set (or ``steps`` were answered): each state
    answered by its plan, then (with its neighbours' plans) its command; a split controller
    (``config.rti_split``) sends its command from its prepared law first, then publishes its
    plan, waits for its neighbours' and prepares the next law with them. Returns the log of
    :func:`quadjax.realtime.runner.controller_loop`'s entries (``prepare_end`` of a split
    controller: its wait for the plans is part of its preparation) and ``plan_age`` (steps, n)
    (the periods each neighbour's plan was shifted by; -1 none, the vehicle's own 0),
    ``publish`` (s, the plan's computation), ``plans_in`` (when the neighbours' plans were in)
    and ``plan_wait`` (s, the wait for them). In lock-step it waits up to ``answer_timeout`` s
    for its neighbours' plans."""
    n, N, me = vc.n, vc.horizon, vc.i
    nan = np.full(steps, np.nan)
    log = dict(state_received=nan.copy(), compute_start=nan.copy(), compute_end=nan.copy(),
               command_sent=nan.copy(), publish=nan.copy(), plans_in=nan.copy(),
               plan_wait=nan.copy(), prepare_end=nan.copy(),
               skipped=np.zeros(steps, bool),
               u_nmpc=np.full((steps, 4), np.nan), u_l1=np.full((steps, 4), np.nan),
               p_ref=np.full((steps, 3), np.nan), phase=np.zeros(steps, np.int32),
               result=np.zeros(steps, np.int32), deck_step=np.full(steps, -1, np.int32),
               u=np.full((steps, 4), np.nan), plan_age=np.full((steps, n), -1, np.int32))
    own = f"/cf{me + 1}"
    plan_of = {f"/cf{j + 1}/plan": j for j in range(n) if j != me}
    decks: dict = {}  # the deck reports by their stamp's step
    plans: dict = {}  # neighbour -> {period: (plan, resting)}, its newest few
    pending = None
    answered, held = 0, 0
    u_last = None

    def take(messages):
        nonlocal pending
        for topic, data, t_in in messages:
            if topic == "/ugv/odom":
                t_d, pose, _ = msg.odometry_pose_twist(data)
                decks[round(t_d / ts)] = np.array(pose[:3])
            elif topic == f"{own}/odom":
                if pending is not None and 0 <= pending[0] < steps:
                    log["skipped"][pending[0]] = True
                x, t = msg.state_from_odometry(data)
                pending = (round(t / ts), x, t, t_in)
            elif topic in plan_of:
                p = msg.decode_plan(data)
                j, s = plan_of[topic], round(p["t"] / ts)
                got = plans.setdefault(j, {})
                got[s] = (p["plan"], p["resting"])
                for old in sorted(got)[:-_KEEP]:  # a lagging reader may still need the older
                    del got[old]

    def complete(k):
        return all(k in plans.get(j, ()) for j in plan_of.values())

    while answered < steps and not stop.is_set():
        take(end.receive(0.05))
        if pending is None or (clock == "lockstep" and max(decks, default=-1) < pending[0]):
            continue
        k, x, t, t_in = pending
        pending = None
        c0 = time.perf_counter()
        if x.shape != (13,) or not np.all(np.isfinite(x)):  # held: the last command again
            held += 1
            u = u_last if u_last is not None else np.zeros(4)
            # no usable plan (a path of no poses): the neighbours do not wait for one
            end.publish(f"{own}/plan", msg.encode_plan(t, np.full((N + 1, 3), np.nan), ts))
            end.publish(f"{own}/rotor_thrust", msg.encode_command(t, u, f"cf{me + 1}/base_link"))
            answered += 1
            continue
        known = [j for j in decks if j <= k]
        deck_step = max(known) if known else -1
        deck = decks[deck_step] if known else np.full(3, np.nan)
        for j in [j for j in decks if j < deck_step]:
            del decks[j]
        if vc.split:  # the command from the prepared law first: it needs no plan, not even
            # its own (the neighbours read the plans in their preparations)
            u = vc.feedback(x, deck)
            c1 = time.perf_counter()
            end.publish(f"{own}/rotor_thrust", msg.encode_command(t, u, f"cf{me + 1}/base_link"))
            c2 = time.perf_counter()
        c_pub0 = time.perf_counter()
        plan, resting = vc.publish(x)
        end.publish(f"{own}/plan", msg.encode_plan(t, plan, ts, resting))
        c_pub = time.perf_counter()
        # the neighbours' plans of the period: every one in lock-step, in real time what came
        # within plan_wait
        c_wait = time.perf_counter()
        limit = c_wait + (answer_timeout if clock == "lockstep" else plan_wait)
        while not complete(k) and time.perf_counter() < limit and not stop.is_set():
            take(end.receive(max(0.0, min(0.05, limit - time.perf_counter()))))
        if clock == "lockstep" and not complete(k):
            if stop.is_set():
                break
            missing = [f"cf{j + 1}" for j in plan_of.values() if k not in plans.get(j, ())]
            raise TimeoutError(f"cf{me + 1}: no plan from {', '.join(missing)} for step {k} "
                               f"within {answer_timeout} s")
        c_in = time.perf_counter()
        rows = np.full((n, N + 1, 3), np.nan)
        rest = np.zeros(n, bool)
        rows[me], rest[me] = plan, resting
        for j, got in plans.items():
            usable = [p for p in got if p <= k]  # its newest of the period or before
            if not usable:
                continue
            s_j = max(usable)
            p, r = got[s_j]
            rows[j] = shift_plan(p, k - s_j, N)
            if np.all(np.isfinite(rows[j])):
                log["plan_age"][min(k, steps - 1), j] = k - s_j
                rest[j] = r
        log["plan_age"][min(k, steps - 1), me] = 0
        if vc.split:  # the next law, with the plans, while the plant flies the command
            vc.prepare(rows, rest)
            c3 = time.perf_counter()
        else:
            u = vc.step(x, deck, rows, rest)
            c1 = time.perf_counter()
            end.publish(f"{own}/rotor_thrust", msg.encode_command(t, u, f"cf{me + 1}/base_link"))
            c2 = time.perf_counter()
        u_last = u
        if 0 <= k < steps:
            log["state_received"][k], log["compute_start"][k] = t_in, c0
            log["compute_end"][k], log["command_sent"][k] = c1, c2
            log["publish"][k], log["plans_in"][k] = c_pub - c_pub0, c_in
            log["plan_wait"][k] = c_in - c_wait
            if vc.split:
                log["prepare_end"][k] = c3
            log["deck_step"][k], log["u"][k] = deck_step, u
            last = vc.last
            log["u_nmpc"][k], log["u_l1"][k], log["p_ref"][k] = (last["u_nmpc"], last["u_l1"],
                                                                  last["p_ref"])
            log["phase"][k], log["result"][k] = last["phase"], last["result"]
        answered += 1
    log["held"] = held
    log["latency_s"] = np.asarray(vc.stats["latency_s"])
    log["prepare_s"] = np.asarray(vc.stats["prepare_s"])
    return log


def fleet_worlds(fl, config, steps: int):
    """``(worlds, initial commands)``: one :class:`quadjax.worlds.native.PlantWorld` a vehicle of
    the fleet ``fl`` (its lane of the vehicles), room for ``steps`` periods reserved."""
    from ..closed_loop import plant_init
    from ..fleets import fleet_config
    from ..worlds.native import PlantWorld

    cfg = fleet_config(fl, config, "the real-time fleet")
    lanes = [_lane(fl.vehicles, i) for i in range(fl.size)]
    worlds = []
    for sc in lanes:
        w = PlantWorld(sc, cfg)
        w.reserve(steps)
        w.outcome = (lambda w=w: native_outcome(w))
        worlds.append(w)
    return worlds, [np.asarray(plant_init(sc)[1], float) for sc in lanes]


def replay_fleet(spec: FleetRunSpec, out: dict, controllers=None) -> list[dict]:
    """A fleet's run (:func:`run_fleet`'s ``out``) again, in this process and without a clock,
    with what its logs measured: each vehicle's command from the physics step it took over at
    (a missed one leaves its period to the command in force), a skipped state never computed, a
    held one answered with the last command, each step with the deck report it used and each
    neighbour's plan of the period it used, shifted as it was. Deterministic; a run's replay
    gives its states to round-off (the test of the fleet's accounting). ``controllers``: the
    vehicles' :class:`quadjax.fleets.VehicleController` (``None``: built). Returns each
    vehicle's ``dict(xs, status, thrust, u)``."""
    from ..fleets import VehicleController

    fl, config = spec.build()
    n, N = fl.size, config.horizon
    vcs = controllers or [VehicleController(fl, i, config) for i in range(n)]
    for v in vcs:
        v.reset()
    worlds, rotors0 = fleet_worlds(fl, config, spec.steps)
    plant, logs = out["plant"]["vehicles"], out["vehicles"]
    ran = int(np.isfinite(out["plant"]["vehicles"][0]["tick"]).sum())
    commands = [{-1: u0} for u0 in rotors0]
    published: list[dict] = [{} for _ in range(n)]  # period -> (plan, resting)
    last = [np.zeros(4)] * n  # the command a held step sends again (none yet: zeros)
    alive = np.ones(n, bool)
    for k in range(ran):
        ys = [w.measurement() if alive[i] else np.full(13, np.nan) for i, w in enumerate(worlds)]
        answered = [bool(np.isfinite(c["compute_start"][k])) for c in logs]
        for i in range(n):
            if answered[i]:
                published[i][k] = vcs[i].publish(ys[i])
            else:  # skipped (never referenced) or held: the last command again, no plan
                commands[i][k] = last[i]
        for i in range(n):
            if not answered[i]:
                continue
            rows, rest = np.full((n, N + 1, 3), np.nan), np.zeros(n, bool)
            rows[i], rest[i] = published[i][k]
            for j in range(n):
                age = int(logs[i]["plan_age"][k, j])
                if j != i and age >= 0:
                    p, r = published[j][k - age]
                    rows[j], rest[j] = shift_plan(p, age, N), r
            j = int(logs[i]["deck_step"][k])
            deck = worlds[0].deck(j)[0] if j >= 0 else np.full(3, np.nan)
            commands[i][k] = last[i] = vcs[i].step(ys[i], deck, rows, rest)
        for i, w in enumerate(worlds):
            if not alive[i]:
                continue
            prev, now = int(plant[i]["previous"][k]), int(plant[i]["applied"][k])
            w.step(commands[i][now], commands[i][prev],
                   int(plant[i]["switch"][k]) if now == k else 0)
            if w.status[-1] == 3:
                alive[i] = False
    result = []
    for i, w in enumerate(worlds):
        u = np.full((spec.steps, 4), np.nan)
        for k, v in commands[i].items():
            if 0 <= k < spec.steps:
                u[k] = v
        result.append(dict(xs=np.array(w.xs), status=np.array(w.status, np.int32),
                           thrust=np.array(w.thrust), u=u))
    return result


def _fleet_side(role, spec: FleetRunSpec, bus_spec, ready, go, stop, results, parent=None):
    """One process' (or thread's) side of a fleet's run: ``"plant"`` or ``"cf{i}"``."""
    if parent is not None:
        threading.Thread(target=orphan_watch, args=(parent,), daemon=True).start()
    try:
        fl, config = spec.build()
        end = connect(bus_spec, role)
        ts = float(np.asarray(fl.vehicles.ts)[0])
        if role != "plant":
            from ..fleets import VehicleController

            if parent is not None:  # its own process: JAX's dispatch is its own
                import jax

                jax.config.update("jax_cpu_enable_async_dispatch", spec.dispatch == "async")
            t0 = time.perf_counter()
            vc = VehicleController(fl, int(role[2:]) - 1, config)
            x0 = np.asarray(fl.vehicles.x0)[vc.i]
            for _ in range(5):  # the first calls' allocations before the clock starts
                plan, resting = vc.publish(x0)
                msg.encode_plan(0.0, plan, ts, resting)
                vc.step(x0, np.zeros(3), np.full((vc.n, vc.horizon + 1, 3), np.nan),
                        np.zeros(vc.n, bool))
            vc.reset()
            for key in ("latency_s", "feedback_s", "prepare_s"):
                vc.stats[key].clear()
            vc.stats["calls"] = 0
            announce_ready(end, results, role, ready, dict(startup_s=time.perf_counter() - t0))
            with no_gc():
                log = vehicle_loop(vc, end, spec.steps, ts, stop, spec.clock, spec.plan_wait,
                                   spec.answer_timeout)
        else:
            worlds, rotors0 = fleet_worlds(fl, config, spec.steps)
            announce_ready(end, results, role, ready)
            go.wait()
            with no_gc():  # its collection first, then the clock's start
                start = time.perf_counter() + 0.05
                log = fleet_plant_loop(worlds, end, spec.steps, ts, spec.clock, start, rotors0,
                                       float(np.asarray(fl.collision_distance)),
                                       spec.answer_timeout)
        end.close()
        results.put(("log", role, log))
    except BaseException as e:  # reported to the parent as one line
        results.put(("error", role, f"{type(e).__name__}: {e}", traceback.format_exc()))
        ready.set()


def run_fleet(spec: FleetRunSpec, transport: str = "pipe", domain: int = 0, progress=None,
              timeout: float | None = None) -> dict:
    """Run ``spec`` with the plant and each vehicle's controller in processes of their own
    (``transport`` ``"pipe"`` or ``"dds"``; ``"local"``: threads of this one). Returns
    ``dict(plant=log, vehicles=[log, ...], startup_s=[...])``; a side's failure is a
    ``RuntimeError`` with its message."""
    layout = fleet_layout(spec.n)
    roles = tuple(layout.publishes)
    got = launch(_fleet_side, roles, spec, transport, domain, layout, progress,
                 timeout or 600.0 + 3 * spec.steps * 0.01 * (1 + spec.n))
    cf = roles[1:]
    return dict(plant=got[("log", "plant")], vehicles=[got[("log", r)] for r in cf],
                startup_s=[got[("ready", r)]["startup_s"] for r in cf])


def fleet_timing(out: dict, ts: float) -> list[dict]:
    """Each vehicle's :func:`quadjax.realtime.runner.timing_summary` of a fleet's run."""
    return [timing_summary(p, c, ts)
            for p, c in zip(out["plant"]["vehicles"], out["vehicles"], strict=True)]


