"""Solver outputs of this checkout against a baseline commit's, bit for bit (not a timing).

``python benchmarks/check_bits.py [--base HEAD] [--base-dir /tmp/bits_base]`` (~3 minutes with
the baseline's kernel build)

What ``quadjax reproduce`` does not cover (it runs the float64 fused iteration, whose boxes rarely
bind): each checkout, in its own child process, computes

* the landing OCP of ``bench_solver.py`` in float32 and float64, iteration ``"fused"`` and
  ``"split"``: the converged solve's ``u`` and ``x``, and a batch of 8 perturbed three-iteration
  RTIs warm-started from it;
* the native Riccati sweep (``quadjax.mpc.native.riccati_sweep``) on random stage problems with
  large gradients, so that about 40 % of the stages have a thrust bound active (the projected-Newton
  stage QP), n = 13 and 17 states, float32 and float64, the lane blocks off and on;

and the arrays are compared byte for byte. Exit status 1 when any differs. With
``benchmarks/compare_runs.py`` on two ``quadjax reproduce`` folders and ``benchmarks/check_fused.py``
this is the bit check of a kernel edit; ``benchmarks/check_codegen.py`` says which functions to
suspect.
"""

from __future__ import annotations

import argparse
import functools
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _rti_u(xref, weights, params, ts, config, u, x):
    import quadjax as qj

    return qj.solve_ocp(x, xref, weights, params, ts, config, u).u


def outputs() -> dict:
    """The arrays compared (this process's quadjax)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj
    from benchmarks.bench_rti import _sweep_instance
    from benchmarks.harness import HORIZON, landing_instance
    from quadjax.mpc import native

    out = {}
    noise = np.random.default_rng(0).normal(size=(8, 3))
    for dt in (jnp.float32, jnp.float64):
        params, ts, x0, xref, w = landing_instance(dt)
        for it in ("fused", "split"):
            tag = f"landing/{jnp.dtype(dt).name}/{it}"
            r = qj.solve_ocp(x0, xref, w, params, ts, qj.SolverConfig(horizon=HORIZON, iteration=it))
            out[f"{tag}/converged_u"], out[f"{tag}/converged_x"] = r.u, r.x
            x1, u1 = r.x[1], qj.shift_guess(r.u)
            xs = jnp.tile(x1, (8, 1)).at[:, :3].add(jnp.asarray(0.05 * noise, dt))
            cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=3, iteration=it)
            rti = functools.partial(_rti_u, xref, w, params, ts, cfg, u1)
            out[f"{tag}/rti_batch_u"] = jax.vmap(rti)(xs)
    for n in (13, 17):
        for seed in range(3):
            F, lz, lzz, us, lo, hi, Vx, Vxx, mu = _sweep_instance(jax.random.PRNGKey(seed), 100, n=n)
            for dt in (jnp.float32, jnp.float64):
                a = [jnp.asarray(v, dt) for v in (F, 300.0 * lz, lzz, us, lo, hi, Vx, Vxx, mu)]
                for blocks in (False, True):
                    leaves = jax.tree_util.tree_leaves(native.riccati_sweep(*a, blocks=blocks))
                    for i, v in enumerate(leaves):
                        out[f"sweep/n{n}/{seed}/{jnp.dtype(dt).name}/blocks{int(blocks)}/{i}"] = v
    return {k: np.asarray(v) for k, v in out.items()}


def _child(checkout: Path, path: Path) -> None:
    """``outputs()`` of ``checkout``'s quadjax into ``path`` (this script run there as a child)."""
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    subprocess.run([sys.executable, __file__, "--child", str(path)], cwd=checkout, env=env,
                   check=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="HEAD", help="baseline commit (default HEAD)")
    ap.add_argument("--base-dir", default="/tmp/bits_base", help="worktree of the baseline")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:  # in a checkout: its quadjax and benchmarks come first on the path
        import numpy as np

        np.savez(args.child, **outputs())
        return 0
    sys.path.insert(0, str(ROOT))
    import numpy as np

    from benchmarks.harness import ensure_worktree

    base_dir = ensure_worktree(ROOT, args.base, Path(args.base_dir))
    with tempfile.TemporaryDirectory() as tmp:
        paths = {name: Path(tmp) / f"{name}.npz" for name in ("base", "new")}
        _child(base_dir, paths["base"])
        _child(ROOT, paths["new"])
        a, b = np.load(paths["base"]), np.load(paths["new"])
        differ = [k for k in a.files if k not in b.files or a[k].tobytes() != b[k].tobytes()]
    print(f"{len(a.files)} arrays compared, {len(differ)} differ from {args.base}")
    for k in differ:
        print(f"  differs: {k}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
