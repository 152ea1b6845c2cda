"""The quadrotor's native RK4 kernels (``quadrotor.cc``) against the JAX model they duplicate."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import native_model as nm
from quadjax.integrate import rollout
from quadjax.mpc import native

pytestmark = pytest.mark.skipif(
    not native.available(), reason=f"native kernels unavailable: {native.unavailable_reason()}"
)


def _states(key, N, spin=1.0):
    """Tilted, moving, spinning unit-quaternion states and thrusts around hover."""
    k = jax.random.split(key, 3)
    xs = jax.random.normal(k[0], (N, 13))
    xs = xs.at[:, 3:7].set(xs[:, 3:7] / jnp.linalg.norm(xs[:, 3:7], axis=1, keepdims=True))
    xs = xs.at[:, 10:].multiply(spin)
    us = 0.08 + 0.05 * jax.random.normal(k[1], (N, 4))
    return xs, us


def _policy(key, N):
    k = jax.random.split(key, 2)
    ks = 0.02 * jax.random.normal(k[0], (N, 4))
    Ks = 0.05 * jax.random.normal(k[1], (N, 4, 13))
    return ks, Ks, jnp.zeros((N, 4)), jnp.full((N, 4), 0.12)


ARGS = (qj.crazyflie(), jnp.asarray(0.01))


@pytest.mark.parametrize("spin", [0.0, 1.0, 20.0])
def test_jacobians_equal_jacfwd_of_the_model(spin):
    xs, us = _states(jax.random.PRNGKey(0), 9, spin)
    F = nm.stage_jacobians(xs, us, ARGS)
    fx, fu = jax.jit(jax.vmap(jax.jacfwd(lambda x, u: qj.rk4_step(x, u, *ARGS),
                                         argnums=(0, 1))))(xs, us)
    ref = jnp.concatenate([fx, fu], axis=2)
    chex.assert_trees_all_close(F, ref, rtol=1e-12, atol=1e-12 * float(jnp.max(jnp.abs(ref))))


def test_rollout_equals_the_model_and_the_policy_reference():
    N = 40
    xs, us = _states(jax.random.PRNGKey(1), N)
    x0 = xs[0]
    # no feedback, alpha = 0: the plain open-loop rollout of integrate.rollout
    zeros = jnp.zeros((N, 4))
    xn, un = nm.policy_rollout(
        jnp.broadcast_to(x0, (N + 1, 13)),
        us,
        zeros,
        jnp.zeros((N, 4, 13)),
        -1.0 + zeros,
        1.0 + zeros,
        0.0,
        ARGS,
    )
    chex.assert_trees_all_close(xn, rollout(x0, us, *ARGS), rtol=1e-12, atol=1e-13)
    chex.assert_trees_all_close(un, us, atol=0.0)
    # feedback and step with the box active on some stages
    xb = rollout(x0, us, *ARGS)
    pol = _policy(jax.random.PRNGKey(2), N)
    out = nm.policy_rollout(xb, us, *pol, 0.5, ARGS)
    ref = nm.policy_rollout_reference(xb, us, *pol, 0.5, ARGS)
    lo, hi = pol[2], pol[3]
    assert int(jnp.sum((ref[1] <= lo) | (ref[1] >= hi))) > 0
    chex.assert_trees_all_close(out, ref, rtol=1e-11, atol=1e-12)


@pytest.mark.slow  # ~33 s: the default tier holds the threaded batches and the Jacobians
def test_vmap_over_params_lane_by_lane_and_float32():
    xs, us = _states(jax.random.PRNGKey(3), 6)
    masses = jnp.array([0.028, 0.056, 0.04])
    params = jax.vmap(lambda m: qj.crazyflie(mass=m))(masses)
    ts = jnp.array([0.01, 0.02, 0.005])
    F = jax.jit(jax.vmap(lambda p, t: nm.stage_jacobians(xs, us, (p, t))))(params, ts)
    for i in range(3):
        p_i = jax.tree.map(lambda a, i=i: a[i], params)
        ref = nm.stage_jacobians_reference(xs, us, (p_i, ts[i]))
        chex.assert_trees_all_close(F[i], ref, rtol=1e-12, atol=1e-11)
    # nested vmap: two batch axes flatten into the kernel's one
    nested = jax.vmap(jax.vmap(lambda x: nm.stage_jacobians(x, us, ARGS)))(
        jnp.stack([xs[None]] * 2)
    )
    chex.assert_shape(nested, (2, 1, 6, 13, 17))
    # float32 kernel against the float64 reference
    F32 = nm.stage_jacobians(xs.astype(jnp.float32), us.astype(jnp.float32), ARGS)
    assert F32.dtype == jnp.float32
    ref = nm.stage_jacobians_reference(xs, us, ARGS)
    chex.assert_trees_all_close(F32, ref, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(ref))))


@pytest.mark.slow
def test_derivatives_are_the_reference_derivatives():
    """Forward mode equals the reference's; ``<grad, t>`` of a scalar equals that JVP (reverse mode
    through the custom JVP), for the Jacobians and for the rollout, parameters included."""
    N = 5
    xs, us = _states(jax.random.PRNGKey(4), N)
    ks, Ks, lo, hi = _policy(jax.random.PRNGKey(5), N)
    xb = jnp.concatenate([xs, xs[-1:]])

    def jac_loss(f):
        return lambda xs, us, mass: jnp.sum(f(xs, us, (qj.crazyflie(mass=mass), ARGS[1])) ** 2)

    def roll_loss(f):
        def loss(xs, us, mass):
            x, u = f(xs, us, ks, Ks, lo, hi, 0.7, (qj.crazyflie(mass=mass), ARGS[1]))
            return jnp.sum(x**2) + jnp.sum(jnp.sin(u))

        return loss

    primals = (xs, us, jnp.asarray(0.03))
    k = jax.random.split(jax.random.PRNGKey(6), 2)
    tangents = (
        jax.random.normal(k[0], (N, 13)),
        jax.random.normal(k[1], (N, 4)),
        jnp.asarray(0.01),
    )
    for loss, ref_loss, pr, tg in (
        (jac_loss(nm.stage_jacobians), jac_loss(nm.stage_jacobians_reference), primals, tangents),
        (
            roll_loss(nm.policy_rollout),
            roll_loss(nm.policy_rollout_reference),
            (xb, *primals[1:]),
            (jnp.concatenate([tangents[0], tangents[0][-1:]]), *tangents[1:]),
        ),
    ):
        # jitted: eager op-by-op differentiation of RK4 stages costs more than compiling them
        _, d_nat = jax.jit(lambda p, t, f=loss: jax.jvp(f, p, t))(pr, tg)
        _, d_ref = jax.jit(lambda p, t, f=ref_loss: jax.jvp(f, p, t))(pr, tg)
        g = jax.jit(jax.grad(loss, argnums=(0, 1, 2)))(*pr)
        d_rev = sum(jnp.sum(gi * ti) for gi, ti in zip(g, tg, strict=True))
        np.testing.assert_allclose(d_nat, d_ref, rtol=1e-10)
        np.testing.assert_allclose(d_rev, d_ref, rtol=1e-9)


@pytest.mark.slow
def test_solver_with_native_integrator_equals_jax():
    """Converged solves from a tilted, spinning start with ``t_min = 0``: native kernels (both
    layouts) and the JAX model reach the same optimum; a gradient through the solve matches."""
    params = qj.crazyflie(t_min=0.0)
    x0 = qj.hover_state((1.0, -0.5, 2.0)).at[3:7].set(jnp.array([0.96, 0.2, -0.1, 0.15]) / 0.9937)
    x0 = x0.at[3:7].set(x0[3:7] / jnp.linalg.norm(x0[3:7])).at[10:].set(jnp.array([2.0, -1.0, 3.0]))
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (31, 1))
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7])
    w = qj.CostWeights(q, jnp.ones(4), q, jnp.full(4, float(qj.hover_thrust(params))))
    sols = {
        (integ, lin): qj.solve_ocp(
            x0,
            xref,
            w,
            params,
            0.01,
            qj.SolverConfig(horizon=30, integrator=integ, linearize=lin),
        )
        for integ, lin in (("native", "stages"), ("native", "sweep"), ("jax", "stages"))
    }
    ref = sols[("jax", "stages")]
    assert ref.result == qj.RESULTS.successful
    assert np.sum(np.asarray(ref.u) <= 1e-12) >= 4  # bounds active at the optimum
    for key, sol in sols.items():
        assert sol.result == qj.RESULTS.successful, key
        np.testing.assert_allclose(sol.cost, ref.cost, rtol=1e-10)
        np.testing.assert_allclose(sol.u, ref.u, atol=1e-7)


def test_bad_input():
    with pytest.raises(ValueError, match="integrator"):
        qj.SolverConfig(integrator="fortran")
    xs, us = _states(jax.random.PRNGKey(0), 4)
    with pytest.raises(ValueError, match="us"):
        nm.stage_jacobians(xs, us[:, :3], ARGS)
    with pytest.raises(ValueError, match="Ks"):
        z = jnp.zeros((4, 4))
        nm.policy_rollout(
            jnp.concatenate([xs, xs[:1]]), us, z, jnp.zeros((4, 4, 12)), z, z + 1, 0.0, ARGS
        )


def test_the_handlers_check_their_operands_past_the_wrappers():
    """The handlers' own checks (one template for the stock and the generated kernels,
    ``model_handlers.h``): an operand of the wrong size or dtype called straight through the FFI is
    an error naming the kernel and the operand, not a read past a buffer."""
    xs, us = _states(jax.random.PRNGKey(0), 4)
    prm = nm.pack_params(qj.crazyflie(), 0.01, jnp.float64)
    out = jax.ShapeDtypeStruct((4, 13, 17), jnp.float64)
    call = jax.ffi.ffi_call("quadjax_rk4_jacobians", out, vmap_method="broadcast_all")
    np.testing.assert_array_equal(call(xs, us, prm), nm.stage_jacobians(xs, us, ARGS))
    with pytest.raises(Exception, match="quadrotor jacobians: bad size of params"):
        jax.block_until_ready(call(xs, us, prm[:18]))
    with pytest.raises(Exception, match="quadrotor jacobians: dtype of us"):
        jax.block_until_ready(call(xs, us.astype(jnp.float32), prm))
    with pytest.raises(Exception, match=r"quadrotor jacobians: xs must be \(\.\.\., N, 13\)"):
        jax.block_until_ready(call(xs[:, :12], us, prm))
    z = jnp.zeros((4, 4))
    outs = (jax.ShapeDtypeStruct((5, 13), jnp.float64), jax.ShapeDtypeStruct((4, 4), jnp.float64))
    roll = jax.ffi.ffi_call("quadjax_policy_rollout", outs, vmap_method="broadcast_all")
    with pytest.raises(Exception, match="quadrotor rollout: bad size of Ks"):
        jax.block_until_ready(roll(jnp.concatenate([xs, xs[:1]]), us, z, jnp.zeros((4, 4, 12)),
                                   z, z + 1, jnp.zeros(()), prm))


def _vmapped_cost(config):
    params = qj.crazyflie()
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (11, 1))
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7])
    w = qj.CostWeights(q, jnp.ones(4), q, jnp.full(4, float(qj.hover_thrust(params))))

    def total(x0s, mass):
        p = qj.crazyflie(mass=mass)
        sol = jax.vmap(lambda x0: qj.solve_ocp(x0, xref, w, p, 0.01, config))(x0s)
        return jnp.sum(sol.cost)

    return total


# ~50 s each; the default tier differentiates vmapped native solves in tests/test_tune.py (forward
# mode through the batched closed loop) and the kernels' own rules in the test above
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["jvp", "grad"])
def test_derivative_of_a_vmapped_solve_native_equals_jax(mode):
    """Derivatives of a batch of solves (the kernels batched inside the solver's branches and
    scans, then differentiated) equal those of the all-JAX solver."""
    x0s = jnp.stack([qj.hover_state((1.0, 0.0, 2.0)), qj.hover_state((-0.5, 0.5, 1.0))])
    primals = (x0s, jnp.asarray(0.03))
    tangents = (jnp.ones_like(x0s), jnp.asarray(0.002))
    out = {}
    for kind in ("native", "jax"):
        cfg = qj.SolverConfig(horizon=10, max_iters=6, integrator=kind, riccati=kind)
        f = _vmapped_cost(cfg)
        if mode == "jvp":
            out[kind] = jax.jit(lambda p, t, f=f: jax.jvp(f, p, t))(primals, tangents)
        else:
            out[kind] = jax.jit(jax.grad(f, argnums=(0, 1)))(*primals)
    chex.assert_trees_all_close(out["native"], out["jax"], rtol=1e-9, atol=1e-9)


@pytest.mark.slow  # ~30 s of threaded batches; the lane blocks' bit test stays in the default tier
def test_threaded_batches_equal_the_reference():
    """Batches big enough for the kernels to split them over threads (blocks of lanes and of
    stages) give every lane its own answer."""
    B, N = 8, 40
    keys = jax.random.split(jax.random.PRNGKey(9), B)
    xs, us = jax.vmap(lambda k: _states(k, N))(keys)
    F = jax.jit(jax.vmap(lambda x, u: nm.stage_jacobians(x, u, ARGS)))(xs, us)
    ref = jax.jit(jax.vmap(lambda x, u: nm.stage_jacobians_reference(x, u, ARGS)))(xs, us)
    chex.assert_trees_all_close(F, ref, rtol=1e-12, atol=1e-11)
    xb = jax.vmap(lambda x, u: rollout(x[0], u, *ARGS))(xs, us)
    pol = _policy(jax.random.PRNGKey(10), N)
    alphas = jnp.linspace(0.1, 1.0, B)
    run = lambda f: jax.jit(jax.vmap(lambda x, u, a: f(x, u, *pol, a, ARGS)))(xb, us, alphas)
    chex.assert_trees_all_close(
        run(nm.policy_rollout), run(nm.policy_rollout_reference), rtol=1e-11, atol=1e-12
    )
