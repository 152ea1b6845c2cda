"""Box-constrained Gauss-Newton DDP: a stage-structured SQP for weighted least-squares OCPs.

The problem (generic: the dynamics and the residuals are callables, nothing here knows a quadrotor)::

    min_{u_0..u_{N-1}}  sum_k  r_k(x_k, u_k)' diag(w_k) r_k(x_k, u_k)  +  r_N(x_N)' diag(w_N) r_N(x_N)
    s.t.  x_{k+1} = f(x_k, u_k, dyn_args),   x_0 given,   lo_k <= u_k <= hi_k.

Each iteration linearises ``f`` and the residuals along the current trajectory (Gauss-Newton Hessian
``J' W J``), solves the resulting box-constrained LQ subproblem by a backward Riccati sweep whose stage
QPs are solved by projected Newton (box-DDP, Tassa, Mansard & Todorov, ICRA 2014), and globalises with
a line search on the true cost along closed-loop forward rollouts (the merit function: every iterate is
dynamically feasible, so the cost is the merit). A Levenberg-Marquardt term on ``Q_uu`` grows when no
step decreases the cost. Work per iteration is O(N): Jacobians, one backward sweep, a few rollouts.

Laid out for XLA:CPU, which is slow on many tiny operations: the dynamics Jacobians are taken with
the stage axis last (all ``n + m`` tangents of all stages propagate through the integrator as wide
arrays), the residual Jacobians are one ``jacfwd`` over ``z = [x, u]``, the backward sweep works with
``F = [A B]`` (``Q_zz = q_zz + F' V_xx F``), a stage whose unconstrained Newton step is strictly
inside the box takes it with one Cholesky factorisation (``k`` and ``K`` together) and only the
others run projected Newton, and the line search tries the full step first and the shorter ones only
when it fails. These branches are ``lanes.lane_cond``: under ``vmap`` the expensive path runs only
when some lane of the batch needs it (plain ``lax.cond`` would become a select running both).

The solver follows one contract (as optimistix's solvers do): :class:`BoxDDP` holds the options and
has ``init / step / terminate / postprocess``; :class:`BoxOCP` holds the problem; :func:`solve`
drives them. Loops are fixed-length ``lax.scan``s; a converged or failed instance is frozen (the same kind of
branch, skipped once every lane is done), so solves vmap and are reverse-differentiable through
the unrolled iterations.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp

from ..options import check as check_options
from ..options import option
from ..validation import fail
from . import native
from .lanes import branch
from .riccati import SUM_FEEDBACK, backward_sweep, mm, riccati_sweep

__all__ = [
    "RESULTS",
    "LINEARIZE",
    "BoxDDP",
    "BoxOCP",
    "DDPState",
    "DDPSolution",
    "DDPStats",
    "solve",
    "rollout",
    "policy_rollout",
    "stage_jacobians",
    "riccati_sweep",
    "cost_terms",
]


class RESULTS(eqx.Enumeration):
    """Outcome of a solve (failure is a value, never an exception inside jit)."""

    successful = "converged: the predicted decrease fell below the tolerance"
    max_steps_reached = "the iteration budget ran out before convergence"
    nonfinite = "a non-finite value appeared in the cost, trajectory or step"
    line_search_failed = "no step decreased the cost even at the largest regularisation"
    constraints_violated = "the budget ran out with the inequality constraints violated"
    infeasible = "the constraints stay violated at the largest penalty (likely infeasible)"


#: Where the dynamics and cost Jacobians of an iteration are taken (``BoxDDP.linearize``):
#: ``"stages"`` all stages at once before the sweep, the stage axis last (fastest for one instance);
#: ``"sweep"`` stage by stage inside the backward sweep (the working set of a stage stays in cache:
#: faster under ``vmap`` over tens of instances or more); ``"scan"`` all stages before the sweep but
#: one stage per step of a ``lax.scan`` (for the native sweep in batches). The same numbers.
LINEARIZE = ("stages", "sweep", "scan")
#: the rule between the sweep and the linearisation, for every config that holds both
NATIVE_RICCATI_RULE = ("'native' needs linearize = 'stages' or 'scan' (with 'sweep' the "
                       "Jacobians are taken inside the jax.numpy sweep)")


class BoxDDP(eqx.Module):
    """Box-constrained Gauss-Newton DDP: options (static, no arrays) and the iteration.

    max_iters: iteration budget (the scan length). rtol/atol: stop when the predicted decrease of the
    quadratic model at the full step is below ``rtol * cost + atol``. boxqp_iters: projected-Newton
    iterations per stage QP. mu_init/mu_min/mu_max/mu_factor: Levenberg-Marquardt regularisation of
    ``Q_uu``. steps: line-search step sizes (the full step first, the others in parallel). armijo:
    sufficient-decrease fraction. rti: real-time-iteration semantics: after ``max_iters`` iterations
    the result is ``successful`` unless something failed (the budget is the point, not a failure).
    linearize: one of :data:`LINEARIZE`. batch_branches: under ``vmap``, skip a branch's general
    path when every lane takes the cheap one (``lanes.lane_cond``: the full step accepted, a stage QP
    unconstrained, a solve already finished); ``False`` gives plain ``lax.cond``, which ``vmap``
    turns into running both paths. riccati: ``"jax"`` or ``"native"`` (the C++ kernel of
    ``native``; not with ``linearize="sweep"``; derivatives through the ``jax.numpy`` sweep).
    riccati_blocks: under ``vmap``, the native sweep takes blocks of lanes at once (lanes
    innermost; ``native.riccati_sweep(blocks=...)``): bit-identical lane by lane, a speed option.

    The contract: ``init(problem, u_init) -> DDPState``; ``step(problem, state) -> (DDPState,
    (cost, step_norm))`` one iteration; ``terminate(problem, state) -> (done, RESULTS)``;
    ``postprocess(problem, state, history) -> DDPSolution``. :func:`solve` runs them.
    """

    max_iters: int = option(50, "iteration budget (the scan's length)", low=1)
    rtol: float = option(1e-10, "relative predicted-decrease tolerance", low=0.0, low_open=True)
    atol: float = option(1e-14, "absolute predicted-decrease tolerance", low=0.0)
    boxqp_iters: int = option(6, "projected-Newton iterations per stage QP", low=1)
    mu_init: float = option(1e-6, "initial Levenberg-Marquardt regularisation of the sweep",
                            low=0.0)
    mu_min: float = option(1e-9, "smallest regularisation", low=0.0)
    mu_max: float = option(1e6, "largest regularisation", low=0.0)
    mu_factor: float = option(10.0, "regularisation growth after a failed sweep", low=1.0,
                              low_open=True)
    steps: tuple = option((1.0, 0.5, 0.25, 0.1, 0.03, 0.01), "line-search step sizes, the full "
                          "step first", low=0.0, high=1.0, low_open=True)
    armijo: float = option(1e-4, "sufficient-decrease fraction of the line search", low=0.0,
                           high=1.0, low_open=True, high_open=True)
    rti: bool = option(False, "real-time-iteration semantics (the budget is the point)")
    linearize: str = option("stages", "where the Jacobians are taken", choices=LINEARIZE)
    batch_branches: bool = option(True, "under vmap, run a branch's expensive path only when "
                                  "some lane needs it")
    riccati: str = option("jax", "the backward sweep: 'jax' or 'native' (the C++ kernel)",
                          choices=("jax", "native"))
    riccati_blocks: bool = option(False, "under vmap, the native sweep takes blocks of 8 "
                                  "(float64) / 16 (float32) lanes, lanes innermost; "
                                  "bit-identical per lane")

    def __check_init__(self):
        check_options(self)
        # the rules between options
        if self.riccati == "native" and self.linearize == "sweep":
            fail("BoxDDP", "riccati", self.riccati, NATIVE_RICCATI_RULE)
        if not self.mu_min <= self.mu_max:
            fail("BoxDDP", "mu_max", self.mu_max, f"mu_max >= mu_min = {self.mu_min}")

    # -- the contract ----------------------------------------------------------------------------

    def init(self, problem: BoxOCP, u_init) -> DDPState:
        """The state before the first iteration: ``u_init`` clipped to the box and rolled out."""
        N, m = u_init.shape
        n = problem.x0.shape[0]
        dtype = u_init.dtype
        lower, upper = problem.box(N, m, dtype)
        u0 = jnp.clip(u_init, lower, upper)
        if problem.policy_rollout is None:
            x_init = rollout(problem.dynamics, problem.x0, u0, problem.dyn_args)
        else:
            zero = jnp.zeros((), dtype)
            x_init, _ = problem.policy_rollout(
                jnp.broadcast_to(problem.x0, (N + 1, n)),
                u0,
                jnp.zeros_like(u0),
                jnp.zeros((N, m, n), dtype),
                lower,
                upper,
                zero,
                problem.dyn_args,
            )
        cost0 = problem.cost(x_init, u0)
        finite0 = jnp.isfinite(cost0)
        return DDPState(
            u=u0,
            x=x_init,
            cost=cost0,
            mu=jnp.asarray(self.mu_init, dtype),
            done=~finite0,
            result=RESULTS.where(finite0, RESULTS.successful, RESULTS.nonfinite),
            iters=jnp.zeros((), jnp.int32),
            pred=jnp.full((), jnp.inf, dtype),
            step_norm=jnp.zeros((), dtype),
            K=jnp.zeros((N, m, n), dtype),
        )

    def step(self, problem: BoxOCP, state: DDPState) -> tuple[DDPState, tuple]:
        """One Gauss-Newton iteration: linearise, sweep backward, line-search forward (the
        problem's own ``fused_step`` when it has one: the same iteration, one kernel)."""
        if problem.fused_step is not None:
            return _fused_step(self, problem, state)
        return self.unfused_step(problem, state)

    def unfused_step(self, problem: BoxOCP, state: DDPState) -> tuple[DDPState, tuple]:
        """:meth:`step` from its parts (the reference of a problem's ``fused_step``)."""
        c = state
        dtype = c.u.dtype
        N, m = c.u.shape
        lower, upper = problem.box(N, m, dtype)
        cond = branch(self.batch_branches)
        steps = jnp.asarray(self.steps, dtype)
        lin = c.x if self.linearize == "sweep" else _linearize(problem, self, c.x, c.u)
        ks, Ks, dv1, dv2 = _backward(problem, self, lin, c.u, c.mu, lower, upper)
        pred = -(dv1 + dv2)  # predicted decrease of the quadratic model at alpha = 1 (>= 0)
        # the tolerance cannot go below what the precision resolves (float32: ~1e-5 relative)
        rtol = jnp.maximum(self.rtol, 100.0 * jnp.finfo(dtype).eps)
        converged = pred <= rtol * jnp.abs(c.cost) + self.atol

        def forward(alpha):
            xn, un = problem.run_policy(c.x, c.u, ks, Ks, lower, upper, alpha)
            return xn, un, problem.cost(xn, un)

        def line_search(_):
            """First accepted step of ``steps`` (ddp's rule), the full step tried alone first."""

            def accept(cost, alpha):
                expected = -(alpha * dv1 + alpha**2 * dv2)
                return jnp.isfinite(cost) & (c.cost - cost >= self.armijo * expected)

            x1, u1, cost1 = forward(steps[0])
            ok1 = accept(cost1, steps[0])
            if len(self.steps) == 1:
                return ok1, jnp.zeros((), jnp.int32), x1, u1, cost1

            def rest(_):
                xs_a, us_a, costs = jax.vmap(forward)(steps[1:])
                ok = accept(costs, steps[1:])
                i = jnp.argmax(ok)
                return jnp.any(ok), (i + 1).astype(jnp.int32), xs_a[i], us_a[i], costs[i]

            def first(_):
                return ok1, jnp.zeros((), jnp.int32), x1, u1, cost1

            return cond(ok1, first, rest, None)

        # a converged iterate takes no step: skip the rollouts (every lane converged under vmap)
        any_ok, idx, x_a, u_a, cost_a = cond(
            converged,
            lambda _: (jnp.ones((), bool), jnp.zeros((), jnp.int32), c.x, c.u, c.cost),
            line_search,
            None,
        )
        take = any_ok & ~converged
        new_cost = jnp.where(take, cost_a, c.cost)
        step_norm = jnp.where(take, steps[idx] * jnp.max(jnp.abs(ks)), 0.0)
        mu = jnp.where(
            any_ok,
            jnp.maximum(c.mu / self.mu_factor, self.mu_min),
            jnp.minimum(c.mu * self.mu_factor, self.mu_max),
        )
        finite = jnp.isfinite(pred) & jnp.all(jnp.isfinite(ks)) & jnp.all(jnp.isfinite(Ks))
        # no step decreases the cost although the model predicts a decrease at round-off level
        stalled = ~any_ok & (pred <= 1e3 * jnp.finfo(dtype).eps * jnp.abs(c.cost))
        converged = converged | stalled
        ls_dead = ~any_ok & ~converged & (c.mu >= self.mu_max)
        result = RESULTS.where(
            ~finite,
            RESULTS.nonfinite,
            RESULTS.where(ls_dead, RESULTS.line_search_failed, RESULTS.successful),
        )
        new = DDPState(
            u=jnp.where(take, u_a, c.u),
            x=jnp.where(take, x_a, c.x),
            cost=new_cost,
            mu=mu,
            done=~finite | converged | ls_dead,
            result=result,
            iters=c.iters + jnp.where(converged, 0, 1),
            pred=pred,
            step_norm=step_norm,
            K=jnp.where(finite, Ks, c.K),
        )
        return new, (new_cost, step_norm)

    def terminate(self, problem: BoxOCP, state: DDPState):
        """``(done, result)``: converged, failed (``state.result``) or still iterating."""
        return state.done, state.result

    def postprocess(self, problem: BoxOCP, state: DDPState, history) -> DDPSolution:
        """The solution; an unfinished solve reports ``max_steps_reached`` (except under ``rti``)."""
        result = state.result
        if not self.rti:
            result = RESULTS.where(state.done, result, RESULTS.max_steps_reached)
        cost_hist, step_hist = history
        stats = DDPStats(
            iterations=state.iters,
            predicted_decrease=state.pred,
            step_norm=state.step_norm,
            regularization=state.mu,
            cost_history=cost_hist,
            step_history=step_hist,
        )
        return DDPSolution(
            u=state.u, x=state.x, cost=state.cost, result=result, stats=stats, K=state.K
        )


class BoxOCP(eqx.Module):
    """A box-constrained least-squares OCP (the problem of the module docstring).

    ``dynamics(x, u, dyn_args) -> x_next``; ``residual(x, u, stage_arg) -> (r, w)`` and
    ``terminal_residual(x, terminal_args) -> (r, w)`` give residuals and their (non-negative)
    weights; ``stage_args`` has a leading stage axis; ``lower``/``upper`` broadcast to (N, m).

    Optional replacements, each bound to return what its reference returns:
    ``dynamics_jacobian(x, u, dyn_args) -> (f_x, f_u)`` (reference ``jax.jacfwd(dynamics, argnums=(0,
    1))``: a model that knows some of its derivatives, e.g. constant columns, skips those tangents);
    ``cost_derivatives(x, u, stage_arg) -> (l_z, l_zz)`` (reference: the Gauss-Newton gradient and
    Hessian ``(R' W r, R' W R)`` of a stage, ``R`` the residual's Jacobian over ``z = [x, u]``);
    for a model with its own (e.g. compiled) kernels ``stage_jacobians(xs (N, n), us, dyn_args) ->
    F (N, n, n + m)`` (reference :func:`stage_jacobians`; unless ``linearize="sweep"``) and
    ``policy_rollout(xs, us, ks, Ks, lower, upper, alpha, dyn_args) -> (xs, us)`` (reference
    :func:`policy_rollout`; every rollout of the solve, the first one with ``ks = Ks = 0``);
    ``fused_step(solver, problem, state) -> (DDPState, (cost, step_norm))``, one whole iteration
    (reference :meth:`BoxDDP.unfused_step`, which also gives its derivatives).
    """

    dynamics: Callable = eqx.field(static=True)
    residual: Callable = eqx.field(static=True)
    terminal_residual: Callable = eqx.field(static=True)
    x0: jax.Array
    lower: jax.Array
    upper: jax.Array
    dyn_args: Any
    stage_args: Any
    terminal_args: Any
    dynamics_jacobian: Callable | None = eqx.field(static=True, default=None)
    cost_derivatives: Callable | None = eqx.field(static=True, default=None)
    stage_jacobians: Callable | None = eqx.field(static=True, default=None)
    policy_rollout: Callable | None = eqx.field(static=True, default=None)
    fused_step: Callable | None = eqx.field(static=True, default=None)

    def box(self, N, m, dtype):
        return (
            jnp.broadcast_to(self.lower, (N, m)).astype(dtype),
            jnp.broadcast_to(self.upper, (N, m)).astype(dtype),
        )

    def cost(self, xs, us):
        return _total_cost(
            self.residual, self.terminal_residual, xs, us, self.stage_args, self.terminal_args
        )

    def run_policy(self, xs, us, ks, Ks, lower, upper, alpha):
        if self.policy_rollout is not None:
            return self.policy_rollout(xs, us, ks, Ks, lower, upper, alpha, self.dyn_args)
        return policy_rollout(self.dynamics, xs, us, ks, Ks, lower, upper, alpha, self.dyn_args)


class DDPStats(eqx.Module):
    """Fixed-shape diagnostics. Histories have length ``max_iters``, padded with NaN after a stop.
    ``max_violation`` (the largest ``max(g, 0)`` of the inequality constraints on the returned
    trajectory) and ``outer_iterations`` (multiplier updates) are set by
    :func:`quadjax.mpc.solve_constrained` and ``None`` for a problem without constraints."""

    iterations: jax.Array
    predicted_decrease: jax.Array
    step_norm: jax.Array
    regularization: jax.Array
    cost_history: jax.Array
    step_history: jax.Array
    max_violation: Any = None
    outer_iterations: Any = None


class DDPState(eqx.Module):
    """The iteration's state: the iterate ``(u, x, cost)``, the regularisation ``mu``, ``done``,
    ``result`` (``RESULTS``: ``successful`` while no failure happened), the iteration count, the
    last predicted decrease and step size, and the last feedback gains ``K``."""

    u: jax.Array
    x: jax.Array
    cost: jax.Array
    mu: jax.Array
    done: jax.Array
    result: RESULTS
    iters: jax.Array
    pred: jax.Array
    step_norm: jax.Array
    K: jax.Array


class DDPSolution(eqx.Module):
    """``u`` (N, m), ``x`` (N + 1, n), ``cost`` (scalar), ``result`` (RESULTS), ``stats``, plus the
    final feedback gains ``K`` (N, m, n) of the local LQ controller (useful for warm starts)."""

    u: jax.Array
    x: jax.Array
    cost: jax.Array
    result: RESULTS
    stats: DDPStats
    K: jax.Array


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def _fused_step(solver: BoxDDP, problem: BoxOCP, state: DDPState):
    return problem.fused_step(solver, problem, state)


@_fused_step.defjvp
def _fused_step_jvp(solver, primals, tangents):
    # the derivative of the unfused iteration; the primal from the kernel (see native._sweep_jvp)
    _, t_out = jax.jvp(solver.unfused_step, primals, tangents)
    return _fused_step(solver, *primals), t_out


def rollout(dynamics, x0, us, dyn_args):
    """States (N + 1, n) of ``x_{k+1} = dynamics(x_k, u_k, dyn_args)``."""

    def body(x, u):
        xn = dynamics(x, u, dyn_args)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, us)
    return jnp.concatenate([x0[None], xs])


