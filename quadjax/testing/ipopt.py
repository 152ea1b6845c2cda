"""Independent CasADi + IPOPT reference ("oracle") for the quadrotor NMPC problem.

This module deliberately uses nothing from the rest of ``quadjax``: the model, discretisation
and cost are re-implemented from the written problem description with CasADi
symbolics so that the JAX solver can be checked against an independent code path.
CasADi is imported lazily (``pip install -e ".[verify]"``), so importing this module
never needs it; every function that builds or evaluates a CasADi expression does.

Problem
-------
State  x = [p(3), q(4) (w, x, y, z), v(3), omega(3)]   (13)
Input  u = 4 rotor thrusts [N]                          (4)

    pdot     = v
    qdot     = 0.5 * q (x) (0, omega)                    (Hamilton, scalar first)
    vdot     = R(q) [0, 0, sum(T)] / m - C_d v / m - [0, 0, g]
    omegadot = (P T - omega x (J omega)) / J             (J diagonal)
    P = [[-d, -d, d, d], [d, -d, -d, d], [-c_tau, c_tau, -c_tau, c_tau]],  d = l / sqrt(2)

with rotor thrusts T = u, or, with the optional ground effect in the prediction
(thesis (3.1.9), rotor plane at the centre of mass, flat ground at z = ground_height):

    h = max(p_z - ground_height, 0.8 r)                   (casadi fmax: a kink, no smoothing)
    G = 1 / (1 - rho (r / (4 h))^2)
    T = G u                                               (positive_only=False, the default)
    T = G max(u, 0) + min(u, 0)                           (positive_only=True: lift only)

G is evaluated inside the vector field, i.e. at every RK4 stage.

Discretisation: one classical RK4 step of length ts (zero-order-hold u), then the
quaternion block of the result is renormalised to unit norm.

Cost:
    sum_{k<N} e_k' diag(q) e_k + (u_k - u_ref)' diag(r) (u_k - u_ref)  +  e_N' diag(q_terminal) e_N
    e(x, xref) = [p - p_ref, 1_q - conj(q) (x) q_ref, v - v_ref, omega - omega_ref]

Constraints: t_min <= u_k <= t_max,  x_0 = x0,  x_{k+1} = F(x_k, u_k)  (multiple shooting).

Public API
----------
    solve_ipopt(x0, xref, q, r, q_terminal, ts, *, u_ref=None, params=None,
                t_min=None, t_max=None, u_init=None, x_init=None, tol=1e-10,
                max_iter=3000, ground_effect=None)
        -> dict(u, x, cost, status, success, iterations, solve_time_s)
    build_solver(N, *, tol=1e-10, max_iter=3000, mu_strategy="adaptive", extra_options=None,
                 ground_effect=None)
        -> dict(solver=<casadi nlpsol>, N, nw, ng, x_idx, u_idx, layout)   (cached per key)
    simulate(x0, us, ts, params=None, ground_effect=None) -> (N+1, 13) ndarray  (CasADi map)
    simulate_numpy(x0, us, ts, params=None, ground_effect=None) -> (N+1, 13)   (pure numpy)
    step(x, u, ts, params=None, ground_effect=None),
    continuous_dynamics(x, u, params=None, ground_effect=None)
    cost_numpy(xs, us, xref, q, r, q_terminal, u_ref=None) -> float
    default_params(), resolve_params(params), resolve_ground_effect(ground_effect),
    landing_instance(N=100, ts=0.01)
    solve_ipopt_lag(x0 (17,), xref (N+1, 17), q (17,), r, q_terminal (17,), ts, tau, ...)
        the lag-aware OCP: rotor thrusts as states lagging their commands by tau
    step_lag(x (17,), u, ts, tau, params=None)
    solve_ipopt_cooperative(x0 (17,), xref (N+1, 17), q (17,), r (6,), q_terminal (17,), ts, ...)
        the joint UAV + UGV OCP: [p_rel, q, v_rel, omega, X, Y, psi, s], inputs [T, a, w]

``ground_effect`` is None (off: exactly the model above with T = u) or a dict with any of
``rho`` (8.6), ``rotor_radius`` (0.023 m), ``ground_height`` (0.0 m), ``positive_only``
(False); ``True`` means all defaults.

All problem data (x0, xref, weights, u_ref, ts, model and ground-effect parameters) are
nlpsol parameters ``p``; thrust bounds enter through the nlpsol's runtime ``lbx``/``ubx``.
Either way a change of data never rebuilds the solver: the cache key is (N, tol, max_iter,
options, whether ground effect is on and positive_only).
"""

from __future__ import annotations

import functools
import time
from typing import Any

import numpy as np

from ..dynamics import INPUT_DIM, LAYOUT, STATE_DIM

NX = STATE_DIM
NU = INPUT_DIM
# the state's blocks (the package's layout): CasADi vectors take the same slices
_P, _Q, _V, _W = LAYOUT.position, LAYOUT.quaternion, LAYOUT.velocity, LAYOUT.rates
_TWIST = LAYOUT.span("velocity", "rates")

# Default (Crazyflie) physical parameters.
DEFAULT_PARAMS: dict[str, float] = {
    "m": 0.027,
    "l": 0.042,
    "Jx": 2.4e-5,
    "Jy": 2.4e-5,
    "Jz": 3.2e-5,
    "c_tau": 3.7e-3,
    "C_d": 4e-4,
    "g": 9.81,
}
PARAM_ORDER = ("m", "l", "Jx", "Jy", "Jz", "c_tau", "C_d", "g")
NPARAM = len(PARAM_ORDER)

# Default thrust bounds (Crazyflie hardware limit, as specified: fixed numbers,
# independent of any mass override).
DEFAULT_T_MAX = 2.6 * 0.027 * 9.81 / 4.0
DEFAULT_T_MIN = -DEFAULT_T_MAX


# ----------------------------------------------------------------------------
# Parameters
# ----------------------------------------------------------------------------
def default_params() -> dict[str, float]:
    return dict(DEFAULT_PARAMS)


def resolve_params(params: dict[str, Any] | None = None) -> dict[str, float]:
    """Merge user overrides into the defaults. Accepts ``J`` as a 3-sequence."""
    out = default_params()
    if params:
        for k, val in params.items():
            if k == "J":
                jx, jy, jz = np.asarray(val, dtype=np.float64).reshape(3)
                out["Jx"], out["Jy"], out["Jz"] = float(jx), float(jy), float(jz)
            elif k in out:
                out[k] = float(val)
            else:
                raise KeyError(f"unknown model parameter {k!r}; allowed: {PARAM_ORDER + ('J',)}")
    return out


