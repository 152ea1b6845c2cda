"""Controllers that know the rotors lag: the 17-state lag-aware OCP, its NMPC, the L1 that tracks
the lagged thrust, and the linearised closed loop that explains which of them is stable.

Oracles: IPOPT on the same OCP written independently in casadi (``quadjax.testing.ipopt.
solve_ipopt_lag``), the analytic first-order response, the stock model's numbers (``tau = 0``),
an L1 that must estimate nothing when there is nothing to estimate, and finite differences of
the converged OCP for the linearised NMPC law.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import RESULTS, CostWeights, SolverConfig
from quadjax import l1 as l1m
from quadjax.scenarios import stack

N = 25
TS = 0.01
TAU = 0.05
Q13 = np.array([7, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7], dtype=np.float64)
HOVER = 0.027 * 9.81 / 4.0  # m g / 4 of the nominal Crazyflie, computed here


def _arr(x):
    return jnp.asarray(np.asarray(x), jnp.zeros(()).dtype)


def _lag_instance(rotor_weight=0.5):
    """From a tilted, moving hover 0.4 m off the target, rotors at hover, to hover at the target;
    the rotor states weighed by ``rotor_weight`` (N^-2) so the extra block of the cost is used."""
    quat = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])
    x0 = np.concatenate([[0.4, -0.2, 1.0], quat, [0.3, 0, 0], [0.5, 0, 0], np.full(4, HOVER)])
    ref = np.concatenate([[0.0, 0.0, 1.0], [1.0, 0, 0, 0], np.zeros(6), np.full(4, HOVER)])
    xref = np.tile(ref, (N + 1, 1))
    q = np.concatenate([Q13, np.full(4, rotor_weight)])
    r, u_ref = np.ones(4), np.full(4, HOVER)
    weights = CostWeights(_arr(q), _arr(r), _arr(10 * q), _arr(u_ref))
    return x0, xref, weights, dict(q=q, r=r, q_terminal=10 * q, u_ref=u_ref)


def test_lag_model_step_equals_the_oracle_and_the_analytic_lag():
    pytest.importorskip("casadi")
    from quadjax.testing import ipopt

    params = qj.crazyflie(motor_time_constant=TAU)
    model = qj.MotorLagModel()
    x, _, _, _ = _lag_instance()
    u = np.array([0.02, 0.09, 0.05, 0.07])
    xn = np.asarray(model.step(_arr(x), _arr(u), params, _arr(TS)))
    np.testing.assert_allclose(xn, ipopt.step_lag(x, u, TS, TAU), rtol=0, atol=1e-14)
    # the thrust states: the exact first-order response, computed here
    np.testing.assert_allclose(xn[13:], u + (HOVER - u) * np.exp(-TS / TAU), rtol=1e-14)
    qj.check_model(model, params)  # the declared ignored states (the position) are right


def test_lag_model_at_tau_zero_is_the_stock_model_to_the_bit():
    params = qj.crazyflie()
    x, _, _, _ = _lag_instance()
    u = _arr([0.02, 0.09, 0.05, 0.07])
    xn = qj.MotorLagModel().step(_arr(x), u, params, _arr(TS))
    np.testing.assert_array_equal(xn[:13], qj.QuadrotorModel().step(_arr(x[:13]), u, params, TS))
    np.testing.assert_array_equal(xn[13:], u)


@pytest.mark.slow
@pytest.mark.parametrize("rotor_weight", [0.0, 0.5])
def test_lag_aware_ocp_solves_to_the_ipopt_optimum(rotor_weight):
    """The 17-state OCP (thrusts lagging by 50 ms) by the box-DDP equals IPOPT's optimum."""
    pytest.importorskip("casadi")
    from quadjax.testing import ipopt

    x0, xref, weights, kw = _lag_instance(rotor_weight)
    params = qj.crazyflie(motor_time_constant=TAU)
    sol = qj.solve_ocp(
        _arr(x0), _arr(xref), weights, params, _arr(TS), SolverConfig(horizon=N),
        model=qj.MotorLagModel(),
    )  # fmt: skip
    assert sol.result == RESULTS.successful, sol.result
    assert sol.x.shape == (N + 1, 17) and sol.K.shape == (N, 4, 17)
    ip = ipopt.solve_ipopt_lag(x0, xref, ts=TS, tau=TAU, **kw)
    assert ip["success"], ip["status"]
    rel = abs(float(sol.cost) - ip["cost"]) / ip["cost"]
    assert rel <= 1e-4, (float(sol.cost), ip["cost"])
    assert float(sol.cost) <= ip["cost"] * (1 + 1e-7)
    np.testing.assert_allclose(np.asarray(sol.u), ip["u"], rtol=0, atol=2e-4)
    # the box is active at the optimum: the instance tests the bounds too
    assert np.any(np.isclose(ip["u"], float(params.t_max), atol=1e-6))


