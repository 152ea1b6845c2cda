"""Inequality constraints: the augmented Lagrangian around the box-DDP and the quadrotor constraints.

Oracles: a double integrator with a velocity limit against scipy's SLSQP on the condensed problem
(the generic solver); the envelope theorem (the optimal cost's derivative with respect to a
limit is minus the sum of its multipliers) against finite differences; the quadrotor OCP with
active tilt, altitude, speed and deck constraints against the independent CasADi/IPOPT formulation
(``quadjax.testing.ipopt``, its constraints written from their definitions).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.mpc import (
    RESULTS,
    AugmentedLagrangian,
    BoxDDP,
    BoxOCP,
    Constraints,
    solve,
    solve_constrained,
)

C = qj.constraints

# -- the generic solver on a double integrator --------------------------------------------------

DT, N_DI = 0.1, 20


def _di_dynamics(x, u, _):
    return jnp.array([x[0] + DT * x[1] + 0.5 * DT * DT * u[0], x[1] + DT * u[0]])


def _di_residual(x, u, _):
    return jnp.concatenate([x - jnp.array([1.0, 0.0]), u]), jnp.array([1.0, 0.1, 0.01])


def _di_terminal(x, _):
    return x - jnp.array([1.0, 0.0]), jnp.array([100.0, 100.0])


DI = BoxOCP(
    dynamics=_di_dynamics,
    residual=_di_residual,
    terminal_residual=_di_terminal,
    x0=jnp.zeros(2),
    lower=-1.0,
    upper=1.0,
    dyn_args=None,
    stage_args=jnp.zeros(N_DI),
    terminal_args=None,
)


def _speed_cap(vmax):
    """``v_k <= vmax`` on every stage and the terminal state."""
    return Constraints(
        stage=lambda x, u, a: x[1:2] - a,
        terminal=lambda x, a: x[1:2] - a,
        stage_args=jnp.full(N_DI, vmax),
        terminal_args=jnp.asarray(vmax),
    )


_solve_di = jax.jit(lambda vmax: solve_constrained(DI, _speed_cap(vmax), AugmentedLagrangian(),
                                                   jnp.zeros((N_DI, 1))))


def _slsqp(vmax):
    from scipy.optimize import minimize

    def roll(u):
        x, xs = np.zeros(2), [np.zeros(2)]
        for k in range(N_DI):
            x = np.array([x[0] + DT * x[1] + 0.5 * DT * DT * u[k], x[1] + DT * u[k]])
            xs.append(x)
        return np.array(xs)

    def cost(u):
        e = roll(u) - [1.0, 0.0]
        return (np.sum(e[:-1, 0] ** 2 + 0.1 * e[:-1, 1] ** 2) + 0.01 * np.sum(u**2)
                + 100 * np.sum(e[-1] ** 2))

    r = minimize(cost, np.zeros(N_DI), method="SLSQP", bounds=[(-1, 1)] * N_DI,
                 constraints=[{"type": "ineq", "fun": lambda u: vmax - roll(u)[1:, 1]}],
                 options=dict(ftol=1e-14, maxiter=1000))
    return r.fun, r.x


def test_double_integrator_matches_slsqp():
    sol = _solve_di(0.3)
    s = sol.solution
    fun, u = _slsqp(0.3)
    unconstrained = solve(DI, BoxDDP(), jnp.zeros((N_DI, 1)))
    assert float(jnp.max(unconstrained.x[:, 1])) > 0.9  # the limit is active: it bites
    assert s.result == RESULTS.successful
    assert abs(float(s.cost) - fun) <= 1e-6 * fun
    assert float(s.stats.max_violation) <= 1e-6
    np.testing.assert_allclose(np.asarray(s.u[:, 0]), u, atol=1e-4)
    # KKT: multipliers non-negative, zero where the limit is slack
    lam = np.asarray(sol.multipliers[0][:, 0])
    slack = np.asarray(s.x[:-1, 1]) < 0.3 - 1e-3
    assert np.all(lam >= 0) and np.all(lam[slack] == 0) and lam.max() > 0


@pytest.mark.slow
def test_envelope_theorem_and_gradient():
    """dJ*/dvmax = -(sum of the multipliers), and the unrolled solve's gradient agrees with both."""
    vmax, h = 0.33, 1e-4  # not 0.3: three full-thrust steps reach it exactly (degenerate)
    sol = _solve_di(vmax)
    lam_sum = float(jnp.sum(sol.multipliers[0]) + jnp.sum(sol.multipliers[1]))
    fd = (float(_solve_di(vmax + h).solution.cost) - float(_solve_di(vmax - h).solution.cost)) / (2 * h)
    np.testing.assert_allclose(fd, -lam_sum, rtol=1e-3)
    grad = jax.grad(lambda v: _solve_di(v).solution.cost)(vmax)
    assert np.isfinite(grad)
    np.testing.assert_allclose(float(grad), fd, rtol=1e-3)


