"""``quadjax realtime SCENARIO --fleet N``: the plant and each vehicle's controller in processes
of their own, exchanging plans on ``/cf{i}/plan``; its ``compare``: the run beside
:func:`quadjax.simulate_fleet` of the same fleet."""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys

import numpy as np

__all__ = ["run", "compare", "fleet_kwargs"]

#: ``--mission`` of ``quadjax realtime`` -> ``quadjax.fleet``'s mission and contact
MISSIONS = {"touchdown": ("landing", True), "takeoff": ("takeoff", True),
            "hover_above": ("landing", False)}


def fleet_kwargs(mission: str, scheme: str, overrides: dict) -> dict:
    """``quadjax.fleet``'s keyword arguments of a real-time fleet run's command line."""
    m, contact = MISSIONS[mission]
    return dict(mission=m, contact=contact, scheme=scheme, **overrides)


def _say(args, text) -> None:
    if not args.quiet:
        print(f"quadjax realtime: {text}", file=sys.stderr, flush=True)


def _trajectories(fl, steps, out):
    """The vehicles' trajectories of a run's logs, stacked on the vehicle axis (NumPy)."""
    import jax

    from ..realtime.runner import trajectory

    trs = [trajectory(jax.tree.map(lambda a, i=i: a[i], fl.vehicles), steps, p, c)
           for i, (p, c) in enumerate(zip(out["plant"]["vehicles"], out["vehicles"],
                                          strict=True))]
    return jax.tree.map(lambda *a: np.stack([np.asarray(x) for x in a]), *trs)


def _metrics(tr, fl):
    import jax
    import jax.numpy as jnp

    from ..closed_loop import STATUS
    from ..fleets import FLEET_OUTCOMES, fleet_metrics

    m = jax.device_get(fleet_metrics(jax.tree.map(jnp.asarray, tr), fl))
    per = {k: np.asarray(v).tolist() for k, v in m.items() if np.ndim(v) == 1}
    per["outcome"] = [STATUS.names[int(c)] for c in per["outcome"]]
    summary = {k: np.asarray(v).item() for k, v in m.items() if np.ndim(v) == 0}
    summary["fleet_outcome"] = FLEET_OUTCOMES[int(summary["fleet_outcome"])]
    return summary, per


