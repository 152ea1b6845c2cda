#!/usr/bin/env python
"""Per-call cost of ``quadjax.solve_ocp`` (validation, kernel choice, jit dispatch) and the cost of
the converged solve's iteration budget. Run it in two checkouts to compare versions:

    python benchmarks/bench_dispatch.py                 # this checkout
    PYTHONPATH=/path/to/other python benchmarks/bench_dispatch.py

Prints medians: the asynchronous dispatch of a warm-started RTI call (N = 25, 2,000 calls), the
same call blocked, and the converged landing solve (N = 100) with budgets of 60 and 250 iterations.
"""

import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402


def median_us(f, n):
    for _ in range(50):
        f()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        t.append(time.perf_counter() - t0)
    return 1e6 * float(np.median(t))


def instance(N):
    params = qj.crazyflie()
    q = jnp.asarray(qj.nmpc.TABLE_5_2_Q_FAR)
    weights = qj.CostWeights(q, jnp.full(4, 1000.0), q, jnp.full(4, qj.hover_thrust(params)))
    x0 = qj.hover_state((2.0, 0.0, 5.0))
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (N + 1, 1))
    return x0, xref, weights, params, jnp.asarray(0.01)


def main():
    args = instance(25)
    cfg = qj.SolverConfig(horizon=25, mode="rti")
    u = qj.solve_ocp(*args, cfg).u
    print(
        f"solve_ocp RTI N = 25, dispatch: {median_us(lambda: qj.solve_ocp(*args, cfg, u_init=u), 2000):.0f} us"
    )
    blocked = lambda: jax.block_until_ready(qj.solve_ocp(*args, cfg, u_init=u))
    print(f"solve_ocp RTI N = 25, blocked: {median_us(blocked, 2000):.0f} us")
    args = instance(100)
    for budget in (60, 250):
        cfg = qj.SolverConfig(horizon=100, max_iters=budget)
        solve = lambda c=cfg: jax.block_until_ready(qj.solve_ocp(*args, c))
        print(f"converged solve N = 100, max_iters = {budget}: {median_us(solve, 30) / 1e3:.2f} ms")


if __name__ == "__main__":
    main()
