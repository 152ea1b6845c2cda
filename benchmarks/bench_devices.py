#!/usr/bin/env python
"""Batch RTI throughput on one device vs the batch sharded over several host (CPU) devices.

    python benchmarks/bench_devices.py [--batch 1024] [--devices 2] [--float32]
        [--linearize stages] [--chunk 16]

XLA fixes its device count when it starts, so each setting runs in its own child process of this
script (``--child N``): ``jax.jit(quadjax.parallel.vmap_sharded(solve_ocp, devices))`` in RTI mode
(``linearize="stages"``, lanes in blocks of ``--chunk``; ``--chunk 0`` is one vmap) over B perturbed
starts of the landing instance (each device runs its block of lanes), the inputs placed by
``quadjax.parallel.shard_batch``.
Prints the median solves/s of each and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time


def child(n_dev: int, batch: int, float32: bool, reps: int, linearize: str, chunk: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", not float32)
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.parallel import batch_devices, shard_batch, vmap_sharded

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # sibling bench_solver
    from bench_solver import HORIZON as N
    from bench_solver import landing_instance

    assert len(jax.devices()) == n_dev, jax.devices()
    dtype = jnp.float32 if float32 else jnp.float64
    p, ts, x0, xref, w = landing_instance(dtype)
    sol = qj.solve_ocp(x0, xref, w, p, ts, qj.SolverConfig(horizon=N))
    u0 = qj.shift_guess(sol.u)
    noise = jax.random.normal(jax.random.PRNGKey(0), (batch, 3), dtype)
    X = jnp.tile(sol.x[1], (batch, 1)).at[:, :3].add(0.05 * noise)
    devices = batch_devices(batch)
    X = shard_batch(X, devices)
    cfg = qj.SolverConfig(horizon=N, mode="rti", linearize=linearize)
    solve = lambda x: qj.solve_ocp(x, xref, w, p, ts, cfg, u0).u
    f = jax.jit(vmap_sharded(solve, devices, chunk))
    jax.block_until_ready(f(X))
    t = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(f(X))
        t.append(time.perf_counter() - t0)
    return {"devices": n_dev, "batch": batch, "median_s": statistics.median(t)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 2)
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--linearize", default="stages", choices=["stages", "sweep", "scan"])
    ap.add_argument("--chunk", type=int, default=16, help="lanes per block (0: one vmap)")
    ap.add_argument("--child", type=int, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print(json.dumps(child(a.child, a.batch, a.float32, a.reps, a.linearize, a.chunk)))
        return 0
    rows = []
    for n in (1, a.devices):
        env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n}")
        cmd = [sys.executable, __file__, "--child", str(n), "--batch", str(a.batch)]
        cmd += ["--reps", str(a.reps), "--linearize", a.linearize, "--chunk", str(a.chunk)]
        cmd += ["--float32"] if a.float32 else []
        out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    prec = "float32" if a.float32 else "float64"
    print(
        f"# batch RTI (N = 100, B = {a.batch}, {prec}, linearize={a.linearize}, chunk={a.chunk}), "
        f"os.cpu_count() = {os.cpu_count()}"
    )
    base = rows[0]["median_s"]
    for r in rows:
        print(
            f"{r['devices']} device(s): {r['median_s'] * 1e3:8.1f} ms/call  "
            f"{a.batch / r['median_s']:7.0f} solves/s  ({base / r['median_s']:.2f}x)"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
