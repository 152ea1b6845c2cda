"""The fleet's plans at one instant: the centralised joint OCP, the reference of the distributed one.

:func:`joint_plan` solves one OCP for all ``n`` vehicles (``13 n`` states, ``4 n`` inputs; the
cost the sum of every vehicle's own NMPC cost, the pairwise separation and downwash rows between
every pair) with the generic solver (:func:`quadjax.mpc.solve_constrained`). :func:`distributed_plan`
iterates the fleet's own scheme at the same instant to a fixed point: every vehicle solves its own
OCP against the plans of the round before (the prioritised Jacobi of :mod:`quadjax.fleets`,
converged instead of one RTI per step). Both return each vehicle's planned states and the costs,
so the price of distributing is one number: ``distributed cost / joint cost - 1``
(``experiments/fleet_centralised.py``). Meant for small ``n``: the joint Riccati sweep is dense in
``17 n`` (cubic in ``n``).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from .constraints import downwash_rows, separation_rows
from .dynamics import LAYOUT
from .fleets import (
    FleetScenario,
    neighbour_plans,
    vehicle_targets,
    with_fleet_constraints,
    yield_to,
)
from .model import QuadrotorModel
from .mpc import BoxOCP, Constraints, solve_constrained
from .nmpc import blend_weights, extend_reference
from .ocp import CostWeights, SolverConfig, hover_guess, solve_core, state_error
from .reference import extrapolate_reference

__all__ = ["FleetPlan", "joint_plan", "distributed_plan"]

_STOCK = QuadrotorModel()


class FleetPlan(eqx.Module):
    """Plans of every vehicle at one instant: ``x`` (n, N + 1, 13), ``u`` (n, N, 4), ``cost``
    (n,) each vehicle's own NMPC cost of its plan, ``total`` their sum, ``min_distance`` the least
    distance between two vehicles' planned positions at the same node, ``max_violation`` the
    largest constraint value (m; <= 0 feasible)."""

    x: jax.Array
    u: jax.Array
    cost: jax.Array
    total: jax.Array
    min_distance: jax.Array
    max_violation: jax.Array


def _references(fl: FleetScenario, x, t, N):
    """Each vehicle's horizon reference (n, N + 1, 13) and weights, as its NMPC builds them at
    ``t`` (the reference velocity from the targets one sample apart, (4.2.13))."""
    vs = fl.vehicles
    ts = vs.ts[0]
    p = vehicle_targets(fl, t)
    v = (p - vehicle_targets(fl, t - ts)) / ts

    def one(p_i, v_i, x_i, nmpc):
        xref = extend_reference(extrapolate_reference(p_i, v_i, ts, N).astype(x_i.dtype), nmpc)
        q = blend_weights(x_i[:3] - p_i, nmpc)
        return xref, CostWeights(q, nmpc.r, nmpc.terminal_scale * q, nmpc.u_ref)

    return jax.vmap(one)(p, v, x, vs.nmpc)


def _own_cost(x, u, xref, w):
    """One vehicle's NMPC cost of a plan (the least-squares cost of quadjax.ocp, halved sums)."""
    e = jax.vmap(state_error)(x[:-1], xref[:-1])
    du = u - w.u_ref[None, :]
    stage = jnp.sum(e * e * w.q[None, :]) + jnp.sum(du * du * w.r[None, :])
    eN = state_error(x[-1], xref[-1])
    return 0.5 * (stage + jnp.sum(eN * eN * w.q_terminal))


def _pair_rows(p, fl: FleetScenario):
    """Separation and downwash rows (g <= 0 feasible) of every pair ``i < j`` of positions
    ``p`` (n, 3), as the vehicles' own constraints write them."""
    n = p.shape[0]
    i, j = jnp.triu_indices(n, 1)
    d = p[i] - p[j]
    margin = fl.separation_margin
    return jnp.concatenate([
        separation_rows(d, fl.separation + margin),
        downwash_rows(d, fl.downwash_radius + margin, fl.downwash_length),
    ])


def _summary(fl, xs, us, xref, w):
    cost = jax.vmap(_own_cost)(xs, us, xref, w)
    p = jnp.swapaxes(xs[:, :, LAYOUT.position], 0, 1)  # (N + 1, n, 3)
    d = p[:, :, None, :] - p[:, None, :, :]
    n = xs.shape[0]
    dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, jnp.sqrt(jnp.sum(d * d, axis=-1)))
    rows = jax.vmap(lambda q: _pair_rows(q, fl))(p[1:])
    return FleetPlan(xs, us, cost, jnp.sum(cost), jnp.min(dist[1:]), jnp.max(rows))


