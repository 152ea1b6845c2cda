"""The delay-aware controller: the NMPC starts from the measurement predicted over the delay.

Oracle: with a plant that is the controller's model (no ground effect, no L1) the prediction over
the delay is exact, so a delay-aware controller with a late measurement flies the undelayed
landing (to round-off); with no delay it is the thesis' controller to the bit.
"""

import jax
import numpy as np
import pytest

import quadjax as qj

CFG = qj.SimConfig(steps=80, horizon=10, max_delay=3)


def _x(name, **kw):
    return np.asarray(qj.simulate(qj.scenario(name, **kw), CFG).x)


@pytest.mark.slow
def test_prediction_over_the_delay_is_exact_for_a_perfect_model():
    reference = _x("landing_nmpc")
    aware = _x("landing_nmpc", measurement_delay=3, delay_aware=True)
    late = _x("landing_nmpc", measurement_delay=3)
    np.testing.assert_allclose(aware, reference, rtol=0, atol=1e-9)
    assert np.max(np.abs(late - reference)) > 1e-4  # the delay itself is not harmless
    # no delay: the delay-aware controller is the thesis' one, bit for bit
    np.testing.assert_array_equal(_x("landing_nmpc", delay_aware=True), reference)


def test_delay_aware_bad_input():
    with pytest.raises(ValueError, match="delay_aware"):
        qj.scenario("landing_nmpc", delay_aware=True, cooperative=True)
    with pytest.raises(TypeError, match="delay_aware"):
        qj.scenario("landing_nmpc", delay_aware="yes")


@pytest.mark.slow
def test_offset_free_nmpc_removes_the_crosswind_offset():
    """The NMPC that predicts the L1's unmatched estimate as a force: the lateral offset a steady
    crosswind leaves is gone (the stock NMPC + L1 keeps it: the L1 compensates thrust only)."""
    from quadjax.model import DisturbedModel

    cfg = qj.SimConfig(steps=300, horizon=40)  # N >= 30: the hover loop is stable (stability.py)
    lateral = []
    for of in (False, True):
        # holding the landing point of a standing UGV, 0.02 N of crosswind along y
        sc = qj.scenario("wind_l1_ge", offset_free=of, speed=0.0, start_offset=(-2.0, 0.0, -4.7))
        tr = qj.simulate(sc, cfg)
        lateral.append(np.abs(np.asarray(tr.x[-50:, 1] - tr.p_ref[-50:, 1])).mean())
    assert lateral[0] > 0.02 and lateral[1] < 0.05 * lateral[0], lateral
    # the model with no force is the stock model, bit for bit
    x = qj.hover_state((0.0, 0.0, 1.0)).at[7:10].set(np.array([0.3, -0.1, 0.2]))
    u = np.full(4, 0.07)
    params = qj.crazyflie()
    np.testing.assert_array_equal(DisturbedModel().step(x, u, params, 0.01),
                                  qj.QuadrotorModel().step(x, u, params, 0.01))


def test_assumed_delay_is_the_controllers_and_fractional():
    """The delay-aware controller predicts over its own assumed delay, not the plant's: given
    the true delay explicitly it is the default controller to the bit; assuming one step less it
    is no longer exact (the plant's delay is never read); a fractional delay is a partial first
    step of the model under the command of its sample (an independent composition of steps)."""
    from quadjax.closed_loop import DelayLine, fit_delay, over_the_delay

    told = _x("landing_nmpc", measurement_delay=3, delay_aware=True, assumed_delay=0.03)
    np.testing.assert_array_equal(told, _x("landing_nmpc", measurement_delay=3, delay_aware=True))
    short = _x("landing_nmpc", measurement_delay=3, delay_aware=True, assumed_delay=0.02)
    assert np.max(np.abs(short - told)) > 1e-6
    assert np.all(np.isfinite(short))

    sc = qj.scenario("landing_nmpc", measurement_delay=3, delay_aware=True, assumed_delay=0.025)
    config = fit_delay(CFG, sc)
    assert config.max_delay == 3
    rng = np.random.default_rng(0)
    u = 0.066 + 0.01 * rng.standard_normal((3, 4))  # the commands of samples 6, 7, 8 (ring 3)
    i = 9
    mbuf = np.empty((3, 4))
    for s in (6, 7, 8):
        mbuf[s % 3] = u[s - 6]
    y = np.asarray(qj.hover_state((0.1, 0.0, 1.0))).copy()
    y[7:10] = (0.3, -0.2, 0.1)
    buf = DelayLine(np.zeros((3, 13)), np.zeros((3, 4)), mbuf)
    got = np.asarray(jax.jit(lambda y, b: over_the_delay(sc, config, y, b, i))(y, buf))
    model, dt = qj.QuadrotorModel(), 0.01
    x = model.step(y, u[0], sc.model, 0.5 * dt)  # from 9 - 2.5 = 6.5 to 7 under sample 6's
    for s in (7, 8):
        x = model.step(x, u[s - 6], sc.model, dt)
    np.testing.assert_allclose(got, np.asarray(x), rtol=0, atol=1e-14)


@pytest.mark.slow
def test_a_jittered_delay_delivers_the_newest_arrived_measurement():
    """Each sample's measurement is late by ``measurement_delay`` plus its own draw; the
    controller sees the newest that has arrived (a loop over the draws in numpy, not the
    loop's vectorised selection): ages within the bounds, stamps never going back."""
    lag, jitter = 1, 2
    sc = qj.scenario("landing_nmpc", measurement_delay=lag, delay_jitter=jitter, noise_seed=5)
    tr = qj.simulate(sc, CFG)
    x, seen = np.asarray(tr.x), np.asarray(tr.x_measured)
    d = np.asarray(jax.vmap(lambda j: qj.environment.arrival_delay(j, lag, jitter, sc.env))(
        np.arange(CFG.steps)))
    assert set(np.unique(d)) == {1, 2, 3}
    stamps = []
    for i in range(CFG.steps):
        arrived = [j for j in range(i + 1) if j + d[j] <= i]
        stamps.append(max(arrived) if arrived else -1)
        expected = x[stamps[-1]] if arrived else np.asarray(sc.x0)
        np.testing.assert_array_equal(seen[i], expected)
    assert np.all(np.diff(stamps) >= 0)
    ages = np.arange(CFG.steps)[3:] - np.asarray(stamps)[3:]
    assert ages.min() >= lag and ages.max() <= lag + jitter and len(set(ages)) > 1


def test_assumed_delay_and_jitter_bad_input():
    with pytest.raises(ValueError, match="assumed_delay"):
        qj.scenario("landing_nmpc", assumed_delay=0.02)  # no delay-aware controller to assume it
    with pytest.raises(ValueError, match="assumed_delay >= 0"):
        qj.scenario("landing_nmpc", delay_aware=True, assumed_delay=-0.01)
    for bad in (-1, 0.5):
        with pytest.raises(ValueError, match="delay_jitter an integer"):
            qj.scenario("landing_nmpc", delay_jitter=bad)
