"""The UGV as a decision variable: the unicycle, the joint model, the joint OCP, the closed loop.

Oracles: the unicycle's closed-form motion (straight line under constant acceleration, which RK4
integrates exactly; a circle under a constant yaw rate); the joint model against the stock model
when the UGV stands still; the joint OCP against the independent CasADi/IPOPT formulation
(``quadjax.testing.ipopt.solve_ipopt_cooperative``); the closed loop's deck against the UGV's
states; a UGV that can barely move against the thesis' leader-follower landing.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared import LOOP

import quadjax as qj
from quadjax.cooperative import CooperativeModel, relative_state, ugv_model
from quadjax.mpc import RESULTS

PARAMS = qj.crazyflie()


def test_unicycle_against_closed_form():
    ugv = ugv_model(accel_max=2.0, yaw_rate_max=1.0)
    g0 = jnp.array([1.0, -2.0, 0.3, 0.5])
    ts, a = 0.05, 0.8
    g = g0
    for _ in range(40):
        g = ugv.step(g, jnp.array([a, 0.0]), ts)
    T = 40 * ts
    dist = 0.5 * T + 0.5 * a * T**2
    np.testing.assert_allclose(
        np.asarray(g), [1.0 + dist * np.cos(0.3), -2.0 + dist * np.sin(0.3), 0.3, 0.5 + a * T],
        rtol=0, atol=1e-12,
    )
    # a circle of radius s / r at constant speed
    g = jnp.array([0.0, 0.0, 0.0, 1.0])
    for _ in range(100):
        g = ugv.step(g, jnp.array([0.0, 0.5]), 0.01)
    np.testing.assert_allclose(np.asarray(g[:2]), [2 * np.sin(0.5), 2 * (1 - np.cos(0.5))],
                               atol=1e-10)


@pytest.mark.slow
def test_joint_model_with_a_standing_ugv_is_the_stock_model():
    model = CooperativeModel(ugv_model())
    qj.check_model(model)  # the declared ignored states against jax.jacfwd
    key = jax.random.PRNGKey(0)
    x = qj.hover_state((0.3, -0.2, 1.0)).at[7:13].set(jax.random.normal(key, (6,)) * 0.3)
    x = x.at[3:7].set(jnp.array([0.99, 0.05, -0.08, 0.1]) / jnp.linalg.norm(jnp.array([0.99, 0.05, -0.08, 0.1])))
    g = jnp.array([0.7, -0.4, 0.2, 0.0])
    u = jnp.array([0.07, 0.06, 0.08, 0.065])
    joint = model.step(relative_state(x, g, 0.25), jnp.concatenate([u, jnp.zeros(2)]), PARAMS, 0.01)
    stock = qj.QuadrotorModel().step(x, u, PARAMS, 0.01)
    np.testing.assert_allclose(np.asarray(joint[3:13]), np.asarray(stock[3:13]), atol=1e-14)
    np.testing.assert_allclose(np.asarray(joint[:3]), np.asarray(stock[:3] - jnp.array([0.7, -0.4, 0.25])),
                               atol=1e-14)
    np.testing.assert_array_equal(np.asarray(joint[13:]), np.asarray(g))


@pytest.mark.slow
def test_joint_ocp_matches_ipopt():
    """A moving UGV that may help: the joint optimum of the box-DDP is IPOPT's."""
    ipopt = pytest.importorskip("quadjax.testing.ipopt")
    pytest.importorskip("casadi")
    N, ts = 20, 0.05
    model = CooperativeModel(ugv_model(accel_max=1.0, yaw_rate_max=1.0))
    x0 = jnp.concatenate([qj.hover_state((1.0, 0.5, 1.0)), jnp.array([0.0, 0.0, 0.0, 0.5])])
    t = ts * np.arange(N + 1)
    target = np.concatenate([[0, 0, 0.05, 1, 0, 0, 0], np.zeros(6)])
    xref = np.concatenate([np.tile(target, (N + 1, 1)),
                           np.stack([0.5 * t, 0 * t, 0 * t, 0.5 + 0 * t], 1)], axis=1)
    q = np.concatenate([np.array(qj.nmpc.TABLE_5_2_Q_FAR), np.ones(4)])
    r = np.concatenate([np.full(4, 1000.0), np.ones(2)])
    u_ref = np.concatenate([np.full(4, float(qj.hover_thrust(PARAMS))), np.zeros(2)])
    weights = qj.CostWeights(jnp.asarray(q), jnp.asarray(r), jnp.asarray(q), jnp.asarray(u_ref))
    sol = qj.solve_ocp(x0, jnp.asarray(xref), weights, PARAMS, ts, qj.SolverConfig(horizon=N),
                       model=model)
    ref = ipopt.solve_ipopt_cooperative(np.asarray(x0), xref, q, r, q, ts, u_ref=u_ref,
                                        accel_max=1.0, yaw_rate_max=1.0)
    assert ref["success"] and sol.result == RESULTS.successful
    assert abs(float(sol.cost) - ref["cost"]) <= 1e-6 * ref["cost"]
    np.testing.assert_allclose(np.asarray(sol.u), ref["u"], atol=1e-4)
    assert float(np.max(np.abs(np.asarray(sol.u[:, 4])))) > 0.5  # the UGV does help


