"""Box-constrained Gauss-Newton DDP: a stage-structured SQP for weighted least-squares OCPs.

The problem (generic: the dynamics and the residuals are callables, nothing here knows a quadrotor)::

    min_{u_0..u_{N-1}}  sum_k  r_k(x_k, u_k)' diag(w_k) r_k(x_k, u_k)  +  r_N(x_N)' diag(w_N) r_N(x_N)
    s.t.  x_{k+1} = f(x_k, u_k, dyn_args),   x_0 given,   lo_k <= u_k <= hi_k.

Each iteration linearises ``f`` and the residuals along the current trajectory (Gauss-Newton Hessian
``J' W J``), solves the resulting box-constrained LQ subproblem by a backward Riccati sweep whose stage
QPs are solved by projected Newton (box-DDP, Tassa, Mansard & Todorov, ICRA 2014), and globalises with
a line search on the true cost along closed-loop forward rollouts (the merit function: every iterate is
dynamically feasible, so the cost is the merit). All step sizes are tried at once (vmap), and a
Levenberg-Marquardt term on ``Q_uu`` grows when no step decreases the cost. Work per iteration is
O(N): Jacobians, one backward sweep, a few forward rollouts.

Loops are fixed-length ``lax.scan``s; a converged or failed instance is frozen (``lax.cond``, which
becomes a select under ``vmap``), so solves vmap and are reverse-differentiable through the unrolled
iterations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp

from .boxqp import box_qp, masked_hessian, spd_solve

__all__ = ["RESULTS", "DDPConfig", "DDPSolution", "DDPStats", "solve_ddp", "rollout"]


class RESULTS(eqx.Enumeration):
    """Outcome of a solve (failure is a value, never an exception inside jit)."""

    successful = "converged: the predicted decrease fell below the tolerance"
    max_steps_reached = "the iteration budget ran out before convergence"
    nonfinite = "a non-finite value appeared in the cost, trajectory or step"
    line_search_failed = "no step decreased the cost even at the largest regularisation"


class DDPConfig(eqx.Module):
    """Static solver settings (no arrays: ``jax.tree.leaves(config) == []``).

    max_iters: iteration budget (the scan length). rtol/atol: stop when the predicted decrease of the
    quadratic model at the full step is below ``rtol * cost + atol``. boxqp_iters: projected-Newton
    iterations per stage QP. mu_init/mu_min/mu_max/mu_factor: Levenberg-Marquardt regularisation of
    ``Q_uu``. steps: line-search step sizes (tried in parallel). armijo: sufficient-decrease fraction.
    rti: real-time-iteration semantics: after ``max_iters`` iterations the result is ``successful``
    unless something failed (the budget is the point, not a failure).
    """

    max_iters: int = eqx.field(static=True, default=50)
    rtol: float = eqx.field(static=True, default=1e-10)
    atol: float = eqx.field(static=True, default=1e-14)
    boxqp_iters: int = eqx.field(static=True, default=6)
    mu_init: float = eqx.field(static=True, default=1e-6)
    mu_min: float = eqx.field(static=True, default=1e-9)
    mu_max: float = eqx.field(static=True, default=1e6)
    mu_factor: float = eqx.field(static=True, default=10.0)
    steps: tuple = eqx.field(static=True, default=(1.0, 0.5, 0.25, 0.1, 0.03, 0.01))
    armijo: float = eqx.field(static=True, default=1e-4)
    rti: bool = eqx.field(static=True, default=False)


class DDPStats(eqx.Module):
    """Fixed-shape diagnostics. Histories have length ``max_iters``, padded with NaN after a stop."""

    iterations: jax.Array
    predicted_decrease: jax.Array
    step_norm: jax.Array
    regularization: jax.Array
    cost_history: jax.Array
    step_history: jax.Array


class DDPSolution(eqx.Module):
    """``u`` (N, m), ``x`` (N + 1, n), ``cost`` (scalar), ``result`` (RESULTS), ``stats``, plus the
    final feedback gains ``K`` (N, m, n) of the local LQ controller (useful for warm starts)."""

    u: jax.Array
    x: jax.Array
    cost: jax.Array
    result: RESULTS
    stats: DDPStats
    K: jax.Array


class _Carry(NamedTuple):
    u: jax.Array
    x: jax.Array
    cost: jax.Array
    mu: jax.Array
    done: jax.Array
    code: jax.Array  # 0 running/converged later, 1 successful, 2 nonfinite, 3 line search failed
    iters: jax.Array
    pred: jax.Array
    step: jax.Array
    K: jax.Array


def rollout(dynamics, x0, us, dyn_args):
    """States (N + 1, n) of ``x_{k+1} = dynamics(x_k, u_k, dyn_args)``."""

    def body(x, u):
        xn = dynamics(x, u, dyn_args)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, us)
    return jnp.concatenate([x0[None], xs])


def _total_cost(residual, terminal_residual, xs, us, stage_args, terminal_args):
    r, w = jax.vmap(residual)(xs[:-1], us, stage_args)
    rN, wN = terminal_residual(xs[-1], terminal_args)
    return jnp.sum(w * r * r) + jnp.sum(wN * rN * rN)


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
    """Solve the box-constrained weighted least-squares OCP by Gauss-Newton box-DDP.

    Args:
      dynamics: ``(x (n,), u (m,), dyn_args) -> x_next (n,)``, differentiable.
      residual: ``(x, u, stage_arg) -> (r (p,), w (p,))``; stage cost ``sum(w r^2)``; ``w >= 0``.
      terminal_residual: ``(x, terminal_args) -> (r (p_N,), w (p_N,))``.
      x0: (n,) initial state. u_init: (N, m) initial guess (clipped into the box).
      lower, upper: bounds broadcastable to (N, m).
      dyn_args: pytree passed to every dynamics call. stage_args: pytree with leading axis N.
      config: ``DDPConfig`` (static).

    Returns a ``DDPSolution``. Pure and jittable; vmap over any array argument; differentiable in
    every array argument by unrolling the iterations (the active set is held piecewise constant).
    """
    N, m = u_init.shape
    lower = jnp.broadcast_to(lower, (N, m)).astype(u_init.dtype)
    upper = jnp.broadcast_to(upper, (N, m)).astype(u_init.dtype)
    dtype = u_init.dtype
    steps = jnp.asarray(config.steps, dtype)

    cost_fn = lambda xs, us: _total_cost(
        residual, terminal_residual, xs, us, stage_args, terminal_args
    )

    def linearize(xs, us):
        fx, fu = jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1)), in_axes=(0, 0, None))(
            xs[:-1], us, dyn_args
        )

        def stage_terms(x, u, arg):
            r, w = residual(x, u, arg)
            Rx, Ru = jax.jacfwd(lambda x_, u_: residual(x_, u_, arg)[0], argnums=(0, 1))(x, u)
            wRx, wRu = w[:, None] * Rx, w[:, None] * Ru
            return (Rx.T @ (w * r), Ru.T @ (w * r), Rx.T @ wRx, Ru.T @ wRu, Ru.T @ wRx)

        lx, lu, lxx, luu, lux = jax.vmap(stage_terms)(xs[:-1], us, stage_args)
        rN, wN = terminal_residual(xs[-1], terminal_args)
        RN = jax.jacfwd(lambda x_: terminal_residual(x_, terminal_args)[0])(xs[-1])
        VxN = RN.T @ (wN * rN)
        VxxN = RN.T @ (wN[:, None] * RN)
        return fx, fu, lx, lu, lxx, luu, lux, VxN, VxxN

    def backward(lin, us, mu):
        fx, fu, lx, lu, lxx, luu, lux, VxN, VxxN = lin
        eye_m = jnp.eye(m, dtype=dtype)

        def body(carry, inp):
            Vx, Vxx, dv1, dv2 = carry
            A, B, qx, qu, qxx, quu, qux, u, lo, hi = inp
            Qx = qx + A.T @ Vx
            Qu = qu + B.T @ Vx
            VB = Vxx @ B
            Qxx = qxx + A.T @ Vxx @ A
            Quu = quu + B.T @ VB
            Qux = qux + VB.T @ A
            Quu = 0.5 * (Quu + Quu.T)
            H = Quu + mu * eye_m
            k, free = box_qp(H, Qu, lo - u, hi - u, jnp.zeros_like(u), config.boxqp_iters)
            Hf = masked_hessian(H, free)
            K = -spd_solve(Hf, jnp.where(free[:, None], Qux, 0.0))
            Vx = Qx + K.T @ (Quu @ k) + K.T @ Qu + Qux.T @ k
            Vxx = Qxx + K.T @ Quu @ K + K.T @ Qux + Qux.T @ K
            Vxx = 0.5 * (Vxx + Vxx.T)
            return (Vx, Vxx, dv1 + k @ Qu, dv2 + 0.5 * k @ (Quu @ k)), (k, K)

        zero = jnp.zeros((), dtype)
        (_, _, dv1, dv2), (ks, Ks) = jax.lax.scan(
            body,
            (VxN, VxxN, zero, zero),
            (fx, fu, lx, lu, lxx, luu, lux, us, lower, upper),
            reverse=True,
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

    def iterate(c: _Carry) -> tuple[_Carry, tuple]:
        lin = linearize(c.x, c.u)
        ks, Ks, dv1, dv2 = backward(lin, c.u, c.mu)
        pred = -(dv1 + dv2)  # predicted decrease of the quadratic model at alpha = 1 (>= 0)
        # the tolerance cannot go below what the precision resolves (float32: ~1e-5 relative)
        rtol = jnp.maximum(config.rtol, 100.0 * jnp.finfo(dtype).eps)
        converged = pred <= rtol * jnp.abs(c.cost) + config.atol
        xs_a, us_a, costs = jax.vmap(lambda a: forward(c.x, c.u, ks, Ks, a))(steps)
        expected = -(steps * dv1 + steps**2 * dv2)
        ok = jnp.isfinite(costs) & (c.cost - costs >= config.armijo * expected)
        any_ok = jnp.any(ok)
        idx = jnp.argmax(ok)
        new_u = jnp.where(any_ok & ~converged, us_a[idx], c.u)
        new_x = jnp.where(any_ok & ~converged, xs_a[idx], c.x)
        new_cost = jnp.where(any_ok & ~converged, costs[idx], c.cost)
        step = jnp.where(any_ok & ~converged, steps[idx] * jnp.max(jnp.abs(ks)), 0.0)
        mu = jnp.where(
            any_ok,
            jnp.maximum(c.mu / config.mu_factor, config.mu_min),
            jnp.minimum(c.mu * config.mu_factor, config.mu_max),
        )
        finite = jnp.isfinite(pred) & jnp.all(jnp.isfinite(ks)) & jnp.all(jnp.isfinite(Ks))
        # no step decreases the cost although the model predicts a decrease at round-off level:
        # the iterate is optimal to the precision of the cost itself
        stalled = ~any_ok & (pred <= 1e3 * jnp.finfo(dtype).eps * jnp.abs(c.cost))
        converged = converged | stalled
        ls_dead = ~any_ok & ~converged & (c.mu >= config.mu_max)
        code = jnp.where(~finite, 2, jnp.where(converged, 1, jnp.where(ls_dead, 3, 0)))
        new = _Carry(
            u=new_u,
            x=new_x,
            cost=new_cost,
            mu=mu,
            done=code > 0,
            code=code,
            iters=c.iters + jnp.where(converged, 0, 1),
            pred=pred,
            step=step,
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
    n = x0.shape[0]
    finite0 = jnp.isfinite(cost0)
    carry = _Carry(
        u=u0,
        x=x_init,
        cost=cost0,
        mu=jnp.asarray(config.mu_init, dtype),
        done=~finite0,
        code=jnp.where(finite0, 0, 2),
        iters=jnp.zeros((), jnp.int32),
        pred=jnp.full((), jnp.inf, dtype),
        step=jnp.zeros((), dtype),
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
        iterations=carry.iters,
        predicted_decrease=carry.pred,
        step_norm=carry.step,
        regularization=carry.mu,
        cost_history=cost_hist,
        step_history=step_hist,
    )
    return DDPSolution(u=carry.u, x=carry.x, cost=carry.cost, result=result, stats=stats, K=carry.K)
