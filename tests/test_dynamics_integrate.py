"""``quadjax.dynamics`` (2.3.10, 3.1.2-3.1.4, 4.3.1) and ``quadjax.integrate`` (RK4, 4.1.5).

Oracles: an independent numpy Newton-Euler model (scipy's rotation matrix, numpy cross products);
closed-form hover, free fall with linear drag and pure-yaw spin-up; conservation of angular momentum
and rotational energy of the torque-free rigid body; RK4's measured order of convergence; vmap
against a Python loop; ``jax.grad`` against central finite differences in float64.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import quadjax
from quadjax import (
    apply_plant_effects,
    crazyflie,
    dynamics,
    hover_state,
    hover_thrust,
    rk4_step,
    rollout,
    ugv,
)
from quadjax.rotations import rpy_to_quat

PARAMS = crazyflie()
M, G, CD = 0.027, 9.81, 4e-4
HOVER = M * G / 4
D = 0.042 / math.sqrt(2.0)
J = np.array([2.4e-5, 2.4e-5, 3.2e-5])
C_TAU = 3.7e-3

# -------------------------------------------------------------------------------------------------
# jitted kernels, compiled once per shape for the module
dynamics_jit = jax.jit(dynamics)
step_jit = jax.jit(rk4_step)
rollout_jit = jax.jit(rollout)


@jax.jit
def integrate(x0, u, params, ts, n):
    """``n`` RK4 steps of a constant input; ``n`` is traced so all step counts share one compile."""
    return jax.lax.fori_loop(0, n, lambda i, x: rk4_step(x, u, params, ts), x0)


def _state(p, rpy, v, w):
    q = np.asarray(rpy_to_quat(np.asarray(rpy, np.float64)))
    return jnp.asarray(np.concatenate([p, q, v, w]), jnp.float64)


#: A tilted, translating, rotating state and an unbalanced input: exercises every term of (2.3.10).
X_TUMBLE = _state([0.1, -0.2, 1.0], [0.3, -0.2, 0.5], [1.0, -0.5, 0.3], [2.0, -1.5, 3.0])
U_TUMBLE = jnp.asarray(HOVER + 0.002 * np.array([1.0, -1.0, 0.5, -0.3]))


# -------------------------------------------------------------------------------------------------
# independent model
def _reference_dynamics(x, u):
    """Newton-Euler in numpy: scipy's rotation matrix, rotor moments as ``r_i x (0, 0, T_i)``."""
    x, u = np.asarray(x, np.float64), np.asarray(u, np.float64)
    q, v, w = x[3:7], x[7:10], x[10:]
    R = Rotation.from_quat(q / np.linalg.norm(q), scalar_first=True).as_matrix() * np.dot(q, q)
    acc = R @ np.array([0.0, 0.0, u.sum()]) / M - CD * v / M - np.array([0.0, 0.0, G])
    rotors = np.array([[-D, -D, 0.0], [D, -D, 0.0], [D, D, 0.0], [-D, D, 0.0]])
    tau = sum(np.cross(r, [0.0, 0.0, t]) for r, t in zip(rotors, u, strict=True))
    tau = tau + np.array([0.0, 0.0, C_TAU * np.dot([-1.0, 1.0, -1.0, 1.0], u)])
    wdot = np.linalg.solve(np.diag(J), tau - np.cross(w, J * w))
    # qdot = 1/2 Omega(w) q, the matrix form of q o (0, w)
    wx, wy, wz = w
    omega = np.array([[0, -wx, -wy, -wz], [wx, 0, wz, -wy], [wy, -wz, 0, wx], [wz, wy, -wx, 0]])
    return np.concatenate([v, 0.5 * omega @ q, acc, wdot])


