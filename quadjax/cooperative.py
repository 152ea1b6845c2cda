"""The UGV helps (thesis, chapter 6): the ground vehicle as a decision variable of a joint OCP.

The thesis' UGV drives at constant velocity and the quadrotor lands "without any help from the
leader". Here the UGV is a model too, and one NMPC plans both vehicles:

* :class:`UGVModel`: a unicycle, state ``g = [X, Y, psi, s]`` (planar position m, heading rad,
  speed m/s), input ``w = [a, r]`` (acceleration m/s^2, yaw rate rad/s) within the box
  ``|a| <= accel_max``, ``|r| <= yaw_rate_max`` (array fields: vmap and sweep them). A unicycle
  rather than a kinematic bicycle: the deck's path and speed are what the landing sees, and the
  bicycle's steering geometry would add a wheelbase the thesis never gives.
* :class:`CooperativeModel`: the pair as one :class:`quadjax.QuadrotorModel` (17 states, 6
  inputs), the quadrotor written *relative to the deck*: ``[p - c, q, v - v_deck, omega, g]`` with
  ``c = [X, Y, deck]`` the deck centre and ``v_deck = s [cos psi, sin psi, 0]``; inputs the four
  thrusts, then ``w``. The landing error is then the thesis' error on the relative state (the
  reference is ``[0, 0, landing_height]`` at zero relative velocity), the UGV's states follow its
  mission route (the scenario's UGV motion, ``Environment``) with their own weights, and its inputs
  pay their own weight. Every NMPC tool takes it: the box-DDP, the constraints (a tilt limit, the
  deck corridor, which reads the relative state), the RTI closed loop.

The closed loop (:func:`quadjax.simulate` of a scenario built with ``cooperative=True``) flies the
unchanged quadrotor plant; the UGV is integrated (RK4, the command held over the control step)
from the NMPC's ``w``, and the deck the plant sees (contact, ground effect, the reference) moves
along the chord of each step, exact at the control instants (:func:`deck_segment`).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp

from .dynamics import LAYOUT, STATE_DIM, StateLayout, dynamics, position
from .environment import Environment, speed_heading, ugv_position, ugv_velocity_at
from .integrate import rk4_increment
from .model import QuadrotorModel
from .nmpc import NMPCParams, NMPCState, Prepared, blend_weights, nmpc_solve
from .ocp import CostWeights, SolverConfig, shift_guess, zero_multipliers
from .params import QuadParams, hover_thrust
from .validation import concrete, fail, to_float

__all__ = [
    "UGVModel",
    "CooperativeModel",
    "ugv_model",
    "relative_state",
    "mission_route",
    "ugv_start",
    "ugv_plant_init",
    "ugv_plant_step",
    "deck_segment",
    "cooperative_init",
    "cooperative_control",
    "cooperative_feedback",
    "cooperative_prepare",
    "cooperative_prepare_at",
]


class UGVModel(eqx.Module):
    """A unicycle ground vehicle: ``Xdot = s cos psi``, ``Ydot = s sin psi``, ``psidot = r``,
    ``sdot = a``; state ``[X, Y, psi, s]``, input ``[a, r]`` in the box of ``accel_max`` (m/s^2)
    and ``yaw_rate_max`` (rad/s)."""

    accel_max: jax.Array
    yaw_rate_max: jax.Array
    state_dim: ClassVar[int] = 4
    input_dim: ClassVar[int] = 2

    def vector_field(self, g, w):
        return jnp.stack([g[3] * jnp.cos(g[2]), g[3] * jnp.sin(g[2]), w[1], w[0]])

    def step(self, g, w, ts):
        """One RK4 step of length ``ts`` with ``w`` held."""
        return rk4_increment(lambda y: self.vector_field(y, w), g, ts)

    def input_bounds(self):
        """``(lower (2,), upper (2,))`` of ``[a, r]``."""
        hi = jnp.stack([self.accel_max, self.yaw_rate_max])
        return -hi, hi


def ugv_model(accel_max=1.0, yaw_rate_max=0.5) -> UGVModel:
    """A :class:`UGVModel` with limits ``accel_max > 0`` (m/s^2) and ``yaw_rate_max > 0``
    (rad/s), checked (``ValueError`` naming the field)."""
    own = "ugv_model()"
    out = []
    for name, v, unit in (("accel_max", accel_max, "m/s^2"), ("yaw_rate_max", yaw_rate_max, "rad/s")):
        a = to_float(own, name, v, ())
        c = concrete(a)
        if c is not None and not c > 0:
            fail(own, name, v, f"{name} > 0 ({unit})")
        out.append(a)
    return UGVModel(*out)


class CooperativeModel(QuadrotorModel):
    """The quadrotor relative to the deck and the UGV as one model (17 states, 6 inputs).

    State ``[p - c (3), quat_wb (4), v - v_deck (3), omega_b (3), X, Y, psi, s]``, input ``[T (4),
    a, r]``; ``c = [X, Y, deck]`` (the deck height never enters the dynamics), ``v_deck = s [cos
    psi, sin psi, 0]``. The field is the thesis' (2.3.10) at the absolute velocity ``v_rel +
    v_deck`` (drag acts on it), minus the deck's acceleration for the relative velocity, and the
    unicycle. ``ugv`` holds the UGV's input box (:meth:`input_bounds`)."""

    # a factory, so that importing quadjax starts no JAX backend (the CLI's --devices sets
    # XLA_FLAGS before the first one)
    ugv: UGVModel = eqx.field(default_factory=lambda: UGVModel(jnp.asarray(1.0), jnp.asarray(0.5)))
    #: the relative rigid body, then the UGV's ``[X, Y, psi, s]``
    layout: ClassVar[StateLayout] = LAYOUT.extend(("ugv", 4))
    input_dim: ClassVar[int] = 6
    ignored_states = (0, 1, 2, 13, 14)  # neither the relative position nor the UGV's

    def vector_field(self, x, u, params: QuadParams):
        b = self.layout.unpack(x)
        g, w = b["ugv"], u[4:6]
        c, s = jnp.cos(g[2]), jnp.sin(g[2])
        zero = jnp.zeros_like(c)
        v_deck = g[3] * jnp.stack([c, s, zero])
        a_deck = jnp.stack([w[0] * c - g[3] * w[1] * s, w[0] * s + g[3] * w[1] * c, zero])
        uav = LAYOUT.pack(
            position=b["position"],
            quaternion=b["quaternion"],
            velocity=b["velocity"] + v_deck,
            rates=b["rates"],
        )
        f = LAYOUT.unpack(dynamics(uav, u[0:4], params))
        return self.layout.pack(
            position=b["velocity"],
            quaternion=f["quaternion"],
            velocity=f["velocity"] - a_deck,
            rates=f["rates"],
            ugv=self.ugv.vector_field(g, w),
        )

    def input_bounds(self, params: QuadParams):
        lo, hi = self.ugv.input_bounds()
        t_lo = jnp.broadcast_to(params.t_min, (4,))
        t_hi = jnp.broadcast_to(params.t_max, (4,))
        return jnp.concatenate([t_lo, lo.astype(t_lo.dtype)]), jnp.concatenate([t_hi, hi.astype(t_hi.dtype)])


