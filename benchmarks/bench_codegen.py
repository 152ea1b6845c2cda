#!/usr/bin/env python
"""Generated kernels: the lag-aware model (17 states) against the stock one, in one process.

    python benchmarks/bench_codegen.py [--reps 30] [--landing-s 2.0] [--float32]

Solvers of the landing OCP (N = 100, Ts = 0.01 s, start [2, 0, 5], Table 5.2's far weights,
R = 1000): the stock ``QuadrotorModel`` with its hand-written kernels (``quadrotor.cc``, the
fused iteration of ``ocp_step.h`` and, for reference, the split one),
:class:`quadjax.MotorLagModel` (tau = 50 ms) on the JAX path (``integrator="jax"``) and with
the kernels generated from its JAX step (:mod:`quadjax.generated_model`), split
(``iteration="split"``: Jacobian, sweep and rollout kernels with XLA operations between them)
and fused (the default ``"auto"``). Medians of ``--reps`` calls, after a
warm-up, of: one RTI from the converged solution (``jax.jit`` of ``solve_ocp``: the compiled
program the closed loop runs; and a plain ``solve_ocp`` call, argument checks and dispatch
included); a batch of 64 RTIs
(``jax.jit(jax.vmap(solve_ocp))``, x0 perturbed); and a closed-loop landing
(``qj.simulate(scenario("landing_nmpc"[, lag_aware=True]))``, ``--landing-s`` seconds, fewer
repeats). Ratios are against the stock model. The Riccati sweep is the native one everywhere.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

TS = 0.01
HORIZON = 100
TAU = 0.05


def _median(fn, reps):
    import jax

    jax.block_until_ready(fn())  # warm-up (compile)
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def _instance(model, dtype):
    """``(x0, xref, weights, params, ts)`` of the landing for ``model`` (13 or 17 states)."""
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.nmpc import TABLE_5_2_Q_FAR

    params = qj.crazyflie(motor_time_constant=TAU)
    hover = float(qj.hover_thrust(params))
    extra = model.state_dim - 13
    x0 = jnp.concatenate([qj.hover_state((2.0, 0.0, 5.0), dtype), jnp.full(extra, hover, dtype)])
    ref = jnp.concatenate([qj.hover_state((0.0, 0.0, 0.3), dtype), jnp.full(extra, hover, dtype)])
    xref = jnp.tile(ref, (HORIZON + 1, 1))
    q = jnp.concatenate([jnp.asarray(TABLE_5_2_Q_FAR, dtype), jnp.zeros(extra, dtype)])
    weights = qj.CostWeights(q, jnp.full(4, 1000.0, dtype), q, jnp.full(4, hover, dtype))
    return x0, xref, weights, params, jnp.asarray(TS, dtype)


def _solver_rows(name, model, integrator, iteration, dtype, reps):
    import jax
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj

    x0, xref, w, params, ts = _instance(model, dtype)
    converged = qj.solve_ocp(
        x0,
        xref,
        w,
        params,
        ts,
        qj.SolverConfig(horizon=HORIZON, integrator=integrator, iteration=iteration),
        model=model,
    )
    u = converged.u
    cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1, integrator=integrator,
                          iteration=iteration)
    resolved = cfg.resolve(model, dtype)
    call = lambda: qj.solve_ocp(x0, xref, w, params, ts, cfg, u, model=model)  # noqa: E731
    t_call = _median(call, reps)
    jitted = jax.jit(lambda x0, u: qj.solve_ocp(x0, xref, w, params, ts, cfg, u, model=model))
    t_one = _median(lambda: jitted(x0, u), reps)
    rng = np.random.default_rng(0)
    X = np.tile(np.asarray(x0, np.float64), (64, 1))
    X[:, :3] += 0.05 * rng.standard_normal((64, 3))
    X = jnp.asarray(X, dtype)
    batched = jax.jit(jax.vmap(lambda x: qj.solve_ocp(x, xref, w, params, ts, cfg, u, model=model)))
    t_batch = _median(lambda: batched(X), max(3, reps // 5))
    return dict(name=name, integrator=resolved.integrator, iteration=resolved.iteration, rti=t_one,
                call=t_call, batch=t_batch)


def _landing(name, lag_aware, integrator, iteration, dtype, seconds, reps):
    import dataclasses

    import jax.numpy as jnp

    import quadjax as qj

    sc = qj.scenario("landing_nmpc", motor_time_constant=TAU, lag_aware=lag_aware)
    sc = jax_cast(sc, dtype)
    cfg = qj.SimConfig(steps=int(round(seconds / TS)), horizon=HORIZON, integrator=integrator)
    cfg = dataclasses.replace(cfg, solver=dataclasses.replace(cfg.solver, iteration=iteration))
    traj = qj.simulate(sc, cfg)
    t = _median(lambda: qj.simulate(sc, cfg), reps)
    return t, float(jnp.linalg.norm(traj.x[-1, :3]))


def jax_cast(tree, dtype):
    import jax
    import jax.numpy as jnp

    return jax.tree.map(
        lambda a: a.astype(dtype) if jnp.issubdtype(jnp.asarray(a).dtype, jnp.floating) else a, tree
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--landing-s", type=float, default=2.0)
    ap.add_argument("--landing-reps", type=int, default=3)
    ap.add_argument("--float32", action="store_true")
    args = ap.parse_args(argv)
    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp

    import quadjax as qj

    dtype = jnp.float32 if args.float32 else jnp.float64
    cases = [
        ("stock, hand-written kernels", qj.QuadrotorModel(), "auto", "auto", False),
        ("stock, hand-written kernels, split", qj.QuadrotorModel(), "auto", "split", False),
        ("lag-aware, JAX path", qj.MotorLagModel(), "jax", "auto", True),
        ("lag-aware, generated kernels, split", qj.MotorLagModel(), "auto", "split", True),
        ("lag-aware, generated kernels", qj.MotorLagModel(), "auto", "auto", True),
    ]
    rows = []
    for name, model, integrator, iteration, lag in cases:
        print(f"[bench_codegen] {name} ...", file=sys.stderr, flush=True)
        row = _solver_rows(name, model, integrator, iteration, dtype, args.reps)
        row["landing"], row["miss"] = _landing(
            name, lag, integrator, iteration, dtype, args.landing_s, args.landing_reps
        )
        rows.append(row)
    base = rows[0]
    print(
        f"\n{jnp.dtype(dtype).name}, N = {HORIZON}, medians ({args.reps} RTIs, "
        f"{max(3, args.reps // 5)} batches, {args.landing_reps} landings of {args.landing_s} s)\n"
    )
    print(
        "| model, kernels | integrator, iteration | one RTI, jitted (ms) | ratio | one RTI, "
        "solve_ocp call (ms) | ratio | batch-64 RTI (ms) | ratio | landing (s) | ratio |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['name']} | {r['integrator']}, {r['iteration']} | {r['rti'] * 1e3:.3f} | "
            f"{r['rti'] / base['rti']:.2f}x | {r['call'] * 1e3:.3f} | "
            f"{r['call'] / base['call']:.2f}x | {r['batch'] * 1e3:.2f} | "
            f"{r['batch'] / base['batch']:.2f}x | {r['landing']:.3f} | "
            f"{r['landing'] / base['landing']:.2f}x |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
