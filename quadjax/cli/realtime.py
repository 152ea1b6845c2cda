"""``quadjax realtime``: the plant and the controller in two processes against a wall clock,
over ROS 2's topics; ``quadjax realtime compare DIR``: that run beside the same one simulated."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import sys

import numpy as np

from ..ocp import SolverConfig
from ..validation import check_steps
from . import common

__all__ = ["add_parser", "run"]

PLANTS = ("quadjax", "mujoco")


def add_parser(sub) -> None:
    """Register ``realtime`` on the ``quadjax`` command line's sub-parsers."""
    rt = sub.add_parser(
        "realtime",
        help="the controller and the plant in two processes at the control rate, over ROS 2's "
        "topics (DDS); 'realtime compare DIR' sets a run beside its simulation",
    )
    rt.add_argument("scenario", help="a name of quadjax.SCENARIOS or quadjax.FAULT_SCENARIOS, "
                    "or 'compare' followed by a run directory")
    rt.add_argument("dir", nargs="?", help="with 'compare': the run directory")
    rt.add_argument("--plant", default="quadjax", choices=PLANTS,
                    help="the plant's world: quadjax's (default) or MuJoCo (pip install "
                    "'quadjax[mujoco]')")
    rt.add_argument("--mission", default="touchdown",
                    choices=["touchdown", "takeoff", "hover_above"],
                    help="land on the deck (default), take off from it, or the thesis' hover "
                    "above it")
    common.declared(rt, common.CLI_OPTIONS, "duration")
    rt.add_argument("--rate", type=float, default=None,
                    help="the control rate (Hz; default the scenario's, 1 / ts = 100)")
    rt.add_argument("--domain", type=int, default=None,
                    help="the DDS domain id (0 ... 232; default $ROS_DOMAIN_ID or 0)")
    rt.add_argument("--transport", default="dds", choices=["dds", "pipe"],
                    help="DDS with ROS 2's names and CDR (default; pip install "
                    "'quadjax[realtime]') or a pipe between the two processes (no DDS)")
    rt.add_argument("--clock", default="realtime", choices=["realtime", "lockstep"],
                    help="the plant paced by the wall clock (default) or waiting for each "
                    "command (simulated time, as fast as both go)")
    common.declared(rt, SolverConfig, "horizon")
    rt.add_argument("--rti", default="split", choices=["split", "joint"],
                    help="the real-time iteration split into a feedback phase (the command) and a "
                    "preparation phase after it (the default), or solved whole from each "
                    "measurement (the thesis' loop)")
    rt.add_argument("--rehearse", type=float, default=0.0, metavar="MS",
                    help="with the split iteration on the wall clock: rehearse the feedback "
                    "phase this long before each state is due (ms; default 0: never; "
                    "docs/realtime.md, 'Rehearsal')")
    rt.add_argument("--timestep", type=float, default=0.001,
                    help="the plant's physics step (s, default 0.001): a command takes over from "
                    "the first step after it arrived")
    rt.add_argument("--fleet", type=int, default=None, metavar="N",
                    help="a fleet of N vehicles on one deck (quadjax.fleet), each vehicle's "
                    "controller in a process of its own exchanging its plan on /cf{i}/plan "
                    "(quadjax's plant; no RTI split)")
    rt.add_argument("--scheme", default=None, choices=["priority", "jacobi", "none"],
                    help="with --fleet: whom each vehicle yields to (default priority)")
    rt.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a scenario() override (repeatable; a TOML value); with --fleet also "
                    "a fleet setting (separation, pads, ...)")
    rt.add_argument("--out", default="out/realtime", help="output directory (default "
                    "out/realtime)")
    common.out_options(rt, "a rerun of the same arguments replaces its own files")
    rt.add_argument("--quiet", action="store_true", help="no progress lines")


def _domain(args) -> int:
    from ..realtime.transport import check_domain

    if args.domain is not None:
        return check_domain(args.domain)
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not env:
        return 0
    try:
        return check_domain(int(env))
    except ValueError:
        raise ValueError(f"ROS_DOMAIN_ID = {env!r} is not a DDS domain id (an integer in "
                         f"0 ... 232)") from None


