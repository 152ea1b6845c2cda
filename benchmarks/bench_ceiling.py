#!/usr/bin/env python
"""What XLA:CPU allows for the batched RTI: the building blocks of one Gauss-Newton iteration, timed alone.

    python benchmarks/bench_ceiling.py [--batch 256] [--float32]

One box-DDP iteration of the N = 100 landing OCP spends its arithmetic in two places: the RK4
Jacobians ``[A_k B_k]`` (13 x 17 per stage) and the Riccati products of the backward sweep
(``V F``, ``F' V F``, the value update). This script times each in isolation, over B instances and
N = 100 stages, in the same process:

1. one RK4 step at every (instance, stage) point, and its Jacobian by ``jax.jacfwd`` (the solver's
   way), taken for all points at once and stage by stage (B points per scan step), with their
   ratio to the step;
2. a backward sweep that does nothing but the Riccati matrix products (``V F`` 13x13x17,
   ``F' (V F)`` 17x13x17, a 13x4x13 update), as ``jax.vmap`` of ``@`` (what ``jax.vmap(solve_ocp)``
   compiles to) and as batch-last ``einsum`` (batch as the minor axis), with the FLOP rate each
   reaches;
3. the full ``jax.jit(jax.vmap(solve_ocp))`` RTI iteration in both Jacobian layouts, with and
   without ``batch_branches`` (the solver's branches kept as branches under ``vmap``; the ratio is
   the in-process A/B of that option), and the two building blocks' time against it.

A FLOP here is counted, not estimated: 2 per multiply-add of the products in (2).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batch", type=int, default=256, help="instances B (default 256)")
    ap.add_argument("--float32", action="store_true", help="float32 instead of float64")
    ap.add_argument("--reps", type=int, default=10)
    args = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", not args.float32)
    import jax.numpy as jnp

    import quadjax as qj
    from quadjax.ocp import shift_guess

    B, N = args.batch, 100
    dtype = jnp.float32 if args.float32 else jnp.float64

    def timed(fn, *a):
        jax.block_until_ready(fn(*a))
        t = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            t.append(time.perf_counter() - t0)
        return statistics.median(t)

    p = qj.crazyflie()
    ts = jnp.asarray(0.01, dtype)
    key = jax.random.PRNGKey(0)
    xs = jnp.broadcast_to(qj.hover_state((1.0, 0.0, 2.0), dtype), (B * N, 13))
    xs = xs + 0.01 * jax.random.normal(key, xs.shape, dtype)
    us = jnp.full((B * N, 4), qj.hover_thrust(p), dtype)
    step = lambda x, u: qj.rk4_step(x, u, p, ts)
    jac = jax.jacfwd(step, argnums=(0, 1))
    t_eval = timed(jax.jit(jax.vmap(step)), xs, us)
    t_jac_all = timed(jax.jit(jax.vmap(jac)), xs, us)

    def jac_by_stage(
        xs, us
    ):  # stage by stage in a scan, all instances at once (the "sweep" layout)
        body = lambda c, xu: (c, jax.vmap(jac)(*xu))
        xu = (xs.reshape(B, N, 13).swapaxes(0, 1), us.reshape(B, N, 4).swapaxes(0, 1))
        return jax.lax.scan(body, 0, xu)[1]

    t_jac_stage = timed(jax.jit(jac_by_stage), xs, us)
    t_jac = min(t_jac_all, t_jac_stage)

    # near-identity state block, as an RK4 step's Jacobian is (small random F would shrink V over the
    # 100 stages into denormal numbers, which are slow on x86 and would distort the timing)
    F = 0.02 * jax.random.normal(key, (B, N, 13, 17), dtype) + jnp.eye(13, 17, dtype=dtype)
    macs = N * (13 * 13 * 17 + 17 * 13 * 17 + 13 * 4 * 13)

    def sweep_vmap(F):
        def body(V, Fk):
            Q = Fk.T @ (V @ Fk)
            Vn = Q[:13, :13] - 0.01 * (Q[:13, 13:] @ Q[13:, :13])
            return 0.5 * (Vn + Vn.T), None

        return jax.lax.scan(body, jnp.eye(13, dtype=dtype), F, reverse=True)[0]

    def sweep_last(F):  # F (N, 13, 17, B)
        def body(V, Fk):
            VF = jnp.einsum("ijb,jkb->ikb", V, Fk)
            Q = jnp.einsum("jib,jkb->ikb", Fk, VF)
            Vn = Q[:13, :13] - 0.01 * jnp.einsum("ijb,jkb->ikb", Q[:13, 13:], Q[13:, :13])
            return 0.5 * (Vn + jnp.swapaxes(Vn, 0, 1)), None

        V0 = jnp.broadcast_to(jnp.eye(13, dtype=dtype)[:, :, None], (13, 13, F.shape[-1]))
        return jax.lax.scan(body, V0, F, reverse=True)[0]

    t_sv = timed(jax.jit(jax.vmap(sweep_vmap)), F)
    t_sl = timed(jax.jit(sweep_last), jnp.moveaxis(F, 0, -1))

    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # sibling bench_solver
    from bench_solver import landing_instance  # the same instance as the solver benchmark

    _, _, x0, xref, w = landing_instance(dtype)
    sol = qj.solve_ocp(x0, xref, w, p, ts, qj.SolverConfig(horizon=N))
    u0 = shift_guess(sol.u)
    X0 = (
        sol.x[1]
        + 0.05
        * jax.random.normal(key, (B, 13), dtype)
        * jnp.r_[jnp.ones(3, dtype), jnp.zeros(10, dtype)]
    )
    t_rti = {}
    for lin in ("stages", "sweep"):
        for bb in (False, True):
            rti = qj.SolverConfig(
                horizon=N, mode="rti", rti_iters=1, linearize=lin, batch_branches=bb
            )
            f = jax.jit(jax.vmap(lambda x, rti=rti: qj.solve_ocp(x, xref, w, p, ts, rti, u0).u))
            t_rti[lin, bb] = timed(f, X0)

    us_ = lambda t: f"{1e6 * t / B:8.1f} us/instance"
    print(
        f"# XLA:CPU building blocks, B = {B}, N = {N}, {jnp.dtype(dtype).name}, {jax.devices()[0]}"
    )
    print(f"RK4 step at B*N points         {us_(t_eval)}")
    print(f"RK4 Jacobian, all points       {us_(t_jac_all)}   ({t_jac_all / t_eval:.1f}x the step)")
    print(
        f"RK4 Jacobian, stage by stage   {us_(t_jac_stage)}   ({t_jac_stage / t_eval:.1f}x the step)"
    )
    for name, t in (("vmap(@)", t_sv), ("batch-last einsum", t_sl)):
        rate = 2 * macs * B / t / 1e9
        print(f"Riccati products, {name:18s} {us_(t)}   {rate:.2f} GFLOP/s counted")
    best = min(t_sv, t_sl)
    for (lin, bb), t in t_rti.items():
        ratio = t_rti[lin, False] / t
        print(
            f"full RTI, linearize={lin:6s} batch_branches={bb!s:5s} {us_(t)}   {B / t:5.0f} solves/s"
            f"   ({ratio:.2f}x batch_branches=False)"
        )
    full = t_rti["sweep", True]
    print(
        f"Jacobian + products, alone     {us_(t_jac + best)}   "
        f"({(t_jac + best) / full:.2f}x the full RTI; timed alone, not a bound: the solver's "
        "Jacobian skips the position tangents)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
