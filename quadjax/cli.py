"""Command line.

``quadjax reproduce --out DIR`` runs chapter 5 and writes metrics, claims, figures and the
trajectories they plot (``trajectories.npz``: reload with ``quadjax.load_trajectories``);
``quadjax sweep CONFIG.toml --out DIR`` runs a resumable sweep / Monte-Carlo into a netCDF dataset;
``quadjax plot DIR`` draws a finished sweep; ``quadjax tune CONFIG.toml --out DIR`` tunes weights by
gradient; ``quadjax sensitivity NAME`` prints d metric / d parameter; ``quadjax list`` shows the
scenarios, overrides, metrics and prediction models.

A directory a command writes holds one run (``run.json``; ``quadjax.rundir``): another run into it
is refused unless ``--force``, which deletes what it replaces. A bad argument is one line,
``quadjax <command>: error: ...``, exit status 2, before anything is written or compiled.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import socket
import sys
import time
import tomllib
import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from . import closed_loop, reports, rundir, sweeps, tuning
from . import compare as compare_runs
from .closed_loop import STATUS, SimConfig
from .fleets import (
    FLEET_DEFAULTS,
    FLEET_OUTCOMES,
    FLEET_UNITS,
    fleet,
    fleet_metrics,
    simulate_fleet,
)
from .metrics import (
    CLAIMS,
    METRIC_NAMES,
    TOUCHDOWN_METRICS,
    check_claims,
    claim_probabilities,
    sensitivity,
    sensitivity_shifts,
    to_records,
)
from .mpc import native
from .native_model import LIBRARY
from .ocp import SolverConfig
from .options import options as options_schema
from .options import table as options_table
from .parallel import batch_devices, host_device_flag
from .provenance import provenance
from .realtime import cli as realtime_cli
from .scenarios import (
    DEFAULTS,
    FAULT_SCENARIOS,
    SCENARIOS,
    override_table,
    scenario,
    scenarios,
    stack,
    structure_groups,
)
from .sweeps import (
    FLEET_NAMES,
    PREDICTIONS,
    SEED_MAX,
    SWEEP_SIM_KEYS,
    check_size,
    estimate_memory,
    estimate_seconds,
    load_sweep,
    parse_config,
    sweep_inputs,
)
from .trajectories import save_trajectories
from .tuning import TuneConfig, load_weights, parse_tune_config
from .version import __version__

# the entry points that compile (closed_loop.simulate_batch, sweeps.sweep, tuning.tune,
# tuning.sensitivity) are called through their modules, so that a caller or a test that replaces
# one of them replaces it for the commands as well.
# matplotlib (through quadjax.plots) is imported by the commands that draw, not at module level:
# it would add a quarter to every command's start, `quadjax list` and `--help` included
# (``import quadjax.plots`` after ``import quadjax``: 1.58 s against 6.3 s, medians of 5 fresh
# processes on the loaded 2-core CPU); dask.distributed is an optional dependency (the
# ``cluster`` extra), imported by --cluster and --workers only



#: the example configs shipped with the package (``quadjax list examples``)
EXAMPLES = pathlib.Path(__file__).with_name("examples")

def _dtype(args) -> str:
    return "float32" if args.float32 else "float64"


def _reproduce(args) -> int:
    names = list(_scenario_names(args.scenarios))
    _check_duration("--duration", args.duration)
    _check_int("--horizon", args.horizon, 1)
    _check_int("--l1-substeps", args.l1_substeps, 1)
    _check_int("--samples", args.samples, 0)
    if args.samples == 1:
        raise ValueError(
            "--samples = 1: one perturbed copy gives no probability; give 0 (the nominal run "
            "only) or at least 2"
        )
    _check_int("--seed", args.seed, 0, SEED_MAX)
    _check_int("--devices", args.devices, 0)
    rundir.check_not_file(args.out)  # before JAX starts
    if args.devices != 1:
        # before any JAX backend starts: one host device per core, the batch sharded over them
        host_device_flag(args.devices or None)
    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    cache = _compile_cache(args.no_cache)
    from .plots import write_figures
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
        _fault_batch(list(FAULT_SCENARIOS), weights)
    if args.cooperative:
        _cooperative_batch(names, weights)
    if args.touchdown:
        _touchdown_batch(names, weights)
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
    _report_setup("reproduce", "float32" if args.float32 else "float64", cache)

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
        _dtype(args), t_sim, prov,
    )
    summary = reports.reproduce_summary(names, metrics, claims, CLAIMS, SCENARIOS, header, sens)
    if args.samples:
        summary += _monte_carlo_claims(names, claims, args)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(summary)
    print(summary)
    if args.faults:
        print(_faults(config, weights, args))
    if args.cooperative:
        print(_cooperative(config, weights, args, names, metrics, trajs))
    if args.touchdown:
        print(_touchdown(config, weights, args, names))
    print(
        f"wrote {args.out}/metrics.json, claims.json, summary.md, {len(figs)} figures and "
        f"trajectories.npz in {time.perf_counter() - t0:.1f} s (redraw the figures from it: "
        f"quadjax.load_trajectories, quadjax.plots.write_figures)"
    )
    return 0


def _scenario_names(text):
    names = list(SCENARIOS) if not text else text.split(",")
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(
            f"--scenarios: unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"--scenarios = {text!r} violates the rule: each scenario once")
    return names


def _check_int(option, value, lo, hi=None):
    if not isinstance(value, int) or value < lo or (hi is not None and value > hi):
        rule = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{option} = {value!r} violates the rule: an integer {rule}")


def _help(schema, name, default):
    """A flag's help from the option's declaration (quadjax.options), with the command's default."""
    spec = options_schema(schema)[name]
    return f"{spec.doc} ({spec.rule}; default {default})"