def _deck_point(g, deck_height):
    return jnp.stack([g[0], g[1], deck_height])


def relative_state(x, g, deck_height):
    """The cooperative state (17,) of the quadrotor's absolute state ``x`` (13,) and the UGV's
    ``g`` (4,): ``[p - c, q, v - v_deck, omega, g]``."""
    v_deck = g[3] * jnp.stack([jnp.cos(g[2]), jnp.sin(g[2]), jnp.zeros_like(g[2])])
    b = LAYOUT.unpack(x)
    return CooperativeModel.layout.pack(
        position=b["position"] - _deck_point(g, deck_height),
        quaternion=b["quaternion"],
        velocity=b["velocity"] - v_deck,
        rates=b["rates"],
        ugv=g,
    )


def _heading0(env: Environment):
    _, hx, hy = speed_heading(env.ugv_velocity)
    return jnp.arctan2(hy, hx)


def mission_route(t, env: Environment):
    """The UGV's mission (4,) at time ``t`` (s): where the leader-follower scenario's UGV is
    (:func:`quadjax.environment.ugv_position`), its heading (the initial one, turned at
    ``turn_rate`` after ``maneuver_time``, unwrapped) and speed. Elementwise in ``t``."""
    p = ugv_position(t, env)
    v = ugv_velocity_at(t, env)
    speed = jnp.sqrt(v[0] ** 2 + v[1] ** 2)
    psi = _heading0(env) + env.turn_rate * jnp.maximum(t - env.maneuver_time, 0.0)
    return jnp.stack([p[0], p[1], psi, speed])