_unit = st.floats(-1.0, 1.0, allow_nan=False)
states = st.tuples(
    st.lists(st.floats(-5, 5), min_size=3, max_size=3),
    st.lists(_unit, min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
    st.lists(st.floats(-3, 3), min_size=3, max_size=3),
    st.lists(st.floats(-10, 10), min_size=3, max_size=3),
).map(lambda t: np.concatenate([t[0], np.asarray(t[1]) / np.linalg.norm(t[1]), t[2], t[3]]))
inputs = st.lists(st.floats(-0.17, 0.17), min_size=4, max_size=4).map(np.asarray)


@given(states, inputs)
def test_dynamics_matches_independent_newton_euler(x, u):
    np.testing.assert_allclose(
        dynamics_jit(x, u, PARAMS), _reference_dynamics(x, u), rtol=1e-12, atol=1e-10
    )


# -------------------------------------------------------------------------------------------------
# closed-form trajectories
def test_hover_is_an_equilibrium():
    x0 = hover_state((0.3, -0.2, 1.0))
    us = jnp.full((100, 4), hover_thrust(PARAMS))
    xs = rollout_jit(x0, us, PARAMS, 0.01)
    assert xs.shape == (101, 13)
    assert float(jnp.max(jnp.abs(xs - x0[None]))) < 1e-12
    assert float(jnp.max(jnp.abs(dynamics_jit(x0, us[0], PARAMS)))) < 1e-14


def test_free_fall_with_linear_drag():
    """Zero thrust: ``v_z = -(g m / C_d)(1 - exp(-C_d t / m))``,
    ``z = z0 - (g m / C_d)(t - (m / C_d)(1 - exp(-C_d t / m)))``."""
    ts, n = 0.01, 100
    z0 = 10.0
    x0 = hover_state((0.5, -0.5, z0))
    xs = np.asarray(rollout_jit(x0, jnp.zeros((n, 4)), PARAMS, ts))
    t = ts * np.arange(n + 1)
    k = CD / M
    one_minus_exp = -np.expm1(-k * t)
    vz = -(G / k) * one_minus_exp
    z = z0 - (G / k) * (t - one_minus_exp / k)
    # RK4 on a linear system with constant forcing: truncation ~(k ts)^5, far below round-off
    np.testing.assert_allclose(xs[:, 9], vz, atol=1e-11)
    np.testing.assert_allclose(xs[:, 2], z, atol=1e-10)
    np.testing.assert_allclose(xs[:, :2], [[0.5, -0.5]] * (n + 1), atol=0.0)
    np.testing.assert_allclose(xs[:, 3:7], [[1.0, 0, 0, 0]] * (n + 1), atol=0.0)
    # drag is really in: the drag-free parabola is ~36 mm lower after 1 s
    assert abs(xs[-1, 2] - (z0 - 0.5 * G * t[-1] ** 2)) > 1e-2


def test_pure_yaw_torque():
    """Opposite spin-pair thrusts summing to ``m g``: ``psi = 1/2 (4 c_tau dT / Jz) t^2``."""
    dT, ts, n = 0.01, 0.005, 100
    u = HOVER + dT * np.array([-1.0, 1.0, -1.0, 1.0])
    x0 = hover_state((0.0, 0.0, 1.0))
    xs = np.asarray(rollout_jit(x0, jnp.tile(jnp.asarray(u), (n, 1)), PARAMS, ts))
    t = ts * np.arange(n + 1)
    alpha = 4 * C_TAU * dT / J[2]
    psi = 0.5 * alpha * t**2
    np.testing.assert_allclose(xs[:, 12], alpha * t, rtol=1e-12, atol=1e-14)  # RK4 exact on a ramp
    np.testing.assert_allclose(xs[:, 10:12], 0.0, atol=1e-14)
    q_exact = np.stack([np.cos(psi / 2), 0 * t, 0 * t, np.sin(psi / 2)], axis=1)
    np.testing.assert_allclose(xs[:, 3:7], q_exact, atol=1e-9)
    # the RK4 stages see |q| != 1 (renormalised only after each step) and R(q) scales with |q|^2, so
    # the collective thrust is off by O((ts w)^2) inside a step: a truncation-level vertical drift
    np.testing.assert_allclose(xs[:, :3], [[0.0, 0.0, 1.0]] * (n + 1), atol=1e-10)
    np.testing.assert_allclose(xs[:, 7:10], 0.0, atol=1e-9)


def test_torque_free_rigid_body_conserves_momentum_and_energy():
    """Equal thrusts, zero torque: ``R J w`` (world angular momentum) and ``w.Jw / 2`` are kept."""
    x0 = _state([0.0, 0.0, 1.0], [0.2, -0.4, 1.0], [0.0, 0.0, 0.0], [3.0, -2.0, 5.0])
    u = jnp.full(4, HOVER)
    ts, n = 0.001, 1000
    x1 = np.asarray(integrate(x0, u, PARAMS, ts, n))

    def invariants(x):
        R = Rotation.from_quat(x[3:7], scalar_first=True).as_matrix()
        w = x[10:]
        return R @ (J * w), 0.5 * w @ (J * w)

    L0, E0 = invariants(np.asarray(x0))
    L1, E1 = invariants(x1)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-10 * np.linalg.norm(L0))
    np.testing.assert_allclose(E1, E0, rtol=1e-10)
    # the body rates did change (the gyroscopic term is exercised)
    assert np.linalg.norm(x1[10:12] - np.asarray(x0)[10:12]) > 0.1


