"""``quadjax.realtime``: ROS 2's wire format, the transports, the plant's and the controller's
loops, their accounting and ``quadjax realtime``.

Oracles: ``rosbags``' CDR serializer (an independent implementation of ROS 2's wire format) and
Cyclone DDS' own (the bytes it puts on the wire), hand-computed byte layouts, a rotation done by
hand, ``quadjax.simulate`` of the same scenario (a lock-step run is its loop, to round-off), a
run's own replay (its measured delays, without a clock), synthetic logs whose latencies are known.
"""

import dataclasses
import math
import os
import struct

import numpy as np
import pytest

import quadjax as qj
from quadjax.realtime import messages as m
from quadjax.realtime import transport as tr
from quadjax.realtime.runner import RunSpec, replay, run, timing_summary

#: the run the loop tests share (0.6 s, N = 20: one compiled controller)
SPEC = RunSpec("landing_l1_ge", mission="hover_above", steps=60, horizon=20, clock="lockstep")
#: DDS on the loopback interface only, unicast: a test machine's other interfaces stay quiet
LOOPBACK = ('<CycloneDDS><Domain><General><Interfaces><NetworkInterface name="lo"/></Interfaces>'
            '<AllowMulticast>false</AllowMulticast></General><Discovery><Peers>'
            '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
            '</Discovery></Domain></CycloneDDS>')


def _state(yaw=0.7, seed=0):
    rng = np.random.default_rng(seed)
    q = np.array([math.cos(yaw / 2), 0.1, -0.05, math.sin(yaw / 2)])
    q /= np.linalg.norm(q)
    return np.concatenate([rng.normal(size=3), q, rng.normal(size=3), rng.normal(size=3)])


# --- the wire format ------------------------------------------------------------------------


def test_twist_bytes_are_the_encapsulation_header_and_six_little_endian_doubles():
    b = m.encode_twist([1.0, 2.0, 3.0], [4.0, 5.0, 6.0])
    assert b == bytes.fromhex("00010000") + struct.pack("<6d", 1, 2, 3, 4, 5, 6)
    np.testing.assert_array_equal(m.decode_twist(b)["angular"], [4, 5, 6])


def test_command_layout_by_hand():
    b = m.encode_command(1.25, [0.1, 0.2, 0.3, 0.4], frame_id="cf1")
    w = bytearray()
    w += struct.pack("<iI", 1, 250_000_000) + struct.pack("<I", 4) + b"cf1\x00"
    w += struct.pack("<I", 4)  # four joint names, each length (with NUL) + bytes, 4-aligned
    for name in m.ROTORS:
        w += b"\x00" * (-len(w) % 4) + struct.pack("<I", 7) + name.encode() + b"\x00"
    w += b"\x00" * (-len(w) % 4) + struct.pack("<II", 0, 0)  # empty position, velocity
    w += struct.pack("<I", 4)
    w += b"\x00" * (-len(w) % 8) + struct.pack("<4d", 0.1, 0.2, 0.3, 0.4)
    assert b == b"\x00\x01\x00\x00" + bytes(w)
    got = m.decode_command(b)
    assert got["t"] == 1.25 and got["frame_id"] == "cf1"
    np.testing.assert_array_equal(got["thrust"], [0.1, 0.2, 0.3, 0.4])


def test_odometry_twist_is_in_the_body_frame_and_the_quaternion_x_y_z_w():
    # yawed 90 degrees: the world's +x is the body's -y
    x = np.zeros(13)
    x[3:7] = [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)]
    x[7:10] = [1.0, 0.0, 0.0]
    x[10:13] = [0.1, 0.2, 0.3]
    d = m.decode_odometry(m.odometry_from_state(x, 2.0))
    np.testing.assert_allclose(d["linear"], [0.0, -1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(d["orientation_xyzw"], [0, 0, math.sin(math.pi / 4),
                                                       math.cos(math.pi / 4)])
    np.testing.assert_array_equal(d["angular"], [0.1, 0.2, 0.3])
    assert (d["frame_id"], d["child_frame_id"], d["t"]) == ("odom", "cf1/base_link", 2.0)


def test_state_round_trips_through_odometry():
    x = _state()
    y, t = m.state_from_odometry(m.odometry_from_state(x, 0.37))
    assert t == pytest.approx(0.37, abs=1e-9)
    np.testing.assert_array_equal(y[:7], x[:7])
    np.testing.assert_allclose(y[7:], x[7:], rtol=0, atol=1e-15)


@pytest.mark.parametrize("frames", [("odom", "cf1/base_link"), ("w", "cf12/base_link_x")])
def test_a_loops_lean_odometry_reader_reads_what_the_full_decoder_does(frames):
    rng = np.random.default_rng(3)
    pose, twist = rng.normal(size=7), rng.normal(size=6)
    data = m.encode_odometry(3.5, *frames, pose[:3], pose[3:], twist[:3], twist[3:],
                             rng.normal(size=36), rng.normal(size=36))
    full = m.decode_odometry(data)
    t, p, w = m.odometry_pose_twist(data)
    assert t == full["t"]
    np.testing.assert_array_equal(p, [*full["position"], *full["orientation_xyzw"]])
    np.testing.assert_array_equal(w, [*full["linear"], *full["angular"]])
    for cut in (100, len(data) - 8):  # in the pose; in the twist's covariance
        with pytest.raises(ValueError, match="truncated"):
            m.odometry_pose_twist(data[:cut])
    # the state's velocity: the body's rotated by the normalised quaternion, q v q*
    x, _ = m.state_from_odometry(data)
    q = np.array([pose[6], *pose[3:6]]) / np.linalg.norm(pose[3:])

    def mul(a, b):
        return np.array([a[0] * b[0] - a[1:] @ b[1:],
                         *(a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:]))])

    world = mul(mul(q, np.array([0.0, *twist[:3]])), q * [1, -1, -1, -1])[1:]
    np.testing.assert_allclose(x[7:10], world, rtol=0, atol=1e-14)
    bad = m.encode_odometry(0.0, *frames, pose[:3], [0, 0, 0, 0], twist[:3], twist[3:])
    assert np.isnan(m.state_from_odometry(bad)[0][7:10]).all()


