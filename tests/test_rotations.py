"""SO(3) identities of ``quadjax.rotations`` under hypothesis-generated inputs (thesis chapter 2).

Oracles: the group axioms (orthogonality, determinant, homomorphism), numpy's ``cross``, scipy's
matrix exponential for Rodrigues, closed-form elementary rotations, and the half-angle formula for
the deviation-from-identity metric. Every kernel is jitted once at module level on fixed shapes.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from hypothesis import given
from hypothesis import strategies as st

from quadjax import rotations as rot

# -------------------------------------------------------------------------------------------------
# jitted kernels (compiled once per shape for the whole module)
quat_to_rotmat = jax.jit(rot.quat_to_rotmat)
quat_multiply = jax.jit(rot.quat_multiply)
quat_conjugate = jax.jit(rot.quat_conjugate)
quat_normalize = jax.jit(rot.quat_normalize)
quat_to_rpy = jax.jit(rot.quat_to_rpy)
rpy_to_quat = jax.jit(rot.rpy_to_quat)
rpy_to_rotmat = jax.jit(rot.rpy_to_rotmat)
rotmat_to_rpy = jax.jit(rot.rotmat_to_rpy)
rodrigues = jax.jit(rot.rodrigues)
skew = jax.jit(rot.skew)
rot_x = jax.jit(rot.rot_x)
rot_y = jax.jit(rot.rot_y)
rot_z = jax.jit(rot.rot_z)
identity_deviation = jax.jit(rot.identity_deviation)
identity_deviation_sq = jax.jit(rot.identity_deviation_sq)
chordal_distance_sq = jax.jit(rot.chordal_distance_sq)

#: float64 round-off tolerance for compositions of a handful of trig/products.
TOL = 1e-12
#: looser tolerance for angle extraction (arcsin loses digits as |pitch| -> 1.4).
ANGLE_TOL = 1e-9

# -------------------------------------------------------------------------------------------------
# strategies
_unit_interval = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)


def _normalized(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


unit_quats = (
    st.lists(_unit_interval, min_size=4, max_size=4)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(_normalized)
)
unit_vectors = (
    st.lists(_unit_interval, min_size=3, max_size=3)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(_normalized)
)
vectors = st.lists(
    st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False), min_size=3, max_size=3
).map(lambda v: np.asarray(v, dtype=np.float64))
angles = st.floats(-math.pi, math.pi, allow_nan=False, allow_infinity=False)
#: ZYX angles away from gimbal lock.
rpys = st.tuples(angles, st.floats(-1.4, 1.4), angles).map(lambda a: np.asarray(a, np.float64))


def _wrap(a):
    """Wrap angles to (-pi, pi] so that -pi and pi compare equal."""
    return np.angle(np.exp(1j * np.asarray(a)))


def _quat_from_axis_angle(e, theta):
    return np.concatenate([[math.cos(theta / 2)], math.sin(theta / 2) * np.asarray(e)])


def _assert_rotation(R):
    R = np.asarray(R)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=TOL)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=TOL)


# -------------------------------------------------------------------------------------------------
# rotation matrices are in SO(3)
@given(unit_quats)
def test_quat_to_rotmat_is_rotation(q):
    _assert_rotation(quat_to_rotmat(q))


@given(rpys)
def test_rpy_to_rotmat_is_rotation(rpy):
    _assert_rotation(rpy_to_rotmat(rpy))


@given(vectors)
def test_rodrigues_is_rotation(w):
    _assert_rotation(rodrigues(w))


@given(unit_quats)
def test_double_cover(q):
    np.testing.assert_allclose(quat_to_rotmat(q), quat_to_rotmat(-q), atol=TOL)


# -------------------------------------------------------------------------------------------------
# the Hamilton product is the group operation
@given(unit_quats, unit_quats)
def test_quat_multiply_is_homomorphism(p, q):
    lhs = quat_to_rotmat(quat_multiply(p, q))
    rhs = np.asarray(quat_to_rotmat(p)) @ np.asarray(quat_to_rotmat(q))
    np.testing.assert_allclose(lhs, rhs, atol=TOL)


@given(unit_quats, vectors)
def test_rotmat_equals_quaternion_sandwich(q, v):
    """``R(q) v`` is the vector part of ``q o (0, v) o q'`` (2.2.7)."""
    pure = np.concatenate([[0.0], v])
    sandwich = quat_multiply(quat_multiply(q, pure), quat_conjugate(q))
    np.testing.assert_allclose(sandwich[0], 0.0, atol=1e-11)
    np.testing.assert_allclose(sandwich[1:], np.asarray(quat_to_rotmat(q)) @ v, atol=1e-11)


def test_quat_multiply_basis_elements():
    """Hamilton's rules ``i j = k``, ``j k = i``, ``k i = j``, ``i i = -1``, scalar first."""
    one, i, j, k = np.eye(4)
    np.testing.assert_array_equal(quat_multiply(i, j), k)
    np.testing.assert_array_equal(quat_multiply(j, k), i)
    np.testing.assert_array_equal(quat_multiply(k, i), j)
    np.testing.assert_array_equal(quat_multiply(j, i), -k)
    np.testing.assert_array_equal(quat_multiply(i, i), -one)


