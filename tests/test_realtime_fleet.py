"""A fleet as processes: the plant and one controller a vehicle, exchanging plans.

Oracles: :func:`quadjax.simulate_fleet` (one program, every vehicle's plan read from the fleet's
memory) for a lock-step run whose controllers exchange their plans as messages; a shifted plan
against its nodes written out; the crossing pair's controllers deaf to each other's plans (the
run's separation must come from the exchange).
"""

import dataclasses
import threading
import time

import numpy as np
import pytest

import quadjax as qj
from quadjax.realtime import messages as m
from quadjax.realtime import transport as tr
from quadjax.realtime.fleet import (
    FleetRunSpec,
    check_fleet,
    fleet_plant_loop,
    fleet_timing,
    run_fleet,
    shift_plan,
    vehicle_loop,
)

#: two vehicles whose straight paths to their pads cross (tests/test_fleet.py's pair)
CROSSING = dict(scheme="priority", pads=[[0.0, -0.25], [0.0, 0.25]],
                start_offsets=[[0.0, 0.6, 0.0], [0.0, -0.6, 0.0]], slot_gap=0.0,
                collision_distance=0.15)
#: the pair until the separation has bound (from step 167 on), N = 40
SPEC = FleetRunSpec("landing_l1_ge", 2, CROSSING, steps=250, horizon=40, clock="lockstep")


def test_a_shifted_plan_drops_its_first_nodes_and_repeats_its_last():
    plan = np.arange(15.0).reshape(5, 3)
    np.testing.assert_array_equal(shift_plan(plan, 0, 4), plan)
    np.testing.assert_array_equal(shift_plan(plan, 2, 4), plan[[2, 3, 4, 4, 4]])
    for age, p in ((5, plan), (-1, plan), (0, plan[:0]), (0, np.full((5, 3), np.nan))):
        out = shift_plan(p, age, 4)  # older than the horizon, from the future, none: no plan
        assert out.shape == (5, 3) and np.all(np.isnan(out))


def test_what_the_fleet_runner_does_not_model_is_one_line():
    for kw, name in ((dict(downwash_gain=0.5), "downwash_gain"),
                     (dict(measurement_delay=2), "measurement_delay"),
                     (dict(delay_jitter=0.5), "delay_jitter")):
        with pytest.raises(ValueError, match=name) as e:
            check_fleet(qj.fleet("landing_l1_ge", n=2, **kw))
        assert "\n" not in str(e.value)


def test_cli_bad_fleet_input_is_one_line(tmp_path, capsys):
    from quadjax.cli import main

    for extra, text in ((["--fleet", "1"], "2 <= fleet"),
                        (["--fleet", "2", "--plant", "mujoco"], "quadjax's plant only"),
                        (["--fleet", "2", "--set", "downwash_gain=0.3"], "downwash_gain"),
                        (["--fleet", "2", "--set", "separation=-1"], "separation"),
                        (["--fleet", "2", "--timestep", "0.003"], "whole number")):
        assert main(["realtime", "landing_l1_ge", "--transport", "pipe", "--out",
                     str(tmp_path / "x"), *extra]) == 2
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def simulated():
    fl, config = SPEC.build()
    return fl, qj.simulate_fleet(fl, config)


@pytest.mark.slow
def test_a_lockstep_fleet_exchanging_plans_is_simulate_fleet(simulated):
    """Three threads (the plant and the two controllers) exchanging ROS 2 messages in lock-step
    fly the crossing pair of ``simulate_fleet`` to round-off, through the periods where the
    separation binds (a vehicle alone against a lane of a ``vmap``)."""
    fl, sim = simulated
    out = run_fleet(SPEC, "local")
    for i in range(2):
        np.testing.assert_allclose(out["plant"]["vehicles"][i]["xs"], np.asarray(sim.x[i]),
                                   rtol=0, atol=1e-11)
        np.testing.assert_allclose(out["vehicles"][i]["u"], np.asarray(sim.u_applied[i]),
                                   rtol=0, atol=1e-11)
    assert out["plant"]["collisions"] == 0
    d = np.linalg.norm(np.asarray(sim.x[0, :, :3]) - np.asarray(sim.x[1, :, :3]), axis=1)
    np.testing.assert_allclose(out["plant"]["min_distance"], d, atol=1e-11)
    s = fleet_timing(out, 0.01)
    assert [v["steps"] for v in s] == [250, 250]