def policy_rollout(dynamics, xs, us, ks, Ks, lower, upper, alpha, dyn_args):
    """The forward pass: ``x_0 = xs_0``, ``u_k = clip(us_k + alpha ks_k + Ks_k (x_k - xs_k), lower_k,
    upper_k)``, ``x_{k+1} = dynamics(x_k, u_k, dyn_args)``. Returns the new ``(xs (N + 1, n), us (N, m))``
    (the reference for a model's own ``policy_rollout`` of :class:`BoxOCP`)."""

    def body(x, inp):
        xb, ub, k, K, lo, hi = inp
        u = jnp.clip(ub + alpha * k + mm(K, x - xb, SUM_FEEDBACK), lo, hi)
        xn = dynamics(x, u, dyn_args)
        return xn, (xn, u)

    _, (xn, un) = jax.lax.scan(
        body, xs[0], (xs[:-1], us, ks, Ks, lower, upper), unroll=_UNROLL_FORWARD
    )
    return jnp.concatenate([xs[:1], xn]), un


def stage_jacobians(dynamics_jacobian, xs, us, dyn_args):
    """``F`` (N, n, n + m): ``[f_x f_u]`` of every stage of ``xs`` (N, n), ``us`` (N, m), where
    ``dynamics_jacobian(x, u, dyn_args) -> (f_x, f_u)``; the stages are the last axis of every
    intermediate (wide arrays for XLA:CPU). The reference for a model's own ``stage_jacobians``."""
    fx, fu = jax.vmap(dynamics_jacobian, in_axes=(1, 1, None), out_axes=-1)(xs.T, us.T, dyn_args)
    return jnp.moveaxis(jnp.concatenate([fx, fu], axis=1), -1, 0)