def test_stamps_split_into_seconds_and_nanoseconds():
    d = m.decode_odometry(m.odometry_from_state(_state(), 12.34))
    assert d["t"] == pytest.approx(12.34, abs=1e-9)
    raw = m.odometry_from_state(_state(), 12.34)
    assert struct.unpack_from("<iI", raw, 4) == (12, 340_000_000)


def test_bad_messages_are_one_line_errors():
    with pytest.raises(ValueError, match="plain-CDR"):
        m.decode_odometry(b"\x00\x00\x00\x00" + b"\x00" * 700)  # big-endian CDR header
    with pytest.raises(ValueError, match="truncated"):
        m.decode_odometry(m.odometry_from_state(_state(), 0.0)[:100])
    bad = bytearray(m.encode_command(0.0, [1, 2, 3, 4]))
    with pytest.raises(ValueError, match="names the joints"):
        m.decode_command(bytes(bad).replace(b"rotor4", b"rotor9"))
    with pytest.raises(ValueError, match="4 rotor thrusts"):
        m.encode_command(0.0, [1, 2, 3])


def test_dds_type_names_are_ros2s():
    assert m.dds_type_name(m.ODOMETRY) == "nav_msgs::msg::dds_::Odometry_"
    assert m.dds_type_name(m.JOINT_STATE) == "sensor_msgs::msg::dds_::JointState_"


@pytest.fixture(scope="module")
def typestore():
    rosbags = pytest.importorskip("rosbags.typesys")
    return rosbags.get_typestore(rosbags.Stores.ROS2_HUMBLE)


@pytest.mark.parametrize("t", [0.0, 0.01, 7.29, 123.456789])
def test_odometry_bytes_are_ros2s(typestore, t):
    b = m.odometry_from_state(_state(seed=int(t * 100)), t)
    msg = typestore.deserialize_cdr(b, m.ODOMETRY)
    assert typestore.serialize_cdr(msg, m.ODOMETRY) == b
    assert msg.header.stamp.sec == int(round(t * 1e9)) // 10**9
    x = _state(seed=int(t * 100))
    assert msg.pose.pose.position.x == x[0] and msg.pose.pose.orientation.w == x[3]


def test_command_deck_and_twist_bytes_are_ros2s(typestore):
    for ros, b in ((m.JOINT_STATE, m.encode_command(3.5, [0.05, 0.06, 0.07, 0.08])),
                   (m.ODOMETRY, m.deck_odometry([1.0, 2.0, 0.1], 0.3, [0.5, 0.1, 0.0], 0.02, 1.0)),
                   (m.TWIST, m.encode_twist([0.5, 0, 0], [0, 0, 0.1]))):
        msg = typestore.deserialize_cdr(b, ros)
        assert typestore.serialize_cdr(msg, ros) == b
    js = typestore.deserialize_cdr(m.encode_command(3.5, [0.05, 0.06, 0.07, 0.08]),
                                   m.JOINT_STATE)
    assert list(js.name) == list(m.ROTORS) and list(js.effort) == [0.05, 0.06, 0.07, 0.08]
    # a message rosbags wrote decodes here
    Twist, V3 = typestore.types[m.TWIST], typestore.types["geometry_msgs/msg/Vector3"]
    raw = typestore.serialize_cdr(Twist(V3(1.0, 2.0, 3.0), V3(0.0, 0.0, 0.5)), m.TWIST)
    np.testing.assert_array_equal(m.decode_twist(raw)["linear"], [1, 2, 3])