def run(args, overrides: dict, domain: int, cache) -> int:
    """The fleet's run of ``quadjax realtime`` (``args.fleet`` vehicles)."""
    from .. import reports
    from ..realtime.fleet import FleetRunSpec, fleet_timing, run_fleet
    from ..realtime.report import plot_latency, timing_markdown
    from ..validation import check_steps
    from . import common

    if not 2 <= args.fleet <= 16:
        raise ValueError(f"--fleet = {args.fleet} violates the rule: 2 <= fleet <= 16 vehicles")
    args.scheme = args.scheme or "priority"
    kw = fleet_kwargs(args.mission, args.scheme, overrides)
    spec = FleetRunSpec(scenario=args.scenario, n=args.fleet, fleet=kw, steps=1,
                        horizon=args.horizon, timestep=args.timestep, clock=args.clock,
                        cache=cache, rti_split=args.rti == "split")
    fl, _ = spec.build()  # every input checked here
    ts = float(np.asarray(fl.vehicles.ts)[0])
    check_steps("", "--duration", args.duration, ts)
    sub = round(ts / args.timestep) if args.timestep > 0 else 0
    if not (np.isfinite(args.timestep) and sub >= 1
            and abs(sub * args.timestep - ts) <= 1e-9 * ts):
        raise ValueError(f"--timestep = {args.timestep} violates the rule: the control period "
                         f"ts = {ts} s is a whole number (>= 1) of timesteps")
    steps = int(round(args.duration / ts))
    spec = dataclasses.replace(spec, steps=steps)
    arguments = dict(scenario=args.scenario, fleet=args.fleet, scheme=args.scheme,
                     mission=args.mission, plant=args.plant, duration=args.duration,
                     rate=1.0 / ts, horizon=args.horizon, timestep=args.timestep,
                     clock=args.clock, rti=args.rti, transport=args.transport, domain=domain,
                     set=overrides)
    common.start_realtime_run(args, arguments, cache)
    where = (f"DDS domain {domain} (topics /cf{{1..{args.fleet}}}/odom, /rotor_thrust, /plan "
             f"and /ugv/odom)" if args.transport == "dds" else "pipes")
    _say(args, f"starting the plant and {args.fleet} vehicles' controllers in "
         f"{args.fleet + 1} processes over {where}; compiling")

    out, wall = common.timed_run(lambda text: _say(args, text), run_fleet, spec,
                                 args.transport, domain)
    o = pathlib.Path(args.out)
    tr = _trajectories(fl, steps, out)
    summary, per = _metrics(tr, fl)
    timing = fleet_timing(out, ts)
    from ..plots import plot_fleet
    from ..trajectories import save_trajectories

    title = f"{args.fleet} x {args.scenario}, {args.mission}, {args.scheme}"
    plot_fleet(tr, fl, o / "fleet.png", f"{title} (real time)")
    save_trajectories(o / "trajectories.npz", [f"vehicle_{i}" for i in range(args.fleet)], tr)
    arrays = {f"plant/{k}": v for k, v in out["plant"].items() if k != "vehicles"}
    for i, (p, c) in enumerate(zip(out["plant"]["vehicles"], out["vehicles"], strict=True)):
        for side, log in (("plant", p), ("controller", c)):
            arrays.update({f"cf{i + 1}/{side}/{k}": np.asarray(v) for k, v in log.items()
                           if isinstance(v, np.ndarray | int | float) and
                           np.asarray(v).dtype != object})
        plot_latency(p, c, ts, o / f"latency_cf{i + 1}.png")
    np.savez(o / "timing.npz", **arrays)
    text = reports.fleet_summary(f"{title} (real time)", args.duration, args.horizon, wall,
                                 summary, per).replace("simulated (compile included)",
                                                       "run (start-up included)")
    plan_age = np.stack([c["plan_age"] for c in out["vehicles"]])
    for i, (s, c) in enumerate(zip(timing, out["vehicles"], strict=True)):
        wait = c["plan_wait"]
        others = np.delete(plan_age[i], i, axis=1)[np.isfinite(c["compute_start"])]
        header = (f"## cf{i + 1}\n\nStart-up {out['startup_s'][i]:.1f} s. The neighbours' plans "
                  f"of the period waited for: median {np.nanmedian(wait) * 1e3:.3f} ms; of the "
                  f"steps answered, a neighbour's plan used as of its period "
                  f"{np.mean(others == 0) * 100:.1f} %, a period or more old "
                  f"{np.mean(others > 0) * 100:.1f} %, none {np.mean(others < 0) * 100:.1f} %.")
        text += "\n" + timing_markdown(s, header, ts, split=spec.rti_split)
    text += (f"\nClosest pair over the run: {np.min(out['plant']['min_distance']):.3f} m; "
             f"periods ending with a pair closer than the collision distance: "
             f"{out['plant']['collisions']}.\n")
    (o / "timing.md").write_text(text)
    from ..provenance import provenance

    (o / "metrics.json").write_text(json.dumps(
        dict(fleet=summary, vehicles=per, timing=timing, startup_s=out["startup_s"],
             wall_s=wall, min_distance_m=float(np.min(out["plant"]["min_distance"])),
             collision_periods=out["plant"]["collisions"], arguments=arguments,
             provenance=provenance()), indent=2, default=str) + "\n")
    print(text + f"\nWritten to {o}: timing.md, timing.npz, fleet.png, latency_cf*.png, "
          f"metrics.json, trajectories.npz.")
    return 0


def _load_fleet_logs(path, n: int) -> dict:
    """A fleet run's logs (``timing.npz``) as :func:`quadjax.realtime.fleet.run_fleet` returned
    them."""
    try:
        with np.load(path) as z:
            arrays = {key: z[key] for key in z.files}
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not a real-time fleet run's timing file: {e}") from None
    side = lambda i, name: {k.split("/", 2)[2]: v for k, v in arrays.items()  # noqa: E731
                            if k.startswith(f"cf{i + 1}/{name}/")}
    return dict(plant=dict(vehicles=[side(i, "plant") for i in range(n)]),
                vehicles=[side(i, "controller") for i in range(n)])