def _total_cost(residual, terminal_residual, xs, us, stage_args, terminal_args):
    r, w = jax.vmap(residual)(xs[:-1], us, stage_args)
    rN, wN = terminal_residual(xs[-1], terminal_args)
    return jnp.sum(w * r * r) + jnp.sum(wN * rN * rN)


#: ``lax.scan`` unroll factor of the forward rollouts (tuned on XLA:CPU; the backward sweep's is
#: ``riccati.UNROLL_BACKWARD``).
_UNROLL_FORWARD = 1


def _residual_jacobian(residual, x, u, arg):
    """``(R, W r, w)`` of one stage: the residual Jacobian over ``z = [x, u]`` and the weights."""
    n = x.shape[0]
    z = jnp.concatenate([x, u])
    R = jax.jacfwd(lambda z_: residual(z_[:n], z_[n:], arg)[0])(z)
    r, w = residual(x, u, arg)
    return R, w * r, w


def cost_terms(problem: BoxOCP, x, u, arg):
    """Gauss-Newton gradient and Hessian ``(R' W r, R' W R)`` of one stage (the problem's own
    ``cost_derivatives`` when it has them)."""
    if problem.cost_derivatives is not None:
        return problem.cost_derivatives(x, u, arg)
    R, wr, w = _residual_jacobian(problem.residual, x, u, arg)
    return R.T @ wr, R.T @ (w[:, None] * R)