def _plan(n=41, seed=3):
    return np.random.default_rng(seed).normal(size=(n, 3))


@pytest.mark.parametrize("resting", [False, True])
def test_plan_bytes_are_ros2s(typestore, resting):
    """A fleet's plan on ``/cf{i}/plan``: rosbags reads the Path, its poses stamped on the
    period grid, and writes the same bytes; what rosbags wrote decodes here."""
    plan = _plan()
    b = m.encode_plan(1.23, plan, 0.01, resting)
    msg = typestore.deserialize_cdr(b, m.PATH)
    assert typestore.serialize_cdr(msg, m.PATH) == b
    assert msg.header.frame_id == "odom" and len(msg.poses) == 41
    last = msg.poses[-1]
    assert (last.header.stamp.sec, last.header.stamp.nanosec) == (1, 630_000_000)
    assert last.pose.position.z == plan[-1, 2] and last.pose.orientation.w == 1.0
    assert last.header.frame_id == (m.RESTING_FRAME if resting else "odom")
    d = m.decode_plan(b)
    np.testing.assert_array_equal(d["plan"], plan)
    np.testing.assert_allclose(d["stamps"], 1.23 + 0.01 * np.arange(41), atol=1e-9)
    assert d["resting"] is resting and d["t"] == pytest.approx(1.23)
    Path, Header = typestore.types[m.PATH], typestore.types["std_msgs/msg/Header"]
    Time = typestore.types["builtin_interfaces/msg/Time"]
    empty = typestore.serialize_cdr(Path(Header(Time(2, 0), "odom"), []), m.PATH)
    assert empty == m.encode_plan(2.0, np.full((41, 3), np.nan), 0.01)  # no usable plan
    assert m.decode_plan(empty)["plan"].shape == (0, 3)
    # poses of different frames (another publisher's): read pose by pose
    PoseStamped, Pose = typestore.types["geometry_msgs/msg/PoseStamped"], msg.poses[0].pose
    mixed = typestore.serialize_cdr(Path(Header(Time(2, 0), "odom"), [
        PoseStamped(Header(Time(2, 0), "odom"), Pose),
        PoseStamped(Header(Time(2, 10_000_000), m.RESTING_FRAME), Pose)]), m.PATH)
    d = m.decode_plan(mixed)
    assert d["resting"] and d["plan"].shape == (2, 3) and d["stamps"][1] == 2.01
    with pytest.raises(ValueError, match=r"shape \(N \+ 1, 3\)"):
        m.encode_plan(0.0, np.zeros(3), 0.01)


def test_cyclone_dds_serializes_the_messages_to_the_same_bytes():
    pytest.importorskip("cyclonedds")
    types = tr._dds_types()
    for ros, b in ((m.ODOMETRY, m.odometry_from_state(_state(), 4.56)),
                   (m.PATH, m.encode_plan(4.56, _plan(5), 0.01, True)),
                   (m.JOINT_STATE, m.encode_command(4.56, [0.1, 0.2, 0.3, 0.4])),
                   (m.TWIST, m.encode_twist([1, 2, 3], [4, 5, 6]))):
        assert types[ros].deserialize(b).serialize() == b


# --- transports and input checks ------------------------------------------------------------


def test_domain_and_transport_checks():
    assert tr.check_domain(0) == 0 and tr.check_domain(232) == 232
    for bad in (-1, 233, 1.5, True):
        with pytest.raises(ValueError, match="domain id"):
            tr.check_domain(bad)
    with pytest.raises(ValueError, match="one of"):
        tr.bus("udp")
    with pytest.raises(ValueError, match="role"):
        tr.connect(tr.bus("local"), "ugv")
    with pytest.raises(ValueError, match="'sync' or 'async'"):
        RunSpec("landing_l1_ge", dispatch="threaded")
    for bad in (-1e-3, 1.5, math.nan):
        with pytest.raises(ValueError, match="rehearse_lead"):
            RunSpec("landing_l1_ge", rehearse_lead=bad)


def test_local_transport_delivers_in_order_and_only_the_peers_topics():
    spec = tr.bus("local")
    plant, ctl = tr.connect(spec, "plant"), tr.connect(spec, "controller")
    plant.publish("/ugv/odom", b"a")
    plant.publish("/cf1/odom", b"b")
    got = ctl.receive(1.0)
    assert [(t, d) for t, d, _ in got] == [("/ugv/odom", b"a"), ("/cf1/odom", b"b")]
    assert ctl.receive(0.01) == [] and plant.receive(0.01) == []
    with pytest.raises(ValueError, match="not one this side publishes"):
        ctl.publish("/cf1/odom", b"c")


