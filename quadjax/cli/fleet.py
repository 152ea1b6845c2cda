"""``quadjax fleet``: several quadrotors land on (or take off from) the pads of one deck."""

from __future__ import annotations

import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from .. import reports, rundir
from ..closed_loop import STATUS, SimConfig
from ..fleets import FLEET_OUTCOMES, fleet, fleet_metrics, simulate_fleet
from ..ocp import SolverConfig
from ..provenance import provenance
from ..scenarios import DEFAULTS
from ..trajectories import save_trajectories
from ..validation import check_steps
from . import common


def run(args) -> int:
    check_steps("", "--duration", args.duration, DEFAULTS["ts"])
    rundir.check_not_file(args.out)  # before JAX starts
    shared = dict(common.parse_value("--set", t) for t in args.set)
    per = [{} for _ in range(args.n)]
    for text in args.vehicle:
        if ":" not in text:
            raise ValueError(f"--vehicle {text!r} violates the rule: I:NAME=VALUE")
        i, rest = text.split(":", 1)
        if not i.strip().isdigit() or not int(i) < args.n:
            raise ValueError(f"--vehicle {text!r} violates the rule: I an integer in [0, n)")
        name, value = common.parse_value("--vehicle", rest)
        per[int(i)][name] = value
    worlds = ["quadjax", "mujoco"] if args.world == "both" else [args.world]
    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    from ..plots import animate_fleet, plot_fleet
    fl = fleet(args.scenario, args.n, mission=args.mission, scheme=args.scheme,
               contact=args.contact, vehicles=per, **shared)  # every input checked here
    if "mujoco" in worlds:
        from ..worlds import mujoco as mj

        try:
            mj.require_mujoco()
        except ImportError as e:
            raise ValueError(str(e)) from None
    steps = int(round(args.duration / float(np.asarray(fl.vehicles.ts)[0])))
    config = SimConfig(steps=steps, horizon=args.horizon, progress_every=max(1, steps // 50))
    arguments = dict(scenario=args.scenario, n=args.n, mission=args.mission, scheme=args.scheme,
                     duration=args.duration, horizon=args.horizon, set=shared, vehicles=per)
    if args.contact or args.world != "quadjax":  # the keys of older runs stay as they were
        arguments.update(contact=args.contact, world=args.world)
    rundir.prepare(args.out, "fleet", arguments, force=args.force)
    common.report_setup("fleet", "float64", cache)
    out = pathlib.Path(args.out)
    record = dict(arguments=arguments, worlds={}, provenance=provenance())
    texts, written, runs = [], ["fleet.json", "summary.md", "trajectories.npz"], {}
    title = f"{args.n} x {args.scenario}, {args.mission}, {args.scheme}" + (
        ", in contact" if args.contact else "")
    for w in worlds:
        where = "" if w == "quadjax" else " in MuJoCo"
        bar = tqdm(total=steps, unit="step", desc=f"fleet of {args.n}{where} (compiling)",
                   disable=args.quiet, dynamic_ncols=True)

        def progress(k, bar=bar, where=where):
            bar.set_description(f"fleet of {args.n}{where}")
            bar.update(min(k + 1, steps) - bar.n)

        t0 = time.perf_counter()
        if w == "quadjax":
            tr = jax.device_get(simulate_fleet(fl, config, progress=progress))
        else:
            tr = mj.fly_fleet(fl, config, progress=progress)
        m = jax.device_get(fleet_metrics(jax.tree.map(jnp.asarray, tr), fl))
        bar.update(steps - bar.n)
        bar.close()
        wall = time.perf_counter() - t0
        per_vehicle = {k: np.asarray(v).tolist() for k, v in m.items() if np.ndim(v) == 1}
        per_vehicle["outcome"] = [STATUS.names[int(c)] for c in per_vehicle["outcome"]]
        summary = {k: np.asarray(v).item() for k, v in m.items() if np.ndim(v) == 0}
        summary["fleet_outcome"] = FLEET_OUTCOMES[int(summary["fleet_outcome"])]
        record["worlds"][w] = dict(fleet=summary, vehicles=per_vehicle, wall_s=wall)
        if w == worlds[0]:  # the first world's run is the record's (as before --world)
            record.update(fleet=summary, vehicles=per_vehicle, wall_s=wall)
        runs[w] = tr
        suffix = "" if w == worlds[0] else f"_{w}"
        plot_fleet(tr, fl, out / f"fleet{suffix}.png", f"{title} ({w})")
        written.append(f"fleet{suffix}.png")
        texts.append(reports.fleet_summary(f"{title} ({w})", args.duration, args.horizon, wall,
                                           summary, per_vehicle))
    (out / "fleet.json").write_text(json.dumps(record, indent=2, default=str) + "\n")
    names = [f"{'' if w == 'quadjax' else w + '_'}vehicle_{i}" for w in runs
             for i in range(args.n)]
    both = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *runs.values())
    save_trajectories(out / "trajectories.npz", names, both)
    if not args.no_animation:
        animate_fleet(runs[worlds[0]], fl, out / "fleet.gif", title=f"{title} ({worlds[0]})")
        written.append("fleet.gif")
    text = "\n".join(texts)
    (out / "summary.md").write_text(text)
    print(text)
    print(f"wrote {args.out}/" + ", ".join(written))
    return 0


def add_parser(sub) -> None:
    fl = sub.add_parser(
        "fleet", help="several quadrotors land on (or take off from) the pads of one UGV deck"
    )
    fl.add_argument("scenario", nargs="?", default="landing_l1_ge",
                    help="every vehicle's landing scenario (default landing_l1_ge)")
    common.declared(fl, common.CLI_OPTIONS, "n")
    fl.add_argument("--mission", default="landing", choices=["landing", "takeoff"],
                    help="land on the pads or take off to the stations (default landing)")
    fl.add_argument("--scheme", default="priority", choices=["priority", "jacobi", "none"],
                    help="whom each vehicle yields to (default priority; none: no separation "
                    "constraints)")
    fl.add_argument("--contact", action="store_true",
                    help="land on the pads (feet, contact, idle rotors) or take off from rest on "
                    "them: every vehicle's touchdown mission")
    fl.add_argument("--world", default="quadjax", choices=list(common.WORLDS),
                    help="quadjax's plant (default), MuJoCo (pip install 'quadjax[mujoco]') or "
                    "both")
    common.declared(fl, common.CLI_OPTIONS, "duration")
    common.declared(fl, SolverConfig, "horizon")
    fl.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a fleet setting (separation, slot_gap, pads, downwash_gain, ...) or a "
                    "scenario() override of every vehicle; repeatable")
    fl.add_argument("--vehicle", action="append", default=[], metavar="I:NAME=VALUE",
                    help="a scenario() override of vehicle I only (e.g. 1:mass_factor=2); "
                    "repeatable")
    fl.add_argument("--out", default="out/fleet",
                    help="output directory (default out/fleet): fleet.json, summary.md, "
                    "fleet.png, fleet.gif, trajectories.npz")
    fl.add_argument("--no-animation", action="store_true", help="no fleet.gif")
    fl.add_argument("--quiet", action="store_true", help="no progress bar")
    common.out_options(fl, "a rerun of the same arguments rewrites its own files")

