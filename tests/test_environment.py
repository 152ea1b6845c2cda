"""``quadjax.environment`` (ground effect (3.1.8)-(3.1.9), UGV, faults (5.5.1)) and ``reference``.

Oracles: the printed formulas evaluated in numpy, Cheeseman-Bennett at ``rho = 1``, the
thesis' clamp at ``z / r = 0.8`` (ratio ~6 for ``rho = 8.6``), and numpy finite differences and
extrapolation for (4.2.13)-(4.2.14).
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import quadjax as qj
from quadjax import (
    apply_plant_effects,
    crazyflie,
    estimate_velocity,
    extrapolate_reference,
    ground_effect,
    hover_state,
    landing_target,
    surface_height,
    ugv,
    ugv_position,
)

PARAMS = crazyflie()
R_ROTOR = 0.023
RHO = 8.6

ground_effect_jit = jax.jit(ground_effect)
apply_plant_effects_jit = jax.jit(apply_plant_effects)
surface_height_jit = jax.jit(surface_height)


def _thesis_ratio(z, rho=RHO, r=R_ROTOR):
    """``T_out / T_in`` from (3.1.9) as printed: ``T_in / T_out = 1 - rho (r / (4 z))^2``."""
    return 1.0 / (1.0 - rho * (r / (4.0 * np.asarray(z))) ** 2)


# -------------------------------------------------------------------------------------------------
# ground effect
HEIGHTS = np.array([0.8, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0]) * R_ROTOR


def test_ground_effect_matches_3_1_9():
    np.testing.assert_allclose(
        ground_effect_jit(HEIGHTS, PARAMS), _thesis_ratio(HEIGHTS), rtol=1e-14
    )


@given(st.floats(0.8 * R_ROTOR, 2.0))
def test_ground_effect_matches_3_1_9_hypothesis(z):
    np.testing.assert_allclose(ground_effect_jit(z, PARAMS), _thesis_ratio(z), rtol=1e-14)
    assert float(ground_effect_jit(z, PARAMS)) >= 1.0


def test_ground_effect_clamped_below_0_8_r():
    at_clamp = _thesis_ratio(0.8 * R_ROTOR)
    np.testing.assert_allclose(
        at_clamp, 1.0 / (1.0 - RHO / 10.24), rtol=1e-14
    )  # (4 * 0.8)^2 = 10.24
    assert 6.0 < at_clamp < 6.5  # "roughly a ratio of 6" (section 3.1); 6.24 for rho = 8.6
    below = np.array([0.79, 0.5, 0.1, 0.0, -1.0]) * R_ROTOR
    np.testing.assert_allclose(ground_effect_jit(below, PARAMS), at_clamp, rtol=1e-14)


def test_ground_effect_gradient_zero_inside_clamp_and_positive_above():
    dg = jax.jit(jax.grad(ground_effect))
    assert float(dg(jnp.asarray(0.5 * R_ROTOR), PARAMS)) == 0.0
    # d/dz of 1 / (1 - rho r^2 / (16 z^2)) = -2 rho r^2 / (16 z^3) / (1 - ...)^2
    z = 2.0 * R_ROTOR
    a = RHO * R_ROTOR**2 / 16.0
    expected = -2.0 * a / z**3 / (1.0 - a / z**2) ** 2
    np.testing.assert_allclose(dg(jnp.asarray(z), PARAMS), expected, rtol=1e-12)


def test_ground_effect_rho_one_is_cheeseman_bennett():
    p1 = crazyflie(rho=1.0)
    cheeseman_bennett = 1.0 / (1.0 - (R_ROTOR / (4.0 * HEIGHTS)) ** 2)  # (3.1.8)
    np.testing.assert_allclose(ground_effect_jit(HEIGHTS, p1), cheeseman_bennett, rtol=1e-14)


def test_ground_effect_vanishes_far_away():
    far = np.array([1.0, 10.0, 100.0])
    g = np.asarray(ground_effect_jit(far, PARAMS))
    np.testing.assert_allclose(g, 1.0, atol=1e-3)
    assert np.all(np.diff(g) < 0) and np.all(g > 1.0)  # monotone decrease towards 1
    np.testing.assert_allclose(ground_effect_jit(1e4, PARAMS), 1.0, atol=1e-12)


def test_ground_effect_rho_zero_is_off():
    np.testing.assert_array_equal(ground_effect_jit(HEIGHTS, crazyflie(rho=0.0)), 1.0)


# -------------------------------------------------------------------------------------------------
# plant effects (section 5.2, (5.5.1))
def _at(z, xy=(0.0, 0.0)):
    return hover_state((xy[0], xy[1], z))


def test_plant_effects_amplify_positive_thrust_only():
    env = ugv(PARAMS, speed=0.0)
    z = 1.5 * R_ROTOR
    u = jnp.array([0.1, -0.1, 0.0, 0.05])
    out = np.asarray(apply_plant_effects_jit(u, _at(z), 0.0, PARAMS, env))
    k = _thesis_ratio(z)
    np.testing.assert_allclose(out, [0.1 * k, -0.1, 0.0, 0.05 * k], rtol=1e-14)


@given(
    st.lists(st.floats(-0.2, 0.2, allow_subnormal=False), min_size=4, max_size=4),
    st.floats(0.0, 0.5),
)
def test_plant_effects_never_amplify_negative_thrust(u, z):
    env = ugv(PARAMS, speed=0.0)
    u = np.asarray(u)
    out = np.asarray(apply_plant_effects_jit(u, _at(z), 0.0, PARAMS, env))
    neg = u <= 0
    np.testing.assert_array_equal(out[neg], u[neg])
    assert np.all(out[~neg] >= u[~neg])


def test_plant_effects_rotor_gain():
    """A damaged propeller (5.5.1): thrust scaled by ``diag(rotor_gain)``, then ground effect."""
    gain = (1.0, 0.5, 1.0, 0.8)
    u = jnp.array([0.1, 0.1, -0.05, 0.07])
    env_off = ugv(PARAMS, speed=0.0, rotor_gain=gain, ground_effect=False)
    out = apply_plant_effects_jit(u, _at(1.0), 0.0, PARAMS, env_off)
    np.testing.assert_allclose(out, np.asarray(gain) * np.asarray(u), rtol=1e-15)
    env = ugv(PARAMS, speed=0.0, rotor_gain=gain)
    # near the ground: gain first, then the cushion on positive thrust
    z = 2.0 * R_ROTOR
    out = apply_plant_effects_jit(u, _at(z), 0.0, PARAMS, env)
    expected = np.asarray(gain) * np.asarray(u)
    expected = np.where(expected > 0, _thesis_ratio(z) * expected, expected)
    np.testing.assert_allclose(out, expected, rtol=1e-14)


def test_plant_effects_identity_without_ground_effect():
    env = ugv(PARAMS, speed=0.0, ground_effect=False)
    u = jnp.array([0.1, -0.1, 0.0, 0.05])
    for z in (0.0, 0.5 * R_ROTOR, 2.0 * R_ROTOR, 1.0):
        np.testing.assert_array_equal(apply_plant_effects_jit(u, _at(z), 0.0, PARAMS, env), u)


def test_plant_effects_use_deck_height_only_inside_footprint():
    """Deck at 0.3 m, half size 0.5 m, UGV at 1 m/s along x; height is taken above what is below."""
    deck = 0.3
    env = ugv(
        PARAMS, speed=1.0, heading=(1.0, 0.0), deck_height=deck, platform_half_size=(0.5, 0.5)
    )
    u = jnp.full(4, 0.07)
    dz = 1.5 * R_ROTOR
    t = 2.0  # platform centre at x = 2
    over_deck = _at(deck + dz, xy=(2.3, -0.4))
    off_deck = _at(deck + dz, xy=(2.3, 0.6))  # outside in y
    behind = _at(deck + dz, xy=(1.0, 0.0))  # where the UGV was, no longer is
    np.testing.assert_allclose(surface_height_jit(over_deck[:3], t, env), deck, rtol=0)
    np.testing.assert_allclose(surface_height_jit(off_deck[:3], t, env), 0.0, atol=0)
    np.testing.assert_allclose(surface_height_jit(behind[:3], t, env), 0.0, atol=0)
    np.testing.assert_allclose(surface_height_jit(behind[:3], 1.0, env), deck, rtol=0)
    np.testing.assert_allclose(
        apply_plant_effects_jit(u, over_deck, t, PARAMS, env), 0.07 * _thesis_ratio(dz), rtol=1e-13
    )
    np.testing.assert_allclose(
        apply_plant_effects_jit(u, off_deck, t, PARAMS, env),
        0.07 * _thesis_ratio(deck + dz),
        rtol=1e-13,
    )


def test_surface_height_footprint_edges_are_inclusive():
    env = ugv(PARAMS, speed=0.0, deck_height=0.2, platform_half_size=(0.5, 0.25))
    np.testing.assert_array_equal(surface_height_jit(jnp.array([0.5, 0.25, 1.0]), 0.0, env), 0.2)
    np.testing.assert_array_equal(
        surface_height_jit(jnp.array([0.5 + 1e-9, 0.0, 1.0]), 0.0, env), 0.0
    )
    np.testing.assert_array_equal(
        surface_height_jit(jnp.array([0.0, -0.25 - 1e-9, 1.0]), 0.0, env), 0.0
    )


# -------------------------------------------------------------------------------------------------
# the UGV
def test_ugv_motion():
    env = ugv(PARAMS, speed=0.5, heading=(3.0, 4.0), deck_height=0.1, position0=(1.0, -1.0))
    np.testing.assert_allclose(env.ugv_velocity, [0.3, 0.4, 0.0], rtol=1e-15)
    np.testing.assert_allclose(ugv_position(2.0, env), [1.6, -0.2, 0.1], rtol=1e-15)
    assert all(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(env))


def test_ugv_validation():
    with pytest.raises(ValueError, match="speed"):
        ugv(PARAMS, speed=-0.1)
    with pytest.raises(ValueError, match="deck_height"):
        ugv(PARAMS, deck_height=-0.1)
    with pytest.raises(ValueError, match="heading"):
        ugv(PARAMS, heading=(0.0, 0.0))
    with pytest.raises(ValueError, match="rotor_gain"):
        ugv(PARAMS, rotor_gain=(1.0, -0.5, 1.0, 1.0))
    with pytest.raises(ValueError, match="platform_half_size"):
        ugv(PARAMS, platform_half_size=(0.5, -0.5))


def test_environment_vmaps_over_scenarios():
    """Scenarios (ground effect on/off) batched with vmap equal the loop."""
    envs = [ugv(PARAMS, speed=0.0, ground_effect=g) for g in (True, False)]
    batched = jax.tree.map(lambda *a: jnp.stack(a), *envs)
    u, x = jnp.full(4, 0.07), _at(1.5 * R_ROTOR)
    out = jax.jit(jax.vmap(apply_plant_effects, in_axes=(None, None, None, None, 0)))(
        u, x, 0.0, PARAMS, batched
    )
    for i, env in enumerate(envs):
        np.testing.assert_allclose(
            out[i], apply_plant_effects_jit(u, x, 0.0, PARAMS, env), rtol=1e-15
        )


def test_plant_effects_gradient_wrt_rho_matches_analytic():
    """``d(k T)/d rho`` with ``k = 1 / (1 - rho a)``, ``a = (r / 4z)^2``: ``T a k^2``."""
    env = ugv(PARAMS, speed=0.0)
    z = 2.0 * R_ROTOR
    f = lambda rho: jnp.sum(
        apply_plant_effects(
            jnp.full(4, 0.07), _at(z), 0.0, eqx.tree_at(lambda p: p.rho, PARAMS, rho), env
        )
    )
    a = (R_ROTOR / (4 * z)) ** 2
    k = _thesis_ratio(z)
    np.testing.assert_allclose(
        jax.jit(jax.grad(f))(jnp.asarray(RHO)), 4 * 0.07 * a * k**2, rtol=1e-12
    )


# -------------------------------------------------------------------------------------------------
# reference (4.2.13)-(4.2.14)
def test_estimate_velocity_is_finite_difference():
    rng = np.random.default_rng(0)
    p_prev, p = rng.standard_normal(3), rng.standard_normal(3)
    np.testing.assert_allclose(estimate_velocity(p, p_prev, 0.02), (p - p_prev) / 0.02, rtol=1e-15)


def test_estimate_velocity_of_the_ugv_is_its_velocity():
    env = ugv(PARAMS, speed=0.7, heading=(1.0, 1.0), deck_height=0.1)
    ts, k = 0.05, 7
    v = estimate_velocity(
        landing_target(k * ts, env, 0.2), landing_target((k - 1) * ts, env, 0.2), ts
    )
    np.testing.assert_allclose(v, env.ugv_velocity, atol=1e-13)


def test_landing_target():
    env = ugv(PARAMS, speed=1.0, deck_height=0.1, position0=(0.5, 0.0))
    np.testing.assert_allclose(landing_target(2.0, env, 0.25), [2.5, 0.0, 0.35], rtol=1e-15)


@pytest.mark.parametrize("horizon", [1, 20])
def test_extrapolate_reference(horizon):
    p = np.array([0.5, -1.0, 0.3])
    v = np.array([0.4, 0.1, -0.05])
    ts = 0.05
    ref = np.asarray(extrapolate_reference(jnp.asarray(p), jnp.asarray(v), ts, horizon))
    assert ref.shape == (horizon + 1, 13)
    j = np.arange(horizon + 1)[:, None]
    np.testing.assert_allclose(ref[:, :3], p + j * ts * v, rtol=1e-15, atol=1e-15)
    np.testing.assert_array_equal(ref[:, 3:7], np.tile([1.0, 0.0, 0.0, 0.0], (horizon + 1, 1)))
    np.testing.assert_array_equal(ref[:, 7:10], np.tile(v, (horizon + 1, 1)))
    np.testing.assert_array_equal(ref[:, 10:], 0.0)


def test_extrapolate_reference_custom_attitude_and_jit():
    q = np.array([np.cos(0.2), 0.0, 0.0, np.sin(0.2)])
    f = jax.jit(extrapolate_reference, static_argnums=3)
    ref = np.asarray(f(jnp.zeros(3), jnp.ones(3), 0.1, 5, q))
    np.testing.assert_allclose(ref[:, 3:7], np.tile(q, (6, 1)), rtol=1e-15)
    np.testing.assert_allclose(ref[-1, :3], [0.5, 0.5, 0.5], rtol=1e-15)


def test_measurement_noise_lands_in_its_own_block_only():
    """Noise on one of [position, attitude, velocity, rates] changes that block of the state and
    leaves the other three x's own, to the bit (the blocks of the thesis' layout, by index)."""
    import quadjax as qj

    blocks = [slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13)]
    x = hover_state((0.1, -0.2, 1.0)).at[7:].set(jnp.array([0.3, -0.1, 0.2, 1.0, -2.0, 0.5]))
    for i in range(len(blocks)):
        std = [0.0] * 4
        std[i] = 0.05
        y = jax.jit(qj.measured_state)(x, 3, ugv(PARAMS, noise_std=tuple(std), noise_seed=7))
        for j, other in enumerate(blocks):
            same = np.array_equal(np.asarray(y[other]), np.asarray(x[other]))
            assert same == (i != j), (i, j)


def test_turbulence_has_its_variance_and_first_order_correlation():
    """The Dryden-form turbulence against its analytic spectrum: per-axis variance sigma^2 and
    autocorrelation exp(-lag / T), T = L / V (sample statistics of a long record, several
    seeds); zero without it; the axes uncorrelated."""
    sigma, length, speed = 0.8, 6.0, 3.0
    tc = length / speed
    t = np.arange(0.0, 4000.0 * tc, 0.05 * tc)
    lag = int(round(tc / (0.05 * tc)))
    var, corr, crosses = [], [], []
    for seed in range(4):
        env = qj.ugv(qj.crazyflie(), wind_velocity=(0.0, speed, 0.0), turbulence_std=sigma,
                     turbulence_length=length, noise_seed=seed)
        w = np.asarray(jax.jit(jax.vmap(lambda s, env=env: qj.environment.turbulence(s, env)))(t))
        w = w - w.mean(0)
        var.append(w.var(0))
        corr.append(np.mean(w[lag:] * w[:-lag], axis=0) / w.var(0))
        crosses.append(np.mean(w[:, 0] * w[:, 1]) / np.sqrt(w[:, 0].var() * w[:, 1].var()))
    assert np.max(np.abs(crosses)) < 0.1
    np.testing.assert_allclose(np.mean(var), sigma**2 * 0.987, rtol=0.08)
    np.testing.assert_allclose(np.mean(corr), np.exp(-1.0), atol=0.06)
    still = qj.ugv(qj.crazyflie())
    assert float(jnp.max(jnp.abs(qj.environment.turbulence(3.0, still)))) == 0.0
    with pytest.raises(ValueError, match="turbulence_std >= 0"):
        qj.ugv(qj.crazyflie(), turbulence_std=-0.1)
    with pytest.raises(ValueError, match="turbulence_length > 0"):
        qj.scenario("landing_l1_ge", turbulence_length=0.0)


def test_the_plants_drag_acts_on_its_airspeed():
    """A vehicle at rest in a steady wind: its drag pushes it with C_d w (one plant step from
    hover against the closed form dv = C_d w dt / m); still air is the plant's step to the bit."""
    from quadjax.plant import plant_step

    params = qj.crazyflie(drag=0.01)
    x = qj.hover_state((0.0, 0.0, 2.0))
    u = jnp.full(4, 1.0) * qj.hover_thrust(params)
    dt = 0.001
    windy = qj.ugv(params, ground_effect=False, wind_velocity=(0.0, 3.0, 0.0))
    still = qj.ugv(params, ground_effect=False)
    xw, _ = plant_step(x, u, 0.0, qj.QuadrotorModel(), params, windy, dt)
    xs, _ = plant_step(x, u, 0.0, qj.QuadrotorModel(), params, still, dt)
    dv = np.asarray(xw[7:10] - xs[7:10])
    np.testing.assert_allclose(dv, [0.0, 0.01 * 3.0 * dt / float(params.mass), 0.0],
                               rtol=1e-9, atol=1e-15)
    np.testing.assert_array_equal(np.asarray(xs), np.asarray(
        qj.QuadrotorModel().step(x, u, params, dt)))


