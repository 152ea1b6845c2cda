"""Fleets of 2, 4 and 8 on one deck, with and without the L1, with and without a faulty vehicle.

Every cell is ``--samples`` perturbed starts (each vehicle's start moved by its own N(0, 5 cm)
draw in x and y, the UGV's speed by N(1, 5 %) relative: the perturbations of ``quadjax reproduce
--samples``), run in one vmapped call per fleet size (the L1's gain and the faulty vehicle's rotor
are values, not structure). The faulty vehicle is vehicle 1 with rotor 4 at 50 % (the thesis'
5.5). Reported as the fraction of runs with its 95 % Wilson interval:

* ``success``: every vehicle settled within 5 cm of its pad, none lost, the separation kept;
* ``on pads 2 cm``: every vehicle within 2 cm of its pad at the end;
* ``separation kept``: no two vehicles ever closer than the separation (0.2 m);
* the median least distance, the median time until all settled, the lost vehicles.

    python experiments/fleet.py --samples 8            # about 20 min on a 2-core CPU
    python experiments/fleet.py --samples 2 --sizes 2  # a quick look

Writes experiments/results/fleet.md and fleet.json, and docs/figures/fleet_8.png (one run of the
8-vehicle fleet with the L1 and the faulty vehicle) with its animation docs/figures/fleet_8.gif.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.fleets import FLEET_OUTCOMES, fleet_metrics, without_l1  # noqa: E402
from quadjax.metrics import wilson_interval  # noqa: E402
from quadjax.plots import animate_fleet, plot_fleet  # noqa: E402
from quadjax.provenance import provenance  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
FAULT = {"rotor4": 0.5}


def _fleets(n, samples, rng):
    """The 4 x samples fleets of one size: (l1, faulty) x perturbed starts, paired draws."""
    base = qj.fleet("landing_l1_ge", n)
    nominal = np.asarray(base.vehicles.x0[:, 0:3]) - np.asarray([2.0, 0.0, 5.0])
    draws = [(rng.normal(0.0, 0.05, (n, 2)), rng.normal(1.0, 0.05)) for _ in range(samples)]
    cells, fleets = [], []
    for l1 in (False, True):
        for faulty in (False, True):
            for jitter, speed in draws:
                offsets = nominal + np.c_[jitter, np.zeros(n)]
                vehicles = [dict(FAULT) if (faulty and i == 1) else {} for i in range(n)]
                fl = qj.fleet("landing_l1_ge", n, start_offsets=offsets.tolist(),
                              speed=0.5 * speed, vehicles=vehicles)
                if not l1:  # the same fleet with the L1 switched off (its gain a value)
                    fl = without_l1(fl)
                cells.append((l1, faulty))
                fleets.append(fl)
    return cells, fleets


def _share(flags):
    k, n = int(np.sum(flags)), len(flags)
    lo, hi = wilson_interval(k, n)
    return dict(k=k, n=n, p=k / n, lo=lo, hi=hi)


def _cell_text(s):
    return f"{s['k']}/{s['n']} [{s['lo']:.2f}, {s['hi']:.2f}]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--sizes", default="2,4,8")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "experiments" / "results"))
    ap.add_argument("--figures", default=str(ROOT / "docs" / "figures"))
    args = ap.parse_args(argv)
    sizes = [int(v) for v in args.sizes.split(",")]
    rng = np.random.default_rng(args.seed)
    config = qj.SimConfig(steps=int(round(args.duration / 0.01)), horizon=args.horizon)
    rows, record = [], dict(arguments=vars(args), cells=[], provenance=provenance())
    for n in sizes:
        cells, fleets = _fleets(n, args.samples, rng)
        batch = stack(fleets)
        t0 = time.perf_counter()
        m = jax.device_get(qj.simulate_fleet_batch(batch, config, outputs=fleet_metrics))
        wall = time.perf_counter() - t0
        print(f"n = {n}: {len(fleets)} fleets ({len(fleets) * n} landings) in {wall:.0f} s",
              flush=True)
        for l1 in (False, True):
            for faulty in (False, True):
                sel = np.array([c == (l1, faulty) for c in cells])
                outcome = np.asarray(m["fleet_outcome"])[sel]
                err = np.asarray(m["target_error_m"])[sel]
                dmin = np.asarray(m["min_distance_m"])[sel]
                t_all = np.asarray(m["all_settled_time_s"])[sel]
                lost = np.asarray(m["lost"])[sel]
                cell = dict(
                    n=n, l1=l1, faulty=faulty,
                    success=_share(outcome == FLEET_OUTCOMES.index("success")),
                    on_pads_2cm=_share(np.all(err < 0.02, axis=1)),
                    separation_kept=_share(dmin >= 0.2),
                    min_distance_m_median=float(np.median(dmin)),
                    min_distance_m_min=float(np.min(dmin)),
                    all_settled_s_median=float(np.nanmedian(t_all)) if np.any(
                        np.isfinite(t_all)) else None,
                    lost_vehicles=int(np.sum(lost)),
                    wall_s=wall,
                )
                record["cells"].append(cell)
                settled = cell["all_settled_s_median"]
                settled = "never" if settled is None else f"{settled:.2f}"
                ctrl = "NMPC + L1" if l1 else "NMPC"
                fault = "rotor 4 at 50 %" if faulty else "-"
                rows.append(
                    f"| {n} | {ctrl} | {fault} | {_cell_text(cell['success'])} | "
                    f"{_cell_text(cell['on_pads_2cm'])} | {_cell_text(cell['separation_kept'])} "
                    f"| {cell['min_distance_m_median']:.3f} ({cell['min_distance_m_min']:.3f}) | "
                    f"{settled} | {cell['lost_vehicles']} |"
                )
        if n == max(sizes):  # one run of the largest fleet, with the L1 and the faulty vehicle
            i = next(j for j, c in enumerate(cells) if c == (True, True))
            tr = qj.simulate_fleet(fleets[i], config)
            fig = pathlib.Path(args.figures)
            fig.mkdir(parents=True, exist_ok=True)
            title = f"{n} vehicles, NMPC + L1, vehicle 1 rotor 4 at 50 %"
            plot_fleet(tr, fleets[i], fig / f"fleet_{n}.png", title)
            animate_fleet(tr, fleets[i], fig / f"fleet_{n}.gif", every=10, title=title)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    head = [
        "# Fleets on one deck: landing probabilities over perturbed starts",
        "",
        f"`python experiments/fleet.py --samples {args.samples} --sizes {args.sizes}"
        + (f" --duration {args.duration}" if args.duration != 10.0 else "")
        + (f" --horizon {args.horizon}" if args.horizon != 100 else "") + "` "
        f"({args.duration} s, N = {args.horizon}, float64, prioritised scheme, ground effect, "
        "slot gap 0.5 s, separation 0.2 m). Each cell: fleets in which it holds / runs "
        "[95 % Wilson interval]; distances: median (least).",
        "",
        "| n | controller | faulty vehicle | success | all on pads within 2 cm | separation kept |"
        " least distance (m) | all settled (s, median) | vehicles lost |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    (out / "fleet.md").write_text("\n".join(head + rows) + "\n")
    (out / "fleet.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    print("\n".join(head + rows))


if __name__ == "__main__":
    main()