@pytest.mark.slow
def test_a_split_lockstep_fleet_is_simulate_fleet_split():
    """Split controllers in lock-step (each command out before its neighbours' plans are
    read, the plans into the preparation): ``simulate_fleet``'s split run of the pair."""
    spec = dataclasses.replace(SPEC, rti_split=True)
    fl, config = spec.build()
    sim = qj.simulate_fleet(fl, config)
    out = run_fleet(spec, "local")
    for i in range(2):
        np.testing.assert_allclose(out["plant"]["vehicles"][i]["xs"], np.asarray(sim.x[i]),
                                   rtol=0, atol=1e-11)
    assert np.all(np.isfinite(out["vehicles"][0]["prepare_end"]))


@pytest.mark.slow
def test_a_fleet_in_processes_over_dds_in_lockstep(simulated, monkeypatch):
    """The same over DDS (Cyclone, loopback) in three processes: ROS 2's topics and bytes."""
    pytest.importorskip("cyclonedds")
    from test_realtime import LOOPBACK

    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    _, sim = simulated
    spec = dataclasses.replace(SPEC, steps=80)
    out = run_fleet(spec, "dds", domain=42)
    for i in range(2):
        np.testing.assert_allclose(out["plant"]["vehicles"][i]["xs"],
                                   np.asarray(sim.x[i, :81]), rtol=0, atol=1e-11)


def test_the_fleets_layout_names_every_topic_once():
    layout = tr.fleet_layout(2)
    published = [t for own in layout.publishes.values() for t in own]
    assert sorted(published) == sorted(layout.topics) and len(set(published)) == len(published)
    assert layout.readers("/cf1/plan") == ("cf2",)


# --- the loops' accounting, with scripted peers (no solver, no clock) ------------------------


class _FakeVehicle:
    """A ``VehicleController``'s interface: publishes a plan of its own number, records what
    it was given."""

    def __init__(self, i, n=3, horizon=4, split=False):
        self.i, self.n, self.horizon, self.split = i, n, horizon, split
        self.given, self.fed = [], []
        self.stats = dict(latency_s=[], prepare_s=[])
        self.last = dict(u_nmpc=np.zeros(4), u_l1=np.zeros(4), p_ref=np.zeros(3), phase=0,
                         result=0)

    def publish(self, x):
        return np.full((self.horizon + 1, 3), float(self.i)), False

    def step(self, x, deck, plans, resting):
        self.given.append((plans.copy(), resting.copy()))
        return np.full(4, 0.1)

    def feedback(self, x, deck):  # split: the command, no plan
        self.fed.append(time.perf_counter())
        return np.full(4, 0.2)

    def prepare(self, plans, resting):
        self.given.append((plans.copy(), resting.copy()))


def _plan(j, k, n_nodes=5):
    return m.encode_plan(k * 0.01, np.arange(n_nodes * 3, dtype=float).reshape(n_nodes, 3) + 100 * j,
                         0.01, resting=(j == 2))


