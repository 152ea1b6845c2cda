"""Models as values: the vehicle's equations as an ``equinox.Module`` that the solver and the loop take.

:class:`QuadrotorModel` is the thesis' model (2.3.10), (3.1.2)-(3.1.4), (4.3.1) with its RK4 step
(4.1.5). Everything the NMPC solver needs (the discrete step, its Jacobians, rollouts) comes from
the model, with JAX defaults derived from :meth:`QuadrotorModel.vector_field`. To change the
prediction model, subclass it and override ``vector_field``::

    class GroundEffectModel(qj.QuadrotorModel):
        ignored_states = (0, 1)          # the field reads the height p_z, not p_x, p_y

        def vector_field(self, x, u, params):
            return qj.dynamics(x, u * qj.ground_effect(x[2], params), params)

    qj.solve_ocp(x0, xref, weights, params, ts, model=GroundEffectModel())

What a model declares, the solver uses and never assumes:

* ``ignored_states``: the state indices the vector field does not read (the position, for the
  stock model). Their columns of the step Jacobian are unit columns, so the solver pushes no
  tangents through them. A subclass that overrides ``vector_field`` without declaring
  ``ignored_states`` gets ``()`` (plain ``jax.jacfwd``): a wrong declaration is the only way to get
  a wrong Jacobian, and :func:`check_model` tests a declaration numerically.
* ``kernels()``: compiled step-Jacobian and rollout kernels (C++, CPU). The exact stock class has
  hand-written ones; any other model gets kernels generated from its own ``step`` and
  ``step_jacobian`` (:mod:`quadjax.generated_model`), or may override ``kernels`` with its own. At
  first use (outside ``jit``) :func:`native_kernels` checks a model's kernels against its JAX step
  on random stages and refuses them, with a warning naming the model and the reason, if they
  disagree or (generated ones) do not lower.

A model holds no tuning numbers (those are in ``QuadParams``); a subclass may have array fields
(a wind field's coefficients, say), which are leaves of the pytree and so can be vmapped and
differentiated like any parameter.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .dynamics import INPUT_DIM, LAYOUT, StateLayout, dynamics, motor_step, position, rigid_body
from .environment import ground_effect
from .integrate import renormalize, rk4_increment
from .mpc import ddp
from .params import QuadParams, crazyflie
from .validation import default_float

__all__ = [
    "QuadrotorModel",
    "GroundEffectModel",
    "MotorLagModel",
    "DisturbedModel",
    "ModelKernels",
    "native_kernels",
    "check_model",
]


#: Where ``QuadrotorModel.kernels()`` finds compiled kernels, filled in by the kernel modules when
#: ``quadjax`` imports them (so this module imports neither): ``"stock"`` the stock class's
#: hand-written kernels (:mod:`quadjax.native_model`), ``"generated"`` a function ``model ->
#: ModelKernels | None`` for any other class and ``"probe"`` the instance its first-use check runs
#: on (:mod:`quadjax.generated_model`). Empty: every model runs on the JAX path.
KERNEL_PROVIDERS: dict = {}


class ModelKernels(eqx.Module):
    """Compiled replacements of a model's JAX functions, each bound to return what the reference
    returns (to round-off) and to differentiate as the reference does (``jax.custom_jvp``).

    ``stage_jacobians(xs (N, n), us (N, m), (params, ts)) -> F (N, n, n + m)`` (reference
    :func:`quadjax.mpc.ddp.stage_jacobians` of ``model.step_jacobian``);
    ``policy_rollout(xs, us, ks, Ks, lower, upper, alpha, (params, ts)) -> (xs, us)`` (reference
    :func:`quadjax.mpc.ddp.policy_rollout` of ``model.step``); ``available() -> str | None``: why
    they cannot run here (``None``: they can; may build them, so call it outside ``jit``).
    """

    stage_jacobians: Callable = eqx.field(static=True)
    policy_rollout: Callable = eqx.field(static=True)
    unavailable_reason: Callable = eqx.field(static=True)
    #: the kernels read ``(model, params, ts)`` (the model's array fields are runtime inputs: the
    #: generated kernels of :mod:`quadjax.generated_model`) instead of ``(params, ts)``
    model_argument: bool = eqx.field(static=True, default=False)
    #: one whole Gauss-Newton iteration of the quadrotor OCP as one kernel
    #: (:func:`quadjax.native_model.ocp_step`, :func:`quadjax.generated_model.ocp_step`), or ``None``
    ocp_step: Callable | None = eqx.field(static=True, default=None)
    #: ``identity() -> Path``: the file of exactly these compiled kernels (its name a hash of
    #: their sources, compiler, flags, jax and CPU): :func:`native_kernels` keeps its verdict
    #: beside it for the next process; ``None``: checked in every process
    identity: Callable | None = eqx.field(static=True, default=None)


class QuadrotorModel(eqx.Module):
    """The 13-state quadrotor with four rotor thrusts as inputs (the thesis' model).

    State ``[p_w (3), quat_wb (4, unit, scalar first), v_w (3), omega_b (3)]``, input the four
    rotor thrusts (N). Subclass and override :meth:`vector_field` to change the dynamics; the step
    is RK4 with zero-order hold followed by :meth:`project` (the quaternion renormalised).
    """

    #: the state's named blocks (:class:`quadjax.dynamics.StateLayout`); a subclass with more
    #: states extends it (``LAYOUT.extend(("thrust", 4))``) and ``state_dim`` follows
    layout: ClassVar[StateLayout] = LAYOUT
    #: dimensions of the state (``layout.size``) and of the input
    state_dim: ClassVar[int] = LAYOUT.size
    input_dim: ClassVar[int] = INPUT_DIM
    #: state indices the vector field does not read (see the module docstring)
    ignored_states: ClassVar[tuple[int, ...]] = (0, 1, 2)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "layout" in cls.__dict__ and "state_dim" not in cls.__dict__:
            cls.state_dim = cls.layout.size
        if cls.layout.size != cls.state_dim:
            raise ValueError(
                f"{cls.__name__}.state_dim = {cls.state_dim} violates the rule: state_dim == "
                f"layout.size = {cls.layout.size} (declare the layout, layout = "
                "LAYOUT.extend((name, size), ...), and state_dim follows)"
            )
        # a new field reads what it likes unless the subclass says otherwise
        if "vector_field" in cls.__dict__ and "ignored_states" not in cls.__dict__:
            cls.ignored_states = ()
        ignored = tuple(int(i) for i in cls.ignored_states)
        if len(set(ignored)) != len(ignored) or any(not 0 <= i < cls.state_dim for i in ignored):
            raise ValueError(
                f"{cls.__name__}.ignored_states = {cls.ignored_states!r} violates the rule: "
                f"distinct indices in [0, {cls.state_dim})"
            )
        cls.ignored_states = ignored

    def vector_field(self, x, u, params: QuadParams):
        """Continuous-time ``dx/dt = f(x, u)``: :func:`quadjax.dynamics.dynamics`."""
        return dynamics(x, u, params)

    def input_bounds(self, params: QuadParams):
        """``(lower, upper)`` of the inputs, broadcastable to ``(input_dim,)``: the thrust box
        ``(t_min, t_max)``; a model with more inputs (:class:`quadjax.CooperativeModel`) extends it."""
        return params.t_min, params.t_max

    def project(self, x):
        """Map a state after a step back onto the state manifold (unit quaternion)."""
        return renormalize(x)

    def step(self, x, u, params: QuadParams, ts):
        """One RK4 step (4.1.5) of length ``ts`` with ``u`` held, then :meth:`project`."""
        return self.project(rk4_increment(lambda y: self.vector_field(y, u, params), x, ts))

    def step_jacobian(self, x, u, params: QuadParams, ts):
        """``(f_x (n, n), f_u (n, m))`` of :meth:`step`: forward mode over the states the field
        reads and the inputs; the columns of ``ignored_states`` are unit columns."""
        n = self.state_dim
        ignored = self.ignored_states
        if not ignored:
            return jax.jacfwd(self.step, argnums=(0, 1))(x, u, params, ts)
        k = len(ignored)
        if ignored == tuple(range(k)):  # a leading block (the position): no scatter
            step = lambda rest, u: self.step(jnp.concatenate([x[:k], rest]), u, params, ts)
            f_rest, f_u = jax.jacfwd(step, argnums=(0, 1))(x[k:], u)
            return jnp.concatenate([jnp.eye(n, k, dtype=f_rest.dtype), f_rest], axis=1), f_u
        read = np.setdiff1d(np.arange(n), np.asarray(ignored))
        step = lambda rest, u: self.step(x.at[read].set(rest), u, params, ts)
        f_rest, f_u = jax.jacfwd(step, argnums=(0, 1))(x[read], u)
        eye = jnp.eye(n, dtype=f_rest.dtype)
        fx = jnp.zeros((n, n), f_rest.dtype).at[:, read].set(f_rest)
        fx = fx.at[:, np.asarray(ignored)].set(eye[:, np.asarray(ignored)])
        return fx, f_u

    def rollout(self, x0, us, params: QuadParams, ts):
        """Open-loop states (N + 1, n) of the step under ``us`` (N, m), ``x0`` first: the
        solver's :func:`quadjax.mpc.ddp.rollout` of :meth:`step`."""
        return ddp.rollout(lambda x, u, a: self.step(x, u, *a), x0, us, (params, ts))

    def kernels(self) -> ModelKernels | None:
        """Compiled kernels of this model, or ``None`` (the JAX path). The stock class has its
        hand-written ones (``quadrotor.cc``); any other model gets kernels generated from its own
        ``step`` and ``step_jacobian`` (:mod:`quadjax.generated_model`), never the stock ones."""
        if type(self) is not QuadrotorModel:
            generate = KERNEL_PROVIDERS.get("generated")
            return None if generate is None else generate(self)
        return KERNEL_PROVIDERS.get("stock")

    def check_dims(self, x=None, u=None):
        """Raise ``ValueError`` at trace time unless ``x`` is (state_dim,) and ``u`` (input_dim,)."""
        name = type(self).__name__
        if x is not None and jnp.shape(x) != (self.state_dim,):
            raise ValueError(
                f"{name}: the state must have shape ({self.state_dim},), got {jnp.shape(x)}"
            )
        if u is not None and jnp.shape(u) != (self.input_dim,):
            raise ValueError(
                f"{name}: the input must have shape ({self.input_dim},), got {jnp.shape(u)}"
            )


class GroundEffectModel(QuadrotorModel):
    """The stock model with ground effect (3.1.9) in the prediction: an NMPC that knows it.

    Positive rotor thrust is amplified by :func:`quadjax.environment.ground_effect` at the height
    above a flat surface at ``surface_height`` (m; an array field, so it vmaps and differentiates),
    as the plant does (``apply_plant_effects``: lift amplification, reversed thrust unchanged).
    The plant sees the deck only inside its footprint and the ground elsewhere; the prediction
    assumes the surface it lands on everywhere (near it, where ground effect matters, they agree).
    ``scenario(name, predict_ground_effect=True)`` puts it into the NMPC with the deck's height.
    """

    surface_height: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    ignored_states = (0, 1)  # reads the height, not p_x, p_y

    def vector_field(self, x, u, params: QuadParams):
        factor = ground_effect(position(x)[2] - self.surface_height, params)
        return dynamics(x, jnp.where(u > 0, factor * u, u), params)


class DisturbedModel(QuadrotorModel):
    """The stock model with a known external force: an NMPC that predicts an estimated
    disturbance (offset-free MPC).

    ``force`` (3,) N, world frame, added to the translational dynamics as ``force / m`` (an array
    field: the closed loop of ``scenario(name, offset_free=True)`` sets it every control step
    from the L1's estimate of the unmatched force, ``R(q) [sigma_um, 0]``, low-pass filtered at
    the L1's cutoff). With ``force = 0`` the field is the stock one.
    """

    force: jax.Array = eqx.field(converter=jnp.asarray, default=(0.0, 0.0, 0.0))
    ignored_states = (0, 1, 2)

    def vector_field(self, x, u, params: QuadParams):
        f = dynamics(x, u, params)
        return f.at[LAYOUT.velocity].add(self.force.astype(f.dtype) / params.mass)


class MotorLagModel(QuadrotorModel):
    """The stock model with lagging rotors: the four rotor thrusts are states (17 states, 4 inputs).

    State ``[p_w (3), quat_wb (4), v_w (3), omega_b (3), thrust (4, N)]``, input the four thrust
    *commands* (N). Each rotor's thrust follows its command as ``dT/dt = (u - T) / tau``,
    ``tau = params.motor_time_constant`` (s), the plant's motor model
    (:func:`quadjax.dynamics.motor_step`, with its spin-down constant where the plant has one).

    :meth:`step` discretises it as the plant does: the lag is solved exactly over the step (the
    command is held), the rigid body takes one RK4 step (4.1.5) with the lagged thrust's mean over
    the step held, then the quaternion is renormalised. So with the plant's own parameters and one
    plant step per control step, the prediction is the plant to round-off (ground effect aside).
    ``tau = 0`` gives ``T = u`` after every step (the stock model, with the command copied into
    the thrust states). This is the prediction of a lag-aware NMPC
    (``scenario(name, lag_aware=True)``); the controller estimates the thrust states from the
    commands it sent (:func:`quadjax.nmpc.nmpc_commanded`), so it still measures 13 states.
    """

    layout = LAYOUT.extend(("thrust", 4))
    ignored_states = (0, 1, 2)  # the position, as for the stock model

    def vector_field(self, x, u, params: QuadParams):
        """``[dynamics(body, T), (u - T) / tau]`` with ``body`` the rigid body's 13 states and
        ``T`` the thrust block (``tau > 0``; with ``tau = 0`` the thrust states are not a
        differential equation: the rate reads 0)."""
        tau = params.motor_time_constant
        lagged = tau > 0
        thrust = x[self.layout.block("thrust")]
        rate = jnp.where(lagged, (u - thrust) / jnp.where(lagged, tau, 1.0), 0.0)
        return jnp.concatenate([dynamics(rigid_body(x), thrust, params), rate])

    def step(self, x, u, params: QuadParams, ts):
        """The exact lag over ``ts`` and one RK4 step of the rigid body under the mean thrust."""
        thrust, mean = motor_step(x[self.layout.block("thrust")], u, params, ts)
        return jnp.concatenate([_RIGID_BODY.step(rigid_body(x), mean, params, ts), thrust])


_RIGID_BODY = QuadrotorModel()


def _kernel_check_stages(model: QuadrotorModel, params: QuadParams, dtype, N=4, seed=0, key=None):
    key = jax.random.PRNGKey(seed) if key is None else key
    n, m = model.state_dim, model.input_dim
    k1, k2, k3 = jax.random.split(key, 3)
    xs = 0.3 * jax.random.normal(k1, (N + 1, n), dtype)
    # a unit quaternion block where the layout has it
    q = jax.random.normal(k2, (N + 1, 4), dtype)
    xs = xs.at[:, model.layout.quaternion].set(q / jnp.linalg.norm(q, axis=1, keepdims=True))
    us = jnp.asarray(params.t_max, dtype) * jax.random.uniform(k3, (N, m), dtype, 0.2, 0.8)
    return xs, us


_KERNEL_CHECKS: dict = {}


@functools.cache
def _source_hash() -> str:
    """A hash of quadjax's Python sources and jax's version: the JAX references a kernel
    verdict was reached against."""
    h = hashlib.sha256(f"{jax.__version__} {np.__version__}".encode())
    root = Path(__file__).parent
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _kept_verdict(kernels: ModelKernels, key: str):
    """``(file, verdict)``: the verdict kept beside the kernels' file for ``key`` (``...`` where
    none is kept or it cannot be read)."""
    try:
        path = Path(f"{kernels.identity()}.checks.json")
    except (OSError, ValueError):
        return None, ...
    try:
        v = json.loads(path.read_text()).get(key, ...)
    except (OSError, ValueError, AttributeError):
        return path, ...
    return path, (v if v is None or isinstance(v, str) else ...)


def _keep_verdict(path, key: str, verdict) -> None:
    """Add ``key``'s verdict to the file beside the kernels (a whole new file, renamed over the
    old: a process reading it meanwhile sees one or the other); a file that cannot be written
    keeps nothing."""
    try:
        try:
            kept = json.loads(path.read_text())
        except (OSError, ValueError):
            kept = {}
        kept[key] = verdict
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps(kept, indent=1, sort_keys=True))
        os.replace(tmp, path)
    except OSError:
        pass


