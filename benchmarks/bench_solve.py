#!/usr/bin/env python
"""Converged solve vs CasADi + IPOPT: time, iterations, cost, in float64 and/or float32.

    python benchmarks/bench_solve.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE] [--skip-ipopt]

Section 1 of ``bench_solver.py``: the landing instance (``harness.landing_instance``) from the
hover guess for every r of ``R_VALUES``, through the public ``quadjax.solve_ocp`` (argument
validation and ``eqx.filter_jit`` dispatch included), against the independent CasADi/IPOPT
formulation (``quadjax.testing.ipopt``; its nlpsol build excluded); and section 5's row for the
converged solve (first call with a fresh config, or with ``--quick`` the warm-up call). Each
precision runs in a child process (``harness.main``).
"""

from __future__ import annotations

import functools
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling harness
import harness as h  # noqa: E402


def bench_converge(precision, dtype, plan, first_call):
    """1. Converged solve from the hover guess, every r of R_VALUES: ``(rows, {r: solution})``."""
    import quadjax as qj

    cfg = qj.SolverConfig(horizon=h.HORIZON)
    rows, solutions = [], {}
    for r in h.R_VALUES:
        params, ts_, x0, xref, w = h.landing_instance(dtype, r)
        f = functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg)
        t_first, sol = h.timed(f)
        first_call.setdefault("converge", t_first)
        ts, sol = h.repeat(f, plan["converge_reps"])
        solutions[r] = sol
        row = {
            "r": r,
            "first_call_s": t_first,
            **h.stats(ts),
            "iterations": int(sol.stats.iterations),
            "result": h.result_name(sol),
            "cost": float(sol.cost),
            "dtype": str(sol.u.dtype),
        }
        h.log(
            f"{precision} converge r={r}: {row['median_s'] * 1e3:.2f} ms, {row['iterations']} it, "
            f"cost {row['cost']:.10g}"
        )
        rows.append(row)
    return rows, solutions


def bench_ipopt(precision, dtype, plan, converge):
    """1. The same instances solved by the CasADi/IPOPT oracle (``quadjax.testing.ipopt``)."""
    import numpy as np

    ipopt = {"available": False}
    try:
        import casadi  # noqa: F401

        from quadjax.testing.ipopt import build_solver, solve_ipopt

        ipopt["available"] = True
    except ImportError as e:  # casadi missing
        ipopt["error"] = repr(e)
        return ipopt
    t0 = time.perf_counter()
    build_solver(h.HORIZON)
    ipopt["build_s"] = time.perf_counter() - t0
    rows = []
    for r, qrow in zip(h.R_VALUES, converge, strict=True):
        params, _, x0, xref, w = h.landing_instance(dtype, r)
        m, g = float(params.mass), float(params.gravity)
        kw = dict(
            u_ref=np.full(4, m * g / 4.0),
            t_min=float(np.min(np.asarray(params.t_min))),
            t_max=float(np.max(np.asarray(params.t_max))),
        )
        q = np.asarray(h.q_far())
        data = (np.asarray(x0, np.float64), np.asarray(xref, np.float64), q, r * np.ones(4), q, h.TS)
        res = [solve_ipopt(*data, **kw) for _ in range(plan["ipopt_reps"])]
        ts = [x["solve_time_s"] for x in res]
        c = res[-1]["cost"]
        row = {
            "r": r,
            **h.stats(ts),
            "iterations": res[-1]["iterations"],
            "status": res[-1]["status"],
            "success": res[-1]["success"],
            "cost": c,
            "rel_cost_diff": (qrow["cost"] - c) / abs(c),
            "time_ratio_ipopt_over_quadjax": statistics.median(ts) / qrow["median_s"],
        }
        h.log(
            f"{precision} ipopt r={r}: {row['median_s'] * 1e3:.1f} ms, {row['iterations']} it, "
            f"cost {c:.10g}, rel diff {row['rel_cost_diff']:.2e}"
        )
        rows.append(row)
    ipopt["rows"] = rows
    return ipopt


def compile_converge(precision, dtype, plan, first_call, converge) -> dict:
    """5. The converged solve's first call: a fresh config, or (``--quick``) the warm-up call."""
    import quadjax as qj

    if plan["fresh_compile"]:
        params, ts_, x0, xref, w = h.landing_instance(dtype)
        cfg = qj.SolverConfig(horizon=h.HORIZON, rtol=h.FRESH_RTOL)
        f = functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg, None)
        return h.fresh_compile_row(precision, "converge", f, plan)
    return h.first_call_row(
        "converge", first_call["converge"], converge[0]["median_s"], "warm-up call (first in process)"
    )


def run_precision(precision: str, quick: bool, skip_ipopt: bool = False) -> dict:
    """Section 1 and the converged solve's compile row in ``precision``, in this process."""
    plan, dtype, out = h.start_precision(precision, quick)
    first_call = {}
    out["converge"], _ = bench_converge(precision, dtype, plan, first_call)
    out["ipopt"] = (
        {"available": False} if skip_ipopt else bench_ipopt(precision, dtype, plan, out["converge"])
    )
    out["compile"] = [compile_converge(precision, dtype, plan, first_call, out["converge"])]
    return h.finish_precision(out)


def section(results: list) -> list:
    """Section 1 of the report."""
    rows = []
    for res in results:
        ip = {row["r"]: row for row in res["ipopt"].get("rows", [])}
        for row in res["converge"]:
            i = ip.get(row["r"])
            rows.append(
                [
                    res["precision"],
                    f"{row['r']:g}",
                    f"{h.ms(row['median_s'])} (n={row['n']})",
                    row["iterations"],
                    row["result"],
                    f"{row['cost']:.10g}",
                    f"{h.ms(i['median_s'])} (n={i['n']})" if i else "n/a",
                    i["iterations"] if i else "n/a",
                    f"{i['cost']:.10g}" if i else "n/a",
                    h.g(i["rel_cost_diff"], ".2e") if i else "n/a",
                    h.g(i["time_ratio_ipopt_over_quadjax"], ".1f") if i else "n/a",
                ]
            )
    parts = [
        "## 1. Converged solve (mode='converge', hover guess) vs CasADi + IPOPT",
        "",
        h.table(
            [
                "precision",
                "r",
                "quadjax ms",
                "iters",
                "result",
                "quadjax cost",
                "IPOPT ms (build excl.)",
                "IPOPT iters",
                "IPOPT cost",
                "rel. cost diff (qj-ip)/ip",
                "IPOPT / quadjax time",
            ],
            rows,
        ),
    ]
    builds = [
        f"{r['precision']}: {r['ipopt']['build_s']:.2f} s"
        for r in results
        if r["ipopt"].get("build_s")
    ]
    if builds:
        parts += ["", "IPOPT nlpsol build (excluded above): " + ", ".join(builds)]
    parts.append("")
    return parts


def render(results: list) -> str:
    if not results:
        return "# quadjax converged solve vs IPOPT\n\n(no results)\n"
    parts = h.header("# quadjax converged solve vs IPOPT", results)
    return "\n".join(parts + section(results) + h.compile_section(results))


def main(argv=None) -> int:
    return h.main(argv, __file__, __doc__.split("\n\n")[0], run_precision, render, ipopt=True)


if __name__ == "__main__":
    sys.exit(main())
