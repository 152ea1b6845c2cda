"""A sweep's plan: the run table, the Monte-Carlo draws, the static-shape groups and their chunks,
and the size, memory and time estimates that refuse a sweep too large before it starts."""

from __future__ import annotations

import dataclasses
import os
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from ..scenarios import DEFAULTS, FAULT_SCENARIOS, SCENARIOS, structure_groups
from .config import VECTOR_LENGTHS, SweepConfig, base_value, build_run, parse_config

__all__ = [
    "run_table",
    "monte_carlo_draws",
    "resolve_runs",
    "check_scenarios",
    "group_runs",
    "run_structures",
    "make_run",
    "sim_config",
    "estimate_memory",
    "estimate_seconds",
    "check_size",
    "MAX_RUNS",
]

def make_run(config, name, kw):
    return build_run(config.fleet, config.mission, config.scheme, name, kw)


def run_table(config: SweepConfig) -> list:
    """Every run as ``(scenario, overrides, horizon, steps)`` in the dataset's C order (no draws).

    ``overrides`` holds the run's ``prediction`` unless it is ``"stock"``."""
    config = parse_config(config)
    runs = []
    for idx in np.ndindex(*config.shape):
        point, scen, horizon = {}, config.scenario[0], None
        if config.prediction[0] != "stock":
            point["prediction"] = config.prediction[0]
        for (name, values), i in zip(config.dims, idx, strict=True):
            if name == "scenario":
                scen = values[i]
            elif name == "horizon":
                horizon = values[i]
            elif name == "prediction":
                point.pop("prediction", None)
                if values[i] != "stock":
                    point[name] = values[i]
            elif name != "sample":
                point[name] = values[i]
        ts = point.get("ts", DEFAULTS["ts"])
        runs.append((scen, point, horizon, int(round(config.duration / ts))))
    return runs


def monte_carlo_draws(config: SweepConfig, dtype) -> dict:
    """Monte-Carlo values ``{name: array (n_runs,) or (n_runs, 3)}``, run order of ``run_table``."""
    if not config.monte_carlo:
        return {}
    n, samples = config.n_runs, config.samples
    if config.paired:
        indices = np.arange(samples)
    else:
        indices = np.arange(n)
    root = jax.random.PRNGKey(config.seed)
    out = {}
    for name, draw in config.monte_carlo:
        tag = zlib.crc32(name.encode()) & 0x7FFFFFFF
        shape = () if draw.relative else (VECTOR_LENGTHS[name],) if name in VECTOR_LENGTHS else ()

        def one(i, draw=draw, tag=tag, shape=shape):
            key = jax.random.fold_in(jax.random.fold_in(root, i), tag)
            return draw.sample(key, shape, dtype)

        values = np.asarray(jax.vmap(one)(jnp.asarray(indices)), dtype=np.float64)
        if name == "start_offset":
            mask = np.array([c in draw.axes for c in "xyz"])
            values = np.where(mask, values, 0.0)
        if name in INTEGER_NAMES and not draw.relative:  # a count: the draw rounded
            values = np.round(values) + 0.0  # (+ 0.0: no -0.0)
        if config.paired:  # the sample index is the last axis of the run order
            values = np.take(values, np.arange(n) % samples, axis=0)
        out[name] = values
    return out


def resolve_runs(config, runs, draws):
    """Per-run ``scenario()`` keyword arguments: the grid point plus the draws (relative draws
    multiply the value the run would have without them)."""
    relative = {name for name, d in config.monte_carlo if d.relative}
    out = []
    fixed = {k: list(v) if isinstance(v, tuple) else v for k, v in config.weights}
    for i, (scen, point, _, _) in enumerate(runs):
        kw = dict(fixed, **point)
        for name, values in draws.items():
            v = values[i]
            if name == "start_offset":
                kw[name] = tuple(float(c) for c in v)
            elif name in relative:
                base = np.asarray(point.get(name, base_value(name, scen)), dtype=float)
                kw[name] = float(base) * float(v) if base.ndim == 0 else (base * float(v)).tolist()
            elif np.ndim(v):  # a vector's absolute draw, each component its own
                kw[name] = [float(c) for c in v]
            else:
                kw[name] = float(v)
        if (DELAY_NAMES & set(draws) and "assumed_delay" not in kw
                and _delay_aware(scen, kw)):
            # the controller keeps the delay it was configured with: a drawn plant delay is the
            # world's, never handed to the controller
            nominal = point.get("measurement_delay", base_value("measurement_delay", scen))
            kw["assumed_delay"] = float(nominal) * float(point.get("ts", base_value("ts", scen)))
        if config.fleet:  # each vehicle's own start draws (start_jitter): paired as the others
            sample = i % config.samples if config.paired else i
            kw["jitter_seed"] = config.seed * _JITTER_STRIDE + sample
        out.append(kw)
    return out


