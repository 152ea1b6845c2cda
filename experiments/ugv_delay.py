"""The landing when the UGV's report reaches the controller late (``ugv_delay``), and the
leader-follower controller that leads the report by the age it assumes (``assumed_ugv_delay``).

    python experiments/ugv_delay.py          # ~2 min on 2 cores

The thesis' landing with ground effect and the L1 (N = 100, 10 s) at 0.5 and 1.5 m/s with the
UGV's report 0, 20 and 50 ms late, the controller taking the report as the present or leading it
by the true age, and the cooperative landing at 0.5 m/s with the same delays (the joint NMPC
reads the late state as it is). Errors are against the true deck (the trajectory's reference is
the true target; the controller saw the report). Settled: within 5 cm of it over the last 2 s.
"""

from __future__ import annotations

import argparse
import os

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from _results import write_results  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

DELAYS = (0, 2, 5)  # control steps of 10 ms


def _table(labels, tr, ts):
    ms = jax.vmap(lambda t: qj.run_metrics(t, ts))(tr)
    err = np.linalg.norm(np.asarray(tr.x[:, -1, :3] - tr.p_ref[:, -1, :3]), axis=-1)
    rows = []
    for i, lab in enumerate(labels):
        st = float(np.asarray(ms["settling_time_s"])[i])
        rows.append(dict(lab, final_error_mm=round(float(err[i]) * 1e3, 2),
                         settled=bool(np.asarray(ms["settled"])[i]),
                         settling_time_s=None if np.isnan(st) else round(st, 2)))
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results"))
    args = ap.parse_args(argv)
    cfg = qj.SimConfig(steps=1000, horizon=100)
    labels, lanes = [], []
    for speed in (0.5, 1.5):
        for d in DELAYS:
            for lead in (False, True):
                if lead and d == 0:
                    continue
                labels.append(dict(world="leader-follower", speed=speed, delay_ms=10 * d,
                                   lead_ms=10 * d if lead else 0))
                lanes.append(qj.scenario("landing_l1_ge", speed=speed, ugv_delay=d,
                                         assumed_ugv_delay=0.01 * d if lead else 0.0))
    rows = _table(labels, qj.simulate_batch(stack(lanes), cfg), 0.01)
    coop = [qj.scenario("landing_l1_ge", cooperative=True, ugv_delay=d) for d in DELAYS]
    rows += _table([dict(world="cooperative", speed=0.5, delay_ms=10 * d, lead_ms=0)
                    for d in DELAYS], qj.simulate_batch(stack(coop), cfg), 0.01)
    lines = ["| UGV | speed (m/s) | report late by (ms) | controller leads it by (ms) | final "
             "error (mm) | settled | settling time (s) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        st = "-" if r["settling_time_s"] is None else f"{r['settling_time_s']:.2f}"
        lines.append(f"| {r['world']} | {r['speed']} | {r['delay_ms']} | {r['lead_ms']} | "
                     f"{r['final_error_mm']:.1f} | {'yes' if r['settled'] else 'no'} | {st} |")
    write_results(args.out, "ugv_delay", lines, dict(steps=cfg.steps, horizon=cfg.horizon,
                                                    rows=rows))


if __name__ == "__main__":
    main()
