"""Faults beyond the thesis: wind and gust, sensor noise, measurement delay, UGV manoeuvres, inertia
error and rotor loss (``quadjax.environment``, ``quadjax.plant``, ``quadjax.closed_loop``).

Oracles: the braking distance ``s0^2 / (2 a)``, the circle of radius ``s0 / r``, finite differences
and ``jax.jacfwd`` of the UGV position, the exact flow of a constant force (``F t / m``, ``F t^2 /
(2 m)``), sample moments of the noise, the delayed copy of the true state, lanes run beside a
failing lane against the same lanes run beside a healthy one.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared import LOOP

import quadjax as qj
from quadjax.closed_loop import SimConfig, simulate, simulate_batch
from quadjax.plant import STATUS, plant_step
from quadjax.rotations import quat_conjugate, quat_multiply
from quadjax.scenarios import _CRAZYFLIE_INERTIA, FAULT_SCENARIOS, SCENARIOS, stack

PARAMS = qj.crazyflie()
#: the closed loop of tests/test_closed_loop.py (batches of 3 share its compiled program)
CFG = LOOP
NOISE = (0.002, float(np.deg2rad(0.5)), 0.005, 0.05)

ugv_position_jit = jax.jit(qj.ugv_position)
ugv_velocity_jit = jax.jit(qj.ugv_velocity_at)


# -------------------------------------------------------------------------------------------------
# the UGV braking and turning
def test_default_ugv_motion_is_p0_plus_t_v_to_the_bit():
    env = qj.ugv(PARAMS, speed=0.7, heading=(3.0, -4.0), deck_height=0.2, position0=(1.0, 2.0))
    t = jnp.linspace(0.0, 20.0, 41)
    p = jax.vmap(ugv_position_jit, (0, None))(t, env)
    # the formula before the manoeuvres existed, compiled the same way (XLA may fuse t v + p0)
    old = jax.jit(jax.vmap(lambda t, env: env.ugv_position0 + t * env.ugv_velocity, (0, None)))
    np.testing.assert_array_equal(p, old(t, env))
    v = jax.vmap(ugv_velocity_jit, (0, None))(t, env)
    np.testing.assert_array_equal(v, jnp.broadcast_to(env.ugv_velocity, v.shape))


def test_braking_distance_and_stop():
    s0, a, tm = 0.5, 0.5, 3.0
    env = qj.ugv(PARAMS, speed=s0, heading=(0.6, 0.8), maneuver_time=tm, brake_decel=a)
    h = np.array([0.6, 0.8, 0.0])
    for tau in (0.0, 0.3, 0.7, 0.999):  # still rolling: s0 tau - a tau^2 / 2
        expected = (s0 * tm + s0 * tau - a * tau**2 / 2) * h
        np.testing.assert_allclose(ugv_position_jit(tm + tau, env), expected, atol=1e-14)
        np.testing.assert_allclose(ugv_velocity_jit(tm + tau, env), (s0 - a * tau) * h, atol=1e-14)
    for t in (tm + s0 / a, tm + 2.0, 100.0):  # stopped after s0 / a: s0^2 / (2 a) further on
        np.testing.assert_allclose(
            ugv_position_jit(t, env), (s0 * tm + s0**2 / (2 * a)) * h, atol=1e-14
        )
        np.testing.assert_allclose(ugv_velocity_jit(t, env), 0.0, atol=1e-15)


def test_braking_to_a_floor_speed_then_on_at_it():
    """``brake_to``: the braking ends at that speed, held from then on (straight: the closed form
    ``s0 T - a T^2 / 2 + v_f (tau - T)``; turning: the velocity's integral by quadrature, an
    independent path)."""
    s0, a, vf, tm = 3.0, 1.0, 1.5, 0.5
    env = qj.ugv(PARAMS, speed=s0, heading=(0.6, 0.8), maneuver_time=tm, brake_decel=a,
                 brake_to=vf)
    h = np.array([0.6, 0.8, 0.0])
    big_t = (s0 - vf) / a
    for tau in (0.5, big_t, 2.0, 7.0):
        tb = min(tau, big_t)
        expected = (s0 * tm + s0 * tb - a * tb**2 / 2 + vf * (tau - tb)) * h
        np.testing.assert_allclose(ugv_position_jit(tm + tau, env), expected, atol=1e-13)
        np.testing.assert_allclose(ugv_velocity_jit(tm + tau, env), max(s0 - a * tau, vf) * h,
                                   atol=1e-14)
    turning = dataclasses.replace(env, turn_rate=jnp.asarray(0.4))
    ts = np.linspace(0.0, tm + 5.0, 20001)
    v = np.asarray(jax.vmap(ugv_velocity_jit, (0, None))(jnp.asarray(ts), turning))
    quad = np.trapezoid(v, ts, axis=0)
    np.testing.assert_allclose(np.asarray(ugv_position_jit(ts[-1], turning)) - np.asarray(
        turning.ugv_position0), quad, atol=1e-6)
    with pytest.raises(ValueError, match="brake_to >= 0"):
        qj.ugv(PARAMS, brake_to=-1.0)


@pytest.mark.parametrize("r", [0.3, -0.05, 2.0])
def test_turning_on_a_circle_of_radius_s0_over_r(r):
    s0, tm, theta0 = 0.5, 1.0, 0.4
    env = qj.ugv(PARAMS, speed=s0, heading=(np.cos(theta0), np.sin(theta0)), maneuver_time=tm)
    env = dataclasses.replace(env, turn_rate=jnp.asarray(r))
    start = s0 * tm * np.array([np.cos(theta0), np.sin(theta0)])
    rad = s0 / r
    centre = start + rad * np.array([-np.sin(theta0), np.cos(theta0)])
    for tau in (0.0, 0.05, 0.2, 1.0, 3.0, 10.0):
        th = theta0 + r * tau
        arc = centre + rad * np.array([np.sin(th), -np.cos(th)])
        p = np.asarray(ugv_position_jit(tm + tau, env))
        np.testing.assert_allclose(p[:2], arc, atol=1e-13)
        np.testing.assert_allclose(np.linalg.norm(p[:2] - centre), abs(rad), rtol=1e-12)
        v = np.asarray(ugv_velocity_jit(tm + tau, env))
        np.testing.assert_allclose(v[:2], s0 * np.array([np.cos(th), np.sin(th)]), atol=1e-14)


def _manoeuvre(a, r):
    env = qj.ugv(PARAMS, speed=0.5, heading=(1.0, 2.0), position0=(0.3, -0.2), maneuver_time=1.0)
    return dataclasses.replace(env, brake_decel=jnp.asarray(a), turn_rate=jnp.asarray(r))


@pytest.mark.parametrize("a, r", [(0.2, 0.3), (0.0, 0.3), (0.2, 0.0), (0.3, 1e-7), (0.0, 0.0)])
def test_ugv_velocity_is_the_derivative_of_ugv_position(a, r):
    env = _manoeuvre(a, r)
    ts = jnp.asarray([0.5, 1.01, 1.05, 1.5, 2.3, 2.6, 4.0, 9.0])  # a stop at 3.5 s when a = 0.2
    jac = jax.jit(jax.vmap(jax.jacfwd(qj.ugv_position), (0, None)))(ts, env)
    vel = jax.vmap(ugv_velocity_jit, (0, None))(ts, env)
    np.testing.assert_allclose(jac, vel, atol=1e-13)
    h = 1e-6
    fd = (
        jax.vmap(ugv_position_jit, (0, None))(ts + h, env)
        - jax.vmap(ugv_position_jit, (0, None))(ts - h, env)
    ) / (2 * h)
    np.testing.assert_allclose(fd, vel, atol=1e-8)


def test_manoeuvre_derivatives_are_finite_and_true_at_zero():
    """d p / d a and d p / d r at a = r = 0 (the defaults, selected to the bit) against central
    differences, and ``-tau^2 / 2`` along the heading for braking."""
    t = 3.0

    def pos(ar):
        return qj.ugv_position(t, _manoeuvre(ar[0], ar[1]))

    jac = np.asarray(jax.jit(jax.jacfwd(pos))(jnp.zeros(2)))
    assert np.all(np.isfinite(jac))
    h = 1e-6
    p0 = np.asarray(pos(jnp.zeros(2)))
    # a >= 0: one-sided (the position is linear in a before the stop)
    fd_a = (np.asarray(pos(jnp.asarray([h, 0.0]))) - p0) / h
    fd_r = (np.asarray(pos(jnp.asarray([0.0, h]))) - np.asarray(pos(jnp.asarray([0.0, -h])))) / (
        2 * h
    )
    np.testing.assert_allclose(jac[:, 0], fd_a, atol=1e-7)
    np.testing.assert_allclose(jac[:, 1], fd_r, atol=1e-7)
    heading = np.array([1.0, 2.0, 0.0]) / np.sqrt(5.0)
    np.testing.assert_allclose(jac[:, 0], -(2.0**2) / 2 * heading, atol=1e-12)
    grad_r = jax.jit(jax.grad(lambda r: jnp.sum(pos(jnp.stack([0.0, r])))))(0.0)
    assert np.isfinite(float(grad_r))


def test_landed_vehicle_rides_the_turning_deck():
    env = qj.ugv(PARAMS, speed=0.5, deck_height=0.2, maneuver_time=0.0, turn_rate=0.4)
    dt = 0.01
    flight = qj.plant.Flight(
        status=STATUS.landed,
        t=jnp.asarray(2.0),
        touchdown_speed=jnp.asarray(0.1),
        event_time=jnp.asarray(1.0),
    )
    offset = jnp.asarray([0.1, -0.05])
    x = qj.hover_state((0.0, 0.0, 0.2))
    x = x.at[:2].set(qj.ugv_position(2.0, env)[:2] + offset)
    step = jax.jit(lambda x, f: qj.plant.contact(x, x, f, env, 0.5, dt))
    for _ in range(50):
        x, flight = step(x, flight)
    np.testing.assert_allclose(x[:2], qj.ugv_position(flight.t, env)[:2] + offset, atol=1e-14)
    np.testing.assert_allclose(x[7:10], qj.ugv_velocity_at(flight.t, env), atol=1e-15)


# -------------------------------------------------------------------------------------------------
# wind and gust
def _coast(env, plant, n, dt=0.01):
    """``n`` plant steps with zero thrust from rest at 5 m (no contact)."""
    model = qj.QuadrotorModel()

    def body(x, k):
        xn, _ = plant_step(x, jnp.zeros(4), k * dt, model, plant, env, dt)
        return xn, xn

    return jax.jit(lambda x0: jax.lax.scan(body, x0, jnp.arange(n)))(qj.hover_state((0, 0, 5.0)))


def test_gust_gives_exactly_f_duration_over_m():
    plant = qj.crazyflie(drag=0.0)
    m = float(plant.mass)
    force = np.array([0.03, 0.1, -0.02])
    # the window [0.095, 0.295) s holds the 20 step starts 0.10 ... 0.29
    env = qj.ugv(PARAMS, gust_force=tuple(force), gust_start=0.095, gust_duration=0.2)
    n, dt = 50, 0.01
    x, _ = _coast(env, plant, n, dt)
    x = np.asarray(x)
    g = float(plant.gravity)
    dv = force * 0.2 / m
    np.testing.assert_allclose(x[7:10], dv + np.array([0, 0, -g * n * dt]), rtol=1e-12, atol=1e-14)
    # position: F/m (dur^2 / 2 + dur (T - t_end)), T = 0.5, t_end = 0.3
    dp = force / m * (0.2**2 / 2 + 0.2 * 0.2)
    np.testing.assert_allclose(x[:3], dp + [0, 0, 5.0 - g * (n * dt) ** 2 / 2], rtol=1e-12)
    np.testing.assert_allclose(x[3:7], [1.0, 0, 0, 0], atol=0)


def test_steady_wind_is_the_exact_flow_of_a_constant_force():
    plant = qj.crazyflie(drag=0.0)
    force = np.array([0.02, -0.01, 0.0])
    env = qj.ugv(PARAMS, wind_force=tuple(force))
    n, dt = 37, 0.01
    x, _ = _coast(env, plant, n, dt)
    t = n * dt
    a = force / float(plant.mass)
    np.testing.assert_allclose(np.asarray(x[7:9]), a[:2] * t, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(x[:2]), a[:2] * t**2 / 2, rtol=1e-12)


def test_external_force_window_is_half_open():
    env = qj.ugv(PARAMS, wind_force=(0.0, 0.01, 0.0), gust_force=(0.5, 0, 0), gust_start=1.0)
    env = dataclasses.replace(env, gust_duration=jnp.asarray(0.5))
    f = jax.jit(qj.external_force)
    np.testing.assert_array_equal(f(0.999, env), [0.0, 0.01, 0.0])
    np.testing.assert_array_equal(f(1.0, env), [0.5, 0.01, 0.0])
    np.testing.assert_array_equal(f(1.4999, env), [0.5, 0.01, 0.0])
    np.testing.assert_array_equal(f(1.5, env), [0.0, 0.01, 0.0])


# -------------------------------------------------------------------------------------------------
# sensor noise
def _noise_samples(env, n=4000):
    q = jnp.asarray([0.9, 0.1, -0.3, 0.2])
    x = qj.hover_state((1.0, -2.0, 3.0)).at[3:7].set(q / jnp.linalg.norm(q)).at[7:].set(0.3)
    ys = jax.jit(jax.vmap(qj.measured_state, (None, 0, None)))(x, jnp.arange(n), env)
    return x, ys


def test_noise_sample_moments():
    env = qj.ugv(PARAMS, noise_std=NOISE, noise_seed=11)
    x, ys = _noise_samples(env)
    x, ys = np.asarray(x), np.asarray(ys)
    np.testing.assert_allclose(np.linalg.norm(ys[:, 3:7], axis=1), 1.0, atol=1e-14)
    # the attitude noise is the rotation vector of q^-1 o q_meas (small angle: 2 * vector part)
    dq = np.asarray(jax.vmap(quat_multiply, (None, 0))(quat_conjugate(x[3:7]), ys[:, 3:7]))
    angle = 2.0 * np.arctan2(np.linalg.norm(dq[:, 1:], axis=1), dq[:, 0])
    rotvec = (
        np.asarray(dq[:, 1:]) / np.linalg.norm(dq[:, 1:], axis=1, keepdims=True) * angle[:, None]
    )
    blocks = [ys[:, :3] - x[:3], rotvec, ys[:, 7:10] - x[7:10], ys[:, 10:] - x[10:]]
    for std, e in zip(NOISE, blocks, strict=True):
        e = np.asarray(e)
        np.testing.assert_allclose(e.std(axis=0), std, rtol=0.1)
        assert np.all(np.abs(e.mean(axis=0)) < 4 * std / np.sqrt(len(e)) * 1.5)


def test_noise_zero_std_is_the_state_to_the_bit_and_seeds_differ():
    x, ys = _noise_samples(qj.ugv(PARAMS, noise_seed=5), n=10)
    np.testing.assert_array_equal(ys, jnp.broadcast_to(x, ys.shape))
    # a block with std 0 stays exact while the others are noisy
    _, ys = _noise_samples(qj.ugv(PARAMS, noise_std=(0.0, 0.01, 0.0, 0.1), noise_seed=5), n=10)
    np.testing.assert_array_equal(ys[:, :3], jnp.broadcast_to(x[:3], (10, 3)))
    np.testing.assert_array_equal(ys[:, 7:10], jnp.broadcast_to(x[7:10], (10, 3)))
    a = _noise_samples(qj.ugv(PARAMS, noise_std=NOISE, noise_seed=1), n=10)[1]
    b = _noise_samples(qj.ugv(PARAMS, noise_std=NOISE, noise_seed=1), n=10)[1]
    c = _noise_samples(qj.ugv(PARAMS, noise_std=NOISE, noise_seed=2), n=10)[1]
    np.testing.assert_array_equal(a, b)
    assert np.all(np.asarray(a) != np.asarray(c))


# -------------------------------------------------------------------------------------------------
# bad input
@pytest.mark.parametrize(
    "field, value",
    [
        ("noise_std", (0.0, -0.1, 0.0, 0.0)),
        ("noise_std", (0.0, float("nan"), 0.0, 0.0)),
        ("noise_std", (0.0, float("inf"), 0.0, 0.0)),
        ("gust_duration", -0.1),
        ("brake_decel", -0.5),
        ("measurement_delay", 1.5),
        ("measurement_delay", -1),
        ("noise_seed", 0.5),
        ("noise_seed", -3),
        ("maneuver_time", -1.0),
        ("gust_force", (0.0, float("nan"), 0.0)),
    ],
)
def test_bad_fault_values_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        qj.ugv(PARAMS, **{field: value})
    with pytest.raises(ValueError, match=field):
        qj.scenario("landing_l1_ge", **{field: value})
    env = qj.ugv(PARAMS)
    bad = jnp.asarray(value, jnp.float64)
    with pytest.raises(ValueError, match=f"Environment.{field}"):
        dataclasses.replace(env, **{field: bad})


def test_delay_not_shorter_than_the_run_is_refused_before_tracing():
    with pytest.raises(ValueError, match="measurement_delay"):
        simulate(qj.scenario("landing_l1_ge", measurement_delay=10), SimConfig(steps=10))
    batch = qj.scenarios(["landing_l1_ge", "landing_nmpc"], measurement_delay=12)
    with pytest.raises(ValueError, match="measurement_delay"):
        simulate_batch(batch, SimConfig(steps=12))
    with pytest.raises(ValueError, match="max_delay"):
        SimConfig(max_delay=-1)


# -------------------------------------------------------------------------------------------------
# scenarios and sweeps
def test_fault_scenarios_apart_from_the_thesis_set():
    assert not set(FAULT_SCENARIOS) & set(SCENARIOS)
    for fault in ("gust", "wind", "noise", "delay", "brake", "turn", "inertia", "rotor_loss"):
        assert {f"{fault}_l1_ge", f"{fault}_nmpc_ge"} <= set(FAULT_SCENARIOS)
    with pytest.raises(ValueError, match="gust_l1_ge"):
        qj.scenario("gust_l1_gee")
    np.testing.assert_array_equal(_CRAZYFLIE_INERTIA, np.asarray(PARAMS.inertia))
    sc = qj.scenario("inertia_l1_ge")
    np.testing.assert_allclose(sc.plant.inertia, 1.3 * PARAMS.inertia, rtol=1e-15)
    np.testing.assert_array_equal(sc.model.inertia, PARAMS.inertia)
    # the caller's overrides replace a fault scenario's own settings
    sc = qj.scenario("gust_l1_ge", gust_force=0.05)
    np.testing.assert_array_equal(sc.env.gust_force, [0.05, 0.0, 0.0])
    assert float(sc.env.gust_duration) == 0.2
    from quadjax.scenarios import override_names

    assert {"wind_force", "noise_seed", "measurement_delay", "turn_rate"} <= set(override_names())


def test_sweep_configs_over_noise_seed_and_gust_force_reach_the_scenarios():
    from quadjax import sweeps
    from quadjax.scenarios import scenario

    config = sweeps.parse_config(
        dict(scenario="noise_l1_ge", duration=1.0, grid={"noise_seed": [0, 1, 2]})
    )
    runs = sweeps.run_table(config)
    kwargs = sweeps.plan.resolve_runs(config, runs, sweeps.plan.monte_carlo_draws(config, np.float64))
    sweeps.plan.check_scenarios(config, runs, kwargs)
    envs = [scenario(r[0], **kw).env for r, kw in zip(runs, kwargs, strict=True)]
    assert [float(e.noise_seed) for e in envs] == [0.0, 1.0, 2.0]
    assert all(float(e.noise_std[0]) == NOISE[0] for e in envs)
    config = sweeps.parse_config(
        dict(
            scenario="landing_l1_ge",
            duration=1.0,
            grid={"gust_force": [0.0, 0.1]},
            samples=3,
            monte_carlo={"noise_seed": {"uniform": [0.0, 0.0]}},
        )
    )
    runs = sweeps.run_table(config)
    kwargs = sweeps.plan.resolve_runs(config, runs, sweeps.plan.monte_carlo_draws(config, np.float64))
    forces = [
        np.asarray(scenario(r[0], **kw).env.gust_force) for r, kw in zip(runs, kwargs, strict=True)
    ]
    np.testing.assert_array_equal(forces[0], [0, 0, 0])
    np.testing.assert_array_equal(forces[-1], [0.1, 0, 0])
    with pytest.raises(ValueError, match="noise_std"):
        sweeps.parse_config(dict(scenario="landing_l1_ge", grid={"noise_std": [0.1, 0.2]}))


# -------------------------------------------------------------------------------------------------
# the closed loop (batches of 3 lanes, CFG: the program of tests/test_closed_loop.py)
def _early(name):
    """A fault scenario with its events moved into a short run."""
    return qj.scenario(name, gust_start=0.1, maneuver_time=0.1)


@pytest.fixture(scope="module")
def noisy_runs():
    lanes = [
        qj.scenario("landing_l1_ge", noise_seed=7),  # zero std: the seed changes nothing
        qj.scenario("noise_l1_ge", noise_seed=1),
        qj.scenario("noise_l1_ge", noise_seed=2),
    ]
    return simulate_batch(stack(lanes), CFG)


def test_noise_in_the_loop(noisy_runs):
    lanes = [
        qj.scenario("landing_l1_ge"),
        *(qj.scenario("noise_l1_ge", noise_seed=s) for s in (1, 3)),
    ]
    plain = simulate_batch(stack(lanes), CFG)
    tr = noisy_runs
    # zero std: the default run to the bit, whatever the seed; the same seed: the same run
    for name in ("x", "u_nmpc", "u_l1", "thrust", "x_measured"):
        np.testing.assert_array_equal(getattr(tr, name)[:2], getattr(plain, name)[:2])
    np.testing.assert_array_equal(tr.x_measured[0], tr.x[0, :-1])
    # another seed, another run
    assert np.max(np.abs(np.asarray(tr.x[1] - tr.x[2]))) > 1e-6
    # the controller saw the noisy state, the plant kept the true one
    err = np.asarray(tr.x_measured[1, :, :3] - tr.x[1, :-1, :3])
    np.testing.assert_allclose(err.std(), NOISE[0], rtol=0.25)
    assert np.all(np.isfinite(np.asarray(tr.x)))


def test_rotor_loss_is_a_status_and_leaves_other_lanes_alone(noisy_runs):
    lanes = [
        qj.scenario("landing_l1_ge", noise_seed=7),
        qj.scenario("noise_l1_ge", noise_seed=1),
        qj.scenario("rotor_loss_l1_ge"),
    ]
    tr = simulate_batch(stack(lanes), CFG)
    failed = STATUS.names[int(tr.status[2, -1])]
    assert failed in ("crashed", "diverged")
    assert np.isfinite(float(tr.event_time[2]))
    for leaf in jax.tree.leaves(tr):
        if jnp.issubdtype(leaf.dtype, jnp.floating) and leaf.ndim > 1:
            assert np.all(np.isfinite(np.asarray(leaf[2])))
    for name in ("x", "u_nmpc", "u_l1", "u_applied", "thrust", "status", "x_measured"):
        np.testing.assert_array_equal(getattr(tr, name)[:2], getattr(noisy_runs, name)[:2])


@pytest.mark.parametrize(
    "names",
    [
        ["gust_l1_ge", "wind_l1_ge", "brake_l1_ge"],
        ["turn_l1_ge", "inertia_l1_ge", "noise_nmpc_ge"],
        ["gust_nmpc_ge", "wind_nmpc_ge", "brake_nmpc_ge"],
        ["turn_nmpc_ge", "inertia_nmpc_ge", "rotor_loss_nmpc_ge"],
    ],
)
def test_fault_scenarios_run(names):
    tr = simulate_batch(stack([_early(n) for n in names]), CFG)
    assert np.all(np.isfinite(np.asarray(tr.x)))
    assert np.all(np.isfinite(np.asarray(tr.u_applied)))
    for i, n in enumerate(names):
        if "rotor_loss" not in n:
            assert STATUS.names[int(tr.status[i, -1])] == "flying", n


def test_gust_moves_the_vehicle_and_the_l1_pushes_back():
    """Closed loop, CFG: a 0.1 N lateral gust from 0.1 s to 0.3 s; the drift it causes is about
    ``F dur / m`` in velocity at the gust's end (the controllers react one sample later)."""
    tr = simulate_batch(
        stack([_early("gust_l1_ge"), _early("gust_nmpc_ge"), qj.scenario("landing_l1_ge")]),
        CFG,
    )
    vy = np.asarray(tr.x[:, :, 8])
    k_end = 30  # the state at 0.3 s
    m = float(PARAMS.mass)
    assert 0.3 * 0.1 * 0.2 / m < vy[0, k_end] < 1.2 * 0.1 * 0.2 / m
    assert np.max(np.abs(vy[2])) < 1e-9  # no gust: no lateral motion


