#!/usr/bin/env python
"""Batched RTI throughput per Jacobian layout and block size, and its estimated FLOP rate against a
measured matmul peak, in float64 and/or float32.

    python benchmarks/bench_batch.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE]

Section 3 of ``bench_solver.py``: ``jax.jit(jax.vmap(solve_ocp))`` (so its B = 1 row is a
plain-jit single solve) or, in blocks, ``jax.jit(quadjax.parallel.vmap_chunked(solve_ocp,
chunk))``, one RTI (rti_iters = 1) from the closed loop's warm start (``harness.Warm``) with the
start positions perturbed, B = 1, 64, 1024 (``--quick``: 1, 64), ``linearize`` = stages (one
vmap, 16- and 64-lane blocks), sweep, scan; the single ``solve_ocp`` RTI of section 2 as the
reference of the speedups; and section 5's row for the largest batch's first call. Each precision
runs in a child process (``harness.main``).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling harness
import bench_rti_single  # noqa: E402
import harness as h  # noqa: E402

FLOP_PER_INSTANCE_ITER = 3.3e6  # estimate (per RTI iteration, N = 100), given, not measured
MATMUL_N = 2048
BATCH_NOISE = 0.05  # m, std of the position perturbation of the batched x0s
CHUNKS = (16, 64)  # lanes per block of quadjax.parallel.vmap_chunked in the batch section


def bench_batch(precision, dtype, plan, warm: h.Warm, rti_rows):
    """3. Batch RTI throughput, ``jax.jit(jax.vmap(solve_ocp))`` per Jacobian layout and block size.

    The fastest layout at the largest B is the last row (the throughput and FLOP-rate figure)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj
    from quadjax.parallel import vmap_chunked

    def batched_for(linearize, chunk):
        cfg = qj.SolverConfig(horizon=h.HORIZON, mode="rti", rti_iters=1, linearize=linearize)
        solve = vmap_chunked(
            lambda x, u: qj.solve_ocp(x, warm.xref, warm.weights, warm.params, warm.ts, cfg, u),
            chunk,
        )
        return jax.jit(lambda X, u: solve(X, jnp.broadcast_to(u, (X.shape[0], *u.shape))))

    # (linearize, chunk): all-stage Jacobians as one vmap, or CHUNKS lanes at a time
    # (quadjax.parallel.vmap_chunked); Jacobians inside the jax sweep; stage by stage in a scan
    layouts = [("stages", 0), *(("stages", c) for c in CHUNKS), ("sweep", 0), ("scan", 0)]
    batched_by = {lay: batched_for(*lay) for lay in layouts}
    batch = []
    # every B with the all-stages Jacobians; B >= 16 also the other layouts; chunks below B only
    plan_rows = [(B, lay) for B in plan["batch_sizes"] for lay in layouts]
    plan_rows = [
        (B, lay) for B, lay in plan_rows if lay == ("stages", 0) or (B >= 16 and lay[1] < B)
    ]
    for B, lay in plan_rows:
        lin, chunk = lay
        rng = np.random.default_rng(B)
        X = np.tile(np.asarray(warm.x0, np.float64), (B, 1))
        X[:, :3] += BATCH_NOISE * rng.standard_normal((B, 3))
        X = jnp.asarray(X, dtype)
        f = lambda X=X, lay=lay: batched_by[lay](X, warm.u_guess)
        t_first, _ = h.timed(f)
        ts, sol = h.repeat(f, plan["batch_reps"])
        med = statistics.median(ts)
        n_ok = int(np.sum(np.asarray(sol.result == qj.RESULTS.successful)))
        row = {
            "B": B,
            "linearize": lin,
            "chunk": chunk,
            "first_call_s": t_first,
            **h.stats(ts),
            "solves_per_s": B / med,
            "per_instance_s": med / B,
            "n_successful": n_ok,
            "n_finite_cost": int(np.sum(np.isfinite(np.asarray(sol.cost)))),
        }
        h.log(
            f"{precision} batch B={B} {lin} chunk={chunk}: {med * 1e3:.2f} ms/call, "
            f"{B / med:.1f} solves/s"
        )
        batch.append(row)
    # the largest B, in its fastest layout, is the throughput (and FLOP-rate) figure
    biggest = max(r["B"] for r in batch)
    best_big = min((r for r in batch if r["B"] == biggest), key=lambda r: r["median_s"])
    batch.remove(best_big)
    batch.append(best_big)
    b1 = batch[0]["median_s"] if batch[0]["B"] == 1 else None
    for row in batch:
        row["speedup_vs_B1_sequential"] = (b1 * row["B"] / row["median_s"]) if b1 else None
        row["speedup_vs_single_solve_ocp"] = rti_rows[0]["median_s"] * row["B"] / row["median_s"]
    return batch