def _param_vector(params: dict[str, Any] | None) -> np.ndarray:
    pr = resolve_params(params)
    return np.array([pr[k] for k in PARAM_ORDER], dtype=np.float64)


# Ground effect in the prediction, thesis (3.1.9): rho of section 3.1, the Crazyflie's rotor
# radius, flat ground at z = 0; the formula is clamped at z / r = 0.8, below which it diverges.
DEFAULT_GROUND_EFFECT: dict[str, Any] = {
    "rho": 8.6,
    "rotor_radius": 0.023,
    "ground_height": 0.0,
    "positive_only": False,
}
GE_ORDER = ("rho", "rotor_radius", "ground_height")
NGE = len(GE_ORDER)
GE_MIN_RATIO = 0.8


def resolve_ground_effect(ground_effect: dict[str, Any] | bool | None = None):
    """The full ground-effect spec: None (off) or a dict with every key of DEFAULT_GROUND_EFFECT.

    ``None`` and ``False`` switch it off, ``True`` takes the defaults, a dict overrides them.
    Raises ``KeyError`` for an unknown key and ``ValueError`` for ``rho < 0`` or
    ``rotor_radius <= 0``.
    """
    if ground_effect is None or ground_effect is False:
        return None
    out = dict(DEFAULT_GROUND_EFFECT)
    if ground_effect is not True:
        for k, val in dict(ground_effect).items():
            if k not in out:
                raise KeyError(
                    f"unknown ground-effect key {k!r}; allowed: {tuple(DEFAULT_GROUND_EFFECT)}"
                )
            out[k] = bool(val) if k == "positive_only" else float(val)
    if not out["rho"] >= 0.0:
        raise ValueError(f"ground_effect rho = {out['rho']} violates: rho >= 0")
    if not out["rotor_radius"] > 0.0:
        raise ValueError(
            f"ground_effect rotor_radius = {out['rotor_radius']} violates: rotor_radius > 0"
        )
    return out


def _ge_mode(ge: dict[str, Any] | None) -> str | None:
    """The structural part of a resolved spec (what the CasADi graph depends on)."""
    if ge is None:
        return None
    return "positive" if ge["positive_only"] else "all"


def _ge_vector(ge: dict[str, Any]) -> np.ndarray:
    return np.array([ge[k] for k in GE_ORDER], dtype=np.float64)


# ----------------------------------------------------------------------------
# CasADi model (symbolic, parameter vector `theta` ordered as PARAM_ORDER and,
# with ground effect, `ge` ordered as GE_ORDER)
# ----------------------------------------------------------------------------
def _casadi():
    try:
        import casadi
    except ImportError as e:
        raise ImportError(
            "quadjax.testing.ipopt needs CasADi for this function; install it with "
            'pip install -e ".[verify]"'
        ) from e
    return casadi


def _quat_mul(a, b):
    """Hamilton product, scalar first."""
    ca = _casadi()
    aw, ax, ay, az = a[0], a[1], a[2], a[3]
    bw, bx, by, bz = b[0], b[1], b[2], b[3]
    return ca.vertcat(
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _rotmat(qq):
    ca = _casadi()
    w, x, y, z = qq[0], qq[1], qq[2], qq[3]
    return ca.vertcat(
        ca.horzcat(w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)),
        ca.horzcat(2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)),
        ca.horzcat(2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z),
    )


def _ground_effect_thrust(z, u, ge, mode):
    """Rotor thrusts T (4,) from the commands u under (3.1.9) at body height z (CasADi)."""
    ca = _casadi()
    rho, r, z_ground = ge[0], ge[1], ge[2]
    h = ca.fmax(z - z_ground, GE_MIN_RATIO * r)
    gain = 1 / (1 - rho * (r / (4 * h)) ** 2)
    if mode == "positive":
        return gain * ca.fmax(u, 0) + ca.fmin(u, 0)
    return gain * u


def _rhs(x, u, theta, ge=None, mode=None):
    ca = _casadi()
    m, l, jx, jy, jz, c_tau, c_d, g = (theta[i] for i in range(NPARAM))
    p = x[_P]
    qq = x[_Q]
    v = x[_V]
    om = x[_W]
    if mode is not None:
        u = _ground_effect_thrust(p[2], u, ge, mode)
    del p
    d = l / np.sqrt(2.0)
    J = ca.vertcat(jx, jy, jz)

    pdot = v
    qdot = 0.5 * _quat_mul(qq, ca.vertcat(0, om))
    thrust = ca.vertcat(0, 0, u[0] + u[1] + u[2] + u[3])
    vdot = ca.mtimes(_rotmat(qq), thrust) / m - c_d * v / m - ca.vertcat(0, 0, g)
    P = ca.vertcat(
        ca.horzcat(-d, -d, d, d),
        ca.horzcat(d, -d, -d, d),
        ca.horzcat(-c_tau, c_tau, -c_tau, c_tau),
    )
    omdot = (ca.mtimes(P, u) - ca.cross(om, J * om)) / J
    return ca.vertcat(pdot, qdot, vdot, omdot)


@functools.cache
def _model(mode: str | None = None):
    """CasADi functions ``(f, F, E)`` of ground-effect mode None (off), "all" or "positive".

    Off: ``f(x, u, theta)``, ``F(x, u, ts, theta)``; on, each takes ``ge`` (NGE,) last.
    """
    ca = _casadi()
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    ts = ca.SX.sym("ts")
    th = ca.SX.sym("theta", NPARAM)
    if mode is None:
        extra, names, suffix = [], [], ""
    else:
        extra, names, suffix = [ca.SX.sym("ge", NGE)], ["ge"], f"_ge_{mode}"
    xdot = _rhs(x, u, th, ge=extra[0] if extra else None, mode=mode)
    f = ca.Function("f" + suffix, [x, u, th, *extra], [xdot], ["x", "u", "theta", *names], ["xdot"])
    k1 = f(x, u, th, *extra)
    k2 = f(x + 0.5 * ts * k1, u, th, *extra)
    k3 = f(x + 0.5 * ts * k2, u, th, *extra)
    k4 = f(x + ts * k3, u, th, *extra)
    xn = x + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    qn = xn[_Q] / ca.norm_2(xn[_Q])
    xn = ca.vertcat(xn[_P], qn, xn[_TWIST])
    F = ca.Function(
        "F" + suffix, [x, u, ts, th, *extra], [xn], ["x", "u", "ts", "theta", *names], ["x_next"]
    )

    # stage error
    xr = ca.SX.sym("xref", NX)
    qc = ca.vertcat(x[3], -x[4], -x[5], -x[6])
    eq = ca.vertcat(1, 0, 0, 0) - _quat_mul(qc, xr[_Q])
    e = ca.vertcat(x[_P] - xr[_P], eq, x[_V] - xr[_V], x[_W] - xr[_W])
    E = ca.Function("E", [x, xr], [e], ["x", "xref"], ["e"])
    return f, F, E