# -------------------------------------------------------------------------------------------------
# RK4
def test_rk4_order_of_convergence():
    """Global error at t = 1 s against a 2000-step reference; slope of log err vs log ts ~ 4."""
    T = 1.0
    steps = np.array([25, 50, 100, 200])
    ref = np.asarray(integrate(X_TUMBLE, U_TUMBLE, PARAMS, T / 2000, 2000))
    errors = np.array(
        [
            np.linalg.norm(np.asarray(integrate(X_TUMBLE, U_TUMBLE, PARAMS, T / n, n)) - ref)
            for n in steps
        ]
    )
    slope = np.polyfit(np.log(T / steps), np.log(errors), 1)[0]
    assert 3.7 <= slope <= 4.3, (slope, errors)
    # the trajectory is nontrivial: far from the initial state
    assert np.linalg.norm(ref - np.asarray(X_TUMBLE)) > 1.0


def test_rk4_step_matches_hand_written_stages():
    ts = 0.02
    f = lambda y: _reference_dynamics(y, U_TUMBLE)
    x = np.asarray(X_TUMBLE)
    k1 = f(x)
    k2 = f(x + ts / 2 * k1)
    k3 = f(x + ts / 2 * k2)
    k4 = f(x + ts * k3)
    xn = x + ts / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn[3:7] /= np.linalg.norm(xn[3:7])
    np.testing.assert_allclose(step_jit(X_TUMBLE, U_TUMBLE, PARAMS, ts), xn, rtol=1e-12, atol=1e-12)


def test_quaternion_norm_stays_one_along_rollout():
    us = jnp.tile(U_TUMBLE, (200, 1))
    xs = np.asarray(rollout_jit(X_TUMBLE, us, PARAMS, 0.01))
    np.testing.assert_allclose(np.linalg.norm(xs[:, 3:7], axis=1), 1.0, atol=1e-15)


@given(states, inputs, st.floats(1e-3, 0.05))
def test_quaternion_norm_stays_one_per_step(x, u, ts):
    xn = np.asarray(step_jit(x, u, PARAMS, ts))
    np.testing.assert_allclose(np.linalg.norm(xn[3:7]), 1.0, atol=1e-15)


def test_rollout_equals_python_loop_of_steps():
    n, ts = 20, 0.01
    rng = np.random.default_rng(1)
    us = jnp.asarray(HOVER + 0.003 * rng.standard_normal((n, 4)))
    xs = np.asarray(rollout_jit(X_TUMBLE, us, PARAMS, ts))
    x = X_TUMBLE
    np.testing.assert_array_equal(xs[0], x)
    for k in range(n):
        x = step_jit(x, us[k], PARAMS, ts)
        np.testing.assert_allclose(xs[k + 1], x, rtol=1e-13, atol=1e-13)


def test_no_retrace_for_new_values():
    """New ``ts``, inputs and parameter values of the same shape reuse the compiled step."""
    import chex

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(x, u, params, ts):
        return rk4_step(x, u, params, ts)

    for i, m in enumerate((0.027, 0.03, 0.035)):
        step(X_TUMBLE, U_TUMBLE * (1 + 0.1 * i), crazyflie(mass=m), 0.01 * (i + 1))


# -------------------------------------------------------------------------------------------------
# vmap
MASSES = np.array([0.02, 0.027, 0.035, 0.05])


