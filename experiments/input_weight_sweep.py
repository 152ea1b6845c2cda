"""Sweep the NMPC input weight R (and its reference) over the chapter-5 scenarios in one vmapped run.

The thesis gives no input weight R. This experiment shows how the choice changes the outcome of
every scenario, which is how the default ``r = 1000`` (on the deviation from hover) was picked:

    python experiments/input_weight_sweep.py --out out/sweep_r            # ~5 min on 2 cores
    python experiments/input_weight_sweep.py --r 1,1000 --duration 5      # quicker

Writes ``results.json`` (r, u_ref -> scenario -> metrics), ``summary.md`` and ``sweep_r.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.metrics import to_records  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

NAMES = [
    "landing_nmpc",
    "landing_nmpc_ge",
    "landing_l1_ge",
    "heavy_nmpc_ge",
    "heavy_l1_ge",
    "rotor_nmpc_ge",
    "rotor_l1_ge",
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--r", default="1,30,100,300,1000", help="comma-separated input weights (N^-2)")
    ap.add_argument("--u-ref", default="hover,zero", help="comma-separated: hover and/or zero")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", default="out/sweep_r")
    args = ap.parse_args(argv)
    rs = [float(v) for v in args.r.split(",")]
    urefs = args.u_ref.split(",")
    combos = [(r, u) for u in urefs for r in rs]
    items, labels = [], []
    for r, u in combos:
        for n in NAMES:
            items.append(qj.scenario(n, r=r, u_ref=u))
            labels.append((r, u, n))
    batch = stack(items)
    config = qj.SimConfig(steps=int(round(args.duration / 0.01)))
    print(
        f"{len(items)} closed-loop runs ({len(combos)} weightings x {len(NAMES)} scenarios), "
        f"{config.steps} steps each, one vmapped call ...",
        flush=True,
    )
    t0 = time.perf_counter()
    trajs = qj.simulate_batch(batch, config)
    jax.block_until_ready(trajs)
    wall = time.perf_counter() - t0
    recs = to_records([f"{r}|{u}|{n}" for r, u, n in labels], trajs, 0.01)
    results = {}
    for (r, u, n), key in zip(labels, recs, strict=True):
        results.setdefault(f"r={r:g}, u_ref={u}", {})[n] = recs[key]
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "results.json"), "w") as f:
        json.dump(results, f, indent=2)

    def cell(m):
        if m["outcome"] != "flying":
            return f"{m['outcome']} @ {m['event_time_s']:.2f} s"
        return f"e_ss {m['steady_altitude_error_m'] * 1e3:.2f} mm, os {m['max_overshoot_m'] * 1e3:.1f} mm"

    lines = [
        f"# Input-weight sweep ({len(items)} runs in {wall:.0f} s, compile included)",
        "",
        "| weighting | " + " | ".join(NAMES) + " |",
        "|---" * (len(NAMES) + 1) + "|",
    ]
    for k, row in results.items():
        lines.append(f"| {k} | " + " | ".join(cell(row[n]) for n in NAMES) + " |")
    lines += [
        "",
        "e_ss: steady altitude error (mean over the last 2 s); os: overshoot past the reference "
        "altitude; an event means the run ended in a crash (touchdown faster than 0.5 m/s), a "
        "landing, or a divergence (tilt past 90 degrees).",
    ]
    text = "\n".join(lines) + "\n"
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(text)
    print(text)

    fig, ax = plt.subplots(1, len(urefs), figsize=(6 * len(urefs), 4), squeeze=False)
    for j, u in enumerate(urefs):
        for i, (r, uu, n) in enumerate(labels):
            if uu != u or n not in ("landing_nmpc", "landing_nmpc_ge"):
                continue
            z = np.asarray(trajs.x[i, :, 2] - trajs.p_ref[i, :, 2])
            ax[0, j].plot(
                np.asarray(trajs.t[i]),
                z,
                label=f"{n}, r={r:g}",
                ls="-" if n == "landing_nmpc" else "--",
            )
        ax[0, j].set_ylim(-0.05, 0.1)
        ax[0, j].set_title(f"altitude error, u_ref = {u}")
        ax[0, j].set_xlabel("time (s)")
        ax[0, j].grid(alpha=0.3)
        ax[0, j].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(args.out, "sweep_r.png"), dpi=110)
    print(f"wrote {args.out}/results.json, summary.md, sweep_r.png")


if __name__ == "__main__":
    main()
