"""Linearised stability of the closed loop at hover: which controller survives which rotor lag.

Around hover at a fixed target, with the nominal vehicle, the closed loop of
:mod:`quadjax.closed_loop` is, to first order, a linear map of its carry over one control step

    c(k+1) = A c(k),   c = [x (13), rotor thrust (4), L1: z_hat (6), u_l1 (4), thrust estimate (4),
                            NMPC: estimate of its model's extra states (0 or 4)],

and the loop is locally stable iff the spectral radius ``rho(A) < 1``. ``A`` is the Jacobian of
one step written with the loop's own functions (:func:`quadjax.plant.motor_step`, the plant
model's step, :func:`quadjax.l1.l1_control` / :func:`quadjax.l1.l1_predict`), with the NMPC
replaced by its linearisation ``du_0 = K_0 dx``: at the hover optimum the residuals vanish, so the
Gauss-Newton feedback gain ``K_0`` of the converged OCP (``OCPSolution.K[0]``) is the exact
derivative of the optimal first input with respect to the state (the thrust box is inactive at
hover). One real-time iteration per step gives the same first-order law (a full Gauss-Newton step
solves the local LQ problem exactly from any warm start), so ``A`` is also the RTI loop's.

:func:`loop_matrix` builds ``A`` for a scenario; :func:`spectral_radius` reduces it; both
``jax.vmap`` over scenarios (a grid over ``motor_time_constant`` x ``l1_cutoff``).
docs/model_notes.md ("L1 with lagging rotors") derives what the numbers show.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp

from .closed_loop import Scenario, SimConfig, saturate
from .dynamics import LAYOUT, STATE_DIM, hover_state, motor_step, rigid_body
from .environment import ugv_position, ugv_velocity_at
from .l1 import L1State, l1_control, l1_init, l1_predict
from .nmpc import extend_reference, nmpc_control, nmpc_init
from .ocp import CostWeights, SolverConfig, solve_core
from .params import hover_thrust
from .plant import plant_step, rotor_command
from .reference import landing_target

__all__ = [
    "hover_gain",
    "loop_matrix",
    "spectral_radius",
    "landing_equilibrium",
    "landing_loop_matrix",
    "gain_margins",
]

#: the hover point of the analysis (m): high above any surface (no ground effect)
HOVER_POSITION = (0.0, 0.0, 1.0)


def _hover(sc: Scenario):
    dtype = sc.x0.dtype
    n = sc.nmpc.prediction_model.state_dim
    x13 = hover_state(HOVER_POSITION, dtype)
    h = jnp.full(n - STATE_DIM, 1.0, dtype) * hover_thrust(sc.model)
    return jnp.concatenate([x13, h])


def hover_gain(sc: Scenario, horizon: int = 100, iters: int = 60):
    """``K_0`` (4, n): the NMPC's linear law at hover, ``du_0 = K_0 dx`` (n: its model's states).

    The OCP at the hover target from the hover state with Q_close (the blend (3.1.7) at zero
    position error, where its derivative vanishes), R and u_ref of ``sc.nmpc``, converged; the
    extra states' reference is ``u_ref`` (as :func:`quadjax.nmpc.nmpc_step` sets it)."""
    x_eq = _hover(sc)
    nm = sc.nmpc
    xref = extend_reference(jnp.broadcast_to(rigid_body(x_eq), (horizon + 1, STATE_DIM)), nm)
    weights = CostWeights(nm.q_close, nm.r, nm.terminal_scale * nm.q_close, nm.u_ref)
    config = SolverConfig(horizon=horizon, max_iters=iters).resolve(nm.prediction_model)
    sol = solve_core(x_eq, xref, weights, sc.model, sc.ts, config, None, nm.prediction_model)
    return sol.K[0]


