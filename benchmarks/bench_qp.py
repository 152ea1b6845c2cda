#!/usr/bin/env python
"""The box-constrained QP subproblem: projected gradient on the condensed QP vs the box-DDP sweep.

    python benchmarks/bench_qp.py [--float32] [--iters 20000]

The first Gauss-Newton subproblem of the landing OCP (N = 100, start [2, 0, 5], hover guess
``u_bar``): linearise the RK4 model along the guess (``dx_{k+1} = A_k dx_k + B_k du_k``, ``dx_0 =
0``) and the error ``e`` (``e_k + E_k dx_k``), condense ``dx = G du`` and get

    min_du  1/2 du' H du + g' du,   t_min - u_bar <= du <= t_max - u_bar,    H = G'E'QEG + R (400 x 400).

Solved three ways, each against the same reference optimum (scipy L-BFGS-B to 1e-13, an
independent solver):

1. projected gradient, step ``1 / lambda_max(H)``;
2. FISTA (accelerated projected gradient) on the Jacobi-preconditioned QP (``D H D``,
   ``D = diag(H)^-1/2``), the design card's method made as good as it cheaply gets;
3. quadjax's box-DDP (``quadjax.mpc.solve``) on the same LQ problem, stage by stage
   (time-varying ``A_k, B_k`` through a stage counter in the state).

Prints ``H``'s condition number, the number of active bounds at the optimum, and for each method
the iterations and the time to reach a relative objective gap of 1e-4, 1e-6 and 1e-9 (the gradient
methods run ``--iters`` iterations in one compiled ``lax.scan``; times are medians of 5 runs of the
whole scan, scaled by the fraction of iterations needed). Gaps are meaningful in float64; in float32
those below ~1e-5 are round-off.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

GAPS = (1e-4, 1e-6, 1e-9)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--float32", action="store_true")
    ap.add_argument("--iters", type=int, default=20000, help="projected-gradient iterations")
    ap.add_argument("--r", default="1000,1", help="input weights (comma-separated)")
    a = ap.parse_args(argv)

    import jax

    jax.config.update("jax_enable_x64", not a.float32)
    import jax.numpy as jnp
    from scipy.optimize import minimize

    import quadjax as qj
    from quadjax.mpc import BoxDDP, BoxOCP, solve
    from quadjax.ocp import state_error

    dtype = jnp.float32 if a.float32 else jnp.float64
    N, n, m, ts = 100, 13, 4, 0.01
    params = qj.crazyflie()
    x0 = qj.hover_state((2.0, 0.0, 5.0), dtype)
    xref = qj.hover_state((0.0, 0.0, 0.3), dtype)
    q = jnp.asarray([7.0, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7], dtype)
    hover = qj.hover_thrust(params)
    u_bar = jnp.full((N, m), hover, dtype)
    x_bar = qj.rollout(x0, u_bar, params, ts)

    def timed(fn, *args, reps=5):
        jax.block_until_ready(fn(*args))
        t = []
        for _ in range(reps):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            t.append(time.perf_counter() - t0)
        return statistics.median(t)

    # linearisation along the guess
    A, B = jax.vmap(jax.jacfwd(lambda x, u: qj.rk4_step(x, u, params, ts), argnums=(0, 1)))(
        x_bar[:-1], u_bar
    )
    e_bar = jax.vmap(state_error, in_axes=(0, None))(x_bar, xref)  # (N + 1, 13)
    E = jax.vmap(jax.jacfwd(state_error), in_axes=(0, None))(x_bar, xref)  # (N + 1, 13, 13)
    A, B, e_bar, E = (np.asarray(v, np.float64) for v in (A, B, e_bar, E))
    G = np.zeros(((N + 1) * n, N * m))  # dx = G du
    for k in range(1, N + 1):
        G[k * n : (k + 1) * n] = A[k - 1] @ G[(k - 1) * n : k * n]
        G[k * n : (k + 1) * n, (k - 1) * m : k * m] = B[k - 1]
    Eb = np.zeros(((N + 1) * n, (N + 1) * n))
    for k in range(N + 1):
        Eb[k * n : (k + 1) * n, k * n : (k + 1) * n] = E[k]
    EG = Eb @ G
    Qd = np.tile(np.asarray(q, np.float64), N + 1)  # stage weights; terminal = q as well
    lo = np.asarray(params.t_min - u_bar, np.float64).reshape(-1)
    hi = np.asarray(params.t_max - u_bar, np.float64).reshape(-1)
    print(
        f"# box QP subproblem: landing OCP at the hover guess, N = {N}, {N * m} variables, ", end=""
    )
    print(f"{jnp.dtype(dtype).name}, {jax.devices()[0]}")

    def one(r):  # one input weight: condense, solve three ways, print the table
        Rd = np.full(N * m, r)
        du_ref = np.asarray(u_bar, np.float64).reshape(-1) - hover  # u_ref = hover: R (u - u_ref)
        H = EG.T @ (Qd[:, None] * EG) + np.diag(Rd)
        g = EG.T @ (Qd * e_bar.reshape(-1)) + Rd * du_ref
        f = lambda d: 0.5 * d @ H @ d + g @ d
        ref = minimize(
            f,
            np.zeros(N * m),
            jac=lambda d: H @ d + g,
            bounds=list(zip(lo, hi, strict=True)),
            method="L-BFGS-B",
            options=dict(maxiter=200000, maxfun=400000, ftol=1e-16, gtol=1e-13, maxcor=50),
        )
        f_star = float(ref.fun)
        active = int(np.sum((ref.x <= lo + 1e-9) | (ref.x >= hi - 1e-9)))
        ev = np.linalg.eigvalsh(H)
        print(
            f"\n## r = {r:g}: cond(H) = {ev[-1] / ev[0]:.2e}, active bounds at the optimum: "
            f"{active} / {N * m}, f* = {f_star:.10g}"
        )

        Hj, gj = jnp.asarray(H, dtype), jnp.asarray(g, dtype)
        loj, hij = jnp.asarray(lo, dtype), jnp.asarray(hi, dtype)
        fj = lambda d: 0.5 * d @ (Hj @ d) + gj @ d
        L = float(ev[-1])
        dsc = 1.0 / np.sqrt(np.diag(H))
        Ht = dsc[:, None] * H * dsc[None, :]
        Lt = float(np.linalg.eigvalsh(Ht)[-1])
        Dj = jnp.asarray(dsc, dtype)

        @jax.jit
        def pg(d0):
            def body(d, _):
                d = jnp.clip(d - (Hj @ d + gj) / L, loj, hij)
                return d, fj(d)

            return jax.lax.scan(body, d0, None, length=a.iters)[1]

        @jax.jit
        def fista(d0):  # in scaled variables y = d / D
            lo_s, hi_s = loj / Dj, hij / Dj

            def body(c, _):
                y, z, t = c
                grad = Dj * (Hj @ (Dj * z) + gj)
                y_new = jnp.clip(z - grad / Lt, lo_s, hi_s)
                t_new = 0.5 * (1 + jnp.sqrt(1 + 4 * t * t))
                z = y_new + ((t - 1) / t_new) * (y_new - y)
                return (y_new, z, t_new), fj(Dj * y_new)

            y0 = d0 / Dj
            return jax.lax.scan(body, (y0, y0, jnp.ones((), dtype)), None, length=a.iters)[1]

        # box-DDP on the same LQ problem: state [dx, k], time-varying A_k, B_k via the counter
        Aj, Bj = jnp.asarray(A, dtype), jnp.asarray(B, dtype)
        Ej, ebj = jnp.asarray(E, dtype), jnp.asarray(e_bar, dtype)

        def dyn(z, du, _):
            k = jnp.clip(z[n].astype(jnp.int32), 0, N - 1)
            return jnp.concatenate([Aj[k] @ z[:n] + Bj[k] @ du, z[n:] + 1.0])

        def res(z, du, arg):
            Ek, ek, dref = arg
            return jnp.concatenate([ek + Ek @ z[:n], du + dref]), jnp.concatenate(
                [jnp.asarray(q, dtype), jnp.full(m, r, dtype)]
            )

        def res_N(z, _):
            return ebj[N] + Ej[N] @ z[:n], jnp.asarray(q, dtype)

        stage = (Ej[:N], ebj[:N], jnp.asarray(du_ref.reshape(N, m), dtype))
        cfg = BoxDDP(max_iters=30, rtol=1e-14, mu_init=0.0)
        z0 = jnp.zeros(n + 1, dtype)
        lo_m, hi_m = loj.reshape(N, m), hij.reshape(N, m)

        @jax.jit
        def ddp(z0):
            problem = BoxOCP(
                dynamics=dyn,
                residual=res,
                terminal_residual=res_N,
                x0=z0,
                lower=lo_m,
                upper=hi_m,
                dyn_args=None,
                stage_args=stage,
                terminal_args=None,
            )
            s = solve(problem, cfg, jnp.zeros((N, m), dtype))
            return s.stats.cost_history, s.stats.iterations, s.u

        const = 0.5 * float(np.sum(Qd * e_bar.reshape(-1) ** 2) + np.sum(Rd * du_ref**2))
        rows = []
        for name, fn, per in (
            ("projected gradient", pg, "iter"),
            ("FISTA, Jacobi-preconditioned", fista, "iter"),
        ):
            hist = np.asarray(fn(jnp.zeros(N * m, dtype)), np.float64)
            t = timed(fn, jnp.zeros(N * m, dtype))
            gap = (hist - f_star) / abs(f_star)
            rows.append((name, gap, t / a.iters, per))
        hist, iters, u = ddp(z0)
        t_ddp = timed(ddp, z0)
        # the DDP cost is sum w r^2 = 2 (f + const); its history is per iteration
        f_hist = 0.5 * np.asarray(hist, np.float64)[: int(iters)] - const
        gap = (f_hist - f_star) / abs(f_star)
        f_u = f(np.asarray(u, np.float64).reshape(-1))
        rows.append(("box-DDP (quadjax.mpc)", gap, t_ddp / max(int(iters), 1), "iter"))
        print(f"box-DDP final: {int(iters)} iterations, gap {abs(f_u - f_star) / abs(f_star):.1e}")
        print(
            "| method | time / iteration | "
            + " | ".join(f"gap {g:g}: iters, time" for g in GAPS)
            + " |"
        )
        print("|---|---|" + "---|" * len(GAPS))
        for name, gap, t_it, _ in rows:
            cells = []
            for target in GAPS:
                hit = np.nonzero(np.abs(gap) <= target)[0]
                if len(hit) == 0:
                    cells.append(f"not in {len(gap)}")
                else:
                    i = int(hit[0]) + 1
                    cells.append(f"{i}, {1e3 * i * t_it:.3g} ms")
            print(f"| {name} | {1e6 * t_it:.3g} us | " + " | ".join(cells) + " |")

    for r in (float(v) for v in a.r.split(",")):
        one(r)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
