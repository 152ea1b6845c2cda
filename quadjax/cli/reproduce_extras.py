"""``quadjax reproduce --faults / --touchdown / --cooperative``: the runs and reports beside
chapter 5."""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import numpy as np

from .. import closed_loop, reports
from ..metrics import to_records
from ..provenance import provenance
from ..scenarios import DEFAULTS, FAULT_SCENARIOS, SCENARIOS, scenario, stack
from ..trajectories import save_trajectories
from . import common


def run_faults(config, weights, args) -> str:
    """Run ``FAULT_SCENARIOS`` (one vmapped call) and write ``faults.json`` / ``faults.md``."""
    names = list(FAULT_SCENARIOS)
    t0 = time.perf_counter()
    trajs = common.simulate_groups(
        _fault_scenarios(names, weights), dataclasses.replace(config, progress_every=0)
    )
    jax.block_until_ready(trajs)
    t_sim = time.perf_counter() - t0
    metrics = to_records(names, trajs, DEFAULTS["ts"])
    with open(os.path.join(args.out, "faults.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    save_trajectories(os.path.join(args.out, "faults_trajectories.npz"), names, trajs)
    header = reports.report_header(
        "quadjax reproduce --faults: faults beyond the thesis", len(names), config.steps,
        config.horizon, common.dtype_name(args), t_sim, provenance(),
    )
    text = reports.faults_table(names, metrics, FAULT_SCENARIOS, header)
    with open(os.path.join(args.out, "faults.md"), "w") as f:
        f.write(text)
    return text + f"\nwrote {args.out}/faults.json, faults.md and faults_trajectories.npz"


#: the touchdown runs beyond the chapter-5 landings: name -> (scenario, overrides, what)
TOUCHDOWN_EXTRA = {
    "brake_l1_ge": ("brake_l1_ge", {}, "the UGV brakes at 0.5 m/s^2 from t = 3 s"),
    "turn_l1_ge": ("turn_l1_ge", {}, "the UGV turns at 0.3 rad/s from t = 3 s"),
    "landing_l1_ge_legs+1cm": ("landing_l1_ge", {"plant_leg_length": 0.025},
                               "the real legs 1 cm longer than the model's"),
    "landing_l1_ge_legs-1cm": ("landing_l1_ge", {"plant_leg_length": 0.005},
                               "the real legs 1 cm shorter than the model's"),
}


def touchdown_batch(names, weights):
    """The touchdown runs (``name -> (description, scenario)``): every landing scenario of
    ``names`` with ``mission='touchdown'``, then :data:`TOUCHDOWN_EXTRA`."""
    runs = {n: (SCENARIOS[n][0], scenario(n, mission="touchdown", **weights))
            for n in names if SCENARIOS[n][1].get("kind") != "hover"}
    for label, (name, kw, what) in TOUCHDOWN_EXTRA.items():
        runs[label] = (what, scenario(name, mission="touchdown", **kw, **weights))
    return runs


def run_touchdown(config, weights, args, names) -> str:
    """Land on the deck (one vmapped call): ``touchdown.json`` / ``touchdown.md`` /
    ``touchdown.png`` / ``touchdown_trajectories.npz``; the chapter-5 runs are not touched."""
    from ..plots import plot_touchdown

    runs = touchdown_batch(names, weights)
    labels = list(runs)
    t0 = time.perf_counter()
    trajs = closed_loop.simulate_batch(stack([sc for _, sc in runs.values()]), config)
    jax.block_until_ready(trajs)
    t_sim = time.perf_counter() - t0
    metrics = to_records(labels, trajs, DEFAULTS["ts"])
    prov = provenance()
    with open(os.path.join(args.out, "touchdown.json"), "w") as f:
        json.dump(dict(metrics, provenance=prov), f, indent=2)
    save_trajectories(os.path.join(args.out, "touchdown_trajectories.npz"), labels, trajs)
    header = reports.report_header(
        "quadjax reproduce --touchdown: landings that end on the deck", len(labels),
        config.steps, config.horizon, common.dtype_name(args), t_sim, prov,
    )
    text = reports.touchdown_table(labels, metrics, {k: v[0] for k, v in runs.items()}, header)
    with open(os.path.join(args.out, "touchdown.md"), "w") as f:
        f.write(text + "\n")
    pick = [n for n in ("landing_l1_ge", "fast_l1_ge", "heavy_l1_ge", "rotor_l1_ge",
                        "brake_l1_ge", "landing_l1_ge_legs-1cm") if n in runs]
    plot_touchdown([(n, jax.tree.map(lambda a, i=labels.index(n): a[i], trajs), runs[n][1])
                    for n in pick], os.path.join(args.out, "touchdown.png"))
    return text + (f"\nwrote {args.out}/touchdown.json, touchdown.md, touchdown.png, "
                   "touchdown_trajectories.npz")


def cooperative_batch(names, weights):
    """The landing scenarios of ``names`` with the joint UAV + UGV NMPC (the hover one has no UGV)."""
    landings = [n for n in names if SCENARIOS[n][1].get("kind") != "hover"]
    if not landings:
        raise ValueError("--cooperative needs a landing scenario in --scenarios")
    return landings, stack([scenario(n, cooperative=True, **weights) for n in landings])


def run_cooperative(config, weights, args, names, metrics, lf_trajs) -> str:
    """The landing scenarios again with the UGV helping (one vmapped call); ``cooperative.json`` /
    ``cooperative.md`` beside the thesis' leader-follower numbers (which it never changes)."""
    landings, batch = cooperative_batch(names, weights)
    t0 = time.perf_counter()
    trajs = closed_loop.simulate_batch(batch, dataclasses.replace(config, progress_every=0))
    jax.block_until_ready(trajs)
    t_sim = time.perf_counter() - t0
    coop = to_records(landings, trajs, DEFAULTS["ts"])
    w = np.asarray(trajs.u_ugv)
    effort = np.sum(w[..., 0] ** 2 + w[..., 1] ** 2, axis=1) * DEFAULTS["ts"]
    for i, n in enumerate(landings):
        coop[n]["ugv_effort"] = float(effort[i])
        coop[n]["ugv_max_accel_mps2"] = float(np.max(np.abs(w[i, :, 0])))
        coop[n]["ugv_final_speed_mps"] = float(np.asarray(trajs.ugv)[i, -1, 3])
    with open(os.path.join(args.out, "cooperative.json"), "w") as f:
        json.dump(coop, f, indent=2)
    save_trajectories(os.path.join(args.out, "cooperative_trajectories.npz"), landings, trajs)
    header = reports.report_header(
        "quadjax reproduce --cooperative: the UGV helps (joint NMPC) beside leader-follower",
        len(landings), config.steps, config.horizon, common.dtype_name(args), t_sim, provenance(),
    )
    text = reports.cooperative_table(landings, metrics, coop, header)
    with open(os.path.join(args.out, "cooperative.md"), "w") as f:
        f.write(text)
    from ..plots import plot_cooperative

    pick = lambda tree, i: jax.tree.map(lambda a: a[i], tree)
    shown = [n for n in ("landing_l1_ge", "fast_l1_ge", "heavy_l1_ge") if n in landings]
    pairs = [(n, pick(lf_trajs, names.index(n)), pick(trajs, landings.index(n))) for n in shown]
    if pairs:
        plot_cooperative(pairs, os.path.join(args.out, "cooperative.png"))
    return text + (
        f"\nwrote {args.out}/cooperative.json, cooperative.md, cooperative_trajectories.npz"
        + (" and cooperative.png" if pairs else "")
    )


def _fault_scenarios(names, weights):
    return [scenario(n, **weights) for n in names]


def fault_batch(names, weights):
    """The fault scenarios stacked by controller structure (checked before anything is written)."""
    return [group for _, group in common.structure_groups_of(_fault_scenarios(names, weights))]
