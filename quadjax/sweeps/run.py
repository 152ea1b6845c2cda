"""Running a sweep: the chunks' compiled calls, here or as tasks on a Dask cluster, and ``sweep``."""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np
from tqdm.auto import tqdm

from .. import rundir
from ..closed_loop import simulate_batch
from ..fleets import fleet_metrics, simulate_fleet_batch
from ..metrics import METRIC_NAMES, run_metrics
from ..scenarios import stack
from . import store
from .config import parse_config, sweep_inputs
from .plan import (
    check_scenarios,
    check_size,
    group_runs,
    make_run,
    monte_carlo_draws,
    resolve_runs,
    run_structures,
    run_table,
    sim_config,
)

__all__ = [
    "sweep",
    "compute_chunk",
    "build_chunk",
    "run_chunk",
    "dispatch_chunk",
    "compile_cache_options",
    "lane_metrics",
    "fleet_lane_metrics",
    "FLEET_VEHICLE_METRICS",
    "FLEET_METRIC_NAMES",
    "CHUNK_RETRIES",
]

def lane_metrics(tr, sc):
    return run_metrics(tr, sc.ts)


#: the per-vehicle metrics a fleet sweep keeps (dimension ``vehicle``), beside the fleet's scalars
FLEET_VEHICLE_METRICS = ("outcome", "target_error_m", "settling_time_s", "max_tilt_deg",
                         "solver_failures")


#: the fleet's scalar metrics (``fleets.fleet_metrics``)
FLEET_METRIC_NAMES = ("fleet_outcome", "min_distance_m", "min_distance_time_s", "collisions",
                      "lost", "all_settled_time_s")


def fleet_lane_metrics(tr, fl):
    m = fleet_metrics(tr, fl)
    return {k: m[k] for k in (*FLEET_METRIC_NAMES, *FLEET_VEHICLE_METRICS)}


def _metric_names(config) -> tuple:
    return (*FLEET_METRIC_NAMES, *FLEET_VEHICLE_METRICS) if config.fleet else METRIC_NAMES


def build_chunk(config, runs, kwargs, indices):
    """The stacked scenarios of the runs ``indices`` (one group), padded to ``config.chunk`` lanes
    with copies of the last (host work: no compile).

    Raises ``ValueError`` naming the run (its scenario and keywords) whose scenario cannot be
    built or differs in structure from the chunk's first run."""
    padded = list(indices) + [indices[-1]] * (config.chunk - len(indices))
    built = []
    for i in padded:
        try:
            built.append(make_run(config, runs[i][0], kwargs[i]))
        except (ValueError, TypeError) as e:
            raise ValueError(
                f"sweep: run {i} ({runs[i][0]}, {_kw_text(kwargs[i])}) gives an invalid "
                f"scenario: {e}"
            ) from None
    try:
        return stack(built)
    except (ValueError, TypeError):  # only then look for the run that does not fit the first
        first = jax.tree_util.tree_structure(built[0])
        i = next((i for i, sc in zip(padded, built, strict=True)
                  if jax.tree_util.tree_structure(sc) != first), None)
        if i is None:  # the same structure: stack's own error says what else differs
            raise
        raise ValueError(
            f"sweep: run {i} ({runs[i][0]}, {_kw_text(kwargs[i])}) builds a scenario of "
            f"another structure than run {padded[0]} ({runs[padded[0]][0]}, "
            f"{_kw_text(kwargs[padded[0]])}): an override that changes the controller's kind "
            f"cannot be a grid or monte_carlo key beside runs without it; sweep them separately"
        ) from None


def _kw_text(kw, limit=200):
    text = ", ".join(f"{k}={v!r}" for k, v in kw.items()) or "no overrides"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def run_chunk(config, batch, key):
    """The metrics of a chunk's stacked scenarios ``batch`` (``build_chunk``) in group ``key``:
    one compiled ``simulate_batch`` call, which returns when they are computed (equinox's
    ``filter_jit`` waits for its result)."""
    if config.fleet:
        return simulate_fleet_batch(batch, sim_config(config, key), outputs=fleet_lane_metrics)
    return simulate_batch(batch, sim_config(config, key), outputs=lane_metrics)


def dispatch_chunk(config, runs, kwargs, indices, key):
    """The metrics of the runs ``indices`` (one group): ``run_chunk`` of ``build_chunk``."""
    return run_chunk(config, build_chunk(config, runs, kwargs, indices), key)


