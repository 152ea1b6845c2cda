"""Sweep throughput: complete landings per hour of a Monte-Carlo sweep, and what the chunking costs.

    python benchmarks/bench_sweep.py            # 256 runs of 10 s, N = 100, Ts = 0.01, L1 on (~10 min)
    python benchmarks/bench_sweep.py --quick    # 32 runs of 2 s (a smoke test, ~2 min)

Every measurement runs in a fresh child process (so peak memory, ``ru_maxrss``, is its own):

* ``sweep``: ``quadjax.sweep`` of a ``landing_l1_ge`` Monte-Carlo (start offset N(0, 0.3 m), UGV
  speed U(0.3, 1.0) m/s), chunks of 16 written to disk; the compile time is measured on a first
  16-run sweep of the same shapes, the throughput on the full sweep after it (same process, cache hit).
* ``sweep, in memory``: the same sweep without ``out`` (chunked, nothing written).
* ``one batch``: the same runs stacked into one ``simulate_batch`` call (metrics computed inside),
  the baseline of the chunk/resume machinery's overhead.
* ``2 host devices``: the ``sweep`` row with ``XLA_FLAGS=--xla_force_host_platform_device_count=2``.
* static shapes: a Ts = 0.01 / 0.02 sweep grouped by step count (two compiles; what quadjax does)
  against padding every lane to the longest run (one compile; the Ts = 0.02 lanes simulate twice
  their duration), compile included, in fresh processes.

Prints a markdown table; ratios are against the ``one batch`` row of the same dtype; "CPU / wall" is
the process's CPU time (every thread) over the wall time of the timed part (2.0: both cores busy).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time


def _config(runs, duration, dtype, chunk=16, grid=None):
    samples = runs if grid is None else runs // 2
    return dict(
        scenario="landing_l1_ge",
        duration=duration,
        horizon=100,
        samples=samples,
        seed=0,
        chunk=chunk,
        dtype=dtype,
        grid=grid or {},
        monte_carlo=dict(start_offset={"normal": [0.0, 0.3]}, speed={"uniform": [0.3, 1.0]}),
    )


def _cpu_s():
    """This process's CPU time (user + system, every thread), s."""
    t = os.times()
    return t.user + t.system


