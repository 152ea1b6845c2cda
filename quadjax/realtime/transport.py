"""How the plant and the controller exchange their messages: the topics, and three transports.

Every transport carries the same bytes, the ROS 2 CDR of :mod:`quadjax.realtime.messages`:

- ``"local"``: queues inside one process (threads; the tests);
- ``"pipe"``: queues between processes (``multiprocessing``), no DDS needed;
- ``"dds"``: DDS through Eclipse Cyclone DDS (``pip install 'quadjax[realtime]'``) with ROS 2's
  names, so a ROS 2 system on the same domain sees the topics: topic ``/cf1/odom`` is DDS topic
  ``rt/cf1/odom``, type ``nav_msgs::msg::dds_::Odometry_``, XCDR1 data, QoS reliable, volatile,
  keep last 10 (ROS 2's default profile).

A transport is named by a picklable *spec* (:func:`bus`) and opened in the process that uses it
(:func:`connect`): DDS entities cannot cross a process boundary. Who publishes and who reads
which topic is a :class:`Layout`: :data:`SINGLE` (the plant and one vehicle's controller) or
:func:`fleet_layout` (the plant and one controller a vehicle, ``cf1`` ... ``cfn``, each
publishing its plan on ``/cf{i}/plan`` and reading its neighbours').
"""

from __future__ import annotations

import queue
import time
from dataclasses import dataclass

from .messages import JOINT_STATE, ODOMETRY, PATH, TWIST, dds_type_name

__all__ = ["TOPICS", "PLANT_TOPICS", "CONTROLLER_TOPICS", "DOMAIN_MAX", "Layout", "SINGLE",
           "fleet_layout", "bus", "connect", "require_cyclonedds", "check_domain"]

#: topic -> ROS 2 message type
TOPICS = {
    "/cf1/odom": ODOMETRY,  # the vehicle's (measured) state, from the plant
    "/ugv/odom": ODOMETRY,  # the deck, as the UGV reports it
    "/cf1/rotor_thrust": JOINT_STATE,  # the controller's command
    "/ugv/cmd_vel": TWIST,  # the cooperative controller's UGV command
}
#: what each side publishes
PLANT_TOPICS = ("/cf1/odom", "/ugv/odom")
CONTROLLER_TOPICS = ("/cf1/rotor_thrust", "/ugv/cmd_vel")


@dataclass(frozen=True)
class Layout:
    """The topics of a run and its roles: ``topics`` (topic -> ROS 2 type), ``publishes`` and
    ``reads`` (role -> its topics)."""

    topics: dict
    publishes: dict
    reads: dict

    def readers(self, topic: str) -> tuple:
        return tuple(r for r, own in self.reads.items() if topic in own)


#: the plant and one vehicle's controller
SINGLE = Layout(TOPICS, {"plant": PLANT_TOPICS, "controller": CONTROLLER_TOPICS},
                {"plant": CONTROLLER_TOPICS, "controller": PLANT_TOPICS})


def fleet_layout(n: int) -> Layout:
    """A fleet of ``n``: the plant publishes every ``/cf{i}/odom`` and ``/ugv/odom`` and reads
    every ``/cf{i}/rotor_thrust``; vehicle ``i``'s controller (role ``cf{i}``, ``i = 1 ... n``)
    reads its own state, the deck and its neighbours' ``/cf{j}/plan`` and publishes its plan
    and command."""
    cf = [f"cf{i}" for i in range(1, n + 1)]
    topics = {"/ugv/odom": ODOMETRY}
    for v in cf:
        topics.update({f"/{v}/odom": ODOMETRY, f"/{v}/rotor_thrust": JOINT_STATE,
                       f"/{v}/plan": PATH})
    publishes = {"plant": ("/ugv/odom", *(f"/{v}/odom" for v in cf))}
    reads = {"plant": tuple(f"/{v}/rotor_thrust" for v in cf)}
    for v in cf:
        publishes[v] = (f"/{v}/plan", f"/{v}/rotor_thrust")
        reads[v] = (f"/{v}/odom", "/ugv/odom", *(f"/{w}/plan" for w in cf if w != v))
    return Layout(topics, publishes, reads)


#: DDS' domain ids a participant can join (0 ... 232 with the standard port mapping)
DOMAIN_MAX = 232


def check_domain(domain: int) -> int:
    """``domain`` if it is a DDS domain id (0 ... 232), else a ``ValueError``."""
    if isinstance(domain, bool) or not isinstance(domain, int) or not 0 <= domain <= DOMAIN_MAX:
        raise ValueError(f"--domain = {domain!r} violates the rule: a DDS domain id is an integer "
                         f"in 0 ... {DOMAIN_MAX} (ROS_DOMAIN_ID's range)")
    return domain


