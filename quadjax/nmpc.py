"""The NMPC controller of section 4.2: Q blend (3.1.7), reference estimation (4.2.13-14), warm-started RTI."""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from .constraints import check as check_constraints
from .dynamics import LAYOUT
from .model import QuadrotorModel
from .ocp import CostWeights, SolverConfig, shift_guess, solve_core, zero_multipliers
from .params import QuadParams, hover_thrust
from .reference import estimate_velocity, extrapolate_reference, lead_reference
from .validation import (
    check_finite,
    check_float_dtype,
    check_range,
    check_shape,
    default_float,
    fail,
    to_float,
)

__all__ = [
    "NMPCParams",
    "NMPCState",
    "nmpc_params",
    "blend_weights",
    "nmpc_init",
    "nmpc_step",
    "nmpc_control",
    "nmpc_control_split",
    "nmpc_control_feedback",
    "nmpc_control_prepare",
    "nmpc_feedback",
    "nmpc_prepare",
    "nmpc_prepare_at",
    "Prepared",
    "nmpc_commanded",
    "nmpc_solve",
    "TABLE_5_2_Q_FAR",
    "TABLE_5_2_Q_CLOSE",
]

#: Table 5.2, ordered [c_p(3), c_q(4), c_v(3), c_omega(3)].
TABLE_5_2_Q_FAR = (7.0, 7.0, 1.0, 20.0, 20.0, 20.0, 20.0, 2.0, 2.0, 3.0, 7.0, 7.0, 7.0)
TABLE_5_2_Q_CLOSE = (1000.0, 1000.0, 100.0, 20.0, 20.0, 20.0, 20.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0)


class NMPCParams(eqx.Module):
    """Tuning of the NMPC (arrays: vmap and differentiate them).

    q_far, q_close (13,): the two weight sets blended by (3.1.7). r (4,): input weight (N^-2).
    u_ref (4,): thrust the input cost is measured from (hover of the model by default; zeros is the
    thesis' literal ``u' R u``). terminal_scale: terminal weight = ``terminal_scale * Q(e_p)``
    (the thesis sums stage costs only; 1.0 adds one more stage-like node at the horizon end).
    prediction_model: the equations the NMPC predicts with (:class:`quadjax.QuadrotorModel`, the
    thesis' model, or a subclass); its numbers are the ``QuadParams`` passed next to it.
    constraints: a tuple of :class:`quadjax.constraints.Constraint` imposed on the predicted
    trajectory (none by default: the thesis' NMPC); their numbers are leaves (vmap, sweep).
    reference_lead (s): the age the controller assumes its reference's report has (the UGV's
    report reaching it late, ``Environment.ugv_delay``): the target now is the report moved on
    by the estimated reference velocity over that age, and (4.2.14) extrapolates from there
    (0 by default: the thesis' controller, the report taken as the present).
    """

    q_far: jax.Array
    q_close: jax.Array
    r: jax.Array
    u_ref: jax.Array
    terminal_scale: jax.Array
    prediction_model: QuadrotorModel = QuadrotorModel()
    constraints: tuple = ()
    reference_lead: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)

    def __check_init__(self):
        if not isinstance(self.prediction_model, QuadrotorModel):
            fail(
                "NMPCParams",
                "prediction_model",
                self.prediction_model,
                "a quadjax.QuadrotorModel (or a subclass)",
                TypeError,
            )
        n, m = self.prediction_model.state_dim, self.prediction_model.input_dim
        shapes = {"q_far": (n,), "q_close": (n,), "r": (m,), "u_ref": (m,), "terminal_scale": ()}
        for name, shape in shapes.items():
            a = getattr(self, name)
            check_float_dtype("NMPCParams", name, a)
            check_shape("NMPCParams", name, a, (..., *shape))
            check_finite("NMPCParams", name, a)
            if name != "u_ref":
                check_range("NMPCParams", name, a, f"{name} >= 0", lambda c: c >= 0)
        check_float_dtype("NMPCParams", "reference_lead", self.reference_lead)
        check_finite("NMPCParams", "reference_lead", self.reference_lead)
        check_range("NMPCParams", "reference_lead", self.reference_lead,
                    "reference_lead >= 0 (s)", lambda c: c >= 0)