def _finish_chunk(pending, n):
    return {k: np.asarray(v)[:n] for k, v in jax.device_get(pending).items()}


def _device_text():
    devs = jax.local_devices()
    kinds = sorted({f"{d.platform}:{getattr(d, 'device_kind', '?')}" for d in devs})
    return f"{len(devs)} x {', '.join(kinds)}"


#: retries of a chunk task that raised; a chunk whose worker died is rescheduled by the Dask
#: scheduler itself (up to ``distributed.scheduler.allowed-failures`` deaths, 3 by default)
CHUNK_RETRIES = 2


_CACHE_OPTIONS = (
    "jax_enable_compilation_cache",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
    "jax_persistent_cache_min_entry_size_bytes",
)


def compile_cache_options() -> dict:
    """This process's JAX persistent-compilation-cache settings, which ``compute_chunk`` applies on
    a worker (workers that share a disk with this process reuse each other's compiled programs)."""
    return {name: getattr(jax.config, name) for name in _CACHE_OPTIONS}


def compute_chunk(config, lanes, key, cache=None):
    """The metrics of one chunk of a sweep: the task a Dask worker runs for ``sweep(..., client=)``.

    Args:
      config: the ``SweepConfig``.
      lanes: ``[(run index, scenario name, scenario() keywords)]`` of the chunk's runs in order,
        from the client's ``run_table`` and draws (the lanes of the local sweep, to the bit).
      key: the chunk's group ``(horizon, steps, prediction, structure)``.
      cache: ``compile_cache_options()`` of the client, applied here before anything compiles
        (``None`` keeps this process's settings; a worker keeps the cache it first compiled with).

    Returns ``({metric: array (len(lanes), ...)}, device text)``: what the local sweep writes for
    the chunk, computed by the same code (padded to ``config.chunk`` lanes, the same ``SimConfig``,
    the config's dtype: ``jax_enable_x64`` is set to it first, as a worker process starts in
    float32). Pure: the same arguments give the same bits on the same kind of device.
    """
    jax.config.update("jax_enable_x64", config.dtype == "float64")
    for name, value in (cache or {}).items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
    indices = [i for i, _, _ in lanes]
    runs = {i: (name,) for i, name, _ in lanes}
    kwargs = {i: kw for i, _, kw in lanes}
    pending = dispatch_chunk(config, runs, kwargs, indices, key)
    return _finish_chunk(pending, len(indices)), _device_text()


def _cluster_device_text(client):
    """The devices of a cluster's workers (their distinct ``_device_text``s, joined); waits for a
    first worker to connect."""
    if not client.nthreads():
        client.wait_for_workers(1)
    texts = sorted(set(client.run(_device_text).values()))
    if len(texts) > 1:
        warnings.warn(
            f"sweep: the workers have different devices ({'; '.join(texts)}): chunks computed on "
            f"different devices may differ in the last bits",
            stacklevel=3,
        )
    return "; ".join(texts)


def _cluster_text(client):
    threads = client.nthreads()
    return f"{len(threads)} dask worker(s), {sum(threads.values())} thread(s)"


def _cluster_chunks(client, config, runs, kwargs, todo, keep, device):
    """Compute the chunks ``todo`` (``[(plan index, key, run indices, path)]``) as
    ``compute_chunk`` tasks on ``client``'s cluster and ``keep(item, metrics)`` each here as it
    arrives, once (a duplicate result is ignored).

    A task is keyed by the sweep's fingerprint and the chunk, submitted with ``CHUNK_RETRIES``; a
    chunk whose worker dies is run again by the scheduler. At most 4 tasks per worker thread (16 at
    least) are in flight. A task that fails for good raises here; the chunks stored so far stay,
    and the same sweep resumes from them."""
    # dask.distributed is optional (the ``cluster`` extra): imported by a cluster sweep only
    from distributed import as_completed

    cache = compile_cache_options()
    prefix = f"quadjax-chunk-{config.fingerprint()}"
    window = max(16, 4 * sum(client.nthreads().values()))
    items = iter(todo)
    in_flight = {}

    def submit():
        item = next(items, None)
        if item is None:
            return None
        j, key, idx, _ = item
        lanes = [(i, runs[i][0], kwargs[i]) for i in idx]
        future = client.submit(
            compute_chunk, config, lanes, key, cache, key=f"{prefix}-{j}", retries=CHUNK_RETRIES
        )
        in_flight[future.key] = (item, future)
        return future

    first = [f for f in (submit() for _ in range(window)) if f is not None]
    ready = as_completed(first)
    stored, warned = set(), False
    try:
        for future in ready:
            item, _ = in_flight.pop(future.key, (None, None))
            try:
                res, where = future.result()
            finally:  # an erred task too: a rerun on this client submits its key afresh
                future.release()
            if item is None or item[0] in stored:
                continue
            stored.add(item[0])
            if where != device and not warned:
                warned = True
                warnings.warn(
                    f"sweep: a chunk ran on {where}, not on {device} (a worker that joined "
                    f"later): it may differ from the others in the last bits",
                    stacklevel=3,
                )
            keep(item, res)
            following = submit()
            if following is not None:
                ready.add(following)  # the iterator takes futures added while it runs
    finally:
        for _, future in in_flight.values():
            future.cancel()


