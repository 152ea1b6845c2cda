"""The generic box-DDP solver on problems with answers it did not compute itself (independent oracles; the solver generic over dynamics and residuals).

* Linear dynamics + quadratic cost, box inactive: the finite-horizon discrete LQR (a numpy Riccati
  recursion written here), reached in at most 2 iterations (Gauss-Newton is exact on an LQ problem).
* Linear dynamics + quadratic cost, box active: the condensed (single-shooting) convex QP solved by
  scipy's bounded-variable least squares.
* A nonlinear problem: the iteration budget is reported as ``max_steps_reached`` (``successful`` with
  real-time-iteration semantics); a NaN lane in a vmapped batch is ``nonfinite`` and does not touch
  the other lanes, which equal their unbatched solves.
* Config objects carry no arrays.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

import quadjax
from quadjax.mpc import RESULTS, BoxDDP, BoxOCP, solve

# ------------------------------------------------------------------------------------------------
# Double integrator x = [p, v], u = [a], exact zero-order-hold discretisation.
# ------------------------------------------------------------------------------------------------
DT = 0.1
A_DI = np.array([[1.0, DT], [0.0, 1.0]])
B_DI = np.array([[0.5 * DT**2], [DT]])


def di_dynamics(x, u, args):
    A, B = args
    return A @ x + B @ u


def lq_residual(x, u, w):
    """Stage cost x' diag(w[:2]) x + w[2] u^2 as sum(w r^2)."""
    return jnp.concatenate([x, u]), w


def lq_terminal(x, w):
    return x, w


@eqx.filter_jit
def solve_lq(x0, u_init, lower, upper, stage_w, terminal_w, config):
    problem = BoxOCP(
        dynamics=di_dynamics,
        residual=lq_residual,
        terminal_residual=lq_terminal,
        x0=x0,
        lower=lower,
        upper=upper,
        dyn_args=(jnp.asarray(A_DI), jnp.asarray(B_DI)),
        stage_args=stage_w,
        terminal_args=terminal_w,
    )
    return solve(problem, config, u_init)


def lqr_numpy(A, B, Qs, Rs, QN, x0):
    """Finite-horizon discrete LQR for sum_k x'Q_k x + u'R_k u + x_N'Q_N x_N (time-varying Q_k, R_k).

    Backward Riccati recursion P_N = Q_N, K_k = (R_k + B'P B)^-1 B'P A, P <- Q_k + A'P(A - B K_k);
    forward u_k = -K_k x_k. Returns (u (N, m), x (N+1, n), optimal cost x0' P_0 x0).
    """
    N = len(Qs)
    P = QN
    Ks = [None] * N
    for k in reversed(range(N)):
        K = np.linalg.solve(Rs[k] + B.T @ P @ B, B.T @ P @ A)
        P = Qs[k] + A.T @ P @ (A - B @ K)
        Ks[k] = K
    xs, us = [x0], []
    for k in range(N):
        us.append(-Ks[k] @ xs[-1])
        xs.append(A @ xs[-1] + B @ us[-1])
    return np.array(us), np.array(xs), float(x0 @ P @ x0)


def _lq_weights(N):
    """Time-varying stage weights (so a mis-indexed stage_args would show) and a terminal weight."""
    k = np.arange(N)
    stage_w = np.stack(
        [1.0 + 0.5 * np.sin(k), 0.2 + 0.1 * np.cos(k), 0.05 + 0.02 * (k % 3)], axis=1
    )
    return stage_w, np.array([20.0, 2.0])


# mu_init = 0: the first step is the exact Newton (= Gauss-Newton, = LQR) step of the LQ problem.
EXACT = BoxDDP(max_iters=5, mu_init=0.0)