def nmpc_params(
    vehicle: QuadParams,
    *,
    q_far=TABLE_5_2_Q_FAR,
    q_close=TABLE_5_2_Q_CLOSE,
    r=1.0,
    u_ref="hover",
    terminal_scale=1.0,
    prediction_model: QuadrotorModel | None = None,
    constraints=(),
    reference_lead=0.0,
) -> NMPCParams:
    """Table 5.2 weights with the choices the thesis leaves open (see docs/model_notes.md).

    ``r``: scalar or (4,) input weight; ``u_ref``: ``"hover"`` (the vehicle's ``m g / 4``), ``"zero"`` (the
    thesis' literal ``u' R u``) or an array; ``prediction_model``: the NMPC's model (default: the
    stock :class:`quadjax.QuadrotorModel`). For a model with more than 13 states
    (:class:`quadjax.MotorLagModel`), 13 weights (Table 5.2's) are padded with zeros for the extra
    states (the rotor thrusts are then free to move, only their commands pay ``r``); pass
    ``state_dim`` weights to weigh them. ``constraints``: :class:`quadjax.constraints.Constraint`
    values (e.g. ``(qj.constraints.tilt_limit(10.0),)``), met by the solver's augmented
    Lagrangian, one multiplier update per control step in RTI mode (``SolverConfig.al_rti_iters``).

    Args:
      vehicle: the controller's ``QuadParams`` (its hover thrust is ``u_ref = "hover"``).
      q_far: state weights far from the target, (13,) or ``state_dim`` (Table 5.2).
      q_close: state weights close to the target, (13,) or ``state_dim`` (Table 5.2).
      r: input weight (N^-2), scalar or (4,).
      u_ref: ``"hover"``, ``"zero"`` or (4,) thrusts (N) the input cost is measured from.
      terminal_scale: weight of the terminal node relative to a stage.
      prediction_model: the NMPC's model (default: the stock ``QuadrotorModel``).
      constraints: a tuple of ``quadjax.constraints.Constraint``.
      reference_lead: the age (s, >= 0) the controller assumes its reference's report has.

    Returns:
      NMPCParams: the controller's weights and prediction model.
    """
    own = "nmpc_params()"
    prediction_model = QuadrotorModel() if prediction_model is None else prediction_model
    n, m = prediction_model.state_dim, prediction_model.input_dim
    if isinstance(u_ref, str):
        if u_ref == "hover":
            # the rotors at hover thrust; any further inputs (a UGV's) at zero
            u_ref = jnp.zeros(m, default_float()).at[:4].set(hover_thrust(vehicle))
        elif u_ref == "zero":
            u_ref = jnp.zeros(m)
        else:
            fail(own, "u_ref", u_ref, "'hover', 'zero' or an array of 4 thrusts (N)")
    return NMPCParams(
        q_far=_weights(own, "q_far", q_far, n),
        q_close=_weights(own, "q_close", q_close, n),
        r=jnp.broadcast_to(to_float(own, "r", r, [(), (m,)]), (m,)),
        u_ref=to_float(own, "u_ref", u_ref, (m,)),
        terminal_scale=to_float(own, "terminal_scale", terminal_scale, ()),
        prediction_model=prediction_model,
        constraints=check_constraints(own, constraints),
        reference_lead=to_float(own, "reference_lead", reference_lead, ()),
    )


def _weights(owner, field, w, n):
    """``n`` state weights, or 13 padded with zeros for a model's extra states."""
    shapes = [(n,)] if n == 13 else [(n,), (13,)]
    w = to_float(owner, field, w, shapes, note="[p(3), q(4), v(3), omega(3)]")
    return w if w.shape[-1] == n else jnp.concatenate([w, jnp.zeros(n - 13, w.dtype)])


def extend_reference(xref, params: NMPCParams):
    """The horizon reference (N + 1, 13) extended to the prediction model's states: the extra
    states' reference is ``u_ref`` when they are one per input (rotor thrusts), else zero."""
    extra = params.prediction_model.state_dim - 13
    if not extra:
        return xref
    ref = params.u_ref if extra == params.u_ref.shape[-1] else jnp.zeros(extra, xref.dtype)
    tail = jnp.broadcast_to(ref, (xref.shape[0], extra)).astype(xref.dtype)
    return jnp.concatenate([xref, tail], axis=1)


def blend_weights(position_error, params: NMPCParams):
    """``Q(e_p) = (1 - exp(-|e_p|^2)) Q_far + exp(-|e_p|^2) Q_close`` (3.1.7); ``e_p`` in metres."""
    s = jnp.exp(-jnp.sum(position_error**2))
    return (1.0 - s) * params.q_far + s * params.q_close


