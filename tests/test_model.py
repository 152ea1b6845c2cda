"""Models as values: a user's model with a height-dependent field, declarations, kernels per model.

Oracles: the IPOPT solve of the same OCP with the same field written independently in casadi
(``quadjax.testing.ipopt``, ``ground_effect=``), plain ``jax.jacfwd`` for the declared Jacobian
structure, and the stock model's own numbers for the dispatch tests.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared import TINY

import quadjax as qj
import quadjax.model
from quadjax import RESULTS, CostWeights, SolverConfig

N = 30
TS = 0.01
Q = np.array([7, 7, 1, 20, 20, 20, 20, 2, 2, 3, 7, 7, 7], dtype=np.float64)
HOVER = 0.027 * 9.81 / 4.0  # m g / 4 of the nominal Crazyflie, computed here


class GroundEffectModel(qj.QuadrotorModel):
    """The stock model with the thesis' ground effect (3.1.9) in the prediction: every rotor's
    thrust times ``1 / (1 - rho (r / 4 z)^2)`` at the body height ``z`` above a flat ground."""

    ignored_states = (0, 1)  # reads p_z, not p_x, p_y

    def vector_field(self, x, u, params):
        return qj.dynamics(x, u * qj.ground_effect(x[2], params), params)


class UndeclaredModel(qj.QuadrotorModel):
    """Overrides the field without declaring what it ignores: the solver must assume nothing."""

    def vector_field(self, x, u, params):
        return qj.dynamics(x, u * qj.ground_effect(x[2], params), params)


class WrongDeclarationModel(GroundEffectModel):
    ignored_states = (0, 1, 2)  # false: the field reads p_z


def _arr(x):
    return jnp.asarray(np.asarray(x), jnp.zeros(()).dtype)


def _near_ground_instance():
    """From 8 cm above a flat ground down to a 3 cm reference: ground effect +3 % to +46 %."""
    x0 = np.concatenate([[0.05, -0.03, 0.08], [1.0, 0, 0, 0], np.zeros(6)])
    xref = np.tile(np.concatenate([[0.0, 0.0, 0.03], [1.0, 0, 0, 0], np.zeros(6)]), (N + 1, 1))
    r, u_ref = np.ones(4), np.full(4, HOVER)
    weights = CostWeights(_arr(Q), _arr(r), _arr(10 * Q), _arr(u_ref))
    return x0, xref, weights, dict(q=Q, r=r, q_terminal=10 * Q, u_ref=u_ref)


def test_declarations_follow_the_subclass():
    assert qj.QuadrotorModel.ignored_states == (0, 1, 2)
    assert GroundEffectModel.ignored_states == (0, 1)
    assert UndeclaredModel.ignored_states == ()  # overriding the field resets the declaration
    with pytest.raises(ValueError, match="ignored_states"):

        class Bad(qj.QuadrotorModel):
            ignored_states = (0, 13)


def test_hand_written_kernels_belong_to_the_stock_class_only():
    """A subclass gets kernels generated from its own field (tests/test_codegen.py), never the
    stock ones; without a usable kernel integrator='native' names the model."""
    from quadjax import native_model

    stock = qj.QuadrotorModel().kernels()
    assert stock is native_model.KERNELS and not stock.model_argument
    for model in (GroundEffectModel(), UndeclaredModel()):
        assert model.kernels() is not stock and model.kernels().model_argument
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(GroundEffectModel, "kernels", lambda self: None)
        assert SolverConfig(horizon=N).resolve(GroundEffectModel()).integrator == "jax"
        with pytest.raises(RuntimeError, match="GroundEffectModel"):
            SolverConfig(horizon=N, integrator="native").resolve(GroundEffectModel())


@pytest.mark.slow
def test_step_jacobian_uses_only_what_is_declared():
    params = qj.crazyflie()
    x = qj.hover_state((0.3, -0.2, 0.04)).at[7:].set(jnp.array([0.1, -0.2, 0.3, 1.0, -0.5, 0.2]))
    u = jnp.full(4, HOVER) * jnp.array([1.1, 0.9, 1.0, 1.05])
    ts = jnp.asarray(TS)
    for model in (GroundEffectModel(), UndeclaredModel(), qj.QuadrotorModel()):
        fx, fu = jax.jit(model.step_jacobian)(x, u, params, ts)
        fx_ref, fu_ref = jax.jit(jax.jacfwd(model.step, argnums=(0, 1)))(x, u, params, ts)
        np.testing.assert_allclose(np.asarray(fx), np.asarray(fx_ref), rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(np.asarray(fu), np.asarray(fu_ref), rtol=1e-12, atol=1e-14)
    # near the ground the height column is not a unit column: a model that claims otherwise is
    # caught by check_model (and the stock declaration on this field would be wrong)
    fx, _ = jax.jit(GroundEffectModel().step_jacobian)(x, u, params, ts)
    assert abs(float(fx[9, 2])) > 1e-4  # d v_z / d p_z through ground effect
    qj.check_model(GroundEffectModel())
    qj.check_model(qj.QuadrotorModel())
    with pytest.raises(ValueError, match=r"ignored_states.*state\(s\) \[2\]"):
        qj.check_model(WrongDeclarationModel(), qj.crazyflie(), samples=2)


@pytest.mark.slow
def test_height_dependent_model_solves_to_the_ipopt_optimum():
    """The proof that nothing assumes the stock model: a user's field with ground effect in the
    prediction, solved by the box-DDP, equals IPOPT's optimum of the same OCP whose field is
    written independently in casadi."""
    pytest.importorskip("casadi")
    from quadjax.testing import ipopt

    x0, xref, weights, kw = _near_ground_instance()
    params = qj.crazyflie()
    model = GroundEffectModel()
    sol = qj.solve_ocp(
        jnp.asarray(x0),
        jnp.asarray(xref),
        weights,
        params,
        _arr(TS),
        SolverConfig(horizon=N),
        model=model,
    )
    assert sol.result == RESULTS.successful, sol.result
    ge = dict(rho=float(params.rho), rotor_radius=float(params.rotor_radius), ground_height=0.0)
    ip = ipopt.solve_ipopt(x0, xref, ts=TS, ground_effect=ge, **kw)
    assert ip["success"], ip["status"]
    # the model's rollout equals the oracle's simulation of the same inputs
    u = np.asarray(sol.u)
    np.testing.assert_allclose(
        np.asarray(sol.x), ipopt.simulate(x0, u, TS, ground_effect=ge), rtol=0, atol=1e-10
    )
    rel = abs(float(sol.cost) - ip["cost"]) / ip["cost"]
    assert rel <= 1e-4, (float(sol.cost), ip["cost"])
    assert float(sol.cost) <= ip["cost"] * (1 + 1e-7)
    np.testing.assert_allclose(u, np.asarray(ip["u"]), rtol=0, atol=2e-4)
    # and the stock model (no ground effect) solves a different problem: the check has teeth
    stock = qj.solve_ocp(
        jnp.asarray(x0), jnp.asarray(xref), weights, params, _arr(TS), SolverConfig(horizon=N)
    )
    assert np.max(np.abs(np.asarray(stock.u) - u)) > 2e-3  # 10x the tolerance above


def test_disagreeing_kernels_are_refused_with_a_warning(monkeypatch):
    """Models whose kernels compute something else, or raise on the check's random stages: the
    first-use check refuses both, naming the model and why."""
    if qj.QuadrotorModel().kernels().unavailable_reason() is not None:
        pytest.skip("native kernels unavailable")
    stock = qj.QuadrotorModel().kernels()

    def replaced(name, stage_jacobians):  # a stock model class with its Jacobian kernel replaced
        class Replaced(qj.QuadrotorModel):
            def kernels(self):
                return qj.ModelKernels(
                    stage_jacobians=stage_jacobians,
                    policy_rollout=stock.policy_rollout,
                    unavailable_reason=stock.unavailable_reason,
                )

        Replaced.__name__ = Replaced.__qualname__ = name
        return Replaced

    def failing_jacobians(xs, us, args):  # a kernel that cannot run on the check's operands
        raise ValueError("bad operands")

    Tampered = replaced("Tampered", lambda xs, us, args: 1.01 * stock.stage_jacobians(xs, us, args))
    Broken = replaced("Broken", failing_jacobians)

    monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert quadjax.model.native_kernels(Tampered()) is None
        assert quadjax.model.native_kernels(Broken()) is None
    messages = [str(w.message) for w in caught]
    assert any("Tampered" in m and "disagree" in m for m in messages), messages
    assert any("Broken" in m and "failed" in m and "bad operands" in m for m in messages), messages
    assert quadjax.model.native_kernels(qj.QuadrotorModel()) is not None


def test_a_kernel_verdict_is_kept_beside_the_kernels(monkeypatch, tmp_path):
    """The check's verdict on kernels with an ``identity`` is kept beside their file: the next
    process (here: the in-memory verdicts cleared and the check made to fail if it runs) reads
    it, a refusal as well as an acceptance; another source hash, or
    ``QUADJAX_KERNEL_CHECK=always``, checks again."""
    stock = qj.QuadrotorModel().kernels()
    if stock.unavailable_reason() is not None:
        pytest.skip("native kernels unavailable")
    lib = tmp_path / "kernels.so"

    def kept(name, stage_jacobians):
        class Kept(qj.QuadrotorModel):
            def kernels(self):
                return qj.ModelKernels(stage_jacobians=stage_jacobians,
                                       policy_rollout=stock.policy_rollout,
                                       unavailable_reason=stock.unavailable_reason,
                                       identity=lambda: lib)

        Kept.__name__ = Kept.__qualname__ = name
        return Kept

    Good = kept("Good", stock.stage_jacobians)
    Bad = kept("Bad", lambda xs, us, args: 1.01 * stock.stage_jacobians(xs, us, args))
    monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})
    with pytest.warns(RuntimeWarning, match="Bad: its native kernels disagree"):
        assert quadjax.model.native_kernels(Bad()) is None
    assert quadjax.model.native_kernels(Good()) is not None
    stored = json.loads((tmp_path / "kernels.so.checks.json").read_text())
    assert sorted(v is None for v in stored.values()) == [False, True]

    def must_not_run(*args):
        raise AssertionError("checked again")

    monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})  # the next process
    monkeypatch.setattr(quadjax.model, "_kernels_disagree", must_not_run)
    with pytest.warns(RuntimeWarning, match="Bad: its native kernels disagree"):
        assert quadjax.model.native_kernels(Bad()) is None
    assert quadjax.model.native_kernels(Good()) is not None
    for change in (lambda: monkeypatch.setattr(quadjax.model, "_source_hash", lambda: "edited"),
                   lambda: monkeypatch.setenv("QUADJAX_KERNEL_CHECK", "always")):
        change()
        monkeypatch.setattr(quadjax.model, "_KERNEL_CHECKS", {})
        with pytest.raises(AssertionError, match="checked again"):
            quadjax.model.native_kernels(Good())


@pytest.mark.slow  # ~17 s: two closed loops; the ground-effect model against the plant stays
def test_model_is_a_value_of_the_closed_loop():
    """The NMPC's model travels in ``NMPCParams`` and the plant's in ``Scenario``; both reach the
    compiled loop (a plant model with ground effect everywhere flies differently)."""
    sc = qj.scenario("hover")
    config = TINY
    base = qj.simulate(sc, config)
    ge_plant = qj.simulate(dataclasses.replace(sc, plant_model=GroundEffectModel()), config)
    assert np.max(np.abs(np.asarray(ge_plant.x) - np.asarray(base.x))) > 1e-6
    with pytest.raises(TypeError, match="plant_model"):
        dataclasses.replace(sc, plant_model=object())


@pytest.mark.slow  # ~30 s cold; the closed loop near the deck with ground effect stays
def test_library_ground_effect_model_is_the_plants_ground_effect_over_the_deck():
    """``GroundEffectModel`` (the NMPC that knows ground effect) against the plant's own effect
    (``apply_plant_effects``) for states above the deck, positive and reversed thrusts."""
    sc = qj.scenario("landing_nmpc_ge", predict_ground_effect=True)
    model = sc.nmpc.prediction_model
    assert isinstance(model, qj.GroundEffectModel)
    assert float(model.surface_height) == 0.25  # the deck height of DEFAULTS
    params = sc.model
    t = 0.0
    deck = np.asarray(qj.ugv_position(t, sc.env))
    for z, u in ((0.30, [0.06, 0.07, 0.05, 0.065]), (0.27, [0.06, -0.02, 0.05, 0.0])):
        x = (
            qj.hover_state((deck[0] + 0.1, deck[1] - 0.05, z))
            .at[10:]
            .set(jnp.array([0.3, -0.2, 0.1]))
        )
        u = jnp.asarray(u)
        want = qj.dynamics(x, qj.apply_plant_effects(u, x, t, params, sc.env), params)
        np.testing.assert_allclose(
            np.asarray(model.vector_field(x, u, params)), np.asarray(want), rtol=1e-14, atol=1e-15
        )
    qj.check_model(model, params)
    with pytest.raises(ValueError, match="exclusive"):
        qj.scenario(
            "landing_nmpc_ge", predict_ground_effect=True, prediction_model=qj.QuadrotorModel()
        )
