"""The fused Gauss-Newton iteration against the split one, bit for bit (not a timing).

``python benchmarks/check_fused.py [--duration 10] [--no-closed-loop]``

* the warm-started landing RTI of ``bench_solver.py`` (N = 100, three iterations): whether ``u``,
  ``x`` and ``K`` of ``SolverConfig(iteration="fused")`` and ``"split"`` are equal to the bit, and
  how far apart their costs are (the order of the cost's sums differs);
* the chapter-5 scenarios of ``quadjax reproduce`` as one ``simulate_batch`` each way
  (``--duration`` seconds, 10 as ``reproduce``): how many trajectory arrays differ.
"""

from __future__ import annotations

import argparse
import dataclasses
import time


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=10.0, help="closed-loop seconds")
    ap.add_argument("--no-closed-loop", action="store_true", help="only the landing RTI")
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj
    from benchmarks.harness import converged_warm_start
    from quadjax import ocp
    from quadjax.scenarios import scenarios as chapter5

    w = converged_warm_start(jnp.float64)
    sols = {}
    for it in ("split", "fused"):
        c = qj.SolverConfig(mode="rti", rti_iters=3, iteration=it).resolve()
        sols[it] = ocp.solve_core(w.x0, w.xref, w.weights, w.params, w.ts, c, w.u_guess)
    for name in ("u", "x", "K"):
        a, b = (np.asarray(getattr(sols[i], name)) for i in ("fused", "split"))
        print(f"landing RTI {name}: bit-identical {np.array_equal(a, b)}")
    diff = abs(float(sols["fused"].cost) - float(sols["split"].cost))
    print(f"landing RTI cost: |fused - split| = {diff:.2g} (of {float(sols['split'].cost):.6g})")
    if args.no_closed_loop:
        return

    batch = chapter5()  # every scenario, as `quadjax reproduce` runs them
    base = qj.SimConfig(steps=int(round(args.duration / 0.01)))
    out = {}
    for it in ("split", "fused"):
        config = dataclasses.replace(base, solver=dataclasses.replace(base.solver, iteration=it))
        t = time.perf_counter()
        out[it] = jax.tree.map(np.asarray, qj.simulate_batch(batch, config))
        print(f"closed loop, {it}: {time.perf_counter() - t:.0f} s (compile included)")
    leaves = [jax.tree.leaves(out[i]) for i in ("fused", "split")]
    differ = sum(not np.array_equal(a, b, equal_nan=True) for a, b in zip(*leaves, strict=True))
    print(f"closed loop: {differ} of {len(leaves[0])} trajectory arrays differ")


if __name__ == "__main__":
    main()