@pytest.mark.slow  # ~27 s cold; the lag model against its oracle and the L1 on the lag stay
def test_lag_aware_nmpc_estimates_the_rotors_from_its_commands():
    """nmpc_step's next rotor estimate is the analytic lag of the command it returned."""
    sc = qj.scenario("landing_nmpc", motor_time_constant=TAU, lag_aware=True)
    assert sc.nmpc.q_far.shape == (17,) and np.all(np.asarray(sc.nmpc.q_far[13:]) == 0)
    cfg = SolverConfig(horizon=N, mode="rti")
    p_ref = qj.landing_target(0.0, sc.env, sc.landing_height)
    ms = jnp.asarray([0.05, 0.06, 0.07, 0.08])  # an estimate away from hover
    nm = qj.NMPCState(u_guess=jnp.full((N, 4), HOVER), p_ref_prev=p_ref, model_states=ms)
    u, nxt, sol = qj.nmpc_step(nm, sc.x0, p_ref, sc.nmpc, sc.model, sc.ts, cfg)
    expect = np.asarray(u) + (np.asarray(ms) - np.asarray(u)) * np.exp(-TS / TAU)
    np.testing.assert_allclose(nxt.model_states, expect, rtol=1e-13)
    np.testing.assert_allclose(sol.x[0, 13:], ms, rtol=1e-15)  # the prediction starts from it
    np.testing.assert_allclose(sol.x[1, 13:], expect, rtol=1e-13)


def test_scenario_lag_aware_rejects_a_second_model():
    with pytest.raises(ValueError, match="exclusive"):
        qj.scenario("landing_nmpc", lag_aware=True, predict_ground_effect=True)
    with pytest.raises(TypeError, match="lag_aware"):
        qj.scenario("landing_nmpc", lag_aware="yes")


def _lagging_plant_run(l1_thrust):
    """An L1 on a plant that is its own model but for lagging rotors (50 ms), commands varying."""
    params = qj.crazyflie(motor_time_constant=TAU)
    l1p = qj.l1_params()
    x = qj.hover_state((0.0, 0.0, 1.0))
    model = qj.MotorLagModel()
    xs = jnp.concatenate([x, jnp.full(4, HOVER)])
    st = qj.l1_init(x, thrust=HOVER if l1_thrust else None)
    sig = []
    for k in range(30):
        u = jnp.full(4, HOVER) + 0.01 * jnp.array([1.0, -1.0, 1.0, -1.0]) * np.sin(0.5 * k)
        st = qj.l1_control(st, xs[:13], params, l1p, TS)
        sig.append(np.concatenate([st.sigma_m, st.sigma_um]))
        st = qj.l1_predict(st, xs[:13], u, params, l1p, TS)
        xs = model.step(xs, u, params, TS)  # the plant: the same rotor lag, nothing else
    return np.abs(np.asarray(sig)).max()


