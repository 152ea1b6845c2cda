"""Fleet cost: time per control step against the number of vehicles n, batch and fleet axes together.

    python benchmarks/bench_fleet.py                  # n = 1, 2, 4, 8, 16; B = 1 and 4 fleets
    python benchmarks/bench_fleet.py --quick          # n = 1, 2, 4; B = 1

For each n and batch size B (fleets per call) one process compiles ``simulate_fleet_batch`` of B
fleets of n ``landing_l1_ge`` vehicles (N = 100, prioritised scheme: every vehicle's NMPC carries
2 n separation rows per stage) for runs of ``--steps`` and twice as many control steps, times
``--repeats`` calls of each (compile excluded), and reports the cost of a control step (the
difference of the two medians over ``--steps``), per vehicle-step, the start-up (the converged
constrained solve at t = 0, here with one inner iteration per outer one: its augmented-Lagrangian
loop runs all its outer iterations in a vmapped batch), and the ratio of the per-vehicle-step cost to the same B x n vehicles flown apart
(``simulate_batch`` of B x n single scenarios, no constraints: the baseline measured in the same
process). Linear in n means the per-vehicle-step cost stays flat as n grows.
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

    fleets = stack([qj.fleet("landing_l1_ge", n, start_offset=(0.01 * b, 0.0, 0.0))
                    for b in range(batch)])
    singles = stack([qj.scenario("landing_l1_ge", start_offset=(0.01 * b, 0.1 * i, 0.0))
                     for b in range(batch) for i in range(n)])

    def single_metrics(tr, s):  # one function object: a new one would compile anew every call
        return qj.run_metrics(tr, s.ts)

    def timed(call):
        call()  # compile
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            call()
            times.append(time.perf_counter() - t0)
        return statistics.median(times)

    out = {}
    for k in (steps, 2 * steps):  # a step's cost: the difference of two run lengths / steps
        config = qj.SimConfig(steps=k, horizon=100, init_iters=1)
        t0 = time.perf_counter()
        out[f"fleet_{k}"] = timed(lambda c=config: jax.block_until_ready(
            qj.simulate_fleet_batch(fleets, c, outputs=fleet_metrics)))
        out[f"fleet_first_{k}"] = time.perf_counter() - t0 - (repeats * out[f"fleet_{k}"])
        out[f"apart_{k}"] = timed(lambda c=config: jax.block_until_ready(
            qj.simulate_batch(singles, c, outputs=single_metrics)))
    out["fleet_step_s"] = (out[f"fleet_{2 * steps}"] - out[f"fleet_{steps}"]) / steps
    out["apart_step_s"] = (out[f"apart_{2 * steps}"] - out[f"apart_{steps}"]) / steps
    out["fleet_init_s"] = out[f"fleet_{steps}"] - steps * out["fleet_step_s"]
    config = qj.SimConfig(steps=2 * steps, horizon=100, init_iters=1)
    t0 = os.times()
    jax.block_until_ready(qj.simulate_fleet_batch(fleets, config, outputs=fleet_metrics))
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
          f"N = 100; the difference of {args.steps}- and {2 * args.steps}-step runs, medians of "
          f"{args.repeats})\n")
    print("| B | n | ms / control step | ms / vehicle-step | vs n = 1 (per vehicle) | "
          "flown apart (ms / vehicle-step) | fleet / apart | start-up solve (s) | CPU / wall |")
    print("|---|---|---|---|---|---|---|---|---|")
    for batch in batches:
        base = next(r for r in rows if r["batch"] == batch and r["n"] == sizes[0])
        per0 = base["fleet_step_s"] / (batch * sizes[0])
        for r in (r for r in rows if r["batch"] == batch):
            per = r["fleet_step_s"] / (batch * r["n"])
            apart = r["apart_step_s"] / (batch * r["n"])
            print(f"| {batch} | {r['n']} | {r['fleet_step_s'] * 1e3:.2f} | {per * 1e3:.3f} | "
                  f"{per / per0:.2f} | {apart * 1e3:.3f} | {per / apart:.2f} | "
                  f"{r['fleet_init_s']:.2f} | {r['cpu_per_wall']:.2f} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
