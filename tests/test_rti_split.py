"""The real-time iteration split into a feedback and a preparation phase (``SimConfig(rti_split=
True)``, acados' ``rti_phase``).

Oracles: the law is affine in the measurement (exact differences), the real-time iteration solved
from the perturbed state itself (the feedback law is its first-order expansion: the difference
shrinks as the square of the perturbation), the prediction model stepped by hand, the joint loop
(another algorithm: the closed loops agree to millimetres, not to round-off), ``simulate`` of the
same split loop (the controller object's commands, to round-off).
"""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from _shared import LOOP

import quadjax as qj
from quadjax.environment import ugv_position
from quadjax.nmpc import nmpc_feedback, nmpc_init, nmpc_prepare, nmpc_prepare_at, nmpc_step

SPLIT = dataclasses.replace(LOOP, rti_split=True)


@pytest.fixture(scope="module")
def prepared():
    sc = qj.scenario("landing_l1_ge")
    cfg = SPLIT.resolve(sc.nmpc.prediction_model, sc.x0.dtype)
    p0 = np.asarray(ugv_position(0.0, sc.env)) + np.array([0, 0, 1.0]) * float(sc.landing_height)
    p0 = jnp.asarray(p0)
    nm = nmpc_init(sc.x0, p0, sc.nmpc, sc.model, sc.ts, cfg.solver, 20)
    nm, _ = nmpc_prepare_at(nm, sc.x0, p0, sc.nmpc, sc.model, sc.ts, cfg.solver)
    return sc, cfg, nm, p0


def test_feedback_is_the_prepared_affine_law(prepared):
    sc, _, nm, _ = prepared
    x0 = np.asarray(sc.x0)
    u0 = np.asarray(nmpc_feedback(nm, jnp.asarray(x0), sc.model))
    np.testing.assert_allclose(u0, np.clip(np.asarray(nm.prepared.u0), float(sc.model.t_min),
                                           float(sc.model.t_max)), rtol=0, atol=1e-15)
    d = np.zeros(13)
    d[[0, 2, 7, 9]] = [1e-3, -2e-3, 5e-3, 1e-3]
    u1 = np.asarray(nmpc_feedback(nm, jnp.asarray(x0 + d), sc.model))
    np.testing.assert_allclose(u1 - u0, np.asarray(nm.prepared.K) @ d, rtol=1e-9, atol=1e-15)


def test_feedback_gain_is_the_solves_derivative(prepared):
    sc, cfg, nm, p0 = prepared
    x0 = np.asarray(sc.x0)
    K = np.asarray(nm.prepared.K)
    # the iteration the law was prepared with, solved again from perturbed states
    start = nmpc_init(sc.x0, p0, sc.nmpc, sc.model, sc.ts, cfg.solver, 20)

    def solve(d):
        return np.asarray(nmpc_step(start, jnp.asarray(x0 + d), p0, sc.nmpc, sc.model, sc.ts,
                                    cfg.solver)[0])

    for h in (8e-3, 2e-3):
        d = np.zeros(13)
        d[[0, 2, 9]] = [h, -h, 2 * h]
        # a difference of two solves (the iteration's own offset from its guess, a few 1e-8 N
        # once it steps, cancels): K d, the iteration being affine in the state to round-off
        step = np.abs(K @ d).max()
        assert step > 1e-5  # the perturbation moves the command
        assert np.abs((solve(2 * d) - solve(d)) - K @ d).max() < 1e-6 * step


def test_preparation_solves_from_the_predicted_state(prepared):
    sc, cfg, nm, p0 = prepared
    y = np.asarray(sc.x0) + np.r_[0.01, 0, -0.01, np.zeros(10)]
    y[3:7] /= np.linalg.norm(y[3:7])
    u = np.asarray(nm.prepared.u0)
    nxt, _ = nmpc_prepare(nm, jnp.asarray(y), jnp.asarray(u), p0, sc.nmpc, sc.model, sc.ts,
                          cfg.solver)
    x_pred = np.asarray(qj.QuadrotorModel().step(jnp.asarray(y), jnp.asarray(u), sc.model,
                                                 sc.ts))
    np.testing.assert_allclose(np.asarray(nxt.prepared.x0), x_pred, rtol=0, atol=1e-15)
    # the reference of this instant is kept as the previous one (4.2.13)
    np.testing.assert_array_equal(np.asarray(nxt.p_ref_prev), np.asarray(p0))


@pytest.fixture(scope="module")
def loops():
    sc = qj.scenario("landing_l1_ge")
    return sc, None, qj.simulate(sc, SPLIT)


@pytest.fixture(scope="module")
def joint():
    sc = qj.scenario("landing_l1_ge")
    return qj.simulate(sc, LOOP)