def test_a_fleets_plans_reach_the_neighbours_alone():
    """Of a fleet of three: vehicle 2's plan reaches vehicles 1 and 3, not the plant or itself;
    its command the plant alone; the plant's state of vehicle 3 vehicle 3 alone."""
    layout = tr.fleet_layout(3)
    spec = tr.bus("local", layout=layout)
    ends = {r: tr.connect(spec, r) for r in ("plant", "cf1", "cf2", "cf3")}
    ends["cf2"].publish("/cf2/plan", b"p")
    ends["cf2"].publish("/cf2/rotor_thrust", b"u")
    ends["plant"].publish("/cf3/odom", b"x")
    got = {r: [(t, d) for t, d, _ in e.receive(0.01)] for r, e in ends.items()}
    assert got == {"plant": [("/cf2/rotor_thrust", b"u")], "cf1": [("/cf2/plan", b"p")],
                   "cf2": [], "cf3": [("/cf2/plan", b"p"), ("/cf3/odom", b"x")]}
    with pytest.raises(ValueError, match="not one this side publishes"):
        ends["cf1"].publish("/cf2/plan", b"q")
    assert layout.topics["/cf3/plan"] == m.PATH


@pytest.mark.parametrize("raw", [(True, True), (True, False), (False, True)],
                         ids=["raw", "raw-to-classes", "classes-to-raw"])
def test_dds_transport_in_one_process(monkeypatch, raw):
    """The bytes written and taken raw and through Cyclone DDS' Python classes are each
    other's (a raw end talks to one of the binding's classes, as to a ROS 2 node)."""
    pytest.importorskip("cyclonedds")
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    spec = tr.bus("dds", 41)
    plant, ctl = tr.connect(spec, "plant", raw[0]), tr.connect(spec, "controller", raw[1])
    plant.wait_matched(10.0)
    ctl.wait_matched(10.0)
    b = m.odometry_from_state(_state(), 0.5)
    plant.publish("/cf1/odom", b)
    got = ctl.receive(2.0)
    assert [(t, d) for t, d, _ in got] == [("/cf1/odom", b)]
    c = m.encode_command(0.25, [0.1, 0.2, 0.3, 0.4], frame_id="cf1/base_linkx")
    ctl.publish("/cf1/rotor_thrust", c)
    assert [(t, d) for t, d, _ in plant.receive(2.0)] == [("/cf1/rotor_thrust", c)]
    plant.close()
    ctl.close()


# --- the accounting, on synthetic logs ------------------------------------------------------


def test_timing_summary_reads_known_latencies():
    ts, n = 0.01, 5
    tick = np.arange(n) * ts
    plant = dict(tick=tick, state_sent=tick + 1e-4, command_received=tick + 2.1e-3,
                 period_end=tick + 3e-3, missed=np.zeros(n, bool), late=np.zeros(n, bool))
    plant["command_received"][3] = np.nan  # step 3 missed, its command arrived late
    plant["missed"][3] = plant["late"][3] = True
    plant["substeps"] = 10  # 1 ms physics steps
    plant["state_sent"][2] = tick[2] + 4e-3  # a stall of 4 ms: the plant behind its clock
    ctl = dict(state_received=plant["state_sent"] + 2e-4, compute_start=plant["state_sent"] + 3e-4,
               compute_end=plant["state_sent"] + 1.3e-3, command_sent=plant["state_sent"] + 1.4e-3,
               skipped=np.zeros(n, bool), held=1)
    s = timing_summary(plant, ctl, ts)
    assert s["compute"]["median"] == pytest.approx(1e-3)
    assert s["state_transport"]["max"] == pytest.approx(2e-4)
    # end to end: 2 ms on four steps, -1.9 ms on the stalled one (its state went out late)
    assert s["end_to_end"]["n"] == 4 and s["end_to_end"]["median"] == pytest.approx(2e-3)
    assert (s["missed"], s["late"], s["overruns"], s["held"]) == (1, 1, 1, 1)
    assert s["longest_stall"] == pytest.approx(4e-3)
    assert s["rehearsals"] == 0
    # two rehearsals: one before the states of steps 1 and 2 (the second came without one)
    ctl["rehearsal_end"] = np.array([np.nan, 0.0095, 0.0095, 0.0295, np.nan])
    assert timing_summary(plant, ctl, ts)["rehearsals"] == 2


class _Recorder:
    """A stand-in for :class:`quadjax.Controller` that records what the loop hands it; a
    cooperative one commands the UGV ``[a, r] = [0.5, -0.1]``."""

    split = False

    def __init__(self, cooperative=False):
        self.cooperative, self.calls, self.last, self.stats = cooperative, [], None, {"held": 0}

    def step(self, x, deck, t, **kw):
        self.calls.append((t, np.array(deck), kw))
        if self.cooperative:
            self.last = {"ugv_command": np.array([0.5, -0.1])}
        return np.full(4, 0.07)

    def prepare(self):
        pass


