"""The thesis' NMPC OCP (``solve_ocp``) against answers it did not compute itself (an independent oracle, never the code's own output).

* Hover is a fixed point: zero cost at ``u = m g / 4`` (a number computed here, not by the package).
* An independent CasADi/IPOPT multiple-shooting solve of the same OCP (``quadjax.testing.ipopt``,
  which re-implements model, RK4 and cost without using the rest of quadjax): equal optimal costs,
  the DDP point is not worse than IPOPT's (so not a false convergence), and the DDP trajectory and
  cost equal the CasADi model's rollout and the reference's numpy cost of the DDP inputs.
* vmap over x0, weights, params and ts equals a Python loop.
* Derivatives of the optimal cost (forward and reverse mode through the unrolled iterations) equal
  central finite differences in float64.
* Structural misuse raises ``ValueError`` naming the argument; a float32 smoke test; no retrace when
  only the values of the arrays change.

Compile time dominates on CPU, so every default test uses one ``SolverConfig`` (``CONFIG``, N = 30)
and the same argument kinds (``ts`` always an array: a Python float would be a static argument of the
jitted core and recompile per value), so the jitted core compiles once for the module.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax
import quadjax.ocp
from quadjax import RESULTS, CostWeights, SolverConfig, solve_ocp
from quadjax.rotations import rpy_to_quat

N = 30
CONFIG = SolverConfig(horizon=N)
TS_VALUE = 0.01
Q_NP = np.array([7, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7], dtype=np.float64)
#: Hover thrust of the nominal Crazyflie, computed here: m g / 4 with m = 0.027 kg, g = 9.81 m/s^2.
HOVER_NP = 0.027 * 9.81 / 4.0
#: Optimal costs agree with IPOPT to this relative tolerance (both solve to ~1e-10).
COST_RTOL = 1e-4
#: The DDP optimum may not be worse than IPOPT's by more than this (a false convergence is not).
NOT_WORSE_RTOL = 1e-7


def _arr(x):
    """A strongly typed array of the default float dtype. (Weak types, e.g. ``jnp.full(4, 0.3)`` or
    ``jnp.asarray(0.01)``, and Python scalars are different jit signatures: they would recompile.)"""
    return jnp.asarray(np.asarray(x), dtype=jnp.zeros(()).dtype)


def _ts():
    return _arr(TS_VALUE)


def hover_row(position):
    return np.concatenate([np.asarray(position, np.float64), [1.0, 0, 0, 0], np.zeros(6)])


def instance(name, horizon=N):
    """(x0, xref, weights, params, ipopt_kwargs) of a named landing instance (float64 numpy inputs)."""
    params = quadjax.crazyflie(t_min=0.0) if name == "t_min_0" else quadjax.crazyflie()
    x0 = hover_row([2.0, 0.0, 5.0])
    r = np.ones(4)
    u_ref = np.full(4, HOVER_NP)
    ipopt_kw = {}
    if name == "near":
        x0 = hover_row([0.1, 0.05, 0.3])
    elif name == "tilted_spinning":
        x0[3:7] = np.asarray(rpy_to_quat(jnp.array([0.4, -0.3, 0.0])))
        x0[10:13] = [2.0, -1.0, 0.5]
    elif name == "r_1e-2":
        r = 1e-2 * np.ones(4)
    elif name == "t_min_0":
        ipopt_kw["t_min"] = 0.0
    elif name == "u_ref_0":
        u_ref = np.zeros(4)
    else:
        assert name == "far", name
    xref = np.tile(hover_row([0.0, 0.0, 0.05]), (horizon + 1, 1))
    weights = CostWeights(_arr(Q_NP), _arr(r), _arr(10 * Q_NP), _arr(u_ref))
    ipopt_kw.update(q=Q_NP, r=r, q_terminal=10 * Q_NP, u_ref=u_ref)
    return x0, xref, weights, params, ipopt_kw


def _solve(x0, xref, weights, params, config=CONFIG, ts=None):
    return solve_ocp(
        jnp.asarray(x0), jnp.asarray(xref), weights, params, _ts() if ts is None else ts, config
    )


def _ipopt_module():
    pytest.importorskip("casadi")
    from quadjax.testing import ipopt

    return ipopt


@pytest.fixture(scope="module")
def far_solution():
    """The float64 DDP solution of the far-start instance at N = 30 (shared by several tests)."""
    x0, xref, weights, params, _ = instance("far")
    return _solve(x0, xref, weights, params)


# ------------------------------------------------------------------------------------------------
# (a) hover is a fixed point
# ------------------------------------------------------------------------------------------------
def test_hover_is_optimal_with_zero_cost():
    params = quadjax.crazyflie()
    x0 = hover_row([0.0, 0.0, 1.0])
    xref = np.tile(x0, (N + 1, 1))
    weights = CostWeights(_arr(Q_NP), _arr(np.ones(4)), _arr(10 * Q_NP), _arr(np.full(4, HOVER_NP)))
    sol = _solve(x0, xref, weights, params)
    assert sol.result == RESULTS.successful
    np.testing.assert_allclose(np.asarray(sol.u), HOVER_NP, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(sol.x), xref, rtol=0, atol=1e-12)
    assert 0.0 <= float(sol.cost) <= 1e-20


# ------------------------------------------------------------------------------------------------
# (b) the independent IPOPT solve
# ------------------------------------------------------------------------------------------------
def _compare_with_ipopt(name, horizon, sol=None, config=CONFIG):
    ref = _ipopt_module()
    x0, xref, weights, params, kw = instance(name, horizon)
    if sol is None:
        sol = _solve(x0, xref, weights, params, config)
    ip = ref.solve_ipopt(x0, xref, ts=TS_VALUE, **kw)
    assert ip["success"], ip["status"]
    c_ddp, c_ip = float(sol.cost), ip["cost"]
    assert sol.result == RESULTS.successful, sol.result
    # The quadjax model/integrator/cost equal the reference's independent ones on the DDP inputs.
    u = np.asarray(sol.u)
    x_casadi = ref.simulate(x0, u, TS_VALUE)
    np.testing.assert_allclose(np.asarray(sol.x), x_casadi, rtol=0, atol=1e-10)
    c_np = ref.cost_numpy(x_casadi, u, xref, kw["q"], kw["r"], kw["q_terminal"], kw["u_ref"])
    np.testing.assert_allclose(c_ddp, c_np, rtol=1e-10)
    # The box holds.
    assert np.all(u >= np.asarray(params.t_min) - 1e-15) and np.all(
        u <= np.asarray(params.t_max) + 1e-15
    )
    rel = abs(c_ddp - c_ip) / abs(c_ip)
    assert rel <= COST_RTOL, (name, c_ddp, c_ip, rel)
    # Stronger: the DDP has not stopped early at a worse point (IPOPT may only be marginally better:
    # its bound_relax_factor lets u cross the box by 1e-8).
    assert c_ddp <= c_ip * (1 + NOT_WORSE_RTOL), (name, c_ddp, c_ip, rel)
    return c_ddp, c_ip


def test_far_start_equals_ipopt_quick(far_solution):
    """N = 30, far start (box active at the first stages): the quick unmarked IPOPT comparison."""
    _compare_with_ipopt("far", N, far_solution)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["far", "tilted_spinning"])
def test_linearize_in_sweep_equals_ipopt(name):
    """The other Jacobian layout (stage by stage inside the backward sweep) reaches IPOPT's optimum."""
    _compare_with_ipopt(name, N, config=SolverConfig(horizon=N, linearize="sweep"))


