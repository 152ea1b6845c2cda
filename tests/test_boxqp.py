"""The stage QP kernels of the box-DDP solver against independent answers (an independent oracle, never the code's own output).

``box_qp`` is checked against an exhaustive enumeration of the 3^m faces of the box (for a strictly
convex QP the minimiser is the unconstrained minimiser of the face whose relative interior holds it,
so the best feasible face minimiser is the global one) and against scipy's bounded-variable least
squares (``lsq_linear(method="bvls")`` on ``|L'x + L^-1 g|^2`` with ``H = L L'``, an exact active-set
method; L-BFGS-B was tried and stops early on ill-conditioned cases, e.g. seed 19); the
unconstrained case against ``np.linalg.solve``; ``spd_solve`` against ``np.linalg.solve``.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import lsq_linear

from quadjax.mpc.boxqp import box_qp, spd_solve

# One compiled kernel per (m, iters); shared by every case of that size.
_box_qp = jax.jit(box_qp, static_argnames="iters")
_spd_solve = jax.jit(spd_solve)

#: Solution tolerances. The QP value is the quantity the solver minimises; x is compared relative to
#: the box width (ill-conditioned H makes x less well determined than the value).
VALUE_RTOL = 1e-10
X_TOL = 1e-6


def _value(H, g, x):
    return 0.5 * x @ H @ x + g @ x


def brute_force_box_qp(H, g, lo, hi):
    """Exact minimiser of 1/2 x'Hx + g'x on [lo, hi] by enumerating all 3^m faces (numpy)."""
    m = len(g)
    best, best_x = np.inf, None
    for face in itertools.product((-1, 0, 1), repeat=m):  # -1: at lo, 1: at hi, 0: free
        face = np.array(face)
        x = np.where(face < 0, lo, np.where(face > 0, hi, 0.0))
        F = face == 0
        if F.any():
            rhs = -(g[F] + H[np.ix_(F, ~F)] @ x[~F])
            x[F] = np.linalg.solve(H[np.ix_(F, F)], rhs)
        scale = np.maximum(hi - lo, 1.0)
        if np.all(x >= lo - 1e-12 * scale) and np.all(x <= hi + 1e-12 * scale):
            v = _value(H, g, x)
            if v < best:
                best, best_x = v, x
    return best_x, best


def scipy_box_qp(H, g, lo, hi):
    """The same QP as bounded least squares: 1/2 x'Hx + g'x = 1/2 |L'x + L^-1 g|^2 + const."""
    L = np.linalg.cholesky(H)
    res = lsq_linear(L.T, -np.linalg.solve(L, g), bounds=(lo, hi), method="bvls", tol=1e-15)
    return res.x, _value(H, g, res.x)


def random_problem(seed):
    """An SPD QP of size 2..4 with condition number up to 1e3 and a box that binds in most cases."""
    rng = np.random.default_rng(seed)
    m = 2 + seed % 3
    Q, _ = np.linalg.qr(rng.standard_normal((m, m)))
    eig = np.logspace(0, rng.uniform(0, 3), m) * rng.uniform(0.1, 10)
    H = (Q * eig) @ Q.T
    H = 0.5 * (H + H.T)
    g = rng.standard_normal(m) * rng.uniform(0.1, 10)
    if seed % 4 == 3:  # a box that does not contain the origin
        lo = rng.uniform(-1, 1, m)
        hi = lo + rng.uniform(0.05, 2, m)
    else:
        lo = -rng.uniform(0.01, 1.5, m)
        hi = rng.uniform(0.01, 1.5, m)
    return H, g, lo, hi


def _check_against(H, g, lo, hi, x, free, x_ref, v_ref):
    v = _value(H, g, x)
    assert np.all(x >= lo) and np.all(x <= hi), "box_qp left the box"
    assert v <= v_ref + VALUE_RTOL * max(1.0, abs(v_ref)), (v, v_ref)
    np.testing.assert_allclose(x, x_ref, rtol=0, atol=X_TOL * np.max(hi - lo))
    # The free set: coordinates strictly inside the box at the optimum must be free, coordinates on a
    # bound with a strictly outward-pushing gradient (nonzero multiplier) must be clamped.
    grad = H @ x_ref + g
    width = hi - lo
    interior = (x_ref > lo + 1e-6 * width) & (x_ref < hi - 1e-6 * width)
    pushed = ((x_ref <= lo + 1e-12 * width) & (grad > 1e-6)) | (
        (x_ref >= hi - 1e-12 * width) & (grad < -1e-6)
    )
    assert np.all(free[interior]), (free, x_ref, lo, hi)
    assert not np.any(free[pushed]), (free, x_ref, grad)


@pytest.mark.parametrize("seed", range(30))
def test_box_qp_equals_brute_force_and_scipy(seed):
    H, g, lo, hi = random_problem(seed)
    x_bf, v_bf = brute_force_box_qp(H, g, lo, hi)
    x_sp, v_sp = scipy_box_qp(H, g, lo, hi)
    # The two oracles agree with each other first (otherwise the test itself is wrong).
    assert abs(v_sp - v_bf) <= 1e-9 * max(1.0, abs(v_bf))
    x, free = _box_qp(
        jnp.asarray(H), jnp.asarray(g), jnp.asarray(lo), jnp.asarray(hi), jnp.zeros(len(g)), iters=8
    )
    _check_against(H, g, lo, hi, np.asarray(x), np.asarray(free), x_bf, v_bf)