def _terminal_terms(problem: BoxOCP, xN):
    rN, wN = problem.terminal_residual(xN, problem.terminal_args)
    RN = jax.jacfwd(lambda x_: problem.terminal_residual(x_, problem.terminal_args)[0])(xN)
    return RN.T @ (wN * rN), RN.T @ (wN[:, None] * RN)


def _dyn_jac(problem: BoxOCP):
    return problem.dynamics_jacobian or jax.jacfwd(problem.dynamics, argnums=(0, 1))


def _stage_linearization(problem: BoxOCP, x, u, arg):  # one stage, inside the sweep
    fx, fu = _dyn_jac(problem)(x, u, problem.dyn_args)
    return (jnp.concatenate([fx, fu], axis=1), *cost_terms(problem, x, u, arg))


def _linearize(problem: BoxOCP, solver: BoxDDP, xs, us):
    """``(F, l_z, l_zz, V_x(N), V_xx(N))`` of every stage, before the sweep."""
    if solver.linearize == "scan" and problem.stage_jacobians is None:
        # one stage per step; under vmap a step covers all lanes
        step = lambda _, inp: (None, _stage_linearization(problem, *inp))
        _, (F, lz, lzz) = jax.lax.scan(step, None, (xs[:-1], us, problem.stage_args))
        return (F, lz, lzz, *_terminal_terms(problem, xs[-1]))
    if problem.stage_jacobians is not None:
        F = problem.stage_jacobians(xs[:-1], us, problem.dyn_args)
    else:  # stage axis last: every intermediate of the integrator is a wide (.., N) array
        F = stage_jacobians(_dyn_jac(problem), xs[:-1], us, problem.dyn_args)  # (N, n, n + m)
    if problem.cost_derivatives is not None:
        lz, lzz = jax.vmap(problem.cost_derivatives)(xs[:-1], us, problem.stage_args)
    else:
        R, wr, w = jax.vmap(lambda x, u, a: _residual_jacobian(problem.residual, x, u, a))(
            xs[:-1], us, problem.stage_args
        )
        lz = jnp.einsum("kpz,kp->kz", R, wr)
        lzz = jnp.einsum("kpz,kpy->kzy", R, w[:, :, None] * R)
    return (F, lz, lzz, *_terminal_terms(problem, xs[-1]))