class NMPCState(eqx.Module):
    """Controller memory: the warm-start input sequence (N, 4), the previous reference position,
    and ``model_states`` (n - 13,): the prediction model's states beyond the 13 measured ones
    (the rotor thrusts of :class:`quadjax.MotorLagModel`; empty for the stock model), estimated
    from the commands sent (:func:`nmpc_commanded`). With constraints, ``multipliers`` ``(lam (N,
    p), lam_N (p_N,))`` and ``penalty``: the augmented Lagrangian's warm start, shifted with the
    inputs (``None`` without constraints). ``disturbance`` (3,): the filtered force estimate an
    offset-free NMPC predicts with (:class:`quadjax.model.DisturbedModel`; ``None`` otherwise).
    ``plan`` (N + 1, 3): the predicted positions of the last solution shifted one node (what this
    vehicle tells its neighbours it will do from the next instant on: :mod:`quadjax.fleets`);
    ``None`` (not tracked) otherwise."""

    u_guess: jax.Array
    p_ref_prev: jax.Array
    model_states: jax.Array
    multipliers: tuple | None = None
    penalty: jax.Array | None = None
    disturbance: jax.Array | None = None
    plan: jax.Array | None = None
    prepared: Prepared | None = None


class Prepared(eqx.Module):
    """The feedback phase's law of a split real-time iteration (:func:`nmpc_prepare`):
    ``u = clip(u0 + K (x - x0))``, with ``u0`` (4,) the prepared solve's first input, ``x0`` (n,)
    the prediction model's state it was solved from (the predicted state of the instant) and ``K``
    (4, n) the first feedback gain of its LQ subproblem (zero in the directions the thrust box
    clamps)."""

    u0: jax.Array
    x0: jax.Array
    K: jax.Array


def _augment(x, state: NMPCState):
    """The prediction model's state: the measured 13 states, then the controller's estimates."""
    if state.model_states.shape[-1] == 0:
        return x
    return jnp.concatenate([x, state.model_states.astype(x.dtype)])


def nmpc_commanded(
    state: NMPCState, x, u_sent, params: NMPCParams, vehicle: QuadParams, dt
) -> NMPCState:
    """Update the estimate of the unmeasured model states from a command actually sent.

    ``state.model_states`` is propagated by the prediction model over ``dt`` (s) from the
    measured ``x`` (13,) and the estimates, with ``u_sent`` (4,) held: for
    :class:`quadjax.MotorLagModel` the exact rotor lag, so the estimate is what the rotors do if
    the model's ``motor_time_constant`` is right. A no-op for the stock model.
    :func:`nmpc_step` calls it with its own ``u_0`` over ``ts``, also when an L1 adds to the
    command: the L1 makes the plant behave as the nominal model driven by the NMPC's command, so
    the nominal rotor state is the lag of ``u_0`` (driving it with the NMPC + L1 command instead
    makes the NMPC plan against the L1's correction: measured in docs/model_notes.md). Call it
    yourself when the rotors receive something else than ``u_0``.
    """
    if state.model_states.shape[-1] == 0:
        return state
    new = params.prediction_model.step(_augment(x, state), u_sent, vehicle, dt)[13:]
    new = jnp.where(jnp.all(jnp.isfinite(new)), new, state.model_states)  # a frozen lane
    return eqx.tree_at(lambda s: s.model_states, state, new)


def nmpc_init(
    x0, p_ref0, params: NMPCParams, vehicle: QuadParams, ts, config: SolverConfig, iters: int = 40
) -> NMPCState:
    """Initial controller state: a converged solve from the hover guess at the first reference.

    ``p_ref_prev = p_ref0`` (the causal estimator (4.2.13) sees no motion at k = 0).
    """
    N = config.horizon
    dtype = x0.dtype
    extra = params.prediction_model.state_dim - 13
    u0 = jnp.full((N, 4), 1.0, dtype) * hover_thrust(vehicle)
    # the extra states (rotor thrusts) start at the model's hover thrust (the starts are at rest)
    ms0 = jnp.full((extra,), 1.0, dtype) * hover_thrust(vehicle)
    lam0 = pen0 = None
    if params.constraints:
        n = params.prediction_model.state_dim
        lam0 = zero_multipliers(params.constraints, vehicle, N, n, 4, dtype)
        pen0 = jnp.asarray(config.al_penalty, dtype)
    state = NMPCState(u_guess=u0, p_ref_prev=p_ref0, model_states=ms0, multipliers=lam0,
                      penalty=pen0)
    cold = dataclasses.replace(config, max_iters=iters, mode="converge")
    _, _, sol = nmpc_step(state, x0, p_ref0, params, vehicle, ts, cold)
    # the real-time iterations start from the converged multipliers at the RTI penalty (fixed:
    # one multiplier update per control step does the converging)
    rti_penalty = None if pen0 is None else jnp.asarray(config.al_rti_penalty, dtype)
    return NMPCState(u_guess=sol.u, p_ref_prev=p_ref0, model_states=ms0,
                     multipliers=sol.multipliers, penalty=rti_penalty)