def _check_duration(option, value, ts=DEFAULTS["ts"]):
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{option} = {value!r} violates the rule: finite and > 0 (seconds)")
    if round(value / ts) < 1:
        raise ValueError(
            f"{option} = {value!r} violates the rule: at least one control step (ts = {ts} s)"
        )


def _faults(config, weights, args) -> str:
    """Run ``FAULT_SCENARIOS`` (one vmapped call) and write ``faults.json`` / ``faults.md``."""
    names = list(FAULT_SCENARIOS)
    t0 = time.perf_counter()
    trajs = _simulate_groups(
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
        config.horizon, _dtype(args), t_sim, provenance(),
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


def _touchdown_batch(names, weights):
    """The touchdown runs (``name -> (description, scenario)``): every landing scenario of
    ``names`` with ``mission='touchdown'``, then :data:`TOUCHDOWN_EXTRA`."""
    runs = {n: (SCENARIOS[n][0], scenario(n, mission="touchdown", **weights))
            for n in names if SCENARIOS[n][1].get("kind") != "hover"}
    for label, (name, kw, what) in TOUCHDOWN_EXTRA.items():
        runs[label] = (what, scenario(name, mission="touchdown", **kw, **weights))
    return runs


def _touchdown(config, weights, args, names) -> str:
    """Land on the deck (one vmapped call): ``touchdown.json`` / ``touchdown.md`` /
    ``touchdown.png`` / ``touchdown_trajectories.npz``; the chapter-5 runs are not touched."""
    from .plots import plot_touchdown

    runs = _touchdown_batch(names, weights)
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
        config.steps, config.horizon, _dtype(args), t_sim, prov,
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


def _cooperative_batch(names, weights):
    """The landing scenarios of ``names`` with the joint UAV + UGV NMPC (the hover one has no UGV)."""
    landings = [n for n in names if SCENARIOS[n][1].get("kind") != "hover"]
    if not landings:
        raise ValueError("--cooperative needs a landing scenario in --scenarios")
    return landings, stack([scenario(n, cooperative=True, **weights) for n in landings])


def _cooperative(config, weights, args, names, metrics, lf_trajs) -> str:
    """The landing scenarios again with the UGV helping (one vmapped call); ``cooperative.json`` /
    ``cooperative.md`` beside the thesis' leader-follower numbers (which it never changes)."""
    landings, batch = _cooperative_batch(names, weights)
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
        len(landings), config.steps, config.horizon, _dtype(args), t_sim, provenance(),
    )
    text = reports.cooperative_table(landings, metrics, coop, header)
    with open(os.path.join(args.out, "cooperative.md"), "w") as f:
        f.write(text)
    from .plots import plot_cooperative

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


def _fault_batch(names, weights):
    """The fault scenarios stacked by controller structure (checked before anything is written)."""
    return [group for _, group in _groups(_fault_scenarios(names, weights))]


def _groups(items):
    """``[(indices, stacked scenarios)]``, one per pytree structure (a delay-aware controller's
    scenario is another program than the thesis' controller's)."""
    return [(idx, stack([items[i] for i in idx])) for idx in structure_groups(items)]


def _simulate_groups(items, config):
    """``simulate_batch`` of each structure group of ``items``; the trajectories stacked back in
    the order of ``items``."""
    parts, where = [], []
    for idx, batch in _groups(items):
        parts.append(jax.tree.map(np.asarray, closed_loop.simulate_batch(batch, config)))
        where += idx
    inverse = np.argsort(np.asarray(where))
    return jax.tree.map(lambda *a: np.concatenate(a)[inverse], *parts)