IPOPT_INSTANCES = ["far", "near", "tilted_spinning", "r_1e-2", "t_min_0", "u_ref_0"]
CONFIG_100 = SolverConfig(horizon=100)


# The whole IPOPT group takes ~15 s on 2 CPU cores (one N = 100 compile ~5-15 s, IPOPT 0.05-2 s per
# instance), well under the ~60 s that would justify the slow marker, so it runs by default.
@pytest.mark.parametrize("name", IPOPT_INSTANCES)
def test_thesis_instances_equal_ipopt_n100(name):
    """The thesis horizon (N = 100, ts = 0.01) on six instances."""
    _compare_with_ipopt(name, 100, config=CONFIG_100)


@pytest.mark.parametrize("name", IPOPT_INSTANCES[1:])
def test_thesis_instances_equal_ipopt_n30(name):
    _compare_with_ipopt(name, N)


def test_ddp_point_is_a_local_optimum_for_ipopt(far_solution):
    """IPOPT started at the DDP solution finds no better point (a false convergence would show)."""
    ref = _ipopt_module()
    x0, xref, weights, params, kw = instance("far")
    ip = ref.solve_ipopt(
        x0,
        xref,
        ts=TS_VALUE,
        u_init=np.asarray(far_solution.u),
        x_init=np.asarray(far_solution.x),
        **kw,
    )
    assert ip["success"]
    assert float(far_solution.cost) <= ip["cost"] * (1 + NOT_WORSE_RTOL)