def native_kernels(model: QuadrotorModel, dtype=None) -> ModelKernels | None:
    """The model's kernels if it has them, they run here and they agree with its JAX step.

    Call outside ``jit`` (it may build the kernels and it runs a check): once per model class, its
    compiled step Jacobians and rollout are compared with the JAX references on random stages
    (relative tolerance 1e-9 in float64, 1e-4 in float32); kernels that disagree are refused with
    a ``RuntimeWarning`` naming the model, and the JAX path is used. Kernels with an
    ``identity`` (the stock library's file) keep the verdict beside it, keyed by the model class,
    the dtype and a hash of quadjax's sources and jax's version, so the next process reads it
    instead of checking again (3.4 s of a process's start on a 2-core CPU);
    ``QUADJAX_KERNEL_CHECK=always`` checks in every process.
    """
    kernels = model.kernels()
    if kernels is None:
        return None
    dtype = jnp.dtype(dtype or default_float())
    key = (type(model), dtype.name)
    if key not in _KERNEL_CHECKS:
        reason = kernels.unavailable_reason()
        if reason is not None:
            if not kernels.model_argument:  # the stock library: resolve() reports it
                return None
            _KERNEL_CHECKS[key] = f"no generated kernels ({reason})"
        else:
            # a verdict kept beside these exact kernels, for this model class, dtype and source
            disk = f"{type(model).__module__}.{type(model).__qualname__} {dtype.name} " \
                   f"{_source_hash()}"
            path, verdict = (_kept_verdict(kernels, disk) if kernels.identity is not None
                             and os.environ.get("QUADJAX_KERNEL_CHECK") != "always"
                             else (None, ...))
            if verdict is ...:
                with jax.ensure_compile_time_eval():  # concrete even when reached in a trace
                    verdict = _kernels_disagree(model, kernels, dtype)
                if path is not None:
                    _keep_verdict(path, disk, verdict)
            _KERNEL_CHECKS[key] = verdict
        if _KERNEL_CHECKS[key] is not None:
            warnings.warn(
                f"{type(model).__name__}: {_KERNEL_CHECKS[key]}; using the JAX path",
                RuntimeWarning,
                stacklevel=2,
            )
    return kernels if _KERNEL_CHECKS[key] is None else None