def _model_args(params, ground_effect):
    """``(mode, extra numeric args)`` of a params dict and a ground-effect spec."""
    ge = resolve_ground_effect(ground_effect)
    mode = _ge_mode(ge)
    return mode, [_param_vector(params)] + ([] if ge is None else [_ge_vector(ge)])


def continuous_dynamics(x, u, params=None, ground_effect=None) -> np.ndarray:
    """xdot = f(x, u) evaluated numerically (CasADi)."""
    mode, args = _model_args(params, ground_effect)
    f = _model(mode)[0]
    return np.asarray(f(np.asarray(x, float), np.asarray(u, float), *args)).reshape(NX)


def step(x, u, ts, params=None, ground_effect=None) -> np.ndarray:
    """One discrete step F(x, u) (RK4 + quaternion renormalisation)."""
    mode, args = _model_args(params, ground_effect)
    F = _model(mode)[1]
    return np.asarray(F(np.asarray(x, float), np.asarray(u, float), float(ts), *args)).reshape(NX)


def simulate(x0, us, ts, params=None, ground_effect=None) -> np.ndarray:
    """Roll out the discrete model from x0 under inputs us (N, 4). Returns (N+1, 13)."""
    x0 = np.asarray(x0, dtype=np.float64).reshape(NX)
    us = np.asarray(us, dtype=np.float64).reshape(-1, NU)
    mode, args = _model_args(params, ground_effect)
    F = _model(mode)[1]
    xs = np.empty((us.shape[0] + 1, NX))
    xs[0] = x0
    for k in range(us.shape[0]):
        xs[k + 1] = np.asarray(F(xs[k], us[k], float(ts), *args)).reshape(NX)
    return xs


# ----------------------------------------------------------------------------
# Pure-numpy model and cost (independent of CasADi; used for verification)
# ----------------------------------------------------------------------------
def _np_quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def _np_err(x, xr):
    qc = np.array([x[3], -x[4], -x[5], -x[6]])
    eq = np.array([1.0, 0.0, 0.0, 0.0]) - _np_quat_mul(qc, xr[_Q])
    return np.concatenate([x[_P] - xr[_P], eq, x[_V] - xr[_V], x[_W] - xr[_W]])


def _np_rhs(x, u, pr, ge=None):
    if ge is not None:
        r = ge["rotor_radius"]
        h = max(x[2] - ge["ground_height"], GE_MIN_RATIO * r)
        gain = 1.0 / (1.0 - ge["rho"] * (r / (4.0 * h)) ** 2)
        u = gain * np.maximum(u, 0.0) + np.minimum(u, 0.0) if ge["positive_only"] else gain * u
    d = pr["l"] / np.sqrt(2.0)
    J = np.array([pr["Jx"], pr["Jy"], pr["Jz"]])
    w, qx, qy, qz = x[_Q]
    R = np.array(
        [
            [w * w + qx * qx - qy * qy - qz * qz, 2 * (qx * qy - w * qz), 2 * (qx * qz + w * qy)],
            [2 * (qx * qy + w * qz), w * w - qx * qx + qy * qy - qz * qz, 2 * (qy * qz - w * qx)],
            [2 * (qx * qz - w * qy), 2 * (qy * qz + w * qx), w * w - qx * qx - qy * qy + qz * qz],
        ]
    )
    P = np.array(
        [[-d, -d, d, d], [d, -d, -d, d], [-pr["c_tau"], pr["c_tau"], -pr["c_tau"], pr["c_tau"]]]
    )
    v, om = x[_V], x[_W]
    qdot = 0.5 * _np_quat_mul(x[_Q], np.array([0.0, *om]))
    vdot = (
        R @ np.array([0.0, 0.0, np.sum(u)]) / pr["m"]
        - pr["C_d"] * v / pr["m"]
        - np.array([0, 0, pr["g"]])
    )
    omdot = (P @ u - np.cross(om, J * om)) / J
    return np.concatenate([v, qdot, vdot, omdot])


def simulate_numpy(x0, us, ts, params=None, ground_effect=None) -> np.ndarray:
    """Pure-numpy rollout (RK4 + quaternion renormalisation); cross-check of simulate()."""
    pr = resolve_params(params)
    ge = resolve_ground_effect(ground_effect)
    us = np.asarray(us, float).reshape(-1, NU)
    xs = np.empty((us.shape[0] + 1, NX))
    xs[0] = np.asarray(x0, float).reshape(NX)
    for k, u in enumerate(us):
        x = xs[k]
        k1 = _np_rhs(x, u, pr, ge)
        k2 = _np_rhs(x + 0.5 * ts * k1, u, pr, ge)
        k3 = _np_rhs(x + 0.5 * ts * k2, u, pr, ge)
        k4 = _np_rhs(x + ts * k3, u, pr, ge)
        xn = x + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        xn[_Q] /= np.linalg.norm(xn[_Q])
        xs[k + 1] = xn
    return xs


def cost_numpy(xs, us, xref, q, r, q_terminal, u_ref=None) -> float:
    xs = np.asarray(xs, float)
    us = np.asarray(us, float)
    xref = np.asarray(xref, float)
    q = np.broadcast_to(np.asarray(q, float), (NX,))
    qT = np.broadcast_to(np.asarray(q_terminal, float), (NX,))
    r = np.broadcast_to(np.asarray(r, float), (NU,))
    ur = np.zeros(NU) if u_ref is None else np.broadcast_to(np.asarray(u_ref, float), (NU,))
    N = us.shape[0]
    J = 0.0
    for k in range(N):
        e = _np_err(xs[k], xref[k])
        du = us[k] - ur
        J += float(e @ (q * e) + du @ (r * du))
    e = _np_err(xs[N], xref[N])
    J += float(e @ (qT * e))
    return J


# ----------------------------------------------------------------------------
# NLP construction (multiple shooting), cached per (N, options, ground-effect mode)
# ----------------------------------------------------------------------------
_SOLVER_CACHE: dict[tuple, dict[str, Any]] = {}


