"""L1 adaptive controller at rotor-thrust level (section 4.3, (4.3.1)-(4.3.17)), as pure functions.

The L1 augments the NMPC: every sample ``k`` it compares the measured reduced state
``z = [v_w, omega_b]`` with its own prediction ``z_hat``, turns the prediction error into a
piecewise-constant estimate of the uncertainty (4.3.14), low-pass filters its matched part (4.3.16)
and hands back a thrust correction ``u_L1`` (N, per rotor) to add to the NMPC command.

One sample is two calls, because the applied input depends on ``u_L1``::

    l1 = l1_init(x0)
    # at sample k, with measured state x:
    l1 = l1_control(l1, x, params, l1p, ts)                 # sigma_hat (4.3.14), filter (4.3.16)
    u = jnp.clip(u_nmpc + l1_input(l1, l1p), params.t_min, params.t_max)
    l1 = l1_predict(l1, x, u, params, l1p, ts)              # predictor (4.3.17)
    x = plant(x, u)

Notation (4.3.3)-(4.3.9): ``As = -a I_6`` (Hurwitz for ``a > 0``),
``g(R) = [R e_z / m (x4); J^-1 P]`` (6, 4), ``g_perp(R) = [R e_x / m, R e_y / m; 0]`` (6, 2),
``G = [g, g_perp]`` (6, 6), ``sigma = [sigma_m (4, N), sigma_um (2, N)]``.

Everything here is single-instance and differentiable; batch with ``jax.vmap`` (over states, over
``L1Params``, over ``QuadParams``). Nothing is jitted here: jit the closed loop that calls it.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import LAYOUT, check_input, check_state, motor_step
from .params import QuadParams, torque_map
from .rotations import quat_to_rotmat
from .validation import (
    TS_RULE,
    check_finite,
    check_float_dtype,
    check_range,
    check_real_dtype,
    check_shape,
    concrete,
    default_float,
    to_float,
)

__all__ = [
    "L1Params",
    "L1State",
    "l1_params",
    "l1_init",
    "l1_control",
    "l1_input",
    "l1_predict",
    "input_matrices",
    "nominal_field",
    "MAX_A_TS",
    "LAG_CUTOFF_PRODUCT",
    "default_cutoff",
]

#: Largest ``a * ts`` for which the sampled prediction error is stable. With the Euler predictor
#: (4.3.17) and the law (4.3.14) the error obeys ``z~(k+1) = c z~(k) - ts G sigma`` with
#: ``c(a ts) = 1 - a ts - a ts / expm1(a ts)``; ``|c| < 1`` iff ``a ts < 1.5936...``.
MAX_A_TS = 1.5936242600400401

_DEFAULT_A = 1.0
_DEFAULT_CUTOFF = 15.0
#: the default cutoff with lagging rotors: ``min(15, LAG_CUTOFF_PRODUCT / tau)`` rad/s; the L1
#: then stays stable with the plant's lag 1.5x the model's (docs/model_notes.md)
LAG_CUTOFF_PRODUCT = 0.3


_L1_FIELDS = ("a", "cutoff", "gain")


class L1Params(eqx.Module):
    """Tuning of the L1 adaptive controller (arrays only: vmap and differentiate freely).

    Fields:
      a: predictor rate (1/s), scalar; ``As = -a I_6`` of (4.3.6), Hurwitz iff ``a > 0``.
      cutoff: cut-off ``omega_co`` (rad/s) of the first-order low-pass ``C(s)`` of (4.3.15),
        (4.3.16).
      gain: blend of the adaptive input, ``u = u_NMPC + gain * u_L1``: 1.0 on, 0.0 off, so runs with
        and without the L1 vmap together. With ``gain = 0`` the estimator still runs.

    Rules, checked on construction with concrete values (``ValueError`` naming the field, its value
    and the rule): every field finite; ``a > 0`` (As Hurwitz); ``cutoff > 0``; ``0 <= gain <= 1``.
    Every field is a floating array (``TypeError`` otherwise; ``l1_params`` converts Python
    numbers). Tracers (inside ``jit``/``vmap``/``grad``) are not checked. Any array shape passes
    (a batch to vmap over), but every kernel expects scalars; ``l1_params`` builds scalars only.
    The stability rule ``a * ts < MAX_A_TS`` involves the sample time and is checked by
    ``l1_control`` / ``l1_predict`` (and by ``scenario()``, which knows both).
    """

    a: jax.Array
    cutoff: jax.Array
    gain: jax.Array

    def __check_init__(self):
        owner = "L1Params"
        for name in _L1_FIELDS:
            check_float_dtype(owner, name, getattr(self, name))
            check_finite(owner, name, getattr(self, name))
        check_range(owner, "a", self.a, "a > 0 (As = -a I must be Hurwitz)", lambda v: v > 0)
        check_range(
            owner,
            "cutoff",
            self.cutoff,
            "cutoff > 0 (rad/s, first-order low-pass)",
            lambda v: v > 0,
        )
        check_range(
            owner,
            "gain",
            self.gain,
            "0 <= gain <= 1 (1.0 = L1 on, 0.0 = off)",
            lambda v: (v >= 0) & (v <= 1),
        )


def default_cutoff(vehicle: QuadParams | None = None):
    """The default L1 cutoff (rad/s) for the controller's ``vehicle`` (its ``QuadParams``): 15 rad/s,
    lowered to ``LAG_CUTOFF_PRODUCT / tau`` for rotors that lag by
    ``tau = vehicle.motor_time_constant``.

    With the predictor driven by the lagged thrust (:func:`l1_predict`) a known lag leaves the
    L1's loop open and any cutoff stable; a lag error closes it again through
    ``C(s) (M_true(s) - M_model(s))``, which peaks near ``omega ~ 1 / tau``. The rule keeps the
    filter ``C`` below that band: with the plant's lag 1.5x the model's, the linearised loop
    (:mod:`quadjax.stability`) stays stable wherever the NMPC alone is (docs/model_notes.md,
    "L1 with lagging rotors"). Traceable in ``vehicle``."""
    if vehicle is None:
        return _DEFAULT_CUTOFF
    tau = jnp.asarray(vehicle.motor_time_constant)
    safe = jnp.where(tau > 0, tau, 1.0)
    return jnp.where(
        tau > 0, jnp.minimum(_DEFAULT_CUTOFF, LAG_CUTOFF_PRODUCT / safe), _DEFAULT_CUTOFF
    )


def l1_params(a=_DEFAULT_A, cutoff=None, gain=1.0, vehicle: QuadParams | None = None) -> L1Params:
    """``L1Params`` with defaults tuned for ``ts = 0.01`` s (the thesis' Ts, Table 5.2).

    Values are real scalars (Python ints too; batch with ``jax.vmap``) and become arrays of the
    default float dtype. The thesis' Table 5.3 values did not survive,
    so the defaults are derived (section 5.2 only says ``As`` is ``-a I`` tuned by hand and
    ``omega_co`` is "the highest cutoff that allowed a relatively smooth controller output"):
    * ``a = 1.0`` 1/s. With the piecewise-constant law (4.3.14) the prediction error is cancelled
      every sample whatever ``a`` is (``z~(k+1) ~ -(a ts / 2) z~(k) - ts G sigma``), so ``a`` does
      not set the estimation speed (``ts`` does). What it sets is the steady-state bias of the law:
      a constant uncertainty is estimated as ``exp(-a ts) sigma``, 1 % low at ``a ts = 0.01``, the
      same ``|As| ts`` as L1Quad's velocity channel (``As = -5 I`` at 500 Hz, Wu et al. 2023).
      Stability needs ``a ts < MAX_A_TS = 1.59`` (``a < 159`` at 100 Hz), far away.
    * ``cutoff = 15.0`` rad/s (2.4 Hz, time constant 67 ms, compensation settled in ~0.33 s). It
      sits 21x below the Nyquist rate ``pi / ts = 314`` rad/s, so the filter, not the ``1 / ts``
      gain of (4.3.14), shapes the output, and several times faster than the NMPC's closed-loop
      position dynamics (time scale ~1 s, its horizon), so the L1 removes a disturbance before the
      NMPC fights it. "Smooth" made quantitative: the ground effect (3.1.9) is a multiplicative
      thrust error ``K = T_out / T_in - 1`` (up to 5.2 at the z/r = 0.8 clamp with rho = 8.6) seen
      one sample late, giving the loop pole ``exp(-w ts) - (1 - exp(-w ts)) K``; it stays positive
      (no sample-to-sample ringing) for ``K < 6.2`` at ``w = 15`` and stable for ``K < 13``. At
      ``w = 20`` the pole turns negative for ``K > 4.5``, inside the ground-effect range.

    For a sub-stepped L1 (smaller ``ts``) both stay valid; ``a`` may then be raised in proportion.

    ``vehicle``: the controller's ``QuadParams``; ``cutoff=None`` (the default) then takes
    :func:`default_cutoff` ``(vehicle)``: 15 rad/s for instant thrust, ``min(15, 0.3 / tau)`` for
    rotors lagging by ``tau = vehicle.motor_time_constant`` (e.g. 6 rad/s at 50 ms). Raises ``ValueError`` as ``L1Params`` does, and for a non-scalar value; ``TypeError`` for a
    bool, complex or non-numeric value.

    Args:
      a: ``As = -a I`` (1/s), > 0 with ``a * ts < MAX_A_TS``.
      cutoff: low-pass cutoff (rad/s), > 0; ``None``: ``default_cutoff(vehicle)``.
      gain: blend of the adaptive input, in [0, 1] (1 on, 0 off).
      vehicle: the controller's ``QuadParams`` (for ``cutoff=None``).

    Returns:
      L1Params: the L1's parameters, arrays of the default float dtype.

    Raises:
      ValueError: a value breaking a rule of ``L1Params``, or a non-scalar value.
      TypeError: a bool, complex or non-numeric value.
    """
    dtype = default_float()
    if vehicle is not None and not isinstance(vehicle, QuadParams):
        raise TypeError(f"l1_params(vehicle={vehicle!r}): vehicle must be a QuadParams")
    cutoff = default_cutoff(vehicle) if cutoff is None else cutoff
    values = dict(a=a, cutoff=cutoff, gain=gain)
    return L1Params(**{k: to_float("L1Params", k, v, (), dtype) for k, v in values.items()})


class L1State(eqx.Module):
    """State of the L1 between samples.

    Fields:
      z_hat (6,): predicted reduced state ``[v_w (m/s, world), omega_b (rad/s, body)]`` (4.3.17).
      sigma_m (4,): matched uncertainty estimate in rotor-thrust units (N per rotor) (4.3.14).
      sigma_um (2,): unmatched estimate (N), body-x and body-y force ``[zeta_x, zeta_y]`` (4.3.1).
      u_l1 (4,): filtered adaptive input (N per rotor) (4.3.16), before ``L1Params.gain``.
      thrust (4,) or None: the L1's estimate of the rotor thrusts (N), propagated from the
        commands by the model's rotor lag (``QuadParams.motor_time_constant``,
        :func:`quadjax.dynamics.motor_step`); the predictor is driven by it (see
        :func:`l1_predict`). ``None``: the predictor is driven by the command (the thesis' L1).
    """

    z_hat: jax.Array
    sigma_m: jax.Array
    sigma_um: jax.Array
    u_l1: jax.Array
    thrust: jax.Array | None = None


def _check_l1_state(state: L1State):
    shapes = {"z_hat": (6,), "sigma_m": (4,), "sigma_um": (2,), "u_l1": (4,), "thrust": (4,)}
    for name, shape in shapes.items():
        if getattr(state, name) is None:
            continue
        check_shape("L1State", name, getattr(state, name), shape, "(batch with jax.vmap)")


def _check_ts(ts, l1p: L1Params, owner: str):
    check_real_dtype(owner, "ts", ts)
    check_shape(owner, "ts", ts, (), "(a scalar sample time in s; batch with jax.vmap)")
    check_finite(owner, "ts", ts)
    check_range(owner, "ts", ts, TS_RULE, lambda v: v > 0)
    t, a = concrete(ts), concrete(l1p.a)
    if t is not None and a is not None and np.shape(a) == () and not a * t < MAX_A_TS:
        raise ValueError(
            f"L1Params.a * ts = {float(a)} * {float(t)} = {float(a * t)!r} violates the rule: "
            f"a * ts < {MAX_A_TS:.4f} (stability of the sampled prediction error)"
        )


def l1_init(x, dtype=None, thrust=None) -> L1State:
    """Initial L1 state: ``z_hat = [v_w, omega_b]`` of the (13,) state ``x``, zeros elsewhere.

    ``dtype`` defaults to ``x``'s (floating) dtype. ``thrust``: ``None`` (the thesis' L1, its
    predictor driven by the command) or the rotors' initial thrust (scalar or (4,), N): the L1
    then tracks the lagged thrust (:func:`l1_predict`). Raises ``ValueError`` unless ``x`` is (13,).
    """
    check_state(x)
    x = jnp.asarray(x)
    if dtype is None:
        dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else default_float()
    return L1State(
        z_hat=x[LAYOUT.span("velocity", "rates")].astype(dtype),
        sigma_m=jnp.zeros(4, dtype),
        sigma_um=jnp.zeros(2, dtype),
        u_l1=jnp.zeros(4, dtype),
        thrust=None if thrust is None else jnp.broadcast_to(jnp.asarray(thrust, dtype), (4,)),
    )


def input_matrices(x, params: QuadParams):
    """Input matrices ``(g, g_perp)`` of (4.3.5) at the attitude of ``x``, rotor-thrust level.

    ``g`` (6, 4): column ``i`` is ``[R e_z / m; J^-1 P_i]`` (thrust of rotor ``i`` along the body z
    axis, expressed in the world frame, and its body torque). ``g_perp`` (6, 2):
    ``[R e_x / m, R e_y / m; 0]``, forces along body x and y. ``[g, g_perp]`` is invertible for any
    attitude (``R`` orthogonal, the mixer ``[1^T; P]`` full rank).
    Differentiable in ``x`` and ``params``.
    """
    check_state(x)
    R = quat_to_rotmat(x[LAYOUT.quaternion])
    m = params.mass
    P_over_J = torque_map(params) / params.inertia[:, None]
    g = jnp.concatenate([jnp.tile(R[:, 2:3] / m, (1, 4)), P_over_J], axis=0)
    g_perp = jnp.concatenate([R[:, 0:2] / m, jnp.zeros((3, 2), R.dtype)], axis=0)
    return g, g_perp


def _drift(x, params: QuadParams):
    """Input-free part of (4.3.4): ``[-g e3 - C_d v / m; -J^-1 (omega x J omega)]`` (6,)."""
    v, w = x[LAYOUT.velocity], x[LAYOUT.rates]
    J = params.inertia
    acc = (-params.drag / params.mass) * v
    acc = acc.at[2].add(-params.gravity)
    return jnp.concatenate([acc, -jnp.cross(w, J * w) / J])


def nominal_field(x, u, params: QuadParams):
    """Nominal reduced dynamics ``f(x, u) = drift(x) + g(R) u`` (4.3.4), (6,) ``[dv_w, domega_b]``.

    ``u`` (4,): rotor thrusts (N). Equal to the velocity and rate blocks of
    ``dynamics(x, u, params)``; written through ``g`` so the affine structure the L1 relies on,
    ``f(u_NMPC) + g u_L1 = f(u_NMPC + u_L1)``, is explicit.
    """
    check_state(x)
    check_input(u)
    g, _ = input_matrices(x, params)
    return _drift(x, params) + g @ u


def l1_control(state: L1State, x, params: QuadParams, l1p: L1Params, ts) -> L1State:
    """Adaptation law (4.3.14) and low-pass filter (4.3.16) at one sample: the first half of a step.

    Args:
      state: ``L1State`` carried from the previous ``l1_predict``.
      x: (13,) measured state at this sample.
      params: the model's ``QuadParams`` (m, J, P, C_d, g).
      l1p: ``L1Params`` (scalars ``a``, ``cutoff``; ``gain`` unused here).
      ts: sample time (s), scalar, may be traced.

    Returns the new ``L1State`` (``z_hat`` unchanged) with
    ``z~ = z_hat - z``, ``sigma_hat = -G^-1 Phi^-1 mu``, ``Phi = As^-1 (e^{As ts} - I)``,
    ``mu = e^{As ts} z~``; for ``As = -a I`` this is ``sigma_hat = -(a / expm1(a ts)) G^-1 z~``
    (``G^-1`` applied with ``jnp.linalg.solve``), split into ``sigma_m`` (first 4) and ``sigma_um``
    (last 2), and ``u_l1 = u_l1_prev e^{-w ts} - sigma_m (1 - e^{-w ts})``, ``w = cutoff``.
    The input to add to the NMPC command is ``l1_input(state, l1p) = gain * u_l1``.

    A constant uncertainty ``sigma`` is estimated as ``exp(-a ts) sigma`` in steady state (the law
    is exact for the sampled error dynamics; the bias is the one-sample look-ahead ``mu``).
    Differentiable in every array argument (``a``, ``cutoff``, ``ts``, model parameters, ``x``).
    Raises ``ValueError`` at trace time for wrong shapes, and for concrete ``ts <= 0`` or
    ``a ts >= MAX_A_TS``.
    """
    check_state(x)
    _check_l1_state(state)
    _check_ts(ts, l1p, "l1_control()")
    z_tilde = state.z_hat - x[LAYOUT.span("velocity", "rates")]
    g, g_perp = input_matrices(x, params)
    G = jnp.concatenate([g, g_perp], axis=1)
    a = l1p.a
    phi_inv_mu = (a / jnp.expm1(a * ts)) * z_tilde
    sigma_hat = -jnp.linalg.solve(G, phi_inv_mu)
    sigma_m, sigma_um = sigma_hat[:4], sigma_hat[4:]
    decay = -l1p.cutoff * ts
    u_l1 = state.u_l1 * jnp.exp(decay) + sigma_m * jnp.expm1(decay)
    return L1State(
        z_hat=state.z_hat, sigma_m=sigma_m, sigma_um=sigma_um, u_l1=u_l1, thrust=state.thrust
    )


def l1_input(state: L1State, l1p: L1Params):
    """Adaptive thrust (4,) (N per rotor) to add to the NMPC command: ``gain * u_l1`` (4.3.15)."""
    _check_l1_state(state)
    return l1p.gain * state.u_l1


def l1_predict(state: L1State, x, u_applied, params: QuadParams, l1p: L1Params, ts) -> L1State:
    """Forward-Euler step of the state predictor (4.3.17): the second half of a sample.

    Args:
      state: the ``L1State`` returned by ``l1_control`` at this sample.
      x: (13,) the same measured state given to ``l1_control``.
      u_applied: (4,) rotor thrusts (N) actually commanded, after saturation.
      params: as for ``l1_control``.
      l1p: as for ``l1_control``.
      ts: as for ``l1_control``.

    Returns the state with ``z_hat <- z_hat + ts [f(x, u_applied) + g sigma_m + g_perp sigma_um
    + As z~]``, ``z~ = z_hat - z``. This is (4.3.6) with the total applied input: the thesis
    writes ``f(u_NMPC) + g u_L1``, equal to ``f(u_NMPC + u_L1)`` because ``f`` is affine in ``u``;
    using the saturated input keeps the predictor consistent with what the rotors were told when
    the box is active.

    With lagging rotors (``state.thrust`` not ``None``) the predictor is driven by the thrust
    the rotors produce, not by the command: ``state.thrust`` follows ``u_applied`` by the
    model's lag (:func:`quadjax.dynamics.motor_step` with ``params.motor_time_constant``) and the
    predictor integrates its mean over the step. The estimate ``sigma`` then holds the
    uncertainty only, not the lag (see docs/model_notes.md, "L1 with lagging rotors"); with
    ``motor_time_constant = 0`` the mean is ``u_applied`` to the bit. Differentiable in every
    array argument. Raises ``ValueError`` as ``l1_control`` does.
    """
    check_state(x)
    check_input(u_applied, "u_applied")
    _check_l1_state(state)
    _check_ts(ts, l1p, "l1_predict()")
    z_tilde = state.z_hat - x[LAYOUT.span("velocity", "rates")]
    g, g_perp = input_matrices(x, params)
    thrust = state.thrust
    if thrust is not None:
        thrust, u_applied = motor_step(thrust, u_applied, params, ts)
    z_hat_dot = (
        _drift(x, params)
        + g @ (u_applied + state.sigma_m)
        + g_perp @ state.sigma_um
        - l1p.a * z_tilde
    )
    state = eqx.tree_at(lambda s: s.z_hat, state, state.z_hat + ts * z_hat_dot)
    if thrust is None:
        return state
    return eqx.tree_at(lambda s: s.thrust, state, thrust)
