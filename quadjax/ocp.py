"""The thesis' NMPC optimal control problem (4.2.1, 5.1.1-5.1.3) as an instance of the generic solver.

    min_u  sum_{k<N} e_k' diag(q) e_k + (u_k - u_ref)' diag(r) (u_k - u_ref)  +  e_N' diag(q_N) e_N
    s.t.   x_{k+1} = rk4_step(x_k, u_k, params, ts),  x_0 given,  t_min <= u_k <= t_max,

with ``e = [p - p_ref, 1_q - q' o q_ref, v - v_ref, omega - omega_ref]`` (4.2.2-4.2.8). The thesis'
``u' R u`` is ``u_ref = 0`` (the default here); the closed-loop controller penalises the deviation from
hover instead (see docs/model_notes.md). The altitude bound ``p_z > 0`` (4.2.9) is not imposed:
every reference used here sits above the surface and the closed loop detects contact itself.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .constraints import ConstraintArgs, at_nodes
from .constraints import check as check_constraints
from .dynamics import LAYOUT, STATE_DIM
from .model import QuadrotorModel, native_kernels
from .mpc import (
    RESULTS,
    AugmentedLagrangian,
    BoxDDP,
    BoxOCP,
    Constraints,
    DDPState,
    native,
    solve,
    solve_constrained,
)
from .mpc.constrained import constraint_values as constrained_values
from .mpc.ddp import NATIVE_RICCATI_RULE
from .options import check as check_options
from .options import option, option_like
from .params import QuadParams, hover_thrust
from .rotations import identity_deviation
from .validation import TS_RULE, check_float_dtype, check_shape, concrete, fail

__all__ = [
    "CostWeights",
    "SolverConfig",
    "OCPSolution",
    "solve_ocp",
    "state_error",
    "constraint_problem",
    "zero_multipliers",
    "solve_core",
    "ocp_cost",
    "shift_guess",
    "hover_guess",
    "RESULTS",
]


class CostWeights(eqx.Module):
    """Diagonal cost weights (arrays; vmap and differentiate them).

    q (13,): stage weights on ``e`` ordered ``[p(3), q(4), v(3), omega(3)]`` (Table 5.2's ``c_p, c_q,
    c_v, c_omega``). r (4,): input weights (N^-2). q_terminal (13,): terminal weights. u_ref (4,): the
    thrust the input cost is measured from (zeros = the thesis' ``u' R u``).
    """

    q: jax.Array
    r: jax.Array
    q_terminal: jax.Array
    u_ref: jax.Array

    def __init__(self, q, r, q_terminal, u_ref=None):
        self.q = jnp.asarray(q)
        self.r = jnp.asarray(r)
        self.q_terminal = jnp.asarray(q_terminal)
        self.u_ref = jnp.zeros_like(self.r) if u_ref is None else jnp.asarray(u_ref)


class SolverConfig(eqx.Module):
    """Static NMPC solver settings.

    horizon: N (shooting intervals). max_iters: SQP (Gauss-Newton) iteration budget in ``"converge"``
    mode (the default covers random tilted, spinning starts; see docs/performance.md); an
    exhausted budget is reported as ``RESULTS.max_steps_reached``.
    mode: ``"converge"`` (iterate to ``rtol``) or ``"rti"`` (exactly ``rti_iters`` iterations, the
    real-time-iteration scheme for warm-started closed loops). rtol: relative predicted-decrease
    tolerance. boxqp_iters: projected-Newton iterations per stage QP. linearize: where the dynamics
    and cost Jacobians are taken: ``"stages"`` (all stages at once; fastest for a single solve),
    ``"scan"`` (one stage per step of a ``lax.scan`` before the sweep; a model's own stage
    Jacobian kernel, where it has one, still takes all stages at once), ``"sweep"`` (stage by
    stage inside the backward Riccati sweep; faster under ``vmap`` over ~16 instances or more,
    where the all-at-once arrays fall out of cache) or ``"auto"`` (decided by :meth:`resolve`
    from the batch size). batch_branches: under
    ``vmap``, run a branch's expensive path only when some lane needs it (a rejected full step, a
    stage QP with an active bound, an unfinished solve); ``False`` runs every path for every lane,
    as ``vmap`` of ``lax.cond`` does (slower in batches; see docs/performance.md). riccati: how the backward Riccati sweep runs: ``"native"`` (the compiled C++ kernel of
    ``quadjax.mpc.native``; needs ``linearize="stages"`` or ``"scan"`` and the CPU), ``"jax"`` (``jax.numpy``,
    any backend) or ``"auto"`` (native when ``linearize="stages"``, the default backend is the CPU
    and the kernel builds; else jax). The same numbers to round-off; derivatives always go through
    the ``jax.numpy`` sweep. riccati_blocks: under ``vmap`` the native sweep runs blocks of 8
    lanes (16 in float32) at once, lanes innermost; bit-identical lane by lane to ``False`` (one
    lane at a time), so only a speed option, off by default (neutral on an Intel Xeon, 1.44x the
    CPU time of one lane at a time on an AMD EPYC: docs/performance.md). iteration: ``"fused"``
    runs each Gauss-Newton iteration as one native kernel (``quadjax/ocp_step.h``: the model's
    native kernels, stock or generated, the native sweep, no constraints), ``"split"`` from its
    parts (the native
    Jacobian, sweep and rollout kernels with XLA operations between them), ``"auto"`` fused
    when it can be. The same trajectories (the cost differs in its last digits: the order of its
    sums); derivatives through the split iteration. structured_cost: form the stage cost's Gauss-Newton
    gradient and Hessian from the residual's structure (identity but for the 4 x 4 attitude
    block) instead of the generic ``R' W R`` over the 17 x 17 residual Jacobian. Same matrices.
    integrator: how the
    model's RK4 rollouts and step Jacobians run: ``"native"`` (the compiled kernels of
    ``quadjax.native_model`` for the stock model, generated by ``quadjax.generated_model`` for any
    other, CPU; with ``linearize="sweep"`` only the rollouts), ``"jax"`` or ``"auto"`` (native
    when the default backend is the CPU, the model's kernels lower, build and pass their
    check). Same numbers to round-off; derivatives always go through the JAX model. Which
    Jacobian columns are skipped is the model's declaration (``QuadrotorModel.ignored_states``),
    not a solver option.

    The inequality constraints (``solve_ocp(..., constraints=...)``; none by default, and then
    none of these options is read) are met by an augmented Lagrangian around this solver
    (:class:`quadjax.mpc.AugmentedLagrangian`): al_iters multiplier updates in ``"converge"`` mode
    (al_rti_iters per call in ``"rti"`` mode, 1 by default; a call stops early once the rows are
    met, each update one more real-time iteration), the penalty starting at al_penalty and growing by
    al_penalty_factor (to al_penalty_max) when the feasibility / complementarity measure did not
    fall below al_decrease times its last value; constraint_tol is that measure's tolerance (in
    the constraints' units). In a closed loop of real-time iterations the penalty stays at
    al_rti_penalty (the multipliers, carried from step to step, do the converging; a small
    penalty lets the tilt of a landing overshoot its limit, docs/model_notes.md).

    ``"auto"`` choices are decided by :meth:`resolve`, which ``solve_ocp``, ``simulate`` and
    ``simulate_batch`` call before tracing; a config still ``"auto"`` inside a user's own ``jit``
    is resolved at trace time.
    """

    horizon: int = option(100, "NMPC horizon N (shooting intervals)", low=1)
    max_iters: int = option_like(BoxDDP, "max_iters", 250,
                                 "Gauss-Newton iteration budget in 'converge' mode")
    mode: str = option("converge", "'converge' (iterate to rtol) or 'rti' (rti_iters iterations)",
                       choices=("converge", "rti"))
    rti_iters: int = option_like(BoxDDP, "max_iters", 1,
                                 "Gauss-Newton iterations per call in 'rti' mode")
    rtol: float = option_like(BoxDDP, "rtol", doc="relative predicted-decrease tolerance of "
                              "'converge' mode")
    boxqp_iters: int = option_like(BoxDDP, "boxqp_iters")
    mu_init: float = option_like(BoxDDP, "mu_init")
    linearize: str = option("stages", "where the Jacobians are taken: 'stages', 'sweep', 'scan' "
                            "or 'auto' (decided by resolve, from the batch size in a batch)",
                            choices=("stages", "sweep", "scan", "auto"))
    batch_branches: bool = option_like(BoxDDP, "batch_branches")
    riccati: str = option("auto", "the backward sweep: 'native' (C++ kernel), 'jax' or 'auto'",
                          choices=("auto", "native", "jax"))
    riccati_blocks: bool = option_like(BoxDDP, "riccati_blocks")
    structured_cost: bool = option(True, "the stage cost's Gauss-Newton terms from the residual's "
                                   "structure")
    integrator: str = option("auto", "the RK4 rollouts and Jacobians: 'native', 'jax' or 'auto'",
                             choices=("auto", "native", "jax"))
    iteration: str = option("auto", "one Gauss-Newton iteration as one native kernel ('fused': "
                            "the stock model with native kernels, no constraints), as its parts "
                            "('split') or 'auto' (fused when it can be)",
                            choices=("auto", "fused", "split"))
    al_iters: int = option_like(AugmentedLagrangian, "outer_iters", doc="multiplier updates of a "
                                "constrained solve in 'converge' mode")
    al_penalty: float = option_like(AugmentedLagrangian, "penalty_init")
    al_rti_iters: int = option_like(AugmentedLagrangian, "outer_iters", 1, "multiplier updates "
                                    "per call in 'rti' mode (each one more real-time iteration; "
                                    "stops once the rows are met)")
    al_rti_penalty: float = option_like(AugmentedLagrangian, "penalty_init", 1e6,
                                        "the penalty of a constrained real-time iteration")
    al_penalty_factor: float = option_like(AugmentedLagrangian, "penalty_factor")
    al_penalty_max: float = option_like(AugmentedLagrangian, "penalty_max")
    al_decrease: float = option_like(AugmentedLagrangian, "decrease")
    constraint_tol: float = option_like(AugmentedLagrangian, "ctol")

    def __check_init__(self):
        check_options(self)
        for name in ("al_penalty", "al_rti_penalty"):  # the augmented Lagrangian's start
            if not getattr(self, name) <= self.al_penalty_max:
                fail("SolverConfig", name, getattr(self, name),
                     f"{name} <= al_penalty_max = {self.al_penalty_max}")
        if self.riccati == "native" and self.linearize == "sweep":
            fail("SolverConfig", "riccati", self.riccati, NATIVE_RICCATI_RULE)

    def resolve(self, model: QuadrotorModel | None = None, dtype=None,
                batch: int | None = None) -> SolverConfig:
        """This config with every ``"auto"`` decided, in this one place: ``riccati`` and
        ``integrator`` (``"native"`` or ``"jax"``) for ``model`` (default: the stock model) and
        ``dtype``, and ``linearize`` (``"stages"``; in a vmapped batch of ``batch`` instances,
        ``"sweep"`` from :data:`SWEEP_BATCH` instances on when the native kernels are unavailable).
        Call outside ``jit``: it may build the kernels and check them
        (:func:`quadjax.model.native_kernels`)."""
        return _resolve(self, model, dtype, batch)

    def _decide(self, model: QuadrotorModel, dtype, batch) -> SolverConfig:
        cpu = jax.default_backend() == "cpu"
        config = self
        if self.linearize == "auto":
            lin = "stages"
            if batch is not None and batch >= SWEEP_BATCH and self.riccati != "native":
                # "sweep" is faster in large batches without the kernels (its Jacobians are taken
                # inside the jax.numpy Riccati sweep); with the native rollouts "stages" is
                probe = dataclasses.replace(self, linearize="stages")._decide(model, dtype, None)
                lin = "sweep" if probe.integrator != "native" else "stages"
            config = dataclasses.replace(self, linearize=lin)
        riccati = config.riccati
        if config.linearize == "sweep":
            riccati = "jax"  # the Jacobians are taken inside the jax.numpy sweep
        elif riccati == "auto":
            riccati = "native" if cpu and native.available() else "jax"
        elif riccati == "native":
            reason = native.unavailable_reason()
            if reason is not None:
                raise RuntimeError(f"SolverConfig(riccati='native'): {reason}")
        integrator = config.integrator
        kernels = None
        if integrator != "jax":
            kernels = native_kernels(model, dtype) if (cpu or integrator == "native") else None
            if integrator == "native" and kernels is None:
                raise RuntimeError(
                    f"SolverConfig(integrator='native'): {type(model).__name__} has no usable "
                    "native kernels (the stock model's, or generated from a model whose step "
                    "lowers to C++; they need the CPU and a C++ compiler)"
                )
            integrator = "native" if kernels is not None else "jax"
        iteration = config.iteration
        if iteration != "split":
            fusable = (
                integrator == "native"
                and riccati == "native"
                and getattr(kernels, "ocp_step", None) is not None
                and config.linearize != "sweep"
            )
            if iteration == "fused" and not fusable:
                raise RuntimeError(
                    f"SolverConfig(iteration='fused'): {type(model).__name__} with riccati = "
                    f"{riccati!r}, integrator = {integrator!r} has no fused iteration (it needs "
                    "the model's native kernels, stock or generated, and the native sweep)"
                )
            iteration = "fused" if fusable else "split"
        new = (riccati, integrator, iteration)
        if new == (config.riccati, config.integrator, config.iteration):
            return config
        return dataclasses.replace(config, riccati=riccati, integrator=integrator,
                                   iteration=iteration)

    def solver(self) -> BoxDDP:
        """The generic solver with these options (kernel choices resolved)."""
        rti = self.mode == "rti"
        linearize = "stages" if self.linearize == "auto" else self.linearize
        return BoxDDP(
            max_iters=self.rti_iters if rti else self.max_iters,
            rtol=self.rtol,
            boxqp_iters=self.boxqp_iters,
            mu_init=self.mu_init,
            rti=rti,
            linearize=linearize,
            batch_branches=self.batch_branches,
            riccati=self.resolve().riccati if self.riccati == "auto" else self.riccati,
            riccati_blocks=self.riccati_blocks,
        )

    def al_solver(self) -> AugmentedLagrangian:
        """The augmented-Lagrangian solver of constrained problems around :meth:`solver`."""
        return AugmentedLagrangian(
            inner=self.solver(),
            outer_iters=self.al_rti_iters if self.mode == "rti" else self.al_iters,
            penalty_init=self.al_penalty,
            # a real-time iteration's penalty stays where the loop put it (al_rti_penalty): its
            # multipliers, carried from call to call, do the converging
            penalty_factor=1.0 if self.mode == "rti" else self.al_penalty_factor,
            penalty_max=self.al_penalty_max,
            decrease=self.al_decrease,
            ctol=self.constraint_tol,
        )


_STOCK = QuadrotorModel()
_RESOLVED: dict = {}
_RESOLVED_BY_VALUE: dict = {}


#: batch size from which ``linearize="auto"`` takes ``"sweep"`` without the native kernels (measured
#: on 2 CPU cores: per-instance RTI time is equal near B = 16, "sweep" is 1.26x faster at B = 256)
SWEEP_BATCH = 16


def _resolve(config: SolverConfig, model: QuadrotorModel | None, dtype, batch=None) -> SolverConfig:
    """``config.resolve(model, dtype, batch)``, cached per (config, model class, dtype, batch): the
    kernel choice depends on the class only (a plain function: a method lookup on a Module costs a
    wrapper)."""
    model = _STOCK if model is None else model
    if config.linearize != "auto" or (batch is not None and batch < SWEEP_BATCH):
        batch = None  # the batch decides nothing else
    # keyed by identity first (hashing a config walks its fields), by value on a miss
    key = (id(config), type(model), None if dtype is None else jnp.dtype(dtype).name, batch)
    hit = _RESOLVED.get(key)
    if hit is not None and hit[0] is config:
        return hit[1]
    resolved = _RESOLVED_BY_VALUE.get(key[1:] + (config,))
    if resolved is None:
        resolved = config._decide(model, dtype, batch)
        _RESOLVED_BY_VALUE[key[1:] + (config,)] = resolved
    _RESOLVED[key] = (config, resolved)  # the config is kept alive, so its id is not reused
    return resolved


class OCPSolution(eqx.Module):
    """``u`` (N, 4) thrusts (N), ``x`` (N + 1, 13) predicted states, ``cost``, ``result``
    (``RESULTS``: successful, max_steps_reached, nonfinite, line_search_failed; with constraints
    also constraints_violated, infeasible), ``stats`` (iterations, predicted_decrease (the KKT-like
    measure), step_norm, histories padded with NaN; with constraints max_violation and
    outer_iterations), ``K`` (N, 4, 13) feedback gains of the last LQ subproblem. With
    constraints, ``multipliers`` ``(lam (N, p), lam_N (p_N,))`` and ``penalty`` warm-start the
    next solve (``None`` without)."""

    u: jax.Array
    x: jax.Array
    cost: jax.Array
    result: RESULTS
    stats: object
    K: jax.Array
    multipliers: tuple | None = None
    penalty: jax.Array | None = None


def state_error(x, xref):
    """The error ``e`` of (4.2.2)-(4.2.8) between a state and a reference state.

    The first 13 entries are the thesis' ``[p - p_ref, 1_q - q' o q_ref, v - v_ref, omega -
    omega_ref]``; a model with more states (e.g. :class:`quadjax.MotorLagModel`'s rotor thrusts)
    appends them as plain differences (the blocks after the rigid body's), so ``e`` has the
    state's length."""
    p, q, v, w = LAYOUT.position, LAYOUT.quaternion, LAYOUT.velocity, LAYOUT.rates
    return jnp.concatenate(
        [
            x[p] - xref[p],
            identity_deviation(x[q], xref[q]),
            x[v] - xref[v],
            x[w] - xref[w],
            x[STATE_DIM:] - xref[STATE_DIM:],
        ]
    )


def _model_step(x, u, args):
    model, params, ts = args
    return model.step(x, u, params, ts)


def _model_step_jacobian(x, u, args):
    model, params, ts = args
    return model.step_jacobian(x, u, params, ts)


def _stage_residual(x, u, arg):
    xref, q, r, u_ref = arg
    return jnp.concatenate([state_error(x, xref), u - u_ref]), jnp.concatenate([q, r])


def _stage_cost_derivatives(x, u, arg):
    """Gauss-Newton ``(R' W r, R' W R)`` of a stage without the 17 x 17 Jacobian: the residual is
    the identity in every coordinate but the attitude error, which is linear in ``q`` (4 x 4)."""
    xref, q, r, u_ref = arg
    res, w = _stage_residual(x, u, arg)
    b = LAYOUT.quaternion
    Jq = jax.jacfwd(identity_deviation)(x[b], xref[b])
    wr = w * res
    lz = wr.at[b].set(Jq.T @ wr[b])
    lzz = jnp.diag(w).at[b, b].set(Jq.T @ (q[b, None] * Jq))
    return lz, lzz


def _terminal_residual(x, arg):
    xref, qN = arg
    return state_error(x, xref), qN


def ocp_cost(xs, us, xref, weights: CostWeights):
    """Cost of a trajectory ``xs`` (N+1, 13), ``us`` (N, 4) under (4.2.1) (an independent evaluator)."""
    e = jax.vmap(state_error)(xs, xref)
    du = us - weights.u_ref
    return (
        jnp.sum(weights.q * e[:-1] ** 2)
        + jnp.sum(weights.r * du**2)
        + jnp.sum(weights.q_terminal * e[-1] ** 2)
    )


def hover_guess(params: QuadParams, horizon: int, dtype=None):
    """(N, 4) initial guess: every rotor at ``m g / 4``."""
    h = hover_thrust(params)
    return jnp.full((horizon, 4), h, dtype=dtype or jnp.result_type(h))


def shift_guess(u):
    """Warm start for the next control step: drop ``u_0``, repeat the last input."""
    return jnp.concatenate([u[1:], u[-1:]], axis=0)


def _validate(x0, xref, weights, ts, config, u_init, model):
    N = config.horizon
    n, m = model.state_dim, model.input_dim
    own = "solve_ocp()"
    check_float_dtype(own, "x0", x0)
    check_float_dtype(own, "xref", xref)
    note = f"({type(model).__name__}'s state; batch with jax.vmap)"
    checks = (  # field, value, shape, shape note, non-negative
        ("x0", x0, (n,), note, False),
        ("xref", xref, (N + 1, n), "(horizon + 1 reference states)", False),
        ("weights.q", weights.q, (n,), "", True),
        ("weights.r", weights.r, (m,), "", True),
        ("weights.q_terminal", weights.q_terminal, (n,), "", True),
        ("weights.u_ref", weights.u_ref, (m,), "", False),
        ("ts", ts, (), "(a scalar sample time, s)", True),
    )
    for field, a, shape, shape_note, nonneg in checks:
        if getattr(a, "shape", None) != shape:  # fast path for arrays; the helper for the rest
            check_shape(own, field, a, shape, shape_note)
        c = concrete(a)  # one host copy per value (None under tracing)
        if c is None:
            continue
        if not np.all(np.isfinite(c)):
            fail(own, field, a, "finite (no NaN or inf)")
        if field == "ts" and not np.all(c > 0):
            fail(own, field, a, TS_RULE)
        if nonneg and not np.all(c >= 0):
            fail(own, field, a, f"{field.split('.')[-1]} >= 0")
    if u_init is not None:
        check_shape(own, "u_init", u_init, (N, m), "(horizon inputs)")
        c = concrete(u_init)
        if c is not None and not np.all(np.isfinite(c)):
            fail(own, "u_init", u_init, "finite (no NaN or inf)")


def _fused_options(solver, dtype):
    """The solver's options as ``native_model.ocp_step`` reads them (the values
    ``BoxDDP.unfused_step`` computes with, in ``dtype``)."""
    eps = jnp.finfo(dtype).eps
    values = [solver.armijo, max(solver.rtol, 100.0 * eps), solver.atol, solver.mu_factor,
              solver.mu_min, solver.mu_max, 1e3 * eps, *solver.steps]
    return np.asarray([np.asarray(v, dtype) for v in values], dtype)


def _fused_step(ocp_step, cut, solver, problem, state):
    """``BoxOCP.fused_step`` of the quadrotor OCP: one iteration of ``solver`` by the kernel (which
    reads ``problem.dyn_args[cut:]``: ``(params, ts)`` for the stock kernel, ``(model, params,
    ts)`` for a generated one)."""
    xref, q, r, u_ref = problem.stage_args
    xref_N, q_terminal = problem.terminal_args
    N, m = state.u.shape
    dtype = state.u.dtype
    lower, upper = problem.box(N, m, dtype)
    xs, us, K, scalars = ocp_step(
        state.x, state.u, state.cost, state.mu, state.K, lower, upper, problem.dyn_args[cut:],
        xref, xref_N, q, r, u_ref, q_terminal,
        _fused_options(solver, dtype), solver.boxqp_iters,
    )
    cost, mu, pred, step_norm, done, nonfinite, ls_dead, iters = (
        scalars[..., i] for i in range(scalars.shape[-1])
    )
    result = RESULTS.where(
        nonfinite > 0,
        RESULTS.nonfinite,
        RESULTS.where(ls_dead > 0, RESULTS.line_search_failed, RESULTS.successful),
    )
    new = DDPState(
        u=us, x=xs, cost=cost, mu=mu, done=done > 0, result=result,
        iters=state.iters + iters.astype(state.iters.dtype), pred=pred, step_norm=step_norm, K=K,
    )
    return new, (cost, step_norm)


def _problem(x0, xref, weights, params, ts, config, model, N, dtype, fused=False):
    """The OCP as an instance of the generic solver's problem (``fused``: with the one-kernel
    iteration when the config resolved to it; not for a constrained solve, whose cost has more
    terms)."""
    n, m = model.state_dim, model.input_dim
    stage_args = (
        xref[:-1],
        jnp.broadcast_to(weights.q, (N, n)),
        jnp.broadcast_to(weights.r, (N, m)),
        jnp.broadcast_to(weights.u_ref, (N, m)),
    )
    kernels = None
    if config.integrator != "jax":
        kernels = native_kernels(model, dtype)
        if kernels is None and config.integrator == "native":
            raise RuntimeError(f"{type(model).__name__} has no usable native kernels")
    hooks = {}
    if kernels is not None:  # stock kernels read (params, ts), generated ones (model, params, ts)
        cut = 0 if kernels.model_argument else 1
        hooks = dict(
            stage_jacobians=lambda xs, us, a: kernels.stage_jacobians(xs, us, a[cut:]),
            policy_rollout=lambda xs, us, ks, Ks, lo, hi, alpha, a: kernels.policy_rollout(
                xs, us, ks, Ks, lo, hi, alpha, a[cut:]
            ),
        )
        if fused and config.iteration == "fused" and kernels.ocp_step is not None:
            hooks["fused_step"] = functools.partial(_fused_step, kernels.ocp_step, cut)
    lower, upper = model.input_bounds(params)
    return BoxOCP(
        dynamics=_model_step,
        residual=_stage_residual,
        terminal_residual=_terminal_residual,
        x0=x0,
        lower=lower,
        upper=upper,
        dyn_args=(model, params, ts),
        stage_args=stage_args,
        terminal_args=(xref[-1], weights.q_terminal),
        dynamics_jacobian=_model_step_jacobian,
        cost_derivatives=_stage_cost_derivatives if config.structured_cost else None,
        **hooks,
    )


def _split(constraints):
    """The constraints on ``x_1 .. x_N`` and those on ``(x_k, u_k)``, ``k < N``."""
    return (
        tuple(c for c in constraints if c.state_only),
        tuple(c for c in constraints if not c.state_only),
    )


def _stage_constraint(x, u, arg):
    """``g`` of one stage ``k < N``: the state constraints (on ``x_k``, off at ``k = 0`` where the
    state is measured, not decided: ``-1``, never active) and the input constraints."""
    (on_state, on_input), params, x_ref, first = arg
    args = ConstraintArgs(params, x_ref)
    parts = [jnp.where(first, -1.0, c(x, u, args)) for c in on_state]
    parts += [c(x, u, args) for c in on_input]
    return jnp.concatenate(parts)


def _terminal_constraint(x, arg):
    on_state, params, x_ref, m = arg
    args = ConstraintArgs(params, x_ref)
    u = jnp.zeros(m.shape, x.dtype)
    return jnp.concatenate([c(x, u, args) for c in on_state])


def constraint_problem(constraints, params, xref, N, m) -> Constraints:
    """The generic solver's :class:`~quadjax.mpc.Constraints` of a tuple of
    :class:`quadjax.constraints.Constraint`: state constraints on ``x_1 .. x_N`` (stages 1 .. N - 1
    and the terminal state), input constraints on stages 0 .. N - 1."""
    on_state, on_input = _split(constraints)
    stages = tuple(tuple(at_nodes(c, slice(0, N), N) for c in cs) for cs in (on_state, on_input))
    stage_params = jax.tree.map(lambda a: jnp.broadcast_to(a, (N, *jnp.shape(a))), params)
    first = jnp.arange(N) == 0
    return Constraints(
        stage=_stage_constraint,
        terminal=_terminal_constraint if on_state else None,
        stage_args=(stages, stage_params, xref[:-1], first),
        terminal_args=(tuple(at_nodes(c, N) for c in on_state), params, xref[-1], jnp.zeros(m)),
    )


def zero_multipliers(constraints, params, N, n, m, dtype):
    """Zero multipliers ``(lam (N, p), lam_N (p_N,))`` of ``constraints`` over a horizon of ``N``
    for a model of ``n`` states and ``m`` inputs (the shapes the solver returns)."""
    xref = jnp.zeros((N + 1, n), dtype)
    cons = constraint_problem(constraints, params, xref, N, m)
    shapes = jax.eval_shape(
        lambda c: constrained_values(c, xref, jnp.zeros((N, m), dtype)), cons
    )
    return tuple(jnp.zeros(a.shape, a.dtype) for a in shapes)


@functools.partial(jax.jit, static_argnames="config")  # lighter dispatch than eqx.filter_jit
def _solve(x0, xref, weights, params, ts, config, u_init, model=None, constraints=(),
           multipliers=None, penalty=None):
    model = _STOCK if model is None else model  # None: the stock model, nothing to flatten
    N = config.horizon
    dtype = jnp.result_type(x0, xref)
    ts = jnp.asarray(ts, dtype)
    if u_init is None:
        u_init = hover_guess(params, N, dtype)
        if model.input_dim > 4:  # inputs beyond the thrusts (a UGV's) start at zero
            u_init = jnp.concatenate([u_init, jnp.zeros((N, model.input_dim - 4), dtype)], 1)
    else:
        u_init = u_init.astype(dtype)
    problem = _problem(x0, xref, weights, params, ts, config, model, N, dtype,
                       fused=not constraints)
    if not constraints:  # the box-DDP alone (the unconstrained program, to the bit)
        sol = solve(problem, config.solver(), u_init)
        return OCPSolution(
            u=sol.u, x=sol.x, cost=sol.cost, result=sol.result, stats=sol.stats, K=sol.K
        )
    cons = constraint_problem(constraints, params, xref, N, model.input_dim)
    al = solve_constrained(problem, cons, config.al_solver(), u_init, multipliers, penalty)
    sol = al.solution
    return OCPSolution(
        u=sol.u, x=sol.x, cost=sol.cost, result=sol.result, stats=sol.stats, K=sol.K,
        multipliers=al.multipliers, penalty=al.penalty,
    )


#: the jitted solve behind :func:`solve_ocp` without its argument checks and kernel resolution
#: (the controllers call it inside their own traced loops): ``solve_core(x0, xref, weights, params,
#: ts, config (resolved), u_init, model=None, constraints=(), multipliers=None, penalty=None)``
solve_core = _solve


def solve_ocp(
    x0,
    xref,
    weights: CostWeights,
    params: QuadParams,
    ts,
    config: SolverConfig = SolverConfig(),
    u_init=None,
    model: QuadrotorModel | None = None,
    constraints=(),
    multipliers=None,
    penalty=None,
) -> OCPSolution:
    """Solve the NMPC OCP from ``x0`` tracking ``xref`` with box thrust limits.

    Args:
      x0: (n,) initial state (n: the model's states, 13 for the stock model).
      xref: (N + 1, n) reference states (N = ``config.horizon``).
      weights: ``CostWeights``.
      params: ``QuadParams`` (model and thrust box).
      ts: sample time (s).
      config: ``SolverConfig`` (static).
      u_init: optional (N, m) warm start (m: the model's inputs, 4 for the stock model); hover
        thrust by default (a cooperative model's UGV inputs at zero).
      model: the prediction model (:class:`quadjax.QuadrotorModel`, the default, or a subclass).
      constraints: a tuple of :class:`quadjax.constraints.Constraint` (``g <= 0``: state
        constraints on the predicted ``x_1 .. x_N``, input constraints on ``u_0 .. u_{N-1}``),
        met by an augmented Lagrangian around the box-DDP (``SolverConfig``'s ``al_*`` options).
      multipliers: the augmented Lagrangian's warm start (an earlier solution's ``multipliers``);
        unused without ``constraints``.
      penalty: the augmented Lagrangian's warm start (an earlier solution's ``penalty``); unused
        without ``constraints``.

    Returns an ``OCPSolution``. Jitted; vmap over ``x0, xref, weights, params, ts, u_init``; reverse-
    and forward-differentiable with respect to them through the unrolled iterations. Structural misuse
    (shapes, ``ts <= 0``, negative weights, non-finite concrete inputs) raises ``ValueError`` before
    tracing; non-finite values arising inside a batch give ``result == RESULTS.nonfinite`` for that
    element only.

    Returns:
      OCPSolution: the solution (inputs, states, cost, ``result``, iteration statistics).

    Raises:
      ValueError: structural misuse (shapes, ``ts <= 0``, negative weights, non-finite concrete
        inputs), before tracing.
    """
    model = _STOCK if model is None else model
    if not isinstance(model, QuadrotorModel):
        raise TypeError(
            f"solve_ocp(model={model!r}): a model must be a quadjax.QuadrotorModel (or a subclass)"
        )
    _validate(x0, xref, weights, ts, config, u_init, model)
    constraints = check_constraints(
        "solve_ocp()", constraints, x0, jnp.zeros(model.input_dim, x0.dtype), params, xref[0]
    )
    dtype = jnp.result_type(x0, xref)
    config = _resolve(config, model, dtype)
    # a Python float would be weakly typed; numpy converts on the host (jnp.asarray would dispatch
    # a device op on every call, ~0.05 ms)
    if isinstance(ts, jax.Array):
        ts = ts if ts.dtype == dtype else ts.astype(dtype)
    else:
        ts = np.asarray(ts, dtype)
    return _solve(
        x0,
        xref,
        weights,
        params,
        ts,
        config,
        u_init,
        None if type(model) is QuadrotorModel else model,
        constraints,
        multipliers,
        penalty,
    )
