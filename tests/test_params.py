"""``quadjax.params``: the Crazyflie preset (Tables 5.1/5.2), validation, the torque map (3.1.4).

The torque map is checked against an independent construction from the rotor positions: the moment
of a thrust ``(0, 0, T_i)`` applied at ``(x_i, y_i, 0)`` is the cross product computed by numpy,
plus the reaction yaw torque ``+/- c_tau T_i``.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax
from quadjax import QuadParams, crazyflie, hover_thrust, rotor_positions, torque_map

# Table 5.1 (agent parameters) and section 3.1 (rho); g is the usual 9.81 m/s^2.
TABLE_5_1 = dict(
    mass=0.027,
    arm_length=0.042,
    rotor_radius=0.023,
    inertia=(2.4e-5, 2.4e-5, 3.2e-5),
    c_tau=3.7e-3,
    drag=4e-4,
    gravity=9.81,
    rho=8.6,
)


def test_crazyflie_matches_table_5_1():
    p = crazyflie()
    for name, value in TABLE_5_1.items():
        np.testing.assert_array_equal(getattr(p, name), np.asarray(value), err_msg=name)


def test_crazyflie_thrust_box_table_5_2():
    """Per-rotor ``t_max = 2.6 m g / 4`` (~0.172 N); ``t_min = -t_max`` unless overridden."""
    p = crazyflie()
    t_max = 2.6 * 0.027 * 9.81 / 4
    np.testing.assert_allclose(p.t_max, t_max, rtol=1e-15)
    np.testing.assert_allclose(p.t_max, 0.172, atol=5e-4)
    np.testing.assert_array_equal(p.t_min, -p.t_max)
    p0 = crazyflie(t_min=0.0)
    np.testing.assert_array_equal(p0.t_min, 0.0)
    np.testing.assert_array_equal(p0.t_max, p.t_max)


def test_t_max_does_not_follow_mass_override():
    """The rotor limit is a property of the rotor (documented): a heavier frame keeps it."""
    p = crazyflie(mass=0.054)
    np.testing.assert_array_equal(p.t_max, crazyflie().t_max)
    np.testing.assert_array_equal(p.mass, 0.054)


def test_per_rotor_thrust_box():
    """A (4,) box is accepted and ``t_min`` defaults to its negative."""
    t_max = np.array([0.17, 0.16, 0.15, 0.17])
    p = crazyflie(t_max=t_max)
    np.testing.assert_array_equal(p.t_min, -t_max)


def test_hover_thrust():
    p = crazyflie()
    np.testing.assert_allclose(hover_thrust(p), 0.027 * 9.81 / 4, rtol=1e-15)


def test_dtypes_follow_x64():
    p = crazyflie()
    assert all(leaf.dtype == jnp.float64 for leaf in jax.tree.leaves(p))


def test_leaves_are_all_arrays():
    leaves = jax.tree.leaves(crazyflie())
    # ten physical fields of Table 5.1 / 5.2, the motor lag and its spin-down ratio, the thrust
    # curve, the speed limits, the speed command step and the landing gear's leg length
    assert len(leaves) == 17
    assert all(isinstance(leaf, jax.Array) for leaf in leaves)
    assert all(eqx.is_array(leaf) for leaf in leaves)


# -------------------------------------------------------------------------------------------------
# validation: ValueError naming the field
@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(mass=0.0), "mass"),
        (dict(mass=-0.027), "mass"),
        (dict(inertia=(2.4e-5, 0.0, 3.2e-5)), "inertia"),
        (dict(inertia=(2.4e-5, 2.4e-5, -3.2e-5)), "inertia"),
        (dict(arm_length=0.0), "arm_length"),
        (dict(arm_length=-0.042), "arm_length"),
        (dict(rotor_radius=0.0), "rotor_radius"),
        (dict(rotor_radius=-0.023), "rotor_radius"),
        (dict(gravity=0.0), "gravity"),
        (dict(drag=-1e-4), "drag"),
        (dict(rho=-0.1), "rho"),
        (dict(t_min=0.2), "t_min"),  # t_min > t_max
        (dict(t_min=0.1, t_max=0.1), "t_min"),  # t_min == t_max
        (dict(t_min=0.0, t_max=0.027 * 9.81 / 4), "t_max"),  # 4 t_max == m g exactly
        (dict(t_max=0.05), "t_max"),  # 4 t_max < m g
        (dict(mass=0.1), "t_max"),  # 4 * 0.172 < 0.981
        (dict(t_min=0.0, t_max=(0.05, 0.05, 0.05, 0.05)), "t_max"),
        (dict(mass=float("nan")), "mass"),
        (dict(rho=float("nan")), "rho"),
        (dict(c_tau=float("inf")), "c_tau"),
        (dict(inertia=(2.4e-5, float("nan"), 3.2e-5)), "inertia"),
        (dict(inertia=(2.4e-5, 3.2e-5)), "inertia"),  # not (3,)
        (dict(motor_time_constant=-1e-3), "motor_time_constant"),
        (dict(motor_spin_down_ratio=0.0), "motor_spin_down_ratio"),
        (dict(motor_spin_down_ratio=float("inf")), "motor_spin_down_ratio"),
        (dict(thrust_coefficient=0.0), "thrust_coefficient"),
        (dict(rotor_speed_step=-10.0), "rotor_speed_step"),
        (dict(rotor_speed_min=100.0, rotor_speed_max=100.0), "rotor_speed_min"),
        (dict(rotor_speed_max=float("nan")), "rotor_speed_max"),
        (dict(rotor_speed_max=1000.0), "rotor_speed_max"),  # 4 k_f 1000^2 = 0.11 N < m g
        # the box lifts 0.065 kg (2.6 * 0.027 = 0.0702), 2,300 rad/s not (0.0702 * 0.8464 = 0.0594)
        (dict(mass=0.065, rotor_speed_max=2300.0), "rotor_speed_max"),
    ],
)
def test_invalid_values_raise(overrides, field):
    with pytest.raises(ValueError, match=rf"QuadParams\.{field} = "):
        crazyflie(**overrides)


def test_rotor_defaults_change_nothing_and_limits_may_be_infinite():
    """The motor fields' defaults: no asymmetry, no limit, a continuous speed command; the
    container's own defaults equal the preset's."""
    p = crazyflie()
    np.testing.assert_array_equal(p.motor_spin_down_ratio, 1.0)
    np.testing.assert_array_equal(p.rotor_speed_min, -np.inf)
    np.testing.assert_array_equal(p.rotor_speed_max, np.inf)
    np.testing.assert_array_equal(p.rotor_speed_step, 0.0)
    # k_f puts t_max = 2.6 m g / 4 at 2,500 rad/s
    np.testing.assert_allclose(p.thrust_coefficient, 2.6 * 0.027 * 9.81 / 4 / 2500**2, rtol=1e-15)
    fields = {k: getattr(p, k) for k in TABLE_5_1} | dict(t_min=p.t_min, t_max=p.t_max)
    direct = QuadParams(**fields)
    for leaf, want in zip(jax.tree.leaves(direct), jax.tree.leaves(p), strict=True):
        np.testing.assert_array_equal(leaf, want)
    q = crazyflie(motor_time_constant=0.05, rotor_speed_min=0.0, rotor_speed_max=np.inf)
    np.testing.assert_array_equal(q.motor_time_constant, 0.05)
    np.testing.assert_array_equal(q.rotor_speed_min, 0.0)
    np.testing.assert_array_equal(q.rotor_speed_max, np.inf)


def test_a_sweep_over_the_time_constant_keeps_the_ratio():
    taus = jnp.array([0.0, 0.02, 0.05])
    batch = jax.vmap(lambda t: crazyflie(motor_time_constant=t, motor_spin_down_ratio=2.0))(taus)
    np.testing.assert_array_equal(batch.motor_spin_down_ratio, np.full(3, 2.0))
    np.testing.assert_array_equal(batch.motor_spin_down_ratio * batch.motor_time_constant, 2 * taus)


def test_unknown_field_raises():
    with pytest.raises(ValueError, match="massa"):
        crazyflie(massa=0.03)


def test_direct_construction_validates():
    fields = {k: jnp.asarray(v) for k, v in TABLE_5_1.items()}
    fields.update(t_min=jnp.asarray(-0.17), t_max=jnp.asarray(0.17))
    QuadParams(**fields)  # valid
    with pytest.raises(ValueError, match="mass"):
        QuadParams(**{**fields, "mass": jnp.asarray(-1.0)})


def test_tracers_are_not_validated_and_vmap_builds_batched_params():
    """Inside ``vmap`` the values are tracers: construction must not raise; fields get the batch."""
    masses = jnp.array([0.02, 0.027, 0.035])
    batched = jax.vmap(lambda m: crazyflie(mass=m))(masses)
    np.testing.assert_array_equal(batched.mass, masses)
    np.testing.assert_array_equal(batched.rho, np.full(3, 8.6))


# -------------------------------------------------------------------------------------------------
# torque map (3.1.4)
def _independent_torque_map(l, c_tau):
    """Column ``i``: ``r_i x (0, 0, 1) + (0, 0, s_i c_tau)``, rotors in the documented X layout."""
    d = l / math.sqrt(2.0)
    # rear right, front right, front left, rear left; x forward, y left, z up
    positions = np.array([[-d, -d, 0.0], [d, -d, 0.0], [d, d, 0.0], [-d, d, 0.0]])
    spin = np.array([-1.0, 1.0, -1.0, 1.0])  # rotors 0, 2 give -c_tau T; 1, 3 give +c_tau T
    cols = [
        np.cross(r, [0.0, 0.0, 1.0]) + [0.0, 0.0, s * c_tau]
        for r, s in zip(positions, spin, strict=True)
    ]
    return np.stack(cols, axis=1)


@pytest.mark.parametrize("l, c_tau", [(0.042, 3.7e-3), (0.1, 1e-2)])
def test_torque_map_matches_cross_products(l, c_tau):
    p = crazyflie(arm_length=l, c_tau=c_tau)
    P = np.asarray(torque_map(p))
    assert P.shape == (3, 4)
    np.testing.assert_allclose(P, _independent_torque_map(l, c_tau), rtol=1e-15, atol=1e-18)


def test_torque_map_moments_of_random_thrusts():
    """``P T`` equals the summed moments ``sum_i r_i x (0, 0, T_i)`` plus yaw reaction."""
    p = crazyflie()
    rng = np.random.default_rng(0)
    T = rng.uniform(-0.17, 0.17, size=4)
    pos = np.asarray(rotor_positions(p))
    r3 = np.concatenate([pos, np.zeros((4, 1))], axis=1)
    tau = sum(np.cross(r3[i], [0.0, 0.0, T[i]]) for i in range(4))
    tau[2] += 3.7e-3 * np.dot([-1.0, 1.0, -1.0, 1.0], T)
    np.testing.assert_allclose(np.asarray(torque_map(p)) @ T, tau, rtol=1e-13, atol=1e-18)


def test_rotor_positions_geometry():
    """Each rotor is at distance ``l`` from the centre, one per quadrant, ordered RR, FR, FL, RL."""
    pos = np.asarray(rotor_positions(crazyflie()))
    np.testing.assert_allclose(np.linalg.norm(pos, axis=1), 0.042, rtol=1e-15)
    np.testing.assert_array_equal(np.sign(pos), [[-1, -1], [1, -1], [1, 1], [-1, 1]])


def test_allocation_matrix_is_invertible():
    """``[1 1 1 1; P]`` maps thrusts to (collective, torques) one-to-one."""
    A = np.vstack([np.ones((1, 4)), np.asarray(torque_map(crazyflie()))])
    assert np.linalg.matrix_rank(A) == 4
    # well conditioned once the rows are put in the same units
    scale = np.diag([1.0, 1 / (0.042 / math.sqrt(2)), 1 / (0.042 / math.sqrt(2)), 1 / 3.7e-3])
    assert np.linalg.cond(scale @ A) < 10.0
    T = np.array([0.05, 0.07, 0.06, 0.08])
    np.testing.assert_allclose(np.linalg.solve(A, A @ T), T, rtol=1e-12)


def test_torque_map_is_differentiable_in_geometry():
    """``dP / d arm_length`` is ``P / l`` on the arm rows (linear in ``l``), zero on the yaw row."""
    p = crazyflie()
    J = jax.jacfwd(lambda l: torque_map(eqx.tree_at(lambda q: q.arm_length, p, l)))(p.arm_length)
    expected = np.asarray(torque_map(p)) / 0.042
    expected[2] = 0.0
    np.testing.assert_allclose(J, expected, rtol=1e-12)


def test_public_api_exports():
    for name in ("QuadParams", "crazyflie", "torque_map", "rotor_positions", "hover_thrust"):
        assert hasattr(quadjax, name)