def _in_worker(fn, *args):
    """``fn(*args)`` under the calling thread's precision and default device (thread-local
    settings, which a new thread does not inherit), for ``_local_chunks``' computing thread."""
    x64, device = jax.config.jax_enable_x64, jax.config.jax_default_device

    def call():
        with jax.enable_x64(x64), jax.default_device(device):
            return fn(*args)

    return call


def _local_chunks(config, runs, kwargs, todo, keep, compiled, bar):
    """Compute the chunks ``todo`` in this process and ``keep`` each, in order.

    One thread computes (``run_chunk``: both cores, the call returns when its chunk is done)
    while this one builds the next chunk's scenarios (``build_chunk``), so the host work of a
    chunk overlaps the computation of the one before. A new group's first chunk starts after the
    last chunk of the group before it is kept (its compile is shown on the bar)."""

    def computed(item, batch):
        return _finish_chunk(run_chunk(config, batch, item[1]), len(item[2]))

    pool = ThreadPoolExecutor(1, thread_name_prefix="quadjax-sweep")
    previous = None  # (item, future of its metrics)

    def keep_previous():
        nonlocal previous
        item, future = previous
        # an interrupt while waiting leaves the chunk in flight: the handler below waits for it
        # again (and a second interrupt abandons it)
        result = future.result()
        previous = None
        keep(item, result)

    try:
        for item in todo:
            key = item[1]
            if key not in compiled and (previous is None or previous[0][1] != key):
                if previous is not None:  # finish the last chunk of a group before compiling
                    keep_previous()
                bar.set_description(f"sweep N={key[0]} steps={key[1]} {key[2]} (compiling)")
            batch = build_chunk(config, runs, kwargs, item[2])
            if previous is not None:
                keep_previous()
            previous = (item, pool.submit(_in_worker(computed, item, batch)))
        if previous is not None:
            keep_previous()
    except BaseException as e:
        # an error building the next chunk, or an interrupt: no new chunk starts, and the one being
        # computed is kept when it ends (a second interrupt abandons it)
        if previous is not None:
            if isinstance(e, KeyboardInterrupt):
                bar.write("sweep: interrupted; keeping the chunk being computed (Ctrl-C again to "
                          "abandon it)")
            try:
                keep_previous()
            except BaseException:
                pass
        raise
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def sweep(
    config,
    out=None,
    *,
    force: bool = False,
    progress: bool = True,
    allow_large: bool = False,
    client=None,
):
    """Run a sweep (see the module docstring) and return its ``xarray.Dataset``.

    Args:
      config: a ``SweepConfig``, a dict, or the path of a TOML file (``parse_config``;
        ``quadjax/examples/sweep_example.toml`` is one, docs/sweeps.md lists every key).
      out: a directory to write chunks, ``sweep.json`` and ``results.nc`` into, and to resume from.
        ``None`` keeps everything in memory.
      force: replace a directory that holds a different sweep or another run (its contents are
        deleted first; ``quadjax.rundir``).
      progress: a tqdm bar (runs done, runs/s, time left) on stderr.
      allow_large: run more than ``MAX_RUNS`` runs, or past the memory estimate (``check_size``).
      client: a ``dask.distributed.Client``: every chunk still to compute is a task
        (``compute_chunk``) on its cluster, retried when its worker dies; this process writes the
        chunks, ``sweep.json`` and the dataset as without it, so the result, resume and the
        fingerprint are those of a local sweep (``docs/sweeps.md``). ``None``: this process
        computes them.

    Returns:
      The ``xarray.Dataset``: one dimension per grid key (plus ``scenario`` and ``prediction``
      when several are named, then ``horizon`` and ``sample``), every metric as a data variable
      (a fleet's per-vehicle ones with a ``vehicle`` dimension), ``steps``, the draws as
      ``mc_<name>``, and the config, fingerprint, seed, versions, dtype and device as attributes.
      With ``out`` it is also ``out/results.nc`` (``load_sweep``).

    Raises:
      ValueError, TypeError: a bad config (``parse_config``), a dtype other than JAX's current
        default, a sweep too large (``check_size``), or an ``out`` holding another run, before
        anything is compiled. A run that crashes or diverges is a value of ``outcome``, not an
        error.

    The dtype of the config must be JAX's current default (``jax_enable_x64`` on for float64):
    set it before any array exists (``quadjax sweep`` does it for you).

    While it runs, ``out`` is locked against other processes (``quadjax.rundir.lock``: a second
    sweep into it is refused before it changes anything); the lock is released when it returns.
    """
    try:
        return _sweep(config, out, force, progress, allow_large, client)
    finally:
        if out is not None:
            rundir.release(out)