@pytest.mark.parametrize("seed", range(6))
def test_box_qp_warm_start_outside_box(seed):
    """A start outside the box is clipped into it and reaches the same minimiser."""
    H, g, lo, hi = random_problem(100 + seed)
    x_bf, v_bf = brute_force_box_qp(H, g, lo, hi)
    x0 = np.random.default_rng(seed).uniform(-5, 5, len(g))
    x, free = _box_qp(
        jnp.asarray(H), jnp.asarray(g), jnp.asarray(lo), jnp.asarray(hi), jnp.asarray(x0), iters=8
    )
    _check_against(H, g, lo, hi, np.asarray(x), np.asarray(free), x_bf, v_bf)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_box_qp_unconstrained_equals_linear_solve(m):
    rng = np.random.default_rng(m)
    A = rng.standard_normal((m, m))
    H = A @ A.T + 0.5 * np.eye(m)
    g = rng.standard_normal(m)
    x_star = np.linalg.solve(H, -g)
    lo, hi = -1e3 * np.ones(m), 1e3 * np.ones(m)
    x, free = _box_qp(
        jnp.asarray(H), jnp.asarray(g), jnp.asarray(lo), jnp.asarray(hi), jnp.zeros(m), iters=8
    )
    np.testing.assert_allclose(np.asarray(x), x_star, rtol=1e-12, atol=1e-12)
    assert np.all(np.asarray(free))


@pytest.mark.parametrize("m", [1, 2, 3, 4, 6])
def test_spd_solve_equals_numpy(m):
    rng = np.random.default_rng(10 + m)
    A = rng.standard_normal((m, m))
    H = A @ A.T + 0.1 * np.eye(m)
    b = rng.standard_normal(m)
    B = rng.standard_normal((m, 3))
    np.testing.assert_allclose(
        np.asarray(_spd_solve(jnp.asarray(H), jnp.asarray(b))),
        np.linalg.solve(H, b),
        rtol=1e-10,
        atol=1e-12,
    )
    np.testing.assert_allclose(
        np.asarray(_spd_solve(jnp.asarray(H), jnp.asarray(B))),
        np.linalg.solve(H, B),
        rtol=1e-10,
        atol=1e-12,
    )


# Stage QPs met by solve_ocp on the thesis' landing instance (far start, see tests/test_ocp.py): the
# Gauss-Newton Hessian Q_uu is ill-conditioned (collective vs differential thrust), so the projected
# Newton step overshoots the box by a factor > 32 and none of the fixed step sizes
# (1, 1/2, ..., 1/32) passes the Armijo test: box_qp returns its start 0 with every coordinate "free"
# while the true minimiser is elsewhere, so the DDP backward pass sees k = 0 and reports convergence
# at a non-stationary point.
_DDP_STAGE_QPS = {
    # N = 30, t_min = -t_max, stage 0 at the DDP's (false) fixed point
    "landing_N30_stage0": dict(
        H=[
            [2171.3245479678544, -9.04014336807186, -2149.8243299321625, -9.06113973921189],
            [-9.04014336807186, 2171.1875871663424, -9.01977735346771, -2149.8243299321625],
            [-2149.8243299321625, -9.01977735346771, 2171.1875871663424, -9.040143368071831],
            [-9.06113973921189, -2149.8243299321625, -9.040143368071831, 2171.3245479678544],
        ],
        g=[-1.0658799295383914, 1.5696751195940692, 1.5696751195941951, -1.0658799295382657],
        lo=[0.0, -0.00604908437662768, -0.00604908437662774, 0.0],
        hi=[0.344331, 0.3382819156233723, 0.3382819156233723, 0.344331],
    ),
    # N = 100, t_min = 0, stage 0 at the DDP's (false) fixed point
    "landing_N100_tmin0_stage0": dict(
        H=[
            [
                2.6383243400754047e04,
                -6.1371083653874635e01,
                -2.5669934526306075e04,
                -4.9601100626937648e02,
            ],
            [
                -6.1371083653874635e01,
                2.5651658185982247e04,
                -1.4386232411042911e01,
                -2.5669934526306075e04,
            ],
            [
                -2.5669934526306075e04,
                -1.4386232411042911e01,
                2.5651658185982251e04,
                -6.1371083653874621e01,
            ],
            [
                -4.9601100626937648e02,
                -2.5669934526306075e04,
                -6.1371083653874621e01,
                2.6383243400754043e04,
            ],
        ],
        g=[47.82298940588219, 7.682650483756197, 7.682650483756186, 47.822989405882204],
        lo=[-0.0093118359375, -0.04233459552476904, -0.04233459552476904, -0.0093118359375],
        hi=[0.1628536640625, 0.12983090447523096, 0.12983090447523096, 0.1628536640625],
    ),
}


@pytest.mark.parametrize("name", sorted(_DDP_STAGE_QPS))
def test_box_qp_ill_conditioned_stage_qp_from_ddp(name):
    p = {k: np.asarray(v, dtype=np.float64) for k, v in _DDP_STAGE_QPS[name].items()}
    H, g, lo, hi = p["H"], p["g"], p["lo"], p["hi"]
    x_bf, v_bf = brute_force_box_qp(H, g, lo, hi)
    x_sp, v_sp = scipy_box_qp(H, g, lo, hi)
    assert abs(v_sp - v_bf) <= 1e-9 * max(1.0, abs(v_bf))
    assert v_bf < -1e-3  # the true minimiser is far from the start x0 = 0 (value 0)
    x, free = _box_qp(
        jnp.asarray(H), jnp.asarray(g), jnp.asarray(lo), jnp.asarray(hi), jnp.zeros(4), iters=6
    )  # 6 = the DDP's boxqp_iters default
    _check_against(H, g, lo, hi, np.asarray(x), np.asarray(free), x_bf, v_bf)
