"""The plant's rotors: the first-order thrust lag against its analytic response, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.plant import motor_step

DT = 0.01


def _run(tau, steps, t0, u):
    """``steps`` motor steps from thrust ``t0`` under the constant command ``u``."""
    plant = qj.crazyflie(motor_time_constant=tau)

    def body(t, _):
        t_next, t_mean = motor_step(t, u, plant, DT)
        return t_next, (t_next, t_mean)

    return jax.lax.scan(body, t0, None, length=steps)[1]


def test_step_response_is_the_analytic_first_order_response():
    tau, K = 0.03, 12
    t0, u = jnp.full(4, 0.02), jnp.array([0.05, 0.08, 0.0, -0.03])
    ends, means = _run(tau, K, t0, u)
    k = np.arange(1, K + 1)[:, None]
    want = np.asarray(u) + (np.asarray(t0) - np.asarray(u)) * np.exp(-k * DT / tau)
    np.testing.assert_allclose(np.asarray(ends), want, rtol=1e-13, atol=1e-16)
    # the mean over step k: the integral of the response from (k - 1) dt to k dt, divided by dt
    lo, hi = np.exp(-(k - 1) * DT / tau), np.exp(-k * DT / tau)
    want_mean = np.asarray(u) + (np.asarray(t0) - np.asarray(u)) * tau / DT * (lo - hi)
    np.testing.assert_allclose(np.asarray(means), want_mean, rtol=1e-13, atol=1e-16)


def test_zero_time_constant_is_instant_thrust_to_the_bit():
    t0, u = jnp.full(4, 0.02), jnp.array([0.05, 0.08, 0.0, -0.03])
    ends, means = _run(0.0, 3, t0, u)
    np.testing.assert_array_equal(np.asarray(ends), np.broadcast_to(u, (3, 4)))
    np.testing.assert_array_equal(np.asarray(means), np.broadcast_to(u, (3, 4)))
    g = jax.grad(lambda tau: jnp.sum(_run(tau, 3, t0, u)[1]))(0.0)
    assert np.isfinite(float(g))


def test_derivative_wrt_time_constant_matches_finite_differences():
    t0, u = jnp.full(4, 0.02), jnp.array([0.05, 0.08, 0.0, -0.03])
    f = lambda tau: jnp.sum(_run(tau, 5, t0, u)[1] ** 2)
    tau, h = 0.05, 1e-6
    fd = (f(tau + h) - f(tau - h)) / (2 * h)
    np.testing.assert_allclose(float(jax.grad(f)(tau)), float(fd), rtol=1e-7)


@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_bad_time_constants_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="motor_time_constant"):
        qj.crazyflie(motor_time_constant=bad)
    with pytest.raises(ValueError, match="motor_time_constant"):
        qj.scenario("hover", plant_motor_time_constant=bad)


def test_lagging_rotors_reach_the_closed_loop():
    cfg = qj.SimConfig(steps=8, horizon=10, init_iters=3)
    instant = qj.simulate(qj.scenario("landing_nmpc"), cfg)
    lagged = qj.simulate(qj.scenario("landing_nmpc", plant_motor_time_constant=0.05), cfg)
    # instant rotors produce the command; lagging ones do not, and the flight differs
    np.testing.assert_array_equal(np.asarray(instant.thrust), np.asarray(instant.u_applied))
    assert np.max(np.abs(np.asarray(lagged.thrust - lagged.u_applied))) > 1e-4
    assert np.max(np.abs(np.asarray(lagged.x - instant.x))) > 1e-6
