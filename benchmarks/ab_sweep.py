"""A sweep's throughput here against a baseline commit's, alternated in fresh processes.

    python benchmarks/ab_sweep.py --base 9966e3f [--runs 128] [--pairs 3] [--float32]

Each pair runs the baseline (a ``git worktree``, ``benchmarks.harness.ensure_worktree``) and then
this checkout, each in a fresh process: a 16-run warm-up sweep of ``bench_sweep.py``'s Monte-Carlo
(``landing_l1_ge``, 10-s runs; it compiles, or loads from the shared compilation cache), then the
timed ``quadjax.sweep`` of ``--runs`` runs in memory. Alternating the two puts this machine's drift
on both alike. Prints each pair's landings an hour and the ratio, then the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _child(runs: int, dtype: str) -> None:
    import time

    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import quadjax as qj
    from benchmarks.bench_sweep import _config

    qj.sweep(_config(16, 10.0, dtype), progress=False)
    t0 = time.perf_counter()
    qj.sweep(_config(runs, 10.0, dtype), progress=False)
    print(f"RESULT {runs / (time.perf_counter() - t0) * 3600:.1f}")


def _run(checkout: Path, runs: int, dtype: str, cache: str) -> float:
    env = {**os.environ, "PYTHONPATH": str(checkout), "JAX_COMPILATION_CACHE_DIR": cache}
    cmd = [sys.executable, str(ROOT / "benchmarks" / "ab_sweep.py"), "--child", str(runs), dtype]
    out = subprocess.run(cmd, cwd=checkout, env=env, check=True, capture_output=True, text=True)
    return float(next(line for line in out.stdout.splitlines() if line.startswith("RESULT"))[7:])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", help="baseline commit (required)")
    ap.add_argument("--base-dir", default="/tmp/ab_sweep_base", help="worktree of the baseline")
    ap.add_argument("--runs", type=int, default=128)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        _child(int(args.child[0]), args.child[1])
        return 0
    if not args.base:
        ap.error("--base is required")
    sys.path.insert(0, str(ROOT))
    from benchmarks.harness import ensure_worktree

    base = ensure_worktree(ROOT, args.base, Path(args.base_dir))
    dtype = "float32" if args.float32 else "float64"
    cache = tempfile.mkdtemp(prefix="ab-sweep-cache-")
    old, new = [], []
    for p in range(args.pairs):
        old.append(_run(base, args.runs, dtype, cache))
        new.append(_run(ROOT, args.runs, dtype, cache))
        print(f"pair {p + 1}: base {old[-1]:,.0f}, new {new[-1]:,.0f} landings/h, "
              f"new / base {new[-1] / old[-1]:.3f}x", flush=True)
    print(f"{dtype}, {args.runs} runs, medians: base {statistics.median(old):,.0f}, new "
          f"{statistics.median(new):,.0f} landings/h; median pair ratio "
          f"{statistics.median(n / o for n, o in zip(new, old, strict=True)):.3f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
