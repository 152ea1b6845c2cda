"""``quadjax reproduce``: the thesis' chapter-5 scenarios, their claims, figures and perturbed
copies."""

from __future__ import annotations

import json
import os
import time

import equinox as eqx
import jax
import jax.numpy as jnp
from tqdm import tqdm

from .. import closed_loop, reports, rundir, sweeps
from ..closed_loop import SimConfig
from ..metrics import (
    CLAIMS,
    check_claims,
    claim_probabilities,
    sensitivity,
    sensitivity_shifts,
    to_records,
)
from ..ocp import SolverConfig
from ..parallel import batch_devices, host_device_flag
from ..provenance import provenance
from ..scenarios import DEFAULTS, FAULT_SCENARIOS, SCENARIOS, scenarios
from ..sweeps import parse_config
from ..trajectories import save_trajectories
from ..tuning import load_weights
from ..validation import check_steps
from . import common
from . import reproduce_extras as extras

#: the perturbations of ``reproduce --samples``: each run's start moved horizontally by N(0, 5 cm) per
#: coordinate and its UGV speed scaled by N(1, 5 %); sample s is the same for every scenario
REPRODUCE_PERTURBATIONS = dict(
    start_offset={"normal": [0.0, 0.05], "axes": "xy"},
    speed={"normal": [1.0, 0.05], "relative": True},
)


#: ``reproduce --perturb``: what a perturbed copy draws besides the start and the UGV speed.
#: ``physical``: the plant the controller does not know, each factor multiplying the run's own
#: value (so a heavy or one-rotor scenario keeps its fault): mass N(1, 5 %), inertia N(1, 10 %)
#: (one factor for the three axes), each rotor's thrust efficiency N(1, 3 %), drag lognormal(0,
#: 0.3), the ground effect's rho N(1, 10 %), a motor time constant U(0, 20 ms) the model does not
#: have (docs/results.md gives the reasons; estimates, not measurements)
PERTURBATION_PRESETS = {
    "start": REPRODUCE_PERTURBATIONS,
    "physical": dict(
        REPRODUCE_PERTURBATIONS,
        plant_mass={"normal": [1.0, 0.05], "relative": True},
        plant_inertia={"normal": [1.0, 0.10], "relative": True},
        **{f"rotor{i}": {"normal": [1.0, 0.03], "relative": True} for i in (1, 2, 3, 4)},
        plant_drag={"lognormal": [0.0, 0.3], "relative": True},
        plant_rho={"normal": [1.0, 0.10], "relative": True},
        plant_motor_time_constant={"uniform": [0.0, 0.02]},
    ),
}
#: the physical draws and the sensing: a measurement delay of 0 or 1 control step (rounded from
#: U(-0.5, 1.5)), each noise block's std U(0, the "noise" fault's: 2 mm, 0.5 deg, 5 mm/s,
#: 0.05 rad/s) and its seed
PERTURBATION_PRESETS["sensing"] = dict(
    PERTURBATION_PRESETS["physical"],
    measurement_delay={"uniform": [-0.5, 1.5]},
    noise_std={"uniform": [[0.0, 0.0, 0.0, 0.0], [0.002, 0.00873, 0.005, 0.05]]},
    noise_seed={"uniform": [0.0, 1e6]},
)


def _monte_carlo_config(names, args) -> dict:
    """The sweep config of ``reproduce --samples``."""
    config = dict(
        scenario=list(names),
        duration=args.duration,
        horizon=args.horizon,
        samples=args.samples,
        seed=args.seed,
        chunk=min(len(names) * args.samples, 40),
        l1_substeps=args.l1_substeps,
        monte_carlo=PERTURBATION_PRESETS[args.perturb],
    )
    if args.weights:
        config["weights"] = args.weights
    return config


def _monte_carlo_claims(names, claims, args) -> str:
    config = _monte_carlo_config(names, args)
    out = os.path.join(args.out, "monte_carlo")
    print(
        f"quadjax reproduce: {args.samples} perturbed copies of chapter 5 ({args.perturb} "
        f"perturbations, seed {args.seed}; "
        f"resumable in {out})"
    )
    ds = sweeps.sweep(config, out=out, force=True, progress=not args.quiet)
    record = reports.claims_mc_record(
        claim_probabilities(ds), claims, args.samples, args.seed,
        PERTURBATION_PRESETS[args.perturb], provenance(),
    )
    record["preset"] = args.perturb
    with open(os.path.join(args.out, "claims_mc.json"), "w") as f:
        json.dump(record, f, indent=2)
    return reports.claims_mc_table(record["claims"], args.samples, args.seed, CLAIMS,
                                   args.perturb)


