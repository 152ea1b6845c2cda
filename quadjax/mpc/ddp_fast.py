"""Box-constrained Gauss-Newton DDP, restructured for speed on XLA:CPU (same API and iterates as ``ddp``).

Same algorithm, same iterates (to floating-point noise) as :func:`quadjax.mpc.ddp.solve_ddp`; see that
module for the problem statement and the notation. What differs is only how the work is laid out:

* Jacobians of the dynamics are taken with the stage axis last (``vmap(..., in_axes=-1)``), so the
  ``n + m`` tangent directions of all stages are propagated through the integrator as wide arrays.
  The residual Jacobians are one ``jacfwd`` over ``z = [x, u]``; the Gauss-Newton terms
  ``R' W r`` and ``R' W R`` are formed in ``z`` and split afterwards.
* The backward sweep works with ``F = [A B]``: ``Q_z = q_z + F' V_x``, ``Q_zz = q_zz + F' (V_xx F)``.
  Its stage box QP takes a cheap exact path when the unconstrained Newton step from ``0`` is strictly
  inside the box and no coordinate is clamped at ``0`` (then projected Newton returns that step and a
  full free set: one Cholesky factorisation gives ``k`` and ``K`` together); otherwise it runs the
  same projected-Newton solver as ``ddp`` (``lax.cond``; under ``vmap`` both branches run).
* The line search evaluates the full step first and the shorter ones only when it fails
  (``lax.cond``; the first accepted step is the one ``ddp`` picks).

Pure, jittable, vmappable and differentiable (forward and reverse) like ``ddp.solve_ddp``.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from .boxqp import box_qp, masked_hessian, spd_solve
from .ddp import RESULTS, DDPConfig, DDPSolution, DDPStats, _Carry, _total_cost, rollout

__all__ = ["solve_ddp"]


def _stage_qp(H, Quu, Qu, Qux, du_lo, du_hi, boxqp_iters):
    """``(k, K)`` of one stage: the box QP ``min 1/2 k'Hk + Qu'k, du_lo <= k <= du_hi`` from ``k = 0``
    and the feedback ``K = -Hf^{-1} Qux`` on its free set (as in ``ddp``)."""
    m = Qu.shape[0]
    # Projected Newton from 0 (ddp/boxqp): nothing clamped at 0 and the Newton step strictly inside
    # the box -> the first iteration takes that step and every later one is a fixed point.
    zero = jnp.zeros_like(Qu)
    x0 = jnp.clip(zero, du_lo, du_hi)
    clamped0 = ((x0 <= du_lo) & (Qu > 0)) | ((x0 >= du_hi) & (Qu < 0))
    sol = spd_solve(H, jnp.concatenate([Qu[:, None], Qux], axis=1))
    k_free = -sol[:, 0]
    K_free = -sol[:, 1:]
    easy = (~jnp.any(clamped0) & jnp.all(x0 == 0)
            & jnp.all(k_free > du_lo) & jnp.all(k_free < du_hi))

    def hard(_):
        k, free = box_qp(H, Qu, du_lo, du_hi, zero, boxqp_iters)
        Hf = masked_hessian(H, free)
        K = -spd_solve(Hf, jnp.where(free[:, None], Qux, 0.0))
        return k, K

    del m
    return jax.lax.cond(easy, lambda _: (k_free, K_free), hard, None)


def solve_ddp(
    dynamics: Callable,
    residual: Callable,
    terminal_residual: Callable,
    x0,
    u_init,
    lower,
    upper,
    dyn_args,
    stage_args,
    terminal_args,
    config: DDPConfig = DDPConfig(),
) -> DDPSolution:
    """Drop-in replacement for :func:`quadjax.mpc.ddp.solve_ddp` (same arguments, same results)."""
    N, m = u_init.shape
    n = x0.shape[0]
    lower = jnp.broadcast_to(lower, (N, m)).astype(u_init.dtype)
    upper = jnp.broadcast_to(upper, (N, m)).astype(u_init.dtype)
    dtype = u_init.dtype
    steps = jnp.asarray(config.steps, dtype)

    cost_fn = lambda xs, us: _total_cost(residual, terminal_residual, xs, us, stage_args, terminal_args)

    def linearize(xs, us):
        # Stage axis last: every intermediate of the integrator is a wide (.., N) array.
        fx, fu = jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1)), in_axes=(1, 1, None), out_axes=-1)(
            xs[:-1].T, us.T, dyn_args
        )
        F = jnp.moveaxis(jnp.concatenate([fx, fu], axis=1), -1, 0)  # (N, n, n + m)

        def stage_terms(x, u, arg):
            z = jnp.concatenate([x, u])
            f = lambda z_: residual(z_[:n], z_[n:], arg)[0]
            R = jax.jacfwd(f)(z)
            r, w = residual(x, u, arg)
            return R, w * r, w

        R, wr, w = jax.vmap(stage_terms)(xs[:-1], us, stage_args)
        lz = jnp.einsum("kpz,kp->kz", R, wr)
        lzz = jnp.einsum("kpz,kpy->kzy", R, w[:, :, None] * R)
        rN, wN = terminal_residual(xs[-1], terminal_args)
        RN = jax.jacfwd(lambda x_: terminal_residual(x_, terminal_args)[0])(xs[-1])
        VxN = RN.T @ (wN * rN)
        VxxN = RN.T @ (wN[:, None] * RN)
        return F, lz, lzz, VxN, VxxN

    def backward(lin, us, mu):
        F, lz, lzz, VxN, VxxN = lin
        eye_m = jnp.eye(m, dtype=dtype)

        def body(carry, inp):
            Vx, Vxx, dv1, dv2 = carry
            Fk, qz, qzz, u, lo, hi = inp
            Qz = qz + Fk.T @ Vx
            VF = Vxx @ Fk
            Qzz = qzz + Fk.T @ VF
            Qx, Qu = Qz[:n], Qz[n:]
            Qxx, Quu, Qux = Qzz[:n, :n], Qzz[n:, n:], Qzz[n:, :n]
            Quu = 0.5 * (Quu + Quu.T)
            H = Quu + mu * eye_m
            k, K = _stage_qp(H, Quu, Qu, Qux, lo - u, hi - u, config.boxqp_iters)
            Vx = Qx + K.T @ (Quu @ k) + K.T @ Qu + Qux.T @ k
            Vxx = Qxx + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
            Vxx = 0.5 * (Vxx + Vxx.T)
            return (Vx, Vxx, dv1 + k @ Qu, dv2 + 0.5 * k @ (Quu @ k)), (k, K)

        zero = jnp.zeros((), dtype)
        (_, _, dv1, dv2), (ks, Ks) = jax.lax.scan(
            body, (VxN, VxxN, zero, zero), (F, lz, lzz, us, lower, upper), reverse=True
        )
        return ks, Ks, dv1, dv2

    def forward(xs, us, ks, Ks, alpha):
        def body(x, inp):
            xb, ub, k, K, lo, hi = inp
            u = jnp.clip(ub + alpha * k + K @ (x - xb), lo, hi)
            xn = dynamics(x, u, dyn_args)
            return xn, (xn, u)

        _, (xn, un) = jax.lax.scan(body, xs[0], (xs[:-1], us, ks, Ks, lower, upper))
        xn = jnp.concatenate([xs[:1], xn])
        return xn, un, cost_fn(xn, un)

    def line_search(c, ks, Ks, dv1, dv2):
        """First accepted step of ``config.steps`` (ddp's rule), the full step tried alone first."""

        def accept(cost, alpha):
            expected = -(alpha * dv1 + alpha**2 * dv2)
            return jnp.isfinite(cost) & (c.cost - cost >= config.armijo * expected)

        x1, u1, cost1 = forward(c.x, c.u, ks, Ks, steps[0])
        ok1 = accept(cost1, steps[0])
        if len(config.steps) == 1:
            return ok1, jnp.zeros((), jnp.int32), x1, u1, cost1

        def rest(_):
            xs_a, us_a, costs = jax.vmap(lambda a: forward(c.x, c.u, ks, Ks, a))(steps[1:])
            ok = accept(costs, steps[1:])
            i = jnp.argmax(ok)
            return jnp.any(ok), (i + 1).astype(jnp.int32), xs_a[i], us_a[i], costs[i]

        def first(_):
            return ok1, jnp.zeros((), jnp.int32), x1, u1, cost1

        return jax.lax.cond(ok1, first, rest, None)

    def iterate(c: _Carry) -> tuple[_Carry, tuple]:
        lin = linearize(c.x, c.u)
        ks, Ks, dv1, dv2 = backward(lin, c.u, c.mu)
        pred = -(dv1 + dv2)
        converged = pred <= config.rtol * jnp.abs(c.cost) + config.atol
        any_ok, idx, x_a, u_a, cost_a = line_search(c, ks, Ks, dv1, dv2)
        take = any_ok & ~converged
        new_u = jnp.where(take, u_a, c.u)
        new_x = jnp.where(take, x_a, c.x)
        new_cost = jnp.where(take, cost_a, c.cost)
        step = jnp.where(take, steps[idx] * jnp.max(jnp.abs(ks)), 0.0)
        mu = jnp.where(
            any_ok,
            jnp.maximum(c.mu / config.mu_factor, config.mu_min),
            jnp.minimum(c.mu * config.mu_factor, config.mu_max),
        )
        finite = jnp.isfinite(pred) & jnp.all(jnp.isfinite(ks)) & jnp.all(jnp.isfinite(Ks))
        ls_dead = ~any_ok & ~converged & (c.mu >= config.mu_max)
        code = jnp.where(~finite, 2, jnp.where(converged, 1, jnp.where(ls_dead, 3, 0)))
        new = _Carry(
            u=new_u, x=new_x, cost=new_cost, mu=mu, done=code > 0, code=code,
            iters=c.iters + jnp.where(converged, 0, 1), pred=pred, step=step,
            K=jnp.where(finite, Ks, c.K),
        )
        return new, (new_cost, step)

    def step_fn(c: _Carry, _):
        def frozen(c):
            nan = jnp.full((), jnp.nan, dtype)
            return c, (nan, nan)

        return jax.lax.cond(c.done, frozen, iterate, c)

    u0 = jnp.clip(u_init, lower, upper)
    x_init = rollout(dynamics, x0, u0, dyn_args)
    cost0 = cost_fn(x_init, u0)
    finite0 = jnp.isfinite(cost0)
    carry = _Carry(
        u=u0, x=x_init, cost=cost0, mu=jnp.asarray(config.mu_init, dtype), done=~finite0,
        code=jnp.where(finite0, 0, 2), iters=jnp.zeros((), jnp.int32),
        pred=jnp.full((), jnp.inf, dtype), step=jnp.zeros((), dtype),
        K=jnp.zeros((N, m, n), dtype),
    )
    carry, (cost_hist, step_hist) = jax.lax.scan(step_fn, carry, None, length=config.max_iters)

    code = carry.code
    if config.rti:
        code = jnp.where(code == 0, 1, code)
    result = RESULTS.where(
        code == 1,
        RESULTS.successful,
        RESULTS.where(
            code == 2,
            RESULTS.nonfinite,
            RESULTS.where(code == 3, RESULTS.line_search_failed, RESULTS.max_steps_reached),
        ),
    )
    stats = DDPStats(
        iterations=carry.iters, predicted_decrease=carry.pred, step_norm=carry.step,
        regularization=carry.mu, cost_history=cost_hist, step_history=step_hist,
    )
    return DDPSolution(u=carry.u, x=carry.x, cost=carry.cost, result=result, stats=stats, K=carry.K)