CFG = LOOP  # the leader-follower run is the single-run program of tests/test_closed_loop.py


@pytest.mark.slow
def test_cooperative_loop_deck_is_the_ugv_and_a_stuck_ugv_is_the_leader():
    lf = qj.simulate(qj.scenario("landing_nmpc_ge"), CFG)
    from quadjax.scenarios import stack

    pair = stack([
        qj.scenario("landing_nmpc_ge", cooperative=True, ugv_accel_max=1e-9,
                    ugv_yaw_rate_max=1e-9),
        qj.scenario("landing_nmpc_ge", cooperative=True),
    ])
    both = qj.simulate_batch(pair, CFG)
    stuck, free = (jax.tree.map(lambda a, i=i: a[i], both) for i in range(2))
    for tr in (stuck, free):
        g = np.asarray(tr.ugv)
        deck = 0.25 + 0.05  # deck height and landing reference above it (DEFAULTS)
        np.testing.assert_allclose(np.asarray(tr.p_ref[:, :2]), g[:, :2], atol=1e-12)
        np.testing.assert_allclose(np.asarray(tr.p_ref[:, 2]), deck, atol=1e-12)
        assert np.all(np.asarray(tr.solver_result) == RESULTS.successful._value)
    assert float(np.max(np.abs(np.asarray(stuck.u_ugv)))) <= 1e-9
    # with the deck moving as the thesis' UGV does, the joint NMPC flies the thesis' landing
    np.testing.assert_allclose(np.asarray(stuck.x[:, :3]), np.asarray(lf.x[:, :3]), atol=2e-3)
    # a UGV free to move does: it first speeds up towards the quadrotor 2 m ahead of it
    assert float(free.u_ugv[0, 0]) > 0 and float(free.ugv[10, 3]) > 0.5
    assert float(np.max(np.abs(np.asarray(free.u_ugv[:, 0])))) <= 1.0 + 1e-12


def test_cooperative_bad_input():
    with pytest.raises(ValueError, match="cooperative"):
        qj.scenario("hover", cooperative=True)
    with pytest.raises(ValueError, match="ugv_accel_max"):
        qj.scenario("landing_nmpc", cooperative=True, ugv_accel_max=0.0)
    with pytest.raises(ValueError, match="ugv_effort_weight"):
        qj.scenario("landing_nmpc", cooperative=True, ugv_effort_weight=0.0)
    with pytest.raises(ValueError, match="exclusive"):
        qj.scenario("landing_nmpc", cooperative=True, lag_aware=True)
    with pytest.raises(ValueError, match=r"ugv_model\(\): yaw_rate_max"):
        ugv_model(yaw_rate_max=-1.0)
    # world-frame constraints would read the deck-relative slots of the joint state
    for key in ("min_altitude", "speed_limit"):
        with pytest.raises(ValueError, match=f"{key} is a world-frame constraint"):
            qj.scenario("landing_nmpc", cooperative=True, **{key: 0.1})


