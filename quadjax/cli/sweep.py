"""``quadjax sweep CONFIG.toml --out DIR``: a resumable parameter sweep / Monte-Carlo (local or on Dask)."""

from __future__ import annotations

import time
import tomllib

import jax

from .. import reports, rundir, sweeps
from ..closed_loop import STATUS
from ..parallel import host_device_flag
from ..sweeps import check_size, estimate_memory, estimate_seconds, parse_config, sweep_inputs
from . import common


def run(args) -> int:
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
    on_dask = common.check_dask_options(args)
    if args.devices != 1:
        host_device_flag(args.devices or None)
    dtype = raw.get("dtype", "float64")
    jax.config.update("jax_enable_x64", dtype != "float32")
    cache = common.compile_cache(args.no_cache)
    config = parse_config(dict(raw, dtype=dtype))
    check_size(config, args.allow_large)
    rundir.check(args.out, "sweep", config.to_dict(), force=args.force, run_id=config.fingerprint(),
                 inputs=sweep_inputs(args.config))
    client, cluster = common.dask_client(args) if on_dask else (None, None)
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
        common.report_setup("sweep", config.dtype, cache)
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


def add_parser(sub) -> None:
    sw = sub.add_parser(
        "sweep",
        help="run a parameter sweep / Monte-Carlo from a TOML config (resumable; see the README)",
    )
    sw.add_argument("config", help="the sweep's TOML file")
    sw.add_argument("--out", required=True, help="directory for chunks and results.nc")
    common.out_options(sw, "the same config resumes")
    sw.add_argument(
        "--allow-large",
        action="store_true",
        help=f"run more than {10_000_000:,} runs or past the memory estimate",
    )
    sw.add_argument("--quiet", action="store_true", help="no progress bar")
    common.declared(sw, common.CLI_OPTIONS, "devices", doc="CPU devices to shard each chunk "
                    "over (0: one per core)")
    common.dask_options(
        sw, "run the chunks as tasks on the Dask scheduler at ADDRESS (tcp://host:8786; SLURM and "
        "cloud clusters: docs/sweeps.md); this process writes the chunks and results.nc, so a run "
        "resumes locally and the reverse",
        "start a local Dask cluster of N worker processes (one thread each) and run the chunks on "
        "it")

