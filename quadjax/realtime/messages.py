"""ROS 2 messages on the wire: plain CDR (XCDR1, little-endian) of the topics a robot's loop uses.

The encoding is written here (a few hundred bytes a message, no ROS install); its bytes are those
ROS 2 puts on the wire (``rmw_cyclonedds`` reads and writes XCDR1): the tests compare them with
``rosbags``' serializer, an independent implementation of ROS 2's CDR. Layout: the 4-byte
encapsulation header ``00 01 00 00`` (CDR, little-endian), then the fields in declaration order,
each primitive aligned to its size (8 at most) counted from the byte after the header; a string is
its length with the terminating NUL (uint32), its bytes and the NUL; a sequence its count (uint32)
and its elements; a fixed array its elements alone.

The messages (all standard ROS 2 types, so ``ros2 topic echo`` decodes them with no package of
ours):

- ``nav_msgs/msg/Odometry`` (the vehicle's state on ``/cf1/odom``, the deck's on ``/ugv/odom``):
  pose in ``header.frame_id`` (``"odom"``, the world frame of REP 105: x, y level, z up), twist in
  ``child_frame_id``'s body frame (``"cf1/base_link"``: x forward, z up), as the message's own
  definition says: the linear velocity is ``R^T v`` of quadjax's world velocity, the angular one
  the body rates. ROS orders the quaternion x-y-z-w, quadjax w-x-y-z.
- ``sensor_msgs/msg/JointState`` (the command on ``/cf1/rotor_thrust``): the four rotors as joints
  ``rotor1`` ... ``rotor4`` (the order of :func:`quadjax.dynamics.torque_map`) with their
  thrusts (N) in ``effort``, ``header.stamp`` the stamp of the measurement the command answers.
- ``geometry_msgs/msg/Twist`` (the UGV's velocity command on ``/ugv/cmd_vel``).
- ``nav_msgs/msg/Path`` (a fleet's vehicle's plan on ``/cf{i}/plan``, what its neighbours keep
  away from: :func:`quadjax.fleets.vehicle_publish`): ``header`` the period's stamp in frame
  ``"odom"``, one ``geometry_msgs/msg/PoseStamped`` a node ``j = 0 ... N``, stamped
  ``t + j ts``, its position the node's, its orientation the identity (the plan of positions
  only). The poses' own ``frame_id`` is ``"odom"`` as well, except a vehicle resting on its pad
  (its neighbours keep away from it whatever their order): ``"odom/resting"``
  (:data:`RESTING_FRAME`; a display of the path reads the path's frame only). A vehicle with no
  usable plan (its measurement or its plan not finite) publishes a path of no poses.

Stamps are the simulated time of the plant (``use_sim_time``): ``stamp = k ts`` at control step
``k``, so a command is matched to its measurement exactly.
"""

from __future__ import annotations

import math
import struct

import numpy as np

__all__ = [
    "ODOMETRY", "JOINT_STATE", "TWIST", "TYPES", "dds_type_name", "encode_odometry",
    "decode_odometry", "encode_command", "decode_command", "encode_twist", "decode_twist",
    "odometry_from_state", "state_from_odometry", "ROTORS", "PATH", "RESTING_FRAME",
    "encode_plan", "decode_plan", "odometry_pose_twist",
]

ODOMETRY = "nav_msgs/msg/Odometry"
JOINT_STATE = "sensor_msgs/msg/JointState"
TWIST = "geometry_msgs/msg/Twist"
PATH = "nav_msgs/msg/Path"
TYPES = (ODOMETRY, JOINT_STATE, TWIST, PATH)
#: the poses' frame of a plan whose vehicle rests on its pad (positions in ``"odom"`` still)
RESTING_FRAME = "odom/resting"
#: the command's joint names, the rotors in quadjax's order
ROTORS = ("rotor1", "rotor2", "rotor3", "rotor4")
_HEADER = b"\x00\x01\x00\x00"  # CDR_LE, no options