def require_cyclonedds():
    """The ``cyclonedds`` module, or an ``ImportError`` naming the extra that installs it."""
    try:
        import cyclonedds.domain  # noqa: F401
    except ImportError:
        raise ImportError("the DDS transport needs Eclipse Cyclone DDS: pip install "
                          "'quadjax[realtime]' (or run with --transport pipe)") from None
    import cyclonedds

    return cyclonedds


@dataclass
class _QueueSpec:
    inboxes: dict  # role -> queue
    layout: Layout


def bus(kind: str, domain: int = 0, context=None, layout: Layout = SINGLE,
        raw: bool | None = None):
    """The picklable spec of a transport between the roles of ``layout`` (:data:`SINGLE`:
    ``"plant"`` and ``"controller"``): ``kind`` ``"local"`` / ``"pipe"`` (``context``: the
    ``multiprocessing`` context whose queues cross its processes) / ``"dds"`` (``domain``: the
    DDS domain id; ``raw``: :func:`connect`'s, for every end)."""
    if kind == "local":
        return _QueueSpec({r: queue.Queue() for r in layout.publishes}, layout)
    if kind == "pipe":
        return _QueueSpec({r: context.Queue() for r in layout.publishes}, layout)
    if kind == "dds":
        require_cyclonedds()
        return ("dds", check_domain(domain), layout, raw)
    raise ValueError(f"transport {kind!r}: one of 'local', 'pipe', 'dds'")


def connect(spec, role: str, raw: bool | None = None):
    """Open ``role``'s end (of :data:`SINGLE`: ``"plant"`` or ``"controller"``) of the
    transport ``spec``: an object with ``publish(topic, data)``, ``receive(timeout) -> [(topic,
    data, t_received)]`` (``t`` from ``time.perf_counter``, every message waiting, oldest first;
    empty after ``timeout`` s) and ``close()``. ``raw`` (DDS): the CDR bytes written and taken
    as they are (``None``: the spec's, whose ``None`` is where Cyclone DDS' binding allows it;
    ``False``: through its Python classes, 0.06 ms a message each way); the wire's bytes are the
    same either way."""
    layout = spec.layout if isinstance(spec, _QueueSpec) else spec[2]
    if role not in layout.publishes:
        raise ValueError(f"role {role!r}: one of {', '.join(map(repr, layout.publishes))}")
    if isinstance(spec, _QueueSpec):
        return _QueueEnd(spec, role)
    return _DdsEnd(spec[1], role, layout, spec[3] if raw is None else raw)


class _QueueEnd:
    def __init__(self, spec: _QueueSpec, role: str):
        self._inbox = spec.inboxes[role]
        self._own = spec.layout.publishes[role]
        self._to = {t: [spec.inboxes[r] for r in spec.layout.readers(t)] for t in self._own}

    def publish(self, topic: str, data: bytes) -> None:
        if topic not in self._own:
            raise ValueError(f"topic {topic!r} is not one this side publishes: {self._own}")
        for inbox in self._to[topic]:
            inbox.put((topic, data))

    def receive(self, timeout: float | None):
        out = []
        try:
            out.append(self._inbox.get(timeout=timeout))
            while True:
                out.append(self._inbox.get_nowait())
        except queue.Empty:
            pass
        now = time.perf_counter()
        return [(topic, data, now) for topic, data in out]

    def wait_matched(self, timeout: float) -> None:
        """Nothing to discover between queues."""

    def close(self) -> None:
        pass


def _dds_types():
    """The IDL structs of the messages (ROS 2's type names), built on first use."""
    from dataclasses import dataclass as dc

    import cyclonedds.idl.annotations as annotate
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import array, float64, int32, sequence, uint32

    def struct(ros, fields):
        cls = type(ros.split("/")[-1], (IdlStruct,), {"__annotations__": fields},
                   typename=dds_type_name(ros))
        return annotate.final(dc(cls))

    Time = struct("builtin_interfaces/msg/Time", dict(sec=int32, nanosec=uint32))
    Header = struct("std_msgs/msg/Header", dict(stamp=Time, frame_id=str))
    V3 = struct("geometry_msgs/msg/Vector3", dict(x=float64, y=float64, z=float64))
    Pt = struct("geometry_msgs/msg/Point", dict(x=float64, y=float64, z=float64))
    Q = struct("geometry_msgs/msg/Quaternion", dict(x=float64, y=float64, z=float64, w=float64))
    Pose = struct("geometry_msgs/msg/Pose", dict(position=Pt, orientation=Q))
    Twist = struct(TWIST, dict(linear=V3, angular=V3))
    PoseC = struct("geometry_msgs/msg/PoseWithCovariance",
                   dict(pose=Pose, covariance=array[float64, 36]))
    TwistC = struct("geometry_msgs/msg/TwistWithCovariance",
                    dict(twist=Twist, covariance=array[float64, 36]))
    Odometry = struct(ODOMETRY, dict(header=Header, child_frame_id=str, pose=PoseC,
                                     twist=TwistC))
    JointState = struct(JOINT_STATE, dict(header=Header, name=sequence[str],
                                          position=sequence[float64],
                                          velocity=sequence[float64], effort=sequence[float64]))
    PoseStamped = struct("geometry_msgs/msg/PoseStamped", dict(header=Header, pose=Pose))
    Path = struct(PATH, dict(header=Header, poses=sequence[PoseStamped]))
    return {ODOMETRY: Odometry, JOINT_STATE: JointState, TWIST: Twist, PATH: Path}