def test_a_controller_takes_each_neighbours_newest_plan_of_its_period_shifted():
    """Vehicle 1 of three, solving period 3 in real time: vehicle 0's plan of period 1 shifted
    by two nodes; vehicle 2's of period 3 (resting) as it is, though its period-4 plan has
    already come (a lagging controller keeps the plan of its own period); a NaN state is held,
    answered with the last command and a path of no poses (its neighbours need not wait)."""
    spec = tr.bus("local", layout=tr.fleet_layout(3))
    plant, me = tr.connect(spec, "plant"), tr.connect(spec, "cf2")
    others = {j: tr.connect(spec, f"cf{j + 1}") for j in (0, 2)}
    vc = _FakeVehicle(1)
    others[0].publish("/cf1/plan", _plan(0, 1))
    for k in (3, 4):
        others[2].publish("/cf3/plan", _plan(2, k))
    plant.publish("/ugv/odom", m.deck_odometry([1.0, 0.0, 0.1], 0.0, [0.5, 0, 0], 0.0, 0.03))
    x = qj.hover_state((0.0, 0.0, 1.0))
    plant.publish("/cf2/odom", m.odometry_from_state(np.asarray(x), 0.03))
    bad = np.asarray(x).copy()
    bad[0] = np.nan  # the state of period 4 has a NaN, sent once period 3's is answered
    stop = threading.Event()
    threading.Timer(0.2, lambda: plant.publish("/cf2/odom", m.odometry_from_state(bad, 0.04))
                    ).start()
    threading.Timer(0.6, stop.set).start()  # the loop answers what came, then stops
    log = vehicle_loop(vc, me, 5, 0.01, stop, "realtime", plan_wait=1e-3)
    plans, resting = vc.given[0]
    nodes = np.arange(15.0).reshape(5, 3)
    np.testing.assert_array_equal(plans[0], nodes[[2, 3, 4, 4, 4]])
    np.testing.assert_array_equal(plans[2], nodes + 200)
    np.testing.assert_array_equal(plans[1], 1.0)  # its own
    assert list(resting) == [False, False, True]
    assert list(log["plan_age"][3]) == [2, 0, 0] and np.isfinite(log["compute_start"][3])
    # period 4's: held (the last command again), a path of no poses published
    assert log["held"] == 1 and len(vc.given) == 1
    paths = [m.decode_plan(d) for t, d, _ in others[0].receive(0.1) if t == "/cf2/plan"]
    assert [p["plan"].shape for p in paths] == [(5, 3), (0, 3)]
    commands = [m.decode_command(d) for _, d, _ in plant.receive(0.1)]
    np.testing.assert_allclose([c["t"] for c in commands], [0.03, 0.04], atol=1e-12)
    np.testing.assert_array_equal(commands[1]["thrust"], 0.1)


def test_a_split_controller_sends_its_command_before_its_neighbours_plans_come():
    """Split (``rti_split``): vehicle 1 of two answers its state with its command from the
    prepared law at once (before its own plan goes out), before its neighbour's plan of the
    period has come (it comes 0.15 s
    later, within ``plan_wait``); the plan then goes into its preparation, and the log's wait
    for it is the wait after the command."""
    spec = tr.bus("local", layout=tr.fleet_layout(2))
    plant, me, other = (tr.connect(spec, r) for r in ("plant", "cf2", "cf1"))
    vc = _FakeVehicle(1, n=2, split=True)
    plant.publish("/ugv/odom", m.deck_odometry([1.0, 0.0, 0.1], 0.0, [0.5, 0, 0], 0.0, 0.0))
    plant.publish("/cf2/odom", m.odometry_from_state(np.asarray(qj.hover_state((0, 0, 1.0))),
                                                     0.0))
    sent = []
    threading.Timer(0.15, lambda: (sent.append(time.perf_counter()),
                                   other.publish("/cf1/plan", _plan(0, 0)))).start()
    stop = threading.Event()
    threading.Timer(0.8, stop.set).start()
    log = vehicle_loop(vc, me, 1, 0.01, stop, "realtime", plan_wait=0.5)
    commands = [(m.decode_command(d), t_in) for t, d, t_in in plant.receive(0.1)
                if t == "/cf2/rotor_thrust"]
    own = [t_in for t, _, t_in in other.receive(0.1) if t == "/cf2/plan"]
    assert len(commands) == 1 and len(vc.fed) == 1 and len(own) == 1
    assert commands[0][1] <= own[0]  # the command out before its own plan
    np.testing.assert_array_equal(commands[0][0]["thrust"], 0.2)
    assert vc.fed[0] < sent[0] and log["command_sent"][0] < sent[0]
    plans, _ = vc.given[0]
    np.testing.assert_array_equal(plans[0], np.arange(15.0).reshape(5, 3))
    assert log["plan_age"][0, 0] == 0
    assert 0.1 < log["plan_wait"][0] < 0.5 and log["prepare_end"][0] >= log["plans_in"][0]