def _lockstep_feed(ctl, steps, ts, delay, received=None):
    """The controller's loop against a plant's side that sends each period the deck report of
    ``delay`` periods before (stamped then, not before 0) and the state, and waits for the
    command; ``received``: a list the plant's side appends each message's topic and bytes to."""
    import threading

    from quadjax.realtime.runner import controller_loop

    spec = tr.bus("local")
    plant, end = tr.connect(spec, "plant"), tr.connect(spec, "controller")
    out = {}
    loop = threading.Thread(target=lambda: out.update(
        controller_loop(ctl, end, steps, ts, threading.Event(), "lockstep")))
    loop.start()
    for k in range(steps):
        j = max(k - delay, 0)
        plant.publish("/ugv/odom", m.deck_odometry(np.array([0.1 * j, 0.0, 0.3]), 0.0,
                                                   np.zeros(3), 0.0, j * ts))
        plant.publish("/cf1/odom", m.odometry_from_state(_state(), k * ts))
        done = False
        while not done:
            for topic, data, _ in plant.receive(5.0):
                if received is not None:
                    received.append((topic, data))
                done = done or topic == "/cf1/rotor_thrust"
    loop.join(10.0)
    return out


@pytest.mark.parametrize("delay", [0, 3])
def test_the_deck_reports_age_is_read_off_the_two_stamps(delay):
    """Each state is answered with the newest deck report stamped at or before it, and the
    report's age (the state's stamp minus the report's) goes to the controller as ``deck_age``:
    (k - j) ts for a report of period j, exactly 0 without a delay."""
    ts, steps = 0.01, 7
    ctl = _Recorder()
    log = _lockstep_feed(ctl, steps, ts, delay)
    assert len(ctl.calls) == steps and not log["skipped"].any()
    for k, (t, deck, kw) in enumerate(ctl.calls):
        j = max(k - delay, 0)
        assert t == pytest.approx(k * ts, abs=1e-12) and deck[0] == pytest.approx(0.1 * j)
        assert kw["deck_age"] == pytest.approx((k - j) * ts, abs=1e-12)
        if delay == 0:
            assert kw["deck_age"] == 0.0
        assert log["deck_step"][k] == j and log["deck_age"][k] == kw["deck_age"]
    # the cooperative controller reads the UGV's own state: no deck age
    coop = _Recorder(cooperative=True)
    _lockstep_feed(coop, 2, ts, delay)
    assert [kw for _, _, kw in coop.calls] == [{}, {}]


def test_the_cooperative_controller_reads_the_ugvs_state_and_sends_its_velocity():
    """A cooperative controller gets the UGV's ``[X, Y, psi, s]`` decoded from ``/ugv/odom`` and
    answers each state with the UGV's ``Twist`` first (``s + a ts`` forward, ``r`` about z), then
    the thrusts: a lock-step plant waits for both."""
    ts = 0.01
    coop, received = _Recorder(cooperative=True), []
    _lockstep_feed(coop, 3, ts, 0, received)
    # the feed's deck: at (0.1 j, 0, 0.3), heading 0, at rest
    for k, (_, g, _) in enumerate(coop.calls):
        np.testing.assert_allclose(g, [0.1 * k, 0.0, 0.0, 0.0], atol=1e-15)
    topics = [t for t, _ in received]
    assert topics == ["/ugv/cmd_vel", "/cf1/rotor_thrust"] * 3
    tw = m.decode_twist(received[0][1])
    np.testing.assert_array_equal(tw["linear"], [0.5 * ts, 0.0, 0.0])
    np.testing.assert_array_equal(tw["angular"], [0.0, 0.0, -0.1])


@pytest.mark.parametrize("psi", [0.0, 0.4, -2.9, math.pi - 1e-9])
def test_a_ugv_state_round_trips_through_its_odometry(psi):
    g = np.array([1.5, -0.25, psi, 0.8])
    c, s_ = math.cos(psi), math.sin(psi)
    data = m.deck_odometry([g[0], g[1], 0.25], psi, [g[3] * c, g[3] * s_, 0.0], 0.3, 0.02)
    np.testing.assert_allclose(m.ugv_state(m.decode_odometry(data)), g, rtol=0, atol=1e-15)


# --- the loops ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def simulated():
    sc, config = SPEC.build()
    return sc, config, qj.simulate(sc, config)