def ugv_start(env: Environment):
    """The UGV's state (4,) at ``t = 0``: the mission's."""
    return mission_route(jnp.zeros((), env.ugv_position0.dtype), env)


def ugv_plant_init(g0):
    """The cooperative UGV plant's state (5,) at the start: the UGV's ``[X, Y, psi, s]`` and its
    drivetrain's delivered acceleration ``a`` (0: at rest in its speed)."""
    return jnp.concatenate([g0, jnp.zeros(1, g0.dtype)])


def ugv_plant_step(gp, w, ts, env: Environment, model: UGVModel):
    """One control period of the cooperative UGV's plant from its state ``gp`` (5,) ``[X, Y,
    psi, s, a]`` under the (boxed) command ``w = [a_cmd, r]`` held; returns the next (5,).

    Unlike the joint NMPC's unicycle (``model``), the drivetrain delivers the acceleration with
    a first-order lag, ``a(t) = a_cmd + (a_0 - a_cmd) exp(-t / env.ugv_drive_lag)`` (closed form),
    and the speed stops at ``env.ugv_speed_max`` (no further acceleration there, clipped at the
    period's end). Both 0 (the default): the model's own step, to the bit."""
    tau, vmax = env.ugv_drive_lag, env.ugv_speed_max
    lagged = tau > 0
    safe = jnp.where(lagged, tau, 1.0)
    a0, a_cmd = gp[4], w[0]

    def accel(t):
        return jnp.where(lagged, a_cmd + (a0 - a_cmd) * jnp.exp(-t / safe), a_cmd)

    def field(y):  # [X, Y, psi, s, t]
        a = accel(y[4])
        stop = (vmax > 0) & (y[3] >= vmax) & (a > 0)
        return jnp.stack([y[3] * jnp.cos(y[2]), y[3] * jnp.sin(y[2]), w[1],
                          jnp.where(stop, jnp.zeros_like(a), a), jnp.ones_like(a)])

    y = rk4_increment(field, jnp.concatenate([gp[:4], jnp.zeros(1, gp.dtype)]), ts)
    speed = jnp.where(vmax > 0, jnp.minimum(y[3], vmax), y[3])
    real = jnp.concatenate([y[:3], speed[None], accel(ts)[None]])
    ideal = jnp.concatenate([model.step(gp[:4], w, ts), a_cmd[None]])
    return jnp.where(lagged | (vmax > 0), real, ideal)


def deck_segment(env: Environment, g, g_next, t, ts) -> Environment:
    """``env`` whose UGV moves from ``g`` at ``t`` to ``g_next`` at ``t + ts`` at constant velocity
    (the chord), no manoeuvre: what the plant's contact, ground effect and reference read over one
    control step of the cooperative loop (exact at both ends)."""
    c0 = jnp.stack([g[0], g[1], env.ugv_position0[2]])
    velocity = jnp.stack([(g_next[0] - g[0]) / ts, (g_next[1] - g[1]) / ts, jnp.zeros_like(ts)])
    return eqx.tree_at(
        lambda e: (e.ugv_position0, e.ugv_velocity, e.brake_decel, e.turn_rate),
        env,
        (c0 - t * velocity, velocity, jnp.zeros_like(env.brake_decel),
         jnp.zeros_like(env.turn_rate)),
    )