def bench_flops(precision, dtype, plan, big):
    """3. The estimated FLOP rate of the batch row ``big`` against a measured matmul peak."""
    import jax
    import jax.numpy as jnp

    # machine peak: square matmul in this precision's dtype
    n = MATMUL_N
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), dtype)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), dtype)
    mm = jax.jit(jnp.dot)
    jax.block_until_ready(mm(a, b))
    ts, _ = h.repeat(lambda: mm(a, b), plan["matmul_reps"])
    peak = 2.0 * n**3 / statistics.median(ts)
    achieved = FLOP_PER_INSTANCE_ITER * big["B"] * 1 / big["median_s"]
    h.log(
        f"{precision} flops: achieved ~{achieved / 1e9:.2f} GFLOP/s, matmul peak {peak / 1e9:.1f} GFLOP/s"
    )
    return {
        "B": big["B"],
        "flop_per_instance_iter_estimate": FLOP_PER_INSTANCE_ITER,
        "achieved_flops_estimate": achieved,
        "matmul_n": n,
        "matmul_dtype": str(a.dtype),
        "matmul": h.stats(ts),
        "peak_flops_measured": peak,
        "fraction_of_peak": achieved / peak,
    }


def compile_batch(batch) -> dict:
    """5. The largest batch's first call (its warm-up call)."""
    big = batch[-1]
    return h.first_call_row(
        f"jit(vmap) RTI, B={big['B']}", big["first_call_s"], big["median_s"], "warm-up call"
    )


def run_precision(precision: str, quick: bool) -> dict:
    """Section 3 (with the single RTI it is compared with) in ``precision``, in this process."""
    plan, dtype, out = h.start_precision(precision, quick)
    warm = h.converged_warm_start(dtype)
    out["rti"] = bench_rti_single.bench_rti(precision, plan, warm, {})
    out["batch"] = bench_batch(precision, dtype, plan, warm, out["rti"])
    out["flops"] = bench_flops(precision, dtype, plan, out["batch"][-1])
    out["compile"] = [compile_batch(out["batch"])]
    return h.finish_precision(out)


def section(results: list) -> list:
    """Section 3 of the report: the batch table and the FLOP-rate table."""
    rows = []
    for res in results:
        for row in res["batch"]:
            rows.append(
                [
                    res["precision"],
                    row["B"],
                    row.get("linearize", "stages")
                    + (f", {row['chunk']}-lane blocks" if row.get("chunk") else ""),
                    h.ms(row["median_s"]),
                    f"{row['solves_per_s']:.1f}",
                    f"{row['per_instance_s'] * 1e6:.0f}",
                    h.g(row["speedup_vs_B1_sequential"], ".2f"),
                    h.g(row["speedup_vs_single_solve_ocp"], ".2f"),
                    f"{row['n_successful']}/{row['B']}",
                ]
            )
    parts = [
        "## 3. Batch throughput: jax.jit(jax.vmap(solve_ocp)) or, with blocks, "
        "jax.jit(quadjax.parallel.vmap_chunked(solve_ocp, chunk)); RTI rti_iters=1, perturbed x0",
        "",
        h.table(
            [
                "precision",
                "B",
                "linearize",
                "ms / call",
                "RTI solves / s",
                "us / instance",
                "speedup vs B x (B=1 call)",
                "speedup vs B x (single solve_ocp)",
                "successful",
            ],
            rows,
        ),
        "",
    ]
    rows = [
        [
            res["precision"],
            res["flops"]["B"],
            f"{res['flops']['achieved_flops_estimate'] / 1e9:.3g}",
            f"{res['flops']['peak_flops_measured'] / 1e9:.3g} ({res['flops']['matmul_dtype']})",
            f"{res['flops']['fraction_of_peak'] * 100:.2g} %",
        ]
        for res in results
    ]
    parts += [
        h.table(
            [
                "precision",
                "B",
                "achieved GFLOP/s (ESTIMATE: 3.3 MFLOP / instance-iteration)",
                f"measured peak GFLOP/s ({MATMUL_N}^2 jnp.dot, 2n^3/t)",
                "fraction of peak",
            ],
            rows,
        ),
        "",
        "The achieved rate is an estimate from the assumed 3.3 MFLOP per instance-iteration, "
        "not a counted number; the peak is measured in the row's dtype (float64 for float64).",
        "",
    ]
    return parts


def render(results: list) -> str:
    if not results:
        return "# quadjax batched RTI\n\n(no results)\n"
    parts = h.header("# quadjax batched RTI", results)
    return "\n".join(parts + section(results) + h.compile_section(results))


def main(argv=None) -> int:
    return h.main(argv, __file__, __doc__.split("\n\n")[0], run_precision, render)


if __name__ == "__main__":
    sys.exit(main())