@pytest.mark.slow
def test_lockstep_run_is_simulate(simulated):
    sc, config, sim = simulated
    out = run(SPEC, "local")
    p, c = out["plant"], out["controller"]
    assert config.plant_substeps == 10  # 1 ms physics steps
    np.testing.assert_allclose(p["xs"], np.asarray(sim.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["u"], np.asarray(sim.u_applied), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(p["status"], np.asarray(sim.status))
    assert not p["missed"].any() and not c["skipped"].any() and (p["switch"] == 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["delay_l1_ge", "delay_aware_l1_ge"])
def test_a_late_measurement_lockstep_run_is_simulate(name):
    """The scenario's measurement delay in the real-time plant: the state of two periods ago
    sent, stamped with its own time (the start's before the start), the command mapped back to
    the period it answers: ``simulate``'s delayed loop to round-off, the thesis' controller's
    and the delay-aware one's."""
    spec = RunSpec(name, steps=60, horizon=20, clock="lockstep")
    sc, config = spec.build()
    assert float(sc.env.measurement_delay) == 2
    sim = qj.simulate(sc, config)
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    np.testing.assert_allclose(p["xs"], np.asarray(sim.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["u"], np.asarray(sim.u_applied), rtol=1e-12, atol=1e-15)
    rep = replay(spec, p, c)
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_a_delay_aware_controller_assuming_wrong_predicts_over_the_stamps_age():
    """A delay-aware controller that assumes 10 ms of a 20 ms delay, in the real-time plant: from
    the first measurement stamped past the start it is told each state's age by its stamp and
    predicts over it, so it flies the controller that assumed 20 ms (its first periods, of the
    start's state, under its own assumption)."""
    kw = dict(steps=60, horizon=20, clock="lockstep")
    spec = RunSpec("delay_aware_l1_ge", overrides=dict(assumed_delay=0.01), **kw)
    sc, config = spec.build()
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    np.testing.assert_allclose(c["age"][3:], 0.02, rtol=0, atol=1e-12)
    assert np.isnan(c["age"][:3]).all()
    wrong = qj.simulate(sc, config)
    right = qj.simulate(qj.scenario("delay_aware_l1_ge", assumed_delay=0.02), config)
    np.testing.assert_allclose(c["u"][:3], np.asarray(wrong.u_applied)[:3], rtol=1e-12,
                               atol=1e-15)
    to_right = np.abs(p["xs"] - np.asarray(right.x))[:, :3].max()
    to_wrong = np.abs(p["xs"] - np.asarray(wrong.x))[:, :3].max()
    assert to_wrong > 0 and to_right < 0.2 * to_wrong, (to_right, to_wrong)
    rep = replay(spec, p, c)  # the replay tells the controller the same ages
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-12)


@pytest.mark.slow
def test_a_jittered_measurement_delay_lockstep_run_is_simulate():
    """A measurement late by 2 + U{0, 1, 2} periods, each its own draw (simulate's stream): the
    real-time plant sends the newest arrived, stamped with its time; the controller tells its
    period by counting and its age by the stamp; the run is ``simulate``'s jittered loop to
    round-off, and its replay the run. The ages do vary (the test can fail)."""
    spec = RunSpec("delay_l1_ge", overrides=dict(delay_jitter=2), steps=60, horizon=20,
                   clock="lockstep")
    sc, config = spec.build()
    sim = qj.simulate(sc, config)
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    np.testing.assert_allclose(p["xs"], np.asarray(sim.x), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["u"], np.asarray(sim.u_applied), rtol=1e-12, atol=1e-15)
    ages = np.round(c["age"][10:] / 0.01)
    assert set(ages[np.isfinite(ages)]) == {2.0, 3.0, 4.0}, ages
    fixed = qj.simulate(qj.scenario("delay_l1_ge"), config)
    assert np.abs(p["xs"] - np.asarray(fixed.x)).max() > 1e-6  # the jitter acted
    rep = replay(spec, p, c)
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("split", [False, True])
def test_a_cooperative_lockstep_run_is_simulate(split):
    """The UGV driven over ``/ugv/cmd_vel`` by the joint NMPC's velocity, its servo turning it
    back into the acceleration: ``simulate``'s cooperative loop to round-off (the velocity's
    ``(s + a ts - s) / ts``), the joint NMPC solved whole or split."""
    spec = RunSpec("landing_l1_ge", overrides=dict(cooperative=True), steps=60, horizon=20,
                   clock="lockstep", rti_split=split)
    sc, config = spec.build()
    sim = qj.simulate(sc, config)
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    np.testing.assert_allclose(p["xs"], np.asarray(sim.x), rtol=0, atol=1e-13)
    np.testing.assert_allclose(p["ugv"][:, :4], np.asarray(sim.ugv), rtol=0, atol=1e-13)
    np.testing.assert_allclose(p["ugv_command"], np.asarray(sim.u_ugv), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c["u"], np.asarray(sim.u_applied), rtol=0, atol=1e-13)
    np.testing.assert_array_equal(p["status"], np.asarray(sim.status))
    assert (p["twists"] == np.arange(60) + 1).all()
    rep = replay(spec, p, c)
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-13)


@pytest.mark.slow
def test_a_cooperative_lockstep_run_in_mujoco_flies_as_in_quadjaxs_plant():
    """The cooperative UGV driven in MuJoCo's world (its deck following each period's chord):
    before contact the two engines fly the same flight and drive the UGV along the same path,
    which the joint NMPC moves off the scenario's script."""
    pytest.importorskip("mujoco")
    kw = dict(overrides=dict(cooperative=True), steps=60, horizon=20, clock="lockstep")
    quad = run(RunSpec("landing_l1_ge", **kw), "local")["plant"]
    mj = run(RunSpec("landing_l1_ge", plant="mujoco", **kw), "local")["plant"]
    np.testing.assert_allclose(mj["xs"][:, :3], quad["xs"][:, :3], rtol=0, atol=1e-4)
    np.testing.assert_allclose(mj["ugv"][:, :4], quad["ugv"][:, :4], rtol=0, atol=1e-4)
    sc, _ = RunSpec("landing_l1_ge", **kw).build()
    scripted = np.asarray(qj.environment.ugv_position(0.6, sc.env))
    assert abs(mj["ugv"][-1, 0] - scripted[0]) > 1e-3
    assert (mj["twists"] == np.arange(60) + 1).all()


@pytest.mark.slow
def test_realtime_run_replays_to_round_off():
    spec = RunSpec(**{**SPEC.__dict__, "clock": "realtime", "rehearse_lead": 5e-4})
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    assert np.isfinite(p["tick"]).all()
    # the controller rehearsed before the states it expected, never after one came
    r = c["rehearsal_end"]
    assert np.isfinite(r[1:]).sum() >= 10, r
    assert (r[np.isfinite(r)] <= c["state_received"][np.isfinite(r)]).all()
    # on a wall clock the commands arrive part way through their periods
    assert (p["switch"][~p["missed"]] >= 1).all()
    rep = replay(spec, p, c)
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-12)
    s = timing_summary(p, c, 0.01)
    assert s["steps"] == 60 and s["compute"]["n"] + s["skipped"] == 60


