"""The computations of ``test_kernels_built_for_another_cpu_give_the_same_bits``, run in this
process's build of the kernels; ``python tests/_cross_build.py OUT.npz`` saves them (``--sweep``: the sweep only; the test runs
it with ``QUADJAX_NATIVE_MARCH`` and its own ``QUADJAX_NATIVE_CACHE``)."""

import sys

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.mpc import native  # noqa: E402


def outputs(solves: bool = True) -> dict:
    """A batched sweep (blocks and lanes; float64 and float32) and, with ``solves``, a converged
    landing solve (the fused iteration of the stock kernels) and a vmapped RTI with a binding
    thrust box."""
    out = {}
    key = jax.random.PRNGKey(3)
    for dt in (jnp.float64, jnp.float32):
        k = jax.random.split(key, 9)
        n, m, N = 13, 4, 20
        A = jnp.eye(n)[None, None] + 0.05 * jax.random.normal(k[0], (9, N, n, n))
        F = jnp.concatenate([A, 0.1 * jax.random.normal(k[1], (9, N, n, m))], axis=3)
        R = jax.random.normal(k[2], (9, N, n + m, n + m))
        lzz = jnp.einsum("bkij,bkil->bkjl", R, R) + 0.1 * jnp.eye(n + m)[None, None]
        lz = 3.0 * jax.random.normal(k[3], (9, N, n + m))
        us = jax.random.uniform(k[4], (9, N, m))
        B = jax.random.normal(k[6], (9, n, n))
        args = (F, lz, lzz, us, jnp.zeros((9, N, m)), jnp.ones((9, N, m)),
                jax.random.normal(k[5], (9, n)), B @ jnp.swapaxes(B, 1, 2), jnp.full(9, 1e-3))
        args = [jnp.asarray(a, dt) for a in args]
        for blocks in (False, True):
            res = jax.jit(jax.vmap(lambda *a, b=blocks: native.riccati_sweep(*a, blocks=b)))(*args)
            for i, leaf in enumerate(jax.tree.leaves(res)):
                out[f"sweep_{jnp.dtype(dt).name}_{blocks}_{i}"] = np.asarray(leaf)
    if not solves:
        return out
    params = qj.crazyflie(t_max=0.12)
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (41, 1))
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7])
    w = qj.CostWeights(q, jnp.ones(4), q, jnp.full(4, float(qj.hover_thrust(params))))
    x0 = qj.hover_state((2.0, 0.0, 5.0))
    sol = qj.solve_ocp(x0, xref, w, params, 0.01, qj.SolverConfig(horizon=40))
    out["solve_u"], out["solve_cost"] = np.asarray(sol.u), np.asarray(sol.cost)
    x0s = jax.vmap(qj.hover_state)(jnp.asarray([[2.0, 0.0, 5.0]]) + jax.random.normal(key, (5, 3)))
    cfg = qj.SolverConfig(horizon=40, mode="rti", rti_iters=3)
    out["rti_u"] = np.asarray(jax.jit(jax.vmap(
        lambda x: qj.solve_ocp(x, xref, w, params, 0.01, cfg).u))(x0s))
    return out


if __name__ == "__main__":
    native.RICCATI.require("the cross-build check")
    np.savez(sys.argv[1], **outputs(solves=sys.argv[2:] != ["--sweep"]))