# ----------------------------------------------------------------------------
# State inequalities (written from their definitions, in CasADi)
# ----------------------------------------------------------------------------
#: spec kinds and their numbers:
#:   ("tilt", max_deg)                  cos(max_deg) <= 1 - 2 (q_x^2 + q_y^2)   (body z from vertical)
#:   ("min_altitude", z) / ("max_altitude", z)       z <= p_z  /  p_z <= z
#:   ("speed", v_max)                   |v|^2 <= v_max^2
#:   ("above_deck", margin, slope, h)   height above the deck (z_ref - h) >= margin + slope d,
#:                                      d the horizontal distance to the reference (smooth form:
#:                                      height - margin >= 0 and slope^2 d^2 <= (height - margin)^2)
INEQUALITY_KINDS = ("tilt", "min_altitude", "max_altitude", "speed", "above_deck")

_FROM_CLASS = {
    "TiltLimit": ("tilt", ("max_deg",)),
    "MinAltitude": ("min_altitude", ("z",)),
    "MaxAltitude": ("max_altitude", ("z",)),
    "SpeedLimit": ("speed", ("v_max",)),
    "AboveDeck": ("above_deck", ("margin", "slope", "reference_height")),
}


def inequality_specs(items) -> tuple:
    """Specs ``(kind, numbers...)`` of ``items``: specs themselves, or constraint objects read by
    their class name and fields (``TiltLimit.max_deg``, ...; nothing of quadjax is imported)."""
    out = []
    for item in items or ():
        if isinstance(item, tuple):
            kind, nums = item[0], item[1:]
        else:
            name = type(item).__name__
            if name not in _FROM_CLASS:
                raise ValueError(f"no IPOPT form of the constraint {name}")
            kind, fields = _FROM_CLASS[name]
            nums = tuple(getattr(item, f) for f in fields)
        if kind not in INEQUALITY_KINDS:
            raise ValueError(f"inequality kind {kind!r} not one of {INEQUALITY_KINDS}")
        out.append((kind, *(float(np.asarray(v)) for v in nums)))
    return tuple(out)


def _inequality(spec, x, x_ref) -> list:
    """Rows ``h(x) <= 0`` of one spec at one state (CasADi)."""
    ca = _casadi()
    kind, nums = spec[0], spec[1:]
    if kind == "tilt":
        return [np.cos(np.deg2rad(nums[0])) - (1 - 2 * (x[4] ** 2 + x[5] ** 2))]
    if kind == "min_altitude":
        return [nums[0] - x[2]]
    if kind == "max_altitude":
        return [x[2] - nums[0]]
    if kind == "speed":
        return [ca.sumsqr(x[_V]) - nums[0] ** 2]
    margin, slope, h = nums
    clearance = x[2] - (x_ref[2] - h) - margin
    rows = [-clearance]
    if slope > 0:
        rows.append(slope**2 * ca.sumsqr(x[_P][:2] - x_ref[_P][:2]) - clearance**2)
    return rows


def _param_layout(N: int, ground_effect: bool = False) -> dict[str, slice]:
    sizes = [
        ("x0", NX),
        ("xref", (N + 1) * NX),
        ("q", NX),
        ("r", NU),
        ("q_terminal", NX),
        ("u_ref", NU),
        ("ts", 1),
        ("theta", NPARAM),
    ]
    if ground_effect:
        sizes.append(("ge", NGE))
    out, i = {}, 0
    for name, n in sizes:
        out[name] = slice(i, i + n)
        i += n
    out["_total"] = i
    return out


def build_solver(
    N: int,
    *,
    tol: float = 1e-10,
    max_iter: int = 3000,
    mu_strategy: str = "adaptive",
    extra_options: dict | None = None,
    ground_effect: dict[str, Any] | bool | None = None,
    inequalities: tuple = (),
):
    """Build (or fetch from cache) the multiple-shooting IPOPT solver for horizon N.

    Decision vector w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N]  (size 17N + 13).
    Parameter vector p = [x0, xref (row-major, (N+1)*13), q, r, q_terminal, u_ref, ts, theta]
    where theta = model parameters in PARAM_ORDER, followed, with ground effect, by
    ge = [rho, rotor_radius, ground_height] (GE_ORDER).  Only whether ground effect is on
    and its ``positive_only`` flag shape the solver; its numbers are data in p.
    Constraints g = [x_0 - x0,
    x_{k+1} - F(x_k, u_k) for k < N] == 0.  Thrust bounds t_min/t_max are passed at
    solve time through lbx/ubx (runtime inputs of the nlpsol, no rebuild needed).

    ``extra_options`` is merged verbatim into the nlpsol options dict (prefix IPOPT
    options with "ipopt.").  Note: CasADi's ``jit`` is not practical here (the expanded
    Hessian generates ~40 MB of C).

    ``inequalities``: specs of :func:`inequality_specs` (their numbers are constants of the
    solver, part of the cache key), imposed on the states x_1 .. x_N as rows h(x) <= 0 after g.

    Returns a dict with the nlpsol ("solver"), index arrays and the parameter layout.
    """
    inequalities = tuple(inequalities)
    key = (
        int(N),
        float(tol),
        int(max_iter),
        str(mu_strategy),
        repr(sorted((extra_options or {}).items())),
    )
    mode = _ge_mode(resolve_ground_effect(ground_effect))
    if mode is not None:  # the key of the model without ground effect stays as it was
        key += (mode,)
    if inequalities:
        key += (("ineq",) + inequalities,)
    if key in _SOLVER_CACHE:
        return _SOLVER_CACHE[key]

    ca = _casadi()
    N = int(N)
    lay = _param_layout(N, mode is not None)
    P = ca.MX.sym("p", lay["_total"])
    x0 = P[lay["x0"]]
    xref = ca.reshape(P[lay["xref"]], NX, N + 1)  # column k = xref row k (row-major input)
    qw = P[lay["q"]]
    rw = P[lay["r"]]
    qT = P[lay["q_terminal"]]
    ur = P[lay["u_ref"]]
    ts = P[lay["ts"]]
    th = P[lay["theta"]]
    extra = [] if mode is None else [P[lay["ge"]]]

    nw = N * (NX + NU) + NX
    W = ca.MX.sym("w", nw)
    x_idx = np.array([np.arange(k * (NX + NU), k * (NX + NU) + NX) for k in range(N + 1)])
    u_idx = np.array([np.arange(k * (NX + NU) + NX, k * (NX + NU) + NX + NU) for k in range(N)])
    X = [W[x_idx[k].tolist()] for k in range(N + 1)]
    U = [W[u_idx[k].tolist()] for k in range(N)]

    _, F_disc, err = _model(mode)
    Fmap = F_disc.map(N)
    Emap = err.map(N + 1)
    Xs = ca.horzcat(*X)  # 13 x (N+1)
    Us = ca.horzcat(*U)  # 4 x N
    Xn = Fmap(Xs[:, 0:N], Us, ts, th, *extra)
    Es = Emap(Xs, xref)  # 13 x (N+1)
    dU = Us - ca.repmat(ur, 1, N)

    stage = ca.sum2(ca.mtimes(qw.T, Es[:, 0:N] ** 2)) + ca.sum2(ca.mtimes(rw.T, dU**2))
    term = ca.mtimes(qT.T, Es[:, N] ** 2)
    J = stage + term

    g = ca.vertcat(X[0] - x0, ca.reshape(Xs[:, 1 : N + 1] - Xn, -1, 1))
    h = [_inequality(spec, X[k], xref[:, k]) for k in range(1, N + 1) for spec in inequalities]
    h = [row for rows in h for row in rows]
    if h:
        g = ca.vertcat(g, *h)

    opts = {
        "ipopt.tol": float(tol),
        "ipopt.max_iter": int(max_iter),
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.mu_strategy": mu_strategy,
        # acceptable-termination off: require acceptable_iter consecutive acceptable
        # iterates = 0 disables the heuristic; also set acceptable_tol = tol.
        "ipopt.acceptable_iter": 0,
        "ipopt.acceptable_tol": float(tol),
        "print_time": False,
        # expand the MX graph to SX: much faster function/derivative evaluation
        "expand": True,
    }
    # extra_options are passed verbatim to nlpsol (use the "ipopt." prefix for IPOPT options)
    opts.update(extra_options or {})

    name = f"quad_ms_N{N}" + ("" if mode is None else f"_ge_{mode}") + ("_ineq" if h else "")
    solver = ca.nlpsol(name, "ipopt", {"x": W, "p": P, "f": J, "g": g}, opts)
    entry = {
        "solver": solver,
        "N": N,
        "nw": nw,
        "ng": NX * (N + 1),
        "n_ineq": len(h),
        "x_idx": x_idx,
        "u_idx": u_idx,
        "layout": lay,
    }
    _SOLVER_CACHE[key] = entry
    return entry