def test_l1_tracking_the_lagged_thrust_estimates_nothing_on_a_perfect_lagging_plant():
    """No uncertainty, only a rotor lag the L1's model knows: sigma stays at round-off; the
    command-driven (thesis') predictor reads the lag as uncertainty (the check has teeth)."""
    assert _lagging_plant_run(l1_thrust=True) < 1e-9
    assert _lagging_plant_run(l1_thrust=False) > 1e-3


def test_l1_thrust_tracking_at_tau_zero_is_the_thesis_l1_to_the_bit():
    params = qj.crazyflie()
    l1p = qj.l1_params()
    x = qj.hover_state((0.0, 0.0, 1.0)).at[7].set(0.3)
    u = jnp.full(4, HOVER) * jnp.array([1.1, 0.9, 1.0, 1.05])
    a = l1m.l1_predict(l1m.l1_control(qj.l1_init(x), x, params, l1p, TS), x, u, params, l1p, TS)
    st = qj.l1_init(x, thrust=HOVER)
    b = l1m.l1_predict(l1m.l1_control(st, x, params, l1p, TS), x, u, params, l1p, TS)
    np.testing.assert_array_equal(a.z_hat, b.z_hat)
    np.testing.assert_array_equal(b.thrust, u)


def test_a_large_batch_of_a_model_without_kernels_gets_a_consistent_layout(monkeypatch):
    """From 16 lanes, simulate_batch linearises inside the Riccati sweep for a model without
    native kernels; the resolved native Riccati must then give way to the jax.numpy sweep (the
    two were once combined, which SolverConfig refuses)."""
    from quadjax import closed_loop

    seen = {}

    def capture(scenarios, config, chunk, outputs, progress):
        seen["config"] = config
        return None

    monkeypatch.setattr(closed_loop, "_simulate_chunked", capture)
    monkeypatch.setattr(qj.MotorLagModel, "kernels", lambda self: None)  # no generated kernels
    lanes = [qj.scenario("landing_l1_ge", motor_time_constant=0.05, lag_aware=True)] * 16
    qj.simulate_batch(stack(lanes), qj.SimConfig(steps=5, horizon=6), shard=False)
    cfg = seen["config"]
    assert (cfg.linearize, cfg.riccati) == ("sweep", "jax")
    cfg.solver.solver()  # a valid solver


@pytest.mark.slow
def test_a_batch_of_lag_aware_lanes_runs_and_equals_its_lanes_alone():
    """The same layout run: 16 lanes equal single runs."""
    taus = np.linspace(0.0, 0.15, 16)
    lanes = [qj.scenario("landing_l1_ge", motor_time_constant=t, lag_aware=True) for t in taus]
    cfg = qj.SimConfig(steps=5, horizon=6, init_iters=3)
    batch = qj.simulate_batch(stack(lanes), cfg)
    for i in (0, 15):
        alone = qj.simulate(lanes[i], cfg)
        np.testing.assert_allclose(batch.x[i], alone.x, rtol=1e-10, atol=1e-13)


@pytest.mark.slow
def test_lag_aware_ocp_float32_smoke():
    """The 17-state OCP in float32: finite, successful or budget-limited, near the float64 cost."""
    x0, xref, weights, _ = _lag_instance(0.5)
    params = qj.crazyflie(motor_time_constant=TAU)
    f32 = lambda a: jnp.asarray(np.asarray(a), jnp.float32)  # noqa: E731
    w32 = jax.tree.map(f32, weights)
    p32 = jax.tree.map(f32, params)
    cfg = SolverConfig(horizon=N)  # the IPOPT test's: the float64 solve reuses its compile
    sol = qj.solve_ocp(f32(x0), f32(xref), w32, p32, f32(TS), cfg, model=qj.MotorLagModel())
    assert sol.u.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(sol.u)))
    ref = qj.solve_ocp(
        _arr(x0), _arr(xref), weights, params, _arr(TS), cfg, model=qj.MotorLagModel()
    )
    assert abs(float(sol.cost) - float(ref.cost)) <= 1e-3 * float(ref.cost)
