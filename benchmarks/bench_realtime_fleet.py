"""A fleet as processes against the wall clock: each vehicle's controller in its own process,
exchanging plans on ``/cf{i}/plan`` (a timing, not a test).

``python benchmarks/bench_realtime_fleet.py [--n 2 4 8] [--horizon 100] [--duration 10]
[--transport pipe] [--rti split|joint]``

For each fleet (``quadjax.fleet("landing_l1_ge", n, contact=True)``, the touchdown mission,
float64): ``quadjax.realtime.fleet.run_fleet`` at 100 Hz in ``n + 1`` processes (the plant and
one controller a vehicle), and the per-vehicle compute (state in, command out: the plan
published, then, split (the default), the feedback phase; solved whole, the neighbours' plans
waited for and the solve), the solve alone (split: ``VehicleController.prepare``; whole:
``VehicleController.step``), missed commands and the fleet's outcome. The baseline, in this
process: the same fleet's controllers from one process (``quadjax.FleetController``, split or
whole as the processes, one batched call a period: split, its feedback phase) stepped back to
back over a ``simulate_fleet`` run's measurements; the ratio is the processes' per-vehicle
compute median over the baseline's whole-fleet median (what a period costs each way). The
issue's target: a fleet of 8 at 100 Hz, p99 compute <= 5 ms.
"""

from __future__ import annotations

import argparse

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.cli.realtime_fleet import _metrics, _trajectories  # noqa: E402
from quadjax.environment import ugv_position  # noqa: E402
from quadjax.provenance import provenance  # noqa: E402
from quadjax.realtime.fleet import FleetRunSpec, fleet_timing, run_fleet  # noqa: E402


def _baseline(fl, cfg, steps):
    tf = qj.simulate_fleet(fl, cfg)
    fc = qj.FleetController(fl, cfg)
    env = jax.tree.map(lambda a: a[0], fl.vehicles.env)
    decks = np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(jnp.asarray(tf.t[0]), env))
    y = np.asarray(tf.x_measured)
    for k in range(steps):
        if fc.split:
            fc.feedback(y[:, k], decks[k])
            fc.prepare()
        else:
            fc.step(y[:, k], decks[k])
    return np.median(np.asarray(fc.stats["latency_s"][10:]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--transport", default="pipe", choices=["pipe", "dds"])
    ap.add_argument("--rti", default="split", choices=["split", "joint"],
                    help="each controller's real-time iteration split (its command before the "
                    "plans, its preparation with them) or solved whole")
    args = ap.parse_args(argv)
    steps = int(round(args.duration / 0.01))
    print(provenance()["cpu"], f"| {jax.device_count()} device(s) | jax", jax.__version__,
          f"| float64, N = {args.horizon}, {args.duration} s at 100 Hz, transport "
          f"{args.transport}, rti {args.rti}")
    print("| n | processes | start-up (s) | compute median / p99 (ms) | solve median / p99 (ms) | "
          "plan wait median (ms) | missed (%) | outcome | closest pair (m) | one process: "
          "FleetController median (ms) | ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n in args.n:
        spec = FleetRunSpec("landing_l1_ge", n, dict(mission="landing", contact=True),
                            steps=steps, horizon=args.horizon, clock="realtime",
                            rti_split=args.rti == "split")
        fl, cfg = spec.build()
        out = run_fleet(spec, args.transport)  # first: this process idle while it runs
        base = _baseline(fl, qj.SimConfig(steps=300, horizon=args.horizon,
                                          rti_split=args.rti == "split"), 300)
        timing = fleet_timing(out, 0.01)
        c = np.concatenate([v["compute_end"] - v["compute_start"] for v in out["vehicles"]])
        solve = np.concatenate([v["prepare_s" if spec.rti_split else "latency_s"][10:]
                                for v in out["vehicles"]])
        wait = np.concatenate([v["plan_wait"] for v in out["vehicles"]])
        missed = sum(t["missed"] for t in timing) / (n * steps) * 100
        summary, _ = _metrics(_trajectories(fl, steps, out), fl)
        med = np.nanmedian(c)
        print(f"| {n} | {n + 1} | {max(out['startup_s']):.1f} | {med * 1e3:.3f} / "
              f"{np.nanpercentile(c, 99) * 1e3:.3f} | {np.median(solve) * 1e3:.3f} / "
              f"{np.percentile(solve, 99) * 1e3:.3f} | {np.nanmedian(wait) * 1e3:.3f} | "
              f"{missed:.2f} | {summary['fleet_outcome']} | "
              f"{np.min(out['plant']['min_distance']):.3f} | {base * 1e3:.3f} | "
              f"{med / base:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
