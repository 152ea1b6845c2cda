"""A fair cooperative study: landing time against how far the UGV falls behind its route.

    python experiments/cooperative_tradeoff.py [--horizon 100] [--duration 12] [--out DIR]

The case where cooperation decides (docs/results.md, "The UGV helps"): the UGV's mission is
3 m/s, the quadrotor's tilt is limited to 5 deg, ground effect and the L1 on. Arms:

- leader-follower, the thesis' (the UGV keeps 3 m/s);
- leader-follower with a scripted slow-down: the UGV brakes at 1 m/s^2 from t = 0 to v (2, 1.5,
  1 m/s) and holds it (``brake_decel``, ``brake_to``): the quadrotor is told (its reference is
  the UGV's motion), but nobody plans it;
- cooperative (one NMPC plans both) over the route weight (1 ... 100), with a UGV plant equal to
  its prediction model, and with a UGV plant unlike it: a drivetrain lagging by 0.3 s and a top
  speed of 3.2 m/s (``ugv_drive_lag``, ``ugv_speed_max``).

Per run: the landing time (settling within 5 cm, ``run_metrics``), the route lag (how far the
UGV is behind where 3 m/s would have taken it, at the landing time and at the end), its top
speed and the steady altitude error. Writes ``cooperative_tradeoff.md`` / ``.json`` into
``--out`` (default experiments/results) and ``cooperative_tradeoff.png`` into docs/figures.
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from _results import write_results  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

SPEED = 3.0
BASE = dict(speed=SPEED, tilt_limit=5.0)
SLOWDOWNS = (2.0, 1.5, 1.0)
WEIGHTS = (1.0, 3.0, 10.0, 30.0, 100.0)
REAL_UGV = dict(ugv_drive_lag=0.3, ugv_speed_max=3.2)


def _arms():
    lf = [("leader-follower", "3 m/s kept", {})]
    lf += [("leader-follower, scripted slow-down", f"to {v:g} m/s",
            dict(maneuver_time=0.0, brake_decel=1.0, brake_to=v)) for v in SLOWDOWNS]
    coop = [("cooperative, UGV plant = its model", f"route weight {w:g}",
             dict(ugv_route_weight=w)) for w in WEIGHTS]
    coop += [("cooperative, lagging UGV (0.3 s, 3.2 m/s top)", f"route weight {w:g}",
              dict(ugv_route_weight=w, **REAL_UGV)) for w in WEIGHTS]
    return lf, coop


def _run(rows, cooperative, cfg, ts):
    lanes = [qj.scenario("landing_l1_ge", cooperative=cooperative, **BASE, **kw)
             for _, _, kw in rows]
    trs = qj.simulate_batch(stack(lanes), cfg)
    ms = jax.vmap(lambda tr: qj.run_metrics(tr, ts))(trs)
    ms = {k: np.asarray(v) for k, v in ms.items() if np.ndim(v) == 1}
    t = np.asarray(trs.t[0])
    if cooperative:
        xy = np.asarray(trs.ugv)[:, :, :2]
        speed = np.asarray(trs.ugv)[:, :, 3]
    else:
        xy = np.stack([np.asarray(jax.vmap(lambda s, sc=sc: qj.environment.ugv_position(
            s, sc.env))(trs.t[0]))[:, :2] for sc in lanes])
        speed = np.linalg.norm(np.diff(xy, axis=1), axis=-1) / ts
    start = np.asarray(lanes[0].env.ugv_position0[:2])
    route = start + SPEED * t[:, None] * np.array([1.0, 0.0])
    lag = np.linalg.norm(route[None] - xy, axis=-1)
    out = []
    for i, (arm, case, _) in enumerate(rows):
        ts_land = ms["settling_time_s"][i]
        k = int(round(ts_land / ts)) if np.isfinite(ts_land) else None
        out.append(dict(
            arm=arm, case=case, landing_time_s=float(ts_land),
            route_lag_at_landing_m=None if k is None else float(lag[i, k]),
            route_lag_end_m=float(lag[i, -1]), top_speed_mps=float(np.max(speed[i])),
            steady_altitude_error_mm=float(1e3 * ms["steady_altitude_error_m"][i]),
            final_position_error_mm=float(1e3 * ms["final_position_error_m"][i]),
            status=qj.STATUS.names[int(ms["outcome"][i])],
        ))
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--duration", type=float, default=12.0)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    ap.add_argument("--figure", default=os.path.join(os.path.dirname(__file__), "..", "docs",
                                                     "figures", "cooperative_tradeoff.png"))
    args = ap.parse_args()
    ts = 0.01
    cfg = qj.SimConfig(steps=int(round(args.duration / ts)), horizon=args.horizon)
    lf, coop = _arms()
    t0 = time.time()
    results = _run(lf, False, cfg, ts)
    print(f"leader-follower: {time.time() - t0:.0f} s", flush=True)
    results += _run(coop, True, cfg, ts)
    print(f"cooperative: {time.time() - t0:.0f} s", flush=True)

    def mm(v):
        return "-" if v is None else f"{v:.2f}"

    lines = [
        f"The 3 m/s landing with a 5 deg tilt limit (`python experiments/cooperative_tradeoff.py`;"
        f" N = {args.horizon}, {args.duration:g} s, float64, the nominal start). Route lag: how far "
        "the UGV is behind where 3 m/s would have taken it (m).",
        "",
        "| arm | case | landing time (s) | route lag at landing (m) | route lag at the end (m) | "
        "UGV top speed (m/s) | steady altitude error (mm) | status |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| {r['arm']} | {r['case']} | {r['landing_time_s']:.2f} | "
            f"{mm(r['route_lag_at_landing_m'])} | {r['route_lag_end_m']:.2f} | "
            f"{r['top_speed_mps']:.2f} | {r['steady_altitude_error_mm']:.3g} | {r['status']} |")
    lines += ["", f"{time.time() - t0:.0f} s on this machine, compiling included."]
    write_results(args.out, "cooperative_tradeoff", lines, results)

    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for arm, marker in (("leader-follower", "s"), ("leader-follower, scripted slow-down", "^"),
                        ("cooperative, UGV plant = its model", "o"),
                        ("cooperative, lagging UGV (0.3 s, 3.2 m/s top)", "D")):
        pts = [(r["route_lag_at_landing_m"], r["landing_time_s"], r["case"]) for r in results
               if r["arm"] == arm and r["route_lag_at_landing_m"] is not None]
        if not pts:
            continue
        x, y, labels = zip(*pts, strict=True)
        ax.plot(x, y, marker=marker, ls="-" if arm.startswith("coop") else ":", label=arm)
        for xi, yi, lab in zip(x, y, labels, strict=True):
            ax.annotate(lab.replace("route weight ", "w="), (xi, yi), fontsize=7,
                        xytext=(3, 3), textcoords="offset points")
    ax.set_xlabel("route lag at landing (m)")
    ax.set_ylabel("landing time (s)")
    ax.set_title("UGV at 3 m/s, 5 deg tilt limit: landing time vs route lag")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.figure)), exist_ok=True)
    fig.savefig(args.figure, dpi=120)
    print(f"wrote {args.figure}")


if __name__ == "__main__":
    main()