def _batch():
    rng = np.random.default_rng(2)
    xs = np.stack([np.asarray(X_TUMBLE)] * len(MASSES))
    xs[:, :3] += rng.standard_normal((len(MASSES), 3))
    xs[:, 7:] += rng.standard_normal((len(MASSES), 6))
    us = HOVER + 0.01 * rng.standard_normal((len(MASSES), 4))
    return jnp.asarray(xs), jnp.asarray(us)


def test_vmap_dynamics_over_states_inputs_and_params():
    xs, us = _batch()
    params_b = jax.vmap(lambda m: crazyflie(mass=m))(jnp.asarray(MASSES))
    out = jax.jit(jax.vmap(dynamics))(xs, us, params_b)
    for i, m in enumerate(MASSES):
        np.testing.assert_allclose(
            out[i], dynamics_jit(xs[i], us[i], crazyflie(mass=m)), rtol=1e-14, atol=1e-14
        )


def test_vmap_rk4_step_over_mass_only_with_in_axes():
    """A ``QuadParams`` with only ``mass`` batched (``eqx.tree_at``) and a matching in_axes tree."""
    xs, us = _batch()
    params_b = eqx.tree_at(lambda p: p.mass, PARAMS, jnp.asarray(MASSES))
    axes = eqx.tree_at(
        lambda p: p.mass, jax.tree.map(lambda _: None, PARAMS), 0, is_leaf=lambda v: v is None
    )
    out = jax.jit(jax.vmap(rk4_step, in_axes=(0, 0, axes, None)))(xs, us, params_b, 0.01)
    for i, m in enumerate(MASSES):
        np.testing.assert_allclose(
            out[i], step_jit(xs[i], us[i], crazyflie(mass=m), 0.01), rtol=1e-14, atol=1e-14
        )


def test_vmap_rollout_over_params():
    us = jnp.tile(U_TUMBLE, (10, 1))
    params_b = jax.vmap(lambda m: crazyflie(mass=m))(jnp.asarray(MASSES))
    out = jax.jit(jax.vmap(rollout, in_axes=(None, None, 0, None)))(X_TUMBLE, us, params_b, 0.01)
    assert out.shape == (len(MASSES), 11, 13)
    for i, m in enumerate(MASSES):
        np.testing.assert_allclose(
            out[i], rollout_jit(X_TUMBLE, us, crazyflie(mass=m), 0.01), rtol=1e-13, atol=1e-13
        )


# -------------------------------------------------------------------------------------------------
# gradients against central finite differences (float64)
GRAD_RTOL = 1e-6
N_GRAD = 50
TS_GRAD = 0.01


ENV = ugv(PARAMS, speed=0.0, deck_height=0.0)
U_PLANT = jnp.asarray(0.95 * HOVER + 0.001 * np.array([1.0, -1.0, 0.5, -0.5]))


def plant_rollout(params, env, z0=0.05):
    """The plant loop ``x+ = rk4(x, plant_effects(u))`` (section 5.2) at low height, ZOH per step.

    A constant, slightly unbalanced command of 0.95 hover: the ground-effect cushion (3.1.9) at
    z / r ~ 2 lifts the quadrotor, so the final altitude depends on both ``mass`` and ``rho``.
    """
    x0 = hover_state((0.0, 0.0, z0))

    def body(x, k):
        thrust = apply_plant_effects(U_PLANT, x, k * TS_GRAD, params, env)
        xn = rk4_step(x, thrust, params, TS_GRAD)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, jnp.arange(N_GRAD, dtype=x0.dtype))
    return xs


@jax.jit
def final_altitude(mass, rho):
    params = eqx.tree_at(lambda p: (p.mass, p.rho), PARAMS, (mass, rho))
    return plant_rollout(params, ENV)[-1, 2]


#: one reverse-mode compile for both partials
grad_final_altitude = jax.jit(jax.grad(final_altitude, argnums=(0, 1)))


def _central_difference(f, x0, rel_step=1e-5):
    """Central difference, float64: truncation ~(1e-5)^2 relative, round-off ~1e-16 / 1e-5."""
    h = rel_step * abs(x0)
    return (float(f(x0 + h)) - float(f(x0 - h))) / (2 * h)


