"""Fleet cost: time per control step against the number of vehicles n, batch and fleet axes together.

    python benchmarks/bench_fleet.py                  # n = 1, 2, 4, 8, 16; B = 1 and 4 fleets
    python benchmarks/bench_fleet.py --quick          # n = 1, 2, 4; B = 1

For each n and batch size B (fleets per call) one process compiles ``simulate_fleet_batch`` of B
fleets of n ``landing_l1_ge`` vehicles (N = 100, prioritised scheme: every vehicle's NMPC carries
2 (n - 1) separation rows per stage) for a ``--steps`` run, then times ``--repeats`` calls
(compile excluded) and reports the median time per control step, per vehicle-step, and the ratio
of the per-vehicle-step time to the same B x n vehicles flown apart (``simulate_batch`` of B x n
single scenarios, no constraints: the baseline measured in the same process). Linear in n means
the per-vehicle-step time stays flat as n grows.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time


def _child(n, batch, steps, repeats):
    import jax

    jax.config.update("jax_enable_x64", True)
    import quadjax as qj
    from quadjax.fleets import fleet_metrics
    from quadjax.scenarios import stack

    config = qj.SimConfig(steps=steps, horizon=100, init_iters=20)
    fleets = stack([qj.fleet("landing_l1_ge", n, start_offset=(0.01 * b, 0.0, 0.0))
                    for b in range(batch)])
    singles = stack([qj.scenario("landing_l1_ge", start_offset=(0.01 * b, 0.1 * i, 0.0))
                     for b in range(batch) for i in range(n)])

    def fleet_call():
        return jax.block_until_ready(
            qj.simulate_fleet_batch(fleets, config, outputs=fleet_metrics))

    def single_call():
        return jax.block_until_ready(
            qj.simulate_batch(singles, config, outputs=lambda tr, s: qj.run_metrics(tr, s.ts)))

    out = {}
    for name, call in (("fleet", fleet_call), ("apart", single_call)):
        t0 = time.perf_counter()
        call()
        out[f"{name}_first_s"] = time.perf_counter() - t0
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        out[f"{name}_s"] = statistics.median(times)
    t0 = os.times()
    fleet_call()
    t1 = os.times()
    out["cpu_per_wall"] = ((t1.user - t0.user) + (t1.system - t0.system)) / max(
        t1.elapsed - t0.elapsed, 1e-9)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,2,4,8,16")
    ap.add_argument("--batches", default="1,4")
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    if args.child:
        n, batch = (int(v) for v in args.child.split(","))
        print(json.dumps(_child(n, batch, args.steps, args.repeats)))
        return 0
    sizes = [1, 2, 4] if args.quick else [int(v) for v in args.sizes.split(",")]
    batches = [1] if args.quick else [int(v) for v in args.batches.split(",")]
    rows = []
    for batch in batches:
        for n in sizes:
            cmd = [sys.executable, __file__, "--child", f"{n},{batch}", "--steps",
                   str(args.steps), "--repeats", str(args.repeats)]
            res = json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                            text=True).stdout.strip().splitlines()[-1])
            res.update(n=n, batch=batch)
            rows.append(res)
            print(f"n = {n}, B = {batch}: {res}", file=sys.stderr, flush=True)
    print(f"# Fleet cost per control step ({platform.machine()}, {os.cpu_count()} cores, float64, "
          f"N = 100, {args.steps} steps, median of {args.repeats})\n")
    print("| B | n | ms / control step | ms / vehicle-step | vs n = 1 (per vehicle) | "
          "flown apart (ms / vehicle-step) | fleet / apart | CPU / wall | first call (s) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for batch in batches:
        base = next(r for r in rows if r["batch"] == batch and r["n"] == sizes[0])
        per0 = base["fleet_s"] / args.steps / (batch * sizes[0])
        for r in (r for r in rows if r["batch"] == batch):
            step = r["fleet_s"] / args.steps * 1e3
            per = r["fleet_s"] / args.steps / (batch * r["n"])
            apart = r["apart_s"] / args.steps / (batch * r["n"])
            print(f"| {batch} | {r['n']} | {step:.2f} | {per * 1e3:.3f} | {per / per0:.2f} | "
                  f"{apart * 1e3:.3f} | {per / apart:.2f} | {r['cpu_per_wall']:.2f} | "
                  f"{r['fleet_first_s']:.1f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