def run(args) -> int:
    names = list(common.scenario_names(args.scenarios))
    check_steps("", "--duration", args.duration, DEFAULTS["ts"])
    if args.samples == 1:
        raise ValueError(
            "--samples = 1: one perturbed copy gives no probability; give 0 (the nominal run "
            "only) or at least 2"
        )
    rundir.check_not_file(args.out)  # before JAX starts
    if args.devices != 1:
        # before any JAX backend starts: one host device per core, the batch sharded over them
        host_device_flag(args.devices or None)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    from ..plots import write_figures
    ts = DEFAULTS["ts"]
    steps = int(round(args.duration / ts))
    every = max(1, steps // 50)
    config = SimConfig(
        steps=steps, horizon=args.horizon, l1_substeps=args.l1_substeps, progress_every=every
    )
    weights = {}
    if args.weights:
        try:
            weights = load_weights(args.weights)
        except ValueError as e:
            raise ValueError(f"--weights: {e}") from None
    # every input is validated (the scenarios built, the Monte-Carlo config parsed) before the
    # directory is claimed: a bad argument writes nothing
    batch = scenarios(names, **weights)
    if args.samples:
        parse_config(_monte_carlo_config(names, args))
    if args.faults:
        extras.fault_batch(list(FAULT_SCENARIOS), weights)
    if args.cooperative:
        extras.cooperative_batch(names, weights)
    if args.touchdown:
        extras.touchdown_batch(names, weights)
    arguments = dict(
        scenarios=names,
        duration=args.duration,
        horizon=args.horizon,
        l1_substeps=args.l1_substeps,
        float32=args.float32,
        samples=args.samples,
        seed=args.seed,
        faults=args.faults,
        cooperative=args.cooperative,
        touchdown=args.touchdown,
        weights=weights,
        devices=args.devices,
    )
    if args.perturb != "start":  # the arguments of older runs stay as they were
        arguments["perturb"] = args.perturb
    rundir.prepare(args.out, "reproduce", arguments, force=args.force, inputs=[args.weights])
    if args.weights:
        print(f"quadjax reproduce: weights from {args.weights}: {', '.join(weights)}")
    common.report_setup("reproduce", "float32" if args.float32 else "float64", cache)

    print(
        f"quadjax reproduce: {len(names)} scenarios x {steps} NMPC steps (N = {args.horizon}, "
        f"Ts = {ts} s, {'float32' if args.float32 else 'float64'}), one vmapped compiled call "
        f"on {len(batch_devices(len(names)))} device(s)"
    )
    t0 = time.perf_counter()
    bar = tqdm(total=steps, desc="compiling + simulating", unit="step", disable=args.quiet)
    seen = {"k": 0, "compiled": False}

    def hook(k):
        if not seen["compiled"]:
            seen["compiled"] = True
            bar.set_description(f"simulating (compiled in {time.perf_counter() - t0:.0f} s)")
        bar.update(max(0, k - seen["k"]))
        seen["k"] = k

    # every scenario with its two sensitivity twins (the start moved by +-1e-9 m in x) in the same
    # batch: a lane's bits do not depend on its neighbours, so the nominal lanes are the runs
    # that a batch of the scenarios alone (or simulate of one) gives
    shifts = sensitivity_shifts(batch.x0, batch.x0.dtype)
    twins = [eqx.tree_at(lambda s: s.x0, batch, batch.x0.at[:, 0].add(d)) for d in shifts]
    lanes = jax.tree.map(lambda *a: jnp.concatenate(a), batch, *twins)
    everything = closed_loop.simulate_batch(lanes, config, progress=None if args.quiet else hook)
    jax.block_until_ready(everything)
    bar.update(steps - seen["k"])
    bar.close()
    t_sim = time.perf_counter() - t0
    B = len(names)
    trajs = jax.tree.map(lambda a: a[:B], everything)

    metrics = to_records(names, trajs, ts)
    claims = check_claims(metrics)
    sens = sensitivity(metrics, [
        to_records(names, jax.tree.map(lambda a, i=i: a[i * B:(i + 1) * B], everything), ts)
        for i in (1, 2)
    ])
    sens["shifts_m"] = list(shifts)
    for cid, c in claims.items():
        c["sensitive"] = sens["claims"][cid]["sensitive"]
    prov = provenance()
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump(dict(metrics, sensitivity=sens, provenance=prov), f, indent=2)
    with open(os.path.join(args.out, "claims.json"), "w") as f:
        json.dump(dict(claims, provenance=prov), f, indent=2)
    figs = write_figures(names, trajs, args.out)
    save_trajectories(os.path.join(args.out, "trajectories.npz"), names, trajs)
    header = reports.report_header(
        "quadjax reproduce: thesis chapter 5", len(names), config.steps, config.horizon,
        common.dtype_name(args), t_sim, prov,
    )
    summary = reports.reproduce_summary(names, metrics, claims, CLAIMS, SCENARIOS, header, sens)
    if args.samples:
        summary += _monte_carlo_claims(names, claims, args)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(summary)
    print(summary)
    if args.faults:
        print(extras.run_faults(config, weights, args))
    if args.cooperative:
        print(extras.run_cooperative(config, weights, args, names, metrics, trajs))
    if args.touchdown:
        print(extras.run_touchdown(config, weights, args, names))
    print(
        f"wrote {args.out}/metrics.json, claims.json, summary.md, {len(figs)} figures and "
        f"trajectories.npz in {time.perf_counter() - t0:.1f} s (redraw the figures from it: "
        f"quadjax.load_trajectories, quadjax.plots.write_figures)"
    )
    return 0


def add_parser(sub) -> None:
    rep = sub.add_parser(
        "reproduce", help="run the thesis' chapter-5 scenarios and check its claims"
    )
    rep.add_argument(
        "--out",
        default="out",
        help="output directory (default: out): metrics.json, claims.json, summary.md, the figures "
        "and trajectories.npz, the runs they plot (quadjax.load_trajectories reloads them, "
        "quadjax.plots.write_figures redraws the figures)",
    )
    common.out_options(rep, "a rerun of the same arguments rewrites its own files")
    rep.add_argument("--scenarios", default="", help="comma-separated subset (default: all)")
    common.declared(rep, common.CLI_OPTIONS, "duration", doc="seconds per run")
    common.declared(rep, SolverConfig, "horizon")
    common.declared(rep, SimConfig, "l1_substeps")
    rep.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    common.declared(rep, common.CLI_OPTIONS, "samples", 8, doc="also run K perturbed copies of "
                    "every scenario and report how often each claim holds (0: the nominal run "
                    "only)")
    common.declared(rep, common.CLI_OPTIONS, "seed")
    rep.add_argument("--perturb", default="start", choices=list(PERTURBATION_PRESETS),
                     help="what the perturbed copies draw: the start and the UGV speed ('start', "
                     "default), also the plant's mass, inertia, rotors, drag, rho and motor lag "
                     "('physical'), and also a measurement delay and sensor noise ('sensing')")
    rep.add_argument(
        "--faults",
        action="store_true",
        help="also run quadjax.FAULT_SCENARIOS (wind, gust, noise, delay, UGV braking and turning, "
        "inertia error, rotor loss) and write faults.md / faults.json / faults_trajectories.npz",
    )
    rep.add_argument(
        "--cooperative",
        action="store_true",
        help="also run the landing scenarios with the UGV helping (one joint NMPC of both "
        "vehicles) and write cooperative.md / cooperative.json / cooperative.png / "
        "cooperative_trajectories.npz",
    )
    rep.add_argument(
        "--touchdown",
        action="store_true",
        help="also land the landing scenarios on the deck (mission='touchdown': feet, contact, "
        "motor cut-off), with a braking and a turning UGV and legs 1 cm off the model's, and "
        "write touchdown.md / touchdown.json / touchdown.png / touchdown_trajectories.npz",
    )
    rep.add_argument(
        "--weights",
        default=None,
        help="a tuned.json of `quadjax tune` (or its directory): its weights replace Table 5.2's",
    )
    common.declared(rep, common.CLI_OPTIONS, "devices", doc="CPU devices to shard the scenarios "
                    "over (1: one device, results independent of the machine's core count; 0: "
                    "one per core, which changes the last bits and is no faster where the native "
                    "kernels already use every core; ignored if XLA_FLAGS already sets a host "
                    "device count)")