def compare(args, run: dict, cache=None) -> int:
    """A fleet's run beside :func:`quadjax.simulate_fleet` of the same fleet (no delay) and
    beside its replay (:func:`quadjax.realtime.fleet.replay_fleet`): ``compare.md`` /
    ``compare.json``."""
    import jax

    from ..closed_loop import SimConfig
    from ..fleets import fleet, simulate_fleet
    from ..trajectories import load_trajectories

    a = run["arguments"]
    out = pathlib.Path(args.dir)
    fl = fleet(a["scenario"], n=a["fleet"], **fleet_kwargs(a["mission"], a["scheme"], a["set"]))
    steps = int(round(a["duration"] * a["rate"]))
    split = a.get("rti", "joint") == "split"  # a run before --rti reached fleets: whole
    config = SimConfig(steps=steps, horizon=a["horizon"], rti_split=split,
                       plant_substeps=max(1, round(1.0 / a["rate"] / a["timestep"])))
    _say(args, "simulating the fleet without delay")
    sim = jax.device_get(simulate_fleet(fl, config))
    loaded = load_trajectories(out / "trajectories.npz")
    rt = jax.tree.map(lambda *v: np.stack([np.asarray(x) for x in v]),
                      *[loaded[f"vehicle_{i}"] for i in range(a["fleet"])])
    s_rt, p_rt = _metrics(rt, fl)
    s_sim, p_sim = _metrics(sim, fl)
    gap = np.nanmax(np.abs(np.asarray(rt.x)[..., :3] - np.asarray(sim.x)[..., :3]), axis=(1, 2))
    _say(args, "replaying the run's measured delays")
    from ..realtime.fleet import FleetRunSpec, replay_fleet

    spec = FleetRunSpec(scenario=a["scenario"], n=a["fleet"],
                        fleet=fleet_kwargs(a["mission"], a["scheme"], a["set"]), steps=steps,
                        horizon=a["horizon"], timestep=a["timestep"], clock=a["clock"],
                        cache=cache, rti_split=split)
    rep = replay_fleet(spec, _load_fleet_logs(out / "timing.npz", a["fleet"]))
    replay_gap = [float(np.nanmax(np.abs(r["xs"][:, :3] - np.asarray(rt.x)[i, :len(r["xs"]), :3])))
                  for i, r in enumerate(rep)]
    lines = [f"# quadjax realtime compare: {a['fleet']} x {a['scenario']}, mission "
             f"{a['mission']}, scheme {a['scheme']}", "",
             f"realtime: the run of {out} (clock {a['clock']}, transport {a['transport']}); "
             f"simulated: quadjax.simulate_fleet of the same fleet, no delay.", "",
             "| fleet | realtime | simulated |", "|---|---|---|"]
    from ..reports import cell

    lines += [f"| {k} | {cell(s_rt[k])} | {cell(s_sim[k])} |" for k in s_rt]
    lines += ["", "| vehicle | outcome (rt / sim) | target error m (rt / sim) | largest position "
              "gap to sim m | to the replay m |", "|---|---|---|---|---|"]
    for i in range(a["fleet"]):
        lines.append(f"| cf{i + 1} | {p_rt['outcome'][i]} / {p_sim['outcome'][i]} | "
                     f"{p_rt['target_error_m'][i]:.4f} / {p_sim['target_error_m'][i]:.4f} | "
                     f"{gap[i]:.4f} | {replay_gap[i]:.1e} |")
    lines += ["", "replay: the run again without a clock, each command from the physics step it "
              "took over at, each step with the deck report and the neighbours' plans it used "
              "(quadjax.realtime.fleet.replay_fleet): the accounting of what arrived when is "
              "whole when the gap is round-off."]
    text = "\n".join(lines) + "\n"
    (out / "compare.md").write_text(text)
    (out / "compare.json").write_text(json.dumps(
        dict(realtime=dict(fleet=s_rt, vehicles=p_rt), simulated=dict(fleet=s_sim,
             vehicles=p_sim), position_gap_m=gap.tolist(), replay_gap_m=replay_gap), indent=2,
        default=str) + "\n")
    print(text)
    return 0
