"""Sweeps on a Dask cluster: landings per hour in this process, on 1 and on 2 local workers.

    python benchmarks/bench_cluster.py               # 32 landings of 2 s, N = 100, 3 repeats
    python benchmarks/bench_cluster.py --runs 16 --repeats 5

A ``landing_l1_ge`` Monte-Carlo (start offset N(0, 0.3 m), UGV speed U(0.3, 1.0) m/s, Ts = 0.01,
float64, chunks of 8) run by ``quadjax.sweep`` with ``out`` (chunks and ``results.nc`` written by this
process) three ways, all from this process: locally, and with ``client=`` a
``distributed.LocalCluster`` of 1 and of 2 worker processes of one thread each. Each way first runs
the sweep once to compile (the workers load the programs from the persistent compilation cache,
``--cache``, when this process or an earlier run compiled them), then the three ways take turns
``--repeats`` times, into fresh directories; the medians are reported, with ratios against the
local sweep of the same process.
Every cluster dataset is checked to equal the local one.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time


def _config(runs):
    return dict(
        scenario="landing_l1_ge",
        duration=2.0,
        horizon=100,
        samples=runs,
        seed=0,
        chunk=8,
        monte_carlo=dict(start_offset={"normal": [0.0, 0.3]}, speed={"uniform": [0.3, 1.0]}),
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=32, help="landings (default 32)")
    parser.add_argument("--repeats", type=int, default=3, help="timed sweeps per way (default 3)")
    parser.add_argument(
        "--cache",
        default=os.path.join(os.path.expanduser("~"), ".cache", "quadjax", "jax-cli"),
        help="JAX persistent compilation cache, shared with the workers (default: the CLI's)",
    )
    args = parser.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_compilation_cache_dir", args.cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    import xarray as xr
    from distributed import Client, LocalCluster

    import quadjax as qj

    config = _config(args.runs)
    load_before = os.getloadavg()[0]
    tmp = tempfile.mkdtemp(prefix="bench-cluster-")
    count = iter(range(10**6))

    def sweep(client=None):
        out = os.path.join(tmp, f"s{next(count)}")
        return qj.sweep(config, out=out, progress=False, client=client)

    clusters, ways = [], [("this process (local sweep)", None)]
    try:
        for workers in (1, 2):
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0"
            )
            clusters.append(cluster)
            ways.append((f"{workers} Dask worker(s), 1 thread each", Client(cluster)))
        first, times, datasets = {}, {name: [] for name, _ in ways}, {}
        for name, client in ways:  # compile (or load from the cache) and trace, once per way
            t0 = time.perf_counter()
            datasets[name] = sweep(client)
            first[name] = time.perf_counter() - t0
        for _ in range(args.repeats):  # interleaved, so a change of the machine's load hits all
            for name, client in ways:
                t0 = time.perf_counter()
                datasets[name] = sweep(client)
                times[name].append(time.perf_counter() - t0)
    finally:
        for _, client in ways[1:]:
            client.close()
        for cluster in clusters:
            cluster.close()
    reference = datasets[ways[0][0]]
    for name, _ in ways[1:]:
        xr.testing.assert_identical(datasets[name], reference)
    rows = [(name, first[name], statistics.median(times[name])) for name, _ in ways]

    print(
        f"# bench_cluster: {args.runs} landings of 2 s (N = 100, Ts = 0.01, landing_l1_ge, "
        f"float64, chunks of 8), {os.cpu_count()} cores ({platform.processor() or platform.machine()}), "
        f"jax {jax.__version__}, median of {args.repeats}; load average {load_before:.1f} before, "
        f"{os.getloadavg()[0]:.1f} after\n"
    )
    print("| runs on | landings/h | sweep (s) | first sweep, compile or cache load (s) | vs local |")
    print("|---|---|---|---|---|")
    base = rows[0][2]
    for name, first, median in rows:
        print(
            f"| {name} | {args.runs / median * 3600:,.0f} | {median:.2f} | {first:.1f} | "
            f"{base / median:.2f}x |"
        )
    print("\nEvery cluster dataset equals the local one (xarray identical).")


if __name__ == "__main__":
    main()