def _say(args, text) -> None:
    if not args.quiet:
        print(f"quadjax realtime: {text}", file=sys.stderr, flush=True)


def run(args) -> int:
    """Run ``quadjax realtime`` (the plant and the controller in two processes)."""
    if args.scenario == "compare":
        return compare(args)
    if args.dir is not None:
        raise ValueError(f"unexpected argument {args.dir!r} (a run directory goes with "
                         f"'quadjax realtime compare DIR')")
    if args.rate is not None and not (math.isfinite(args.rate) and 1.0 <= args.rate <= 1000.0):
        raise ValueError(f"--rate = {args.rate} violates the rule: 1 <= rate <= 1000 (Hz)")
    domain = _domain(args) if args.transport == "dds" else 0
    if args.scheme is not None and args.fleet is None:
        raise ValueError("--scheme goes with --fleet N (whom each vehicle of a fleet yields to)")
    if args.rehearse:
        if not (math.isfinite(args.rehearse) and 0 < args.rehearse < 10):
            raise ValueError(f"--rehearse = {args.rehearse} violates the rule: 0 <= ms < 10")
        if args.fleet is not None or args.rti != "split" or args.clock != "realtime":
            raise ValueError("--rehearse goes with one vehicle's split iteration on the wall "
                             "clock (not with --fleet, --rti joint or --clock lockstep)")
    if args.fleet is not None and args.plant != "quadjax":
        raise ValueError(f"--plant {args.plant} with --fleet: a fleet runs as processes in "
                         f"quadjax's plant only (its MuJoCo world: quadjax fleet --world mujoco)")
    if args.plant == "mujoco":
        from ..worlds import mujoco as mj

        try:
            mj.require_mujoco()
        except ImportError as e:
            raise ValueError(str(e)) from None
    from .. import rundir

    rundir.check_not_file(args.out)
    import jax

    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    overrides = common.scenario_overrides(args.set)
    if args.rate is not None:
        overrides["ts"] = 1.0 / args.rate
    if args.fleet is not None:
        from . import realtime_fleet

        return realtime_fleet.run(args, overrides, domain, cache)
    from ..closed_loop import SimConfig
    from ..controller import check_supported
    from ..scenarios import scenario

    sc = scenario(args.scenario, mission=args.mission, **overrides)  # every input checked here
    ts = float(np.asarray(sc.ts))
    check_steps("", "--duration", args.duration, ts)
    substeps = round(ts / args.timestep)
    if not (math.isfinite(args.timestep) and args.timestep > 0 and substeps >= 1
            and abs(substeps * args.timestep - ts) <= 1e-9 * ts):
        raise ValueError(f"--timestep = {args.timestep} violates the rule: the control period "
                         f"ts = {ts} s is a whole number (>= 1) of timesteps")
    steps = int(round(args.duration / ts))
    coop = sc.ugv0 is not None
    from ..realtime.runner import RunSpec, timing_summary

    check_supported(sc, SimConfig(steps=steps, horizon=args.horizon,
                                  rti_split=args.rti == "split"))
    from ..realtime.runner import run as run_loop

    spec = RunSpec(scenario=args.scenario, mission=args.mission, overrides=overrides,
                   steps=steps, horizon=args.horizon, plant=args.plant,
                   timestep=args.timestep, clock=args.clock, rti_split=args.rti == "split",
                   cache=cache, rehearse_lead=args.rehearse * 1e-3)
    arguments = dict(scenario=args.scenario, mission=args.mission, plant=args.plant,
                     duration=args.duration, rate=1.0 / ts, horizon=args.horizon,
                     timestep=args.timestep, clock=args.clock, rti=args.rti,
                     rehearse_ms=args.rehearse,
                     transport=args.transport,
                     domain=domain, set=overrides)
    common.start_realtime_run(args, arguments, cache)
    topics = "/cf1/odom, /ugv/odom, /cf1/rotor_thrust" + (", /ugv/cmd_vel" if coop else "")
    where = (f"DDS domain {domain} (topics {topics})"
             if args.transport == "dds" else "a pipe")
    _say(args, f"starting the plant ({args.plant}) and the controller in two processes over "
         f"{where}; compiling")

    out, wall = common.timed_run(lambda text: _say(args, text), run_loop, spec,
                                 args.transport, domain)
    if out["warning"]:
        print(f"quadjax realtime: {out['warning']}", file=sys.stderr)
    summary = timing_summary(out["plant"], out["controller"], ts)
    text = _write_run(pathlib.Path(args.out), args, spec, sc, out, summary, arguments, wall)
    print(text)
    return 0