@eqx.filter_jit
def _joint(fl, x, t, config):
    vs = fl.vehicles
    n, N = fl.size, config.horizon
    dtype = x.dtype
    ts = vs.ts[0]
    xref, w = _references(fl, x, t, N)

    def dynamics(z, u, args):
        params, h = args
        xs = jax.vmap(lambda xi, ui, pi: _STOCK.step(xi, ui, pi, h))(
            z.reshape(n, LAYOUT.size), u.reshape(n, 4), params)
        return xs.reshape(-1)

    def residual(z, u, arg):
        xr, q, r, u_ref = arg
        e = jax.vmap(state_error)(z.reshape(n, LAYOUT.size), xr)
        du = u.reshape(n, 4) - u_ref
        return jnp.concatenate([e.reshape(-1), du.reshape(-1)]), jnp.concatenate(
            [q.reshape(-1), r.reshape(-1)])

    def terminal(z, arg):
        xr, qN = arg
        return jax.vmap(state_error)(z.reshape(n, LAYOUT.size), xr).reshape(-1), qN.reshape(-1)

    stage_args = (jnp.swapaxes(xref[:, :-1], 0, 1),
                  jnp.broadcast_to(w.q[None], (N, n, LAYOUT.size)),
                  jnp.broadcast_to(w.r[None], (N, n, 4)),
                  jnp.broadcast_to(w.u_ref[None], (N, n, 4)))
    lo, hi = jax.vmap(lambda p: tuple(jnp.broadcast_to(b, (4,)) for b in _STOCK.input_bounds(p)))(
        vs.model)
    problem = BoxOCP(
        dynamics=dynamics, residual=residual, terminal_residual=terminal, x0=x.reshape(-1),
        lower=lo.reshape(-1), upper=hi.reshape(-1),
        dyn_args=(vs.model, ts), stage_args=stage_args,
        terminal_args=(xref[:, -1], w.q_terminal),
    )
    first = jnp.arange(N) == 0

    def stage_rows(z, u, is_first):
        g = _pair_rows(z.reshape(n, LAYOUT.size)[:, LAYOUT.position], fl)
        return jnp.where(is_first, -1.0, g)

    cons = Constraints(stage=stage_rows, terminal=lambda z, _: _pair_rows(
        z.reshape(n, LAYOUT.size)[:, LAYOUT.position], fl), stage_args=first, terminal_args=jnp.zeros(()))
    u0 = jax.vmap(lambda p: hover_guess(p, N, dtype))(vs.model)  # (n, N, 4)
    al = solve_constrained(problem, cons, config.al_solver(), jnp.swapaxes(u0, 0, 1).reshape(N, -1))
    xs = jnp.swapaxes(al.solution.x.reshape(N + 1, n, LAYOUT.size), 0, 1)
    us = jnp.swapaxes(al.solution.u.reshape(N, n, 4), 0, 1)
    return _summary(fl, xs, us, xref, w)


def joint_plan(fl: FleetScenario, x, t, config: SolverConfig = SolverConfig()) -> FleetPlan:
    """The centralised plan of the fleet at time ``t`` from the vehicles' states ``x`` (n, 13):
    one OCP of all vehicles with the separation rows between every pair, solved to convergence
    (``config.mode`` is set to ``"converge"``; the all-JAX solver: the joint model has no
    compiled kernels). The stock 13-state prediction model of every vehicle."""
    config = dataclasses.replace(config, mode="converge", riccati="jax", integrator="jax")
    return _joint(fl, jnp.asarray(x), jnp.asarray(t, x.dtype), config)


@eqx.filter_jit
def _distributed(fl, x, t, config, rounds):
    vs = fl.vehicles
    n, N = fl.size, config.horizon
    dtype = x.dtype
    xref, w = _references(fl, x, t, N)
    plans0 = jnp.broadcast_to(x[:, None, LAYOUT.position], (n, N + 1, 3))

    def solve_all(plans):
        flying = jnp.ones(n, bool)
        p, valid = neighbour_plans(x, flying, ~flying, plans, vs.ts, N)
        scs = with_fleet_constraints(fl, p, yield_to(fl, valid, flying))

        def one(sc, x_i, xr, wi):
            u0 = hover_guess(sc.model, N, dtype)
            return solve_core(x_i, xr, wi, sc.model, sc.ts, config, u0, sc.nmpc.prediction_model,
                              sc.nmpc.constraints, None, None)

        return jax.vmap(one)(scs, x, xref, w)

    def round_(plans, _):
        sol = solve_all(plans)
        return sol.x[:, :, LAYOUT.position], None

    plans, _ = jax.lax.scan(round_, plans0, None, length=rounds)
    sol = solve_all(plans)
    return _summary(fl, sol.x, sol.u, xref, w)


def distributed_plan(fl: FleetScenario, x, t, config: SolverConfig = SolverConfig(),
                     rounds: int = 10) -> FleetPlan:
    """The fleet's own scheme at time ``t`` iterated to a fixed point: ``rounds`` rounds in which
    every vehicle solves its OCP to convergence against the others' plans of the round before
    (``fl.scheme``: whom it yields to), then a last round whose plans are returned."""
    config = dataclasses.replace(config, mode="converge")
    config = config.resolve(fl.vehicles.nmpc.prediction_model, x.dtype)
    return _distributed(fl, jnp.asarray(x), jnp.asarray(t, x.dtype), config, rounds)