def test_unconstrained_lq_equals_riccati():
    N = 25
    x0 = np.array([1.0, -0.5])
    stage_w, term_w = _lq_weights(N)
    u_lqr, x_lqr, cost_lqr = lqr_numpy(
        A_DI,
        B_DI,
        [np.diag(w[:2]) for w in stage_w],
        [np.diag(w[2:]) for w in stage_w],
        np.diag(term_w),
        x0,
    )
    sol = solve_lq(
        jnp.asarray(x0),
        jnp.zeros((N, 1)),
        -1e3,
        1e3,
        jnp.asarray(stage_w),
        jnp.asarray(term_w),
        EXACT,
    )
    assert np.abs(u_lqr).max() < 10  # the box (+-1e3) is inactive
    np.testing.assert_allclose(np.asarray(sol.u), u_lqr, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.asarray(sol.x), x_lqr, rtol=0, atol=1e-8)
    np.testing.assert_allclose(float(sol.cost), cost_lqr, rtol=1e-10)
    assert sol.result == RESULTS.successful
    assert int(sol.stats.iterations) <= 2
    # The feedback gains of the last LQ subproblem are the LQR gains, checked through their action
    # (u_k = K_k x_k at the optimum of a homogeneous LQ problem). They come from the converged
    # iteration, whose Q_uu carries mu_min = 1e-9 of regularisation: relative error ~ mu / Q_uu.
    Kx = np.einsum("kmn,kn->km", np.asarray(sol.K), x_lqr[:-1])
    np.testing.assert_allclose(Kx, u_lqr, rtol=0, atol=1e-6 * np.abs(u_lqr).max())


def test_unconstrained_lq_default_config_accuracy():
    """With the default Levenberg-Marquardt start (mu = 1e-6) the answer is LQR to solver accuracy.

    The first step is regularised by mu_init = 1e-6 while Q_uu ~ 0.05 here, and the stopping test on
    the predicted decrease (quadratic in the remaining error) accepts it: the cost is optimal to
    ~1e-10 relative but u only to ~sqrt(rtol) ~ 1e-5 relative (measured 1.3e-5).
    """
    N = 25
    x0 = np.array([1.0, -0.5])
    stage_w, term_w = _lq_weights(N)
    u_lqr, x_lqr, cost_lqr = lqr_numpy(
        A_DI,
        B_DI,
        [np.diag(w[:2]) for w in stage_w],
        [np.diag(w[2:]) for w in stage_w],
        np.diag(term_w),
        x0,
    )
    sol = solve_lq(
        jnp.asarray(x0),
        jnp.zeros((N, 1)),
        -1e3,
        1e3,
        jnp.asarray(stage_w),
        jnp.asarray(term_w),
        BoxDDP(),
    )
    assert sol.result == RESULTS.successful
    np.testing.assert_allclose(float(sol.cost), cost_lqr, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(sol.u), u_lqr, rtol=0, atol=1e-4 * np.abs(u_lqr).max())


def condensed_box_qp(A, B, stage_w, term_w, x0, lo, hi):
    """The single-shooting problem min_U |W^1/2 (Phi x0 + Gamma U)|^2 + |R^1/2 U|^2, lo <= U <= hi,
    as bounded least squares (scipy BVLS, an exact active-set method). Returns (U (N,), cost)."""
    N, n = len(stage_w), A.shape[0]
    Phi = np.zeros(((N + 1) * n, n))
    Gam = np.zeros(((N + 1) * n, N))
    Ak = np.eye(n)
    for k in range(N + 1):
        Phi[k * n : (k + 1) * n] = Ak
        Ak = A @ Ak
        for j in range(k):
            Gam[k * n : (k + 1) * n, j] = (np.linalg.matrix_power(A, k - 1 - j) @ B)[:, 0]
    wx = np.concatenate([stage_w[:, :2].reshape(-1), term_w])
    sq = np.sqrt(wx)
    M = np.vstack([sq[:, None] * Gam, np.diag(np.sqrt(stage_w[:, 2]))])
    b = np.concatenate([-sq * (Phi @ x0), np.zeros(N)])
    res = lsq_linear(M, b, bounds=(lo, hi), method="bvls", tol=1e-15)
    return res.x, float(np.sum((M @ res.x - b) ** 2))


