"""The linearised closed loop at hover (quadjax.stability) against the things it linearises.

Oracles: central finite differences of the converged OCP (the NMPC's linear law), the real
closed loop (``simulate``: RTI NMPC, L1, lagging plant) from a small perturbation, whose
deviation must follow ``A^k`` to first order, and the block-triangular structure the L1 that
tracks the lagged thrust must produce (its loop matrix has the NMPC alone's spectrum).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import stability

N = 40  # the hover loop with Table 5.2 weights is unstable below ~N = 30 (docs/model_notes.md)
STEPS = 40
DELTA = 1e-5  # m, the perturbation of the start


def _at_hover(name, **kw):
    """A scenario whose target is hover at stability.HOVER_POSITION, starting DELTA off it."""
    start = np.array([2.0, 0.0, 5.0])  # the landing scenarios' start (Table 5.3)
    target = np.array(stability.HOVER_POSITION)
    return qj.scenario(
        name,
        speed=0.0,
        deck_height=0.0,
        landing_height=float(target[2]),
        ge=False,
        start_offset=tuple(target - start + np.array([DELTA, -DELTA, DELTA])),
        **kw,
    )


@pytest.mark.slow  # the default tier checks the whole linearisation against the simulated loop
def test_hover_gain_is_the_derivative_of_the_converged_first_input():
    sc = _at_hover("landing_nmpc")
    K = np.asarray(stability.hover_gain(sc, horizon=N))
    x_eq = qj.hover_state(stability.HOVER_POSITION)
    nm = sc.nmpc
    xref = jnp.broadcast_to(x_eq, (N + 1, 13))
    w = qj.CostWeights(nm.q_close, nm.r, nm.terminal_scale * nm.q_close, nm.u_ref)
    cfg = qj.SolverConfig(horizon=N)
    u0 = jax.jit(lambda x: qj.solve_ocp(x, xref, w, sc.model, sc.ts, cfg).u[0])
    h = 1e-6
    for j in (0, 2, 4, 7, 9, 10):  # p_x, p_z, q_x, v_x, v_z, omega_x
        e = jnp.zeros(13).at[j].set(h)
        fd = (np.asarray(u0(x_eq + e)) - np.asarray(u0(x_eq - e))) / (2 * h)
        np.testing.assert_allclose(K[:, j], fd, rtol=1e-5, atol=1e-6 * np.abs(K).max())


# both cases in the slow tier (~26 s and ~60 s from a cold cache); the default tier keeps the
# feedback gain against finite differences
@pytest.mark.slow
@pytest.mark.parametrize("tau", [0.0, 0.05])
def test_the_real_closed_loop_follows_the_linearised_one(tau):
    """The thesis' NMPC + L1 with rotors lagging by tau: stable at 0 (rho < 1), growing at 50 ms
    (rho > 1); either way the simulated deviation is A^k of the start's to first order."""
    sc = _at_hover("landing_l1_ge", plant_motor_time_constant=tau)
    A = np.asarray(stability.loop_matrix(sc, horizon=N))
    rho = float(stability.spectral_radius(A))
    assert (rho < 1.0) if tau == 0.0 else (rho > 1.0), rho
    tr = qj.simulate(sc, qj.SimConfig(steps=STEPS, horizon=N))
    x_eq = np.asarray(qj.hover_state(stability.HOVER_POSITION))
    dev = np.asarray(tr.x) - x_eq
    c = np.zeros(A.shape[0])
    c[:13] = dev[0]
    lin = [c[:13]]
    for _ in range(STEPS):
        c = A @ c
        lin.append(c[:13])
    lin = np.asarray(lin)
    scale = np.abs(lin).max()
    assert scale > DELTA  # the deviation moved
    np.testing.assert_allclose(dev, lin, rtol=0, atol=2e-3 * scale)


@pytest.mark.slow  # ~18 s of linearisations; the default tier keeps the cutoff rule's test
def test_an_l1_that_tracks_the_known_lag_leaves_the_nmpc_spectrum_alone():
    """With the predictor driven by the lagged thrust the L1 cannot feed back through the lag:
    the loop's spectral radius is the NMPC alone's, whatever the cutoff, while the thesis' L1
    (predictor driven by the command) destabilises the same plant."""
    tau = 0.04
    alone = stability.spectral_radius(
        stability.loop_matrix(_at_hover("landing_nmpc", motor_time_constant=tau), horizon=N)
    )
    for cutoff in (3.0, 40.0):
        sc = _at_hover("landing_l1_ge", motor_time_constant=tau, l1_cutoff=cutoff)
        rho = stability.spectral_radius(stability.loop_matrix(sc, horizon=N))
        np.testing.assert_allclose(rho, alone, rtol=1e-9)
    thesis = _at_hover("landing_l1_ge", plant_motor_time_constant=tau, l1_cutoff=40.0)
    assert stability.spectral_radius(stability.loop_matrix(thesis, horizon=N)) > 1.0 > alone


def test_l1_params_default_cutoff_follows_the_lag():
    assert float(qj.l1_params().cutoff) == 15.0
    assert float(qj.l1_params(vehicle=qj.crazyflie()).cutoff) == 15.0
    np.testing.assert_allclose(
        qj.l1_params(vehicle=qj.crazyflie(motor_time_constant=0.05)).cutoff, 6.0
    )
    assert (
        float(qj.l1_params(cutoff=20.0, vehicle=qj.crazyflie(motor_time_constant=0.05)).cutoff)
        == 20.0
    )
    assert float(qj.scenario("landing_l1_ge", motor_time_constant=0.1).l1.cutoff) == pytest.approx(
        3.0
    )
    assert float(qj.scenario("landing_l1_ge", plant_motor_time_constant=0.1).l1.cutoff) == 15.0
    with pytest.raises(TypeError, match="vehicle"):
        qj.l1_params(vehicle=0.05)


@pytest.mark.slow  # two 20-s fixed-point runs and a 200 x 200 Jacobian through the RTI
def test_landing_linearisation_follows_the_real_loop():
    """On the deck (ground effect, L1, moving deck, the RTI's warm start in the state): the fixed
    point is one (residual at round-off), a small perturbation of it evolves as ``A^k``, and where
    the residuals vanish (the L1 removes the ground-effect offset) the spectral radius is the
    hover analysis' with the converged gain."""
    from quadjax.closed_loop import SimConfig

    sc = qj.scenario("landing_l1_ge")
    eq = jax.jit(lambda s: stability.landing_equilibrium(s, N, 2000))(sc)
    assert float(eq[2]) < 1e-10
    A = jax.jit(lambda s, e: stability.landing_loop_matrix(s, e, N))(sc, eq)
    flat, unravel = jax.flatten_util.ravel_pytree(eq[0])
    delta = 1e-6 * jax.random.normal(jax.random.PRNGKey(1), flat.shape, flat.dtype)
    config = SimConfig(steps=1, horizon=N).resolve(sc.nmpc.prediction_model, flat.dtype)
    step = stability._landing_step(sc, config, jnp.asarray(20.0))
    c = unravel(flat + delta)
    lin = delta
    for _ in range(20):
        c = step(c)[0]
        lin = A @ lin
    real = jax.flatten_util.ravel_pytree(c)[0] - flat
    np.testing.assert_allclose(np.asarray(real), np.asarray(lin), atol=1e-3 * float(jnp.max(jnp.abs(lin))))
    rho_hover = float(stability.spectral_radius(stability.loop_matrix(sc, N)))
    np.testing.assert_allclose(float(stability.spectral_radius(A)), rho_hover, atol=1e-4)