#: overrides that count (control steps, a seed): a Monte-Carlo draw of one is rounded
INTEGER_NAMES = {"measurement_delay", "delay_jitter", "noise_seed", "ugv_delay"}
#: the plant's delay: drawing it leaves a delay-aware controller's assumed delay at its nominal
DELAY_NAMES = {"measurement_delay", "delay_jitter"}


def _delay_aware(scen, kw) -> bool:
    """Whether a run's controller is delay-aware (its scenario's entry or its prediction)."""
    settings = (SCENARIOS.get(scen) or FAULT_SCENARIOS[scen])[1]
    return bool(settings.get("delay_aware")) or kw.get("prediction") == "delay_aware"


#: a fleet sweep's ``jitter_seed`` of sample ``s``: ``seed * _JITTER_STRIDE + s``
_JITTER_STRIDE = 1_000_003


def check_scenarios(config, runs, kwargs):
    """Build a scenario for every grid value alone, for the extreme draws alone, and for the first
    run (cheap, no compile), so that a bad value fails with its key before anything compiles."""
    name0 = config.scenario[0]
    tries = [(f"grid.{key}", v, name0, {key: v}) for key, values in config.grid for v in values]
    for key, _ in config.monte_carlo:
        size = np.array([np.linalg.norm(np.atleast_1d(kw[key])) for kw in kwargs])
        for i in sorted({int(np.argmin(size)), int(np.argmax(size))}):
            tries.append((f"monte_carlo.{key}", kwargs[i][key], runs[i][0], {key: kwargs[i][key]}))
    for i in range(len(runs)) if len(runs) <= 64 else (0, len(runs) - 1):
        tries.append(("the run", dict(scenario=runs[i][0], **kwargs[i]), runs[i][0], kwargs[i]))
    for key, value, name, kw in tries:
        try:
            make_run(config, name, kw)
        except (ValueError, TypeError) as e:
            raise type(e)(
                f"sweep config: {key} = {value!r} gives an invalid scenario: {e}"
            ) from None
    # every run's measurement delay against its own length (no scenario built: a grid or draw of
    # the delay, or a delayed scenario in a short run, fails here and not when its chunk runs)
    base = {name: base_value("measurement_delay", name) for name in config.scenario}
    for i, (name, _, _, steps) in enumerate(runs):
        delay = kwargs[i].get("measurement_delay", base[name])
        if np.ndim(delay) == 0 and np.isfinite(delay) and delay >= steps:
            raise ValueError(
                f"sweep config: run {i} ({name}, {kwargs[i] or 'no overrides'}) has "
                f"measurement_delay = {delay!r} control steps, not shorter than its {steps} steps "
                f"(duration / ts): lengthen the duration or shorten the delay"
            )


def run_structures(config, runs, kwargs) -> list:
    """Each run's structure class: 0 for the pytree structure of the first run's scenario, 1 for
    the next different one, and so on. One scenario is built for each scenario name (with the
    keywords of its first run), so a sweep over scenarios whose controllers differ in kind (a
    delay-aware or offset-free one beside a plain one) puts them in different groups: their lanes
    cannot share a compiled call."""
    first = {}  # each scenario name's first run
    for i, run in enumerate(runs):
        first.setdefault(run[0], i)
    names = list(first)
    groups = structure_groups([make_run(config, n, kwargs[first[n]]) for n in names])
    kind = {names[j]: c for c, group in enumerate(groups) for j in group}
    return [kind[run[0]] for run in runs]


