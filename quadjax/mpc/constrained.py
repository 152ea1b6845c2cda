"""Inequality constraints by an augmented Lagrangian around the box-DDP (the AL-iLQR / ALTRO family).

The problem is :class:`~quadjax.mpc.BoxOCP`'s with two more fields::

    min_u  J(x, u)   s.t.  x_{k+1} = f(x_k, u_k),  lo_k <= u_k <= hi_k,
                           g(x_k, u_k, c_k) <= 0   (k < N),     g_N(x_N, c_N) <= 0.

The box stays with the inner solver's stage QPs; the inequalities enter through the
Powell-Hestenes-Rockafellar augmented Lagrangian (Rockafellar 1973; Birgin & Martinez, *Practical
Augmented Lagrangian Methods for Constrained Optimization*, SIAM 2014, Algorithm 4.1; Howell,
Jackson & Manchester, ALTRO, IROS 2019)::

    L(x, u; lam, rho) = J + (rho / 2) sum_i max(0, g_i + lam_i / rho)^2   (- sum lam_i^2 / (2 rho)),

which is a least-squares term (residual ``max(0, g + lam / rho)``, weight ``rho / 2``), so the
Gauss-Newton DDP minimises it as it minimises the cost: the constraint rows add ``G' (rho/2) s`` and
``G' (rho/2) G`` on the active rows to the stage gradient and Hessian. Between inner solves (the
outer loop, :class:`AugmentedLagrangian`):

    lam <- max(0, lam + rho g)                                   (first-order multiplier update)
    V    = max_i |max(g_i, -lam_i / rho)|                        (feasibility and complementarity)
    rho <- min(factor rho, rho_max)  when  V > decrease * V_prev (Birgin & Martinez' penalty rule)

and the solve stops when the inner solve converged and ``V <= ctol``. A budget that ends with the
constraints violated is ``RESULTS.constraints_violated``; a penalty at ``rho_max`` whose inner
optimum still violates them by more than ``ctol`` is ``RESULTS.infeasible`` (the AL's practical
infeasibility test: the penalty has stopped mattering). Multipliers and the penalty are returned,
so a receding-horizon controller warm-starts them. With ``outer_iters = 1`` and an RTI inner
solver this is the AL real-time iteration: one Gauss-Newton iteration and one multiplier update
per call (the iterate is a KKT point only at a fixed point of the loop: see docs/model_notes.md).

Without constraints nothing here runs (``solve`` is the plain box-DDP, to the bit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from ..options import check as check_options
from ..options import option
from ..validation import fail
from .ddp import RESULTS, BoxDDP, BoxOCP, DDPSolution, DDPStats, cost_terms, solve
from .lanes import branch

__all__ = [
    "AugmentedLagrangian",
    "Constraints",
    "ALSolution",
    "solve_constrained",
    "violation",
    "constraint_values",
]


class Constraints(eqx.Module):
    """The inequalities of a problem: ``stage(x, u, arg) -> g (p,)`` for ``k < N`` with ``arg`` the
    ``k``-th slice of ``stage_args`` (leading stage axis), ``terminal(x, arg) -> g (p_N,)`` with
    ``terminal_args``; either may be ``None``. Feasible where ``g <= 0``."""

    stage: Callable | None = eqx.field(static=True)
    terminal: Callable | None = eqx.field(static=True)
    stage_args: Any = None
    terminal_args: Any = None


class AugmentedLagrangian(eqx.Module):
    """Options of the AL outer loop (static) around ``inner`` (a :class:`~quadjax.mpc.BoxDDP`).

    outer_iters: multiplier updates (the outer scan's length). penalty_init: ``rho`` of the first
    inner solve (when none is passed in). penalty_factor / penalty_max: the penalty's growth and
    cap. decrease: grow the penalty when the measure ``V`` did not fall below ``decrease`` times
    its previous value. ctol: stop when ``V <= ctol`` (feasibility and complementarity, in the
    constraints' units).
    """

    inner: BoxDDP = BoxDDP()
    outer_iters: int = option(30, "multiplier updates (the outer scan's length)", low=1)
    penalty_init: float = option(10.0, "initial augmented-Lagrangian penalty", low=0.0,
                                 low_open=True)
    penalty_factor: float = option(10.0, "penalty growth when the violation did not fall",
                                   low=1.0)
    penalty_max: float = option(1e9, "largest penalty", low=0.0, low_open=True)
    decrease: float = option(0.5, "the violation's required decrease between updates", low=0.0,
                             high=1.0, low_open=True, high_open=True)
    ctol: float = option(1e-6, "tolerance of the constraints' feasibility measure (their units)",
                         low=0.0, low_open=True)

    def __check_init__(self):
        check_options(self)
        if not self.penalty_init <= self.penalty_max:  # the rule between options
            fail("AugmentedLagrangian", "penalty_init", self.penalty_init,
                 f"penalty_init <= penalty_max = {self.penalty_max}")


class ALSolution(eqx.Module):
    """The box-DDP's solution of the last inner solve (``cost`` is the objective ``J`` without the
    AL terms; ``result`` the outer loop's verdict; ``stats`` the last inner solve's, with
    ``max_violation`` and ``outer_iterations`` set), and the multipliers ``(lam (N, p), lam_N
    (p_N,))`` and the penalty for a warm start."""

    solution: DDPSolution
    multipliers: tuple
    penalty: jax.Array


def constraint_values(constraints: Constraints, xs, us):
    """``(g (N, p), g_N (p_N,))`` along a trajectory (empty where a part is absent)."""
    N = us.shape[0]
    dtype = xs.dtype
    if constraints.stage is None:
        g = jnp.zeros((N, 0), dtype)
    else:
        g = jax.vmap(constraints.stage)(xs[:-1], us, constraints.stage_args)
    if constraints.terminal is None:
        gN = jnp.zeros((0,), dtype)
    else:
        gN = constraints.terminal(xs[-1], constraints.terminal_args)
    return g, gN


def violation(constraints: Constraints, xs, us):
    """The largest ``max(g, 0)`` along ``xs`` (N + 1, n), ``us`` (N, m): 0 when feasible."""
    g, gN = constraint_values(constraints, xs, us)
    worst = jnp.zeros((), xs.dtype)
    for part in (g, gN):
        if part.size:
            worst = jnp.maximum(worst, jnp.max(part))
    return worst


def _augmented(problem: BoxOCP, constraints: Constraints, lam, lamN, rho) -> BoxOCP:
    """The inner problem: ``problem`` with the AL rows appended to its residuals (weight rho/2)."""
    base_res, base_term = problem.residual, problem.terminal_residual
    cs, ct = constraints.stage, constraints.terminal

    def shifted(g, lam_, rho_):
        s = g + lam_ / rho_
        return jnp.where(s > 0, s, 0.0)

    def residual(x, u, arg):
        barg, lam_k, rho_, carg = arg
        r, w = base_res(x, u, barg)
        if cs is None:
            return r, w
        s = shifted(cs(x, u, carg), lam_k, rho_)
        return jnp.concatenate([r, s]), jnp.concatenate([w, jnp.broadcast_to(0.5 * rho_, s.shape)])

    def terminal_residual(x, arg):
        barg, lam_N, rho_, carg = arg
        r, w = base_term(x, barg)
        if ct is None:
            return r, w
        s = shifted(ct(x, carg), lam_N, rho_)
        return jnp.concatenate([r, s]), jnp.concatenate([w, jnp.broadcast_to(0.5 * rho_, s.shape)])

    def cost_derivatives(x, u, arg):
        barg, lam_k, rho_, carg = arg
        lz, lzz = cost_terms(problem, x, u, barg)
        if cs is None:
            return lz, lzz
        n = x.shape[0]
        z = jnp.concatenate([x, u])
        g_of = lambda z_: cs(z_[:n], z_[n:], carg)
        g = g_of(z)
        G = jax.jacfwd(g_of)(z)
        s = g + lam_k / rho_
        active = s > 0
        Ga = jnp.where(active[:, None], G, 0.0)
        ws = 0.5 * rho_ * jnp.where(active, s, 0.0)
        return lz + Ga.T @ ws, lzz + 0.5 * rho_ * (Ga.T @ Ga)

    rho_b = jnp.broadcast_to(rho, lam.shape[:1])
    return dataclasses.replace(
        problem,
        residual=residual,
        terminal_residual=terminal_residual,
        cost_derivatives=cost_derivatives,
        stage_args=(problem.stage_args, lam, rho_b, constraints.stage_args),
        terminal_args=(problem.terminal_args, lamN, rho, constraints.terminal_args),
    )


def solve_constrained(
    problem: BoxOCP,
    constraints: Constraints,
    solver: AugmentedLagrangian = AugmentedLagrangian(),
    u_init=None,
    multipliers=None,
    penalty=None,
) -> ALSolution:
    """Solve ``problem`` subject to ``constraints`` by the augmented Lagrangian of the module
    docstring, from ``u_init`` (N, m) and, to warm-start, ``multipliers`` ``(lam (N, p), lam_N
    (p_N,))`` (zeros by default) and ``penalty`` (``solver.penalty_init`` by default).

    Jit-, vmap- and differentiable (fixed-length scans; a finished instance is frozen, and under
    ``vmap`` a block of inner iterations is skipped only when every lane is done). Failure is a
    ``RESULTS`` value: ``constraints_violated`` (budget ended with ``V > ctol``), ``infeasible``
    (penalty at its cap, the constraints still violated), or the inner solver's failure.
    """
    inner = solver.inner
    cond = branch(inner.batch_branches)
    N, _ = u_init.shape
    dtype = u_init.dtype
    g0, gN0 = constraint_values(constraints, jnp.zeros((N + 1, problem.x0.shape[0]), dtype), u_init)
    if multipliers is None:
        lam, lamN = jnp.zeros_like(g0), jnp.zeros_like(gN0)
    else:
        lam, lamN = (jnp.asarray(a, dtype) for a in multipliers)
        if lam.shape != g0.shape or lamN.shape != gN0.shape:
            raise ValueError(
                f"solve_constrained(multipliers=...): shapes {lam.shape}, {lamN.shape} do not "
                f"match the constraints' {g0.shape}, {gN0.shape}"
            )
    rho = jnp.asarray(solver.penalty_init if penalty is None else penalty, dtype)

    def run_inner(u, lam, lamN, rho):
        return solve(_augmented(problem, constraints, lam, lamN, rho), inner, u)

    def measure(g, lam_, rho_):
        if not g.size:
            return jnp.zeros((), dtype)
        return jnp.max(jnp.abs(jnp.maximum(g, -lam_ / rho_)))

    def outer(carry, _):
        u, lam, lamN, rho, V_prev, done, result, sol, count, iters = carry

        def iterate(_):
            new = run_inner(u, lam, lamN, rho)
            g, gN = constraint_values(constraints, new.x, new.u)
            V = jnp.maximum(measure(g, lam, rho), measure(gN, lamN, rho))
            # a failed inner solve ends the loop; an unfinished one (its budget) goes on warm
            failed = (new.result == RESULTS.nonfinite) | (new.result == RESULTS.line_search_failed)
            ok = (new.result == RESULTS.successful) & (V <= solver.ctol)
            grow = V > solver.decrease * V_prev
            # at the cap and no longer improving: the penalty has stopped mattering
            stuck = (rho >= solver.penalty_max) & grow
            infeasible = ~failed & ~ok & stuck & (violation(constraints, new.x, new.u) > solver.ctol)
            rho1 = jnp.where(grow, jnp.minimum(rho * solver.penalty_factor, solver.penalty_max), rho)
            # a line search that cannot decrease the penalised cost while the constraints are
            # violated: a stationary point of the violation (the AL's infeasibility signature)
            stalled = (new.result == RESULTS.line_search_failed) & (
                violation(constraints, new.x, new.u) > solver.ctol
            )
            res = RESULTS.where(
                stalled | infeasible,
                RESULTS.infeasible,
                RESULTS.where(failed, new.result, RESULTS.successful),
            )
            # a failed instance keeps the multipliers of its last good solve
            lam1 = jnp.where(failed, lam, jnp.maximum(0.0, lam + rho * g))
            lamN1 = jnp.where(failed, lamN, jnp.maximum(0.0, lamN + rho * gN))
            total = iters + new.stats.iterations
            done1 = ok | failed | infeasible
            return (new.u, lam1, lamN1, rho1, V, done1, res, new, count + 1, total)

        frozen = lambda _: carry
        return cond(done, frozen, iterate, None), None

    shapes = jax.eval_shape(run_inner, u_init, lam, lamN, rho)  # the carry's solution
    zero_sol = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)
    carry = (
        u_init,
        lam,
        lamN,
        rho,
        jnp.full((), jnp.inf, dtype),
        jnp.zeros((), bool),
        RESULTS.successful,
        zero_sol,
        jnp.zeros((), jnp.int32),
        jnp.zeros((), jnp.int32),
    )
    carry, _ = jax.lax.scan(outer, carry, None, length=solver.outer_iters)
    u, lam, lamN, rho, V, done, result, sol, count, iters = carry
    # the budget ended first: violated (infeasible if at the penalty cap) or, if feasible,
    # unfinished (the multipliers still moving), which an RTI budget is by design
    unfinished = ~done
    worst = violation(constraints, sol.x, sol.u)
    violated = RESULTS.where(
        rho >= solver.penalty_max, RESULTS.infeasible, RESULTS.constraints_violated
    )
    feasible = RESULTS.successful if inner.rti else RESULTS.max_steps_reached
    result = RESULTS.where(
        unfinished, RESULTS.where(worst > solver.ctol, violated, feasible), result
    )
    base_cost = problem.cost(sol.x, sol.u)
    stats = DDPStats(
        iterations=iters,
        predicted_decrease=sol.stats.predicted_decrease,
        step_norm=sol.stats.step_norm,
        regularization=sol.stats.regularization,
        cost_history=sol.stats.cost_history,
        step_history=sol.stats.step_history,
        max_violation=worst,
        outer_iterations=count,
    )
    solution = DDPSolution(u=sol.u, x=sol.x, cost=base_cost, result=result, stats=stats, K=sol.K)
    return ALSolution(solution=solution, multipliers=(lam, lamN), penalty=rho)