def horizon_route(t, env: Environment, ts, horizon: int):
    """The mission over the horizon, (N + 1, 4): :func:`mission_route` at ``t + j ts``."""
    times = t + ts * jnp.arange(horizon + 1, dtype=jnp.result_type(t, ts))
    return jax.vmap(lambda s: mission_route(s, env))(times)


def check_cooperative(owner: str, kind: str):
    """A cooperative scenario needs a UGV: not the hover scenario."""
    if kind == "hover":
        fail(owner, "cooperative", True, "a landing scenario (the hover scenario has no UGV)")



def _reference(t, env, landing_height, ts, horizon, dtype):
    """(N + 1, 17): the landing point on the deck at zero relative velocity, then the route."""
    target = jnp.stack([0.0, 0.0, 1.0]).astype(dtype) * landing_height
    level = LAYOUT.pack(
        position=target,
        quaternion=jnp.array([1.0, 0.0, 0.0, 0.0], dtype),
        velocity=jnp.zeros(3, dtype),
        rates=jnp.zeros(3, dtype),
    )
    uav = jnp.broadcast_to(level, (horizon + 1, STATE_DIM))
    return jnp.concatenate([uav, horizon_route(t, env, ts, horizon).astype(dtype)], axis=1), target


def _solve_joint(state: NMPCState, x_rel, xref, target, params: NMPCParams, vehicle: QuadParams,
                 ts, config: SolverConfig):
    q = blend_weights(position(x_rel) - target, params)
    weights = CostWeights(q, params.r, params.terminal_scale * q, params.u_ref)
    return nmpc_solve(state, x_rel, xref, weights, params, vehicle, ts, config)


def cooperative_init(x0, g0, env: Environment, landing_height, params: NMPCParams,
                     vehicle: QuadParams, ts, config: SolverConfig, iters: int = 40) -> NMPCState:
    """The cooperative controller's initial memory: a converged joint solve at ``t = 0`` from the
    hover guess (thrusts) and a UGV that holds its speed and heading."""
    N = config.horizon
    dtype = x0.dtype
    u0 = jnp.concatenate(
        [jnp.full((N, 4), 1.0, dtype) * hover_thrust(vehicle), jnp.zeros((N, 2), dtype)], axis=1
    )
    lam0 = pen0 = None
    if params.constraints:
        lam0 = zero_multipliers(params.constraints, vehicle, N, CooperativeModel.state_dim,
                                CooperativeModel.input_dim, dtype)
        pen0 = jnp.asarray(config.al_penalty, dtype)
    state = NMPCState(u_guess=u0, p_ref_prev=jnp.zeros(3, dtype), model_states=jnp.zeros(0, dtype),
                      multipliers=lam0, penalty=pen0)
    cold = dataclasses.replace(config, max_iters=iters, mode="converge")
    x_rel = relative_state(x0, g0, env.ugv_position0[2])
    xref, target = _reference(jnp.zeros((), dtype), env, landing_height, ts, N, dtype)
    sol, _ = _solve_joint(state, x_rel, xref, target, params, vehicle, ts, cold)
    rti_penalty = None if pen0 is None else jnp.asarray(config.al_rti_penalty, dtype)
    return eqx.tree_at(lambda s: (s.u_guess, s.multipliers, s.penalty), state,
                       (sol.u, sol.multipliers, rti_penalty), is_leaf=lambda a: a is None)


