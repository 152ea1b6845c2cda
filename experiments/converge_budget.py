"""How many Gauss-Newton iterations a converged solve needs from tilted, spinning starts.

Random attitudes (uniform unit quaternions) with 2 rad/s body rates in random directions, 5 m
from the target (the landing OCP of Table 5.3, N = 100, R = 1 on the deviation from hover):

    python experiments/converge_budget.py --samples 128 --seed 2     # ~2 min on 2 cores

Prints the iteration count's median, 90th percentile and maximum, and how many solves reported
``max_steps_reached`` with the default budget (``SolverConfig().max_iters``).
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--rates", type=float, default=2.0, help="body-rate norm (rad/s)")
    a = ap.parse_args(argv)
    N = 100
    params = qj.crazyflie()
    q = jnp.asarray(qj.nmpc.TABLE_5_2_Q_FAR)
    weights = qj.CostWeights(q, jnp.ones(4), 10 * q, jnp.full(4, qj.hover_thrust(params)))
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.05)), (N + 1, 1))
    config = qj.SolverConfig(horizon=N)
    rng = np.random.default_rng(a.seed)
    iters, unfinished = [], 0
    for _ in range(a.samples):
        quat = rng.normal(size=4)
        w = rng.normal(size=3)
        x0 = np.concatenate(
            [
                [2.0, 0.0, 5.0],
                quat / np.linalg.norm(quat),
                np.zeros(3),
                a.rates * w / np.linalg.norm(w),
            ]
        )
        sol = qj.solve_ocp(jnp.asarray(x0), xref, weights, params, 0.01, config)
        iters.append(int(sol.stats.iterations))
        unfinished += sol.result != qj.RESULTS.successful
    iters = np.asarray(iters)
    print(
        f"{a.samples} starts, budget {config.max_iters}: iterations median {np.median(iters):.0f}, "
        f"90 % {np.percentile(iters, 90):.0f}, max {iters.max()}; not successful: {unfinished}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