@pytest.mark.slow  # ~40 s from a cold cache; tests/test_ddp_generic.py keeps a NaN lane's isolation
def test_infeasible_lane_reported_and_isolated():
    """A lane whose terminal constraint cannot be met is ``infeasible``; the other lanes are
    their own solves."""
    lower = Constraints(stage=None, terminal=lambda x, a: a - x[0:1], stage_args=None,
                        terminal_args=jnp.asarray(0.0))  # x_N >= a

    @jax.jit
    @jax.vmap
    def run(a):
        c = Constraints(stage=None, terminal=lower.terminal, stage_args=None, terminal_args=a)
        return solve_constrained(DI, c, AugmentedLagrangian(), jnp.zeros((N_DI, 1))).solution

    reach = 0.5 * 1.0 * (N_DI * DT) ** 2  # full thrust for 2 s: x_N <= 2 m
    batch = run(jnp.array([0.5, 1.2, 10.0 * reach]))
    assert list(np.asarray(batch.result._value)) == [
        RESULTS.successful._value, RESULTS.successful._value, RESULTS.infeasible._value
    ]
    assert float(batch.stats.max_violation[2]) > 1.0
    solo = jax.jit(lambda a: solve_constrained(
        DI, Constraints(None, lower.terminal, None, a), AugmentedLagrangian(), jnp.zeros((N_DI, 1))
    ).solution)(jnp.asarray(1.2))
    np.testing.assert_allclose(np.asarray(batch.u[1]), np.asarray(solo.u), rtol=0, atol=1e-12)
    assert float(batch.x[1, -1, 0]) >= 1.2 - 1e-6


@pytest.mark.slow
def test_real_time_multiplier_updates_meet_the_rows_and_stop_once_met():
    """``SolverConfig.al_rti_iters``: a real-time call makes that many multiplier updates (each
    one Gauss-Newton iteration, the penalty held); from the unconstrained plan of the double
    integrator (speed cap violated by 0.1 m/s), 30 updates leave < 1 % of one update's
    violation; from a plan that meets the rows, the call stops after the first update."""
    from quadjax.ocp import SolverConfig

    cfg = SolverConfig(mode="rti", al_rti_iters=30, al_rti_penalty=1e4)
    al = cfg.al_solver()
    assert (al.outer_iters, al.penalty_factor, al.inner.max_iters) == (30, 1.0, 1)
    assert SolverConfig().al_solver().penalty_factor == 10.0  # converge mode: the growth rule
    assert SolverConfig(mode="rti").al_solver().outer_iters == 1  # the default: one update
    u_free = solve(DI, BoxDDP(), jnp.zeros((N_DI, 1))).u

    def rti(k, u):
        al = AugmentedLagrangian(inner=BoxDDP(rti=True, max_iters=1), outer_iters=k,
                                 penalty_init=1e4, penalty_factor=1.0)
        return jax.jit(lambda u: solve_constrained(DI, _speed_cap(0.3), al, u).solution)(u)

    one, many = rti(1, u_free), rti(30, u_free)
    v1, v30 = float(one.stats.max_violation), float(many.stats.max_violation)
    assert v1 > 0.05 and v30 < 0.01 * v1, (v1, v30)
    met = rti(30, _solve_di(0.3).solution.u)  # the constrained optimum: rows met at once
    assert int(met.stats.outer_iterations) == 1 and met.result == RESULTS.successful


def test_al_options_validate():
    with pytest.raises(ValueError, match="AugmentedLagrangian.outer_iters"):
        AugmentedLagrangian(outer_iters=0)
    with pytest.raises(ValueError, match="AugmentedLagrangian.decrease"):
        AugmentedLagrangian(decrease=1.0)


# -- the quadrotor OCP against IPOPT --------------------------------------------------------------

PARAMS = qj.crazyflie()
Q = np.array(qj.nmpc.TABLE_5_2_Q_FAR)
U_REF = np.full(4, float(qj.hover_thrust(PARAMS)))