def nmpc_step(
    state: NMPCState, x, p_ref, params: NMPCParams, vehicle: QuadParams, ts, config: SolverConfig,
    commanded: bool = True,
):
    """One NMPC control step.

    Estimates the reference velocity (4.2.13), extrapolates the horizon (4.2.14), blends Q from the
    current position error (3.1.7), solves the OCP warm-started from ``state.u_guess`` (in ``config``'s
    mode: ``"rti"`` for the closed loop) and returns ``(u0 (4,), next_state, solution)``; the next
    state holds the shifted solution.

    Args:
      state: the ``NMPCState`` (warm start, previous reference, multipliers).
      x: (13,) measured state.
      p_ref: (3,) target position (m) at this instant.
      params: ``NMPCParams`` (weights, prediction model, constraints).
      vehicle: the controller's ``QuadParams``.
      ts: control sample time (s).
      config: the static ``SolverConfig`` (``mode="rti"`` in the closed loop).
      commanded: update the unmeasured model states with ``u0`` (:func:`nmpc_commanded`); a
        split iteration (:func:`nmpc_prepare`) does it with the command the feedback sent.

    Returns:
      tuple: ``(u0, next_state, solution)``: the (4,) thrust command (N), the next ``NMPCState``
        and the ``OCPSolution``.
    """
    N = config.horizon
    v_hat = estimate_velocity(p_ref, state.p_ref_prev, ts)
    p_now = lead_reference(p_ref, v_hat, params.reference_lead)  # a late report led to now
    xref = extrapolate_reference(p_now, v_hat, ts, N)
    q = blend_weights(x[LAYOUT.position] - p_now, params)
    weights = CostWeights(q, params.r, params.terminal_scale * q, params.u_ref)
    xref = extend_reference(xref.astype(x.dtype), params)
    sol, shifted = nmpc_solve(state, _augment(x, state), xref, weights, params, vehicle, ts, config)
    plan = None if state.plan is None else shift_guess(sol.x[:, 0:3])
    nxt = NMPCState(u_guess=shift_guess(sol.u), p_ref_prev=p_ref, model_states=state.model_states,
                    disturbance=state.disturbance, plan=plan, **shifted)
    if commanded:
        nxt = nmpc_commanded(nxt, x, sol.u[0], params, vehicle, ts)
    return sol.u[0], nxt, sol


def nmpc_solve(state: NMPCState, x, xref, weights, params: NMPCParams, vehicle: QuadParams, ts,
               config: SolverConfig):
    """The OCP of one control step from the prediction model's state ``x``, warm-started from
    ``state``: ``(solution, memory)`` with ``memory`` the constraints' shifted multipliers and
    penalty for the next :class:`NMPCState` (empty without constraints: then the solve is the
    thesis' unconstrained program, to the bit)."""
    if not params.constraints:
        sol = solve_core(x, xref, weights, vehicle, ts, config, state.u_guess,
                         params.prediction_model)
        return sol, {}
    sol = solve_core(x, xref, weights, vehicle, ts, config, state.u_guess, params.prediction_model,
                     params.constraints, state.multipliers, state.penalty)
    lam, lam_N = sol.multipliers
    return sol, dict(multipliers=(shift_guess(lam), lam_N), penalty=sol.penalty)


def nmpc_feedback(state: NMPCState, x, vehicle: QuadParams):
    """The feedback phase of a split real-time iteration: the command (4,) for the measured ``x``
    (13,) from the prepared law (:class:`Prepared`, ``state.prepared``), ``clip(u0 + K (x_aug -
    x0), t_min, t_max)``, ``x_aug`` the measurement with the controller's estimates of the
    unmeasured model states. A few small products: no model, no solve."""
    p = state.prepared
    u = p.u0 + p.K @ (_augment(x, state) - p.x0)
    return jnp.clip(u, vehicle.t_min, vehicle.t_max)


def nmpc_prepare(state: NMPCState, x, u_sent, p_ref, params: NMPCParams, vehicle: QuadParams,
                 ts, config: SolverConfig):
    """The preparation phase of a split real-time iteration, run after the command ``u_sent``
    (4,) for the measurement ``x`` (13,) went out: the unmeasured model states propagated with
    ``u_sent`` (:func:`nmpc_commanded`), the next instant's state predicted by the prediction
    model, the reference extrapolated one step ((4.2.13)-(4.2.14): ``p_ref + (p_ref -
    p_ref_prev)``), and the real-time iteration (:func:`nmpc_step`) solved from them. Returns
    ``(next NMPCState, result)``: the memory with ``prepared`` holding the next feedback law and
    ``p_ref_prev = p_ref`` (the reference of this instant, as reported)."""
    state = nmpc_commanded(state, x, u_sent, params, vehicle, ts)
    x_next = params.prediction_model.step(_augment(x, state), u_sent, vehicle, ts)[:13]
    p_next = p_ref + (p_ref - state.p_ref_prev)
    return nmpc_prepare_at(eqx.tree_at(lambda s: s.p_ref_prev, state, p_ref), x_next, p_next,
                           params, vehicle, ts, config)