def _sweep(args) -> int:
    rundir.check_not_file(args.out)  # before JAX starts
    try:
        with open(args.config, "rb") as f:
            raw = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(f"CONFIG: no such config file {args.config!r}") from None
    except IsADirectoryError:
        raise ValueError(f"CONFIG: {args.config!r} is a directory, not a TOML config "
                         f"file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"CONFIG: {args.config!r} is not valid TOML: {e}") from None
    _check_int("--devices", args.devices, 0)
    on_dask = _check_dask_options(args)
    if args.devices != 1:
        host_device_flag(args.devices or None)
    dtype = raw.get("dtype", "float64")
    jax.config.update("jax_enable_x64", dtype != "float32")
    cache = _compile_cache(args.no_cache)
    config = parse_config(dict(raw, dtype=dtype))
    check_size(config, args.allow_large)
    rundir.check(args.out, "sweep", config.to_dict(), force=args.force, run_id=config.fingerprint(),
                 inputs=sweep_inputs(args.config))
    client, cluster = _dask_client(args) if on_dask else (None, None)
    try:
        if client is None:
            where = f"on {len(jax.local_devices())} device(s)"
        else:
            threads = client.nthreads()
            what = "a local Dask cluster" if cluster else f"the Dask cluster {args.cluster}"
            where = f"on {what} ({len(threads)} worker(s), {sum(threads.values())} thread(s))"
        print(
            reports.sweep_plan_text(
                config, where, estimate_seconds(config), estimate_memory(config)
            )
        )
        _report_setup("sweep", config.dtype, cache)
        t0 = time.perf_counter()
        ds = sweeps.sweep(
            config,
            out=args.out,
            force=args.force,
            progress=not args.quiet,
            allow_large=args.allow_large,
            client=client,
        )
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    counts = {n: int((ds.outcome == i).sum()) for i, n in enumerate(STATUS.names)}
    print(reports.sweep_done_text(args.out, config.n_runs, time.perf_counter() - t0, counts))
    return 0


#: seconds ``--cluster`` waits for the scheduler to answer
_CONNECT_TIMEOUT_S = 10


def _check_dask_options(args) -> bool:
    """Validate ``--workers`` / ``--cluster`` before JAX starts; whether the sweep runs on Dask."""
    if args.workers is None and args.cluster is None:
        return False
    option = "--workers" if args.workers is not None else "--cluster"
    if args.workers is not None:
        _check_int("--workers", args.workers, 1)
        cores = os.cpu_count() or 1
        if args.workers > cores:
            raise ValueError(
                f"--workers = {args.workers} violates the rule: at most the {cores} core(s) of this "
                "machine (each worker is a process whose XLA uses every core; a larger cluster is "
                "--cluster ADDRESS)"
            )
    if args.devices != 1:
        raise ValueError(
            f"--devices = {args.devices} applies to a sweep in this process; with {option} every "
            "worker runs on its own devices (leave --devices out)"
        )
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError(
            f"{option} needs dask.distributed: pip install 'quadjax[cluster]'"
        ) from None
    if args.cluster is not None:
        from distributed.comm import parse_address, parse_host_port
        from distributed.comm.registry import get_backend

        try:
            scheme, location = parse_address(args.cluster)
            get_backend(scheme)  # an unknown scheme is a ValueError listing the known ones
            if scheme in ("tcp", "tls"):
                parse_host_port(location)
        except ValueError as e:
            raise ValueError(
                f"--cluster = {args.cluster!r} is not a scheduler address such as "
                f"tcp://host:8786 ({e})"
            ) from None
    return True


def _dask_client(args):
    """``(client, cluster)``: a ``distributed.Client`` of a local cluster of ``--workers`` processes
    (one thread each; ``cluster`` is it, to close) or of the scheduler at ``--cluster`` (``cluster``
    None); a scheduler that does not answer is a ``ValueError`` naming the address."""
    from distributed import Client, LocalCluster
    from distributed.comm import parse_address, parse_host_port

    if args.workers is not None:
        cluster = LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
        return Client(cluster), cluster
    scheme, location = parse_address(args.cluster)
    try:
        if scheme in ("tcp", "tls"):  # a plain probe first: a refused port fails at once
            socket.create_connection(parse_host_port(location), timeout=_CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ValueError(
            f"--cluster = {args.cluster!r}: no Dask scheduler answered there within "
            f"{_CONNECT_TIMEOUT_S} s ({e})"
        ) from None
    try:
        return Client(args.cluster, timeout=_CONNECT_TIMEOUT_S), None
    except Exception as e:  # whatever answered does not speak Dask's protocol (or timed out)
        raise ValueError(
            f"--cluster = {args.cluster!r}: what answered there is not a Dask scheduler "
            f"(within {_CONNECT_TIMEOUT_S} s: {type(e).__name__}: {' '.join(str(e).split())[:200]})"
        ) from None


def _plot(args) -> int:
    from .plots import write_sweep_figures
    if not os.path.exists(args.dir):
        raise ValueError(f"DIR {args.dir!r} does not exist (give a sweep's --out directory)")
    # a sweep's directory, or its results.nc: the figures go beside it by default
    here = args.dir if os.path.isdir(args.dir) else os.path.dirname(os.path.abspath(args.dir))
    out = args.out or os.path.join(here, "plots")
    rundir.check_not_file(out)  # before reading the sweep
    try:
        ds = load_sweep(args.dir)
    except FileNotFoundError as e:
        raise ValueError(f"DIR: {e}") from None
    dims = list(ds.outcome.dims)
    for option, d in (("--x", args.x), ("--y", args.y)):
        if d is not None and d not in dims:
            raise ValueError(f"{option} {d!r} is not a dimension of the sweep; known: {dims}")
    if args.x is not None and args.x == args.y:
        raise ValueError(f"--x and --y are both {args.x!r}: the heatmap needs two dimensions")
    scalars = [v for v in ds.data_vars if set(ds[v].dims) <= set(dims)]
    if args.metric not in ds.data_vars:
        raise ValueError(
            f"--metric {args.metric!r} is not a variable of the sweep; known: {scalars}"
        )
    if args.metric not in scalars:
        raise ValueError(
            f"--metric {args.metric!r} is a vector (dimensions {list(ds[args.metric].dims)}): "
            f"plot a scalar one; known: {scalars}"
        )
    select = {}
    for item in args.select:
        key, sep, value = item.partition("=")
        if not sep or key not in dims or key == "sample":
            raise ValueError(
                f"--select {item!r}: give DIM=VALUE with DIM a dimension; known: "
                f"{[d for d in dims if d != 'sample']}"
            )
        values = ds[key].values.tolist()
        if isinstance(values[0], bool):  # bool("False") is True: read the words
            v = {"true": True, "1": True, "false": False, "0": False}.get(value.lower())
        else:
            try:
                v = type(values[0])(value)
            except ValueError:
                v = None
        if v not in values:
            raise ValueError(f"--select {item!r}: {value!r} is not a value of {key}: {values}")
        select[key] = v
    rundir.prepare(out, "plot", {"sweep": ds.attrs.get("fingerprint")}, force=args.force,
                   inputs=[args.dir])
    paths = write_sweep_figures(ds, out, metric=args.metric, x=args.x, y=args.y, select=select)
    print("wrote " + ", ".join(paths))
    return 0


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


def _tune(args) -> int:
    rundir.check_not_file(args.out)  # before JAX starts
    args.devices = 1  # a tuning runs on this process's devices, or on the workers'
    on_dask = _check_dask_options(args)
    jax.config.update("jax_enable_x64", True)
    cache = _compile_cache(args.no_cache)
    config = parse_tune_config(args.config)
    rundir.prepare(args.out, "tune", config.to_dict(), force=args.force, inputs=[args.config])
    _report_setup("tune", "float64", cache)
    client, cluster = _dask_client(args) if on_dask else (None, None)
    where = "" if client is None else (
        f", on {'a local Dask cluster' if cluster else 'the Dask cluster ' + args.cluster} "
        f"({len(client.nthreads())} worker(s))")
    print(
        f"quadjax tune: {', '.join(config.parameters)} by {config.optimizer} over "
        f"{len(config.train)} training run(s) ({len(config.heldout)} held out), "
        f"{config.iterations} iterations, N = {config.horizon}, {config.duration} s{where}"
    )
    try:
        result = tuning.tune(config, out=args.out, progress=not args.quiet, client=client)
    except FloatingPointError as e:
        print(f"quadjax tune: error: {e}", file=sys.stderr)
        return 1
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    with open(os.path.join(args.out, "summary.md")) as f:
        print(f.read())
    print(
        f"wrote {args.out}/tuned.json, history.json, loss.png, summary.md; use them with "
        f"`quadjax reproduce --weights {args.out}/tuned.json` (train J {result.train_before:.4g}"
        f" -> {result.train_after:.4g})"
    )
    return 0


def _sensitivity(args) -> int:
    _check_duration("--duration", args.duration)
    _check_int("--horizon", args.horizon, 1)
    jax.config.update("jax_enable_x64", True)
    cache = _compile_cache(args.no_cache)
    cfg = SimConfig(steps=int(round(args.duration / DEFAULTS["ts"])), horizon=args.horizon,
                    init_iters=20)
    wrt = args.wrt.split(",")
    metrics = args.metrics.split(",") if args.metrics else None
    t0 = time.perf_counter()

    def started():
        print(f"sensitivity: compiling and running the forward-mode derivative of "
              f"{args.scenario} ({cfg.steps} steps, N = {args.horizon}, {len(wrt)} "
              f"direction(s); 2-3 min on 2 cores from a cold compilation cache) ...", file=sys.stderr,
              flush=True)

    # validates its names first, then says it compiles
    fixed = dict(_parse_value("--set", t) for t in args.set)
    da = tuning.sensitivity(args.scenario, wrt, metrics, config=cfg, on_start=started, **fixed)
    print(f"sensitivity: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    _report_setup("sensitivity", "float64", cache)
    text = reports.sensitivity_table(
        args.scenario, args.duration, args.horizon, da.attrs["at"], list(da.metric.values),
        list(da.parameter.values), da.value.values, da.values,
    )
    print(text, end="")
    return 0


def _parse_value(option, text):
    """A ``NAME=VALUE`` of ``--set`` / ``--vehicle``: the value as TOML reads it (a number, a
    boolean, a list of numbers), else the string."""
    if "=" not in text:
        raise ValueError(f"{option} {text!r} violates the rule: NAME=VALUE")
    name, value = text.split("=", 1)
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return name.strip(), parsed


def _fleet(args) -> int:
    _check_duration("--duration", args.duration)
    _check_int("--horizon", args.horizon, 1)
    _check_int("--n", args.n, 1)
    rundir.check_not_file(args.out)  # before JAX starts
    common = dict(_parse_value("--set", t) for t in args.set)
    per = [{} for _ in range(args.n)]
    for text in args.vehicle:
        if ":" not in text:
            raise ValueError(f"--vehicle {text!r} violates the rule: I:NAME=VALUE")
        i, rest = text.split(":", 1)
        if not i.strip().isdigit() or not int(i) < args.n:
            raise ValueError(f"--vehicle {text!r} violates the rule: I an integer in [0, n)")
        name, value = _parse_value("--vehicle", rest)
        per[int(i)][name] = value
    worlds = ["quadjax", "mujoco"] if args.world == "both" else [args.world]
    jax.config.update("jax_enable_x64", True)
    cache = _compile_cache(args.no_cache)
    from .plots import animate_fleet, plot_fleet
    fl = fleet(args.scenario, args.n, mission=args.mission, scheme=args.scheme,
               contact=args.contact, vehicles=per, **common)  # every input checked here
    if "mujoco" in worlds:
        from .worlds import mujoco as mj

        try:
            mj.require_mujoco()
        except ImportError as e:
            raise ValueError(str(e)) from None
    steps = int(round(args.duration / float(np.asarray(fl.vehicles.ts)[0])))
    config = SimConfig(steps=steps, horizon=args.horizon, progress_every=max(1, steps // 50))
    arguments = dict(scenario=args.scenario, n=args.n, mission=args.mission, scheme=args.scheme,
                     duration=args.duration, horizon=args.horizon, set=common, vehicles=per)
    if args.contact or args.world != "quadjax":  # the keys of older runs stay as they were
        arguments.update(contact=args.contact, world=args.world)
    rundir.prepare(args.out, "fleet", arguments, force=args.force)
    _report_setup("fleet", "float64", cache)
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


#: the worlds of ``quadjax fly --world``
WORLDS = ("quadjax", "mujoco", "both")


def _fly(args) -> int:
    """One scenario in quadjax's plant, in MuJoCo, or both, side by side."""
    _check_duration("--duration", args.duration)
    _check_int("--horizon", args.horizon, 1)
    if not (math.isfinite(args.timestep) and 0 < args.timestep <= DEFAULTS["ts"]):
        raise ValueError(f"--timestep = {args.timestep} violates the rule: 0 < timestep <= the "
                         f"control period ({DEFAULTS['ts']} s)")
    rundir.check_not_file(args.out)  # before JAX starts
    worlds = ["quadjax", "mujoco"] if args.world == "both" else [args.world]
    jax.config.update("jax_enable_x64", True)
    cache = _compile_cache(args.no_cache)
    overrides = dict(_parse_value("--set", t) for t in args.set)
    sc = scenario(args.scenario, mission=args.mission, **overrides)  # every input checked here
    ts = float(np.asarray(sc.ts))
    substeps = round(ts / args.timestep)
    if abs(substeps * args.timestep - ts) > 1e-9 * ts:
        raise ValueError(f"--timestep = {args.timestep} violates the rule: the control period "
                         f"ts = {ts} s is a whole number of timesteps")
    if "mujoco" in worlds:
        from .worlds import mujoco as mj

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
    _report_setup("fly", "float64", cache)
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
        from .plots import plot_touchdown

        plot_touchdown([(f"{args.scenario} ({w})", runs[w], sc) for w in names],
                       out / "touchdown.png")
        written.append("touchdown.png")
        if not args.no_animation:
            from .plots import animate_touchdown

            animate_touchdown([(w, runs[w], sc) for w in names], out / "touchdown.gif")
            written.append("touchdown.gif")
    text = reports.fly_summary(args.scenario, args.mission, args.duration, args.horizon,
                               args.timestep, names, metrics, wall)
    (out / "summary.md").write_text(text)
    print(text)
    print(f"wrote {args.out}/" + ", ".join(written))
    return 0


#: the prediction models ``quadjax kernels`` builds by default: those of the chapter-5 loops and
#: of the lag-aware NMPC (the stock model's hand-written kernels, MotorLagModel's generated ones)
KERNEL_PREDICTIONS = ("stock", "lag_aware")


def _kernels(args) -> int:
    """Build (or find in the cache) the native kernels the solver would build on first use, all
    at once on ``--jobs`` threads: one compiler each, so a machine's first run, a CI's test
    workers or a cluster's sweep workers find them built (``quadjax.mpc.native``'s cache)."""
    import concurrent.futures

    from .model import native_kernels
    from .predictions import PREDICTIONS
    from .scenarios import scenario

    bad = [p for p in args.predictions if p not in PREDICTIONS]
    if bad:
        raise ValueError(f"--predictions {bad[0]!r}: one of {', '.join(PREDICTIONS)}")
    _check_int("--jobs", args.jobs, 1)
    t0 = time.perf_counter()
    jax.config.update("jax_enable_x64", True)
    kw = dict(lag_aware=dict(lag_aware=True), ground_effect=dict(predict_ground_effect=True),
              cooperative=dict(cooperative=True), offset_free=dict(offset_free=True))
    models = {p: scenario("landing_l1_ge", **kw.get(p, {})).nmpc.prediction_model
              for p in args.predictions}
    work = [("riccati sweep", args.dtypes[0], lambda d: native.available())]
    work += [(f"{p} ({type(m).__name__})", d, lambda d, m=m: native_kernels(m, d) is not None)
             for p, m in models.items() for d in args.dtypes]

    def run(item):
        what, dtype, build = item
        t = time.perf_counter()
        ok = build(dtype)
        return what, dtype, ok, time.perf_counter() - t

    failed = 0
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for what, dtype, ok, dt in pool.map(run, work):
            failed += not ok
            print(f"quadjax kernels: {what}, {dtype}: {'ready' if ok else 'unavailable'} "
                  f"({dt:.1f} s)", file=sys.stderr)
    reason = native.unavailable_reason() or LIBRARY.unavailable_reason()
    where = native.cache_dir()
    print(f"quadjax kernels: {len(work) - failed} of {len(work)} ready in {where} "
          f"({time.perf_counter() - t0:.1f} s)" + (f"; {reason}" if reason else ""),
          file=sys.stderr)
    return 0 if not failed else 1


def _list(args) -> int:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (list, tuple)):
            return "(" + ", ".join(fmt(x) for x in v) + ")"
        return str(v)

    what = args.what
    lines = []
    if what in ("all", "scenarios"):
        lines += ["scenarios (the thesis' chapter 5; `quadjax reproduce`):"]
        lines += [f"  {n:<16} {d}" for n, (d, _) in SCENARIOS.items()]
    if what in ("all", "faults"):
        lines += ["fault scenarios (`quadjax reproduce --faults`, a sweep's scenario):"]
        lines += [f"  {n:<22} {d}" for n, (d, _) in FAULT_SCENARIOS.items()]
    if what in ("all", "missions"):
        lines += ["missions (scenario(name, mission=...), `quadjax fly --mission`):",
                  "  hover_above      the thesis' reference, landing_height above the deck "
                  "(default)",
                  "  touchdown        descend onto the deck, detect the touchdown, idle the rotors",
                  "  takeoff          from rest on the deck, rotors idle, to landing_height above it"]
    if what in ("all", "overrides"):
        lines += [
            "overrides (scenario() keywords, sweep grid / monte_carlo keys): name, default, unit;"
            " a QuadParams field bare sets model and plant, model_<field> / plant_<field> one:"
        ]
        lines += [f"  {n:<28} {fmt(v):<24} {u}".rstrip() for n, v, u in override_table()]
    if what in ("all", "metrics"):
        lines += ["metrics (run_metrics; sweep data variables):"]
        lines += [f"  {n}" for n in METRIC_NAMES]
        lines += ["  and of a touchdown or take-off run: " + ", ".join(TOUCHDOWN_METRICS)]
    if what in ("all", "fleet"):
        lines += ["fleet settings (quadjax.fleet() keywords, `quadjax fleet --set`; "
                  f"{', '.join(FLEET_NAMES)} are also grid / monte_carlo keys of a sweep with "
                  "`fleet = n`): name, default, unit:"]
        lines += [f"  {n:<28} {fmt(v):<24} {FLEET_UNITS[n]}".rstrip()
                  for n, v in FLEET_DEFAULTS.items()]
    if what in ("all", "predictions"):
        lines += ["prediction models (scenario(name, prediction=...), a sweep's `prediction`):"]
        lines += [
            f"  {n:<14} "
            + (", ".join(f"scenario({k}={v!r})" for k, v in kw.items()) or "the stock model")
            for n, kw in PREDICTIONS.items()
        ]
    if what in ("all", "examples"):
        lines += ["example configs shipped with the package (copy one and edit it):"]
        lines += [f"  {p.stem:<16} {p}" for p in sorted(EXAMPLES.glob("*.toml"))]
    if what in ("all", "options"):
        for cls, prefix, where in (
            (SimConfig, "sim", "SimConfig: the closed loop (a sweep config takes "
             f"{', '.join(k for k in SWEEP_SIM_KEYS if k in options_schema(SimConfig))} "
             "as keys)"),
            (SolverConfig, "solver", "SolverConfig: the NMPC's solver (SimConfig(solver=...); a "
             f"sweep config takes "
             f"{', '.join(k for k in SWEEP_SIM_KEYS if k in options_schema(SolverConfig))})"),
            (TuneConfig, "tune", "a tune config (`quadjax tune`)"),
        ):
            lines += [f"options of {where}: name, default, rule, doc:"]
            lines += [f"  {prefix + '.' + n:<24} {fmt(d)!s:<10} {rule}; {doc}"
                      for n, _, d, rule, doc in options_table(cls)]
    print("\n".join(lines))
    return 0


def _cache_dir(no_cache, environ, configured):
    """Where this command's JAX compilation cache is: ``None`` (off: ``--no-cache`` or
    ``QUADJAX_JAX_CACHE=0``), the directory JAX already has (``JAX_COMPILATION_CACHE_DIR``), or
    ``$QUADJAX_JAX_CACHE`` / ``$XDG_CACHE_HOME/quadjax/jax-cli`` / ``~/.cache/quadjax/jax-cli``."""
    env = environ.get("QUADJAX_JAX_CACHE")
    if no_cache or env == "0":
        return None
    if env:
        return env
    if configured:
        return configured
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "quadjax", "jax-cli")


def _compile_cache(no_cache: bool):
    """Turn JAX's persistent compilation cache on for this command (a rerun loads the compiled
    programs instead of compiling them; the numbers are the same); returns its directory or None."""
    path = _cache_dir(no_cache, os.environ, jax.config.jax_compilation_cache_dir)
    if path is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    if path != jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def _kernel_text(dtype) -> tuple[str, bool]:
    """Which kernels the solver runs here, and whether they are the native ones."""
    resolved = SolverConfig().resolve(None, dtype)
    if (resolved.riccati, resolved.integrator) == ("native", "native"):
        return "native C++ kernels (Riccati sweep, quadrotor Jacobians and rollouts)", True
    if jax.default_backend() != "cpu":
        reason = f"the backend is {jax.default_backend()} and they run on the CPU only"
    else:
        reason = native.unavailable_reason() or LIBRARY.unavailable_reason()
        reason = reason or "they disagree with the JAX step on this machine"
    return f"native kernels unavailable ({reason}); the solver runs on the JAX path", False


def _report_setup(command, dtype, cache):
    """One line on stderr: the kernels in use (a warning without the native ones) and the cache."""
    text, native_ok = _kernel_text(dtype)
    cache_text = f"compilation cache {cache}" if cache else "no compilation cache"
    print(
        f"quadjax {command}: {'' if native_ok else 'warning: '}{text}; {cache_text}",
        file=sys.stderr,
        flush=True,
    )


def _parser():
    parser = argparse.ArgumentParser(prog="quadjax", description=__doc__)
    parser.add_argument("--version", action="version", version=f"quadjax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    def out_options(p, what):
        p.add_argument(
            "--force",
            action="store_true",
            help=f"replace a directory holding another run (deletes its contents, never this "
            f"command's inputs); {what}",
        )
        p.add_argument(
            "--no-cache",
            action="store_true",
            help="no persistent compilation cache (default: $QUADJAX_JAX_CACHE or "
            "~/.cache/quadjax/jax-cli; QUADJAX_JAX_CACHE=0 also turns it off)",
        )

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
    out_options(rep, "a rerun of the same arguments rewrites its own files")
    rep.add_argument("--scenarios", default="", help="comma-separated subset (default: all)")
    rep.add_argument("--duration", type=float, default=10.0, help="seconds per run (default 10)")
    rep.add_argument("--horizon", type=int, default=100, help=_help(SolverConfig, "horizon", 100))
    rep.add_argument(
        "--l1-substeps", type=int, default=1, help=_help(SimConfig, "l1_substeps", 1)
    )
    rep.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.add_argument(
        "--samples",
        type=int,
        default=8,
        help="also run K perturbed copies of every scenario and report how often each claim holds "
        "(default 8; 0: the nominal run only)",
    )
    rep.add_argument("--seed", type=int, default=0, help="seed of the perturbations (default 0)")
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
    rep.add_argument(
        "--devices",
        type=int,
        default=1,
        help="CPU devices to shard the scenarios over (default 1: one device, results independent "
        "of the machine's core count; 0: one per core, which changes the last bits and is no "
        "faster where the native kernels already use every core; ignored if XLA_FLAGS already "
        "sets a host device count)",
    )
    sw = sub.add_parser(
        "sweep",
        help="run a parameter sweep / Monte-Carlo from a TOML config (resumable; see the README)",
    )
    sw.add_argument("config", help="the sweep's TOML file")
    sw.add_argument("--out", required=True, help="directory for chunks and results.nc")
    out_options(sw, "the same config resumes")
    sw.add_argument(
        "--allow-large",
        action="store_true",
        help=f"run more than {10_000_000:,} runs or past the memory estimate",
    )
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    sw.add_argument(
        "--devices",
        type=int,
        default=1,
        help="CPU devices to shard each chunk over (default 1; 0: one per core)",
    )
    on = sw.add_mutually_exclusive_group()
    on.add_argument(
        "--cluster",
        metavar="ADDRESS",
        default=None,
        help="run the chunks as tasks on the Dask scheduler at ADDRESS (tcp://host:8786; SLURM "
        "and cloud clusters: docs/sweeps.md); this process writes the chunks and results.nc, so a "
        "run resumes locally and the reverse (pip install 'quadjax[cluster]')",
    )
    on.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="start a local Dask cluster of N worker processes (one thread each) and run the "
        "chunks on it",
    )
    pl = sub.add_parser(
        "plot", help="figures of a finished sweep (metric lines, heatmap, success map)"
    )
    pl.add_argument("dir", help="the sweep's --out directory")
    pl.add_argument("--metric", default="steady_altitude_error_m", help="data variable to plot")
    pl.add_argument("--x", default=None, help="dimension on the x axis (default: every swept one)")
    pl.add_argument(
        "--y",
        default=None,
        help="second dimension of the heatmap and success map (with --x or alone; the other from "
        "the swept ones)",
    )
    pl.add_argument(
        "--select",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="value of a dimension that is not plotted (default: its first value); repeatable",
    )
    pl.add_argument("--out", default=None, help="directory for the PNGs (default: DIR/plots)")
    pl.add_argument(
        "--force",
        action="store_true",
        help="replace a directory holding another run (deletes its contents); plots of the same "
        "sweep are added or rewritten",
    )
    tu = sub.add_parser(
        "tune", help="tune weights by gradient through the closed loop (TOML config)"
    )
    tu.add_argument("config", help="the tuning's TOML file")
    tu.add_argument("--out", required=True, help="directory for tuned.json, history.json, ...")
    out_options(tu, "a rerun of the same config rewrites its own files")
    tu.add_argument("--quiet", action="store_true", help="no progress bar")
    on = tu.add_mutually_exclusive_group()
    on.add_argument(
        "--cluster",
        metavar="ADDRESS",
        default=None,
        help="each iteration's gradient of each training run is a task on the Dask scheduler at "
        "ADDRESS; the optimiser and the files stay here (pip install 'quadjax[cluster]')",
    )
    on.add_argument(
        "--workers", type=int, default=None, metavar="N",
        help="start a local Dask cluster of N worker processes and compute the gradients on it",
    )
    se = sub.add_parser("sensitivity", help="d metric / d parameter of one scenario (forward mode)")
    se.add_argument("scenario", help="a name of quadjax.SCENARIOS")
    se.add_argument(
        "--wrt",
        default="mass_factor,rho,speed,l1_cutoff,l1_a",
        help="comma-separated scalar scenario() overrides (default mass_factor,rho,speed,l1_cutoff,l1_a)",
    )
    se.add_argument(
        "--metrics",
        default="",
        help="comma-separated run_metrics names (default: the continuous ones, "
        + ", ".join(tuning.SENSITIVITY_METRICS)
        + ")",
    )
    se.add_argument("--duration", type=float, default=6.0, help="seconds (default 6)")
    se.add_argument("--horizon", type=int, default=50, help=_help(SolverConfig, "horizon", 50))
    se.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a scenario() override held fixed (repeatable; a TOML value: "
                    "--set 'start_offset=[-2, 0, -4.7]')")
    se.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")
    fy = sub.add_parser(
        "fly", help="one scenario in quadjax's plant, in MuJoCo, or both side by side"
    )
    fy.add_argument("scenario", help="a name of quadjax.SCENARIOS or quadjax.FAULT_SCENARIOS")
    fy.add_argument("--mission", default="touchdown",
                    choices=["touchdown", "takeoff", "hover_above"],
                    help="land on the deck (default), take off from it, or the thesis' hover "
                    "above it")
    fy.add_argument("--world", default="both", choices=list(WORLDS),
                    help="quadjax's plant, MuJoCo (pip install 'quadjax[mujoco]') or both "
                    "(default)")
    fy.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    fy.add_argument("--horizon", type=int, default=100, help=_help(SolverConfig, "horizon", 100))
    fy.add_argument("--timestep", type=float, default=0.001,
                    help="the physics step of both worlds (s, default 0.001)")
    fy.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a scenario() override (repeatable; a TOML value)")
    fy.add_argument("--out", default="out/fly", help="output directory (default out/fly)")
    out_options(fy, "a rerun of the same arguments rewrites its own files")
    fy.add_argument("--no-animation", action="store_true", help="no touchdown.gif")
    fy.add_argument("--quiet", action="store_true", help="no progress bar")
    fl = sub.add_parser(
        "fleet", help="several quadrotors land on (or take off from) the pads of one UGV deck"
    )
    fl.add_argument("scenario", nargs="?", default="landing_l1_ge",
                    help="every vehicle's landing scenario (default landing_l1_ge)")
    fl.add_argument("--n", type=int, default=4, help="vehicles (default 4)")
    fl.add_argument("--mission", default="landing", choices=["landing", "takeoff"],
                    help="land on the pads or take off to the stations (default landing)")
    fl.add_argument("--scheme", default="priority", choices=["priority", "jacobi", "none"],
                    help="whom each vehicle yields to (default priority; none: no separation "
                    "constraints)")
    fl.add_argument("--contact", action="store_true",
                    help="land on the pads (feet, contact, idle rotors) or take off from rest on "
                    "them: every vehicle's touchdown mission")
    fl.add_argument("--world", default="quadjax", choices=list(WORLDS),
                    help="quadjax's plant (default), MuJoCo (pip install 'quadjax[mujoco]') or "
                    "both")
    fl.add_argument("--duration", type=float, default=10.0, help="seconds (default 10)")
    fl.add_argument("--horizon", type=int, default=100, help=_help(SolverConfig, "horizon", 100))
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
    out_options(fl, "a rerun of the same arguments rewrites its own files")
    realtime_cli.add_parser(sub, out_options)
    ke = sub.add_parser(
        "kernels", help="build the native C++ kernels now, in parallel (else on first use)")
    ke.add_argument("--predictions", nargs="+", default=list(KERNEL_PREDICTIONS),
                    metavar="NAME", help="prediction models whose kernels to build (default: "
                    f"{' '.join(KERNEL_PREDICTIONS)}; `quadjax list predictions`)")
    ke.add_argument("--dtypes", nargs="+", default=["float64"], choices=["float64", "float32"],
                    help="precisions (default: float64)")
    ke.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="compilers at once (default: the CPU count)")
    ls = sub.add_parser(
        "list", help="scenarios, fault scenarios, overrides (defaults, units), metrics, models, "
        "options"
    )
    ls.add_argument(
        "what",
        nargs="?",
        default="all",
        choices=["all", "scenarios", "faults", "missions", "overrides", "metrics",
                 "predictions", "fleet", "options", "examples"],
        help="what to list (default: all)",
    )
    co = sub.add_parser(
        "compare",
        help="two reproduce directories: which values moved, by how much, and whether the runs "
        "agree as two machines should (the same claims, non-sensitive metrics within --rtol)",
    )
    co.add_argument("new", help="a `quadjax reproduce` output directory")
    co.add_argument("base", help="the one to compare it with")
    co.add_argument("--rtol", type=float, default=compare_runs.RTOL,
                    help=f"relative tolerance of a non-sensitive metric (default "
                    f"{compare_runs.RTOL:g}; 0: every value identical)")
    co.add_argument("--atol", type=float, default=compare_runs.ATOL,
                    help=f"absolute tolerance next to zero (default {compare_runs.ATOL:g})")
    return parser


def _compare(args) -> int:
    for name in ("--rtol", "--atol"):
        v = getattr(args, name[2:])
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} = {v}: a finite number >= 0")
    result = compare_runs.compare(
        compare_runs.load_run(args.new), compare_runs.load_run(args.base), args.rtol, args.atol
    )
    print(compare_runs.format_comparison(result, (args.new, args.base)))
    if args.rtol == 0 and args.atol == 0:
        return 0 if result["identical"] else 1
    return 0 if result["agree"] else 1


COMMANDS = dict(
    compare=_compare,
    kernels=_kernels,
    reproduce=_reproduce,
    sweep=_sweep,
    plot=_plot,
    tune=_tune,
    sensitivity=_sensitivity,
    list=_list,
    fleet=_fleet,
    fly=_fly,
    realtime=lambda args: realtime_cli.main(args, types.SimpleNamespace(
        check_int=_check_int, check_duration=_check_duration, parse_value=_parse_value,
        compile_cache=_compile_cache, report_setup=_report_setup)),
)


def main(argv=None) -> int:
    """Run a command; returns its exit status. A bad argument or config is one line on stderr,
    ``quadjax <command>: error: ...``, and status 2 (as argparse's own errors), never a traceback
    (``QUADJAX_TRACEBACK=1`` shows it). Nothing is written or compiled before every input passed."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help, --version, argparse's usage errors
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    before = rundir.held()
    try:
        try:
            return COMMANDS[args.command](args)
        finally:
            rundir.release_all(keep=before)  # what the command wrote is recorded in run.json
    except KeyboardInterrupt:  # Ctrl-C: what was written stays, and a rerun resumes from it
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        where = getattr(args, "out", None)
        print(f"quadjax {args.command}: interrupted"
              + (f"; what was written to {where} is kept: rerun the same command to go on"
                 if where else ""), file=sys.stderr)
        return 130
    except (ValueError, TypeError) as e:
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        message = " ".join(str(e).split())
        print(f"quadjax {args.command}: error: {message}", file=sys.stderr)
        return 2
    except OSError as e:  # the machine's: a full disk, a file that vanished (what was written stays)
        if os.environ.get("QUADJAX_TRACEBACK") == "1":
            raise
        print(f"quadjax {args.command}: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
