"""The delay-aware controller when its assumed delay is wrong, and when the delay jitters.

    python experiments/delay_mismatch.py [--horizon 100] [--duration 10] [--r R] [--l1-cutoff W]
                                         [--out DIR]

The 0.5 m/s landing with ground effect (``delay*_aware_*_ge``), the plant's measurement late by
``measurement_delay`` control steps (the truth: 20 ms or 50 ms), the controller predicting over
its own ``assumed_delay`` (s) instead: the delay it was told, the truth +-5 ms, +-10 ms (one
control step) and +-20 ms, and the thesis' controller (assumed 0). A jittered plant (each sample
late by 50 ms + U{0, 10 ms}) against the two assumptions at its ends. NMPC + L1 and the NMPC
alone, one batch per delay structure. A run succeeds when it ends within 5 cm of its reference,
settled (the settling time of ``run_metrics``), and its error is not growing (``diverging``).
Writes ``delay_mismatch.json`` and ``delay_mismatch.md`` (the table; with ``--r`` or
``--l1-cutoff`` their values in the names) into ``--out`` (default experiments/results).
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

#: (plant delay in steps, its jitter in steps, assumed delays in ms)
CASES = [
    (2, 0, (0, 10, 15, 20, 25, 30, 40)),
    (5, 0, (0, 30, 40, 45, 50, 55, 60, 70)),
    (5, 1, (50, 55, 60)),
]


def _lanes(ctrl, extra):
    rows, lanes = [], []
    for delay, jitter, assumed in CASES:
        for a in assumed:
            rows.append((delay, jitter, a))
            lanes.append(qj.scenario(f"delay_aware_{ctrl}_ge", measurement_delay=delay,
                                     delay_jitter=jitter, assumed_delay=a / 1000.0, **extra))
    return rows, lanes


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--r", type=float, default=None,
                    help="the input weight (default: the scenario's, 1000 N^-2)")
    ap.add_argument("--l1-cutoff", type=float, default=None, help="the L1's cutoff (rad/s)")
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args()
    ts = 0.01
    cfg = qj.SimConfig(steps=int(round(args.duration / ts)), horizon=args.horizon)
    extra = {k: v for k, v in (("r", args.r), ("l1_cutoff", args.l1_cutoff)) if v is not None}
    name = "delay_mismatch" + "".join(f"_{k}{v:g}" for k, v in extra.items())
    record, table = {}, []
    t0 = time.time()
    for ctrl, label in (("l1", "NMPC + L1"), ("nmpc", "NMPC")):
        rows, lanes = _lanes(ctrl, extra)
        trs = qj.simulate_batch(stack(lanes), cfg)
        ms = jax.vmap(lambda tr: qj.run_metrics(tr, ts))(trs)
        ms = {k: np.asarray(v) for k, v in ms.items() if np.ndim(v) == 1}
        for i, (delay, jitter, a) in enumerate(rows):
            m = {k: v[i].item() for k, v in ms.items()}
            ok = bool(np.isfinite(m["settling_time_s"]) and m["final_position_error_m"] < 0.05
                      and not m["diverging"])
            status = qj.STATUS.names[int(m["outcome"])]
            record[f"{label} / {delay * 10} ms + {jitter * 10} ms / assumed {a} ms"] = dict(
                m, success=ok, status=status)
            table.append((label, delay * 10, jitter * 10, a, ok, status, m))
        print(f"{label}: {len(rows)} runs, {time.time() - t0:.0f} s", flush=True)
    lines = [
        "Delay-aware landings with a wrong or jittered delay (`python "
        "experiments/delay_mismatch.py"
        + "".join(f" --{k.replace('_', '-')} {v:g}" for k, v in extra.items())
        + f"`; N = {args.horizon}, {args.duration:g} s, float64). "
        "Success: settled within 5 cm and not diverging; errors in mm.",
        "",
        "| controller | plant delay | jitter | assumed | success | status | settling time (s) | "
        "final position error | steady altitude error | max tilt (deg) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for label, d, j, a, ok, status, m in table:
        lines.append(
            f"| {label} | {d} ms | {j} ms | {a} ms{' (told)' if a == d and not j else ''} | "
            f"{'yes' if ok else '**no**'} | {status} | {m['settling_time_s']:.3g} | "
            f"{1e3 * m['final_position_error_m']:.3g} | "
            f"{1e3 * m['steady_altitude_error_m']:.3g} | {m['max_tilt_deg']:.3g} |")
    lines.append("")
    lines.append(f"{time.time() - t0:.0f} s on this machine, compiling included.")
    write_results(args.out, name, lines, record)


if __name__ == "__main__":
    main()