def cooperative_control(state: NMPCState, x, g, t, env: Environment, landing_height,
                        params: NMPCParams, vehicle: QuadParams, ts, config: SolverConfig,
                        x_fallback):
    """One control step of the joint NMPC: the measured quadrotor ``x`` (13,) and UGV ``g`` (4,)
    at time ``t`` -> ``(u (6,) = [thrusts, a, r], next state, result)``, guarded for a batch lane
    as :func:`quadjax.nmpc.nmpc_control` is (a non-finite measurement is replaced by
    ``x_fallback``, a non-finite command by hover-free zeros and the old memory)."""
    dtype = x.dtype
    x_meas = jnp.where(jnp.all(jnp.isfinite(x)), x, x_fallback)
    x_rel = relative_state(x_meas, g, env.ugv_position0[2])
    xref, target = _reference(t, env, landing_height, ts, config.horizon, dtype)
    sol, shifted = _solve_joint(state, x_rel, xref, target, params, vehicle, ts, config)
    nxt = NMPCState(u_guess=shift_guess(sol.u), p_ref_prev=state.p_ref_prev,
                    model_states=state.model_states, **shifted)
    u = sol.u[0]
    ok = jnp.all(jnp.isfinite(u))
    u = jnp.where(ok, u, jnp.zeros_like(u))
    nxt = jax.tree.map(lambda new, old: jnp.where(ok, new, old), nxt, state)
    return u, nxt, jnp.asarray(sol.result._value, jnp.int32)


def cooperative_prepare_at(state: NMPCState, x_rel, t, env: Environment, landing_height,
                           params: NMPCParams, vehicle: QuadParams, ts, config: SolverConfig):
    """The joint real-time iteration from the (predicted) cooperative state ``x_rel`` (17,) at
    time ``t`` as the next feedback law (:class:`quadjax.nmpc.Prepared`: ``u = clip(u0 + K
    (x_rel - x0))`` over the six inputs): the split iteration's preparation, and its first law
    (from the start, after :func:`cooperative_init`). Returns ``(next NMPCState, result)``."""
    xref, target = _reference(t, env, landing_height, ts, config.horizon, x_rel.dtype)
    sol, shifted = _solve_joint(state, x_rel, xref, target, params, vehicle, ts, config)
    nxt = NMPCState(u_guess=shift_guess(sol.u), p_ref_prev=state.p_ref_prev,
                    model_states=state.model_states, prepared=Prepared(sol.u[0], x_rel, sol.K[0]),
                    **shifted)
    return nxt, jnp.asarray(sol.result._value, jnp.int32)


def cooperative_feedback(state: NMPCState, x, g, env: Environment, params: NMPCParams,
                         vehicle: QuadParams, x_fallback):
    """The feedback phase of the joint NMPC's split iteration: the command ``[thrusts, a, r]``
    (6,) of the prepared law for the measured quadrotor ``x`` (13,) and UGV ``g`` (4,), within
    the joint box (:meth:`CooperativeModel.input_bounds`; zero where it is not finite, ``ok``
    false). Returns ``(u (6,), ok, x_rel)``, ``x_rel`` the cooperative state of the measurement
    (a non-finite ``x`` replaced by ``x_fallback``). A few small products: no model, no solve."""
    x_meas = jnp.where(jnp.all(jnp.isfinite(x)), x, x_fallback)
    x_rel = relative_state(x_meas, g, env.ugv_position0[2])
    p = state.prepared
    lo, hi = params.prediction_model.input_bounds(vehicle)
    u = jnp.clip(p.u0 + p.K @ (x_rel - p.x0), lo, hi)
    ok = jnp.all(jnp.isfinite(u))
    return jnp.where(ok, u, jnp.zeros_like(u)), ok, x_rel


def cooperative_prepare(state: NMPCState, x_rel, u, ok, t, env: Environment, landing_height,
                        params: NMPCParams, vehicle: QuadParams, ts, config: SolverConfig):
    """The preparation phase after the joint command ``u`` (6,) for the cooperative state
    ``x_rel`` (17,) at time ``t`` went out: the next instant's state predicted by the joint
    model under ``u``, and the real-time iteration solved from it towards the reference of ``t +
    ts`` (:func:`cooperative_prepare_at`). The controller keeps its memory where the command or
    the new law is not finite. Returns ``(next NMPCState, result)``."""
    x_next = params.prediction_model.step(x_rel, u, vehicle, ts)
    nxt, result = cooperative_prepare_at(state, x_next, t + ts, env, landing_height, params,
                                         vehicle, ts, config)
    ok = ok & jnp.all(jnp.isfinite(nxt.prepared.u0))
    return jax.tree.map(lambda new, old: jnp.where(ok, new, old), nxt, state), result
