#!/usr/bin/env python
"""The native C++ kernels against jax.numpy (SolverConfig.riccati x SolverConfig.integrator), one
converged solve and one RTI, calls alternated in one process, in float64 and/or float32.

    python benchmarks/bench_kernels.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE]

Section 2b of ``bench_solver.py``: four variants, each timed on the landing instance (converged
from the hover guess) and on one RTI from the closed loop's warm start (``harness.Warm``), their
calls alternated (``harness.alternate``) so that the machine's drift hits every variant alike;
ratios against all-native. Each precision runs in a child process (``harness.main``).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling harness
import harness as h  # noqa: E402

#: (riccati, integrator) of each variant of section 2b; ratios are against all-native
KERNEL_VARIANTS = {
    "native": ("native", "native"),
    "jax sweep": ("jax", "native"),
    "jax integrator": ("native", "jax"),
    "all jax": ("jax", "jax"),
}


def bench_kernels(precision, dtype, plan, warm: h.Warm):
    """2b. Native kernels vs jax.numpy (riccati x integrator), calls alternated in this process."""
    import quadjax as qj

    sweep_ab = {"available": qj.mpc.native.available(), "variants": KERNEL_VARIANTS}
    if not sweep_ab["available"]:
        return sweep_ab
    params, ts_, x0, xref, w = h.landing_instance(dtype)

    def converge(ric, integ):
        cfg = qj.SolverConfig(horizon=h.HORIZON, riccati=ric, integrator=integ)
        return functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg)

    def rti(ric, integ):
        cfg = qj.SolverConfig(
            horizon=h.HORIZON, mode="rti", rti_iters=1, riccati=ric, integrator=integ
        )
        return h.rti_call(warm, cfg)

    cases = {"converge": converge, "rti": rti}
    n_ab = {"converge": plan["converge_reps"] * 3, "rti": plan["rti_calls"]}
    for name, make in cases.items():
        fns = {v: make(*ri) for v, ri in KERNEL_VARIANTS.items()}
        ts = h.alternate(fns, n_ab[name])
        row = {v: h.stats(t) for v, t in ts.items()}
        base = row["native"]["median_s"]
        row["ratio_over_native"] = {v: row[v]["median_s"] / base for v in KERNEL_VARIANTS}
        sweep_ab[name] = row
        h.log(
            f"{precision} kernels A/B {name}: "
            + ", ".join(
                f"{v} {row[v]['median_s'] * 1e3:.3f} ms ({row['ratio_over_native'][v]:.2f}x)"
                for v in KERNEL_VARIANTS
            )
        )
    return sweep_ab


def run_precision(precision: str, quick: bool) -> dict:
    """Section 2b in ``precision``, in this process."""
    plan, dtype, out = h.start_precision(precision, quick)
    out["sweep_ab"] = bench_kernels(precision, dtype, plan, h.converged_warm_start(dtype))
    return h.finish_precision(out)


def section(results: list) -> list:
    """Section 2b of the report (empty where the kernels are unavailable)."""
    ab_rows = []
    for res in results:
        ab = res.get("sweep_ab", {})
        for name in ("converge", "rti"):
            if name in ab and "ratio_over_native" in ab[name]:
                r_ = ab[name]
                ab_rows.append(
                    [res["precision"], name]
                    + [
                        f"{h.ms(r_[v]['median_s'])} / {h.ms(r_[v]['min_s'])} "
                        f"({h.g(r_['ratio_over_native'][v], '.2f')}x)"
                        for v in ab["variants"]
                    ]
                    + [r_["native"]["n"]]
                )
    if not ab_rows:
        return []
    variants_ = next(r["sweep_ab"]["variants"] for r in results if "variants" in r["sweep_ab"])
    return [
        "## 2b. Native kernels vs jax.numpy (SolverConfig.riccati, SolverConfig.integrator), "
        "calls alternated in one process",
        "",
        "ms median / min (time over all-native). Variants (riccati, integrator): "
        + "; ".join(f"{v} = {ri}" for v, ri in variants_.items())
        + ".",
        "",
        h.table(
            ["precision", "solve", *(f"{v} ms" for v in variants_), "calls"],
            ab_rows,
        ),
        "",
    ]


def render(results: list) -> str:
    if not results:
        return "# quadjax native kernels vs jax.numpy\n\n(no results)\n"
    parts = h.header("# quadjax native kernels vs jax.numpy", results)
    return "\n".join(parts + (section(results) or ["(native kernels unavailable)", ""]))


def main(argv=None) -> int:
    return h.main(argv, __file__, __doc__.split("\n\n")[0], run_precision, render)


if __name__ == "__main__":
    sys.exit(main())
