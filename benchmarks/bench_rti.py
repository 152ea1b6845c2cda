"""Real-time iteration (RTI) throughput against a baseline commit, measured in one run.

``python benchmarks/bench_rti.py [--base d179303] [--rounds 2] [--quick] [--json FILE]``

Each variant runs in its own subprocess (a fresh JAX, its own compiled kernels), the variants
alternated round by round so that a drift of the shared machine hits them alike:

* ``base``: the baseline commit, imported from a ``git worktree`` of it (``/tmp/rti_base`` by
  default, created when missing);
* ``new``: this checkout (the fused iteration: ``SolverConfig(iteration="auto")`` takes
  ``ocp_step.cc`` on the stock model);
* ``new-split``: this checkout with ``iteration="split"`` (``QUADJAX_BENCH_ITERATION=split``:
  the Jacobian, sweep and rollout kernels with XLA operations between them, as before the fusion);
* ``new-noynn``: this checkout with ``--xla_cpu_experimental_ynn_fusion_type=`` appended to
  ``XLA_FLAGS`` (XLA:CPU's YNN fusions off).

Each worker measures, float64, the landing OCP of ``bench_solver.py`` (N = 100, Ts = 0.01 s,
13 states, 4 inputs), warm-started one step into a closed loop:

* one RTI (``rti_iters = 1``), ``jax.jit`` of ``solve_ocp`` (B = 1), median ms of 1,000 calls;
* batched RTI, ``jax.jit(jax.vmap(solve_ocp))`` at B = 64 and ``quadjax.parallel.vmap_chunked``
  (64-lane blocks) at B = 256 and 1024, solves/s;
* a closed-loop landing batch: ``simulate_batch`` of 64 perturbed ``landing_nmpc`` scenarios for
  2 s (200 NMPC steps), landings/hour;
* the process's CPU time (``time.process_time``, all its threads) / wall time over each timed loop (2.0: both cores busy);
* the machine's matmul rate (``jnp.dot`` of 1024 x 1024, float64) per core of CPU time, and the
  per-lane cost of a batched RTI in that unit: per-lane CPU time x matmul rate / the Gauss-Newton
  iteration's FLOP count (``FLOP_PER_RTI``: 2.8 MFLOP, Jacobians 0.9 + sweep 1.7 + the rest),
  i.e. how many times slower than matmul speed the RTI runs.

``--breakdown`` prints, for this checkout alone, where one RTI's CPU time goes at B = 1 and 64 (its
three native kernels timed alone on the same shapes) and the compiled RTI's op count.

The ratios printed are medians of each variant over medians of ``base`` (for the one-RTI time, below
1 is faster).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FLOP_PER_RTI = 2.8e6  # one Gauss-Newton iteration at N = 100 (estimate: Jacobians 0.9, sweep 1.7)
NOYNN = "--xla_cpu_experimental_ynn_fusion_type="


def _timed(fn, reps):
    """Median wall time of ``fn()`` over ``reps`` calls and the CPU / wall ratio over them all."""
    ts = []
    c0, w0 = time.process_time(), time.perf_counter()
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    c1, w1 = time.process_time(), time.perf_counter()
    cpu = c1 - c0
    return statistics.median(ts), cpu / (w1 - w0), cpu / reps


def _rti(xref, weights, params, ts, config, x0, u):
    import quadjax as qj

    return qj.solve_ocp(x0, xref, weights, params, ts, config, u).u


def worker(quick: bool) -> dict:
    """All measurements of this process's quadjax (see the module docstring)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj
    from benchmarks.bench_solver import HORIZON, landing_instance

    reps = 5 if quick else 20
    out = {"quadjax": str(Path(qj.__file__).parent), "xla_flags": os.environ.get("XLA_FLAGS", "")}

    a = jnp.ones((1024, 1024), jnp.float64) * 1.0001
    dot = jax.jit(jnp.dot)
    jax.block_until_ready(dot(a, a))
    t, busy, cpu = _timed(lambda: jax.block_until_ready(dot(a, a)), reps)
    out["matmul_gflops_wall"] = 2 * 1024**3 / t / 1e9
    out["matmul_gflops_per_core"] = 2 * 1024**3 / cpu / 1e9
    out["matmul_busy"] = busy

    params, ts_, x0, xref, weights = landing_instance(jnp.float64)
    conv = qj.solve_ocp(x0, xref, weights, params, ts_, qj.SolverConfig(horizon=HORIZON))
    x1, u1 = conv.x[1], qj.shift_guess(conv.u)
    # QUADJAX_BENCH_ITERATION: the SolverConfig.iteration of the variant ("split": the iteration from
    # its parts, as before the fused kernel); unset: the default
    iteration = os.environ.get("QUADJAX_BENCH_ITERATION")
    it_kw = {"iteration": iteration} if iteration else {}
    cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1, **it_kw)
    one = lambda x, u: qj.solve_ocp(x, xref, weights, params, ts_, cfg, u).u

    f1 = jax.jit(one)
    jax.block_until_ready(f1(x1, u1))
    # 1,000 calls (0.3 s): a median over fewer moved with this machine's noisy spells
    t, busy, _ = _timed(lambda: jax.block_until_ready(f1(x1, u1)), reps * 50)
    out["rti_b1_ms"] = t * 1e3
    out["rti_b1_busy"] = busy

    key = jax.random.PRNGKey(0)
    for B in (64, 256, 1024):
        xs = jnp.tile(x1, (B, 1)).at[:, :3].add(0.05 * jax.random.normal(key, (B, 3)))
        us = jnp.tile(u1, (B, 1, 1))
        fb = jax.jit(jax.vmap(one) if B <= 64 else qj.parallel.vmap_chunked(one, 64))
        jax.block_until_ready(fb(xs, us))
        t, busy, cpu = _timed(lambda fb=fb, xs=xs, us=us: jax.block_until_ready(fb(xs, us)), reps)
        out[f"rti_b{B}_solves_s"] = B / t
        out[f"rti_b{B}_busy"] = busy
        out[f"rti_b{B}_cpu_us_per_lane"] = cpu / B * 1e6

    import equinox as eqx

    # the lanes-innermost sweep blocks on and off, calls alternated (this checkout only)
    if "riccati_blocks" in {f.name for f in dataclasses.fields(qj.SolverConfig)}:
        xs = jnp.tile(x1, (64, 1)).at[:, :3].add(0.05 * jax.random.normal(key, (64, 3)))
        us = jnp.tile(u1, (64, 1, 1))
        for dt, name in ((jnp.float64, "f64"), (jnp.float32, "f32")):
            args = [jnp.asarray(a, dt) for a in (xs, us)]
            p_, t_, _, r_, w_ = landing_instance(dt)
            fns = {}
            for blocks in (False, True):
                c = qj.SolverConfig(horizon=HORIZON, mode="rti", riccati_blocks=blocks, **it_kw)
                fn = jax.jit(jax.vmap(functools.partial(_rti, r_, w_, p_, t_, c)))
                jax.block_until_ready(fn(*args))
                fns[blocks] = fn
            times = {False: [], True: []}
            for _ in range(reps):
                for blocks, fn in fns.items():
                    c0 = time.process_time()
                    jax.block_until_ready(fn(*args))
                    times[blocks].append(time.process_time() - c0)
            off, on = (statistics.median(times[b]) for b in (False, True))
            out[f"blocks_{name}_cpu_ratio"] = off / on

    from quadjax.scenarios import stack

    sc = qj.scenario("landing_nmpc")
    B = 64
    offs = 0.05 * jax.random.normal(jax.random.PRNGKey(1), (B, 3))
    batch = stack([eqx.tree_at(lambda s: s.x0, sc, sc.x0.at[:3].add(o)) for o in offs])
    sim = qj.SimConfig(steps=200)
    if iteration:
        sim = dataclasses.replace(sim, solver=dataclasses.replace(sim.solver, iteration=iteration))
    jax.block_until_ready(qj.simulate_batch(batch, sim))
    t, busy, _ = _timed(
        lambda: jax.block_until_ready(qj.simulate_batch(batch, sim)), max(2, reps // 5)
    )
    out["landing_b64_s"] = t
    out["landings_per_hour"] = B * 3600 / t
    out["landing_busy"] = busy
    per_lane = out["rti_b64_cpu_us_per_lane"] * 1e-6
    out["rti_b64_matmul_ratio"] = per_lane * out["matmul_gflops_per_core"] * 1e9 / FLOP_PER_RTI
    return out


def _sweep_instance(key, N, n=13, m=4):
    """A random, well-posed sweep input (N stages) with no bound active."""
    import jax
    import jax.numpy as jnp

    k = jax.random.split(key, 7)
    A = jnp.eye(n)[None] + 0.05 * jax.random.normal(k[0], (N, n, n))
    F = jnp.concatenate([A, 0.1 * jax.random.normal(k[1], (N, n, m))], axis=2)
    R = jax.random.normal(k[2], (N, n + m, n + m))
    lzz = jnp.einsum("kij,kil->kjl", R, R) + 0.1 * jnp.eye(n + m)[None]
    lz = 0.01 * jax.random.normal(k[3], (N, n + m))
    us = jax.random.uniform(k[4], (N, m))
    S = jax.random.normal(k[6], (n, n))
    Vx = jax.random.normal(k[5], (n,))
    return F, lz, lzz, us, jnp.zeros((N, m)), jnp.ones((N, m)), Vx, S @ S.T, jnp.asarray(1e-3)


def breakdown() -> None:
    """Where one RTI's CPU time goes at B = 1 and 64 (float64, this checkout): the whole jitted RTI
    and its three native kernels alone on the same shapes, calls alternated, medians of
    ``time.process_time``; and the RTI's compiled op count (top-level HLO instructions)."""

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import quadjax as qj
    from benchmarks.bench_solver import HORIZON, landing_instance
    from quadjax import native_model
    from quadjax.mpc import native

    N = HORIZON
    params, ts_, x0, xref, w = landing_instance(jnp.float64)
    conv = qj.solve_ocp(x0, xref, w, params, ts_, qj.SolverConfig(horizon=N))
    x1, u1 = conv.x[1], qj.shift_guess(conv.u)
    lo, hi = jnp.zeros((N, 4)), jnp.full((N, 4), float(params.t_max))
    ks, Ks = jnp.zeros((N, 4)), jnp.zeros((N, 4, 13))

    def rti(blocks, iteration="split"):
        cfg = qj.SolverConfig(
            horizon=N, mode="rti", rti_iters=1, riccati_blocks=blocks, iteration=iteration
        )
        return functools.partial(_rti, xref, w, params, ts_, cfg)

    sweep_in = _sweep_instance(jax.random.PRNGKey(0), N)
    pieces = {
        "RTI, fused": (rti(True, "fused"), (x1, u1)),
        "RTI, blocks on": (rti(True), (x1, u1)),
        "RTI, blocks off": (rti(False), (x1, u1)),
        "RK4 Jacobians": (
            lambda xs, us: native_model.stage_jacobians(xs[:-1], us, (params, ts_)),
            (conv.x, conv.u),
        ),
        "rollout": (
            lambda xs, us: native_model.policy_rollout(xs, us, ks, Ks, lo, hi, 1.0, (params, ts_)),
            (conv.x, conv.u),
        ),
        "sweep, blocks on": (lambda *a: native.riccati_sweep(*a, blocks=True), sweep_in),
        "sweep, blocks off": (lambda *a: native.riccati_sweep(*a, blocks=False), sweep_in),
    }
    for B in (1, 64):
        fns = {}
        for name, (f, args) in pieces.items():
            if B > 1:
                args = tuple(jnp.broadcast_to(a, (B, *jnp.shape(a))) for a in args)
                f = jax.vmap(f)
            g = jax.jit(f)
            jax.block_until_ready(g(*args))
            fns[name] = (g, args)
        t = {n: [] for n in fns}
        for _ in range(30 if B == 1 else 10):
            for n, (g, args) in fns.items():
                c = time.process_time()
                jax.block_until_ready(g(*args))
                t[n].append(time.process_time() - c)
        med = {n: statistics.median(v) for n, v in t.items()}
        tot = med["RTI, blocks on"]  # the split iteration: its parts are timed below
        print(f"B = {B}, CPU time per lane (share of the RTI):")
        for n, v in med.items():
            print(f"  {n:18s} {v / B * 1e6:7.0f} us  ({v / tot * 100:3.0f} %)")
        for which in ("RTI, blocks on", "RTI, fused"):
            _op_count(which, *fns[which])


def _op_count(name, g, args):
    """Print the compiled function's top-level HLO op count (outside fusions)."""
    import collections
    import re

    text = g.lower(*args).compile().as_text()
    ops = collections.Counter()
    for comp in re.split(r"\n(?=\S)", text):
        if "fused" in comp.split("\n", 1)[0] or comp.startswith("HloModule"):
            continue
        for line in comp.split("\n")[1:]:
            m = re.match(r"\s+(?:ROOT )?\S+ = \S+ ([a-z-]+)\(", line)
            if m:
                ops[m.group(1)] += 1
    for k in ("parameter", "get-tuple-element", "tuple", "constant", "bitcast"):
        ops.pop(k, None)
    print(
        f"  compiled {name}: {sum(ops.values())} HLO ops outside fusions; "
        f"{dict(ops.most_common(6))}"
    )


def _run(checkout: Path, quick: bool, extra_xla: str = "", iteration: str = "") -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(checkout)
    env.pop("QUADJAX_BENCH_ITERATION", None)
    if iteration:
        env["QUADJAX_BENCH_ITERATION"] = iteration
    if extra_xla:
        env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " " + extra_xla).strip()
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker"] + (
        ["--quick"] if quick else []
    )
    proc = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"worker in {checkout} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


