"""The input-weight sweep's table and figure, from the dataset of ``input_weight_sweep.toml``.

The thesis gives no input weight R. The sweep (``experiments/input_weight_sweep.toml``: 7
chapter-5 scenarios x u_ref = hover or zero x R = 1 ... 1000) shows how the choice changes the
outcome of every scenario, which is how the default ``r = 1000`` (on the deviation from hover)
was picked:

    quadjax sweep experiments/input_weight_sweep.toml --out out/sweep_r     # 70 runs
    python experiments/input_weight_sweep.py out/sweep_r

Reads ``out/sweep_r/results.nc`` (xarray), prints the table and writes ``summary.md`` and
``sweep_r.png`` beside it. The figure, the altitude error of ``landing_nmpc`` and
``landing_nmpc_ge`` over time for every weighting, needs trajectories, which a sweep does not keep
(its dataset holds each run's metrics): this script simulates those runs again, in one vmapped
call, with the duration and horizon recorded in the dataset (``--no-figure`` skips it).
"""

from __future__ import annotations

import argparse
import json
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

FIGURE_SCENARIOS = ("landing_nmpc", "landing_nmpc_ge")


def cell(run) -> str:
    """One table cell: the event and its time, or the steady error and overshoot of a flight."""
    outcome = qj.STATUS.names[int(run.outcome)]
    if outcome != "flying":
        return f"{outcome} @ {float(run.event_time_s):.2f} s"
    return (
        f"e_ss {float(run.steady_altitude_error_m) * 1e3:.2f} mm, "
        f"os {float(run.max_overshoot_m) * 1e3:.1f} mm"
    )


def summary(ds) -> str:
    """The markdown table: one row per (r, u_ref), one column per scenario."""
    ds = ds.isel(horizon=0, sample=0)
    names = [str(n) for n in ds.scenario.values]
    lines = [
        f"# Input-weight sweep ({ds.scenario.size * ds.u_ref.size * ds.r.size} runs)",
        "",
        "| weighting | " + " | ".join(names) + " |",
        "|---" * (len(names) + 1) + "|",
    ]
    for u in ds.u_ref.values:
        for r in ds.r.values:
            row = ds.sel(u_ref=u, r=r)
            cells = [cell(row.sel(scenario=n)) for n in names]
            lines.append(f"| r={float(r):g}, u_ref={u} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "e_ss: steady altitude error (mean over the last 2 s); os: overshoot past the reference "
        "altitude; an event means the run ended in a crash (touchdown faster than 0.5 m/s), a "
        "landing, or a divergence (tilt past 90 degrees).",
    ]
    return "\n".join(lines) + "\n"


def figure(ds, path) -> None:
    """Simulate the figure's runs again (a sweep keeps no trajectories) and plot their altitude error."""
    config = json.loads(ds.attrs["config"])
    urefs, rs = [str(u) for u in ds.u_ref.values], [float(r) for r in ds.r.values]
    labels = [(r, u, n) for u in urefs for r in rs for n in FIGURE_SCENARIOS]
    batch = stack([qj.scenario(n, r=r, u_ref=u) for r, u, n in labels])
    horizon = int(ds.horizon.values[0])
    steps = int(round(config["duration"] / 0.01))
    trajs = qj.simulate_batch(batch, qj.SimConfig(steps=steps, horizon=horizon))
    fig, ax = plt.subplots(1, len(urefs), figsize=(6 * len(urefs), 4), squeeze=False)
    for j, u in enumerate(urefs):
        for i, (r, uu, n) in enumerate(labels):
            if uu != u:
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
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="the sweep's --out directory (or its results.nc)")
    ap.add_argument("--no-figure", action="store_true", help="the table only (no simulation)")
    a = ap.parse_args(argv)
    out = pathlib.Path(a.sweep)
    out = out if out.is_dir() else out.parent
    if not pathlib.Path(a.sweep).exists():
        ap.error(f"sweep {a.sweep!r} does not exist (quadjax sweep experiments/input_weight_sweep.toml --out DIR)")
    try:
        ds = qj.load_sweep(a.sweep)
    except (FileNotFoundError, ValueError) as e:  # no sweep there, or an unfinished one
        ap.error(str(e))
    text = summary(ds)
    (out / "summary.md").write_text(text)
    print(text)
    if not a.no_figure:
        figure(ds, out / "sweep_r.png")
        print(f"wrote {out}/summary.md, sweep_r.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