# delay: one program with max_delay = 2 (its own compile)
@pytest.fixture(scope="module")
def delayed_runs():
    lanes = [
        qj.scenario("delay_l1_ge"),
        qj.scenario("delay_nmpc_ge", noise_std=NOISE, noise_seed=3),
        qj.scenario("landing_l1_ge", measurement_delay=1),
    ]
    return simulate_batch(stack(lanes), CFG), lanes


@pytest.mark.slow
def test_delay_the_controller_sees_the_state_d_steps_earlier(delayed_runs):
    tr, lanes = delayed_runs
    x, seen = np.asarray(tr.x), np.asarray(tr.x_measured)
    x0 = np.asarray(lanes[0].x0)
    for lane, d in ((0, 2), (2, 1)):
        np.testing.assert_array_equal(seen[lane, :d], np.broadcast_to(x0, (d, 13)))
        np.testing.assert_array_equal(seen[lane, d:], x[lane, : CFG.steps - d])
    # with noise: the noisy measurement of step k - 2
    ks = jnp.arange(CFG.steps - 2)
    expected = jax.jit(jax.vmap(qj.measured_state, (0, 0, None)))(
        tr.x[1, : CFG.steps - 2], ks, lanes[1].env
    )
    np.testing.assert_allclose(seen[1, 2:], expected, rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(seen[1, :2], np.broadcast_to(x0, (2, 13)))
    assert np.all(np.isfinite(x))
    assert all(STATUS.names[int(s)] == "flying" for s in tr.status[:, -1])


def test_float32_faults(float32):
    env = qj.ugv(
        qj.crazyflie(),
        speed=0.5,
        maneuver_time=1.0,
        brake_decel=0.2,
        turn_rate=0.3,
        noise_std=NOISE,
        noise_seed=4,
        wind_force=(0.0, 0.01, 0.0),
    )
    assert env.brake_decel.dtype == jnp.float32
    t = jnp.asarray([0.5, 1.0, 1.001, 2.0, 4.0, 9.0], jnp.float32)
    p = jax.vmap(ugv_position_jit, (0, None))(t, env)
    v = jax.vmap(ugv_velocity_jit, (0, None))(t, env)
    assert p.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(p)))
    # the circle-and-brake closed form against a float64 numerical integral of the velocity
    tau = np.linspace(0.0, 8.0, 80001)
    s = np.maximum(0.5 - 0.2 * tau, 0.0)
    vx, vy = s * np.cos(0.3 * tau), s * np.sin(0.3 * tau)
    dx = np.sum((vx[1:] + vx[:-1]) / 2) * (tau[1] - tau[0])
    dy = np.sum((vy[1:] + vy[:-1]) / 2) * (tau[1] - tau[0])
    np.testing.assert_allclose(np.asarray(p[-1, :2]), [0.5 + dx, dy], atol=2e-6)
    np.testing.assert_allclose(np.asarray(v[-1]), 0.0, atol=1e-7)
    y = jax.jit(qj.measured_state)(qj.hover_state((0.0, 0.0, 1.0), jnp.float32), 3, env)
    assert y.dtype == jnp.float32 and np.all(np.isfinite(np.asarray(y)))
    assert qj.external_force(0.0, env).dtype == jnp.float32


