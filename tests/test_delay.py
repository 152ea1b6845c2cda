"""The delay-aware controller: the NMPC starts from the measurement predicted over the delay.

Oracle: with a plant that is the controller's model (no ground effect, no L1) the prediction over
the delay is exact, so a delay-aware controller with a late measurement flies the undelayed
landing (to round-off); with no delay it is the thesis' controller to the bit.
"""

import numpy as np
import pytest

import quadjax as qj

CFG = qj.SimConfig(steps=80, horizon=10, max_delay=3)


def _x(name, **kw):
    return np.asarray(qj.simulate(qj.scenario(name, **kw), CFG).x)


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
