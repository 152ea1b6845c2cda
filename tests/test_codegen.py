"""Kernels generated from a model's JAX step (``quadjax.codegen``, ``quadjax.generated_model``).

Oracles: ``jax.jacfwd`` of the model's JAX step, the JAX rollout of the DDP forward pass, the
same computations lane by lane in Python loops, and the closed loop on the JAX path. N = 9 stages
exercise both the SIMD blocks (8 stages at once in float64) and the scalar tail.
"""

from __future__ import annotations

import dataclasses
import warnings

import chex
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
import quadjax.model
from quadjax import generated_model as gm
from quadjax import native_model
from quadjax.metrics import run_metrics
from quadjax.mpc import ddp, native

pytestmark = pytest.mark.skipif(
    not native.available(), reason=f"native kernels unavailable: {native.unavailable_reason()}"
)

TS = jnp.asarray(0.01)
PARAMS = qj.crazyflie(motor_time_constant=0.05)


class WindDragModel(qj.QuadrotorModel):
    """A user's field: quadratic drag relative to a wind (an array field), a tanh-saturated yaw
    torque and a sin in it, so that the generated code meets primitives the stock field lacks."""

    wind: jax.Array = eqx.field(converter=jnp.asarray, default=(0.3, -0.2, 0.0))
    ignored_states = (0, 1, 2)

    def vector_field(self, x, u, params):
        f = qj.dynamics(x, u, params)
        rel = x[7:10] - self.wind.astype(x.dtype)
        speed = jnp.sqrt(jnp.sum(rel * rel) + 1.0)
        f = f.at[7:10].add(-0.01 * speed * rel / params.mass)
        return f.at[12].add(0.1 * jnp.tanh(x[12]) * jnp.sin(x[3]))


class LoopModel(qj.QuadrotorModel):
    """A field with a while loop: not lowerable."""

    def vector_field(self, x, u, params):
        halves = jax.lax.while_loop(lambda s: s < 2.0, lambda s: s + 0.5, 0.0 * x[3])
        return (halves / 2.0) * qj.dynamics(x, u, params)  # the stock field, through a loop


def _stages(model, key, N=9, near=0.0):
    n, m = model.state_dim, model.input_dim
    k = jax.random.split(key, 3)
    xs = 0.4 * jax.random.normal(k[0], (N, n))
    q = xs[:, 3:7] + jnp.array([[1.0, 0, 0, 0]])
    xs = xs.at[:, 3:7].set(q / jnp.linalg.norm(q, axis=1, keepdims=True))
    xs = xs.at[:, 2].set(near + 0.05 * jnp.abs(xs[:, 2]))  # near the surface: ground effect acts
    xs = xs.at[:, 10:13].multiply(5.0)
    if n > 13:
        xs = xs.at[:, 13:].set(0.07 + 0.02 * jax.random.normal(k[1], (N, n - 13)))
    us = 0.07 + 0.03 * jax.random.normal(k[2], (N, m))
    return xs, us


def _jacfwd(model, xs, us, params=PARAMS):
    jac = jax.jacfwd(lambda x, u: model.step(x, u, params, TS), argnums=(0, 1))
    fx, fu = jax.jit(jax.vmap(jac))(xs, us)
    return jnp.concatenate([fx, fu], axis=2)


# the lag-aware model in the default tier; each further model compiles its own kernels (~40 s)
MODELS = [
    qj.MotorLagModel(),
    pytest.param(qj.GroundEffectModel(surface_height=jnp.asarray(0.02)), marks=pytest.mark.slow),
    pytest.param(WindDragModel(), marks=pytest.mark.slow),
]


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_generated_jacobians_equal_jacfwd_of_the_jax_step(model):
    xs, us = _stages(model, jax.random.PRNGKey(0), near=0.02)
    F = gm.stage_jacobians(xs, us, (model, PARAMS, TS))
    ref = _jacfwd(model, xs, us)
    scale = float(jnp.max(jnp.abs(ref)))
    chex.assert_trees_all_close(F, ref, rtol=1e-12, atol=1e-12 * scale)
    # the kernels are the model's own, picked by the solver, and never the stock ones
    kernels = model.kernels()
    assert kernels.model_argument and kernels is not native_model.KERNELS
    assert qj.SolverConfig(horizon=9).resolve(model).integrator == "native"


def test_generated_rollout_equals_the_jax_forward_pass():
    model = qj.MotorLagModel()
    N = 30
    xs, us = _stages(model, jax.random.PRNGKey(1), N=N + 1, near=1.0)
    us = us[:N]
    k = jax.random.split(jax.random.PRNGKey(2), 2)
    ks = 0.02 * jax.random.normal(k[0], (N, 4))
    Ks = 0.05 * jax.random.normal(k[1], (N, 4, 17))
    lo, hi = jnp.full((N, 4), 0.03), jnp.full((N, 4), 0.1)
    args = (model, PARAMS, TS)
    out = gm.policy_rollout(xs, us, ks, Ks, lo, hi, 0.5, args)
    step = lambda x, u, a: model.step(x, u, *a)  # noqa: E731
    ref = jax.jit(lambda *a: ddp.policy_rollout(step, *a, (PARAMS, TS)))(
        xs, us, ks, Ks, lo, hi, 0.5
    )
    assert int(jnp.sum((ref[1] <= lo) | (ref[1] >= hi))) > 0  # the box is active somewhere
    chex.assert_trees_all_close(out, ref, rtol=1e-12, atol=1e-13)