def nmpc_prepare_at(state: NMPCState, x, p_ref, params: NMPCParams, vehicle: QuadParams, ts,
                    config: SolverConfig):
    """The real-time iteration from the (predicted) state ``x`` (13,) towards ``p_ref`` as the
    next feedback law (:class:`Prepared`); ``state.p_ref_prev`` is kept. Returns ``(next
    NMPCState, result)``; :func:`nmpc_prepare`'s last part, and the first law of a run (from the
    start, after :func:`nmpc_init`)."""
    _, nxt, sol = nmpc_step(state, x, p_ref, params, vehicle, ts, config, commanded=False)
    prepared = Prepared(sol.u[0], _augment(x, state), sol.K[0])
    nxt = eqx.tree_at(lambda s: (s.p_ref_prev, s.prepared), nxt, (state.p_ref_prev, prepared),
                      is_leaf=lambda a: a is None)
    return nxt, jnp.asarray(sol.result._value, jnp.int32)


def nmpc_control_feedback(state: NMPCState, x, vehicle: QuadParams, x_fallback):
    """The feedback phase of :func:`nmpc_control_split`: ``(u (4,), ok, x_meas)``, the command of
    the prepared law (zero thrust if it is not finite, ``ok`` false) for the measurement (a
    non-finite one replaced by ``x_fallback``)."""
    x_meas = jnp.where(jnp.all(jnp.isfinite(x)), x, x_fallback)
    u = nmpc_feedback(state, x_meas, vehicle)
    ok = jnp.all(jnp.isfinite(u))
    return jnp.where(ok, u, jnp.zeros_like(u)), ok, x_meas


def nmpc_control_prepare(state: NMPCState, x_meas, u, ok, p_ref, params: NMPCParams,
                         vehicle: QuadParams, ts, config: SolverConfig):
    """The preparation phase of :func:`nmpc_control_split` after the command ``u`` went out
    (:func:`nmpc_prepare`); the controller keeps its memory where the command or the new law is
    not finite. Returns ``(next_state, result)``."""
    nxt, result = nmpc_prepare(state, x_meas, u, p_ref, params, vehicle, ts, config)
    ok = ok & jnp.all(jnp.isfinite(nxt.prepared.u0))
    return jax.tree.map(lambda new, old: jnp.where(ok, new, old), nxt, state), result


def nmpc_control_split(state: NMPCState, x, p_ref, params: NMPCParams, vehicle: QuadParams, ts,
                       config: SolverConfig, x_fallback):
    """:func:`nmpc_control` as a split real-time iteration: the feedback phase
    (:func:`nmpc_control_feedback`) gives the command, the preparation phase
    (:func:`nmpc_control_prepare`) the next law. Returns ``(u (4,), next_state, result)``,
    ``result`` the preparation's."""
    u, ok, x_meas = nmpc_control_feedback(state, x, vehicle, x_fallback)
    nxt, result = nmpc_control_prepare(state, x_meas, u, ok, p_ref, params, vehicle, ts, config)
    return u, nxt, result


def nmpc_control(
    state: NMPCState,
    x,
    p_ref,
    params: NMPCParams,
    vehicle: QuadParams,
    ts,
    config: SolverConfig,
    x_fallback,
):
    """The closed loop's control step: :func:`nmpc_step` guarded for a batch lane.

    A non-finite measured state is replaced by ``x_fallback`` before solving; a non-finite command
    is replaced by zero thrust and the controller keeps its previous memory. Returns ``(u (4,),
    next_state, result)`` with ``result`` the solve's ``RESULTS`` code (int32)."""
    x_meas = jnp.where(jnp.all(jnp.isfinite(x)), x, x_fallback)
    u, nxt, sol = nmpc_step(state, x_meas, p_ref, params, vehicle, ts, config)
    ok = jnp.all(jnp.isfinite(u))
    u = jnp.where(ok, u, jnp.zeros_like(u))
    nxt = jax.tree.map(lambda new, old: jnp.where(ok, new, old), nxt, state)
    return u, nxt, jnp.asarray(sol.result._value, jnp.int32)