def _raw_dds():
    """Cyclone DDS' Python binding's own calls that write and take a sample's CDR bytes (its
    ``DataWriter.write`` and ``DataReader.take`` wrap them in a conversion to and from its
    Python classes: 0.06 ms each way for an ``Odometry``); ``None`` where this binding has none
    (then the public calls carry the same bytes)."""
    try:
        from cyclonedds._clayer import ddspy_take, ddspy_write
    except ImportError:
        return None
    return ddspy_write, ddspy_take


class _DdsEnd:
    """One side's DDS participant. ``raw``: its CDR bytes written and taken as they are
    (:func:`_raw_dds`; ``None``: where the binding has the calls); ``False``: through the
    binding's Python classes. Both put the same bytes on the wire (the binding's own write pads
    them to four bytes, as this does)."""

    def __init__(self, domain: int, role: str, layout: Layout = SINGLE, raw: bool | None = None):
        require_cyclonedds()
        from cyclonedds.core import ReadCondition, SampleState, WaitSet
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        self._duration = duration
        types = _dds_types()
        qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=100)),
                  Policy.History.KeepLast(10), Policy.Durability.Volatile,
                  Policy.DataRepresentation(use_cdrv0_representation=True))
        self._dp = DomainParticipant(domain)
        own, other = layout.publishes[role], layout.reads[role]
        topic = {name: Topic(self._dp, "rt" + name, types[layout.topics[name]], qos=qos)
                 for name in (*own, *other)}
        self._types = {name: types[layout.topics[name]] for name in own}
        self._writers = {name: DataWriter(self._dp, topic[name], qos=qos) for name in own}
        self._readers = {name: DataReader(self._dp, topic[name], qos=qos) for name in other}
        self._ws = WaitSet(self._dp)
        for r in self._readers.values():
            self._ws.attach(ReadCondition(r, SampleState.NotRead))
        calls = _raw_dds() if raw is not False else None
        if raw and calls is None:
            raise ValueError("this Cyclone DDS binding has no raw write and take")
        self._raw = calls
        if calls is not None:
            from cyclonedds.core import DDSException, InstanceState, ViewState

            self._error = DDSException
            self._mask = SampleState.Any | ViewState.Any | InstanceState.Any

    def publish(self, topic: str, data: bytes) -> None:
        if topic not in self._writers:
            raise ValueError(f"topic {topic!r} is not one this side publishes: "
                             f"{tuple(self._writers)}")
        if self._raw is None:
            self._writers[topic].write(self._types[topic].deserialize(data))
            return
        ret = self._raw[0](self._writers[topic]._ref, data.ljust(-(-len(data) // 4) * 4, b"\0"))
        if ret < 0:
            raise self._error(ret, f"writing {topic}")

    def receive(self, timeout: float | None):
        if timeout is None or timeout > 0:
            wait = 2**62 if timeout is None else int(timeout * 1e9)
            self._ws.wait(wait)
        out = []
        for name, r in self._readers.items():
            if self._raw is None:
                for s in r.take(N=64):
                    if hasattr(s, "serialize"):  # not an instance-state notice (a peer left)
                        out.append((name, s.serialize(), time.perf_counter()))
                continue
            got = self._raw[1](r._ref, self._mask, 64)
            if isinstance(got, int):
                raise self._error(got, f"taking {name}")
            now = time.perf_counter()
            out += [(name, bytes(data), now) for data, info in got if info.valid_data]
        return out

    def wait_matched(self, timeout: float) -> None:
        """Wait until DDS' discovery matched every topic both ways (a reliable, volatile message
        sent before it is lost); a ``TimeoutError`` after ``timeout`` s."""
        limit = time.monotonic() + timeout
        while not (all(w.get_matched_subscriptions() for w in self._writers.values())
                   and all(r.get_matched_publications() for r in self._readers.values())):
            if time.monotonic() > limit:
                raise TimeoutError(f"DDS discovery found no peer within {timeout} s (is the other "
                                   f"side on the same domain? a firewall between them?)")
            time.sleep(0.01)

    def close(self) -> None:
        self._ws = self._readers = self._writers = None
        self._dp = None
