"""``quadjax.Controller`` stepped as a robot's loop would (a timing, not a test).

``python benchmarks/bench_controller.py [--steps 2000] [--horizon 100] [--paced] [--split]
[--sync-dispatch] [--rehearse-ms 0.3]``

Builds the controller of ``landing_l1_ge`` (float64, N = 100, one RTI a step: the closed loop's
solver), replays the measurements of a ``simulate`` run of the same scenario into it, and prints:

* start-up: ``Controller(...)`` to the object ready (both programs compiled, the initial
  converged solve done), with the JAX compilation cache as the environment sets it;
* per-step latency (measurement in, command out: the whole step, the RTI and the L1) median, p99
  and max over ``--steps`` calls, and the calls that took longer than the 10 ms period;
* ``--paced``: the same with each call started on a 100 Hz wall clock (``time.sleep`` to the next
  tick), as a real loop runs it; the baseline is the unpaced run in the same process;
* ``--split``: the split real-time iteration's feedback phase (measurement in, command out) and
  its preparation phase (after the command), each timed;
* ``--sync-dispatch``: JAX's CPU programs run on the calling thread
  (``jax_cpu_enable_async_dispatch`` off, as ``quadjax realtime``'s controller sets it), not
  handed to a worker thread (compare two runs, with and without);
* ``--rehearse-ms L``: paced and split, ``Controller.rehearse()`` ``L`` ms before each tick
  (the feedback program run on the last inputs, its result discarded); a third split row.

The baseline for the ratio is the hand-built step of the issue this object replaced: the
unbatched ``simulate`` of the same scenario, per control step (its wall time / steps), run in the
same process.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.environment import ugv_position  # noqa: E402
from quadjax.provenance import provenance  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--paced", action="store_true", help="also run on a 100 Hz wall clock")
    ap.add_argument("--split", action="store_true",
                    help="also the split real-time iteration (SimConfig(rti_split=True)): its "
                    "feedback and preparation phases")
    ap.add_argument("--rehearse-ms", type=float, default=0.0,
                    help="paced split runs: also one rehearsing this long before each tick")
    ap.add_argument("--sync-dispatch", action="store_true",
                    help="JAX's CPU programs on the calling thread (no async dispatch)")
    args = ap.parse_args(argv)
    if args.sync_dispatch:
        jax.config.update("jax_cpu_enable_async_dispatch", False)
    steps = args.steps
    cfg = qj.SimConfig(steps=min(steps, 1000), horizon=args.horizon)
    sc = qj.scenario("landing_l1_ge")
    t0 = time.perf_counter()
    ctl = qj.Controller(sc, cfg)
    startup = time.perf_counter() - t0
    tr = qj.simulate(sc, cfg)
    jax.block_until_ready(tr)
    t0 = time.perf_counter()
    jax.block_until_ready(qj.simulate(sc, cfg))
    per_step_sim = (time.perf_counter() - t0) / cfg.steps
    xs = np.asarray(tr.x_measured)
    decks = np.asarray(jax.vmap(lambda t: ugv_position(t, sc.env))(np.arange(cfg.steps) * 0.01))

    def run(ctl, paced, xs=xs, lead=0.0):
        ctl.reset()
        tick = time.perf_counter()
        for k in range(steps):
            if paced:
                tick += ctl.ts
                if lead:
                    time.sleep(max(0.0, tick - lead - time.perf_counter()))
                    ctl.rehearse()
                time.sleep(max(0.0, tick - time.perf_counter()))
            j = k % cfg.steps
            if ctl.split:  # the command, then the preparation (as a robot's loop, after sending)
                ctl.feedback(xs[j], decks[j], 0.01 * k)
                ctl.prepare()
            else:
                ctl.step(xs[j], decks[j], 0.01 * k)
        return ctl.latency(), ctl.stats["misses"]

    rows = [("joint step, unpaced", *run(ctl, False))]
    if args.paced:
        rows.append(("joint step, paced 100 Hz", *run(ctl, True)))
    if args.split:
        split_cfg = qj.SimConfig(steps=cfg.steps, horizon=args.horizon, rti_split=True)
        t0 = time.perf_counter()
        sctl = qj.Controller(sc, split_cfg)
        split_startup = time.perf_counter() - t0
        sxs = np.asarray(qj.simulate(sc, split_cfg).x_measured)
        modes = [(False, 0.0)] + ([(True, 0.0)] if args.paced else [])
        if args.paced and args.rehearse_ms:
            modes.append((True, args.rehearse_ms * 1e-3))
        for paced, lead in modes:
            lat, misses = run(sctl, paced, sxs, lead)
            prep = np.asarray(sctl.stats["prepare_s"])
            label = "paced 100 Hz" if paced else "unpaced"
            if lead:
                label += f", rehearsed {args.rehearse_ms:g} ms before"
            rows.append((f"split: feedback phase, {label}", lat, misses))
            rows.append((f"split: preparation phase, {label}",
                         dict(median=float(np.median(prep)), p99=float(np.percentile(prep, 99)),
                              max=float(prep.max())), int((prep > sctl.ts).sum())))
    cpu = provenance()["cpu"]
    print(f"quadjax.Controller, landing_l1_ge, N = {args.horizon}, float64, {steps} steps, {cpu}, "
          f"dispatch {'sync' if args.sync_dispatch else 'async'}")
    print(f"start-up (compile + initial solve): {startup:.2f} s; simulate per control step "
          f"(the whole loop, baseline): {per_step_sim * 1e3:.3f} ms")
    if args.split:
        print(f"start-up of the split controller: {split_startup:.2f} s")
    print("| run | median (ms) | p99 (ms) | max (ms) | calls over 10 ms | median / simulate's step |")
    print("|---|---|---|---|---|---|")
    for name, lat, misses in rows:
        print(f"| {name} | {lat['median'] * 1e3:.3f} | {lat['p99'] * 1e3:.3f} | "
              f"{lat['max'] * 1e3:.3f} | {misses} | {lat['median'] / per_step_sim:.2f}x |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
