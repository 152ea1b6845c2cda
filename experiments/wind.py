"""Real wind: the plant's drag on its airspeed, a mean crosswind and Dryden-form turbulence.

    python experiments/wind.py [--horizon 100] [--duration 10] [--out DIR]

The 0.5 m/s landing with ground effect in a 3 m/s crosswind (world y), with and without
turbulence (1 m/s per axis, length scale 5 m: ``quadjax.environment.turbulence``), for the
vehicle's linear drag of Table 5.1 (4e-4 N s/m: the wind barely reaches it) and a vehicle with
rotor drag (0.01 N s/m, model and plant). Arms: the NMPC alone, the thesis' NMPC + L1, and the
offset-free NMPC + L1 (the L1's unmatched estimate as a known force of the prediction). Per run,
over the last 2 s: the mean lateral offset (y), the RMS position error, the steady altitude
error; the largest tilt; settled within 5 cm and within 2 cm (the final position error).
Writes ``wind.md`` / ``wind.json`` into ``--out`` (default experiments/results).
"""

from __future__ import annotations

import argparse
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _results import write_results  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

WIND = (0.0, 3.0, 0.0)
CASES = [
    ("3 m/s crosswind, C_d 0.01", dict(wind_velocity=WIND, drag=0.01)),
    ("3 m/s + turbulence 1 m/s, C_d 0.01", dict(wind_velocity=WIND, turbulence_std=1.0,
                                                 drag=0.01)),
    ("3 m/s + turbulence 1 m/s, C_d 4e-4 (Table 5.1)", dict(wind_velocity=WIND,
                                                             turbulence_std=1.0)),
    ("still air, C_d 0.01", dict(drag=0.01)),
]
ARMS = [("NMPC", "landing_nmpc_ge", {}), ("NMPC + L1", "landing_l1_ge", {}),
        ("offset-free NMPC + L1", "landing_l1_ge", {"offset_free": True})]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    ts = 0.01
    cfg = qj.SimConfig(steps=int(round(args.duration / ts)), horizon=args.horizon)
    window = int(round(2.0 / ts))
    t0 = time.time()
    rows, record = [], {}
    for of in (False, True):
        arms = [a for a in ARMS if bool(a[2].get("offset_free")) == of]
        lanes, labels = [], []
        for case, kw in CASES:
            for arm, name, extra in arms:
                lanes.append(qj.scenario(name, **kw, **extra))
                labels.append((case, arm))
        trs = qj.simulate_batch(stack(lanes), cfg)
        ms = jax.vmap(lambda tr: qj.run_metrics(tr, ts))(trs)
        ms = {k: np.asarray(v) for k, v in ms.items() if np.ndim(v) == 1}
        err = np.asarray(trs.x[:, -window:, :3] - trs.p_ref[:, -window:])
        for i, (case, arm) in enumerate(labels):
            m = dict(
                lateral_offset_mm=float(1e3 * err[i, :, 1].mean()),
                rms_error_mm=float(1e3 * np.sqrt(np.mean(np.sum(err[i] ** 2, axis=-1)))),
                steady_altitude_error_mm=float(1e3 * ms["steady_altitude_error_m"][i]),
                final_position_error_mm=float(1e3 * ms["final_position_error_m"][i]),
                max_tilt_deg=float(ms["max_tilt_deg"][i]),
                settled_5cm=bool(np.isfinite(ms["settling_time_s"][i])
                                 and ms["final_position_error_m"][i] < 0.05),
                within_2cm=bool(ms["final_position_error_m"][i] < 0.02),
                status=qj.STATUS.names[int(ms["outcome"][i])],
            )
            record[f"{case} / {arm}"] = m
            rows.append((case, arm, m))
        print(f"{'offset-free' if of else 'stock'}: {time.time() - t0:.0f} s", flush=True)
    order = {c: i for i, (c, _) in enumerate(CASES)}
    rows.sort(key=lambda r: (order[r[0]], [a for a, _, _ in ARMS].index(r[1])))
    lines = [
        f"Landing in wind (`python experiments/wind.py`; N = {args.horizon}, "
        f"{args.duration:g} s, float64, the nominal start). The last 2 s: mean lateral offset, RMS "
        "position error, steady altitude error (mm).",
        "",
        "| case | controller | lateral offset | RMS error | altitude error | final error | max tilt "
        "(deg) | settled (5 cm) | within 2 cm | status |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for case, arm, m in rows:
        lines.append(
            f"| {case} | {arm} | {m['lateral_offset_mm']:.3g} | {m['rms_error_mm']:.3g} | "
            f"{m['steady_altitude_error_mm']:.3g} | {m['final_position_error_mm']:.3g} | "
            f"{m['max_tilt_deg']:.3g} | {'yes' if m['settled_5cm'] else '**no**'} | "
            f"{'yes' if m['within_2cm'] else '**no**'} | {m['status']} |")
    lines += ["", f"{time.time() - t0:.0f} s on this machine, compiling included."]
    write_results(args.out, "wind", lines, record)


if __name__ == "__main__":
    main()
