"""An NMPC that knows ground effect against an NMPC + L1 that learns it (section 5.2's landing).

The NMPC of the thesis predicts without ground effect; the L1 removes the steady altitude error it
causes. With models as values the other fix is one keyword: ``scenario(name,
predict_ground_effect=True)`` puts :class:`quadjax.GroundEffectModel` (the plant's (3.1.9) above
the deck) into the prediction. This runs both fixes on the 0.5 m/s landing, and the ground-effect
plant with a wrong rho (the model knows 8.6, the vehicle has 4.0) where only the L1 adapts:

    python experiments/predict_ground_effect.py --out out/predict_ge      # ~4 min on 2 cores

Writes ``results.json`` (case -> metrics), ``summary.md`` (a table) and ``altitude.png``.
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

#: (label, scenario, predict_ground_effect, overrides)
CASES = [
    ("NMPC", "landing_nmpc_ge", False, {}),
    ("NMPC + L1", "landing_l1_ge", False, {}),
    ("NMPC knowing ground effect", "landing_nmpc_ge", True, {}),
    ("NMPC knowing ground effect + L1", "landing_l1_ge", True, {}),
    ("NMPC knowing ground effect, plant rho 4", "landing_nmpc_ge", True, {"plant_rho": 4.0}),
    ("NMPC + L1, plant rho 4", "landing_l1_ge", False, {"plant_rho": 4.0}),
]
COLUMNS = [
    ("steady_altitude_error_m", "steady altitude error (m)", "{:.2e}"),
    ("max_overshoot_m", "overshoot (m)", "{:.4f}"),
    ("settling_time_s", "settling (s)", "{:.2f}"),
    ("outcome", "outcome", "{}"),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/predict_ge")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--horizon", type=int, default=100)
    a = ap.parse_args(argv)
    os.makedirs(a.out, exist_ok=True)
    config = qj.SimConfig(steps=int(round(a.duration / 0.01)), horizon=a.horizon)
    t0 = time.perf_counter()
    records, trajs = {}, {}
    # the stock prediction and the ground-effect prediction are different model structures:
    # one batch each
    for predict in (False, True):
        cases = [c for c in CASES if c[2] == predict]
        batch = stack([qj.scenario(n, predict_ground_effect=p, **kw) for _, n, p, kw in cases])
        tr = qj.simulate_batch(batch, config)
        labels = [c[0] for c in cases]
        records.update(to_records(labels, tr, 0.01))
        for i, label in enumerate(labels):
            trajs[label] = jax.tree.map(lambda x, i=i: np.asarray(x[i]), tr)
    elapsed = time.perf_counter() - t0
    with open(os.path.join(a.out, "results.json"), "w") as f:
        json.dump(records, f, indent=2)
    lines = [
        f"# Ground effect: predicted by the NMPC or learned by the L1 ({a.duration:g} s, "
        f"N = {a.horizon}, {elapsed:.0f} s)",
        "",
        "| case | " + " | ".join(c[1] for c in COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for label, *_ in CASES:
        m = records[label]
        cells = [fmt.format(m[k]) if m[k] is not None else "-" for k, _, fmt in COLUMNS]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    summary = "\n".join(lines) + "\n"
    with open(os.path.join(a.out, "summary.md"), "w") as f:
        f.write(summary)
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, *_ in CASES:
        tr = trajs[label]
        ax.plot(tr.t, np.abs(tr.x[:, 2] - tr.p_ref[:, 2]), label=label)
    ax.set_yscale("log")
    ax.set_xlim(3.0, a.duration)
    ax.set_ylim(1e-6, 0.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|z - z_ref| (m)")
    ax.set_title("Landing at 0.5 m/s with ground effect")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "altitude.png"), dpi=120)
    print(summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
