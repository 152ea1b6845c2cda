#!/usr/bin/env python
"""One real-time iteration of a single instance: latency (rti_iters = 1, 2) and its growth with the
horizon N, in float64 and/or float32.

    python benchmarks/bench_rti_single.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE]

Sections 2 and 4 of ``bench_solver.py``: ``quadjax.solve_ocp`` in RTI mode (argument validation
and ``eqx.filter_jit`` dispatch included) from the warm start of a closed loop (``harness.Warm``:
the converged solution shifted, the state one step later), then N = 25 ... 200 (the warm start
cut or padded with its last input); and section 5's row for one RTI (first call with a fresh
config, or with ``--quick`` the warm-up call). Each precision runs in a child process
(``harness.main``).
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling harness
import harness as h  # noqa: E402


def bench_rti(precision, plan, warm: h.Warm, first_call):
    """2. Single-instance RTI latency, rti_iters = 1 and 2, from the warm start."""
    import quadjax as qj

    rows = []
    for iters in (1, 2):
        f = h.rti_call(warm, qj.SolverConfig(horizon=h.HORIZON, mode="rti", rti_iters=iters))
        t_first, _ = h.timed(f)
        if iters == 1:
            first_call["rti"] = t_first
        ts, sol = h.repeat(f, plan["rti_calls"])
        row = {
            "rti_iters": iters,
            "first_call_s": t_first,
            **h.stats(ts),
            "iterations": int(sol.stats.iterations),
            "result": h.result_name(sol),
            "cost": float(sol.cost),
        }
        h.log(
            f"{precision} rti iters={iters}: {row['median_s'] * 1e3:.3f} ms (min {row['min_s'] * 1e3:.3f})"
        )
        rows.append(row)
    return rows


def bench_horizon(precision, dtype, plan, warm: h.Warm):
    """4. RTI time vs horizon N (the warm start cut or padded with its last input)."""
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj

    rows = []
    u_np = np.asarray(warm.u_guess)
    for Nh in plan["horizons"]:
        cfg = qj.SolverConfig(horizon=Nh, mode="rti", rti_iters=1)
        uh = (
            u_np[:Nh]
            if Nh <= h.HORIZON
            else np.concatenate([u_np, np.repeat(u_np[-1:], Nh - h.HORIZON, 0)])
        )
        uh = jnp.asarray(uh, dtype)
        xr = h.landing_instance(dtype, horizon=Nh)[3]
        f = h.rti_call(warm, cfg, xr, uh)
        t_first, _ = h.timed(f)
        ts, _ = h.repeat(f, plan["horizon_calls"])
        rows.append({"N": Nh, "first_call_s": t_first, **h.stats(ts)})
        h.log(f"{precision} horizon N={Nh}: {statistics.median(ts) * 1e3:.3f} ms")
    base = rows[0]
    for row in rows:
        row["ratio_to_first"] = row["median_s"] / base["median_s"]
        row["ratio_over_N_ratio"] = row["ratio_to_first"] / (row["N"] / base["N"])
    return rows


def compile_rti(precision, plan, warm: h.Warm, first_call, rti) -> dict:
    """5. One RTI's first call: a fresh config, or (``--quick``) the warm-up call."""
    import quadjax as qj

    if plan["fresh_compile"]:
        cfg = qj.SolverConfig(horizon=h.HORIZON, mode="rti", rti_iters=1, rtol=h.FRESH_RTOL)
        return h.fresh_compile_row(precision, "rti", h.rti_call(warm, cfg), plan)
    return h.first_call_row(
        "rti", first_call["rti"], rti[0]["median_s"], "warm-up call (first in process)"
    )


def run_precision(precision: str, quick: bool) -> dict:
    """Sections 2 and 4 and one RTI's compile row in ``precision``, in this process."""
    plan, dtype, out = h.start_precision(precision, quick)
    warm = h.converged_warm_start(dtype)
    first_call = {}
    out["rti"] = bench_rti(precision, plan, warm, first_call)
    out["horizon"] = bench_horizon(precision, dtype, plan, warm)
    out["compile"] = [compile_rti(precision, plan, warm, first_call, out["rti"])]
    return h.finish_precision(out)


def rti_section(results: list) -> list:
    """Section 2 of the report."""
    rows = [
        [
            res["precision"],
            row["rti_iters"],
            h.ms(row["median_s"]),
            h.ms(row["min_s"]),
            row["n"],
            row["iterations"],
            row["result"],
            f"{row['cost']:.8g}",
        ]
        for res in results
        for row in res["rti"]
    ]
    return [
        "## 2. Real-time iteration, single instance (solve_ocp, N=100, warm start)",
        "",
        h.table(
            [
                "precision",
                "rti_iters",
                "median ms",
                "min ms",
                "calls",
                "iterations done",
                "result",
                "cost",
            ],
            rows,
        ),
        "",
    ]


def horizon_section(results: list) -> list:
    """Section 4 of the report."""
    rows = [
        [
            res["precision"],
            row["N"],
            h.ms(row["median_s"]),
            h.ms(row["min_s"]),
            h.g(row["ratio_to_first"], ".2f"),
            h.g(row["ratio_over_N_ratio"], ".2f"),
        ]
        for res in results
        for row in res["horizon"]
    ]
    return [
        "## 4. RTI time vs horizon (solve_ocp, rti_iters=1)",
        "",
        h.table(
            ["precision", "N", "median ms", "min ms", "ratio to first N", "ratio / (N / N_first)"],
            rows,
        ),
        "",
        "ratio / (N / N_first) = 1 means linear; < 1 means fixed per-call overhead.",
        "",
    ]


def render(results: list) -> str:
    if not results:
        return "# quadjax single-instance RTI\n\n(no results)\n"
    parts = h.header("# quadjax single-instance RTI", results)
    parts += rti_section(results) + horizon_section(results) + h.compile_section(results)
    return "\n".join(parts)


def main(argv=None) -> int:
    return h.main(argv, __file__, __doc__.split("\n\n")[0], run_precision, render)


if __name__ == "__main__":
    sys.exit(main())
