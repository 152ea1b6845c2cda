"""The thesis' NMPC optimal control problem (4.2.1, 5.1.1-5.1.3) as an instance of the generic solver.

    min_u  sum_{k<N} e_k' diag(q) e_k + (u_k - u_ref)' diag(r) (u_k - u_ref)  +  e_N' diag(q_N) e_N
    s.t.   x_{k+1} = rk4_step(x_k, u_k, params, ts),  x_0 given,  t_min <= u_k <= t_max,

with ``e = [p - p_ref, 1_q - q' o q_ref, v - v_ref, omega - omega_ref]`` (4.2.2-4.2.8). The thesis'
``u' R u`` is ``u_ref = 0`` (the default here); the closed-loop controller penalises the deviation from
hover instead (see the README's model notes). The altitude bound ``p_z > 0`` (4.2.9) is not imposed:
every reference used here sits above the surface and the closed loop detects contact itself.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import native_model
from .dynamics import STATE_DIM, check_state
from .integrate import rk4_step
from .mpc import RESULTS, DDPConfig, native, solve_ddp
from .params import QuadParams, _concrete, hover_thrust
from .rotations import identity_deviation

__all__ = [
    "CostWeights",
    "SolverConfig",
    "OCPSolution",
    "solve_ocp",
    "state_error",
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

    horizon: N (shooting intervals). max_iters: SQP (Gauss-Newton) iterations in ``"converge"`` mode.
    mode: ``"converge"`` (iterate to ``rtol``) or ``"rti"`` (exactly ``rti_iters`` iterations, the
    real-time-iteration scheme for warm-started closed loops). rtol: relative predicted-decrease
    tolerance. boxqp_iters: projected-Newton iterations per stage QP. linearize: where the dynamics
    and cost Jacobians are taken: ``"stages"`` (all stages at once; fastest for a single solve) or
    ``"sweep"`` (stage by stage inside the backward Riccati sweep; faster under ``vmap`` over ~16
    instances or more, where the all-at-once arrays fall out of cache). batch_branches: under
    ``vmap``, run a branch's expensive path only when some lane needs it (a rejected full step, a
    stage QP with an active bound, an unfinished solve); ``False`` runs every path for every lane,
    as ``vmap`` of ``lax.cond`` does (2.0-2.6x slower at B = 1024 with ``linearize="sweep"``). position_free_jacobian: take
    the RK4 step's Jacobian without the three position tangents (the vector field does not depend
    on the position; ~7 % faster in batch); ``False`` uses plain ``jax.jacfwd``. Same results.
    riccati: how the backward Riccati sweep runs: ``"native"`` (the compiled C++ kernel of
    ``quadjax.mpc.native``; needs ``linearize="stages"`` and the CPU), ``"jax"`` (``jax.numpy``,
    any backend) or ``"auto"`` (native when ``linearize="stages"``, the default backend is the CPU
    and the kernel builds; else jax). The same numbers to round-off; derivatives always go through
    the ``jax.numpy`` sweep. structured_cost: form the stage cost's Gauss-Newton gradient and
    Hessian from the residual's structure (identity but for the 4 x 4 attitude block) instead of
    the generic ``R' W R`` over the 17 x 17 residual Jacobian. Same matrices. integrator: how the
    model's RK4 rollouts and step Jacobians run: ``"native"`` (the compiled kernels of
    ``quadjax.native_model``, CPU; with ``linearize="sweep"`` only the rollouts), ``"jax"`` or
    ``"auto"`` (native when the default backend is the CPU and the kernels build). Same numbers to
    round-off; derivatives always go through the JAX model.
    """

    horizon: int = eqx.field(static=True, default=100)
    max_iters: int = eqx.field(static=True, default=60)
    mode: str = eqx.field(static=True, default="converge")
    rti_iters: int = eqx.field(static=True, default=1)
    rtol: float = eqx.field(static=True, default=1e-10)
    boxqp_iters: int = eqx.field(static=True, default=6)
    mu_init: float = eqx.field(static=True, default=1e-6)
    linearize: str = eqx.field(static=True, default="stages")
    batch_branches: bool = eqx.field(static=True, default=True)
    position_free_jacobian: bool = eqx.field(static=True, default=True)
    riccati: str = eqx.field(static=True, default="auto")
    structured_cost: bool = eqx.field(static=True, default=True)
    integrator: str = eqx.field(static=True, default="auto")

    def __check_init__(self):
        if self.integrator not in ("auto", "native", "jax"):
            raise ValueError(
                f"SolverConfig.integrator = {self.integrator!r} must be 'auto', 'native' or 'jax'"
            )
        if self.riccati not in ("auto", "native", "jax"):
            raise ValueError(
                f"SolverConfig.riccati = {self.riccati!r} must be 'auto', 'native' or 'jax'"
            )
        if self.riccati == "native" and self.linearize == "sweep":
            raise ValueError(
                "SolverConfig.riccati = 'native' needs linearize = 'stages' or 'scan' (with "
                "'sweep' the Jacobians are taken inside the jax.numpy sweep)"
            )
        if self.linearize not in ("stages", "sweep", "scan"):
            raise ValueError(
                f"SolverConfig.linearize = {self.linearize!r} must be 'stages', 'sweep' or 'scan'"
            )
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise ValueError(
                f"SolverConfig.horizon = {self.horizon!r} violates the rule: integer >= 1"
            )
        if self.mode not in ("converge", "rti"):
            raise ValueError(f"SolverConfig.mode = {self.mode!r} must be 'converge' or 'rti'")
        iters = self.max_iters if self.mode == "converge" else self.rti_iters
        if not isinstance(iters, int) or iters < 1:
            raise ValueError(f"SolverConfig iterations = {iters!r} violates the rule: integer >= 1")
        if not self.rtol > 0:
            raise ValueError(f"SolverConfig.rtol = {self.rtol!r} violates the rule: rtol > 0")

    def native_sweep(self) -> bool:
        """Whether the backward sweep runs as the native kernel (resolves ``riccati="auto"``)."""
        if self.linearize == "sweep":
            return False
        return _use_native(self.riccati, "riccati")

    def native_integrator(self) -> bool:
        """Whether the model's rollouts and Jacobians run as native kernels (resolves ``"auto"``)."""
        return _use_native(self.integrator, "integrator")

    def ddp(self) -> DDPConfig:
        rti = self.mode == "rti"
        return DDPConfig(
            max_iters=self.rti_iters if rti else self.max_iters,
            rtol=self.rtol,
            boxqp_iters=self.boxqp_iters,
            mu_init=self.mu_init,
            rti=rti,
            linearize_in_sweep=self.linearize == "sweep",
            linearize_scan=self.linearize == "scan",
            batch_branches=self.batch_branches,
            native_sweep=self.native_sweep(),
        )


