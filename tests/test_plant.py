"""The plant's rotors: the first-order thrust lag (spin-up and spin-down) against its analytic
responses, the thrust curve ``T = k_f w |w|`` and its inverse as a round trip, the rotor command
(speed limits, speed grid) against the analytic clip and the grid, derivatives against central
finite differences, bad input."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared import TINY

import quadjax as qj
from quadjax.plant import motor_step, rotor_command, speed_to_thrust, thrust_to_speed

DT = 0.01
#: rotors 0, 1 spin up (command above the thrust), 2, 3 spin down
T0 = jnp.array([0.02, 0.02, 0.12, 0.02])
U_MIXED = jnp.array([0.05, 0.16, 0.01, -0.03])


def _run(tau, steps, t0, u, ratio=1.0):
    """``steps`` motor steps from thrust ``t0`` under the constant command ``u``."""
    plant = qj.crazyflie(motor_time_constant=tau, motor_spin_down_ratio=ratio)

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


def _analytic(t0, u, tau, K):
    """Ends and means of steps 1..K of ``dT/dt = (u - T) / tau`` per rotor (``tau`` (4,))."""
    t0, u, tau = (np.asarray(a, float) for a in (t0, u, tau))
    k = np.arange(1, K + 1)[:, None]
    lo, hi = np.exp(-(k - 1) * DT / tau), np.exp(-k * DT / tau)
    return u + (t0 - u) * hi, u + (t0 - u) * tau / DT * (lo - hi)


def test_spin_up_and_spin_down_follow_their_own_analytic_responses():
    """Rising rotors lag with ``tau``, falling ones with ``ratio * tau`` (each exactly)."""
    tau, ratio, K = 0.03, 2.5, 15
    ends, means = _run(tau, K, T0, U_MIXED, ratio)
    taus = np.array([tau, tau, ratio * tau, ratio * tau])
    want_end, want_mean = _analytic(T0, U_MIXED, taus, K)
    np.testing.assert_allclose(np.asarray(ends), want_end, rtol=1e-13, atol=1e-16)
    np.testing.assert_allclose(np.asarray(means), want_mean, rtol=1e-13, atol=1e-16)
    # a ratio below 1 (faster spin-down) too
    ends, _ = _run(tau, K, T0, U_MIXED, 0.4)
    want_end, _ = _analytic(T0, U_MIXED, np.array([tau, tau, 0.4 * tau, 0.4 * tau]), K)
    np.testing.assert_allclose(np.asarray(ends), want_end, rtol=1e-13, atol=1e-16)


def _symmetric_motor_step(thrust, u, tau, dt):
    """The symmetric lag written independently: one scalar constant for every rotor (``tau > 0``,
    a traced scalar, so that the exponential is the one the plant evaluates, not a folded one)."""
    decay = jnp.exp(-dt / tau)
    return u + (thrust - u) * decay, u + (thrust - u) * (tau / dt * (1.0 - decay))


@pytest.mark.parametrize("tau", [0.03, 0.2])
def test_ratio_one_is_the_symmetric_lag_to_the_bit(tau):
    """Eager against eager, jitted against jitted (XLA contracts ``a + b * c`` into an FMA under
    ``jit``, which moves the last bit of either implementation alike)."""
    plant = qj.crazyflie(motor_time_constant=tau)
    for wrap in (lambda f: f, jax.jit):
        got = wrap(motor_step)(T0, U_MIXED, plant, DT)
        want = wrap(_symmetric_motor_step)(T0, U_MIXED, plant.motor_time_constant, DT)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_derivatives_wrt_time_constant_and_ratio_match_finite_differences():
    """Central differences, h = 1e-6, float64: relative 1e-7 (truncation ~h^2, roundoff ~1e-10)."""
    f = jax.jit(lambda tau, r: jnp.sum(_run(tau, 5, T0, U_MIXED, r)[1] ** 2))
    tau, ratio, h = 0.05, 2.0, 1e-6
    g_tau, g_ratio = jax.grad(f, argnums=(0, 1))(tau, ratio)
    fd_tau = (f(tau + h, ratio) - f(tau - h, ratio)) / (2 * h)
    fd_ratio = (f(tau, ratio + h) - f(tau, ratio - h)) / (2 * h)
    np.testing.assert_allclose(float(g_tau), float(fd_tau), rtol=1e-7)
    np.testing.assert_allclose(float(g_ratio), float(fd_ratio), rtol=1e-7)
    assert abs(float(g_ratio)) > 1e-6  # the falling rotors do depend on the ratio


# -------------------------------------------------------------------------------------------------
# the thrust curve and the rotor command
def test_crazyflie_thrust_coefficient_puts_t_max_at_2500_rad_s():
    p = qj.crazyflie()
    np.testing.assert_allclose(float(p.thrust_coefficient) * 2500.0**2, float(p.t_max), rtol=1e-15)
    np.testing.assert_allclose(float(thrust_to_speed(p.t_max, p)), 2500.0, rtol=1e-15)


def test_thrust_curve_round_trips_signed_including_zero():
    p = qj.crazyflie()
    rng = np.random.default_rng(0)
    T = np.concatenate([rng.uniform(-0.2, 0.2, 64), [0.0, 1e-12, -1e-12, 0.172, -0.172]])
    w = np.asarray(thrust_to_speed(jnp.asarray(T), p))
    np.testing.assert_array_equal(np.sign(w), np.sign(T))
    back = np.asarray(speed_to_thrust(jnp.asarray(w), p))
    np.testing.assert_allclose(back, T, rtol=1e-14, atol=0.0)
    assert back[64] == 0.0
    # the other way round, and against the analytic speed sign(T) sqrt(|T| / k_f)
    k_f = float(p.thrust_coefficient)
    np.testing.assert_allclose(w, np.sign(T) * np.sqrt(np.abs(T) / k_f), rtol=1e-14, atol=0.0)
    ws = rng.uniform(-3000.0, 3000.0, 64)
    np.testing.assert_allclose(
        np.asarray(thrust_to_speed(speed_to_thrust(jnp.asarray(ws), p), p)), ws, rtol=1e-14
    )
    # the derivative: 1 / (2 sqrt(k_f |T|)) away from 0, finite (0) at 0
    dw = jax.vmap(jax.grad(lambda t: thrust_to_speed(t, p)))(jnp.asarray(T))
    np.testing.assert_allclose(dw[:64], 0.5 / np.sqrt(k_f * np.abs(T[:64])), rtol=1e-13)
    assert float(dw[64]) == 0.0


def _commands():
    rng = np.random.default_rng(1)
    t_max = float(qj.crazyflie().t_max)
    return jnp.asarray(np.concatenate([rng.uniform(-t_max, t_max, 60), [0.0, t_max, -t_max, 1e-9]]))


def test_rotor_command_is_the_identity_to_the_bit_with_the_defaults():
    u = _commands()
    p = qj.crazyflie(motor_time_constant=0.05, motor_spin_down_ratio=2.0)
    for fn in (rotor_command, jax.jit(rotor_command)):
        np.testing.assert_array_equal(np.asarray(fn(u, p)), np.asarray(u))
    g = jax.grad(lambda u: jnp.sum(rotor_command(u, p) ** 2))(u)
    np.testing.assert_array_equal(np.asarray(g), 2 * np.asarray(u))


def test_rotor_command_clips_at_the_speed_limits():
    w_lo, w_hi = -1500.0, 2000.0
    p = qj.crazyflie(rotor_speed_min=w_lo, rotor_speed_max=w_hi)
    k_f = float(p.thrust_coefficient)
    u = _commands()
    got = np.asarray(rotor_command(u, p))
    t_hi, t_lo = k_f * w_hi**2, -k_f * w_lo**2
    inside = (np.asarray(u) > t_lo) & (np.asarray(u) < t_hi)
    assert inside.sum() > 10 and (~inside).sum() > 10
    np.testing.assert_array_equal(got[inside], np.asarray(u)[inside])  # untouched, to the bit
    np.testing.assert_array_equal(got[np.asarray(u) >= t_hi], t_hi)
    np.testing.assert_array_equal(got[np.asarray(u) <= t_lo], t_lo)
    # a clipped rotor does not respond to its command
    g = jax.grad(lambda u: jnp.sum(rotor_command(u, p)))(u)
    np.testing.assert_array_equal(np.asarray(g), inside.astype(float))


@pytest.mark.parametrize("step", [10.0, 37.5])
def test_rotor_command_quantises_onto_the_speed_grid(step):
    p = qj.crazyflie(rotor_speed_step=step)
    u = _commands()
    w_in = np.sign(u) * np.sqrt(np.abs(u) / float(p.thrust_coefficient))
    w = np.asarray(thrust_to_speed(rotor_command(u, p), p))
    n = w / step
    np.testing.assert_allclose(n, np.round(n), rtol=0, atol=1e-9)  # an integer multiple
    assert np.all(np.abs(w - w_in) <= step / 2 * (1 + 1e-12))  # the nearest one
    # with a limit off the grid, the limit wins
    q = qj.crazyflie(rotor_speed_step=step, rotor_speed_max=2003.0)
    np.testing.assert_array_equal(
        np.asarray(rotor_command(jnp.asarray([0.17]), q)),
        float(q.thrust_coefficient) * 2003.0**2,
    )


# -------------------------------------------------------------------------------------------------
# bad input
@pytest.mark.parametrize("bad", [-0.01, float("nan"), float("inf")])
def test_bad_time_constants_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match="motor_time_constant"):
        qj.crazyflie(motor_time_constant=bad)
    with pytest.raises(ValueError, match="motor_time_constant"):
        qj.scenario("hover", plant_motor_time_constant=bad)


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    "overrides, field",
    [
        (dict(motor_spin_down_ratio=0.0), "motor_spin_down_ratio"),
        (dict(motor_spin_down_ratio=-1.0), "motor_spin_down_ratio"),
        (dict(motor_spin_down_ratio=NAN), "motor_spin_down_ratio"),
        (dict(motor_spin_down_ratio=INF), "motor_spin_down_ratio"),
        (dict(thrust_coefficient=0.0), "thrust_coefficient"),
        (dict(thrust_coefficient=-2e-8), "thrust_coefficient"),
        (dict(thrust_coefficient=INF), "thrust_coefficient"),
        (dict(rotor_speed_step=-1.0), "rotor_speed_step"),
        (dict(rotor_speed_step=INF), "rotor_speed_step"),
        (dict(rotor_speed_min=NAN), "rotor_speed_min"),
        (dict(rotor_speed_max=NAN), "rotor_speed_max"),
        (dict(rotor_speed_min=2000.0, rotor_speed_max=2000.0), "rotor_speed_min"),
        (dict(rotor_speed_min=INF), "rotor_speed_min"),
        (dict(rotor_speed_max=-INF), "rotor_speed_min"),
        # 4 k_f w_max^2 = 2.6 m g (w_max / 2500)^2 <= m g below 2500 / sqrt(2.6) = 1550.4 rad/s
        (dict(rotor_speed_max=1500.0), "rotor_speed_max"),
        (dict(rotor_speed_min=-3000.0, rotor_speed_max=-100.0), "rotor_speed_max"),
        (dict(thrust_coefficient=1e-9, rotor_speed_max=2500.0), "rotor_speed_max"),
    ],
)
def test_bad_rotor_values_are_refused_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=rf"QuadParams\.{field} = .* violates the rule"):
        qj.crazyflie(**overrides)
    plant = {f"plant_{k}": v for k, v in overrides.items()}
    with pytest.raises(ValueError, match=rf"the plant vehicle .*QuadParams\.{field} = "):
        qj.scenario("hover", **plant)


def test_speed_limit_that_just_lifts_is_accepted():
    """The lift rule is ``4 k_f w_max^2 > m g``: 1551 rad/s lifts the nominal Crazyflie."""
    qj.crazyflie(rotor_speed_max=1551.0)
    qj.crazyflie(rotor_speed_min=-INF, rotor_speed_max=INF, rotor_speed_step=0.0)


@pytest.mark.slow
def test_lagging_rotors_reach_the_closed_loop():
    cfg = TINY
    instant = qj.simulate(qj.scenario("landing_nmpc"), cfg)
    lagged = qj.simulate(qj.scenario("landing_nmpc", plant_motor_time_constant=0.05), cfg)
    # instant rotors produce the command; lagging ones do not, and the flight differs
    np.testing.assert_array_equal(np.asarray(instant.thrust), np.asarray(instant.u_applied))
    assert np.max(np.abs(np.asarray(lagged.thrust - lagged.u_applied))) > 1e-4
    assert np.max(np.abs(np.asarray(lagged.x - instant.x))) > 1e-6
    # rotors that are motors: asymmetric lag and an ESC speed grid (the same compiled loop)
    motors = qj.simulate(
        qj.scenario(
            "landing_nmpc",
            plant_motor_time_constant=0.05,
            plant_motor_spin_down_ratio=2.0,
            plant_rotor_speed_step=10.0,
            plant_rotor_speed_max=2500.0,
        ),
        cfg,
    )
    for name in ("x", "u_nmpc", "u_l1", "u_applied", "thrust"):
        assert np.all(np.isfinite(np.asarray(getattr(motors, name)))), name
    assert set(np.asarray(motors.status).tolist()) <= {qj.STATUS.names.index("flying")}
    assert np.max(np.abs(np.asarray(motors.x - lagged.x))) > 1e-9


def test_float32_smoke(float32):
    """With x64 off the rotor functions keep float32, and the defaults still change no bit."""
    u = jnp.asarray([0.05, -0.08, 0.0, 0.17], jnp.float32)
    p = qj.crazyflie(motor_time_constant=0.05, motor_spin_down_ratio=2.0)
    np.testing.assert_array_equal(np.asarray(rotor_command(u, p)), np.asarray(u))
    q = qj.crazyflie(rotor_speed_step=10.0, rotor_speed_max=2000.0)
    for out in (rotor_command(u, q), *motor_step(jnp.full(4, 0.06, jnp.float32), u, p, 0.01)):
        assert out.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(out)))
    w = np.asarray(thrust_to_speed(rotor_command(u, q), q))
    np.testing.assert_allclose(w / 10.0, np.round(w / 10.0), atol=1e-3)