def group_runs(runs, chunk, structures=None):
    """``[(group_key, c, [run indices])]``: the runs of one static shape, in order, cut into chunks
    (``c`` numbers the chunks of a group). ``group_key = (horizon, steps, prediction,
    structure)``, the last from ``structures`` (``run_structures``; default: 0 for every run)."""
    by_key = {}
    for i, (_, point, horizon, steps) in enumerate(runs):
        structure = 0 if structures is None else structures[i]
        key = (horizon, steps, point.get("prediction", "stock"), structure)
        by_key.setdefault(key, []).append(i)
    return [
        (key, c // chunk, idx[c : c + chunk])
        for key, idx in sorted(by_key.items())
        for c in range(0, len(idx), chunk)
    ]


def sim_config(config, key):
    """The ``SimConfig`` of a group ``(horizon, steps, prediction, structure)``: the sweep's
    ``sim`` with the group's steps and horizon (validated on construction)."""
    horizon, steps = key[:2]
    solver = dataclasses.replace(config.sim.solver, horizon=horizon)
    return dataclasses.replace(config.sim, steps=steps, solver=solver)


# memory model of one compiled chunk (bytes per lane); see docs/performance.md
_TRAJ_FLOATS_PER_STEP = 48  # the scan's stacked outputs per control step


_SOLVER_FLOATS_PER_STAGE = 600  # all-stage Jacobians, cost terms, rollouts of one lane


_FIXED_BYTES = 1.5e9  # the compiler, XLA's buffers, the Python process


#: runs a sweep may have without ``allow_large`` (``quadjax sweep --allow-large``)
MAX_RUNS = 10_000_000


#: the run table and the per-run ``scenario()`` keywords held in Python (bytes per run: a base and
#: a share per grid key and draw; measured with tracemalloc on a 100,000-run sweep)
_TABLE_BYTES_PER_RUN = 250


_TABLE_BYTES_PER_KEY = 150


#: seconds per control step and horizon stage of one lane (a 10-s landing at N = 100 every 0.24 s:
#: 14,800 per hour on a 2-core CPU, benchmarks/bench_sweep.py); compiling comes on top
_SECONDS_PER_STAGE_STEP = 2.4e-6


def _steps_values(config: SweepConfig) -> list:
    """The step counts of the sweep's runs, one per ``ts`` of the grid (or the default ts)."""
    ts_values = dict(config.grid).get("ts", (DEFAULTS["ts"],))
    return [int(round(config.duration / ts)) for ts in ts_values]


def estimate_memory(config: SweepConfig, chunk: int | None = None) -> float:
    """Estimated peak memory (bytes) of the sweep: its largest compiled chunk, the run table and
    the results (computed from the config's sizes, without enumerating the runs)."""
    chunk = config.chunk if chunk is None else chunk
    itemsize = 8 if config.dtype == "float64" else 4
    steps = max(_steps_values(config))
    lanes_in_block = min(chunk, 64)
    per_lane = max(config.fleet, 1) * itemsize * (
        steps * _TRAJ_FLOATS_PER_STEP * config.l1_substeps
        + (max(config.horizon) + 1) * _SOLVER_FLOATS_PER_STAGE
    )
    results = config.n_runs * 40 * 8
    keys = len(config.grid) + len(config.monte_carlo)
    table = config.n_runs * (_TABLE_BYTES_PER_RUN + _TABLE_BYTES_PER_KEY * keys)
    return _FIXED_BYTES + chunk * per_lane + lanes_in_block * per_lane + results + table


def estimate_seconds(config: SweepConfig) -> float:
    """A rough time (s) of the sweep's simulations on a 2-core CPU like the one of
    ``benchmarks/results_2core_cpu.md`` (compiling, about a minute per static shape, not included)."""
    steps = float(np.mean(_steps_values(config)))
    stages = float(np.mean([n + 1 for n in config.horizon]))
    vehicles = max(config.fleet, 1)
    return config.n_runs * vehicles * steps * stages * config.rti_iters * _SECONDS_PER_STAGE_STEP


def check_size(config: SweepConfig, allow_large: bool = False) -> None:
    """Refuse a sweep of more than ``MAX_RUNS`` runs, or one whose estimated memory exceeds 80 %
    of the memory available, unless ``allow_large`` (``ValueError`` saying which and by how much;
    nothing is enumerated or built before)."""
    if config.n_runs > MAX_RUNS and not allow_large:
        hours = estimate_seconds(config) / 3600
        raise ValueError(
            f"sweep config: {config.n_runs:,} runs ({' x '.join(str(n) for n in config.shape)}) "
            f"is more than {MAX_RUNS:,} (about {hours:,.0f} h of simulation on a 2-core CPU, "
            f"{estimate_memory(config) / 1e9:,.1f} GB); shrink the grid or the samples, or pass "
            "--allow-large (allow_large=True)"
        )
    if not allow_large:
        _check_memory(config)


def _available_memory() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:  # pragma: no cover
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def _check_memory(config):
    need, have = estimate_memory(config), _available_memory()
    if need <= 0.8 * have:
        return
    fits = [
        c
        for c in (512, 256, 128, 64, 32, 16, 8, 4, 2, 1)
        if estimate_memory(config, c) <= 0.8 * have
    ]
    hint = (
        f"use chunk = {fits[0]}" if fits else "no chunk size fits: shorten the runs or the horizon"
    )
    raise ValueError(
        f"sweep config: chunk = {config.chunk} needs an estimated {need / 1e9:.1f} GB, more than "
        f"80 % of the {have / 1e9:.1f} GB available; {hint} (or --allow-large, allow_large=True)"
    )