@pytest.mark.slow
def test_split_loop_flies_as_the_joint_loop(loops, joint):
    _, _, split = loops
    dx = np.abs(np.asarray(split.x)[:, :3] - np.asarray(joint.x)[:, :3]).max()
    assert dx < 5e-3, dx  # another algorithm: the same landing to millimetres
    assert dx > 0  # and not the same program
    np.testing.assert_array_equal(np.asarray(split.status), np.asarray(joint.status))


@pytest.mark.slow
def test_split_controller_object_gives_simulates_commands(loops):
    sc, _, split = loops
    ctl = qj.Controller(sc, SPLIT)
    us = []
    for k in range(LOOP.steps):
        deck = np.asarray(ugv_position(k * sc.ts, sc.env))
        us.append(ctl.feedback(np.asarray(split.x_measured[k]), deck, k * float(sc.ts)))
        ctl.prepare()
    np.testing.assert_allclose(np.array(us), np.asarray(split.u_applied), rtol=1e-12, atol=1e-15)
    assert len(ctl.stats["feedback_s"]) == len(ctl.stats["prepare_s"]) == LOOP.steps
    # step() is the two phases
    ctl.reset()
    deck = np.asarray(ugv_position(0.0, sc.env))
    np.testing.assert_allclose(ctl.step(np.asarray(split.x_measured[0]), deck, 0.0), us[0],
                               rtol=1e-12, atol=1e-15)


def test_split_needs_a_split_controller():
    sc = qj.scenario("landing_l1_ge")
    ctl = qj.Controller(sc, LOOP)
    with pytest.raises(ValueError, match="rti_split"):
        ctl.feedback(np.asarray(sc.x0), np.zeros(3))


def test_attitude_output_is_the_plan_one_step_ahead():
    from scipy.spatial.transform import Rotation

    sc = qj.scenario("landing_l1_ge")
    ctl = qj.Controller(sc, SPLIT, output="attitude")
    x = np.asarray(sc.x0).copy()
    x[3:7] = Rotation.from_euler("ZYX", [0.3, 0.1, -0.05]).as_quat()[[3, 0, 1, 2]]
    x[10:13] = [0.2, -0.1, 0.05]
    deck = np.asarray(ugv_position(0.0, sc.env))
    sp = ctl.step(x, deck, 0.0)
    assert sp.shape == (7,)
    u_mpc, u = ctl.last["u_nmpc"], ctl.last["u"]
    # the prediction model one period ahead under the NMPC's command, in SciPy's Euler angles
    nxt = np.asarray(qj.QuadrotorModel().step(jnp.asarray(x), jnp.asarray(u_mpc), sc.model,
                                              sc.ts))
    yaw, pitch, roll = Rotation.from_quat(nxt[[4, 5, 6, 3]]).as_euler("ZYX", degrees=True)
    np.testing.assert_allclose(sp[:3], [roll, pitch, yaw], rtol=0, atol=1e-9)
    np.testing.assert_allclose(sp[3:6], np.degrees(nxt[10:13]), rtol=1e-12)
    assert sp[6] == pytest.approx(u.sum(), rel=1e-12)
    with pytest.raises(ValueError, match="output"):
        qj.Controller(sc, SPLIT, output="pwm")


def test_a_rehearsal_changes_nothing(loops):
    """``rehearse`` runs the feedback program on the last inputs and discards the result: a
    controller rehearsed twice before each measurement gives the commands, the plan and the
    parts of one never rehearsed, bit for bit, and its statistics count no rehearsal."""
    sc, _, split = loops
    plain, rehearsed = qj.Controller(sc, SPLIT), qj.Controller(sc, SPLIT)
    rehearsed.rehearse()  # nothing to rehearse yet
    for k in range(20):
        deck = np.asarray(ugv_position(k * sc.ts, sc.env))
        x = np.asarray(split.x_measured[k])
        u = plain.feedback(x, deck, k * float(sc.ts))
        plain.prepare()
        v = rehearsed.feedback(x, deck, k * float(sc.ts))
        if k % 2:  # a preparation left to the rehearsal
            rehearsed.rehearse()
        else:
            rehearsed.prepare()
        rehearsed.rehearse()
        np.testing.assert_array_equal(v, u)
        np.testing.assert_array_equal(rehearsed.plan, plain.plan)
        for key in ("u_nmpc", "u_l1", "p_ref"):
            np.testing.assert_array_equal(rehearsed.last[key], plain.last[key])
    for key in ("feedback_s", "prepare_s", "latency_s"):
        assert len(rehearsed.stats[key]) == len(plain.stats[key]) == 20
    qj.Controller(sc, LOOP).rehearse()  # solved whole: nothing to rehearse