@pytest.mark.slow  # ~13 s; the default tier keeps the L1's and the tuning's gradient checks
def test_grad_plant_rollout_wrt_mass_and_rho():
    m0, rho0 = M, 8.6
    g_mass, g_rho = (float(g) for g in grad_final_altitude(jnp.asarray(m0), jnp.asarray(rho0)))
    fd_mass = _central_difference(lambda m: final_altitude(m, rho0), m0)
    fd_rho = _central_difference(lambda r: final_altitude(m0, r), rho0)
    assert g_mass < 0  # heavier climbs less
    assert g_rho > 0  # a stronger cushion lifts more
    np.testing.assert_allclose(g_mass, fd_mass, rtol=GRAD_RTOL)
    np.testing.assert_allclose(g_rho, fd_rho, rtol=GRAD_RTOL)


def test_plant_rollout_is_in_ground_effect_and_outside_the_clamp():
    """The rho gradient above is not vacuous: the cushion acts, and z / r stays above the clamp."""
    z_with = float(final_altitude(M, 8.6))
    z_without = float(final_altitude(M, 0.0))
    assert z_with > 0.05 > z_without  # 0.95 hover sinks without ground effect, rises with it
    xs = jax.jit(plant_rollout)(PARAMS, ENV)
    assert float(jnp.min(xs[:, 2])) > 0.8 * 0.023


def test_grad_dynamics_wrt_state_matches_finite_differences():
    jac = np.asarray(jax.jit(jax.jacfwd(dynamics))(X_TUMBLE, U_TUMBLE, PARAMS))
    x0 = np.asarray(X_TUMBLE)
    h = 1e-6
    fd = np.stack(
        [
            (_reference_dynamics(x0 + h * e, U_TUMBLE) - _reference_dynamics(x0 - h * e, U_TUMBLE))
            / (2 * h)
            for e in np.eye(13)
        ],
        axis=1,
    )
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-6)


# -------------------------------------------------------------------------------------------------
# structural misuse
def test_wrong_state_shape_raises():
    with pytest.raises(ValueError, match=r"\(13,\)"):
        dynamics(jnp.zeros(12), jnp.zeros(4), PARAMS)
    with pytest.raises(ValueError, match=r"\(13,\)"):
        rk4_step(jnp.zeros(12), jnp.zeros(4), PARAMS, 0.01)
    with pytest.raises(ValueError, match=r"\(13,\)"):
        rollout(jnp.zeros((2, 13)), jnp.zeros((5, 4)), PARAMS, 0.01)


def test_wrong_input_shape_raises():
    x = hover_state()
    with pytest.raises(ValueError, match=r"\(4,\)"):
        dynamics(x, jnp.zeros(3), PARAMS)
    with pytest.raises(ValueError, match=r"\(4,\)"):
        rk4_step(x, jnp.zeros(3), PARAMS, 0.01)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        rollout(x, jnp.zeros((5, 3)), PARAMS, 0.01)
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        rollout(x, jnp.zeros(4), PARAMS, 0.01)


def test_wrong_shape_raises_under_jit():
    with pytest.raises(ValueError, match=r"\(13,\)"):
        dynamics_jit(jnp.zeros(12), jnp.zeros(4), PARAMS)


# -------------------------------------------------------------------------------------------------
# float32 smoke test
def test_float32_smoke(float32):
    params = crazyflie()
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree.leaves(params))
    x = hover_state((0.0, 0.0, 1.0))
    assert x.dtype == jnp.float32
    u = jnp.full(4, hover_thrust(params)) + jnp.array([1e-3, -1e-3, 5e-4, 0.0], jnp.float32)
    # the module-level jitted kernels retrace for float32 (x64 is part of the cache key)
    xdot = dynamics_jit(x, u, params)
    xn = step_jit(x, u, params, 0.01)
    xs = rollout_jit(x, jnp.tile(u, (5, 1)), params, 0.01)
    for out, shape in ((xdot, (13,)), (xn, (13,)), (xs, (6, 13))):
        assert out.dtype == jnp.float32 and out.shape == shape
        assert bool(jnp.all(jnp.isfinite(out)))
    assert quadjax.STATE_DIM == 13 and quadjax.INPUT_DIM == 4


# -------------------------------------------------------------------------------------------------
# the state layout: named blocks in place of literal indices, bit-equal to the literal slices