@given(unit_quats)
def test_conjugate_is_inverse(q):
    np.testing.assert_allclose(quat_multiply(q, quat_conjugate(q)), [1.0, 0, 0, 0], atol=TOL)
    np.testing.assert_allclose(
        quat_to_rotmat(quat_conjugate(q)), np.asarray(quat_to_rotmat(q)).T, atol=TOL
    )


@given(st.lists(_unit_interval, min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1))
def test_quat_normalize(v):
    v = np.asarray(v, np.float64)
    np.testing.assert_allclose(quat_normalize(v), v / np.linalg.norm(v), atol=TOL)


# -------------------------------------------------------------------------------------------------
# roll-pitch-yaw conversions
@given(rpys)
def test_rpy_rotmat_round_trip(rpy):
    np.testing.assert_allclose(_wrap(rotmat_to_rpy(rpy_to_rotmat(rpy)) - rpy), 0.0, atol=ANGLE_TOL)


@given(rpys)
def test_rpy_quat_round_trip(rpy):
    np.testing.assert_allclose(_wrap(quat_to_rpy(rpy_to_quat(rpy)) - rpy), 0.0, atol=ANGLE_TOL)


@given(rpys)
def test_rpy_to_rotmat_matches_quaternion_path(rpy):
    np.testing.assert_allclose(rpy_to_rotmat(rpy), quat_to_rotmat(rpy_to_quat(rpy)), atol=TOL)


@given(rpys)
def test_rpy_to_quat_is_unit_with_nonnegative_scalar(rpy):
    """The documented contract: a unit quaternion in the ``w >= 0`` hemisphere."""
    q = np.asarray(rpy_to_quat(rpy))
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, atol=TOL)
    assert q[0] >= 0.0


def test_rpy_to_quat_hemisphere_at_large_angles():
    """Roll and yaw near pi with steep pitch: the raw half-angle formula gives ``w < 0`` here."""
    q = np.asarray(rpy_to_quat(np.array([3.0, -1.4, 3.0])))
    assert q[0] >= 0.0
    np.testing.assert_allclose(
        quat_to_rotmat(q), rpy_to_rotmat(np.array([3.0, -1.4, 3.0])), atol=TOL
    )


@given(unit_quats.filter(lambda q: abs(2 * q[0] * q[2] - 2 * q[1] * q[3]) < math.sin(1.4)))
def test_quat_to_rpy_matches_rotmat_path(q):
    np.testing.assert_allclose(
        _wrap(quat_to_rpy(q) - rotmat_to_rpy(quat_to_rotmat(q))), 0.0, atol=ANGLE_TOL
    )


@given(angles)
def test_rpy_single_axis(a):
    """A pure roll / pitch / yaw equals the matching elementary rotation (2.1.14)."""
    np.testing.assert_allclose(rpy_to_rotmat(np.array([a, 0.0, 0.0])), rot_x(a), atol=TOL)
    np.testing.assert_allclose(rpy_to_rotmat(np.array([0.0, a, 0.0])), rot_y(a), atol=TOL)
    np.testing.assert_allclose(rpy_to_rotmat(np.array([0.0, 0.0, a])), rot_z(a), atol=TOL)