def _sweep(config, out, force, progress, allow_large, client):
    inputs = sweep_inputs(config)  # the config and its weights: never deleted by force
    config = parse_config(config)
    current = "float64" if jax.config.jax_enable_x64 else "float32"
    if config.dtype != current:
        raise ValueError(
            f"sweep config: dtype = {config.dtype!r} but JAX runs in {current}: call "
            f"jax.config.update('jax_enable_x64', {config.dtype == 'float64'}) before creating any "
            f"array (the CLI does it for you)"
        )
    check_size(config, allow_large)
    if out is not None:
        rundir.check(out, "sweep", config.to_dict(), force=force, run_id=config.fingerprint(),
                     inputs=inputs)
    runs = run_table(config)
    draws = monte_carlo_draws(config, np.float64 if config.dtype == "float64" else np.float32)
    kwargs = resolve_runs(config, runs, draws)
    check_scenarios(config, runs, kwargs)
    plan = group_runs(runs, config.chunk, run_structures(config, runs, kwargs))
    for key in {key for key, _, _ in plan}:
        sim_config(config, key)
    device = _device_text() if client is None else _cluster_device_text(client)
    chunks_dir = None
    if out is not None:
        out, chunks_dir = store.prepare_out(out, config, force, device, inputs)

    metric_names = _metric_names(config)
    results = [None] * len(plan)
    todo = []
    for j, (key, c, idx) in enumerate(plan):
        path = None if chunks_dir is None else chunks_dir / store.chunk_name(key, c)
        results[j] = None if path is None else store.load_chunk(path, idx, metric_names)
        if results[j] is None:
            todo.append((j, key, idx, path))
    done = sum(len(idx) for (_, _, idx), r in zip(plan, results, strict=True) if r is not None)
    bar = tqdm(
        total=config.n_runs,
        initial=done,
        unit="run",
        desc="sweep",
        disable=not progress,
        dynamic_ncols=True,
    )
    compiled = set()

    def keep(item, res):
        j, key, idx, path = item
        if path is not None:
            store.atomic_save(path, dict(runs=np.asarray(idx), **res))
        results[j] = res
        if key not in compiled:
            compiled.add(key)
            bar.set_description(f"sweep N={key[0]} steps={key[1]} {key[2]}")
        bar.update(len(idx))

    try:
        if client is not None:
            bar.set_description(f"sweep on {_cluster_text(client)}")
            compiled.update(key for _, key, _, _ in todo)  # the workers compile; one description
            _cluster_chunks(client, config, runs, kwargs, todo, keep, device)
            todo = []
        _local_chunks(config, runs, kwargs, todo, keep, compiled, bar)
    finally:
        bar.close()
    ds = store.assemble_dataset(config, runs, plan, results, draws, device)
    if out is not None:
        store.write_netcdf(ds, out / "results.nc")
        store.write_provenance(out)
    return ds