def dds_type_name(ros_type: str) -> str:
    """The DDS type name ROS 2 gives a message type: ``pkg/msg/Type`` -> ``pkg::msg::dds_::Type_``."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


class _Writer:
    def __init__(self):
        self.buf = bytearray()

    def _align(self, n):
        self.buf += b"\x00" * (-len(self.buf) % n)

    def u32(self, v):
        self._align(4)
        self.buf += struct.pack("<I", v)

    def i32(self, v):
        self._align(4)
        self.buf += struct.pack("<i", v)

    def f64s(self, values):
        self._align(8)
        self.buf += struct.pack(f"<{len(values)}d", *values)

    def string(self, s):
        b = s.encode()
        self.u32(len(b) + 1)
        self.buf += b + b"\x00"

    def stamp(self, t, frame_id):
        # builtin_interfaces/Time: sec (int32) and nanosec (uint32), nanosec in [0, 1e9)
        ns = round(t * 1e9)
        self.i32(ns // 1_000_000_000)
        self.u32(ns % 1_000_000_000)
        self.string(frame_id)

    def f64_seq(self, values):
        self.u32(len(values))
        if len(values):
            self.f64s(values)

    def bytes(self):
        return _HEADER + bytes(self.buf)


class _Reader:
    def __init__(self, data: bytes):
        if len(data) < 4 or data[:2] != b"\x00\x01":
            raise ValueError(f"not a little-endian plain-CDR message (header {data[:4].hex()!r}, "
                             f"expected '00010000')")
        self.data = memoryview(data)[4:]
        self.pos = 0

    def _align(self, n):
        self.pos += -self.pos % n

    def _take(self, fmt, size, align):
        self._align(align)
        if self.pos + size > len(self.data):
            raise ValueError("truncated CDR message")
        v = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += size
        return v

    def u32(self):
        return self._take("<I", 4, 4)[0]

    def i32(self):
        return self._take("<i", 4, 4)[0]

    def f64s(self, n):
        return self._take(f"<{n}d", 8 * n, 8) if n else ()

    def string(self):
        n = self.u32()
        if n == 0 or self.pos + n > len(self.data):
            raise ValueError("bad CDR string")
        s = bytes(self.data[self.pos:self.pos + n - 1]).decode()
        self.pos += n
        return s

    def stamp(self):
        sec, nsec = self.i32(), self.u32()
        return sec + nsec * 1e-9, self.string()

    def f64_seq(self):
        return self.f64s(self.u32())


def encode_odometry(t: float, frame_id: str, child_frame_id: str, position, orientation_xyzw,
                    linear, angular, pose_covariance=None, twist_covariance=None) -> bytes:
    """``nav_msgs/msg/Odometry`` at stamp ``t`` (s): position (3,), orientation (4,) x-y-z-w,
    the twist's linear and angular (3,) parts in ``child_frame_id``'s frame; covariances (36,)
    row-major (zeros when ``None``)."""
    w = _Writer()
    w.stamp(t, frame_id)
    w.string(child_frame_id)
    zeros = (0.0,) * 36
    w.f64s([*map(float, position), *map(float, orientation_xyzw)])
    w.f64s(zeros if pose_covariance is None else [float(c) for c in pose_covariance])
    w.f64s([*map(float, linear), *map(float, angular)])
    w.f64s(zeros if twist_covariance is None else [float(c) for c in twist_covariance])
    return w.bytes()


def decode_odometry(data: bytes) -> dict:
    """The fields of an ``nav_msgs/msg/Odometry`` message (``t``, ``frame_id``,
    ``child_frame_id``, ``position``, ``orientation_xyzw``, ``linear``, ``angular``,
    ``pose_covariance``, ``twist_covariance``, NumPy arrays)."""
    r = _Reader(data)
    t, frame = r.stamp()
    child = r.string()
    pose = np.array(r.f64s(7))
    pose_cov = np.array(r.f64s(36))
    twist = np.array(r.f64s(6))
    twist_cov = np.array(r.f64s(36))
    return dict(t=t, frame_id=frame, child_frame_id=child, position=pose[:3],
                orientation_xyzw=pose[3:], linear=twist[:3], angular=twist[3:],
                pose_covariance=pose_cov, twist_covariance=twist_cov)


def encode_command(t: float, thrust, frame_id: str = "cf1/base_link") -> bytes:
    """``sensor_msgs/msg/JointState``: the four rotor thrusts (N) as the ``effort`` of joints
    ``rotor1`` ... ``rotor4`` (position and velocity empty), at stamp ``t`` (s)."""
    thrust = [float(f) for f in thrust]
    if len(thrust) != len(ROTORS):
        raise ValueError(f"a command has {len(ROTORS)} rotor thrusts, not {len(thrust)}")
    w = _Writer()
    w.stamp(t, frame_id)
    w.u32(len(ROTORS))
    for name in ROTORS:
        w.string(name)
    w.f64_seq([])
    w.f64_seq([])
    w.f64_seq(thrust)
    return w.bytes()


def decode_command(data: bytes) -> dict:
    """``t``, ``frame_id`` and ``thrust`` (4,) of a command (:func:`encode_command`); a message
    whose joints are not the four rotors in order is a ``ValueError``."""
    r = _Reader(data)
    t, frame = r.stamp()
    names = tuple(r.string() for _ in range(r.u32()))
    r.f64_seq()
    r.f64_seq()
    effort = np.array(r.f64_seq())
    if names != ROTORS or effort.shape != (4,):
        raise ValueError(f"a rotor command names the joints {ROTORS} with 4 efforts; this one "
                         f"names {names} with {effort.size}")
    return dict(t=t, frame_id=frame, thrust=effort)


def encode_twist(linear, angular) -> bytes:
    """``geometry_msgs/msg/Twist``: linear (3,) m/s and angular (3,) rad/s."""
    w = _Writer()
    w.f64s([*map(float, linear), *map(float, angular)])
    return w.bytes()


def decode_twist(data: bytes) -> dict:
    """``linear`` and ``angular`` (3,) of a ``geometry_msgs/msg/Twist``."""
    v = np.array(_Reader(data).f64s(6))
    return dict(linear=v[:3], angular=v[3:])


def _pose_records(frame_len: int) -> np.dtype:
    """The CDR layout of one ``PoseStamped`` whose frame id has ``frame_len`` bytes (NUL
    included), starting 8-aligned: stamp, frame id, then the pose's seven doubles 8-aligned."""
    off = 12 + frame_len
    off += -off % 8
    return np.dtype({"names": ["sec", "nanosec", "len", "frame", "pose"],
                     "formats": ["<i4", "<u4", "<u4", f"S{frame_len}", ("<f8", 7)],
                     "offsets": [0, 4, 8, 12, off], "itemsize": off + 56})


