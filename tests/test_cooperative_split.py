"""The joint NMPC's real-time iteration split into a feedback and a preparation phase
(``SimConfig(rti_split=True)`` with ``scenario(..., cooperative=True)``).

Oracles, as tests/test_rti_split.py's for the leader-follower NMPC: the law is affine in the
cooperative state (exact differences), the joint solve from the perturbed state itself (the law's
gain is its derivative), the joint model stepped by hand (the preparation solves from the
predicted state), the joint loop (another algorithm: the closed loops agree closely, not to the
bit), ``simulate`` of the same split loop (the controller object's commands, to round-off).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.cooperative import (
    CooperativeModel,
    cooperative_control,
    cooperative_feedback,
    cooperative_init,
    cooperative_prepare,
    cooperative_prepare_at,
    relative_state,
)

CFG = qj.SimConfig(steps=40, horizon=10, init_iters=5)  # tests/test_controller.py's joint loop
SPLIT = dataclasses.replace(CFG, rti_split=True)


@pytest.fixture(scope="module")
def prepared():
    sc = qj.scenario("landing_l1_ge", cooperative=True)
    cfg = SPLIT.resolve(sc.nmpc.prediction_model, sc.x0.dtype).solver
    args = (sc.env, sc.landing_height, sc.nmpc, sc.model, sc.ts, cfg)
    start = jax.jit(lambda: cooperative_init(sc.x0, sc.ugv0, sc.env, sc.landing_height, sc.nmpc,
                                             sc.model, sc.ts, cfg, 5))()
    x_rel0 = relative_state(sc.x0, sc.ugv0, sc.env.ugv_position0[2])
    nm, _ = jax.jit(lambda s, x: cooperative_prepare_at(s, x, jnp.zeros(()), *args))(start,
                                                                                     x_rel0)
    return sc, cfg, start, nm


def _feedback(sc, nm, x):
    return cooperative_feedback(nm, jnp.asarray(x), sc.ugv0, sc.env, sc.nmpc, sc.model, sc.x0)


def test_feedback_is_the_prepared_affine_law_in_the_joint_box(prepared):
    sc, _, _, nm = prepared
    x0 = np.asarray(sc.x0)
    lo, hi = (np.asarray(b) for b in CooperativeModel().input_bounds(sc.model))
    u0, ok, x_rel = _feedback(sc, nm, x0)
    assert bool(ok) and np.asarray(u0).shape == (6,)
    np.testing.assert_allclose(np.asarray(u0), np.clip(np.asarray(nm.prepared.u0), lo, hi),
                               rtol=0, atol=1e-15)
    d = np.zeros(13)
    d[[0, 2, 7, 9]] = [1e-3, -2e-3, 5e-3, 1e-3]
    u1 = np.asarray(_feedback(sc, nm, x0 + d)[0])
    d_rel = np.concatenate([d, np.zeros(4)])  # the UGV's report unchanged
    np.testing.assert_allclose(u1 - np.asarray(u0), np.asarray(nm.prepared.K) @ d_rel,
                               rtol=1e-9, atol=1e-15)
    # a measurement with a NaN: the start's state instead, never the NaN
    bad = x0.copy()
    bad[4] = np.nan
    np.testing.assert_array_equal(np.asarray(_feedback(sc, nm, bad)[0]), np.asarray(u0))


def test_feedback_gain_is_the_joint_solves_derivative(prepared):
    sc, cfg, start, nm = prepared
    x0 = np.asarray(sc.x0)
    K = np.asarray(nm.prepared.K)
    solve = jax.jit(lambda x: cooperative_control(start, x, sc.ugv0, jnp.zeros(()), sc.env,
                                                  sc.landing_height, sc.nmpc, sc.model, sc.ts,
                                                  cfg, sc.x0)[0])
    for h in (8e-3, 2e-3):
        d = np.zeros(13)
        d[[0, 2, 9]] = [h, -h, 2 * h]
        step = np.abs(K[:, :13] @ d).max()
        assert step > 1e-5  # the perturbation moves the command
        diff = np.asarray(solve(jnp.asarray(x0 + 2 * d))) - np.asarray(solve(jnp.asarray(x0 + d)))
        assert np.abs(diff - K[:, :13] @ d).max() < 1e-6 * step


def test_preparation_solves_from_the_predicted_joint_state(prepared):
    sc, cfg, _, nm = prepared
    y = np.asarray(sc.x0) + np.r_[0.01, 0, -0.01, np.zeros(10)]
    u, ok, x_rel = _feedback(sc, nm, y)
    prepare = jax.jit(lambda ok: cooperative_prepare(nm, x_rel, u, ok, jnp.zeros(()), sc.env,
                                                     sc.landing_height, sc.nmpc, sc.model,
                                                     sc.ts, cfg))
    nxt, _ = prepare(ok)
    x_pred = np.asarray(CooperativeModel().step(x_rel, u, sc.model, sc.ts))
    np.testing.assert_allclose(np.asarray(nxt.prepared.x0), x_pred, rtol=0, atol=1e-15)
    # a command that is not finite keeps the memory
    kept, _ = prepare(jnp.asarray(False))
    for a, b in zip(jax.tree.leaves(kept), jax.tree.leaves(nm), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


@pytest.mark.slow  # ~1 min: the joint loop split and whole, and the object, compiled cold
def test_split_joint_loop_flies_as_the_whole_one_and_the_object_gives_its_commands():
    sc = qj.scenario("landing_l1_ge", cooperative=True)
    whole, split = qj.simulate(sc, CFG), qj.simulate(sc, SPLIT)
    dx = np.abs(np.asarray(split.x)[:, :3] - np.asarray(whole.x)[:, :3]).max()
    assert 0 < dx < 1e-3, dx  # another algorithm (the law, not a solve, gives the command)
    np.testing.assert_allclose(np.asarray(split.u_ugv), np.asarray(whole.u_ugv), atol=1e-3)
    ctl = qj.Controller(sc, SPLIT)
    us, ws = [], []
    for k in range(SPLIT.steps):
        us.append(ctl.feedback(np.asarray(split.x_measured[k]), np.asarray(split.ugv[k]),
                               k * float(sc.ts)))
        ws.append(ctl.last["ugv_command"])
        ctl.prepare()
    np.testing.assert_allclose(np.array(us), np.asarray(split.u_applied), rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(np.array(ws), np.asarray(split.u_ugv), rtol=1e-12, atol=1e-15)