def _options(tol, max_iter) -> dict:
    """nlpsol options of the lag and cooperative solvers: IPOPT to ``tol`` (no acceptable-level
    termination), quiet, the MX graph expanded to SX."""
    return {
        "ipopt.tol": float(tol),
        "ipopt.max_iter": int(max_iter),
        "ipopt.print_level": 0,
        "ipopt.sb": "yes",
        "ipopt.acceptable_iter": 0,
        "ipopt.acceptable_tol": float(tol),
        "print_time": False,
        "expand": True,
    }


def _bounds_vec(val, default):
    if val is None:
        val = default
    return np.broadcast_to(np.asarray(val, dtype=np.float64), (NU,)).copy()


def solve_ipopt(
    x0,
    xref,
    q,
    r,
    q_terminal,
    ts,
    *,
    u_ref=None,
    params=None,
    t_min=None,
    t_max=None,
    u_init=None,
    x_init=None,
    tol=1e-10,
    max_iter: int = 3000,
    ground_effect: dict[str, Any] | bool | None = None,
    inequalities=(),
) -> dict[str, Any]:
    """Solve the NMPC OCP with IPOPT (multiple shooting).

    Inputs (numpy, float64): x0 (13,), xref (N+1, 13), q (13,), r (4,), q_terminal (13,),
    ts scalar; u_ref (4,) default zeros; params dict overriding model parameters;
    t_min/t_max scalars or (4,) (default -/+ 2.6*0.027*9.81/4); u_init (N, 4) and
    x_init (N+1, 13) initial guesses.  Default guess: hover thrust m*g/4 everywhere and
    x = forward simulation of that input from x0.  If only u_init is given, x_init is
    its forward simulation.  ground_effect: None (the default: no ground effect, the
    solver and results of the model without it) or a spec of ``resolve_ground_effect``
    (dict of rho, rotor_radius, ground_height, positive_only, or True for the defaults):
    the prediction model then multiplies the rotor thrusts by (3.1.9) at the body height
    (see the module docstring); the default guess is simulated with it.

    inequalities: state constraints on x_1 .. x_N, as specs or constraint objects
    (:func:`inequality_specs`).

    Returns dict: u (N,4), x (N+1,13), cost, status, success, iterations, solve_time_s.
    """
    inequalities = inequality_specs(inequalities)
    x0 = np.asarray(x0, dtype=np.float64).reshape(NX)
    xref = np.asarray(xref, dtype=np.float64)
    if xref.ndim != 2 or xref.shape[1] != NX:
        raise ValueError(f"xref must be (N+1, 13), got {xref.shape}")
    N = xref.shape[0] - 1
    if N < 1:
        raise ValueError("need N >= 1 (xref with at least 2 rows)")
    qv = np.broadcast_to(np.asarray(q, float), (NX,))
    rv = np.broadcast_to(np.asarray(r, float), (NU,))
    qTv = np.broadcast_to(np.asarray(q_terminal, float), (NX,))
    urv = np.zeros(NU) if u_ref is None else np.broadcast_to(np.asarray(u_ref, float), (NU,))
    theta = _param_vector(params)
    pr = resolve_params(params)
    lo = _bounds_vec(t_min, DEFAULT_T_MIN)
    hi = _bounds_vec(t_max, DEFAULT_T_MAX)
    ge = resolve_ground_effect(ground_effect)

    ent = build_solver(N, tol=tol, max_iter=max_iter, ground_effect=ge, inequalities=inequalities)
    lay = ent["layout"]
    pvec = np.zeros(lay["_total"])
    pvec[lay["x0"]] = x0
    pvec[lay["xref"]] = xref.reshape(-1)  # row-major -> column k of reshape(13, N+1)
    pvec[lay["q"]] = qv
    pvec[lay["r"]] = rv
    pvec[lay["q_terminal"]] = qTv
    pvec[lay["u_ref"]] = urv
    pvec[lay["ts"]] = float(ts)
    pvec[lay["theta"]] = theta
    if ge is not None:
        pvec[lay["ge"]] = _ge_vector(ge)

    # initial guess
    if u_init is None:
        u_guess = np.full((N, NU), pr["m"] * pr["g"] / 4.0)
    else:
        u_guess = np.asarray(u_init, dtype=np.float64).reshape(N, NU)
    if x_init is None:
        x_guess = simulate(x0, u_guess, ts, params, ge)
    else:
        x_guess = np.asarray(x_init, dtype=np.float64).reshape(N + 1, NX)

    x_idx, u_idx = ent["x_idx"], ent["u_idx"]
    w0 = np.zeros(ent["nw"])
    w0[x_idx] = x_guess
    w0[u_idx] = u_guess
    lbw = np.full(ent["nw"], -np.inf)
    ubw = np.full(ent["nw"], np.inf)
    lbw[u_idx] = lo
    ubw[u_idx] = hi
    return _run(ent["solver"], w0, pvec, lbw, ubw, ent["ng"], x_idx, u_idx, ent["n_ineq"])


