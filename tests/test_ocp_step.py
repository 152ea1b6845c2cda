"""The fused Gauss-Newton iteration (``ocp_step.cc``, ``SolverConfig(iteration="fused")``) against
the same iteration from its parts (``iteration="split"``: the native Jacobian, sweep and rollout
kernels with XLA operations between them), which the rest of the suite checks against JAX.

The two differ only in the order of the cost sums. On the stock model the trajectories, inputs and
gains are the same to the bit (the kernels' arithmetic is compiled once whatever calls it:
QUADJAX_PINNED in ``mpc/ffi_parallel.h``), so only the cost is compared to round-off; a generated
model's are compared within a few hundred ulps, far below any change of a step's acceptance."""

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import ocp
from quadjax.mpc import native

pytestmark = pytest.mark.skipif(
    not native.available(), reason=f"native kernels unavailable: {native.unavailable_reason()}"
)

N = 30
TS = 0.01


def _instance(dtype=jnp.float64, r=1.0):
    params = qj.crazyflie()
    x0 = qj.hover_state((0.0, 0.0, 1.0), dtype)
    xref = jnp.tile(qj.hover_state((0.3, -0.2, 0.5), dtype), (N + 1, 1))
    q = jnp.asarray(qj.nmpc.TABLE_5_2_Q_FAR, dtype)
    u_hover = jnp.full((4,), qj.hover_thrust(params), dtype)
    weights = qj.CostWeights(q, jnp.full((4,), r, dtype), q, u_hover)
    return params, x0, xref, weights


def _config(iteration, **kw):
    return qj.SolverConfig(**{"horizon": N, "iteration": iteration, **kw})


def _solve(iteration, x0, xref, weights, params, u_init=None, dtype=jnp.float64, model=None,
           **kw):
    config = _config(iteration, **kw).resolve(model, dtype)
    assert config.iteration == iteration
    return ocp.solve_core(x0, xref, weights, params, jnp.asarray(TS, dtype), config, u_init,
                          model)


def _perturbed(key, x0, B, scale):
    """B tilted, moving, spinning starts around x0 (unit quaternions)."""
    d = scale * jax.random.normal(key, (B, 13))
    xs = x0[None] + d
    return xs.at[:, 3:7].set(xs[:, 3:7] / jnp.linalg.norm(xs[:, 3:7], axis=1, keepdims=True))


