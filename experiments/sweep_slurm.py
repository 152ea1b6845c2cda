"""The example sweep on a SLURM cluster: one Dask worker per job, the chunks as tasks.

    pip install 'quadjax[cluster]' dask-jobqueue     # on the login node and the compute nodes
    python experiments/sweep_slurm.py --jobs 8 --queue cpu --account myproject

Run it on the login node (or in a small job of its own): this process is the client, which submits
the worker jobs (``dask_jobqueue.SLURMCluster``), runs ``quadjax/examples/sweep_example.toml`` on them
and writes the chunks, ``sweep.json`` and ``results.nc`` under ``--out`` as ``quadjax sweep`` does.
Killed or preempted jobs cost only the chunks they were computing (the scheduler runs them again
on the other workers); the client itself killed, the same command (or ``quadjax sweep
quadjax/examples/sweep_example.toml --out out/sweep_slurm`` on any machine) resumes.

Each job books ``--cpus`` cores for one worker process of one thread: one chunk at a time, whose
XLA program uses all the job's cores. The persistent compilation cache sits in the home directory
(shared by the nodes), so each static shape compiles once for the whole cluster. Not run in CI.
"""

from __future__ import annotations

import argparse
import os
import pathlib

HERE = pathlib.Path(__file__).resolve().parent


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--config", default=str(HERE.parent / "quadjax" / "examples" / "sweep_example.toml")
    )
    parser.add_argument("--out", default="out/sweep_slurm")
    parser.add_argument("--jobs", type=int, default=8, help="SLURM jobs, one worker each")
    parser.add_argument("--cpus", type=int, default=8, help="cores per job (default 8)")
    parser.add_argument("--memory", default="16GB", help="memory per job (default 16GB)")
    parser.add_argument("--walltime", default="02:00:00")
    parser.add_argument("--queue", default=None, help="partition (#SBATCH -p)")
    parser.add_argument("--account", default=None, help="account (#SBATCH -A)")
    parser.add_argument(
        "--cache",
        default=os.path.expanduser("~/.cache/quadjax/jax-cli"),
        help="JAX compilation cache on a disk the nodes share (default: the CLI's, in $HOME)",
    )
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)  # the example config is float64
    jax.config.update("jax_compilation_cache_dir", args.cache)  # the workers use the same
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    from dask_jobqueue import SLURMCluster

    import quadjax as qj

    cluster = SLURMCluster(
        queue=args.queue,
        account=args.account,
        cores=1,  # worker threads: one chunk at a time per job ...
        processes=1,
        job_cpu=args.cpus,  # ... on all the cores the job books
        memory=args.memory,
        walltime=args.walltime,
        job_script_prologue=[f"cd {os.getcwd()}"],
    )
    cluster.scale(jobs=args.jobs)  # cluster.adapt(minimum=1, maximum=...) also works
    client = cluster.get_client()
    try:
        ds = qj.sweep(args.config, out=args.out, client=client)
    finally:
        client.close()
        cluster.close()
    print(f"wrote {args.out}/results.nc: {dict(ds.sizes)}")


if __name__ == "__main__":
    main()