@pytest.mark.parametrize("in_sweep", [False, pytest.param(True, marks=pytest.mark.slow)])
def test_box_active_lq_equals_condensed_qp(in_sweep):
    N = 8
    x0 = np.array([2.0, 0.0])
    stage_w = np.tile([1.0, 0.1, 0.01], (N, 1))
    term_w = np.array([10.0, 1.0])
    bound = 1.5
    u_qp, cost_qp = condensed_box_qp(A_DI, B_DI, stage_w, term_w, x0, -bound, bound)
    at_bound = np.isclose(np.abs(u_qp), bound, rtol=0, atol=1e-12)
    assert at_bound.any() and not at_bound.all()  # the instance really is box-active, not bang-bang
    sol = solve_lq(
        jnp.asarray(x0),
        jnp.zeros((N, 1)),
        -bound,
        bound,
        jnp.asarray(stage_w),
        jnp.asarray(term_w),
        BoxDDP(linearize="sweep" if in_sweep else "stages"),
    )
    assert sol.result == RESULTS.successful
    np.testing.assert_allclose(float(sol.cost), cost_qp, rtol=1e-9)
    # u is determined only to ~sqrt(cost tolerance / curvature): the last free input has curvature
    # ~0.02, so an error of 1e-5 in it costs ~1e-12 (measured error 1.4e-5 with the default config).
    np.testing.assert_allclose(np.asarray(sol.u)[:, 0], u_qp, rtol=0, atol=1e-4)
    assert np.all(np.abs(np.asarray(sol.u)) <= bound)
    # With no regularisation on the first step the free inputs are found much more precisely.
    exact = solve_lq(
        jnp.asarray(x0),
        jnp.zeros((N, 1)),
        -bound,
        bound,
        jnp.asarray(stage_w),
        jnp.asarray(term_w),
        EXACT,
    )
    assert exact.result == RESULTS.successful
    np.testing.assert_allclose(float(exact.cost), cost_qp, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(exact.u)[:, 0], u_qp, rtol=0, atol=1e-6)