def _kernels_disagree(model, kernels, dtype) -> str | None:
    """Why the kernels are refused (``None``: they agree with the model's JAX step).

    The stages, the JAX references and the kernels' outputs are each one compiled program, with
    the model, its parameters and the stages as arguments: this runs under
    ``ensure_compile_time_eval``, where an operation on concrete values runs by itself, and op by
    op the check took ~7 s of every process's first solve."""
    if kernels.model_argument:  # generated kernels are checked on an unbatched instance
        model = KERNEL_PROVIDERS["probe"](model)
    params = jax.tree.map(lambda a: jnp.asarray(a, dtype), crazyflie())
    args = (params, jnp.asarray(0.01, dtype))

    @eqx.filter_jit
    def operands(model, params, key):
        xs, us = _kernel_check_stages(model, params, dtype, key=key)
        N, m = us.shape
        n = xs.shape[1]
        ks = 0.01 * jnp.ones((N, m), dtype)
        Ks = 0.01 * jnp.ones((N, m, n), dtype)
        lo = jnp.broadcast_to(jnp.asarray(params.t_min, dtype), (N, m))
        hi = jnp.broadcast_to(jnp.asarray(params.t_max, dtype), (N, m))
        return xs, us, ks, Ks, lo, hi, jnp.asarray(0.5, dtype)

    @eqx.filter_jit
    def references(model, args, xs, us, ks, Ks, lo, hi, alpha):
        step = lambda x, u, a: model.step(x, u, *a)
        jac = lambda x, u, a: model.step_jacobian(x, u, *a)
        F_ref = ddp.stage_jacobians(jac, xs[:-1], us, args)
        return F_ref, ddp.policy_rollout(step, xs, us, ks, Ks, lo, hi, alpha, args)

    @eqx.filter_jit
    def native(model, args, xs, us, ks, Ks, lo, hi, alpha):
        kargs = (model, *args) if kernels.model_argument else args
        F = kernels.stage_jacobians(xs[:-1], us, kargs)
        return F, kernels.policy_rollout(xs, us, ks, Ks, lo, hi, alpha, kargs)

    ops = operands(model, params, jax.random.PRNGKey(0))
    F_ref, roll_ref = references(model, args, *ops)
    try:
        F, roll = jax.block_until_ready(native(model, args, *ops))
    except Exception as e:  # a kernel that cannot run on these operands is a kernel we do not use
        return f"its native kernels failed on random stages ({type(e).__name__}: {e})"
    rtol = 1e-9 if dtype == jnp.float64 else 1e-4
    pairs = [(F, F_ref), *zip(roll, roll_ref, strict=True)]
    agree = all(
        np.shape(a) == np.shape(b)
        and bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= rtol * (1.0 + np.abs(np.asarray(b)))))
        for a, b in pairs
    )
    return None if agree else "its native kernels disagree with its JAX step on random stages"