def test_layout_is_the_thesis_state():
    """The documented layout ``[p (3), q (4), v (3), omega (3)]`` (2.3.10), written here as
    indices, and the models' extensions after it."""
    from quadjax.dynamics import LAYOUT

    assert (LAYOUT.position, LAYOUT.quaternion, LAYOUT.velocity, LAYOUT.rates) == (
        slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13))
    assert LAYOUT.size == quadjax.STATE_DIM == 13
    assert LAYOUT.span("velocity", "rates") == slice(7, 13)
    assert quadjax.MotorLagModel.layout.block("thrust") == slice(13, 17)
    assert quadjax.MotorLagModel.state_dim == 17
    assert quadjax.CooperativeModel.layout.block("ugv") == slice(13, 17)
    assert quadjax.CooperativeModel.state_dim == 17


@given(st.integers(0, 2**31 - 1), st.sampled_from([(), (5,), (2, 3)]))
def test_layout_unpack_then_pack_is_the_identity_to_the_bit(seed, batch):
    from quadjax.dynamics import LAYOUT, position, quaternion, rates, rigid_body, velocity

    for layout in (LAYOUT, quadjax.MotorLagModel.layout):
        x = jax.random.normal(jax.random.PRNGKey(seed), (*batch, layout.size))
        np.testing.assert_array_equal(layout.pack(**layout.unpack(x)), x)
        parts = layout.unpack(x)
        np.testing.assert_array_equal(position(x), x[..., 0:3])
        np.testing.assert_array_equal(quaternion(x), x[..., 3:7])
        np.testing.assert_array_equal(velocity(x), x[..., 7:10])
        np.testing.assert_array_equal(rates(x), x[..., 10:13])
        np.testing.assert_array_equal(rigid_body(x), x[..., :13])
        assert [p.shape[-1] for p in parts.values()] == [n for _, n in layout.blocks]


def test_layout_errors_name_the_rule():
    from quadjax.dynamics import LAYOUT, StateLayout

    with pytest.raises(ValueError, match="no block 'thrust'"):
        LAYOUT.block("thrust")
    with pytest.raises(ValueError, match="distinct names"):
        LAYOUT.extend(("position", 2))
    with pytest.raises(ValueError, match="last axis of 13"):
        LAYOUT.unpack(jnp.zeros(12))
    with pytest.raises(ValueError, match="give exactly the blocks"):
        LAYOUT.pack(position=jnp.zeros(3))
    with pytest.raises(ValueError, match="state_dim == layout.size"):

        class Wrong(quadjax.QuadrotorModel):  # a state dimension without its layout
            state_dim = 15

    class Extended(quadjax.QuadrotorModel):  # the layout gives the dimension
        layout = LAYOUT.extend(("battery", 1))

    assert Extended.state_dim == 14
    assert StateLayout().size == 13


def _renormalize_literal(x):  # the literal slices of the code before the layout
    return jnp.concatenate([x[:3], quadjax.rotations.quat_normalize(x[3:7]), x[7:]])


@given(st.integers(0, 2**31 - 1), st.sampled_from([13, 17]))
def test_renormalize_is_the_literal_slices_to_the_bit(seed, n):
    from quadjax.integrate import renormalize

    x = jax.random.normal(jax.random.PRNGKey(seed), (n,))
    np.testing.assert_array_equal(jax.jit(renormalize)(x), jax.jit(_renormalize_literal)(x))


def test_model_rollout_is_the_integrator_rollout_to_the_bit():
    """The two public rollouts run one implementation (``mpc.ddp.rollout``) on the same step;
    a Python loop of the model's step is the independent reference."""
    model = quadjax.QuadrotorModel()
    us = jnp.tile(U_TUMBLE, (20, 1))
    a = jax.jit(model.rollout)(X_TUMBLE, us, PARAMS, 0.01)
    np.testing.assert_array_equal(a, rollout_jit(X_TUMBLE, us, PARAMS, 0.01))
    step = jax.jit(model.step)
    x, loop = X_TUMBLE, [X_TUMBLE]
    for u in us:
        x = step(x, u, PARAMS, 0.01)
        loop.append(x)
    np.testing.assert_allclose(a, jnp.stack(loop), rtol=1e-14, atol=1e-15)