KEYS = [
    ("rti_b1_ms", "one RTI, B = 1, jit (ms)"),
    ("rti_b64_solves_s", "batched RTI, B = 64 (solves/s)"),
    ("rti_b256_solves_s", "batched RTI, B = 256 (solves/s)"),
    ("rti_b1024_solves_s", "batched RTI, B = 1024 (solves/s)"),
    ("landings_per_hour", "2-s landings, B = 64 (landings/hour)"),
    ("rti_b64_cpu_us_per_lane", "batched RTI B = 64: CPU time per lane (us)"),
    ("rti_b64_matmul_ratio", "per-lane cost / FLOP count at matmul rate"),
    ("blocks_f64_cpu_ratio", "B = 64 RTI CPU time, riccati_blocks off / on, float64"),
    ("blocks_f32_cpu_ratio", "B = 64 RTI CPU time, riccati_blocks off / on, float32"),
    ("rti_b64_busy", "CPU / wall, batched RTI B = 64"),
    ("rti_b1024_busy", "CPU / wall, batched RTI B = 1024"),
    ("landing_busy", "CPU / wall, landings"),
    ("matmul_gflops_per_core", "matmul 1024^2 f64, GFLOP/s per core"),
    ("matmul_gflops_wall", "matmul 1024^2 f64, GFLOP/s wall"),
]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument(
        "--breakdown", action="store_true", help="only the CPU-time breakdown of this checkout"
    )
    ap.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke test)")
    ap.add_argument("--base", default="d179303", help="baseline commit (default d179303)")
    ap.add_argument("--base-dir", default="/tmp/rti_base", help="worktree of the baseline")
    ap.add_argument("--rounds", type=int, default=2, help="alternations of the variants")
    ap.add_argument("--no-ynn-variant", action="store_true", help="skip the YNN-off variant")
    ap.add_argument("--json", default=None, help="write all measurements to this file")
    args = ap.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.quick)))
        return
    if args.breakdown:
        sys.path.insert(0, str(ROOT))  # this checkout's quadjax, not an installed one
        breakdown()
        return
    sys.path.insert(0, str(ROOT))
    from benchmarks.harness import ensure_worktree

    base = ensure_worktree(ROOT, args.base, Path(args.base_dir))
    variants = {"base": (base, "", ""), "new": (ROOT, "", ""), "new-split": (ROOT, "", "split")}
    if not args.no_ynn_variant:
        variants["new-noynn"] = (ROOT, NOYNN, "")
    runs = {name: [] for name in variants}
    for r in range(args.rounds):
        for name, (checkout, xla, iteration) in variants.items():
            t0 = time.perf_counter()
            runs[name].append(_run(checkout, args.quick, xla, iteration))
            print(f"round {r + 1} {name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    nan = float("nan")
    med = {
        n: {k: statistics.median(o.get(k, nan) for o in rs) for k, _ in KEYS}
        for n, rs in runs.items()
    }
    names = list(variants)
    print(
        "| measurement | "
        + " | ".join(names)
        + " | "
        + " | ".join(f"{n} / base" for n in names[1:])
        + " |"
    )
    print("|---" * (2 * len(names)) + "|")
    for k, label in KEYS:
        vals = " | ".join(f"{med[n][k]:.4g}" for n in names)
        ratios = " | ".join(f"{med[n][k] / med['base'][k]:.2f}x" for n in names[1:])
        print(f"| {label} | {vals} | {ratios} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "medians": med}, indent=1))


if __name__ == "__main__":
    main()