def encode_plan(t: float, plan, ts: float, resting: bool = False) -> bytes:
    """``nav_msgs/msg/Path``: a fleet's vehicle's plan ``plan`` (N + 1, 3) (world positions, m;
    node ``j`` at ``t + j ts``) published at its period's time ``t``; ``resting``: the vehicle
    rests on its pad. A plan with a non-finite entry is no plan: a path of no poses. The poses
    are written as one NumPy record array (0.03 ms for N = 100 against 0.4 ms pose by pose)."""
    plan = np.asarray(plan, float)
    if plan.ndim != 2 or plan.shape[1] != 3:
        raise ValueError(f"a plan has shape (N + 1, 3), not {plan.shape}")
    if not np.all(np.isfinite(plan)):
        plan = plan[:0]
    frame = (RESTING_FRAME if resting else "odom").encode() + b"\x00"
    w = _Writer()
    w.stamp(t, "odom")
    w.u32(len(plan))
    # the poses start 8-aligned: the header in frame "odom" and the count are 24 bytes
    rec = np.zeros(len(plan), _pose_records(len(frame)))
    k0 = round(t / ts)  # the nodes' stamps on the period grid, exactly
    ns = np.round((k0 + np.arange(len(plan))) * ts * 1e9).astype(np.int64)
    rec["sec"], rec["nanosec"] = ns // 1_000_000_000, ns % 1_000_000_000
    rec["len"], rec["frame"] = len(frame), frame
    rec["pose"][:, :3], rec["pose"][:, 6] = plan, 1.0
    return w.bytes() + rec.tobytes()


def decode_plan(data: bytes) -> dict:
    """``t`` (the period's stamp), ``plan`` (m, 3) (m = 0: no usable plan), ``stamps`` (m,)
    and ``resting`` (a pose in frame :data:`RESTING_FRAME`) of a ``nav_msgs/msg/Path``
    (:func:`encode_plan`'s, or any other's: poses of different frame ids pose by pose)."""
    r = _Reader(data)
    t, _ = r.stamp()
    n = r.u32()
    body = r.data[r.pos:]
    if n and r.pos % 8 == 0 and len(body) >= 12:
        frame_len = int(np.frombuffer(body[8:12], "<u4")[0])
        dtype = _pose_records(max(frame_len, 1))
        if frame_len >= 1 and len(body) == n * dtype.itemsize \
                and body[12 + frame_len - 1] == 0:
            rec = np.frombuffer(body, dtype)
            if np.all(rec["len"] == frame_len) and np.all(rec["frame"] == rec["frame"][0]):
                return dict(t=t, plan=rec["pose"][:, :3].copy(),
                            stamps=rec["sec"] + rec["nanosec"] * 1e-9,
                            resting=bytes(rec["frame"][0]) == RESTING_FRAME.encode())
    plan, stamps, frames = np.zeros((n, 3)), np.zeros(n), set()
    for j in range(n):
        stamps[j], frame = r.stamp()
        frames.add(frame)
        plan[j] = r.f64s(7)[:3]
    return dict(t=t, plan=plan, stamps=stamps, resting=RESTING_FRAME in frames)