def _child(mode, dtype, runs, duration):
    import resource

    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import quadjax as qj
    from quadjax import sweeps
    from quadjax.scenarios import stack

    result = dict(mode=mode, dtype=dtype, runs=runs, devices=len(jax.local_devices()))
    tmp = tempfile.mkdtemp(prefix="bench-sweep-")
    if mode in ("sweep", "memory"):
        t0 = time.perf_counter()
        qj.sweep(_config(16, duration, dtype), progress=False)
        first = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), _cpu_s()
        out = os.path.join(tmp, "full") if mode == "sweep" else None
        qj.sweep(_config(runs, duration, dtype), out=out, progress=False)
        result["run_s"] = time.perf_counter() - t0
        result["cpu_wall"] = (_cpu_s() - c0) / result["run_s"]
        result["compile_s"] = first - result["run_s"] * 16 / runs
    elif mode == "batch":
        config = sweeps.parse_config(_config(runs, duration, dtype))
        table = sweeps.run_table(config)
        draws = sweeps.plan.monte_carlo_draws(config, jax.numpy.zeros(()).dtype)
        kwargs = sweeps.plan.resolve_runs(config, table, draws)
        batch = stack([qj.scenario(r[0], **kw) for r, kw in zip(table, kwargs, strict=True)])
        sim = qj.SimConfig(steps=table[0][3], horizon=100)
        t0 = time.perf_counter()
        jax.block_until_ready(qj.simulate_batch(batch, sim, outputs=sweeps.run.lane_metrics))
        first = time.perf_counter() - t0
        t0, c0 = time.perf_counter(), _cpu_s()
        jax.block_until_ready(qj.simulate_batch(batch, sim, outputs=sweeps.run.lane_metrics))
        result["run_s"] = time.perf_counter() - t0
        result["cpu_wall"] = (_cpu_s() - c0) / result["run_s"]
        result["compile_s"] = first - result["run_s"]
    elif mode in ("grouped", "padded"):
        t0 = time.perf_counter()
        if mode == "grouped":
            qj.sweep(_config(runs, duration, dtype, grid=dict(ts=[0.01, 0.02])), progress=False)
        else:  # every lane padded to the longest run: Ts = 0.02 lanes simulate 2 x the duration
            config = sweeps.parse_config(_config(runs, duration, dtype, grid=dict(ts=[0.01, 0.02])))
            table = sweeps.run_table(config)
            draws = sweeps.plan.monte_carlo_draws(config, jax.numpy.zeros(()).dtype)
            kwargs = sweeps.plan.resolve_runs(config, table, draws)
            steps = max(r[3] for r in table)
            sim = qj.SimConfig(steps=steps, horizon=100)
            for c in range(0, runs, 16):
                batch = stack(
                    [qj.scenario(table[i][0], **kwargs[i]) for i in range(c, min(c + 16, runs))]
                )
                jax.block_until_ready(qj.simulate_batch(batch, sim, outputs=sweeps.run.lane_metrics))
        result["total_s"] = time.perf_counter() - t0
    result["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    shutil.rmtree(tmp, ignore_errors=True)
    print("RESULT " + json.dumps(result))


def _run(mode, dtype, runs, duration, devices=1):
    env = dict(os.environ)
    if devices > 1:
        env["XLA_FLAGS"] = (
            env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={devices}"
        )
    cmd = [sys.executable, __file__, "--child", mode, dtype, str(runs), str(duration)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    for line in out.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[7:])
    raise RuntimeError(out.stdout + out.stderr)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--child", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        mode, dtype, runs, duration = args.child
        return _child(mode, dtype, int(runs), float(duration))
    runs, duration = (32, 2.0) if args.quick else (256, 10.0)
    import platform

    import jax

    print(
        f"# bench_sweep: {runs} landings of {duration} s (N = 100, Ts = 0.01, landing_l1_ge), "
        f"{os.cpu_count()} cores ({platform.processor() or platform.machine()}), jax {jax.__version__}\n"
    )
    rows = []
    for dtype in ("float64", "float32"):
        base = _run("batch", dtype, runs, duration)
        rows.append(("one batch (baseline)", base, base))
        rows.append(("sweep, chunks of 16, written", _run("sweep", dtype, runs, duration), base))
        rows.append(("sweep, chunks of 16, in memory", _run("memory", dtype, runs, duration), base))
        rows.append(
            (
                "sweep, written, 2 host devices",
                _run("sweep", dtype, runs, duration, devices=2),
                base,
            )
        )
    print(
        "| dtype | layout | landings/h (no compile) | steps/s | run (s) | compile (s) | vs one batch "
        "| CPU / wall | peak RSS (GB) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    steps = duration / 0.01
    for name, r, base in rows:
        per_h = r["runs"] / r["run_s"] * 3600
        print(
            f"| {r['dtype']} | {name} | {per_h:,.0f} | {r['runs'] * steps / r['run_s']:,.0f} | "
            f"{r['run_s']:.1f} | {r['compile_s']:.1f} | {base['run_s'] / r['run_s']:.3f}x | "
            f"{r['cpu_wall']:.2f} | {r['peak_rss_gb']:.2f} |"
        )
    n = min(runs, 64)
    g = _run("grouped", "float64", n, duration)
    p = _run("padded", "float64", n, duration)
    print(
        f"\nStatic shapes, {n} runs (Ts = 0.01 and 0.02, half each), compile included, float64: "
        f"grouped by step count {g['total_s']:.1f} s (two compiles), padded to the longest "
        f"{p['total_s']:.1f} s (one compile): grouping is {p['total_s'] / g['total_s']:.2f}x "
        f"the speed of padding."
    )


if __name__ == "__main__":
    main()