def loop_matrix(sc: Scenario, horizon: int = 100):
    """``A`` of the linearised closed loop at hover over one control step (module docstring).

    Uses ``sc.model`` (the controller's numbers, also its rotor lag for the L1 and a lag-aware
    NMPC), ``sc.plant`` (the plant's, its ``motor_time_constant`` the true lag; its mass should
    equal the model's: hover must be an equilibrium), ``sc.l1`` (``gain = 0``: NMPC alone; the
    estimator's states then stay in ``A`` but do not act) and ``sc.nmpc``. One L1 sample and one
    plant step per control step (``SimConfig``'s defaults); ground effect and faults are off
    (the hover point is 1 m above a flat ground). Differentiable and vmappable in ``sc``."""
    dtype = sc.x0.dtype
    ts = sc.ts
    x_eq = _hover(sc)
    n = x_eq.shape[0]
    K = hover_gain(sc, horizon)
    u_eq = jnp.full(4, 1.0, dtype) * hover_thrust(sc.model)
    l1_eq = l1_init(rigid_body(x_eq), thrust=hover_thrust(sc.model))
    rotors_eq = jnp.full(4, 1.0, dtype) * hover_thrust(sc.plant)
    model = sc.nmpc.prediction_model

    def step(c):
        x, rotors, z_hat, u_l1, l1_thrust, extra = c
        x_aug = jnp.concatenate([x, extra])
        u_mpc = u_eq + K @ (x_aug - x_eq)
        if n > STATE_DIM:  # the NMPC's estimate, propagated with its own command
            extra = model.step(x_aug, u_mpc, sc.model, ts)[STATE_DIM:]
        st = L1State(z_hat, l1_eq.sigma_m, l1_eq.sigma_um, u_l1, l1_thrust)
        st = l1_control(st, x, sc.model, sc.l1, ts)
        u = u_mpc + sc.l1.gain * st.u_l1
        st = l1_predict(st, x, u, sc.model, sc.l1, ts)
        rotors, mean = motor_step(rotors, u, sc.plant, ts)
        x = sc.plant_model.step(x, mean, sc.plant, ts)
        return (x, rotors, st.z_hat, st.u_l1, st.thrust, extra)

    c_eq = (rigid_body(x_eq), rotors_eq, l1_eq.z_hat, l1_eq.u_l1, l1_eq.thrust, x_eq[STATE_DIM:])
    flat, unravel = jax.flatten_util.ravel_pytree(c_eq)
    return jax.jacfwd(lambda f: jax.flatten_util.ravel_pytree(step(unravel(f)))[0])(flat)


def spectral_radius(A):
    """``max |eig(A)|`` (the loop is locally stable iff it is < 1); ``jnp.linalg.eigvals``
    runs on the CPU."""
    return jnp.max(jnp.abs(jnp.linalg.eigvals(A)))


# -- beyond hover: the landing equilibrium, with the RTI's warm start in the loop ----------------
#
# Around hover the NMPC is its converged gain K_0 (zero residuals). On the deck it is not: with
# ground effect the NMPC alone sits 23 mm off its reference (a nonzero residual, so the
# Gauss-Newton gain is no longer the derivative of the optimal input), the L1's estimate is
# nonzero, the deck moves, and the RTI's warm start (the shifted plan, N x 4 numbers) is a state of
# the loop. The functions below linearise the loop's own step, one real-time iteration included,
# at its fixed point in the deck's frame (the loop is invariant under a translation that moves
# the deck with it, so in deck-relative coordinates the landed-at-the-reference flight is a fixed
# point): every state of the carry, nothing replaced by a gain.


def _landing_step(sc: Scenario, config, t0, u_star=None, kappa=1.0):
    """One control step of the closed loop at time ``t0`` in deck-relative coordinates:
    ``c -> (c_next, u_rotor)``, ``c = (x, NMPCState, L1State, rotors)`` with the positions of
    ``x`` and ``p_ref_prev`` relative to the deck at the step's time. ``kappa`` scales the plant
    input's deviation from ``u_star`` (a gain perturbation at the actuators)."""
    ts = sc.ts
    solver_cfg = config.solver
    d0 = ugv_position(t0, sc.env)
    d1 = ugv_position(t0 + ts, sc.env)

    def deck_offset(d):  # the deck's position as a state offset (the other blocks 0)
        z = lambda k: jnp.zeros(k, d.dtype)  # noqa: E731
        return LAYOUT.pack(position=d, quaternion=z(4), velocity=z(3), rates=z(3))

    def step(c):
        x, nm, l1s, rotors = c
        xa = x + deck_offset(d0)
        nm = eqx.tree_at(lambda s: s.p_ref_prev, nm, nm.p_ref_prev + d0)
        p_ref = landing_target(t0, sc.env, sc.landing_height)
        u_mpc, nm_next, _ = nmpc_control(nm, xa, p_ref, sc.nmpc, sc.model, ts, solver_cfg, xa)
        l1s = l1_control(l1s, xa, sc.model, sc.l1, ts)
        u_sat, u_rotor = saturate(u_mpc + sc.l1.gain * l1s.u_l1, sc.model, sc.plant)
        if u_star is not None:
            u_rotor = u_star + kappa * (u_rotor - u_star)
        rotors, mean = motor_step(rotors, rotor_command(u_rotor, sc.plant), sc.plant, ts)
        xn, _ = plant_step(xa, mean, t0, sc.plant_model, sc.plant, sc.env, ts)
        l1s = l1_predict(l1s, xa, u_sat, sc.model, sc.l1, ts)
        nm_next = eqx.tree_at(lambda s: s.p_ref_prev, nm_next, nm_next.p_ref_prev - d1)
        return (xn - deck_offset(d1), nm_next, l1s, rotors), u_rotor

    return step


