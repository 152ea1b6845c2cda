"""A single solve's latency here against a baseline commit's, alternated in fresh processes.

    python benchmarks/ab_rti.py --base c1e4203 [--pairs 4] [--calls 2000]

Each pair runs the baseline (a ``git worktree``, ``benchmarks.harness.ensure_worktree``) and then
this checkout, each in a fresh process, float64, N = 100, and times:

* one RTI of the stock model, ``jax.jit`` of ``solve_ocp(..., mode="rti", rti_iters=1)`` from
  ``bench_rti.py``'s warm start (the converged solution shifted, the state one step on): the
  median of ``--calls`` calls;
* the same for the lag-aware ``MotorLagModel`` (17 states, generated kernels) on
  ``bench_codegen.py``'s landing instance;
* one closed loop: ``quadjax.simulate`` of ``landing_nmpc`` for 2 s (200 NMPC steps, B = 1), the
  median of 5 runs after a compiling one.

Single solves are what a notebook, a real-time loop or one ``simulate`` call runs; the batched
figures are ``bench_rti.py``'s. This machine's speed drifts between runs by more than many
changes (docs/performance.md), so alternating puts the drift on both alike. Prints each pair and
the medians of the per-pair ratios.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MEASURES = (
    ("rti_ms", "one RTI, stock (ms)"),
    ("rti_lag_ms", "one RTI, lag-aware (ms)"),
    ("loop_s", "2-s closed loop, B = 1 (s)"),
)


def _child(calls: int) -> None:
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj
    from benchmarks.bench_codegen import _instance, _median
    from benchmarks.bench_solver import HORIZON, landing_instance

    out = {}
    params, ts, x0, xref, weights = landing_instance(jnp.float64)
    conv = qj.solve_ocp(x0, xref, weights, params, ts, qj.SolverConfig(horizon=HORIZON))
    x1, u1 = conv.x[1], qj.shift_guess(conv.u)
    cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1)
    f = jax.jit(lambda x, u: qj.solve_ocp(x, xref, weights, params, ts, cfg, u).u)
    out["rti_ms"] = _median(lambda: f(x1, u1), calls) * 1e3

    model = qj.MotorLagModel()
    x0, xref, weights, params, ts = _instance(model, jnp.float64)
    conv = qj.solve_ocp(x0, xref, weights, params, ts, qj.SolverConfig(horizon=HORIZON), None,
                        model=model)
    x1, u1 = conv.x[1], qj.shift_guess(conv.u)
    g = jax.jit(lambda x, u: qj.solve_ocp(x, xref, weights, params, ts, cfg, u, model=model).u)
    out["rti_lag_ms"] = _median(lambda: g(x1, u1), calls) * 1e3

    sc = qj.scenario("landing_nmpc")
    sim = qj.SimConfig(steps=200)
    out["loop_s"] = _median(lambda: qj.simulate(sc, sim), 5)
    print("RESULT " + json.dumps(out))


def _run(checkout: Path, calls: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    cmd = [sys.executable, str(ROOT / "benchmarks" / "ab_rti.py"), "--child", str(calls)]
    out = subprocess.run(cmd, cwd=checkout, env=env, check=True, capture_output=True, text=True)
    return json.loads(next(x for x in out.stdout.splitlines() if x.startswith("RESULT"))[7:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", help="baseline commit (required)")
    ap.add_argument("--base-dir", default="/tmp/ab_rti_base", help="worktree of the baseline")
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--calls", type=int, default=2000, help="RTI calls timed per process")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(args.child)
        return 0
    if not args.base:
        ap.error("--base is required")
    sys.path.insert(0, str(ROOT))
    from benchmarks.harness import ensure_worktree

    base = ensure_worktree(ROOT, args.base, Path(args.base_dir))
    pairs = []
    for p in range(args.pairs):
        old, new = _run(base, args.calls), _run(ROOT, args.calls)
        pairs.append((old, new))
        print(f"pair {p + 1}: " + "; ".join(
            f"{label} base {old[k]:.4g}, new {new[k]:.4g}, new / base {new[k] / old[k]:.3f}"
            for k, label in MEASURES), flush=True)
    print(f"\nfloat64, N = 100, {args.pairs} alternated pairs against {args.base} (medians):\n")
    print("| measurement | base | new | new / base (median of pairs) | pairs new faster |")
    print("|---|---|---|---|---|")
    for k, label in MEASURES:
        old = [o[k] for o, _ in pairs]
        new = [n[k] for _, n in pairs]
        ratio = statistics.median(n / o for n, o in zip(new, old, strict=True))
        faster = sum(n < o for n, o in zip(new, old, strict=True))
        print(f"| {label} | {statistics.median(old):.4g} | {statistics.median(new):.4g} | "
              f"{ratio:.3f}x | {faster} of {len(pairs)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