@pytest.mark.slow
def test_a_late_deck_report_is_stamped_late_and_led_by_its_age():
    """``ugv_delay = 3``: the plant stamps each deck report when the deck was there, the
    controller leads it by its age from the stamps (min(k, 3) ts), and the run's replay with
    those ages is the run; the vehicle flies as the run without the delay does to 2 mm (the lead
    is the deck's motion over the age; for the first three periods the reports stand still at the
    start's and the reference velocity estimated from them lags: 1.1 mm here)."""
    spec = RunSpec(**{**SPEC.__dict__, "overrides": {"ugv_delay": 3}})
    out = run(spec, "local")
    p, c = out["plant"], out["controller"]
    np.testing.assert_allclose(c["deck_age"], np.minimum(np.arange(60), 3) * 0.01, atol=1e-12)
    np.testing.assert_array_equal(c["deck_step"], np.maximum(np.arange(60) - 3, 0))
    rep = replay(spec, p, c)
    np.testing.assert_allclose(rep["xs"], p["xs"], rtol=0, atol=1e-12)
    base = run(SPEC, "local")["plant"]
    np.testing.assert_allclose(p["xs"][:, :3], base["xs"][:, :3], rtol=0, atol=2e-3)


@pytest.mark.slow
def test_two_processes_over_a_pipe_in_lockstep(simulated):
    _, _, sim = simulated
    out = run(SPEC, "pipe")
    np.testing.assert_allclose(out["plant"]["xs"], np.asarray(sim.x), rtol=0, atol=1e-12)


@pytest.mark.slow
def test_two_processes_over_dds_in_lockstep(simulated, monkeypatch):
    pytest.importorskip("cyclonedds")
    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    _, _, sim = simulated
    out = run(dataclasses.replace(SPEC, dispatch="async"), "dds", domain=42)  # JAX's default
    np.testing.assert_allclose(out["plant"]["xs"], np.asarray(sim.x), rtol=0, atol=1e-12)


def test_a_failing_side_is_one_error():
    bad = RunSpec("landing_l1_ge", steps=5, horizon=20, overrides={"no_such_setting": 1})
    with pytest.raises(RuntimeError, match="no_such_setting"):
        run(bad, "local")


# --- quadjax realtime -----------------------------------------------------------------------