@pytest.mark.slow  # ~50-70 s from a cold cache: docs/development.md, test tiers
def test_vmap_over_parameters_and_model_fields_lane_by_lane():
    """Masses, ts and the surface height batched: one library, every lane its own inputs; the
    derivative with respect to a model field is the JAX reference's."""
    model = qj.GroundEffectModel()
    xs, us = _stages(model, jax.random.PRNGKey(3), near=0.03)
    masses = jnp.array([0.027, 0.04, 0.033])
    heights = jnp.array([0.0, 0.02, -0.01])
    steps = jnp.array([0.01, 0.02, 0.005])

    def lane(mass, h, t):
        m = qj.GroundEffectModel(surface_height=h)
        return gm.stage_jacobians(xs, us, (m, qj.crazyflie(mass=mass), t))

    F = jax.jit(jax.vmap(lane))(masses, heights, steps)
    for i in range(3):
        m = qj.GroundEffectModel(surface_height=heights[i])
        p = qj.crazyflie(mass=masses[i])
        jac = jax.jacfwd(lambda x, u, m=m, p=p, i=i: m.step(x, u, p, steps[i]), argnums=(0, 1))
        fx, fu = jax.vmap(jac)(xs, us)
        ref = jnp.concatenate([fx, fu], axis=2)
        chex.assert_trees_all_close(F[i], ref, rtol=1e-12, atol=1e-12 * float(jnp.max(ref)))
    assert float(jnp.max(jnp.abs(F[1] - F[0]))) > 1e-3  # the lanes differ

    def loss(f, h):
        m = qj.GroundEffectModel(surface_height=h)
        return jnp.sum(jnp.sin(f(xs, us, (m, PARAMS, TS))))

    ref_f = (
        lambda xs, us, a: ddp.stage_jacobians(  # noqa: E731
            lambda x, u, b: a[0].step_jacobian(x, u, *b), xs, us, a[1:]
        )
    )
    d_gen = jax.jit(jax.grad(lambda h: loss(gm.stage_jacobians, h)))(jnp.asarray(0.02))
    d_ref = jax.jit(jax.grad(lambda h: loss(ref_f, h)))(jnp.asarray(0.02))
    np.testing.assert_allclose(d_gen, d_ref, rtol=1e-10)
    assert abs(float(d_ref)) > 0


@pytest.mark.slow
def test_float32_generated_kernels():
    model = qj.MotorLagModel()
    xs, us = _stages(model, jax.random.PRNGKey(4), near=1.0)
    F32 = gm.stage_jacobians(xs.astype(jnp.float32), us.astype(jnp.float32), (model, PARAMS, TS))
    assert F32.dtype == jnp.float32
    ref = _jacfwd(model, xs, us)
    chex.assert_trees_all_close(F32, ref, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(ref))))
    assert qj.SolverConfig(horizon=9).resolve(model, jnp.float32).integrator == "native"


def test_unlowerable_model_falls_back_with_the_reason(monkeypatch):
    model = LoopModel()
    assert gm.unavailable_reason(model) == "not lowerable: primitive while"
    monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert quadjax.model.native_kernels(model) is None
        assert qj.SolverConfig(horizon=9).resolve(model).integrator == "jax"
    messages = [str(w.message) for w in caught]
    assert any("LoopModel" in s and "primitive while" in s for s in messages), messages
    with pytest.raises(RuntimeError, match="LoopModel"):
        qj.SolverConfig(horizon=9, integrator="native").resolve(model)


def test_disagreeing_generated_kernels_are_refused(monkeypatch):
    """The first-use check has teeth for generated kernels too: kernels that compute something
    else are refused with a warning naming the model."""
    real = gm.kernels_for

    def tampered(model):
        k = real(model)
        wrong = lambda xs, us, args: 1.001 * k.stage_jacobians(xs, us, args)  # noqa: E731
        return dataclasses.replace(k, stage_jacobians=wrong)

    monkeypatch.setitem(quadjax.model.KERNEL_PROVIDERS, "generated", tampered)
    monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert quadjax.model.native_kernels(qj.MotorLagModel()) is None
    assert any("MotorLagModel" in str(w.message) and "disagree" in str(w.message) for w in caught)


def test_stock_model_keeps_its_hand_written_kernels():
    assert qj.QuadrotorModel().kernels() is native_model.KERNELS
    assert not native_model.KERNELS.model_argument


@pytest.mark.slow  # ~50-70 s from a cold cache: docs/development.md, test tiers
def test_lag_aware_landing_equals_the_jax_path():
    """A closed-loop lag-aware landing: generated kernels and the JAX path give the same run."""
    sc = qj.scenario("landing_nmpc", motor_time_constant=0.05, lag_aware=True)
    runs = {}
    for integrator in ("jax", "native"):
        cfg = qj.SimConfig(
            steps=60, horizon=10, init_iters=5, integrator=integrator, linearize="stages"
        )
        runs[integrator] = qj.simulate(sc, cfg)
    m_jax = run_metrics(runs["jax"], 0.01)
    m_gen = run_metrics(runs["native"], 0.01)
    for name, v in m_jax.items():
        a, b = np.asarray(m_gen[name], np.float64), np.asarray(v, np.float64)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(runs["native"].x, runs["jax"].x, rtol=1e-9, atol=1e-12)
    assert float(jnp.max(jnp.abs(runs["native"].x[-1] - runs["native"].x[0]))) > 1e-3