def _use_native(choice: str, field: str) -> bool:
    """Resolve a ``"auto" | "native" | "jax"`` kernel choice of ``SolverConfig``."""
    if choice == "jax":
        return False
    if choice == "native":
        reason = native.unavailable_reason()
        if reason is not None:
            raise RuntimeError(f"SolverConfig({field}='native'): {reason}")
        return True
    return jax.default_backend() == "cpu" and native.available()


class OCPSolution(eqx.Module):
    """``u`` (N, 4) thrusts (N), ``x`` (N + 1, 13) predicted states, ``cost``, ``result``
    (``RESULTS``: successful, max_steps_reached, nonfinite, line_search_failed), ``stats``
    (iterations, predicted_decrease (the KKT-like measure), step_norm, histories padded with NaN),
    ``K`` (N, 4, 13) feedback gains of the last LQ subproblem."""

    u: jax.Array
    x: jax.Array
    cost: jax.Array
    result: RESULTS
    stats: object
    K: jax.Array


def state_error(x, xref):
    """The 13-vector ``e`` of (4.2.2)-(4.2.8) between a state and a reference state."""
    return jnp.concatenate(
        [
            x[0:3] - xref[0:3],
            identity_deviation(x[3:7], xref[3:7]),
            x[7:10] - xref[7:10],
            x[10:13] - xref[10:13],
        ]
    )


def _dynamics(x, u, args):
    params, ts = args
    return rk4_step(x, u, params, ts)


def _stage_residual(x, u, arg):
    xref, q, r, u_ref = arg
    return jnp.concatenate([state_error(x, xref), u - u_ref]), jnp.concatenate([q, r])


def _stage_cost_derivatives(x, u, arg):
    """Gauss-Newton ``(R' W r, R' W R)`` of a stage without the 17 x 17 Jacobian: the residual is
    the identity in every coordinate but the attitude error, which is linear in ``q`` (4 x 4)."""
    xref, q, r, u_ref = arg
    res, w = _stage_residual(x, u, arg)
    Jq = jax.jacfwd(identity_deviation)(x[3:7], xref[3:7])
    wr = w * res
    lz = wr.at[3:7].set(Jq.T @ wr[3:7])
    lzz = jnp.diag(w).at[3:7, 3:7].set(Jq.T @ (q[3:7, None] * Jq))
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