@pytest.mark.parametrize("dds", ["installed", "missing"])
def test_cli_bad_input_is_one_line(tmp_path, capsys, monkeypatch, dds):
    from quadjax.cli import main

    if dds == "missing":  # each argument's own error comes before the extra's
        def missing():
            raise ImportError("pip install 'quadjax[realtime]'")

        monkeypatch.setattr(tr, "require_cyclonedds", missing)

    cases = [
        (["--domain", "300", "--transport", "dds"], "domain id"),
        (["--rate", "0"], "--rate"),
        (["--timestep", "0.003"], "whole number"),
        (["--duration", "0"], "--duration"),
        (["--rehearse", "-1"], "--rehearse"),
        (["--rehearse", "0.5", "--rti", "joint"], "--rehearse goes with"),
    ]
    for extra, text in cases:
        assert main(["realtime", "landing_l1_ge", "--out", str(tmp_path / "x"), *extra]) == 2
        assert text in capsys.readouterr().err
    assert main(["realtime", "compare", str(tmp_path)]) == 2
    assert "no quadjax realtime run" in capsys.readouterr().err
    # the mission is its own flag
    for extra, text in ((["--set", "mission=touchdown"], "mission is a flag of its own"),):
        assert main(["realtime", "landing_l1_ge", "--set", "cooperative=true", "--out",
                     str(tmp_path / "y"), "--transport", "pipe", *extra]) == 2
        assert text in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_cli_without_cyclonedds_names_the_extra(tmp_path, capsys, monkeypatch):
    def missing():
        raise ImportError("the DDS transport needs Eclipse Cyclone DDS: pip install "
                          "'quadjax[realtime]' (or run with --transport pipe)")

    monkeypatch.setattr(tr, "require_cyclonedds", missing)
    from quadjax.cli import main

    assert main(["realtime", "landing_l1_ge", "--out", str(tmp_path / "x")]) == 2
    assert "quadjax[realtime]" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_run_and_compare(tmp_path, capsys):
    from quadjax.cli import main

    out = tmp_path / "rt"
    args = ["realtime", "landing_l1_ge", "--mission", "hover_above", "--duration", "0.6",
            "--horizon", "20", "--transport", "pipe", "--out", str(out), "--quiet"]
    assert main(args) == 0
    for name in ("timing.md", "timing.npz", "latency.png", "metrics.json", "trajectories.npz",
                 "run.json"):
        assert (out / name).is_file(), name
    assert "end to end" in capsys.readouterr().out
    assert main(["realtime", "compare", str(out), "--quiet"]) == 0
    text = (out / "compare.md").read_text()
    assert "realtime vs replay" in text
    import json

    diff = json.loads((out / "compare.json").read_text())["differences"]
    assert diff["realtime vs replay"][0] < 1e-9


@pytest.mark.slow
def test_cli_compare_of_a_cooperative_mujoco_run(tmp_path):
    """A cooperative UGV in MuJoCo, run and compared: its lock-step twin is the runner's own
    lock-step run (MuJoCo's ``fly`` drives no UGV), so a lock-step run is its twin exactly."""
    pytest.importorskip("mujoco")
    import json

    from quadjax.cli import main

    out = tmp_path / "rt"
    assert main(["realtime", "landing_l1_ge", "--set", "cooperative=true", "--plant", "mujoco",
                 "--clock", "lockstep", "--duration", "0.3", "--horizon", "10", "--transport",
                 "pipe", "--out", str(out), "--quiet"]) == 0
    assert main(["realtime", "compare", str(out), "--quiet"]) == 0
    diff = json.loads((out / "compare.json").read_text())["differences"]
    assert diff["realtime vs replay"][0] < 1e-12
    assert diff["realtime vs lockstep"][0] < 1e-12


def test_plant_status_code_of_divergence_is_the_runners():
    from quadjax.plant import STATUS
    from quadjax.realtime import runner

    assert STATUS.names.index("diverged") == runner._DIVERGED
    assert os.path.basename(runner.__file__) == "runner.py"


def test_the_timing_table_names_a_whole_step_as_such():
    """A joint (unsplit) controller's row is its whole step and there is no preparation row; a
    split one's rows are its two phases."""
    from quadjax.realtime.report import timing_markdown

    stat = dict(median=1e-3, p99=2e-3, max=3e-3, n=5)
    summary = dict(steps=5, missed=0, late=0, skipped=0, held=0, overruns=0, longest_stall=0.0,
                   **{k: stat for k in ("compute", "prepare", "state_transport",
                                        "command_transport", "end_to_end")})
    split = timing_markdown(summary, "# run", 0.01)
    joint = timing_markdown(summary, "# run", 0.01, split=False)
    assert "feedback phase" in split and "preparation phase" in split
    assert "the whole step" in joint and "preparation phase" not in joint
    assert "| 1.000 | 2.000 | 3.000 | 5 |" in joint