def test_a_cooperative_touchdowns_ugv_brakes_within_what_friction_holds():
    """The UGV's acceleration box of a cooperative touchdown is at most BRAKE_SHARE mu g (a
    landed vehicle rides on friction), never wider than ``ugv_accel_max``; a take-off is not
    cooperative (one line)."""
    from quadjax.scenarios import BRAKE_SHARE

    g = float(qj.crazyflie().gravity)
    for mu, cap in ((0.05, 1.0), (0.5, 1.0), (0.05, 0.1)):
        sc = qj.scenario("landing_l1_ge", cooperative=True, mission="touchdown", friction=mu,
                         ugv_accel_max=cap)
        lo, hi = sc.nmpc.prediction_model.ugv.input_bounds()
        assert float(hi[0]) == pytest.approx(min(cap, BRAKE_SHARE * mu * g))
        assert float(lo[0]) == -float(hi[0])
    thesis = qj.scenario("landing_l1_ge", cooperative=True, friction=0.05)
    assert float(thesis.nmpc.prediction_model.ugv.accel_max) == 1.0  # no deck contact: no limit
    with pytest.raises(ValueError, match="takeoff.*cooperative") as e:
        qj.scenario("landing_l1_ge", cooperative=True, mission="takeoff")
    assert "\n" not in str(e.value)


@pytest.mark.slow  # ~1.5 min: the joint loop with the touchdown mission, 16 s twice
def test_a_cooperative_touchdown_rests_on_the_deck_and_its_ugv_keeps_to_friction():
    for mu in (0.5, 0.05):
        sc = qj.scenario("landing_l1_ge", cooperative=True, mission="touchdown", friction=mu)
        tr = qj.simulate(sc, qj.SimConfig(steps=1600, horizon=50))
        assert qj.STATUS.names[int(tr.status[-1])] == "landed", mu
        assert float(tr.touch.touchdown_vertical_speed) < float(sc.crash_speed)
        assert float(tr.touch.pad_error) < 0.02
        a = np.abs(np.asarray(tr.u_ugv[:, 0]))
        assert a.max() <= float(sc.nmpc.prediction_model.ugv.accel_max) + 1e-12
        # resting on the deck the UGV carries it: the vehicle's speed is the deck's
        np.testing.assert_allclose(np.asarray(tr.x[-1, 7]), np.asarray(tr.ugv[-1, 3]), atol=0.02)


def test_field_and_relative_state_are_the_literal_slices_to_the_bit():
    """Written with the layout, the joint field and the relative state are what the literal
    indices computed (the code before the layout)."""
    model = CooperativeModel()

    def field(x, u):
        g, w = x[13:17], u[4:6]
        c, s = jnp.cos(g[2]), jnp.sin(g[2])
        zero = jnp.zeros_like(c)
        v_deck = g[3] * jnp.stack([c, s, zero])
        a_deck = jnp.stack([w[0] * c - g[3] * w[1] * s, w[0] * s + g[3] * w[1] * c, zero])
        f = qj.dynamics(jnp.concatenate([x[0:7], x[7:10] + v_deck, x[10:13]]), u[0:4], PARAMS)
        return jnp.concatenate(
            [x[7:10], f[3:7], f[7:10] - a_deck, f[10:13], model.ugv.vector_field(g, w)])

    def relative(x, g, h):
        v_deck = g[3] * jnp.stack([jnp.cos(g[2]), jnp.sin(g[2]), jnp.zeros_like(g[2])])
        c = jnp.stack([g[0], g[1], h])
        return jnp.concatenate([x[0:3] - c, x[3:7], x[7:10] - v_deck, x[10:13], g])

    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(3), 3)
    x = jax.random.normal(k1, (17,))
    u = 0.07 * jax.random.uniform(k2, (6,))
    np.testing.assert_array_equal(jax.jit(lambda x, u: model.vector_field(x, u, PARAMS))(x, u),
                                  jax.jit(field)(x, u))
    g = jax.random.normal(k3, (4,))
    np.testing.assert_array_equal(jax.jit(relative_state)(x[:13], g, 0.3),
                                  jax.jit(relative)(x[:13], g, 0.3))


