"""``quadjax fly NAME``: one scenario in quadjax's plant, in MuJoCo, or both."""

from __future__ import annotations

import json
import math
import pathlib
import time

import jax
import numpy as np
from tqdm import tqdm

from .. import closed_loop, reports, rundir
from ..closed_loop import SimConfig
from ..metrics import to_records
from ..ocp import SolverConfig
from ..provenance import provenance
from ..scenarios import DEFAULTS, scenario
from ..trajectories import save_trajectories
from ..validation import check_steps
from . import common


def run(args) -> int:
    """One scenario in quadjax's plant, in MuJoCo, or both, side by side."""
    check_steps("", "--duration", args.duration, DEFAULTS["ts"])
    if not (math.isfinite(args.timestep) and 0 < args.timestep <= DEFAULTS["ts"]):
        raise ValueError(f"--timestep = {args.timestep} violates the rule: 0 < timestep <= the "
                         f"control period ({DEFAULTS['ts']} s)")
    rundir.check_not_file(args.out)  # before JAX starts
    worlds = ["quadjax", "mujoco"] if args.world == "both" else [args.world]
    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    overrides = common.scenario_overrides(args.set)
    sc = scenario(args.scenario, mission=args.mission, **overrides)  # every input checked here
    ts = float(np.asarray(sc.ts))
    substeps = round(ts / args.timestep)
    if abs(substeps * args.timestep - ts) > 1e-9 * ts:
        raise ValueError(f"--timestep = {args.timestep} violates the rule: the control period "
                         f"ts = {ts} s is a whole number of timesteps")
    if "mujoco" in worlds:
        from ..worlds import mujoco as mj

        try:
            mj.require_mujoco()
        except ImportError as e:
            raise ValueError(str(e)) from None
    steps = int(round(args.duration / ts))
    config = SimConfig(steps=steps, horizon=args.horizon, plant_substeps=substeps)
    arguments = dict(scenario=args.scenario, mission=args.mission, world=args.world,
                     duration=args.duration, horizon=args.horizon, timestep=args.timestep,
                     set=overrides)
    rundir.prepare(args.out, "fly", arguments, force=args.force)
    common.report_setup("fly", "float64", cache)
    runs, wall = {}, {}
    for w in worlds:
        t0 = time.perf_counter()
        if w == "quadjax":
            tr = jax.device_get(closed_loop.simulate(sc, config))
        else:
            bar = tqdm(total=steps, unit="step", desc="MuJoCo (compiling the controller)",
                       disable=args.quiet, dynamic_ncols=True)

            def progress(k, bar=bar):
                bar.set_description("MuJoCo")
                bar.update(k + 1 - bar.n)

            tr = mj.fly(sc, config, timestep=args.timestep, progress=progress)
            bar.close()
        runs[w], wall[w] = tr, time.perf_counter() - t0
    names = list(runs)
    batch = jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *runs.values())
    metrics = to_records(names, batch, ts)
    out = pathlib.Path(args.out)
    (out / "metrics.json").write_text(json.dumps(
        dict(metrics, arguments=arguments, wall_s=wall, provenance=provenance()), indent=2,
        default=str) + "\n")
    save_trajectories(out / "trajectories.npz", names, batch)
    written = ["metrics.json", "summary.md", "trajectories.npz"]
    if sc.touchdown is not None:
        from ..plots import plot_touchdown

        plot_touchdown([(f"{args.scenario} ({w})", runs[w], sc) for w in names],
                       out / "touchdown.png")
        written.append("touchdown.png")
        if not args.no_animation:
            from ..plots import animate_touchdown

            animate_touchdown([(w, runs[w], sc) for w in names], out / "touchdown.gif")
            written.append("touchdown.gif")
    text = reports.fly_summary(args.scenario, args.mission, args.duration, args.horizon,
                               args.timestep, names, metrics, wall)
    (out / "summary.md").write_text(text)
    print(text)
    print(f"wrote {args.out}/" + ", ".join(written))
    return 0


def add_parser(sub) -> None:
    fy = sub.add_parser(
        "fly", help="one scenario in quadjax's plant, in MuJoCo, or both side by side"
    )
    fy.add_argument("scenario", help="a name of quadjax.SCENARIOS or quadjax.FAULT_SCENARIOS")
    fy.add_argument("--mission", default="touchdown",
                    choices=["touchdown", "takeoff", "hover_above"],
                    help="land on the deck (default), take off from it, or the thesis' hover "
                    "above it")
    fy.add_argument("--world", default="both", choices=list(common.WORLDS),
                    help="quadjax's plant, MuJoCo (pip install 'quadjax[mujoco]') or both "
                    "(default)")
    common.declared(fy, common.CLI_OPTIONS, "duration")
    common.declared(fy, SolverConfig, "horizon")
    fy.add_argument("--timestep", type=float, default=0.001,
                    help="the physics step of both worlds (s, default 0.001)")
    fy.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a scenario() override (repeatable; a TOML value)")
    fy.add_argument("--out", default="out/fly", help="output directory (default out/fly)")
    common.out_options(fy, "a rerun of the same arguments rewrites its own files")
    fy.add_argument("--no-animation", action="store_true", help="no touchdown.gif")
    fy.add_argument("--quiet", action="store_true", help="no progress bar")

