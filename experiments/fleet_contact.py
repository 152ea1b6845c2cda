"""Fleets and the cooperative UGV on contact, in two engines.

    python experiments/fleet_contact.py [--out experiments/results] [--horizon 50]

Four vehicles land on (14 s) and take off from (6 s) the four pads of one deck with
``contact=True`` (every vehicle's touchdown mission on its own pad), in quadjax's plant
(``simulate_fleet``) and in MuJoCo (``quadjax.worlds.mujoco.fly_fleet``: one MuJoCo model, the
fleet's controllers one compiled object); a mixed fleet (vehicle 1 at double mass, vehicle 3 with
rotor 4 at 50 %) lands in both. Then the cooperative touchdown (the UGV a decision variable) at
the default friction and at ``friction = 0.05``, where the UGV's acceleration box
``BRAKE_SHARE mu g`` binds. Writes ``fleet_contact.md`` (the tables of docs/results.md) and
``fleet_contact.json`` into ``--out``. Needs ``pip install 'quadjax[mujoco]'``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.fleets import FLEET_OUTCOMES  # noqa: E402
from quadjax.reports import cell  # noqa: E402
from quadjax.worlds import mujoco as qm  # noqa: E402

#: label -> (mission, seconds, per-vehicle overrides)
FLEETS = {
    "landing": ("landing", 14.0, None),
    "takeoff": ("takeoff", 6.0, None),
    "mixed landing": ("landing", 14.0, [{}, {"mass_factor": 2.0}, {}, {"rotor4": 0.5}]),
}


def _fleet_row(label, engine, tr, fl, seconds):
    m = qj.fleet_metrics(jax.tree.map(jnp.asarray, tr), fl)
    status = [qj.STATUS.names[int(c)] for c in np.asarray(tr.status)[:, -1]]
    touch = tr.touch
    if fl.mission == "landing":
        when = np.asarray(touch.first_contact)
        speed = np.asarray(m["touchdown_vertical_speed_mps"])
    else:
        when = np.asarray(touch.liftoff)
        speed = np.full(fl.size, np.nan)
    return dict(
        fleet=label, engine=engine, seconds=seconds,
        outcome=FLEET_OUTCOMES[int(m["fleet_outcome"])],
        status=status,
        event_s=[float(v) for v in when],
        touchdown_speed_mps=[float(v) for v in speed],
        target_error_m=[float(v) for v in np.asarray(m["target_error_m"])],
        min_distance_m=float(m["min_distance_m"]),
        all_settled_time_s=float(m["all_settled_time_s"]),
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="experiments/results")
    ap.add_argument("--horizon", type=int, default=50)
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    ts = 0.01
    rows, gaps = [], {}
    for label, (mission, seconds, vehicles) in FLEETS.items():
        fl = qj.fleet("landing_l1_ge", n=4, mission=mission, contact=True, vehicles=vehicles)
        cfg = qj.SimConfig(steps=int(round(seconds / ts)), horizon=args.horizon)
        t0 = time.perf_counter()
        tq = qj.simulate_fleet(fl, cfg)
        jax.block_until_ready(tq.x)
        print(f"{label}: quadjax {time.perf_counter() - t0:.1f} s")
        t0 = time.perf_counter()
        tm = qm.fly_fleet(fl, cfg)
        print(f"{label}: mujoco {time.perf_counter() - t0:.1f} s")
        rows += [_fleet_row(label, "quadjax", tq, fl, seconds),
                 _fleet_row(label, "MuJoCo", tm, fl, seconds)]
        first = np.min(np.asarray(tq.touch.first_contact)) if mission == "landing" else \
            np.min(np.asarray(tq.touch.liftoff))
        t = np.asarray(tq.t[0])
        before = t < first - 0.1
        gap = np.abs(np.asarray(tm.x)[..., :3] - np.asarray(tq.x)[..., :3])
        gaps[label] = dict(before_contact_m=float(gap[:, before].max()) if before.any()
                           else float("nan"), whole_run_m=float(gap.max()))
    lines = ["| fleet | engine | outcome | status | touchdown / lift-off (s) | touchdown speed (m/s) "
             "| pad or station error (m) | min distance (m) | all resting since (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['fleet']} | {r['engine']} | {r['outcome']} | {', '.join(r['status'])} | "
            + " / ".join(cell(v) for v in r["event_s"]) + " | "
            + " / ".join(cell(v) for v in r["touchdown_speed_mps"]) + " | "
            + " / ".join(cell(v) for v in r["target_error_m"])
            + f" | {cell(r['min_distance_m'])} | {cell(r['all_settled_time_s'])} |")
    lines += ["", "| fleet | quadjax vs MuJoCo, before the first contact (m) | whole run (m) |",
              "|---|---|---|"]
    lines += [f"| {k} | {cell(v['before_contact_m'])} | {cell(v['whole_run_m'])} |"
              for k, v in gaps.items()]
    coop = []
    for mu in (0.6, 0.05):
        sc = qj.scenario("landing_l1_ge", cooperative=True, mission="touchdown", friction=mu)
        t0 = time.perf_counter()
        tr = qj.simulate(sc, qj.SimConfig(steps=1600, horizon=args.horizon))
        print(f"cooperative touchdown mu={mu}: {time.perf_counter() - t0:.1f} s")
        a = np.asarray(tr.u_ugv[:, 0])
        coop.append(dict(
            friction=mu, accel_box=float(sc.nmpc.prediction_model.ugv.accel_max),
            status=qj.STATUS.names[int(tr.status[-1])],
            touchdown_time_s=float(tr.touch.first_contact),
            touchdown_speed_mps=float(tr.touch.touchdown_vertical_speed),
            pad_error_m=float(tr.touch.pad_error), max_ugv_accel=float(np.abs(a).max()),
            ugv_speed_end=float(np.asarray(tr.ugv)[-1, 3]),
            vehicle_speed_end=float(np.asarray(tr.x)[-1, 7])))
    lines += ["", "| friction | UGV accel box (m/s^2) | status | touchdown (s) | touchdown speed "
              "(m/s) | pad error (m) | max UGV accel (m/s^2) | UGV / vehicle speed at 16 s (m/s) |",
              "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {c['friction']} | {cell(c['accel_box'])} | {c['status']} | "
              f"{cell(c['touchdown_time_s'])} | {cell(c['touchdown_speed_mps'])} | "
              f"{cell(c['pad_error_m'])} | {cell(c['max_ugv_accel'])} | "
              f"{cell(c['ugv_speed_end'])} / {cell(c['vehicle_speed_end'])} |" for c in coop]
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(args.out, "fleet_contact.md"), "w") as f:
        f.write(text)
    with open(os.path.join(args.out, "fleet_contact.json"), "w") as f:
        json.dump(dict(fleets=rows, gaps=gaps, cooperative=coop,
                       provenance=qj.provenance.provenance()), f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
