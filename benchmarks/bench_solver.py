#!/usr/bin/env python
"""Solver benchmark: converged solve vs CasADi+IPOPT, RTI latency, batch throughput, horizon scaling,
compile time, in float64 and/or float32.

    python benchmarks/bench_solver.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE] [--skip-ipopt]

Every section of the four scripts that answer one question each, in one process per precision and
one report, in this order: ``bench_solve.py`` (1. converged solve vs IPOPT), ``bench_rti_single.py``
(2. one RTI; 4. RTI time vs horizon), ``bench_kernels.py`` (2b. native kernels vs jax.numpy),
``bench_batch.py`` (3. batched layouts and the FLOP rate), and 5. first-call times; the timing,
the instance, the header and the tables are ``harness.py``'s.

``--quick`` cuts the repeats, uses batch sizes up to 64, horizons (25, 100) and takes the compile times
from the warm-up calls, so a smoke test finishes in about two minutes per precision on two loaded cores
(float32 compiles about twice as fast as float64). From pytest::

    from benchmarks.bench_solver import main
    assert main(["--quick", "--float32", "--out", str(tmp_path / "b.md")]) == 0

Every timed quadjax call goes through the public ``quadjax.solve_ocp`` (argument validation and
``eqx.filter_jit`` dispatch included), except the batch section, which times
``jax.jit(jax.vmap(solve_ocp))`` (so its B = 1 row is a plain-jit single solve).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling scripts
import bench_batch  # noqa: E402
import bench_kernels  # noqa: E402
import bench_rti_single  # noqa: E402
import bench_solve  # noqa: E402
import harness as h  # noqa: E402
from harness import HORIZON, landing_instance  # noqa: E402, F401  (bench_ceiling, bench_devices)


def run_precision(precision: str, quick: bool, skip_ipopt: bool = False) -> dict:
    """Every section in ``precision`` in this process (sets ``jax_enable_x64`` first)."""
    plan, dtype, out = h.start_precision(precision, quick)
    first_call = {}  # the first (compiling) call of each solve, for section 5 without fresh_compile
    out["converge"], solutions = bench_solve.bench_converge(precision, dtype, plan, first_call)
    out["ipopt"] = (
        {"available": False}
        if skip_ipopt
        else bench_solve.bench_ipopt(precision, dtype, plan, out["converge"])
    )
    warm = h.warm_start(dtype, solutions[h.R_VALUES[0]])
    out["rti"] = bench_rti_single.bench_rti(precision, plan, warm, first_call)
    out["sweep_ab"] = bench_kernels.bench_kernels(precision, dtype, plan, warm)
    out["batch"] = bench_batch.bench_batch(precision, dtype, plan, warm, out["rti"])
    out["flops"] = bench_batch.bench_flops(precision, dtype, plan, out["batch"][-1])
    out["horizon"] = bench_rti_single.bench_horizon(precision, dtype, plan, warm)
    out["compile"] = [
        bench_solve.compile_converge(precision, dtype, plan, first_call, out["converge"]),
        bench_rti_single.compile_rti(precision, plan, warm, first_call, out["rti"]),
        bench_batch.compile_batch(out["batch"]),
    ]
    return h.finish_precision(out)


def render(results: list) -> str:
    if not results:
        return "# quadjax solver benchmark\n\n(no results)\n"
    parts = h.header("# quadjax solver benchmark", results)
    parts += bench_solve.section(results)
    parts += bench_rti_single.rti_section(results)
    parts += bench_kernels.section(results)
    parts += bench_batch.section(results)
    parts += bench_rti_single.horizon_section(results)
    parts += h.compile_section(results)
    return "\n".join(parts)


def main(argv=None) -> int:
    return h.main(argv, __file__, __doc__.split("\n\n")[0], run_precision, render, ipopt=True)


if __name__ == "__main__":
    sys.exit(main())
