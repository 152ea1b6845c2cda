"""``quadjax tune CONFIG.toml --out DIR``: weights tuned by gradient through the closed loop."""

from __future__ import annotations

import os
import sys

import jax

from .. import rundir, tuning
from ..tuning import parse_tune_config
from . import common


def run(args) -> int:
    rundir.check_not_file(args.out)  # before JAX starts
    args.devices = 1  # a tuning runs on this process's devices, or on the workers'
    on_dask = common.check_dask_options(args)
    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    config = parse_tune_config(args.config)
    rundir.prepare(args.out, "tune", config.to_dict(), force=args.force, inputs=[args.config])
    common.report_setup("tune", "float64", cache)
    client, cluster = common.dask_client(args) if on_dask else (None, None)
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


def add_parser(sub) -> None:
    tu = sub.add_parser(
        "tune", help="tune weights by gradient through the closed loop (TOML config)"
    )
    tu.add_argument("config", help="the tuning's TOML file")
    tu.add_argument("--out", required=True, help="directory for tuned.json, history.json, ...")
    common.out_options(tu, "a rerun of the same config rewrites its own files")
    tu.add_argument("--quiet", action="store_true", help="no progress bar")
    common.dask_options(
        tu, "each iteration's gradient of each training run is a task on the Dask scheduler at "
        "ADDRESS; the optimiser and the files stay here",
        "start a local Dask cluster of N worker processes and compute the gradients on it")