def _backward(problem: BoxOCP, solver: BoxDDP, lin, us, mu, lower, upper):
    """The backward Riccati sweep of an iteration: ``(ks, Ks, dv1, dv2)``."""
    if solver.linearize != "sweep":
        F, lz, lzz, VxN, VxxN = lin
        args = (F, lz, lzz, us, lower, upper, VxN, VxxN, mu, solver.boxqp_iters)
        if solver.riccati == "native":
            return native.riccati_sweep(*args, solver.batch_branches, solver.riccati_blocks)
        return riccati_sweep(*args, solver.batch_branches)
    xs = lin
    VxN, VxxN = _terminal_terms(problem, xs[-1])

    def stage(inp):
        xk, argk, u, lo, hi = inp
        Fk, qz, qzz = _stage_linearization(problem, xk, u, argk)
        return Fk, qz, qzz, u, lo, hi

    return backward_sweep(
        stage,
        (xs[:-1], problem.stage_args, us, lower, upper),
        VxN,
        VxxN,
        mu,
        solver.boxqp_iters,
        solver.batch_branches,
    )


#: iterations per block of :func:`solve`'s loop: a finished instance skips whole blocks
_BLOCK = 16


def solve(problem: BoxOCP, solver: BoxDDP = BoxDDP(), u_init=None) -> DDPSolution:
    """Solve ``problem`` from ``u_init`` (N, m) with ``solver``: ``init``, then ``step`` until
    ``terminate``, then ``postprocess``. Failure is a ``RESULTS`` value, never an exception inside
    ``jit``.

    The loop has the fixed length ``solver.max_iters`` (so it vmaps and differentiates in both
    modes through the unrolled iterations): a finished instance is frozen. The iterations run in
    blocks of ``_BLOCK`` inside an outer ``lax.scan`` whose blocks are skipped whole once the
    instance (every lane, under ``vmap``) is done, so a generous budget costs a few skipped blocks,
    not one frozen iteration per unused step. The same iterations as one flat scan, to the bit.
    """
    cond = branch(solver.batch_branches)
    state = solver.init(problem, u_init)
    dtype = state.u.dtype

    def nans(shape=()):
        nan = jnp.full(shape, jnp.nan, dtype)
        return nan, nan

    def one(state, _):
        done, _ = solver.terminate(problem, state)
        return cond(done, lambda s: (s, nans()), lambda s: solver.step(problem, s), state)

    def block(state, _):
        done, _ = solver.terminate(problem, state)
        run = lambda s: jax.lax.scan(one, s, None, length=_BLOCK)
        return cond(done, lambda s: (s, nans((_BLOCK,))), run, state)

    full, rest = divmod(solver.max_iters, _BLOCK)
    histories = []
    if full > 1:
        state, h = jax.lax.scan(block, state, None, length=full)
        histories.append(jax.tree.map(lambda a: a.reshape(full * _BLOCK), h))
    else:
        rest += full * _BLOCK
    if rest:
        state, h = jax.lax.scan(one, state, None, length=rest)
        histories.append(h)
    history = jax.tree.map(lambda *a: jnp.concatenate(a), *histories)
    return solver.postprocess(problem, state, history)