# -------------------------------------------------------------------------------------------------
# elementary rotations and skew
@given(angles)
def test_elementary_rotations_analytic(a):
    c, s = math.cos(a), math.sin(a)
    np.testing.assert_allclose(rot_x(a), [[1, 0, 0], [0, c, -s], [0, s, c]], atol=TOL)
    np.testing.assert_allclose(rot_y(a), [[c, 0, s], [0, 1, 0], [-s, 0, c]], atol=TOL)
    np.testing.assert_allclose(rot_z(a), [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=TOL)
    # and the quaternion of the same axis-angle gives the same matrix
    for axis, R in zip(np.eye(3), (rot_x(a), rot_y(a), rot_z(a)), strict=True):
        np.testing.assert_allclose(quat_to_rotmat(_quat_from_axis_angle(axis, a)), R, atol=TOL)


def test_elementary_rotations_quarter_turns():
    """Right-handed: a quarter turn about x takes y to z, about y takes z to x, about z x to y."""
    ex, ey, ez = np.eye(3)
    h = math.pi / 2
    np.testing.assert_allclose(np.asarray(rot_x(h)) @ ey, ez, atol=TOL)
    np.testing.assert_allclose(np.asarray(rot_y(h)) @ ez, ex, atol=TOL)
    np.testing.assert_allclose(np.asarray(rot_z(h)) @ ex, ey, atol=TOL)


@given(vectors, vectors)
def test_skew_is_cross_product(w, v):
    np.testing.assert_allclose(np.asarray(skew(w)) @ v, np.cross(w, v), atol=1e-12)
    np.testing.assert_allclose(skew(w), -np.asarray(skew(w)).T, atol=0.0)


# -------------------------------------------------------------------------------------------------
# Rodrigues (2.2.5)
@given(unit_vectors, st.floats(-3.0, 3.0))
def test_rodrigues_matches_quaternion(e, theta):
    np.testing.assert_allclose(
        rodrigues(theta * e), quat_to_rotmat(_quat_from_axis_angle(e, theta)), atol=TOL
    )


@given(st.one_of(vectors, vectors.map(lambda v: 1e-7 * v), vectors.map(lambda v: 1e-3 * v)))
def test_rodrigues_matches_matrix_exponential(w):
    """Including the small-angle branch (|w|^2 < 1e-12) and just outside it."""
    np.testing.assert_allclose(rodrigues(w), scipy.linalg.expm(np.asarray(skew(w))), atol=1e-12)


def test_rodrigues_at_zero_is_identity():
    np.testing.assert_array_equal(rodrigues(np.zeros(3)), np.eye(3))


@pytest.mark.parametrize("mode", ["jacfwd", "jacrev"])
def test_rodrigues_jacobian_at_zero(mode):
    """``d(R(w) v)/dw`` at ``w = 0`` is ``-[v]x`` (from ``R ~ I + [w]x``); finite, no NaN."""
    v = np.array([0.3, -1.2, 0.7])
    jac = jax.jit(getattr(jax, mode)(lambda w: rot.rodrigues(w) @ v))(jnp.zeros(3))
    assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(jac, -np.asarray(skew(v)), atol=1e-14)


def test_rodrigues_scalar_gradient_at_zero_is_finite():
    v = np.array([0.3, -1.2, 0.7])
    g = jax.jit(jax.grad(lambda w: jnp.sum(rot.rodrigues(w) @ v)))(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, -np.ones(3) @ np.asarray(skew(v)), atol=1e-14)


_V = np.array([0.3, -1.2, 0.7])
_rodrigues_scalar = jax.jit(lambda w: jnp.sum(jnp.sin(rot.rodrigues(w) @ _V)))
_grad_rodrigues_scalar = jax.jit(jax.grad(lambda w: jnp.sum(jnp.sin(rot.rodrigues(w) @ _V))))


@given(
    st.one_of(vectors.filter(lambda v: np.linalg.norm(v) > 0.1), vectors.map(lambda v: 1e-3 * v))
)
def test_rodrigues_gradient_matches_finite_differences(w):
    """Central differences in float64, step 1e-6: truncation ~1e-12, round-off ~1e-10."""
    g = np.asarray(_grad_rodrigues_scalar(w))
    h = 1e-6
    fd = np.array(
        [(_rodrigues_scalar(w + h * e) - _rodrigues_scalar(w - h * e)) / (2 * h) for e in np.eye(3)]
    )
    np.testing.assert_allclose(g, fd, rtol=1e-6, atol=1e-8)


# -------------------------------------------------------------------------------------------------
# deviation from identity (4.2.7)-(4.2.8)
@given(unit_quats, unit_vectors, st.floats(0.0, 2 * math.pi))
def test_identity_deviation_norm_is_half_angle_chord(q, e, a):
    """``q_ref = q o exp(a e / 2)`` is a rotation by ``a`` from ``q``: ``|e| = 2 sin(a / 4)``."""
    q_ref = np.asarray(quat_multiply(q, _quat_from_axis_angle(e, a)))
    d = np.asarray(identity_deviation(q, q_ref))
    np.testing.assert_allclose(np.linalg.norm(d), 2 * math.sin(a / 4), atol=1e-12)
    np.testing.assert_allclose(
        identity_deviation_sq(q, q_ref), 4 * math.sin(a / 4) ** 2, atol=1e-12
    )


@given(unit_quats)
def test_identity_deviation_zero_at_reference(q):
    np.testing.assert_allclose(identity_deviation(q, q), 0.0, atol=TOL)
    np.testing.assert_allclose(identity_deviation_sq(q, q), 0.0, atol=TOL)
    # not invariant to the double cover (documented): -q is the farthest point
    np.testing.assert_allclose(identity_deviation_sq(q, -q), 4.0, atol=TOL)


@given(unit_quats)
def test_identity_deviation_sq_gradient_zero_at_reference(q):
    gq, gref = _grad_identity_deviation_sq(q, q)
    for g in (gq, gref):
        assert np.all(np.isfinite(g))
        np.testing.assert_allclose(g, 0.0, atol=TOL)


_grad_identity_deviation_sq = jax.jit(jax.grad(rot.identity_deviation_sq, argnums=(0, 1)))


@given(unit_quats, unit_quats)
def test_chordal_distance_sq(q, p):
    np.testing.assert_allclose(chordal_distance_sq(q, p), np.sum((q - p) ** 2), atol=TOL)
