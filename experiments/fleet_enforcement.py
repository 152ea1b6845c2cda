"""Is the fleet's separation bound's ``eps`` zero? The crossing pair of tests/test_fleet.py with
1, 2, 4 and 8 multiplier updates per control step (``SolverConfig.al_rti_iters``), with and
without the L1, with no faulty vehicle, the leading one faulty or the yielding one faulty (rotor
4 at 50 %, the thesis' 5.5 fault, which the NMPC does not know): per vehicle the steps whose
solve ended with its rows unmet, the least distance, the outcome, and the compute per step
(docs/fleet.md, "Enforcing the rows").

    python experiments/fleet_enforcement.py          # ~12 min on 2 cores (10-s runs)
    python experiments/fleet_enforcement.py --rti-iters 3 --updates 1 4   # 3 iterations an update
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

from _results import write_results  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.fleets import FLEET_OUTCOMES, fleet_metrics, without_l1  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

CROSSING = dict(pads=[[0.0, -0.25], [0.0, 0.25]],
                start_offsets=[[0.0, 0.6, 0.0], [0.0, -0.6, 0.0]], slot_gap=0.0,
                collision_distance=0.15)
FAULT = {"rotor4": 0.5}
FAULTY = {"none": None, "leader": 0, "yielder": 1}


def _fleets():
    cells, fleets = [], []
    for l1 in (True, False):
        for who, i in FAULTY.items():
            vehicles = [dict(FAULT) if k == i else {} for k in range(2)]
            fl = qj.fleet("landing_l1_ge", n=2, vehicles=vehicles, **CROSSING)
            if not l1:  # the same fleet with the L1 switched off (its gain a value)
                fl = without_l1(fl)
            cells.append((l1, who))
            fleets.append(fl)
    return cells, fleets


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--rti-iters", type=int, default=1,
                    help="Gauss-Newton iterations per multiplier update (default 1)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args(argv)
    cells, fleets = _fleets()
    batch = stack(fleets)
    rows = []
    for k in args.updates:
        cfg = qj.SimConfig(steps=args.steps, horizon=40, init_iters=20,
                           solver=qj.SolverConfig(mode="rti", linearize="auto", horizon=40,
                                                  al_rti_iters=k, rti_iters=args.rti_iters))
        tr = qj.simulate_fleet_batch(batch, cfg)  # compiles
        jax.block_until_ready(tr.x)
        t0 = time.perf_counter()
        tr = qj.simulate_fleet_batch(batch, cfg)
        jax.block_until_ready(tr.x)
        wall = time.perf_counter() - t0
        m = jax.vmap(lambda t, f: fleet_metrics(t, f))(tr, batch)
        per_step_ms = wall / args.steps / len(fleets) * 1e3
        for c, (l1, who) in enumerate(cells):
            rows.append(dict(
                al_rti_iters=k, rti_iters=args.rti_iters, l1=l1, faulty=who,
                rows_unmet_leader=int(m["rows_unmet_steps"][c, 0]),
                rows_unmet_yielder=int(m["rows_unmet_steps"][c, 1]),
                min_distance_m=round(float(m["min_distance_m"][c]), 4),
                outcome=FLEET_OUTCOMES[int(m["fleet_outcome"][c])],
                lost=int(m["lost"][c]),
                fleet_step_ms=round(per_step_ms, 2),
            ))
        print(f"{k} updates: {per_step_ms:.2f} ms a fleet step (batch of {len(fleets)})",
              flush=True)
    lines = [f"| updates a step | L1 | faulty vehicle | steps with rows unmet (leader / yielder, "
             f"of {args.steps}) | least distance (m) | vehicles lost | outcome | ms a fleet step |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['al_rti_iters']} | {'on' if r['l1'] else 'off'} | {r['faulty']} | "
                     f"{r['rows_unmet_leader']} / {r['rows_unmet_yielder']} | "
                     f"{r['min_distance_m']:.4f} | {r['lost']} | {r['outcome']} | "
                     f"{r['fleet_step_ms']} |")
    name = "fleet_enforcement" + ("" if args.rti_iters == 1 else f"_rti{args.rti_iters}")
    write_results(args.out, name, lines, dict(steps=args.steps, horizon=40, updates=args.updates,
                                              rti_iters=args.rti_iters, rows=rows))


if __name__ == "__main__":
    main()