def _save_logs(path, plant, controller) -> None:
    arrays = {}
    for side, log in (("plant", plant), ("controller", controller)):
        for k, v in log.items():
            if isinstance(v, np.ndarray) and v.dtype != object:
                arrays[f"{side}/{k}"] = v
            elif isinstance(v, (int, float)):
                arrays[f"{side}/{k}"] = np.asarray(v)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _load_logs(path):
    try:
        with np.load(path) as z:
            logs = {"plant": {}, "controller": {}}
            for key in z.files:
                side, name = key.split("/", 1)
                logs[side][name] = z[key]
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not a real-time run's timing file: {e}") from None
    return logs["plant"], logs["controller"]


def _write_run(out, args, spec, sc, run_out, summary, arguments, wall) -> str:
    import jax

    from ..metrics import to_records
    from ..provenance import provenance
    from ..realtime.report import plot_latency, timing_markdown
    from ..realtime.runner import trajectory
    from ..trajectories import save_trajectories

    ts = float(sc.ts)
    plant, controller = run_out["plant"], run_out["controller"]
    tr = trajectory(sc, spec.steps, plant, controller)
    batch = jax.tree.map(lambda a: np.asarray(a)[None], tr)
    metrics = to_records(["realtime"], batch, ts)["realtime"]
    save_trajectories(out / "trajectories.npz", ["realtime"], batch)
    _save_logs(out / "timing.npz", plant, controller)
    plot_latency(plant, controller, ts, out / "latency.png")
    header = (f"# quadjax realtime: {args.scenario}, mission {args.mission}, plant "
              f"{args.plant}\n\n{args.duration} s at {1.0 / ts:g} Hz, clock {args.clock}, "
              f"transport {args.transport}, N = {args.horizon}, physics step "
              f"{args.timestep * 1e3:g} ms, float64; start-up {run_out['startup_s']:.1f} s, "
              f"wall {wall:.1f} s.")
    text = timing_markdown(summary, header, ts, split=spec.rti_split)
    keys = ("outcome", "landing_time_s", "touchdown_vertical_speed_mps", "pad_error_m",
            "steady_altitude_error_m", "max_tilt_deg")
    text += "\n| metric | value |\n|---|---|\n" + "".join(
        f"| {k} | {metrics[k]} |\n" for k in keys if k in metrics)
    if run_out["warning"]:
        text += f"\n{run_out['warning']}\n"
    (out / "timing.md").write_text(text)
    (out / "metrics.json").write_text(json.dumps(
        dict(realtime=metrics, timing=summary, startup_s=run_out["startup_s"], wall_s=wall,
             warning=run_out["warning"], arguments=arguments, provenance=provenance()),
        indent=2, default=str) + "\n")
    if sc.touchdown is not None:
        from ..plots import plot_touchdown

        plot_touchdown([(f"{args.scenario} (real time, {args.plant})", tr, sc)],
                       out / "touchdown.png")
    return text + f"\nWritten to {out}: timing.md, timing.npz, latency.png, metrics.json, " \
                  f"trajectories.npz{', touchdown.png' if sc.touchdown is not None else ''}.\n"