def _instance(N, start):
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (N + 1, 1))
    weights = qj.CostWeights(jnp.asarray(Q), jnp.full(4, 1000.0), jnp.asarray(Q), jnp.asarray(U_REF))
    return qj.hover_state(start), xref, weights


def _ipopt(x0, xref, constraints):
    ipopt = pytest.importorskip("quadjax.testing.ipopt")
    pytest.importorskip("casadi")
    return ipopt.solve_ipopt(np.asarray(x0), np.asarray(xref), Q, 1000.0, Q, 0.01, u_ref=U_REF,
                             inequalities=constraints)


def _tilt_deg(xs):
    q = np.asarray(xs)[:, 3:7]
    return np.degrees(np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1)))


def _tilt_excess(xs, max_deg):
    """``max cos(max_deg) - z_body . z_world`` over the states (the constraint's own units)."""
    q = np.asarray(xs)[:, 3:7]
    return float(np.max(np.cos(np.deg2rad(max_deg)) - (1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))))


def _check_against_ipopt(N, start, constraints, active):
    x0, xref, weights = _instance(N, start)
    config = qj.SolverConfig(horizon=N)
    free = qj.solve_ocp(x0, xref, weights, PARAMS, 0.01, config)
    sol = qj.solve_ocp(x0, xref, weights, PARAMS, 0.01, config, constraints=constraints)
    ref = _ipopt(x0, xref, constraints)
    assert ref["success"], ref["status"]
    assert active(free.x) > 1e-4, "the constraint must bite at the unconstrained optimum"
    assert sol.result == RESULTS.successful
    assert float(sol.stats.max_violation) <= 1e-6
    assert active(sol.x) <= 1e-6  # on the solver's own rollout, measured here
    assert abs(float(sol.cost) - ref["cost"]) <= 1e-4 * ref["cost"]
    assert float(sol.cost) <= ref["cost"] * (1 + 1e-6)
    return sol


@pytest.mark.slow
def test_tilt_and_altitude_against_ipopt():
    N, start = 50, (2.0, 0.0, 5.0)
    _check_against_ipopt(N, start, (C.tilt_limit(1.5),), lambda xs: _tilt_excess(xs, 1.5))
    _check_against_ipopt(N, start, (C.min_altitude(4.95),),
                         lambda xs: 4.95 - float(np.min(np.asarray(xs)[1:, 2])))


@pytest.mark.slow
def test_landing_start_with_constraints_against_ipopt():
    """Table 5.3's landing start, N = 100: a 5 deg tilt limit, an altitude floor above the path,
    a speed limit, and a glide-slope corridor above the deck."""
    N, start = 100, (2.0, 0.0, 5.0)
    _check_against_ipopt(N, start, (C.tilt_limit(5.0),), lambda xs: _tilt_excess(xs, 5.0))
    _check_against_ipopt(N, start, (C.min_altitude(4.7),),
                         lambda xs: 4.7 - float(np.min(np.asarray(xs)[1:, 2])))
    _check_against_ipopt(N, start, (C.speed_limit(0.5),),
                         lambda xs: float(np.max(np.linalg.norm(np.asarray(xs)[:, 7:10], axis=1))) - 0.5)

    def cone(xs):
        xs = np.asarray(xs)[1:]
        return float(np.max(0.65 * np.hypot(xs[:, 0], xs[:, 1]) - (xs[:, 2] - 0.25)))

    _check_against_ipopt(N, (1.0, 0.0, 0.9), (C.above_deck(0.0, 0.65, 0.05),), cone)


@pytest.mark.slow
def test_batched_constrained_solves_are_lane_by_lane():
    """vmap over the tilt limit (a leaf): every lane equals its own solve; a NaN start poisons
    only its lane."""
    N = 20
    x0, xref, weights = _instance(N, (2.0, 0.0, 5.0))
    config = qj.SolverConfig(horizon=N).resolve()

    def one(deg, x):
        return qj.ocp.solve_core(x, xref, weights, PARAMS, 0.01, config, None, None,
                             (C.TiltLimit(deg),))

    degs = jnp.array([0.5, 1.0, 1.0])
    xs = jnp.stack([x0, x0, x0.at[2].set(jnp.nan)])
    batch = jax.jit(jax.vmap(one))(degs, xs)
    assert list(np.asarray(batch.result._value[:2])) == [0, 0]
    assert batch.result._value[2] == RESULTS.nonfinite._value
    for i in range(2):
        solo = jax.jit(one)(degs[i], x0)
        np.testing.assert_allclose(np.asarray(batch.u[i]), np.asarray(solo.u), atol=1e-9)
        assert _tilt_deg(solo.x).max() <= float(degs[i]) + 1e-4