def _run(solver, w0, pvec, lbw, ubw, ng, x_idx, u_idx, n_ineq=0) -> dict[str, Any]:
    """Run an nlpsol (equality constraints g = 0, then ``n_ineq`` rows h <= 0) and return the
    solution dict of solve_ipopt."""
    lbg = np.concatenate([np.zeros(ng), np.full(n_ineq, -np.inf)])
    ubg = np.zeros(ng + n_ineq)
    t0 = time.perf_counter()
    sol = solver(x0=w0, p=pvec, lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
    t1 = time.perf_counter()
    st = solver.stats()
    w = np.asarray(sol["x"]).reshape(-1)
    return {
        "u": w[u_idx].copy(),
        "x": w[x_idx].copy(),
        "cost": float(sol["f"]),
        "status": str(st.get("return_status", "")),
        "success": bool(st.get("success", False)),
        "iterations": int(st.get("iter_count", -1)),
        "solve_time_s": t1 - t0,
    }


# ----------------------------------------------------------------------------
# The lag-aware OCP: rotor thrusts as states (17 states, the commands as inputs)
# ----------------------------------------------------------------------------
NX_LAG = NX + NU


@functools.cache
def _lag_model():
    """CasADi ``F_lag(x (17,), u, ts, theta, tau)`` and ``E_lag(x, xref)`` of the lag OCP.

    Each rotor's thrust T follows its command u as dT/dt = (u - T) / tau, solved exactly over
    the step with u held: T+ = u + (T - u) e, e = exp(-ts / tau); the rigid body takes one RK4
    step (above) with the step's mean thrust u + (T - u) (tau / ts) (1 - e) held, then the
    quaternion is renormalised. The error appends T - T_ref to the 13-vector e.
    """
    ca = _casadi()
    _, F, E = _model(None)
    x = ca.SX.sym("x", NX_LAG)
    u = ca.SX.sym("u", NU)
    ts = ca.SX.sym("ts")
    th = ca.SX.sym("theta", NPARAM)
    tau = ca.SX.sym("tau")
    T = x[NX:]
    e = ca.exp(-ts / tau)
    mean = u + (T - u) * (tau / ts) * (1 - e)
    xn = ca.vertcat(F(x[:NX], mean, ts, th), u + (T - u) * e)
    F_lag = ca.Function("F_lag", [x, u, ts, th, tau], [xn])
    xr = ca.SX.sym("xref", NX_LAG)
    E_lag = ca.Function("E_lag", [x, xr], [ca.vertcat(E(x[:NX], xr[:NX]), T - xr[NX:])])
    return F_lag, E_lag


def step_lag(x, u, ts, tau, params=None) -> np.ndarray:
    """One discrete step of the lag OCP's model (17,) (see :func:`_lag_model`)."""
    F = _lag_model()[0]
    out = F(np.asarray(x, float), np.asarray(u, float), float(ts), _param_vector(params), tau)
    return np.asarray(out).reshape(NX_LAG)


def solve_ipopt_lag(
    x0,
    xref,
    q,
    r,
    q_terminal,
    ts,
    tau,
    *,
    u_ref=None,
    params=None,
    t_min=None,
    t_max=None,
    tol=1e-10,
    max_iter: int = 3000,
) -> dict[str, Any]:
    """Solve the lag-aware OCP with IPOPT (multiple shooting), rotor time constant ``tau > 0``.

    As :func:`solve_ipopt` with 17 states ``[p, q, v, omega, T]``: x0 (17,), xref (N+1, 17),
    q and q_terminal (17,) (the last four weigh ``T - T_ref``), the inputs the thrust commands
    in the box. The guess is hover commands and their forward simulation. Returns the same dict.
    """
    ca = _casadi()
    x0 = np.asarray(x0, dtype=np.float64).reshape(NX_LAG)
    xref = np.asarray(xref, dtype=np.float64)
    if xref.ndim != 2 or xref.shape[1] != NX_LAG or xref.shape[0] < 2:
        raise ValueError(f"xref must be (N+1, {NX_LAG}) with N >= 1, got {xref.shape}")
    if not tau > 0:
        raise ValueError(f"tau = {tau} violates the rule: tau > 0 (s)")
    N = xref.shape[0] - 1
    theta = _param_vector(params)
    pr = resolve_params(params)
    qv = np.broadcast_to(np.asarray(q, float), (NX_LAG,))
    qTv = np.broadcast_to(np.asarray(q_terminal, float), (NX_LAG,))
    rv = np.broadcast_to(np.asarray(r, float), (NU,))
    urv = np.zeros(NU) if u_ref is None else np.broadcast_to(np.asarray(u_ref, float), (NU,))
    F, E = _lag_model()
    key = ("lag", N, float(tol), int(max_iter))
    if key not in _SOLVER_CACHE:
        nw = N * (NX_LAG + NU) + NX_LAG
        W = ca.MX.sym("w", nw)
        np_ = NX_LAG + NX_LAG * (N + 1) + 2 * NX_LAG + 2 * NU + 2 + NPARAM
        P = ca.MX.sym("p", np_)
        i = 0

        def take(n):
            nonlocal i
            out = P[i : i + n]
            i += n
            return out

        p_x0, p_xref = take(NX_LAG), ca.reshape(take(NX_LAG * (N + 1)), NX_LAG, N + 1)
        p_q, p_r, p_qT, p_ur = take(NX_LAG), take(NU), take(NX_LAG), take(NU)
        p_ts, p_tau, p_th = take(1), take(1), take(NPARAM)
        stride = NX_LAG + NU
        x_idx = np.array([np.arange(k * stride, k * stride + NX_LAG) for k in range(N + 1)])
        u_idx = np.array([np.arange(k * stride + NX_LAG, (k + 1) * stride) for k in range(N)])
        Xs = ca.horzcat(*[W[x_idx[k].tolist()] for k in range(N + 1)])
        Us = ca.horzcat(*[W[u_idx[k].tolist()] for k in range(N)])
        Xn = F.map(N)(Xs[:, :N], Us, p_ts, p_th, p_tau)
        Es = E.map(N + 1)(Xs, p_xref)
        dU = Us - ca.repmat(p_ur, 1, N)
        J = (
            ca.sum2(ca.mtimes(p_q.T, Es[:, :N] ** 2))
            + ca.sum2(ca.mtimes(p_r.T, dU**2))
            + ca.mtimes(p_qT.T, Es[:, N] ** 2)
        )
        g = ca.vertcat(Xs[:, 0] - p_x0, ca.reshape(Xs[:, 1:] - Xn, -1, 1))
        opts = _options(tol, max_iter)
        solver = ca.nlpsol(f"quad_lag_N{N}", "ipopt", {"x": W, "p": P, "f": J, "g": g}, opts)
        _SOLVER_CACHE[key] = dict(solver=solver, nw=nw, ng=NX_LAG * (N + 1), x=x_idx, u=u_idx)
    ent = _SOLVER_CACHE[key]
    pvec = np.concatenate(
        [x0, xref.reshape(-1), qv, rv, qTv, urv, [float(ts)], [float(tau)], theta]
    )
    u_guess = np.full((N, NU), pr["m"] * pr["g"] / 4.0)
    x_guess = [x0]
    for k in range(N):
        x_guess.append(step_lag(x_guess[-1], u_guess[k], ts, tau, params))
    w0 = np.zeros(ent["nw"])
    w0[ent["x"]] = np.asarray(x_guess)
    w0[ent["u"]] = u_guess
    lbw = np.full(ent["nw"], -np.inf)
    ubw = np.full(ent["nw"], np.inf)
    lbw[ent["u"]] = _bounds_vec(t_min, DEFAULT_T_MIN)
    ubw[ent["u"]] = _bounds_vec(t_max, DEFAULT_T_MAX)
    return _run(ent["solver"], w0, pvec, lbw, ubw, ent["ng"], ent["x"], ent["u"])


# ----------------------------------------------------------------------------
# The cooperative OCP: the UAV relative to a moving UGV deck (17 states, 6 inputs)
# ----------------------------------------------------------------------------
NX_COOP = NX + 4  # [p_rel, q, v_rel, omega, X, Y, psi, s]
NU_COOP = NU + 2  # [T (4), a, w]


@functools.cache
def _coop_model():
    """CasADi ``F_coop(x (17,), u (6,), ts, theta)`` and ``E_coop(x, xref)`` of the joint OCP.

    The UAV part is the stock ``_rhs`` at the absolute state (p_rel, q, v_rel + v_d, omega) with
    thrusts u[:4] (p never enters it), v_d = s [cos psi, sin psi, 0]; then
    d p_rel = v_rel, d v_rel = vdot_abs - a_d, a_d = [a cos psi - s w sin psi,
    a sin psi + s w cos psi, 0]; the UGV X' = s cos psi, Y' = s sin psi, psi' = w, s' = a.
    One RK4 step of the whole field with u held, then the quaternion renormalised. The error
    is the 13-entry thesis error on x[:13] followed by x[13:] - xref[13:].
    """
    ca = _casadi()
    f13, _, E = _model(None)
    x = ca.SX.sym("x", NX_COOP)
    u = ca.SX.sym("u", NU_COOP)
    ts = ca.SX.sym("ts")
    th = ca.SX.sym("theta", NPARAM)
    psi, s = x[15], x[16]
    a, w = u[4], u[5]
    c, sn = ca.cos(psi), ca.sin(psi)
    v_rel = x[_V]
    v_d = ca.vertcat(s * c, s * sn, 0)
    a_d = ca.vertcat(a * c - s * w * sn, a * sn + s * w * c, 0)
    d_abs = f13(ca.vertcat(x[_P], x[_Q], v_rel + v_d, x[_W]), u[0:NU], th)
    xdot = ca.vertcat(v_rel, d_abs[_Q], d_abs[_V] - a_d, d_abs[_W], s * c, s * sn, w, a)
    f = ca.Function("f_coop", [x, u, th], [xdot])
    k1 = f(x, u, th)
    k2 = f(x + 0.5 * ts * k1, u, th)
    k3 = f(x + 0.5 * ts * k2, u, th)
    k4 = f(x + ts * k3, u, th)
    xn = x + ts / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    xn = ca.vertcat(xn[_P], xn[_Q] / ca.norm_2(xn[_Q]), xn[_V.start : NX_COOP])
    F_coop = ca.Function("F_coop", [x, u, ts, th], [xn])
    xr = ca.SX.sym("xref", NX_COOP)
    E_coop = ca.Function("E_coop", [x, xr], [ca.vertcat(E(x[:NX], xr[:NX]), x[NX:] - xr[NX:])])
    return F_coop, E_coop


def solve_ipopt_cooperative(
    x0,
    xref,
    q,
    r,
    q_terminal,
    ts,
    *,
    u_ref=None,
    params=None,
    t_min=None,
    t_max=None,
    accel_max=1.0,
    yaw_rate_max=1.0,
    tol=1e-10,
    max_iter: int = 3000,
    inequalities=(),
) -> dict[str, Any]:
    """Solve the joint UAV + UGV OCP with IPOPT (multiple shooting).

    State (17): [p_rel (UAV position minus the deck centre [X, Y, h_deck]), q, v_rel (UAV
    velocity minus the deck's [s cos psi, s sin psi, 0]), omega, X, Y, psi, s]; input (6):
    [T (4 rotor thrusts), a (UGV acceleration, m/s^2), w (UGV yaw rate, rad/s)]; model as in
    :func:`_coop_model`. x0 (17,), xref (N+1, 17), q and q_terminal (17,) (the last four weigh
    the plain differences of X, Y, psi, s), r and u_ref (6,) (u_ref default zeros). Box:
    t_min <= T <= t_max (as :func:`solve_ipopt`), |a| <= accel_max, |w| <= yaw_rate_max (None:
    unbounded). ``inequalities`` (:func:`inequality_specs`) act on x_1 .. x_N through their
    first 13 entries, i.e. on the UAV's position and velocity relative to the deck. The guess
    is hover thrust, a = w = 0 and its forward simulation. Returns the dict of solve_ipopt.
    """
    ca = _casadi()
    inequalities = inequality_specs(inequalities)
    x0 = np.asarray(x0, dtype=np.float64).reshape(NX_COOP)
    xref = np.asarray(xref, dtype=np.float64)
    if xref.ndim != 2 or xref.shape[1] != NX_COOP or xref.shape[0] < 2:
        raise ValueError(f"xref must be (N+1, {NX_COOP}) with N >= 1, got {xref.shape}")
    N = xref.shape[0] - 1
    theta = _param_vector(params)
    pr = resolve_params(params)
    qv = np.broadcast_to(np.asarray(q, float), (NX_COOP,))
    qTv = np.broadcast_to(np.asarray(q_terminal, float), (NX_COOP,))
    rv = np.broadcast_to(np.asarray(r, float), (NU_COOP,))
    urv = (
        np.zeros(NU_COOP)
        if u_ref is None
        else np.broadcast_to(np.asarray(u_ref, float), (NU_COOP,))
    )
    F, E = _coop_model()
    key = ("coop", N, float(tol), int(max_iter), inequalities)
    if key not in _SOLVER_CACHE:
        nx, nu = NX_COOP, NU_COOP
        nw = N * (nx + nu) + nx
        W = ca.MX.sym("w", nw)
        P = ca.MX.sym("p", nx + nx * (N + 1) + 2 * nx + 2 * nu + 1 + NPARAM)
        i = 0

        def take(n):
            nonlocal i
            out = P[i : i + n]
            i += n
            return out

        p_x0, p_xref = take(nx), ca.reshape(take(nx * (N + 1)), nx, N + 1)
        p_q, p_r, p_qT, p_ur = take(nx), take(nu), take(nx), take(nu)
        p_ts, p_th = take(1), take(NPARAM)
        stride = nx + nu
        x_idx = np.array([np.arange(k * stride, k * stride + nx) for k in range(N + 1)])
        u_idx = np.array([np.arange(k * stride + nx, (k + 1) * stride) for k in range(N)])
        X = [W[x_idx[k].tolist()] for k in range(N + 1)]
        Xs = ca.horzcat(*X)
        Us = ca.horzcat(*[W[u_idx[k].tolist()] for k in range(N)])
        Xn = F.map(N)(Xs[:, :N], Us, p_ts, p_th)
        Es = E.map(N + 1)(Xs, p_xref)
        dU = Us - ca.repmat(p_ur, 1, N)
        J = (
            ca.sum2(ca.mtimes(p_q.T, Es[:, :N] ** 2))
            + ca.sum2(ca.mtimes(p_r.T, dU**2))
            + ca.mtimes(p_qT.T, Es[:, N] ** 2)
        )
        g = ca.vertcat(Xs[:, 0] - p_x0, ca.reshape(Xs[:, 1:] - Xn, -1, 1))
        h = [
            row
            for k in range(1, N + 1)
            for spec in inequalities
            for row in _inequality(spec, X[k][:NX], p_xref[:NX, k])
        ]
        if h:
            g = ca.vertcat(g, *h)
        opts = _options(tol, max_iter)
        name = f"quad_coop_N{N}" + ("_ineq" if h else "")
        solver = ca.nlpsol(name, "ipopt", {"x": W, "p": P, "f": J, "g": g}, opts)
        _SOLVER_CACHE[key] = dict(
            solver=solver, nw=nw, ng=nx * (N + 1), n_ineq=len(h), x=x_idx, u=u_idx
        )
    ent = _SOLVER_CACHE[key]
    pvec = np.concatenate([x0, xref.reshape(-1), qv, rv, qTv, urv, [float(ts)], theta])
    u_guess = np.zeros((N, NU_COOP))
    u_guess[:, :NU] = pr["m"] * pr["g"] / 4.0
    x_guess = [x0]
    for k in range(N):
        x_guess.append(np.asarray(F(x_guess[-1], u_guess[k], float(ts), theta)).reshape(NX_COOP))
    w0 = np.zeros(ent["nw"])
    w0[ent["x"]] = np.asarray(x_guess)
    w0[ent["u"]] = u_guess
    amax = np.inf if accel_max is None else float(accel_max)
    wmax = np.inf if yaw_rate_max is None else float(yaw_rate_max)
    lo = np.concatenate([_bounds_vec(t_min, DEFAULT_T_MIN), [-amax, -wmax]])
    hi = np.concatenate([_bounds_vec(t_max, DEFAULT_T_MAX), [amax, wmax]])
    lbw = np.full(ent["nw"], -np.inf)
    ubw = np.full(ent["nw"], np.inf)
    lbw[ent["u"]] = lo
    ubw[ent["u"]] = hi
    return _run(ent["solver"], w0, pvec, lbw, ubw, ent["ng"], ent["x"], ent["u"], ent["n_ineq"])


# ----------------------------------------------------------------------------
# Demo / self-check
# ----------------------------------------------------------------------------
def landing_instance(N: int = 100, ts: float = 0.01):
    """Keyword arguments of ``solve_ipopt`` for the landing demo: hover at [2, 0, 5] to hover
    0.05 m above the ground, Table 5.2's far weights (re-typed here: the oracle reads
    nothing of quadjax), q_terminal = 10 q, r = 1, u_ref = hover thrust."""
    x0 = np.array([2, 0, 5, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float64)
    xref = np.tile(
        np.array([0, 0, 0.05, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float64), (N + 1, 1)
    )
    q = np.array([7, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7], dtype=np.float64)
    r = np.ones(4) * 1.0
    qT = q * 10.0
    hover = DEFAULT_PARAMS["m"] * DEFAULT_PARAMS["g"] / 4.0
    u_ref = np.full(4, hover)
    return dict(x0=x0, xref=xref, q=q, r=r, q_terminal=qT, ts=ts, u_ref=u_ref)


def _main():
    """``python -m quadjax.testing.ipopt``: solve the landing demo and check it three ways."""
    inst = landing_instance()
    res = solve_ipopt(**inst)
    times = [res["solve_time_s"]]
    for _ in range(4):
        times.append(solve_ipopt(**inst)["solve_time_s"])
    print(
        f"landing N=100 ts=0.01: cost={res['cost']:.12g} status={res['status']} "
        f"success={res['success']} iterations={res['iterations']} "
        f"median solve time over 5 = {np.median(times) * 1e3:.1f} ms"
    )
    xs = simulate(inst["x0"], res["u"], inst["ts"])
    print(f"  max|simulate(u) - x| = {np.max(np.abs(xs - res['x'])):.3e}")
    c_np = cost_numpy(
        res["x"], res["u"], inst["xref"], inst["q"], inst["r"], inst["q_terminal"], inst["u_ref"]
    )
    print(
        f"  numpy cost = {c_np:.12g}  rel diff = {abs(c_np - res['cost']) / abs(res['cost']):.3e}"
    )
    print(
        f"  u range = [{res['u'].min():.5f}, {res['u'].max():.5f}]  bounds = +/-{DEFAULT_T_MAX:.5f}"
    )


if __name__ == "__main__":
    _main()
