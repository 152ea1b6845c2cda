"""A loop of the jitted batched RTI for a profiler (not a timing benchmark).

``python benchmarks/profile_rti.py SECONDS [--batch 64]`` runs the B-lane warm-started landing RTI
of ``bench_rti.py`` (N = 100, one iteration, float64) for SECONDS and prints the mean time per
batch. Under ``perf record -D 9000 -F 2000 -g python benchmarks/profile_rti.py 14`` the samples
after the first 9 s (compile and warm-up) are the kernels' steady state
(``perf report --no-children --sort symbol -g none``).
"""

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402

import quadjax as qj  # noqa: E402
from benchmarks.harness import HORIZON, landing_instance  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("seconds", type=float)
    ap.add_argument("--batch", type=int, default=64)
    args = ap.parse_args(argv)
    params, ts, x0, xref, weights = landing_instance(jnp.float64)
    cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1)
    conv = qj.solve_ocp(x0, xref, weights, params, ts, qj.SolverConfig(horizon=HORIZON))
    x1, u1 = conv.x[1], qj.shift_guess(conv.u)
    B = args.batch
    noise = 0.05 * jax.random.normal(jax.random.PRNGKey(0), (B, 3))
    xs = jnp.tile(x1, (B, 1)).at[:, :3].add(noise)
    us = jnp.tile(u1, (B, 1, 1))
    batch = jax.jit(jax.vmap(lambda x, u: qj.solve_ocp(x, xref, weights, params, ts, cfg, u).u))
    jax.block_until_ready(batch(xs, us))
    t, n = time.perf_counter(), 0
    while time.perf_counter() - t < args.seconds:
        jax.block_until_ready(batch(xs, us))
        n += 1
    print(f"{n} batches of {B}, {(time.perf_counter() - t) / n * 1e3:.3f} ms each")


if __name__ == "__main__":
    main()