def compare(args) -> int:
    """The run in ``args.dir`` beside its lock-step twin (no delay) and its replay (the delays it
    measured, step by step, without a clock): ``compare.md`` / ``compare.json``."""
    import jax

    from .. import rundir
    from ..metrics import to_records
    from ..realtime.report import compare_markdown
    from ..realtime.runner import RunSpec, replay, trajectory
    from ..trajectories import load_trajectories

    if args.dir is None:
        raise ValueError("quadjax realtime compare DIR: name the run directory")
    out = pathlib.Path(args.dir)
    run = rundir.read(out)
    if run is None or run.get("command") != "realtime":
        raise ValueError(f"{out} holds no quadjax realtime run (no run.json of one)")
    a = run["arguments"]
    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    if a.get("fleet"):
        from . import realtime_fleet

        return realtime_fleet.compare(args, run, cache)
    from ..closed_loop import simulate

    ts = 1.0 / a["rate"]
    spec = RunSpec(scenario=a["scenario"], mission=a["mission"], overrides=a["set"],
                   steps=int(round(a["duration"] * a["rate"])), horizon=a["horizon"],
                   plant=a["plant"], timestep=a["timestep"], clock="lockstep",
                   rti_split=a.get("rti", "joint") == "split", cache=cache)
    sc, config = spec.build()
    plant, controller = _load_logs(out / "timing.npz")
    realtime = load_trajectories(out / "trajectories.npz")["realtime"]
    _say(args, "simulating the lock-step twin and replaying the measured delays")
    if a["plant"] == "mujoco" and sc.ugv0 is not None:
        # a cooperative UGV in MuJoCo: the runner's two loops in lock-step, in this process
        from ..realtime.runner import run as run_loop

        twin = run_loop(spec, "local")
        lockstep = trajectory(sc, spec.steps, twin["plant"], twin["controller"])
    elif a["plant"] == "mujoco":
        from ..worlds import mujoco as mj

        lockstep = mj.fly(sc, config, timestep=a["timestep"])
    else:
        lockstep = jax.device_get(simulate(sc, config))
    rep = replay(dataclasses.replace(spec, clock=a["clock"]), plant, controller)
    replayed = trajectory(sc, spec.steps, dict(plant, **rep), dict(controller, u=rep["u"]))
    names = ["realtime", "replay", "lockstep"]
    runs = [realtime, replayed, lockstep]
    fields = ("t", "x", "p_ref", "u_nmpc", "u_l1", "u_applied", "thrust", "solver_result",
              "status", "touchdown_speed", "event_time")
    batch = jax.tree.map(lambda *v: np.stack([np.asarray(x) for x in v]),
                         *[{f: getattr(r, f) for f in fields} for r in runs])
    from ..closed_loop import Trajectory

    touch = None if sc.touchdown is None else jax.tree.map(
        lambda *v: np.stack([np.asarray(x) for x in v]), *[r.touch for r in runs])
    phase = None if sc.touchdown is None else np.stack(
        [np.asarray(r.phase) for r in runs])
    metrics = to_records(names, Trajectory(**batch, touch=touch, phase=phase), ts)

    def diff(p, q):
        return (float(np.nanmax(np.abs(np.asarray(p.x)[:, :3] - np.asarray(q.x)[:, :3]))),
                float(np.nanmax(np.abs(np.asarray(p.x)[:, 7:10] - np.asarray(q.x)[:, 7:10]))))

    differences = {"realtime vs replay": diff(realtime, replayed),
                   "realtime vs lockstep": diff(realtime, lockstep)}
    e2e = plant["command_received"] - plant["state_sent"]
    header = (f"# quadjax realtime compare: {a['scenario']}, mission {a['mission']}, plant "
              f"{a['plant']}\n\nrealtime: the run of {out} (clock {a['clock']}, transport "
              f"{a['transport']}); replay: the same commands' delays replayed without a clock "
              f"(each command from the physics step it arrived at, {int(plant['missed'].sum())} "
              f"missed); lockstep: no delay (quadjax.simulate, or MuJoCo's lock-step fly). "
              f"Measured end-to-end median {np.nanmedian(e2e) * 1e3:.3f} ms = "
              f"{np.nanmedian(e2e) / ts:.2f} control periods.")
    text = compare_markdown(header, names, metrics, differences)
    (out / "compare.md").write_text(text)
    (out / "compare.json").write_text(json.dumps(
        dict(metrics=metrics, differences=differences), indent=2, default=str) + "\n")
    print(text)
    return 0