class _FakeWorld:
    """A ``PlantWorld``'s interface: moves along x at 1 m a period from ``x0``; diverges (NaN,
    status 3) at period ``dies`` if given."""

    substeps = 10

    def __init__(self, x0, dies=None):
        self.x = np.asarray(qj.hover_state(x0), float)
        self.dies, self.k = dies, 0
        self.xs, self.status, self.thrust = [self.x.copy()], [0], []

    def deck(self, k):
        return np.zeros(3), 0.0, np.zeros(3), 0.0

    def measurement(self):
        return self.x

    def state(self):
        return self.x

    def step(self, u, previous=None, switch=0):
        self.k += 1
        self.x = self.x.copy()
        self.x[0] += 1.0
        if self.k == self.dies:
            self.x[:] = np.nan
        self.xs.append(self.x.copy())
        self.status.append(3 if self.k == self.dies else 0)
        self.thrust.append(np.asarray(u, float))
        return self.x

    def outcome(self):
        return dict(touchdown_speed=np.nan, event_time=np.nan, touch=None)


def test_a_diverged_vehicle_stops_alone_and_the_others_fly_on():
    """Three vehicles in lock-step, answered by a scripted controller; vehicle 1 diverges at
    period 2: its world stops, its state goes out as NaN, the others are stepped to the end, and
    the closest pair's distance stays finite (the wreck where it was last seen)."""
    spec = tr.bus("local", layout=tr.fleet_layout(3))
    plant = tr.connect(spec, "plant")
    ends = [tr.connect(spec, f"cf{i + 1}") for i in range(3)]
    worlds = [_FakeWorld((0.0, 0.0, 1.0)), _FakeWorld((0.0, 0.5, 1.0), dies=2),
              _FakeWorld((0.0, 1.5, 1.0))]
    stop, seen = threading.Event(), {i: [] for i in range(3)}

    def answer():
        while not stop.is_set():
            for i, e in enumerate(ends):
                for topic, data, _ in e.receive(0.01):
                    if topic == f"/cf{i + 1}/odom":
                        x, t = m.state_from_odometry(data)
                        seen[i].append(x)
                        e.publish(f"/cf{i + 1}/rotor_thrust", m.encode_command(t, np.ones(4)))

    th = threading.Thread(target=answer, daemon=True)
    th.start()
    log = fleet_plant_loop(worlds, plant, 5, 0.01, "lockstep", 0.0, [np.zeros(4)] * 3, 0.15,
                           answer_timeout=5.0)
    stop.set()
    th.join(2)
    assert [len(w.xs) for w in worlds] == [6, 3, 6]
    assert np.all(np.isnan(seen[1][-1])) and len(seen[1]) == 5
    assert np.all(np.isfinite(log["min_distance"]))
    np.testing.assert_allclose(log["min_distance"][-1], 1.5)  # 0 and 2; the wreck far behind
    assert log["collisions"] == 0
    assert list(log["vehicles"][1]["applied"]) == [0, 1, -1, -1, -1]  # no world after it


@pytest.mark.slow
def test_a_real_time_fleet_run_replays_to_round_off():
    """The crossing pair on the wall clock, three threads of one process (their commands late,
    missed, skipped as it comes), replayed without a clock from the logs: the same states to
    round-off. The accounting of which command, plan and deck report each step used is whole;
    the run departs from the lock-step one (the clock acted)."""
    from quadjax.realtime.fleet import replay_fleet

    spec = dataclasses.replace(SPEC, steps=200, clock="realtime")
    out = run_fleet(spec, "local")
    rep = replay_fleet(spec, out)
    for i in range(2):
        np.testing.assert_allclose(rep[i]["xs"], out["plant"]["vehicles"][i]["xs"], rtol=0,
                                   atol=1e-10)
    lock = run_fleet(dataclasses.replace(spec, clock="lockstep"), "local")
    gap = max(np.abs(out["plant"]["vehicles"][i]["xs"] - lock["plant"]["vehicles"][i]["xs"]).max()
              for i in range(2))
    late = sum(int(v["missed"].sum()) for v in out["plant"]["vehicles"])
    assert gap > 1e-9 or late == 0, (gap, late)
