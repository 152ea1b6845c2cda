"""A fleet's controllers from one process, one call a period (a timing, not a test).

``python benchmarks/bench_fleet_controller.py [--n 1 2 4 8] [--horizon 100] [--steps 300]
[--split]``

Each fleet (``quadjax.fleet("landing_l1_ge", n)``, float64) is first flown by ``simulate_fleet``;
then ``quadjax.FleetController`` is stepped back to back over that run's measurements and the
deck's reports, and the compute of each call (measurements in, commands out) is timed. The
baseline, in the same process: the single vehicle's ``quadjax.Controller`` over its own run's
measurements; the ratios are each fleet's median over the baseline's. Beside it, the compiled
closed loop's cost per control step (``simulate_fleet`` again, the plant included: what the same
work costs inside one ``lax.scan``). The target: a fleet of 8 at 100 Hz with p99 <= 5 ms.

``--split``: the real-time iteration split (``SimConfig(rti_split=True)``) for the baseline and
the fleets: the compute is the feedback phase (measurements in, commands out), then the
preparation (the solves) is timed on its own, and the period (the two together) beside them.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.environment import ugv_position  # noqa: E402
from quadjax.provenance import provenance  # noqa: E402


def _stats(lat):
    lat = np.asarray(lat[10:])  # the first calls warm the caches
    return dict(median=float(np.median(lat)), p99=float(np.percentile(lat, 99)),
                max=float(lat.max()))


def _decks(t, env):
    return np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(jnp.asarray(t), env))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--split", action="store_true",
                    help="the real-time iteration split: feedback, then preparation")
    args = ap.parse_args(argv)
    cfg = qj.SimConfig(steps=args.steps, horizon=args.horizon, rti_split=args.split)
    print(provenance()["cpu"], "| jax", jax.__version__, "| float64, N =", args.horizon,
          "| split" if args.split else "| whole")

    sc = qj.scenario("landing_l1_ge")
    tr = qj.simulate(sc, cfg)
    t0 = time.perf_counter()
    ctl = qj.Controller(sc, cfg)
    start = time.perf_counter() - t0
    decks = _decks(tr.t, sc.env)
    for k in range(args.steps):
        if args.split:
            ctl.feedback(np.asarray(tr.x_measured[k]), decks[k], k * float(sc.ts))
            ctl.prepare()
        else:
            ctl.step(np.asarray(tr.x_measured[k]), decks[k], k * float(sc.ts))
    base = _stats(ctl.stats["latency_s"])
    print(f"baseline Controller (1 vehicle): start-up {start:.1f} s, compute median / p99 / max "
          f"{base['median'] * 1e3:.3f} / {base['p99'] * 1e3:.3f} / {base['max'] * 1e3:.3f} ms")
    extra = (" preparation median / p99 (ms) | period (both) median / p99 / max (ms) |"
             if args.split else "")
    print("| n | start-up (s) | compute median (ms) | p99 (ms) | max (ms) | median / baseline | "
          "per vehicle (ms) | simulate_fleet (ms / step) |" + extra)
    print("|---|---|---|---|---|---|---|---|" + ("---|---|" if args.split else ""))
    for n in args.n:
        fl = qj.fleet("landing_l1_ge", n=n)
        tf = qj.simulate_fleet(fl, cfg)
        jax.block_until_ready(tf.x)
        t0 = time.perf_counter()  # the compiled loop again: its cost a step, the plant included
        jax.block_until_ready(qj.simulate_fleet(fl, cfg).x)
        sim = (time.perf_counter() - t0) / args.steps
        t0 = time.perf_counter()
        fc = qj.FleetController(fl, cfg)
        start = time.perf_counter() - t0
        decks = _decks(tf.t[0], jax.tree.map(lambda a: a[0], fl.vehicles.env))
        y = np.asarray(tf.x_measured)
        for k in range(args.steps):
            if args.split:
                fc.feedback(y[:, k], decks[k])
                fc.prepare()
            else:
                fc.step(y[:, k], decks[k])
        s = _stats(fc.stats["latency_s"])
        row = (f"| {n} | {start:.1f} | {s['median'] * 1e3:.3f} | {s['p99'] * 1e3:.3f} | "
               f"{s['max'] * 1e3:.3f} | {s['median'] / base['median']:.2f} | "
               f"{s['median'] * 1e3 / n:.3f} | {sim * 1e3:.3f} |")
        if args.split:
            p = _stats(fc.stats["prepare_s"])
            both = _stats(np.add(fc.stats["feedback_s"], fc.stats["prepare_s"]))
            row += (f" {p['median'] * 1e3:.3f} / {p['p99'] * 1e3:.3f} | "
                    f"{both['median'] * 1e3:.3f} / {both['p99'] * 1e3:.3f} / "
                    f"{both['max'] * 1e3:.3f} |")
        print(row)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