def test_bad_constraints_fail_naming_them():
    x0, xref, weights = _instance(5, (0.0, 0.0, 1.0))
    cfg = qj.SolverConfig(horizon=5)

    def solve_with(cons):
        return qj.solve_ocp(x0, xref, weights, PARAMS, 0.01, cfg, constraints=cons)

    with pytest.raises(TypeError, match=r"constraints\[0\]"):
        solve_with((lambda x, u, p: x[2:3],))
    with pytest.raises(ValueError, match=r"tilt_limit\(\): max_deg"):
        C.tilt_limit(0.0)
    with pytest.raises(ValueError, match=r"speed_limit\(\): v_max"):
        C.speed_limit(-1.0)
    with pytest.raises(ValueError, match="floor below the ceiling"):
        solve_with((C.min_altitude(2.0), C.max_altitude(1.0)))
    with pytest.raises(ValueError, match="margin"):
        C.above_deck(0.1, reference_height=0.05)

    class Scalar(C.Constraint):
        def __call__(self, x, u, args):
            return x[2] - 3.0  # a scalar, not (p,)

    with pytest.raises(ValueError, match=r"constraints\[0\] \(Scalar\)"):
        solve_with((Scalar(),))

    class NaNy(C.Constraint):
        def __call__(self, x, u, args):
            return jnp.full((1,), jnp.nan)

    with pytest.raises(ValueError, match="finite"):
        solve_with((NaNy(),))


# -- the NMPC in the closed loop ----------------------------------------------------------------


def _max_tilt(tr):
    return float(_tilt_deg(tr.x).max())


@pytest.mark.slow  # ~55 s: two closed loops; the default tier isolates an infeasible lane
def test_closed_loop_holds_a_tilt_limit_the_thesis_nmpc_exceeds():
    """RTI with one multiplier update per step: the flown tilt stays near the limit (within 10 %:
    one Gauss-Newton iteration per step, not a converged solve) where the unconstrained landing
    exceeds it by far; without constraints no multiplier is carried."""
    cfg = qj.SimConfig(steps=120, horizon=20)
    free = qj.simulate(qj.scenario("fast_nmpc_ge"), cfg)
    held = qj.simulate(qj.scenario("fast_nmpc_ge", tilt_limit=1.0), cfg)
    assert _max_tilt(free) > 1.5
    assert _max_tilt(held) <= 1.1
    assert np.all(np.isin(np.asarray(held.solver_result),
                          [RESULTS.successful._value, RESULTS.constraints_violated._value]))
    sc = qj.scenario("fast_nmpc_ge")
    assert sc.nmpc.constraints == ()
    state = qj.nmpc_init(sc.x0, sc.x0[:3], sc.nmpc, sc.model, sc.ts, qj.SolverConfig(horizon=5), 2)
    assert state.multipliers is None and state.penalty is None


def test_scenario_constraint_overrides():
    sc = qj.scenario("landing_l1_ge", tilt_limit=10.0, min_altitude=0.1, speed_limit=3.0,
                     deck_margin=0.02, deck_slope=0.5)
    kinds = [type(c).__name__ for c in sc.nmpc.constraints]
    assert kinds == ["TiltLimit", "MinAltitude", "SpeedLimit", "AboveDeck"]
    deck = sc.nmpc.constraints[3]
    assert float(deck.reference_height) == float(sc.landing_height)
    # a batch over the limit stacks (the limit is a leaf)
    from quadjax.scenarios import stack

    stacked = stack([qj.scenario("landing_nmpc", tilt_limit=d) for d in (5.0, 10.0)])
    np.testing.assert_array_equal(np.asarray(stacked.nmpc.constraints[0].max_deg), [5.0, 10.0])
    with pytest.raises(ValueError, match="tilt_limit"):
        qj.scenario("landing_nmpc", tilt_limit=0.0)
    with pytest.raises(ValueError, match="speed_limit"):
        qj.scenario("landing_nmpc", speed_limit=-1.0)
    with pytest.raises(ValueError, match="deck_margin"):
        qj.scenario("landing_nmpc", deck_margin=0.2)
    with pytest.raises(ValueError, match="deck_slope"):
        qj.scenario("landing_nmpc", deck_margin=0.0, deck_slope=-1.0)