def test_the_ugv_plant_lags_and_tops_out_unlike_its_model():
    """The cooperative UGV's plant (``ugv_plant_step``): its drivetrain's acceleration follows
    the command with a first-order lag (the speed against the closed form of
    ``s0 + a (t - tau (1 - exp(-t / tau)))``), its speed stops at ``ugv_speed_max``, and with
    neither it is the joint NMPC's unicycle step to the bit."""
    import jax
    import numpy as np

    from quadjax.cooperative import ugv_model, ugv_plant_init, ugv_plant_step

    model = ugv_model()
    params = qj.crazyflie()
    g0 = ugv_plant_init(jnp.array([0.0, 0.0, 0.3, 0.5]))
    w = jnp.array([0.8, 0.1])
    ts, tau = 0.01, 0.25

    def run(env, n=150):
        def body(g, _):
            g = ugv_plant_step(g, w, ts, env, model)
            return g, g
        return np.asarray(jax.lax.scan(body, g0, None, length=n)[1])

    plain = run(qj.ugv(params))
    # op by op against the compiled scan: a few ulp apart where XLA fuses multiply-adds, which
    # depends on the CPU
    ref = np.asarray(model.step(g0[:4], w, ts))
    np.testing.assert_allclose(plain[0, :4], ref, rtol=1e-13, atol=0)
    lagged = run(qj.ugv(params, ugv_drive_lag=tau))
    t = ts * np.arange(1, 151)
    # RK4 over a period is Simpson's rule on the closed-form acceleration (h^5 / 2880 a step)
    np.testing.assert_allclose(lagged[:, 3], 0.5 + 0.8 * (t - tau * (1 - np.exp(-t / tau))),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(lagged[:, 4], 0.8 * (1 - np.exp(-t / tau)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lagged[:, 2], 0.3 + 0.1 * t, atol=1e-12)  # the yaw rate at once
    capped = run(qj.ugv(params, ugv_speed_max=1.0), n=200)
    assert np.max(capped[:, 3]) <= 1.0 and capped[-1, 3] == 1.0
    assert np.min(plain[:, 3]) >= 0.5 and plain[-1, 3] > 1.0  # the model's has no top speed
    with pytest.raises(ValueError, match="ugv_drive_lag >= 0"):
        qj.scenario("landing_l1_ge", cooperative=True, ugv_drive_lag=-0.1)


def test_the_ugv_reports_its_state_with_its_own_noise():
    """``measured_ugv``: the true state to the bit without noise; with it, per component the
    std asked for (sample statistics over many control steps), independent of the quadrotor's
    noise stream, and a negative std refused."""
    import jax
    import numpy as np

    from quadjax.environment import measured_ugv

    g = jnp.array([1.0, -2.0, 0.3, 0.5])
    still = qj.ugv(qj.crazyflie())
    np.testing.assert_array_equal(np.asarray(measured_ugv(g, 7, still)), np.asarray(g))
    std = np.array([0.02, 0.01, 0.005, 0.03])
    env = qj.ugv(qj.crazyflie(), ugv_noise_std=tuple(std), noise_seed=4)
    ys = np.asarray(jax.vmap(lambda k: measured_ugv(g, k, env))(jnp.arange(20000)))
    np.testing.assert_allclose(ys.std(0), std, rtol=0.03)
    np.testing.assert_allclose(ys.mean(0), np.asarray(g), atol=4 * std.max() / np.sqrt(20000))
    with pytest.raises(ValueError, match="ugv_noise_std"):
        qj.scenario("landing_l1_ge", cooperative=True, ugv_noise_std=(0.0, 0.0, -1.0, 0.0))
