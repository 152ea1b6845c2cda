"""Rotations: unit quaternions (scalar first, ``(w, x, y, z)``), rotation matrices and ZYX angles.

Every function is a pure ``jax.numpy`` function of a single rotation: batch with ``jax.vmap``.
All are differentiable; the ones with a removable singularity (Rodrigues at zero angle) use the
double-``where`` trick so that their gradients stay finite there.

Equation numbers refer to the seed thesis, chapter 2 and section 4.2.1.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = [
    "IDENTITY_QUAT",
    "chordal_distance_sq",
    "identity_deviation",
    "identity_deviation_sq",
    "quat_conjugate",
    "quat_multiply",
    "quat_normalize",
    "quat_to_rotmat",
    "quat_to_rpy",
    "rodrigues",
    "rot_x",
    "rot_y",
    "rot_z",
    "rotmat_to_rpy",
    "rpy_to_quat",
    "rpy_to_rotmat",
    "skew",
]

IDENTITY_QUAT = (1.0, 0.0, 0.0, 0.0)


def skew(w):
    """Skew-symmetric matrix ``[w]x`` with ``[w]x v = w x v`` (2.2.6). ``w``: (3,) -> (3, 3)."""
    w = jnp.asarray(w)
    z = jnp.zeros_like(w[0])
    return jnp.stack(
        [
            jnp.stack([z, -w[2], w[1]]),
            jnp.stack([w[2], z, -w[0]]),
            jnp.stack([-w[1], w[0], z]),
        ]
    )


def quat_multiply(p, q):
    """Hamilton product ``p o q`` of two quaternions (2.2.2), scalar first. (4,), (4,) -> (4,)."""
    p = jnp.asarray(p)
    q = jnp.asarray(q)
    pw, pv = p[0], p[1:]
    qw, qv = q[0], q[1:]
    w = pw * qw - jnp.dot(pv, qv)
    v = pw * qv + qw * pv + jnp.cross(pv, qv)
    return jnp.concatenate([w[None], v])


def quat_conjugate(q):
    """Conjugate ``q' = (w, -x, -y, -z)``; the inverse of a unit quaternion."""
    q = jnp.asarray(q)
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_normalize(q):
    """Project onto the unit sphere ``q / |q|``. Assumes ``|q| > 0`` (true for any integrated attitude)."""
    q = jnp.asarray(q)
    return q / jnp.sqrt(jnp.sum(q * q))


def quat_to_rotmat(q):
    """Rotation matrix ``R(q) = I + 2 w [e]x + 2 [e]x^2`` of a unit quaternion (2.2.7).

    ``R`` maps body-frame coordinates to world-frame coordinates (``p_w = R p_b``). ``q`` and ``-q``
    give the same matrix (double cover).
    """
    q = jnp.asarray(q)
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.stack(
        [
            jnp.stack([w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z]),
        ]
    )


def rot_x(alpha):
    """Elementary rotation about x by ``alpha`` rad (2.1.3)."""
    c, s = jnp.cos(alpha), jnp.sin(alpha)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def rot_y(beta):
    """Elementary rotation about y by ``beta`` rad (2.1.4)."""
    c, s = jnp.cos(beta), jnp.sin(beta)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])])


def rot_z(gamma):
    """Elementary rotation about z by ``gamma`` rad (2.1.5)."""
    c, s = jnp.cos(gamma), jnp.sin(gamma)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def rpy_to_rotmat(rpy):
    """ZYX roll-pitch-yaw ``(phi, theta, psi)`` to ``R = Rz(psi) Ry(theta) Rx(phi)`` (2.1.14)."""
    rpy = jnp.asarray(rpy)
    return rot_z(rpy[2]) @ rot_y(rpy[1]) @ rot_x(rpy[0])


def rotmat_to_rpy(R):
    """Rotation matrix to ZYX roll-pitch-yaw (2.1.16); valid away from gimbal lock ``|theta| = pi/2``."""
    R = jnp.asarray(R)
    phi = jnp.arctan2(R[2, 1], R[2, 2])
    theta = jnp.arcsin(jnp.clip(-R[2, 0], -1.0, 1.0))
    psi = jnp.arctan2(R[1, 0], R[0, 0])
    return jnp.stack([phi, theta, psi])


def quat_to_rpy(q):
    """Unit quaternion to ZYX roll-pitch-yaw (2.2.8). (4,) -> (3,) rad."""
    q = jnp.asarray(q)
    w, x, y, z = q[0], q[1], q[2], q[3]
    phi = jnp.arctan2(2 * y * z + 2 * w * x, w * w - x * x - y * y + z * z)
    theta = jnp.arcsin(jnp.clip(2 * w * y - 2 * x * z, -1.0, 1.0))
    psi = jnp.arctan2(2 * x * y + 2 * w * z, w * w + x * x - y * y - z * z)
    return jnp.stack([phi, theta, psi])


def rpy_to_quat(rpy):
    """ZYX roll-pitch-yaw to the unit quaternion with non-negative scalar part."""
    rpy = jnp.asarray(rpy)
    cr, sr = jnp.cos(rpy[0] / 2), jnp.sin(rpy[0] / 2)
    cp, sp = jnp.cos(rpy[1] / 2), jnp.sin(rpy[1] / 2)
    cy, sy = jnp.cos(rpy[2] / 2), jnp.sin(rpy[2] / 2)
    q = jnp.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    # the half-angle product can land in w < 0 (e.g. roll and yaw near pi): pick the w >= 0 cover
    return jnp.where(q[0] < 0, -q, q)


def rodrigues(rotvec):
    """Rotation matrix ``exp([w]x)`` of a rotation vector ``w = theta * e`` (2.2.5).

    Finite value and gradient at ``w = 0`` (double-``where`` on the angle).
    """
    rotvec = jnp.asarray(rotvec)
    sq = jnp.sum(rotvec * rotvec)
    small = sq < 1e-12
    sq_safe = jnp.where(small, 1.0, sq)
    theta = jnp.sqrt(sq_safe)
    a = jnp.where(small, 1.0 - sq / 6.0, jnp.sin(theta) / theta)
    b = jnp.where(small, 0.5 - sq / 24.0, (1.0 - jnp.cos(theta)) / sq_safe)
    K = skew(rotvec)
    return jnp.eye(3, dtype=rotvec.dtype) + a * K + b * (K @ K)


def chordal_distance_sq(q, q_ref):
    """Squared chordal (Frobenius) distance ``|q - q_ref|^2`` (4.2.6). Not invariant to ``q -> -q``."""
    d = jnp.asarray(q) - jnp.asarray(q_ref)
    return jnp.sum(d * d)


def identity_deviation(q, q_ref):
    """Attitude error 4-vector ``1_q - q' o q_ref`` (4.2.7-4.2.8), zero iff ``q == q_ref``.

    This is the residual the NMPC weights with ``c_q``; its squared norm is the deviation-from-identity
    metric. For a rotation by angle ``a`` between ``q`` and ``q_ref`` its norm is ``2 sin(a / 4)``
    (with the scalar part ``cos(a / 2)`` of the relative rotation taken as is, no sign flip).
    """
    one = jnp.zeros(4, dtype=jnp.result_type(q, q_ref)).at[0].set(1.0)
    return one - quat_multiply(quat_conjugate(q), q_ref)


def identity_deviation_sq(q, q_ref):
    """Squared deviation-from-identity distance ``|1_q - q' o q_ref|^2`` (4.2.7)."""
    e = identity_deviation(q, q_ref)
    return jnp.sum(e * e)