def test_the_ugv_report_is_late_by_whole_steps_and_bad_input_is_one_line():
    """``reported_time``: ``t - ugv_delay ts``, the start's before the start, ``t`` itself to
    the bit without a delay; a late report and its lead are refused where they are not modelled
    (one line naming the field)."""
    from quadjax.environment import reported_time

    env = qj.ugv(qj.crazyflie(), ugv_delay=3)
    for t, want in ((0.0, 0.0), (0.02, 0.0), (0.03, 0.0), (0.1, 0.07)):
        np.testing.assert_allclose(float(reported_time(t, env, 0.01)), want, rtol=0, atol=1e-15)
    t = jnp.asarray(0.123456789)
    assert reported_time(t, qj.ugv(qj.crazyflie()), 0.01).tobytes() == np.asarray(t).tobytes()
    for kw, field in ((dict(ugv_delay=1.5), "ugv_delay"), (dict(ugv_delay=-1), "ugv_delay"),
                      (dict(assumed_ugv_delay=-0.01), "assumed_ugv_delay"),
                      (dict(assumed_ugv_delay=0.02, cooperative=True), "assumed_ugv_delay")):
        with pytest.raises(ValueError, match=field) as e:
            qj.scenario("landing_l1_ge", **kw)
        assert "\n" not in str(e.value)
    for kw in (dict(ugv_delay=2), dict(vehicles=[{}, {"assumed_ugv_delay": 0.1}])):
        with pytest.raises(ValueError, match="ugv_delay.*0 in a fleet"):
            qj.fleet("landing_l1_ge", 2, **kw)