# ------------------------------------------------------------------------------------------------
# (c) vmap equals a Python loop
# ------------------------------------------------------------------------------------------------
def _near_args():
    x0, xref, weights, params, _ = instance("near")
    return jnp.asarray(x0), jnp.asarray(xref), weights, params


def _tilted_x0():
    return jnp.asarray(instance("tilted_spinning")[0])


def _lane(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


def _assert_same(batched, singles):
    for i, single in enumerate(singles):
        got = _lane(batched, i)
        assert single.result == RESULTS.successful
        assert got.result == single.result
        assert int(got.stats.iterations) == int(single.stats.iterations)
        np.testing.assert_allclose(float(got.cost), float(single.cost), rtol=1e-9)
        np.testing.assert_allclose(np.asarray(got.u), np.asarray(single.u), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(got.x), np.asarray(single.x), rtol=0, atol=1e-9)


def _weights(q_scale, r):
    return CostWeights(q_scale * _arr(Q_NP), r, _arr(10 * Q_NP), _arr(np.full(4, HOVER_NP)))


def _params(mass):
    return eqx.tree_at(lambda p: p.mass, quadjax.crazyflie(), mass)


def test_vmap_over_all_arguments_equals_loop():
    """One vmap over x0, weights (q scale, r), params (two masses) and ts at once, against a loop."""
    _, xref, _, _ = _near_args()
    x0s = jnp.stack([_near_args()[0], _tilted_x0()])
    q_scales = _arr([1.0, 2.0])
    rs = _arr([[1.0, 1.0, 1.0, 1.0], [0.5, 0.5, 2.0, 2.0]])
    masses = _arr([0.027, 0.032])
    tss = _arr([0.01, 0.012])

    def one(x0, q_scale, r, mass, ts):
        return solve_ocp(x0, xref, _weights(q_scale, r), _params(mass), ts, CONFIG)

    batched = jax.vmap(one)(x0s, q_scales, rs, masses, tss)
    singles = [
        solve_ocp(x0s[i], xref, _weights(q_scales[i], rs[i]), _params(masses[i]), tss[i], CONFIG)
        for i in range(2)
    ]
    _assert_same(batched, singles)
    # The lanes really differ (otherwise the comparison would be vacuous).
    assert abs(float(singles[0].cost) - float(singles[1].cost)) > 1.0


# One vmap compile each (~7 s): slow; the joint vmap above covers all four axes by default.
@pytest.mark.slow
@pytest.mark.parametrize("axis", ["x0", "weights", "params", "ts"])
def test_vmap_over_one_argument_equals_loop(axis):
    x0, xref, weights, params = _near_args()
    ts = _ts()
    if axis == "x0":
        xs = jnp.stack([x0, _tilted_x0(), x0.at[0].add(0.3)])
        batched = jax.vmap(lambda a: solve_ocp(a, xref, weights, params, ts, CONFIG))(xs)
        singles = [solve_ocp(a, xref, weights, params, ts, CONFIG) for a in xs]
    elif axis == "weights":
        ws = jax.vmap(lambda s: _weights(s, _arr(np.ones(4)) * s))(_arr([0.5, 1.0, 3.0]))
        batched = jax.vmap(lambda w: solve_ocp(x0, xref, w, params, ts, CONFIG))(ws)
        singles = [solve_ocp(x0, xref, _lane(ws, i), params, ts, CONFIG) for i in range(3)]
    elif axis == "params":
        ps = jax.vmap(_params)(_arr([0.027, 0.032]))
        batched = jax.vmap(lambda p: solve_ocp(x0, xref, weights, p, ts, CONFIG))(ps)
        singles = [solve_ocp(x0, xref, weights, _lane(ps, i), ts, CONFIG) for i in range(2)]
    else:
        tss = _arr([0.008, 0.01, 0.015])
        batched = jax.vmap(lambda t: solve_ocp(x0, xref, weights, params, t, CONFIG))(tss)
        singles = [solve_ocp(x0, xref, weights, params, t, CONFIG) for t in tss]
    _assert_same(batched, singles)


# ------------------------------------------------------------------------------------------------
# (d) derivatives of the optimal cost against central finite differences
# ------------------------------------------------------------------------------------------------
#: Central-difference steps (float64) and the tolerance of the comparison.
FD_STEPS = {"q_scale": 1e-4, "mass": 1e-6, "x0": 1e-5}
GRAD_RTOL = 1e-4


def _cost(q_scale, mass, x0, xref, weights, params):
    """Optimal cost as a function of a multiplier on q, the mass and x0 (the rest fixed)."""
    w = CostWeights(q_scale * weights.q, weights.r, weights.q_terminal, weights.u_ref)
    return solve_ocp(x0, xref, w, eqx.tree_at(lambda p: p.mass, params, mass), _ts(), CONFIG).cost


@jax.jit
def _cost_jvp(primals, tangents, xref, weights, params):
    """One compiled forward-mode derivative for every instance and direction (all are arguments)."""
    return jax.jvp(lambda s, m, x: _cost(s, m, x, xref, weights, params), primals, tangents)[1]


def _cost_of(name):
    """(cost(q_scale, mass, x0), primal args, fixed args) of a landing instance."""
    x0, xref, weights, params, _ = instance(name)
    fixed = (jnp.asarray(xref), weights, params)
    return (
        (lambda s, m, x: _cost(s, m, x, *fixed)),
        (jnp.asarray(1.0), params.mass, jnp.asarray(x0)),
        fixed,
    )


def _central_differences(cost, args):
    def at(i, j, h):
        a = list(args)
        a[i] = a[i] + h if j is None else a[i].at[j].add(h)
        return float(cost(*a))

    out = []
    for i, key in enumerate(FD_STEPS):
        h = FD_STEPS[key]
        if i < 2:
            out.append(np.array([(at(i, None, h) - at(i, None, -h)) / (2 * h)]))
        else:
            out.append(np.array([(at(i, j, h) - at(i, j, -h)) / (2 * h) for j in range(13)]))
    return np.concatenate(out)


def _assert_grad_close(ad, fd):
    np.testing.assert_allclose(ad, fd, rtol=GRAD_RTOL, atol=1e-6 * np.abs(fd).max())


# "near": box inactive along the whole horizon; "far": box clearly active at the first stages.
@pytest.mark.slow
@pytest.mark.parametrize("name", ["near", "far"])
def test_forward_mode_derivative_equals_finite_differences(name):
    cost, args, fixed = _cost_of(name)
    u = np.asarray(solve_ocp(args[2], fixed[0], fixed[1], fixed[2], _ts(), CONFIG).u)
    lo, hi = float(fixed[2].t_min), float(fixed[2].t_max)
    dist = np.minimum(u - lo, hi - u)
    # The active set is stable under the perturbations: no input within 1e-4 N of a bound unless on it.
    assert np.all((dist == 0) | (dist > 1e-4)), np.sort(dist.ravel())[:8]
    assert (dist == 0).any() == (name == "far")

    zero = tuple(jnp.zeros_like(a) for a in args)
    unit = lambda i, j=None: tuple(
        (jnp.ones_like(a) if j is None else jnp.zeros_like(a).at[j].set(1.0)) if k == i else zero[k]
        for k, a in enumerate(args)
    )
    ad = [float(_cost_jvp(args, unit(0), *fixed)), float(_cost_jvp(args, unit(1), *fixed))]
    ad += [float(_cost_jvp(args, unit(2, j), *fixed)) for j in range(13)]
    _assert_grad_close(np.array(ad), _central_differences(cost, args))


@pytest.mark.slow
def test_reverse_mode_gradient_equals_finite_differences():
    """jax.grad through the unrolled iterations (reverse mode; compiling it takes ~1 min on CPU)."""
    cost, args, _ = _cost_of("near")
    g = jax.jit(jax.grad(cost, argnums=(0, 1, 2)))(*args)
    ad = np.concatenate([np.atleast_1d(np.asarray(a)) for a in g])
    _assert_grad_close(ad, _central_differences(cost, args))


# ------------------------------------------------------------------------------------------------
# (e) structural misuse raises before tracing
# ------------------------------------------------------------------------------------------------
def _good():
    x0, xref, weights, params, _ = instance("near")
    return dict(
        x0=jnp.asarray(x0),
        xref=jnp.asarray(xref),
        weights=weights,
        params=params,
        ts=_ts(),
        config=CONFIG,
    )


def _with(**changes):
    kw = _good()
    kw.update(changes)
    return kw


def _bad_weights(field, value):
    w = _good()["weights"]
    return eqx.tree_at(lambda a: getattr(a, field), w, value)


@pytest.mark.parametrize(
    "changes, match",
    [
        (lambda: dict(xref=jnp.zeros((N, 13))), r"xref"),
        (lambda: dict(xref=jnp.zeros((N + 1, 12))), r"xref"),
        (lambda: dict(x0=jnp.zeros(12)), r"x0"),
        (lambda: dict(ts=jnp.asarray(0.0)), r"ts"),
        (lambda: dict(ts=-0.01), r"ts"),
        (lambda: dict(ts=jnp.asarray(jnp.nan)), r"ts"),
        (lambda: dict(weights=_bad_weights("q", jnp.asarray(Q_NP).at[2].set(-1.0))), r"weights\.q"),
        (lambda: dict(weights=_bad_weights("r", -jnp.ones(4))), r"weights\.r"),
        (
            lambda: dict(weights=_bad_weights("q_terminal", -jnp.asarray(Q_NP))),
            r"weights\.q_terminal",
        ),
        (lambda: dict(weights=_bad_weights("q", jnp.ones(12))), r"weights\.q"),
        (lambda: dict(x0=_good()["x0"].at[4].set(jnp.nan)), r"x0"),
        (lambda: dict(xref=_good()["xref"].at[7, 0].set(jnp.nan)), r"xref"),
        (lambda: dict(xref=_good()["xref"].at[3, 1].set(jnp.inf)), r"xref"),
    ],
    ids=[
        "xref_rows",
        "xref_cols",
        "x0_shape",
        "ts_zero",
        "ts_negative",
        "ts_nan",
        "negative_q",
        "negative_r",
        "negative_q_terminal",
        "q_shape",
        "nan_x0",
        "nan_xref",
        "inf_xref",
    ],
)
def test_bad_input_raises_value_error_naming_the_argument(changes, match):
    with pytest.raises(ValueError, match=match):
        solve_ocp(**_with(**changes()))


def test_bad_u_init_shape_raises():
    with pytest.raises(ValueError, match="u_init"):
        solve_ocp(**_good(), u_init=jnp.zeros((N - 1, 4)))
    with pytest.raises(ValueError, match="u_init.*finite"):  # as the docstring promises
        solve_ocp(**_good(), u_init=jnp.full((N, 4), jnp.nan))


@pytest.mark.parametrize("horizon", [0, -3])
def test_zero_horizon_raises(horizon):
    with pytest.raises(ValueError, match="horizon"):
        SolverConfig(horizon=horizon)


# ------------------------------------------------------------------------------------------------
# (f) float32 smoke test
# ------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_float32_far_start_smoke(far_solution, float32):
    """Everything built in float32 (x64 off): finite, converged or out of iterations, within 5 %."""
    assert not jax.config.jax_enable_x64
    params = quadjax.crazyflie()
    x0 = quadjax.hover_state((2.0, 0.0, 5.0))
    xref = jnp.tile(quadjax.hover_state((0.0, 0.0, 0.05)), (N + 1, 1))
    weights = CostWeights(_arr(Q_NP), _arr(np.ones(4)), _arr(10 * Q_NP), _arr(np.full(4, HOVER_NP)))
    assert (
        weights.q.dtype == jnp.float32
        and x0.dtype == jnp.float32
        and params.mass.dtype == jnp.float32
    )
    sol = solve_ocp(x0, xref, weights, params, _ts(), CONFIG)
    assert sol.u.dtype == jnp.float32 and sol.cost.dtype == jnp.float32
    assert (sol.result == RESULTS.successful) or (sol.result == RESULTS.max_steps_reached), (
        sol.result
    )
    assert np.isfinite(float(sol.cost)) and np.all(np.isfinite(np.asarray(sol.u)))
    np.testing.assert_allclose(float(sol.cost), float(far_solution.cost), rtol=0.05)


# ------------------------------------------------------------------------------------------------
# (g) no recompilation when only array values change
# ------------------------------------------------------------------------------------------------
def test_new_array_values_do_not_retrace(monkeypatch):
    """Count traces of the jitted core: ``quadjax.ocp._solve`` calls ``solve`` (looked up as a
    module global) exactly once per trace, so a counting wrapper counts traces, not calls."""
    traces = []
    real = quadjax.ocp.solve

    def counting(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(quadjax.ocp, "solve", counting)
    x0, xref, weights, params = _near_args()
    first = solve_ocp(x0, xref, weights, params, _ts(), CONFIG)
    after_first = len(traces)
    assert after_first <= 1  # 0 if an earlier test already compiled this signature
    second = solve_ocp(_tilted_x0(), xref, weights, params, _ts(), CONFIG)
    third = solve_ocp(
        x0.at[2].add(0.5),
        xref + 0.01,
        _weights(_arr(2.0), _arr(np.full(4, 0.3))),
        _params(_arr(0.03)),
        _arr(0.012),
        CONFIG,
    )
    assert len(traces) == after_first, "solve_ocp retraced for new array values of the same shapes"
    assert float(first.cost) != float(second.cost) != float(third.cost)


def test_position_free_jacobian_equals_jacfwd():
    """The OCP's structured step Jacobian (position columns known, 14 tangents) against plain
    ``jax.jacfwd`` of the RK4 step at random tilted, spinning, moving states."""
    key = jax.random.PRNGKey(3)
    params = eqx.tree_at(lambda p: p.mass, quadjax.crazyflie(), 0.031)
    args = (params, jnp.asarray(0.013))
    # both compiled once (op by op, the four draws took 30 s)
    structured = jax.jit(lambda x, u: quadjax.native_model.step_jacobian(x, u, args))
    plain = jax.jit(jax.jacfwd(lambda x, u: quadjax.rk4_step(x, u, *args), argnums=(0, 1)))
    for k in jax.random.split(key, 4):
        k1, k2 = jax.random.split(k)
        x = quadjax.hover_state((0.5, -1.0, 2.0)) + jax.random.normal(k1, (13,))
        x = x.at[3:7].set(x[3:7] / jnp.linalg.norm(x[3:7]))
        u = quadjax.hover_thrust(params) * (1 + 0.3 * jax.random.normal(k2, (4,)))
        fx, fu = structured(x, u)
        fx_ref, fu_ref = plain(x, u)
        np.testing.assert_allclose(np.asarray(fx), np.asarray(fx_ref), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(np.asarray(fu), np.asarray(fu_ref), rtol=1e-12, atol=1e-13)


# ------------------------------------------------------------------------------------------------
# (h) converged means converged: tilted, spinning starts with the default budget
# ------------------------------------------------------------------------------------------------
#: Random attitudes with 2 rad/s body rates, 2 m / 5 m from the reference (the slowest of 8 and of
#: 128 random draws: 88 and 175 Gauss-Newton iterations; IPOPT's exact Hessian needs 22-23).
SPINNING_STARTS = {
    "88_iterations": [0.836236, 0.485454, 0.164315, -0.19505, 0.960643, 1.291551, 1.187039],
    "175_iterations": [0.463586, -0.876419, -0.114162, 0.062806, 1.493806, 1.317153, 0.183449],
}


def _spinning(name):
    q_w = np.asarray(SPINNING_STARTS[name])
    return np.concatenate(
        [[2.0, 0.0, 5.0], q_w[:4] / np.linalg.norm(q_w[:4]), np.zeros(3), q_w[4:]]
    )


@pytest.mark.parametrize("name", list(SPINNING_STARTS))
def test_default_budget_reaches_ipopt_on_spinning_starts(name):
    ref = _ipopt_module()
    x0 = _spinning(name)
    _, xref, weights, params, kw = instance("far", 100)
    sol = _solve(x0, xref, weights, params, CONFIG_100)
    assert sol.result == RESULTS.successful, sol.result
    ip = ref.solve_ipopt(x0, xref, ts=TS_VALUE, **kw)
    assert ip["success"], ip["status"]
    rel = abs(float(sol.cost) - ip["cost"]) / ip["cost"]
    assert rel <= COST_RTOL and float(sol.cost) <= ip["cost"] * (1 + NOT_WORSE_RTOL), rel


def test_a_short_budget_is_reported_as_such():
    x0 = _spinning("175_iterations")
    _, xref, weights, params, _ = instance("far", 100)
    sol = _solve(x0, xref, weights, params, SolverConfig(horizon=100, max_iters=60))
    assert sol.result == RESULTS.max_steps_reached
    assert int(sol.stats.iterations) == 60


def test_state_error_is_the_literal_slices_to_the_bit():
    """The layout's blocks give the error the literal indices gave (a 13- and a 17-state)."""
    from quadjax.rotations import identity_deviation

    def literal(x, xref):  # the code before the layout
        return jnp.concatenate([x[0:3] - xref[0:3], identity_deviation(x[3:7], xref[3:7]),
                                x[7:10] - xref[7:10], x[10:13] - xref[10:13], x[13:] - xref[13:]])

    for n in (13, 17):
        x, xref = jax.random.normal(jax.random.PRNGKey(n), (2, n))
        got = jax.jit(quadjax.ocp.state_error)(x, xref)
        np.testing.assert_array_equal(got, jax.jit(literal)(x, xref))