def check_model(model: QuadrotorModel, params: QuadParams | None = None, samples=3, seed=0):
    """Check a model's declarations numerically; raise ``ValueError`` naming what is wrong.

    On ``samples`` random states and inputs: the step has the declared shapes and is finite, and
    :meth:`QuadrotorModel.step_jacobian` (which trusts ``ignored_states``) equals plain
    ``jax.jacfwd`` of the step. Run it once after writing a model.
    """
    name = type(model).__name__
    params = crazyflie() if params is None else params
    dtype = default_float()
    xs, us = _kernel_check_stages(model, params, dtype, N=samples, seed=seed)
    ts = jnp.asarray(0.01, dtype)
    # the model is an argument (its array fields are leaves), not part of a jitted function
    step = jax.jit(lambda m, *a: m.step(*a))
    declared = jax.jit(lambda m, *a: m.step_jacobian(*a))
    plain = jax.jit(lambda m, *a: jax.jacfwd(m.step, argnums=(0, 1))(*a))
    for x, u in zip(xs[:-1], us, strict=True):
        xn = step(model, x, u, params, ts)
        if jnp.shape(xn) != (model.state_dim,):
            raise ValueError(
                f"{name}.step returns shape {jnp.shape(xn)}, expected ({model.state_dim},)"
            )
        if not bool(jnp.all(jnp.isfinite(xn))):
            raise ValueError(f"{name}.step returns non-finite values at a random state")
        fx, fu = declared(model, x, u, params, ts)
        fx_ref, fu_ref = plain(model, x, u, params, ts)
        tol = 1e-8 if dtype == jnp.float64 else 1e-3
        bad = np.nonzero(np.any(np.abs(np.asarray(fx - fx_ref)) > tol * (1 + np.abs(fx_ref)), 0))
        if bad[0].size:
            raise ValueError(
                f"{name}.ignored_states = {model.ignored_states} violates the rule: the step "
                f"depends on state(s) {bad[0].tolist()} (its Jacobian columns differ from "
                "jax.jacfwd); declare only states the vector field never reads"
            )
        if not bool(jnp.allclose(fu, fu_ref, rtol=tol, atol=tol)):
            raise ValueError(f"{name}.step_jacobian's input columns differ from jax.jacfwd")
