"""The price of distributing: the fleet's plans at one instant, centralised against distributed.

Two vehicles 0.3 m apart over the deck, 0.55 m up, each bound for the pad on the other's side
(their straight paths cross at once). At that instant:

* ``joint``: the centralised OCP of both (``quadjax.fleet_ocp.joint_plan``: 26 states, 8 inputs,
  the separation and downwash rows of the pair), solved to convergence;
* ``priority`` / ``jacobi``: the fleet's own scheme iterated to a fixed point
  (``quadjax.fleet_ocp.distributed_plan``: every vehicle's converged OCP against the other's plan
  of the round before, 10 rounds);
* ``none``: each vehicle's own optimum, ignoring the other (the lower bound of the cost).

    python experiments/fleet_centralised.py            # N = 60, about 5 min on 2 cores

Writes experiments/results/fleet_centralised.md.
"""

from __future__ import annotations

import argparse
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import quadjax as qj  # noqa: E402
from quadjax.fleet_ocp import distributed_plan, joint_plan  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
CROSS = dict(pads=[[0.0, -0.25], [0.0, 0.25]],
             start_offsets=[[-2.0, 0.15, -4.45], [-2.0, -0.15, -4.45]], slot_gap=0.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=60)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    args = ap.parse_args(argv)
    cfg = qj.SolverConfig(horizon=args.horizon)
    rows = []
    joint_total = None
    for name in ("joint", "priority", "jacobi", "none"):
        fl = qj.fleet("landing_l1_ge", 2, scheme="priority" if name == "joint" else name, **CROSS)
        t0 = time.perf_counter()
        plan = (joint_plan if name == "joint" else distributed_plan)(fl, fl.vehicles.x0, 0.0, cfg)
        plan = jax.device_get(plan)
        wall = time.perf_counter() - t0
        total = float(plan.total)
        joint_total = total if name == "joint" else joint_total
        rows.append(
            f"| {name} | {total:.1f} | {total / joint_total - 1:+.1%} | "
            f"{float(plan.cost[0]):.1f} / {float(plan.cost[1]):.1f} | "
            f"{float(plan.min_distance):.4f} | {float(plan.max_violation):.2e} | {wall:.0f} |"
        )
        print(rows[-1], flush=True)
    head = [
        "# Centralised against distributed plans at one instant",
        "",
        f"`python experiments/fleet_centralised.py --horizon {args.horizon}` (float64, 2-core CPU; "
        "the time includes compiling). Two vehicles 0.3 m apart, 0.55 m above the ground (0.30 m above the deck), each bound "
        "for the pad on the other's side; the plans' least distance must be at least 0.25 m "
        "(separation 0.2 m + margin 0.05 m).",
        "",
        "| plan | total cost | vs joint | cost of vehicle 0 / 1 | least planned distance (m) | "
        "largest constraint value | s |",
        "|---|---|---|---|---|---|---|",
    ]
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fleet_centralised.md").write_text("\n".join(head + rows) + "\n")
    print("\n".join(head + rows))


if __name__ == "__main__":
    main()