def _assert_same(a, b, rtol=1e-10, bits=True):
    """``bits``: ``u``, ``x`` and ``K`` equal to the bit (the stock model), else within ``rtol``."""
    assert np.array_equal(np.asarray(a.result._value), np.asarray(b.result._value))
    assert np.array_equal(np.asarray(a.stats.iterations), np.asarray(b.stats.iterations))
    for name in ("u", "x", "K"):
        if bits:
            assert np.array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name))), name
    for name in ("u", "x", "cost", "K"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        scale = np.max(np.abs(y)) + 1e-300
        np.testing.assert_allclose(x, y, rtol=rtol, atol=rtol * scale, err_msg=name)
    np.testing.assert_allclose(a.stats.regularization, b.stats.regularization, rtol=1e-12)


def test_auto_resolves_to_the_fused_iteration_where_the_kernels_run():
    assert qj.SolverConfig().resolve().iteration == "fused"
    assert qj.SolverConfig().resolve(qj.MotorLagModel()).iteration == "fused"
    assert qj.SolverConfig(integrator="jax").resolve().iteration == "split"
    assert qj.SolverConfig(riccati="jax").resolve().iteration == "split"
    with pytest.raises(RuntimeError, match="iteration='fused'"):
        qj.SolverConfig(iteration="fused", integrator="jax").resolve()
    with pytest.raises(ValueError, match="iteration"):
        qj.SolverConfig(iteration="yes")


@pytest.mark.parametrize("mode,iters", [pytest.param("converge", 250, marks=pytest.mark.slow),
                                        ("rti", 3)])
def test_fused_solve_equals_the_split_solve(mode, iters):
    params, x0, xref, weights = _instance()
    kw = dict(mode=mode, rti_iters=iters) if mode == "rti" else {}
    fused = _solve("fused", x0, xref, weights, params, **kw)
    split = _solve("split", x0, xref, weights, params, **kw)
    assert int(fused.result._value) == int(qj.RESULTS.successful._value)
    _assert_same(fused, split)


def test_fused_batch_equals_the_split_batch_lane_by_lane():
    """Tilted spinning starts (full steps rejected, shorter ones taken) and a thrust box that
    binds: every lane's branches as in the split iteration."""
    params, x0, xref, weights = _instance()
    params = dataclasses.replace(params, t_max=jnp.asarray(0.11))
    xs = _perturbed(jax.random.PRNGKey(3), x0, 9, 0.6)

    def run(iteration):
        solve = lambda x: _solve(iteration, x, xref, weights, params, mode="rti", rti_iters=4)
        return jax.jit(jax.vmap(solve))(xs)

    fused, split = run("fused"), run("split")
    hi = float(params.t_max)
    assert np.any(np.asarray(fused.u) >= hi - 1e-12), "the box should bind in some lane"
    assert np.any(np.asarray(fused.stats.step_history) < 1.0), "some step should be shortened"
    _assert_same(fused, split, rtol=1e-9)


@pytest.mark.slow
def test_fused_iteration_reports_a_failed_line_search_as_the_split_one():
    """A start the Gauss-Newton model cannot improve at the largest regularisation (mu_init at
    its cap): the same result code, the iterate kept."""
    params, x0, xref, weights = _instance()
    x_bad = _perturbed(jax.random.PRNGKey(5), x0, 1, 3.0)[0]
    kw = dict(mode="rti", rti_iters=2, mu_init=1e6)
    fused = _solve("fused", x_bad, xref, weights, params, **kw)
    split = _solve("split", x_bad, xref, weights, params, **kw)
    _assert_same(fused, split, rtol=1e-9)


@pytest.mark.slow  # compiling a derivative through the native kernels takes ~100 s even at N = 5
def test_gradients_through_the_fused_iteration_are_the_split_ones():
    params, x0, xref, weights = _instance()
    xref = xref[:6]  # a short horizon: the derivative's compile grows with it

    def loss(iteration):
        def f(q, x):
            w = qj.CostWeights(q, weights.r, weights.q_terminal, weights.u_ref)
            sol = _solve(iteration, x, xref, w, params, mode="rti", rti_iters=2, horizon=5)
            return jnp.sum(sol.u**2) + sol.cost

        return jax.grad(f, argnums=(0, 1))(weights.q, x0 + 0.01)

    chex.assert_trees_all_close(loss("fused"), loss("split"), rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_fused_float32_agrees_with_the_split_float32():
    params, x0, xref, weights = _instance(jnp.float32)
    f32 = _solve("fused", x0, xref, weights, params, dtype=jnp.float32, mode="rti", rti_iters=3)
    s32 = _solve("split", x0, xref, weights, params, dtype=jnp.float32, mode="rti", rti_iters=3)
    assert f32.u.dtype == jnp.float32
    for name in ("u", "x", "K"):
        assert np.array_equal(np.asarray(getattr(f32, name)), np.asarray(getattr(s32, name))), name


def test_constrained_solves_do_not_take_the_fused_iteration():
    """A constrained solve's cost has penalty terms the kernel does not know: its inner solver
    must run the split iteration, whatever the config says."""
    params, x0, xref, weights = _instance()
    cons = (qj.constraints.tilt_limit(np.deg2rad(5.0)),)
    out = {}
    for iteration in ("fused", "split"):
        config = _config(iteration, mode="rti", rti_iters=2).resolve()
        out[iteration] = qj.solve_ocp(x0, xref, weights, params, TS, config, constraints=cons)
    chex.assert_trees_all_equal(out["fused"].u, out["split"].u)


@pytest.mark.slow
def test_fused_iteration_of_a_generated_model_equals_its_split_iteration():
    """MotorLagModel (17 states, generated kernels): lagging thrusts away from their commands,
    tilted spinning starts, a binding thrust box; every lane as in the split iteration."""
    model = qj.MotorLagModel()
    params, x0, xref, weights = _instance()
    params = dataclasses.replace(params, motor_time_constant=jnp.asarray(0.03),
                                 t_max=jnp.asarray(0.11))
    u_hover = weights.u_ref
    pad = lambda x: jnp.concatenate([x, jnp.broadcast_to(u_hover, x.shape[:-1] + (4,))], -1)
    xref = pad(xref)
    q = jnp.concatenate([weights.q, jnp.zeros(4)])
    weights = qj.CostWeights(q, weights.r, q, u_hover)
    xs = pad(_perturbed(jax.random.PRNGKey(7), x0, 5, 0.5))
    xs = xs.at[:, 13:].multiply(jnp.linspace(0.2, 1.8, 5)[:, None])

    def run(iteration):
        solve = lambda x: _solve(iteration, x, xref, weights, params, mode="rti", rti_iters=3,
                                 model=model)
        return jax.jit(jax.vmap(solve))(xs)

    fused, split = run("fused"), run("split")
    assert fused.x.shape == (5, N + 1, 17)
    assert np.any(np.asarray(fused.u) >= float(params.t_max) - 1e-12), "the box should bind"
    _assert_same(fused, split, rtol=1e-9, bits=False)


@pytest.mark.parametrize("dtype", [jnp.float64, pytest.param(jnp.float32, marks=pytest.mark.slow)])
def test_fused_kernel_keeps_the_last_gains_when_the_step_is_not_finite(dtype):
    """A NaN in one stage's weights makes the sweep's gains NaN: the kernel flags the step as not
    finite and returns the gains it was given, every element (the gains are written into the
    output first and replaced)."""
    from quadjax import native_model

    params, x0, xref, weights = _instance()
    ts = jnp.asarray(TS)
    u = jnp.tile(weights.u_ref, (N, 1))
    xs = qj.QuadrotorModel().rollout(x0, u, params, ts).astype(dtype)  # the kernel's dtype
    q = jnp.tile(weights.q, (N, 1)).at[N // 2, 0].set(jnp.nan)
    K_old = jax.random.normal(jax.random.PRNGKey(1), (N, 4, 13), dtype)
    lo, hi = jnp.zeros((N, 4), dtype), jnp.full((N, 4), 0.2, dtype)
    config = _config("fused").resolve(None, dtype)
    out = native_model.ocp_step(
        xs, u, jnp.asarray(1.0, dtype), jnp.asarray(1e-6, dtype), K_old, lo, hi, (params, ts),
        xref[:N], xref[N], q, jnp.tile(weights.r, (N, 1)), u, weights.q_terminal,
        ocp._fused_options(config.solver(), dtype), config.boxqp_iters,
    )
    scalars = dict(zip(native_model.OCP_STEP_SCALARS, np.asarray(out[3]), strict=True))
    assert scalars["nonfinite"] == 1 and scalars["done"] == 1
    assert np.array_equal(np.asarray(out[2]), np.asarray(K_old))


@pytest.mark.slow  # ~60 s: the default tier holds the fused batch lane by lane
def test_fused_closed_loop_equals_the_split_closed_loop_to_the_bit():
    """20 NMPC steps of a chapter-5 scenario whose line search and ground effect take every path
    of the kernels (the rotor at 50 %, ground effect in the plant), fused and split: every array of
    the two trajectories equal to the bit. A change of how the compiler inlines one kernel's code in
    one translation unit (which decides where it fuses a product and a sum into one rounding) shows
    here within ~10 steps, where single solves agree."""
    sc = qj.scenario("rotor_nmpc_ge")
    runs = {}
    for it in ("fused", "split"):
        sim = qj.SimConfig(steps=20)
        sim = dataclasses.replace(sim, solver=dataclasses.replace(sim.solver, iteration=it))
        runs[it] = jax.tree_util.tree_leaves(qj.simulate(sc, sim))
    for a, b in zip(runs["fused"], runs["split"], strict=True):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("generated", [False, True], ids=["stock", "generated"])
def test_a_single_solve_has_the_bits_of_the_same_lane_in_a_batch(generated):
    """A single solve has its Jacobians made on another thread, block by block from the last
    stage, while the sweep reads them as they come (``ocp_step.h``, ``JacobianPipeline``); a batch
    takes them in each lane's own loop. Both give the same bits, for the stock model and for a
    generated one (Jacobians ``kW`` stages at a time, the last 5 of N = 45 one by one)."""
    n = 45
    params, x0, _, weights = _instance()
    xref = jnp.tile(qj.hover_state((0.3, -0.2, 0.5)), (n + 1, 1))
    model = None
    xs = _perturbed(jax.random.PRNGKey(11), x0, 3, 0.3)
    if generated:
        model = qj.MotorLagModel()
        params = dataclasses.replace(params, motor_time_constant=jnp.asarray(0.03))
        pad = lambda x: jnp.concatenate(
            [x, jnp.broadcast_to(weights.u_ref, x.shape[:-1] + (4,))], -1)
        xref, xs = pad(xref), pad(xs).at[:, 13:].multiply(1.3)
        q = jnp.concatenate([weights.q, jnp.zeros(4)])
        weights = qj.CostWeights(q, weights.r, q, weights.u_ref)
    config = qj.SolverConfig(horizon=n, iteration="fused", mode="rti", rti_iters=2)

    def solve(x):
        return ocp.solve_core(x, xref, weights, params, jnp.asarray(TS), config, None, model)

    batch = jax.jit(jax.vmap(solve))(xs)
    single = jax.jit(solve)(xs[1])
    for name in ("u", "x", "K"):
        a, b = np.asarray(getattr(single, name)), np.asarray(getattr(batch, name))[1]
        assert a.tobytes() == b.tobytes(), name