def _validate(x0, xref, weights, ts, config, u_init):
    N = config.horizon
    check_state(x0, "x0")
    if jnp.shape(xref) != (N + 1, STATE_DIM):
        raise ValueError(
            f"xref must have shape (horizon + 1, 13) = {(N + 1, STATE_DIM)}, got {jnp.shape(xref)}"
        )
    for name, shape in (("q", (13,)), ("r", (4,)), ("q_terminal", (13,)), ("u_ref", (4,))):
        a = getattr(weights, name)
        if jnp.shape(a) != shape:
            raise ValueError(f"weights.{name} must have shape {shape}, got {jnp.shape(a)}")
        c = _concrete(a)
        if c is not None and not (np.all(np.isfinite(c)) and (name == "u_ref" or np.all(c >= 0))):
            raise ValueError(f"weights.{name} = {c.tolist()} violates the rule: finite and >= 0")
    if u_init is not None and jnp.shape(u_init) != (N, 4):
        raise ValueError(f"u_init must have shape (horizon, 4) = {(N, 4)}, got {jnp.shape(u_init)}")
    t = _concrete(ts)
    if t is not None and not (np.all(np.isfinite(t)) and np.all(t > 0)):
        raise ValueError(f"ts = {t.tolist()} violates the rule: ts > 0 and finite")
    for name, a in (("x0", x0), ("xref", xref)):
        c = _concrete(a)
        if c is not None and not np.all(np.isfinite(c)):
            raise ValueError(f"{name} contains non-finite values")


@functools.partial(jax.jit, static_argnames="config")  # lighter dispatch than eqx.filter_jit
def _solve(x0, xref, weights, params, ts, config, u_init):
    N = config.horizon
    dtype = jnp.result_type(x0, xref)
    ts = jnp.asarray(ts, dtype)
    u_init = hover_guess(params, N, dtype) if u_init is None else u_init.astype(dtype)
    stage_args = (
        xref[:-1],
        jnp.broadcast_to(weights.q, (N, 13)),
        jnp.broadcast_to(weights.r, (N, 4)),
        jnp.broadcast_to(weights.u_ref, (N, 4)),
    )
    sol = solve_ddp(
        _dynamics,
        _stage_residual,
        _terminal_residual,
        x0,
        u_init,
        params.t_min,
        params.t_max,
        (params, ts),
        stage_args,
        (xref[-1], weights.q_terminal),
        config.ddp(),
        native_model.step_jacobian if config.position_free_jacobian else None,
        _stage_cost_derivatives if config.structured_cost else None,
        *(
            (native_model.stage_jacobians, native_model.policy_rollout)
            if config.native_integrator()
            else (None, None)
        ),
    )
    return OCPSolution(u=sol.u, x=sol.x, cost=sol.cost, result=sol.result, stats=sol.stats, K=sol.K)


def solve_ocp(
    x0,
    xref,
    weights: CostWeights,
    params: QuadParams,
    ts,
    config: SolverConfig = SolverConfig(),
    u_init=None,
) -> OCPSolution:
    """Solve the NMPC OCP from ``x0`` tracking ``xref`` with box thrust limits.

    Args:
      x0: (13,) initial state. xref: (N + 1, 13) reference states (N = ``config.horizon``).
      weights: ``CostWeights``. params: ``QuadParams`` (model and thrust box). ts: sample time (s).
      config: ``SolverConfig`` (static). u_init: optional (N, 4) warm start; hover thrust by default.

    Returns an ``OCPSolution``. Jitted; vmap over ``x0, xref, weights, params, ts, u_init``; reverse-
    and forward-differentiable with respect to them through the unrolled iterations. Structural misuse
    (shapes, ``ts <= 0``, negative weights, non-finite concrete inputs) raises ``ValueError`` before
    tracing; non-finite values arising inside a batch give ``result == RESULTS.nonfinite`` for that
    element only.
    """
    _validate(x0, xref, weights, ts, config, u_init)
    dtype = jnp.result_type(x0, xref)
    # a Python float would be weakly typed; numpy converts on the host (jnp.asarray would dispatch
    # a device op on every call, ~0.05 ms)
    if isinstance(ts, jax.Array):
        ts = ts if ts.dtype == dtype else ts.astype(dtype)
    else:
        ts = np.asarray(ts, dtype)
    return _solve(x0, xref, weights, params, ts, config, u_init)