def test_the_physical_perturbations_scale_each_runs_own_plant():
    """``reproduce --perturb physical``: each draw multiplies the run's own plant value (the heavy
    scenario stays twice as heavy, rotor 4 of the one-rotor scenario stays at half times its
    draw), a vector (the inertia) by one factor, each rotor by its own; the controller's model is
    untouched (it does not know)."""
    from quadjax import sweeps
    from quadjax.cli import PERTURBATION_PRESETS
    from quadjax.scenarios import scenario

    config = sweeps.parse_config(dict(scenario=["heavy_l1_ge", "rotor_l1_ge"], duration=1.0,
                                      samples=3, monte_carlo=PERTURBATION_PRESETS["physical"]))
    runs = sweeps.run_table(config)
    draws = sweeps.plan.monte_carlo_draws(config, np.float64)
    kwargs = sweeps.plan.resolve_runs(config, runs, draws)
    sweeps.plan.check_scenarios(config, runs, kwargs)
    nominal = {name: scenario(name) for name in ("heavy_l1_ge", "rotor_l1_ge")}
    for i, ((name, *_), kw) in enumerate(zip(runs, kwargs, strict=True)):
        sc, base = scenario(name, **kw), nominal[name]
        np.testing.assert_allclose(float(sc.plant.mass),
                                   float(base.plant.mass) * draws["plant_mass"][i], rtol=1e-12)
        np.testing.assert_allclose(np.asarray(sc.plant.inertia), np.asarray(base.plant.inertia)
                                   * draws["plant_inertia"][i], rtol=1e-12)
        gains = [draws[f"rotor{j}"][i] for j in (1, 2, 3, 4)]
        np.testing.assert_allclose(np.asarray(sc.env.rotor_gain),
                                   np.asarray(base.env.rotor_gain) * gains, rtol=1e-12)
        assert 0.0 <= float(sc.plant.motor_time_constant) <= 0.02
        assert float(sc.model.mass) == float(base.model.mass)  # the controller does not know
        assert float(sc.model.motor_time_constant) == 0.0
    assert len(set(np.round(draws["rotor1"], 12))) == 3  # fresh draws per sample
    with pytest.raises(ValueError, match="relative factor"):
        sweeps.parse_config(dict(scenario="landing_l1_ge", samples=2,
                                 monte_carlo={"plant_inertia": {"normal": [1.0, 0.1]}}))