def test_box_active_lq_asymmetric_time_varying_bounds():
    """Per-stage (N, m) bounds that do not contain 0 everywhere, against the same oracle."""
    N = 8
    x0 = np.array([1.0, 1.0])
    stage_w = np.tile([2.0, 0.5, 0.02], (N, 1))
    term_w = np.array([10.0, 1.0])
    lo = np.array([-8.0, -6.0, -4.0, -3.0, -3.0, -2.0, -2.0, 0.1])
    hi = np.array([0.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    u_qp, cost_qp = condensed_box_qp(A_DI, B_DI, stage_w, term_w, x0, lo, hi)
    at_bound = np.isclose(u_qp, lo, atol=1e-12) | np.isclose(u_qp, hi, atol=1e-12)
    assert at_bound.any() and not at_bound.all()
    sol = solve_lq(
        jnp.asarray(x0),
        jnp.zeros((N, 1)),
        jnp.asarray(lo)[:, None],
        jnp.asarray(hi)[:, None],
        jnp.asarray(stage_w),
        jnp.asarray(term_w),
        BoxDDP(),
    )
    assert sol.result == RESULTS.successful
    np.testing.assert_allclose(float(sol.cost), cost_qp, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(sol.u)[:, 0], u_qp, rtol=0, atol=1e-4)
    assert np.all(np.asarray(sol.u)[:, 0] >= lo) and np.all(np.asarray(sol.u)[:, 0] <= hi)


# ------------------------------------------------------------------------------------------------
# A nonlinear problem: a damped pendulum driven towards upright, x = [theta, omega], u = [torque].
# ------------------------------------------------------------------------------------------------
PEND_N = 30
PEND_ARGS = (jnp.asarray(9.81), jnp.asarray(0.1), jnp.asarray(0.05))  # g / l, damping, dt
PEND_STAGE_W = jnp.tile(jnp.array([1.0, 0.1, 0.05]), (PEND_N, 1))
PEND_TERM_W = jnp.array([50.0, 5.0])


def pend_dynamics(x, u, args):
    g_l, b, dt = args
    th, om = x[0], x[1]
    return jnp.stack([th + dt * om, om + dt * (-g_l * jnp.sin(th) - b * om + u[0])])


def pend_residual(x, u, w):
    return jnp.concatenate([jnp.stack([x[0] - jnp.pi, x[1]]), u]), w


def pend_terminal(x, w):
    return jnp.stack([x[0] - jnp.pi, x[1]]), w


@eqx.filter_jit
def solve_pend(x0, config):
    problem = BoxOCP(
        dynamics=pend_dynamics,
        residual=pend_residual,
        terminal_residual=pend_terminal,
        x0=x0,
        lower=-4.0,
        upper=4.0,
        dyn_args=PEND_ARGS,
        stage_args=PEND_STAGE_W,
        terminal_args=PEND_TERM_W,
    )
    return solve(problem, config, jnp.zeros((PEND_N, 1)))


def pend_cost_numpy(x0, us):
    """Independent evaluation of the pendulum cost of a control sequence (plain numpy loop)."""
    g_l, b, dt = (float(a) for a in PEND_ARGS)
    w, wN = np.asarray(PEND_STAGE_W), np.asarray(PEND_TERM_W)
    x = np.asarray(x0, dtype=np.float64)
    J = 0.0
    for k, u in enumerate(np.asarray(us)[:, 0]):
        J += w[k, 0] * (x[0] - np.pi) ** 2 + w[k, 1] * x[1] ** 2 + w[k, 2] * u**2
        x = np.array([x[0] + dt * x[1], x[1] + dt * (-g_l * np.sin(x[0]) - b * x[1] + u)])
    return J + wN[0] * (x[0] - np.pi) ** 2 + wN[1] * x[1] ** 2


@pytest.mark.slow
def test_one_iteration_reports_max_steps_reached():
    x0 = jnp.array([0.3, 0.0])
    sol = solve_pend(x0, BoxDDP(max_iters=1))
    assert sol.result == RESULTS.max_steps_reached
    assert int(sol.stats.iterations) == 1
    # The one iteration made progress, measured independently of the solver's own cost.
    cost0 = pend_cost_numpy(x0, np.zeros((PEND_N, 1)))
    np.testing.assert_allclose(float(sol.cost), pend_cost_numpy(x0, sol.u), rtol=1e-12)
    assert float(sol.cost) < cost0
    # The converged solution is not reached in one iteration (so max_steps_reached is genuine).
    full = solve_pend(x0, BoxDDP())
    assert full.result == RESULTS.successful
    assert float(full.cost) < float(sol.cost) * (1 - 1e-6)


def test_one_iteration_rti_reports_successful():
    x0 = jnp.array([0.3, 0.0])
    sol = solve_pend(x0, BoxDDP(max_iters=1, rti=True))
    assert sol.result == RESULTS.successful
    assert int(sol.stats.iterations) == 1
    assert float(sol.cost) < pend_cost_numpy(x0, np.zeros((PEND_N, 1)))


def test_nan_lane_in_vmapped_batch_is_isolated():
    x0s = jnp.array([[0.3, 0.0], [jnp.nan, 0.0], [-0.2, 1.0]])
    config = BoxDDP()
    batched = eqx.filter_jit(jax.vmap(lambda x0: solve_pend(x0, config)))(x0s)
    lane = lambda i: jax.tree.map(lambda a: a[i], batched)
    assert lane(1).result == RESULTS.nonfinite
    assert not np.isfinite(float(lane(1).cost))
    for i in (0, 2):
        single = solve_pend(x0s[i], config)
        got = lane(i)
        assert single.result == RESULTS.successful
        assert got.result == RESULTS.successful
        assert int(got.stats.iterations) == int(single.stats.iterations)
        np.testing.assert_allclose(np.asarray(got.u), np.asarray(single.u), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.asarray(got.x), np.asarray(single.x), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(float(got.cost), float(single.cost), rtol=1e-12)
        np.testing.assert_allclose(float(got.cost), pend_cost_numpy(x0s[i], got.u), rtol=1e-12)


def test_configs_carry_no_arrays():
    assert jax.tree.leaves(BoxDDP()) == []
    assert jax.tree.leaves(BoxDDP(max_iters=3, rti=True)) == []
    assert jax.tree.leaves(quadjax.SolverConfig()) == []
    assert jax.tree.leaves(quadjax.SolverConfig(horizon=7, mode="rti", rti_iters=2)) == []
    assert jax.tree.leaves(quadjax.SolverConfig().solver()) == []


@pytest.mark.parametrize(
    "bad", [dict(horizon=0), dict(horizon=2.5), dict(mode="sqp"), dict(max_iters=0), dict(rtol=0.0)]
)
def test_solver_config_rejects_bad_values(bad):
    with pytest.raises((ValueError, TypeError), match="SolverConfig"):
        quadjax.SolverConfig(**bad)


@pytest.mark.slow  # ~17 s: the default tier isolates a NaN lane in a vmapped batch
def test_batch_branches_give_the_loop_answer_on_mixed_lanes():
    """Lanes that saturate (swing-up from hanging, |u| <= 4), backtrack, or start near upright: the
    branch-keeping batch (``batch_branches=True``, the default) and plain ``lax.cond`` under vmap
    both equal the one-by-one solves."""
    x0s = jnp.array([[0.0, 0.0], [3.0, 0.1], [1.5, -2.0], [-0.5, 3.0]])
    singles = [solve_pend(x0, BoxDDP()) for x0 in x0s]
    iters = {int(s.stats.iterations) for s in singles}
    assert len(iters) > 1  # lanes finish at different iterations: the freeze branch is mixed
    saturated = [bool(np.any(np.abs(np.asarray(s.u)) >= 4.0 - 1e-9)) for s in singles]
    assert any(saturated) and not all(saturated)  # some lanes hit the box, some do not
    for bb in (True, False):
        config = BoxDDP(batch_branches=bb)
        batched = eqx.filter_jit(jax.vmap(lambda x0, c=config: solve_pend(x0, c)))(x0s)
        for i, single in enumerate(singles):
            got = jax.tree.map(lambda a, i=i: a[i], batched)
            assert got.result == single.result == RESULTS.successful
            assert int(got.stats.iterations) == int(single.stats.iterations)
            np.testing.assert_allclose(np.asarray(got.u), np.asarray(single.u), atol=1e-10)
            np.testing.assert_allclose(float(got.cost), float(single.cost), rtol=1e-12)


@pytest.mark.slow
def test_reverse_gradient_through_vmapped_solves_equals_per_lane_gradients():
    """``lane_cond`` keeps real branches under vmap; the reverse pass through them must still give
    each lane its own gradient (here d cost / d x0, lanes that saturate and lanes that do not)."""
    x0s = jnp.array([[0.0, 0.0], [2.5, 0.5], [-0.5, 3.0]])
    config = BoxDDP(max_iters=8)
    cost = lambda x0: solve_pend(x0, config).cost
    g_batch = jax.grad(lambda xs: jnp.sum(jax.vmap(cost)(xs)))(x0s)
    g_single = np.stack([np.asarray(jax.grad(cost)(x0)) for x0 in x0s])
    np.testing.assert_allclose(np.asarray(g_batch), g_single, rtol=1e-9, atol=1e-10)
    assert np.all(np.isfinite(g_single)) and np.abs(g_single).max() > 1e-3