def landing_equilibrium(sc: Scenario, horizon: int = 100, steps: int = 3000, t0: float = 20.0):
    """The closed loop's fixed point on the landing reference, in the deck's frame.

    From hovering at the landing reference with the deck's velocity (the controller initialised
    as the loop does), ``steps`` control steps of the real loop (one RTI each, L1, ground effect
    of ``sc.env``, the plant ``sc.plant``) with the deck at constant velocity (``sc.env`` without
    a manoeuvre). Returns ``(carry, u_rotor, residual)``: the fixed point, the plant input there
    and ``max |F(c) - c|`` over the last step (small when the loop converged to it)."""
    dtype = sc.x0.dtype
    ts = sc.ts
    config = SimConfig(steps=1, horizon=horizon).resolve(sc.nmpc.prediction_model, dtype)
    t0 = jnp.asarray(t0, dtype)
    d0 = ugv_position(t0, sc.env)
    x0 = LAYOUT.pack(
        position=jnp.stack([0.0, 0.0, 1.0]).astype(dtype) * sc.landing_height,
        quaternion=jnp.array([1.0, 0.0, 0.0, 0.0], dtype),
        velocity=ugv_velocity_at(t0, sc.env),
        rates=jnp.zeros(3, dtype),
    )
    p_prev = landing_target(t0 - ts, sc.env, sc.landing_height)
    nm = nmpc_init(x0.at[LAYOUT.position].add(d0), p_prev, sc.nmpc, sc.model, ts, config.solver,
                   config.init_iters)
    nm = eqx.tree_at(lambda s: s.p_ref_prev, nm, p_prev - d0)
    c = (x0, nm, l1_init(x0, thrust=hover_thrust(sc.model)),
         jnp.full(4, 1.0, dtype) * hover_thrust(sc.plant))
    step = _landing_step(sc, config, t0)
    c, _ = jax.lax.scan(lambda c, _: (step(c)[0], None), c, None, length=steps)
    c_next, u_rotor = step(c)
    residual = jnp.max(jnp.abs(jax.flatten_util.ravel_pytree(c_next)[0]
                               - jax.flatten_util.ravel_pytree(c)[0]))
    return c, u_rotor, residual


def landing_loop_matrix(sc: Scenario, equilibrium, horizon: int = 100, t0: float = 20.0,
                        kappa=1.0):
    """``A`` (d, d): the Jacobian of one step of the real loop (its RTI, warm start, L1, ground
    effect) at ``equilibrium`` (:func:`landing_equilibrium`), the plant input's deviation scaled
    by ``kappa`` (1: the loop as it is)."""
    c, u_star, _ = equilibrium
    config = SimConfig(steps=1, horizon=horizon).resolve(sc.nmpc.prediction_model, sc.x0.dtype)
    step = _landing_step(sc, config, jnp.asarray(t0, sc.x0.dtype), u_star, kappa)
    flat, unravel = jax.flatten_util.ravel_pytree(c)
    return jax.jacfwd(lambda f: jax.flatten_util.ravel_pytree(step(unravel(f))[0])[0])(flat)


def gain_margins(sc: Scenario, equilibrium, kappas, horizon: int = 100, t0: float = 20.0):
    """``rho(A(kappa))`` for each actuator gain of ``kappas`` (an array; vmapped): the loop stays
    stable where it is < 1, and the gain margins are where it crosses 1 on either side of
    ``kappa = 1``."""
    mats = jax.vmap(lambda k: landing_loop_matrix(sc, equilibrium, horizon, t0, k))(
        jnp.asarray(kappas)
    )
    return jnp.max(jnp.abs(jnp.linalg.eigvals(mats)), axis=-1)
