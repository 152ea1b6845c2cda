"""Oracles for the L1 adaptive controller (quadjax.l1, section 4.3).

The plant is the RK4 model; the L1 runs at its sample time. Oracles: the analytic steady state of
the piecewise-constant law (a constant uncertainty is estimated as ``exp(-a ts) sigma``), the
analytic first-order step response of the filter, the model's own ``dynamics`` rows, a Python loop
for vmap, and central finite differences for gradients.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import l1
from quadjax.dynamics import dynamics
from quadjax.integrate import renormalize

TS = 0.01
N_STEPS = 300
PARAMS = qj.crazyflie()
HOVER = jnp.full(4, qj.hover_thrust(PARAMS))
#: Per-rotor thrust offset (N): nonzero total (1.5 mN) and nonzero roll, pitch and yaw torques.
D_NP = np.array([0.002, -0.001, 0.0, 0.0005])
D_MATCHED = jnp.asarray(D_NP)


def _rows(v, n):
    return np.broadcast_to(np.asarray(v), (n,) + np.shape(v))


def _start(yaw=0.0):
    x = qj.hover_state((0.0, 0.0, 1.0))
    return x.at[3:7].set(qj.rotations.rpy_to_quat(jnp.array([0.0, 0.0, yaw])))


def _closed_loop(l1p, d, force_w, x0, params, n, plant=qj.rk4_step):
    """Hover input + L1, plant with thrust offset ``d`` (4,) and world force ``force_w`` (3,) (N).

    Returns the per-sample ``L1State`` after ``l1_control`` (stacked) and the state before each
    step.
    """

    def field(x, u, p):
        return dynamics(x, u, p) + jnp.zeros_like(x).at[7:10].set(force_w / p.mass)

    hover = jnp.full(4, qj.hover_thrust(params))

    def body(carry, _):
        x, st = carry
        st = l1.l1_control(st, x, params, l1p, TS)
        u = hover + l1.l1_input(st, l1p)
        nxt = l1.l1_predict(st, x, u, params, l1p, TS)
        return (plant(x, u + d, params, TS, field), nxt), (st, x)

    _, (states, xs) = jax.lax.scan(body, (x0, l1.l1_init(x0)), None, length=n)
    return states, xs


def _euler_step(x, u, params, ts, vector_field):
    """Explicit Euler plant: compiles (and differentiates) several times faster than RK4."""
    return renormalize(x + ts * vector_field(x, u, params))


run = jax.jit(partial(_closed_loop, n=N_STEPS))
run20 = jax.jit(partial(_closed_loop, n=20))
run20_euler = jax.jit(partial(_closed_loop, n=20, plant=_euler_step))
ZERO3 = jnp.zeros(3)
WEIGHTS = jnp.array([1.0, -2.0, 0.5, 3.0])


def _final_u_l1(cutoff):
    """Weighted final u_l1 of a 20-step closed loop (gain 1: u_l1 feeds back through the plant)."""
    l1p = l1.L1Params(a=jnp.asarray(1.0), cutoff=cutoff, gain=jnp.asarray(1.0))
    states, _ = run20_euler(l1p, D_MATCHED, jnp.array([0.003, 0.0, 0.0]), _start(0.3), PARAMS)
    return jnp.dot(states.u_l1[-1], WEIGHTS)


grad_final = jax.jit(jax.grad(_final_u_l1))
nominal_vs_dynamics = jax.jit(
    jax.vmap(lambda x, u: (l1.nominal_field(x, u, PARAMS), dynamics(x, u, PARAMS)[7:13]))
)


# --------------------------------------------------------------------------- structure


def test_nominal_field_matches_dynamics_rows():
    """(4.3.4) written as drift + g u equals rows 7:13 of the full model at random states."""
    rng = np.random.default_rng(0)
    q = rng.normal(size=(8, 4))
    xs = np.concatenate(
        [
            rng.normal(size=(8, 3)),
            q / np.linalg.norm(q, axis=1, keepdims=True),
            rng.normal(size=(8, 6)),
        ],
        axis=1,
    )
    us = rng.uniform(-0.1, 0.2, size=(8, 4))
    f, ref = nominal_vs_dynamics(jnp.asarray(xs), jnp.asarray(us))
    np.testing.assert_allclose(f, ref, rtol=1e-12, atol=1e-12)


def test_input_matrices_structure():
    """g u is the thrust/torque part of the model; g_perp are body x/y forces; G is invertible."""
    x = _start(0.7).at[3:7].set(qj.rotations.rpy_to_quat(jnp.array([0.3, -0.2, 0.7])))
    g, g_perp = l1.input_matrices(x, PARAMS)
    assert g.shape == (6, 4) and g_perp.shape == (6, 2)
    u = jnp.array([0.05, 0.07, 0.06, 0.04])
    x0 = x.at[7:13].set(0.0)
    rhs = dynamics(x0, u, PARAMS)[7:13] - dynamics(x0, jnp.zeros(4), PARAMS)[7:13]
    np.testing.assert_allclose(g @ u, rhs, rtol=1e-12, atol=1e-12)
    R = qj.rotations.quat_to_rotmat(x[3:7])
    np.testing.assert_allclose(g_perp[:3] * PARAMS.mass, R[:, :2], atol=1e-15)
    np.testing.assert_array_equal(g_perp[3:], 0.0)
    G = jnp.concatenate([g, g_perp], axis=1)
    assert np.linalg.cond(np.asarray(G)) < 1e8


def test_init():
    x = _start().at[7:13].set(jnp.arange(1.0, 7.0))
    st = l1.l1_init(x)
    np.testing.assert_array_equal(st.z_hat, jnp.arange(1.0, 7.0))
    for leaf in (st.sigma_m, st.sigma_um, st.u_l1):
        np.testing.assert_array_equal(leaf, 0.0)
    assert l1.l1_init(x, jnp.float32).u_l1.dtype == jnp.float32
    assert l1.l1_init(x, np.dtype("float32")).z_hat.dtype == jnp.float32


# --------------------------------------------------------------------------- a) no disturbance


def test_no_disturbance_keeps_u_l1_zero():
    states, xs = run(l1.l1_params(), jnp.zeros(4), ZERO3, _start(), PARAMS)
    assert np.max(np.abs(states.u_l1)) < 1e-9
    assert np.max(np.abs(states.sigma_um)) < 1e-9
    np.testing.assert_allclose(xs[-1], xs[0], atol=1e-9)


# --------------------------------------------------------------------------- b) matched


@pytest.mark.parametrize("cutoff", [15.0, 40.0])
def test_matched_disturbance_is_estimated_and_cancelled(cutoff):
    l1p = l1.l1_params(cutoff=cutoff)
    states, xs = run(l1p, D_MATCHED, ZERO3, _start(), PARAMS)
    bias = float(jnp.exp(-l1p.a * TS))  # steady state of the piecewise-constant law
    t = TS * jnp.arange(N_STEPS)
    k5 = int(np.ceil(5.0 / cutoff / TS))  # five filter time constants
    d_norm = float(jnp.linalg.norm(D_MATCHED))
    # The attitude stays near level over the horizon that is checked (no NMPC on top).
    rpy = jax.vmap(qj.rotations.quat_to_rpy)(xs[: k5 + 1, 3:7])
    assert np.max(np.abs(rpy[:, :2])) < 0.1
    # sigma_m is exp(-a ts) d from the second sample on.
    np.testing.assert_allclose(
        states.sigma_m[2 : k5 + 1], _rows(bias * D_MATCHED, k5 - 1), rtol=0, atol=2e-3 * d_norm
    )
    # sigma_um is not zero but the Euler predictor's known artefact: it holds the thrust direction
    # R e_z of the sample start while the plant rotates at omega during the step, a lateral force
    # m g (ts / 2) (omega x e_z) in body axes, i.e. (m g ts / 2) [omega_y, -omega_x].
    w_mid = 0.5 * (xs[1:, 10:13] + xs[:-1, 10:13])  # mid-interval rate of [k-1, k], for sample k
    scale = bias * PARAMS.mass * PARAMS.gravity * TS / 2
    artefact = scale * jnp.stack([w_mid[:, 1], -w_mid[:, 0]], axis=1)
    np.testing.assert_allclose(states.sigma_um[2 : k5 + 1], artefact[1:k5], rtol=0, atol=1e-5)
    # u_l1 cancels d within 2 % after 5 / cutoff.
    assert np.linalg.norm(states.u_l1[k5] + D_MATCHED) < 0.02 * d_norm
    # ... following the analytic first-order step response 1 - exp(-cutoff t).
    step = -bias * D_MATCHED[None] * (1.0 - jnp.exp(-cutoff * t))[:, None]
    np.testing.assert_allclose(states.u_l1[: k5 + 1], step[: k5 + 1], rtol=0, atol=5e-3 * d_norm)


def test_matched_estimate_without_feedback():
    """gain = 0: the estimate does not feed back, the plant drifts, the estimate still converges."""
    l1p = l1.l1_params(gain=0.0)
    states, xs = run(l1p, D_MATCHED, ZERO3, _start(), PARAMS)
    n = 15
    rpy = jax.vmap(qj.rotations.quat_to_rpy)(xs[: n + 1, 3:7])
    assert np.max(np.abs(rpy[:, :2])) < 0.1
    bias = float(jnp.exp(-l1p.a * TS))
    np.testing.assert_allclose(
        states.sigma_m[2:n],
        _rows(bias * D_MATCHED, n - 2),
        rtol=0,
        atol=5e-3 * float(jnp.linalg.norm(D_MATCHED)),
    )


# --------------------------------------------------------------------------- c) unmatched


@pytest.mark.parametrize("yaw", [0.0, 0.6])
def test_unmatched_lateral_force(yaw):
    """A world-x force at level attitude (any yaw) is estimated as body-frame [zeta_x, zeta_y]."""
    fx = 0.01
    l1p = l1.l1_params()
    states, _ = run(l1p, jnp.zeros(4), jnp.array([fx, 0.0, 0.0]), _start(yaw), PARAMS)
    bias = float(jnp.exp(-l1p.a * TS))
    expected = bias * fx * jnp.array([np.cos(yaw), -np.sin(yaw)])  # R^T e_x, first two entries
    np.testing.assert_allclose(states.sigma_um[2:50], _rows(expected, 48), rtol=0, atol=1e-3 * fx)
    assert np.max(np.abs(states.sigma_m[:50])) < 1e-6 * fx


# --------------------------------------------------------------------------- d) bad input


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(a=0.0), "a"),
        (dict(a=-1.0), "a"),
        (dict(cutoff=0.0), "cutoff"),
        (dict(cutoff=-5.0), "cutoff"),
        (dict(a=float("nan")), "a"),
        (dict(cutoff=float("inf")), "cutoff"),
        (dict(gain=-0.5), "gain"),
        (dict(gain=2.0), "gain"),
    ],
)
def test_bad_params_raise(kwargs, field):
    with pytest.raises(ValueError, match=rf"L1Params\.{field} ="):
        l1.l1_params(**kwargs)


def test_bad_call_raises():
    x, l1p = _start(), l1.l1_params()
    st = l1.l1_init(x)
    with pytest.raises(ValueError, match="ts"):
        l1.l1_control(st, x, PARAMS, l1p, 0.0)
    with pytest.raises(ValueError, match="a \\* ts"):
        l1.l1_control(st, x, PARAMS, l1.l1_params(a=200.0), TS)
    with pytest.raises(ValueError, match=r"x must have shape \(13,\)"):
        l1.l1_control(st, x[:12], PARAMS, l1p, TS)
    with pytest.raises(ValueError, match="u_applied"):
        l1.l1_predict(st, x, HOVER[:3], PARAMS, l1p, TS)
    with pytest.raises(ValueError, match="L1State.sigma_m"):
        l1.l1_predict(
            l1.L1State(st.z_hat, jnp.zeros(3), st.sigma_um, st.u_l1), x, HOVER, PARAMS, l1p, TS
        )


# --------------------------------------------------------------------------- e) vmap, grad


def test_vmap_over_l1_params_equals_loop():
    cutoffs = jnp.array([5.0, 15.0, 40.0])
    gains = jnp.array([1.0, 0.0, 1.0])
    batch = l1.L1Params(a=jnp.array([1.0, 2.0, 0.5]), cutoff=cutoffs, gain=gains)
    args = (D_MATCHED, jnp.array([0.003, 0.0, 0.0]), _start(0.3), PARAMS)
    batched, _ = jax.vmap(lambda p: run20(p, *args))(batch)
    for i in range(3):
        one, _ = run20(jax.tree.map(lambda leaf, i=i: leaf[i], batch), *args)
        np.testing.assert_allclose(batched.u_l1[i], one.u_l1, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(batched.z_hat[i], one.z_hat, rtol=1e-10, atol=1e-14)


def test_grad_wrt_cutoff_matches_finite_differences():
    c = jnp.asarray(15.0)
    h = 1e-4
    fd = (_final_u_l1(c + h) - _final_u_l1(c - h)) / (2 * h)
    g = grad_final(c)
    assert abs(float(fd)) > 1e-6  # the scalar depends on the cutoff
    np.testing.assert_allclose(g, fd, rtol=1e-5)


# --------------------------------------------------------------------------- f) float32


def test_float32_smoke():
    """float32 end to end, eager (no compile): six closed-loop samples, the estimate converged."""
    with jax.enable_x64(False):
        params = qj.crazyflie()
        l1p = l1.l1_params()
        d = jnp.asarray(D_NP, jnp.float32)
        hover = jnp.full(4, qj.hover_thrust(params))
        x = qj.hover_state((0.0, 0.0, 1.0))
        st = l1.l1_init(x)
        for _ in range(6):
            st = l1.l1_control(st, x, params, l1p, TS)
            u = hover + l1.l1_input(st, l1p)
            st = l1.l1_predict(st, x, u, params, l1p, TS)
            x = qj.rk4_step(x, u + d, params, TS)
        for leaf in (*jax.tree.leaves(st), x):
            assert leaf.dtype == jnp.float32
            assert np.all(np.isfinite(leaf))
        np.testing.assert_allclose(
            st.sigma_m, np.exp(-TS) * D_NP, rtol=0, atol=0.01 * np.linalg.norm(D_NP)
        )