def odometry_pose_twist(data: bytes) -> tuple[float, tuple, tuple]:
    """``(t, pose, twist)`` of an ``Odometry``: its stamp (s), its pose (7,) (position, then the
    orientation x-y-z-w) and its twist (6,) (linear, then angular) as tuples of floats: what a
    control loop reads of each message, without :func:`decode_odometry`'s arrays and frame names
    (the same checks: header, strings, length)."""
    r = _Reader(data)
    t, _ = r.stamp()
    n = r.u32()
    if n == 0 or r.pos + n > len(r.data):
        raise ValueError("bad CDR string")
    r.pos += n
    pose = r.f64s(7)
    r.pos += 8 * 36  # the pose's covariance (8-aligned after the pose)
    twist = r.f64s(6)
    if r.pos + 8 * 36 > len(r.data):
        raise ValueError("truncated CDR message")
    return t, pose, twist


def _rotation(w, x, y, z):
    """The rotation matrix of the quaternion w-x-y-z normalised, as three rows of floats (a
    message's few products cost less in Python than through NumPy); ``None`` for a zero or
    non-finite quaternion."""
    n2 = w * w + x * x + y * y + z * z
    if not (math.isfinite(n2) and n2 > 0):
        return None
    s = 1.0 / math.sqrt(n2)
    w, x, y, z = w * s, x * s, y * s, z * s
    return ((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)))


def odometry_from_state(x, t: float, frame_id: str = "odom",
                        child_frame_id: str = "cf1/base_link") -> bytes:
    """The ``Odometry`` of quadjax's state ``x`` (13,) (world position, quaternion w-x-y-z, world
    velocity, body rates) at stamp ``t``."""
    x = np.asarray(x, float)
    q = x[3:7]
    R, v = _rotation(*q.tolist()), x[7:10].tolist()
    v_body = ((math.nan,) * 3 if R is None  # the body frame: R^T v
              else [R[0][j] * v[0] + R[1][j] * v[1] + R[2][j] * v[2] for j in range(3)])
    return encode_odometry(t, frame_id, child_frame_id, x[:3], [q[1], q[2], q[3], q[0]], v_body,
                           x[10:13])


def state_from_odometry(data: bytes) -> tuple[np.ndarray, float]:
    """``(x (13,), t)``: quadjax's state from an ``Odometry`` (:func:`odometry_from_state`'s
    inverse; the quaternion as sent, the velocity rotated back to the world frame)."""
    t, (px, py, pz, qx, qy, qz, qw), (vx, vy, vz, wx, wy, wz) = odometry_pose_twist(data)
    R = _rotation(qw, qx, qy, qz)
    v = ((math.nan,) * 3 if R is None
         else [r[0] * vx + r[1] * vy + r[2] * vz for r in R])
    return np.array([px, py, pz, qw, qx, qy, qz, *v, wx, wy, wz]), t


def deck_odometry(position, heading: float, velocity, yaw_rate: float, t: float) -> bytes:
    """The deck's ``Odometry`` on ``/ugv/odom``: the platform centre's position at its top surface
    (:func:`quadjax.environment.ugv_position`), its heading as a yaw quaternion, its velocity in
    its own frame (``ugv/base_link``) and its yaw rate."""
    c, s = math.cos(heading), math.sin(heading)
    v = np.asarray(velocity, float)
    v_body = [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]
    return encode_odometry(t, "odom", "ugv/base_link", position,
                           [0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2)], v_body,
                           [0.0, 0.0, yaw_rate])


def ugv_state(odometry: dict) -> np.ndarray:
    """A cooperative UGV's state (4,) ``[X, Y, psi, s]`` from its decoded ``/ugv/odom``
    (:func:`decode_odometry` of :func:`deck_odometry`): the position's x and y, the heading from
    the yaw quaternion, the speed as the body frame's forward velocity."""
    qx, qy, qz, qw = (float(c) for c in odometry["orientation_xyzw"])
    psi = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
    p = odometry["position"]
    return np.array([p[0], p[1], psi, odometry["linear"][0]])


def ugv_velocity(g, command, ts: float) -> tuple[list, list]:
    """The ``Twist`` (linear, angular) of a cooperative UGV's command ``[a, r]`` (m/s^2, rad/s)
    from its reported state ``g`` ``[X, Y, psi, s]``: the speed to reach by the period's end,
    ``s + a ts``, forward, and the yaw rate about z (a UGV's velocity servo turns it back into
    the acceleration over the period: :meth:`quadjax.worlds.native.PlantWorld.command_ugv`)."""
    a, r = command
    return [float(g[3]) + float(a) * ts, 0.0, 0.0], [0.0, 0.0, float(r)]
