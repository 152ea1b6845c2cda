"""An NMPC that knows ground effect against an NMPC + L1 that learns it (section 5.2's landing).

The NMPC of the thesis predicts without ground effect; the L1 removes the steady altitude error it
causes. With models as values the other fix is one keyword: ``scenario(name,
predict_ground_effect=True)`` (a sweep's ``prediction = "ground_effect"``) puts
:class:`quadjax.GroundEffectModel` (the plant's (3.1.9) above the deck) into the prediction. The
sweep ``experiments/predict_ground_effect.toml`` runs both fixes on the 0.5 m/s landing, and the
ground-effect plant with a wrong rho (the model knows 8.6, the vehicle has 4.0) where only the L1
adapts; this prints the table of six of its runs and draws their altitude error:

    quadjax sweep experiments/predict_ground_effect.toml --out out/predict_ge     # 8 runs
    python experiments/predict_ground_effect.py out/predict_ge

Reads ``out/predict_ge/results.nc`` (xarray) and writes ``summary.md`` and ``altitude.png`` beside
it. The figure needs trajectories, which a sweep does not keep (its dataset holds each run's
metrics): this script simulates the six runs again (one vmapped call per prediction model), with
the duration and horizon recorded in the dataset (``--no-figure`` skips it).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

#: (label, scenario, prediction, plant rho)
CASES = [
    ("NMPC", "landing_nmpc_ge", "stock", 8.6),
    ("NMPC + L1", "landing_l1_ge", "stock", 8.6),
    ("NMPC knowing ground effect", "landing_nmpc_ge", "ground_effect", 8.6),
    ("NMPC knowing ground effect + L1", "landing_l1_ge", "ground_effect", 8.6),
    ("NMPC knowing ground effect, plant rho 4", "landing_nmpc_ge", "ground_effect", 4.0),
    ("NMPC + L1, plant rho 4", "landing_l1_ge", "stock", 4.0),
]
COLUMNS = [
    ("steady_altitude_error_m", "steady altitude error (m)", "{:.2e}"),
    ("max_overshoot_m", "overshoot (m)", "{:.4f}"),
    ("settling_time_s", "settling (s)", "{:.2f}"),
    ("outcome", "outcome", "{}"),
]


def summary(ds) -> str:
    """The markdown table of the six cases."""
    config = json.loads(ds.attrs["config"])
    ds = ds.isel(horizon=0, sample=0)
    lines = [
        f"# Ground effect: predicted by the NMPC or learned by the L1 ({config['duration']:g} s, "
        f"N = {config['horizon'][0]})",
        "",
        "| case | " + " | ".join(c[1] for c in COLUMNS) + " |",
        "|---|" + "---|" * len(COLUMNS),
    ]
    for label, name, prediction, rho in CASES:
        run = ds.sel(scenario=name, prediction=prediction, plant_rho=rho)
        cells = []
        for key, _, fmt in COLUMNS:
            v = run[key].item()
            if key == "outcome":
                cells.append(qj.STATUS.names[int(v)])
            else:
                cells.append("-" if math.isnan(v) else fmt.format(v))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def figure(ds, path) -> None:
    """Simulate the six runs again (a sweep keeps no trajectories) and plot |z - z_ref|."""
    config = json.loads(ds.attrs["config"])
    duration = config["duration"]
    sim = qj.SimConfig(steps=int(round(duration / 0.01)), horizon=int(ds.horizon.values[0]))
    trajs = {}
    # the stock prediction and the ground-effect prediction are different model structures:
    # one batch each
    for predict in ("stock", "ground_effect"):
        cases = [c for c in CASES if c[2] == predict]
        batch = stack(
            [
                qj.scenario(n, predict_ground_effect=p == "ground_effect", plant_rho=rho)
                for _, n, p, rho in cases
            ]
        )
        tr = qj.simulate_batch(batch, sim)
        for i, (label, *_) in enumerate(cases):
            trajs[label] = jax.tree.map(lambda x, i=i: np.asarray(x[i]), tr)
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, *_ in CASES:
        tr = trajs[label]
        ax.plot(tr.t, np.abs(tr.x[:, 2] - tr.p_ref[:, 2]), label=label)
    ax.set_yscale("log")
    ax.set_xlim(3.0, duration)
    ax.set_ylim(1e-6, 0.2)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|z - z_ref| (m)")
    ax.set_title("Landing at 0.5 m/s with ground effect")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="the sweep's --out directory (or its results.nc)")
    ap.add_argument("--no-figure", action="store_true", help="the table only (no simulation)")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.sweep)
    out = out if out.is_dir() else out.parent
    if not pathlib.Path(a.sweep).exists():
        ap.error(f"sweep {a.sweep!r} does not exist (quadjax sweep experiments/predict_ground_effect.toml --out DIR)")
    try:
        ds = qj.load_sweep(a.sweep)
    except (FileNotFoundError, ValueError) as e:  # no sweep there, or an unfinished one
        ap.error(str(e))
    text = summary(ds)
    (out / "summary.md").write_text(text)
    print(text)
    if not a.no_figure:
        figure(ds, out / "altitude.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
