"""Verdicts: the settled flag, the divergence criterion, the strict claims, the decision rule.

Oracles: synthetic trajectories whose error is a closed-form function of time (an exponential's
RMS ratio over two windows is exactly exp(2 lambda)), hand-built metric records whose verdicts
follow from the thesis' words, and the Wilson interval's closed form at k = 0 and k = n.
"""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import quadjax as qj
from quadjax.closed_loop import STATUS
from quadjax.metrics import (
    DIVERGENCE_FLOOR_M,
    METRIC_NAMES,
    check_claims,
    claim_probabilities,
    decide,
    run_metrics,
    wilson_interval,
)

TS = 0.01


def _trajectory(err):
    """A Trajectory whose position error is ``err`` (all of it in z, the vehicle above p_ref)."""
    K = err.shape[0] - 1
    x = jnp.zeros((K + 1, 13)).at[:, 3].set(1.0).at[:, 2].set(err)
    return qj.Trajectory(
        t=jnp.arange(K + 1) * TS,
        x=x,
        p_ref=jnp.zeros((K + 1, 3)),
        u_nmpc=jnp.zeros((K, 4)),
        u_l1=jnp.zeros((K, 4)),
        u_applied=jnp.zeros((K, 4)),
        thrust=jnp.zeros((K, 4)),
        solver_result=jnp.zeros(K, jnp.int32),
        status=jnp.zeros(K + 1, jnp.int32),
        touchdown_speed=jnp.nan,
        event_time=jnp.nan,
    )


def test_settled_needs_the_whole_steady_window_inside_5_cm():
    t = jnp.arange(601) * TS  # 6 s
    # settles at 4.5 s: a finite settling time, but the last 2 s (from 4.01 s) are not all inside
    late = run_metrics(_trajectory(jnp.where(t < 4.5, 0.2, 0.01)), TS)
    np.testing.assert_allclose(float(late["settling_time_s"]), 4.5, atol=1e-12)
    assert not bool(late["settled"])
    # settles at 3.5 s: the window is inside
    early = run_metrics(_trajectory(jnp.where(t < 3.5, 0.2, 0.01)), TS)
    assert bool(early["settled"])
    # one sample outside at 5.5 s: the mean over the window is still far below 5 cm
    spike = run_metrics(_trajectory(jnp.where(jnp.abs(t - 5.5) < 1e-9, 0.06, 0.01)), TS)
    assert float(spike["steady_altitude_error_m"]) < 0.011
    assert not bool(spike["settled"])
    # a non-finite error is not inside
    assert not bool(run_metrics(_trajectory(jnp.full(601, jnp.nan)), TS)["settled"])


@pytest.mark.parametrize(
    "e0, lam, steps, diverging",
    [
        (1e-3, math.log(3.0) / 2, 600, True),  # x3 per 2 s, ends at 2.7 cm (inside 5 cm)
        (1e-5, math.log(3.0) / 2, 600, False),  # the same growth below the 1 cm floor
        (0.5, -0.3, 600, False),  # decaying from far away
        (2e-3, 1.0, 300, True),  # 3 s: windows of 1.5 s, ratio exp(1.5)
    ],
)
def test_error_growth_of_an_exponential_is_exp_of_lambda_times_window(e0, lam, steps, diverging):
    t = jnp.arange(steps + 1) * TS
    m = run_metrics(_trajectory(e0 * jnp.exp(lam * t)), TS)
    window = min(2.0, (steps + 1) // 2 * TS)
    np.testing.assert_allclose(float(m["error_growth"]), math.exp(lam * window), rtol=1e-10)
    assert bool(m["diverging"]) is diverging
    rms_last = float(jnp.sqrt(jnp.mean((e0 * jnp.exp(lam * t[-round(window / TS) :])) ** 2)))
    assert (rms_last > DIVERGENCE_FLOOR_M) is (diverging or lam < 0)


def test_error_growth_edge_cases():
    # constant error: growth 1; a perfect run (zero error throughout): growth 1, not NaN
    assert float(run_metrics(_trajectory(jnp.full(601, 0.3)), TS)["error_growth"]) == 1.0
    zero = run_metrics(_trajectory(jnp.zeros(601)), TS)
    assert float(zero["error_growth"]) == 1.0 and not bool(zero["diverging"])
    assert set(zero) == set(METRIC_NAMES)


def test_a_nan_error_is_never_settled_and_its_growth_undefined():
    """NaN errors at the end: no settling time (it read the NaN samples as inside 5 cm), the
    growth NaN and the run diverging (it was 1 and not diverging); claims on a NaN metric fail
    rather than raise."""
    err = jnp.full(601, 0.01).at[-5:].set(jnp.nan)
    m = run_metrics(_trajectory(err), TS)
    assert math.isnan(float(m["settling_time_s"])) and not bool(m["settled"])
    assert math.isnan(float(m["error_growth"])) and bool(m["diverging"])
    metrics = _base_metrics()
    metrics["landing_nmpc_ge"]["steady_altitude_error_m"] = None
    claims = check_claims(metrics)
    assert not claims["ground_effect_raises_error"]["holds"]
    assert not claims["l1_removes_ground_effect_error"]["holds"]


def _base_metrics():
    base = dict(
        steady_altitude_error_m=1e-6,
        max_overshoot_m=0.0,
        settling_time_s=3.0,
        final_position_error_m=0.0,
        max_tilt_deg=1.0,
        solver_failures=0,
        outcome="flying",
        touchdown_speed_mps=None,
        event_time_s=None,
        altitude_change_m=4.7,
    )
    metrics = {n: dict(base) for n in qj.SCENARIOS}
    metrics["landing_nmpc_ge"]["steady_altitude_error_m"] = 1e-2
    metrics["fast_nmpc_ge"]["steady_altitude_error_m"] = 1e-2
    metrics["heavy_nmpc_ge"].update(max_overshoot_m=0.05, outcome="crashed", event_time_s=2.0)
    metrics["heavy_l1_ge"]["max_overshoot_m"] = 0.02
    metrics["rotor_nmpc_ge"].update(settling_time_s=None, outcome="crashed", event_time_s=4.9)
    return metrics


def test_strict_claims_ask_that_the_nmpc_alone_survives():
    metrics = _base_metrics()
    claims = check_claims(metrics)
    # the chapter-5 pattern of this model: both NMPC-alone runs crash; lenient passes, strict fails
    for cid in ("heavy_l1_smaller_overshoot", "rotor_l1_settles_sooner"):
        assert claims[cid]["holds"] and not claims[cid]["strict"], cid
        assert "did not survive" in claims[cid]["strict_evidence"]
    # the claims without a strict reading: strict is the lenient verdict
    others = set(claims) - set(qj.metrics.STRICT_READINGS)
    assert others and all(claims[c]["strict"] == claims[c]["holds"] for c in others)
    # the thesis' 5.4: the NMPC alone flies, overshoots 4 cm; the L1 2 cm (half): both readings hold
    metrics["heavy_nmpc_ge"].update(max_overshoot_m=0.04, outcome="flying", event_time_s=None)
    heavy = check_claims(metrics)["heavy_l1_smaller_overshoot"]
    assert heavy["holds"] and heavy["strict"]
    metrics["heavy_l1_ge"]["max_overshoot_m"] = 0.03  # not "much smaller"
    heavy = check_claims(metrics)["heavy_l1_smaller_overshoot"]
    assert not heavy["holds"] and not heavy["strict"]
    # the thesis' 5.5: the NMPC alone survives but never reaches the platform in the run
    metrics["rotor_nmpc_ge"].update(outcome="flying", event_time_s=None)
    rotor = check_claims(metrics)["rotor_l1_settles_sooner"]
    assert rotor["holds"] and rotor["strict"]
    metrics["rotor_nmpc_ge"].update(outcome="diverged", event_time_s=4.0)
    rotor = check_claims(metrics)["rotor_l1_settles_sooner"]
    assert rotor["holds"] and not rotor["strict"]
    json.dumps(check_claims(metrics))


def test_decision_rule_against_the_closed_form_wilson_bounds():
    z2 = 1.959964**2
    for n in (1, 8, 20):
        # k = n: lower bound n / (n + z^2); k = 0: upper bound z^2 / (n + z^2)
        np.testing.assert_allclose(wilson_interval(n, n)[0], n / (n + z2), rtol=1e-12)
        np.testing.assert_allclose(wilson_interval(0, n)[1], z2 / (n + z2), rtol=1e-12)
    # with 8 samples: holds from 7 / 8, fails up to 1 / 8, undecided between
    assert [decide(k, 8) for k in range(9)] == ["fails"] * 2 + ["undecided"] * 5 + ["holds"] * 2
    assert decide(1, 1) == "undecided" and decide(0, 0) == "undecided"
    assert decide(18, 20) == "holds" and decide(13, 20) == "undecided"


def test_claim_probabilities_count_both_readings():
    """Three perturbed chapter 5s whose NMPC-alone rotor run crashes, flies, lands softly."""
    names = list(qj.SCENARIOS)
    records = []
    for outcome, settle, event in (
        ("crashed", None, 4.9),
        ("flying", None, None),
        ("landed", None, 4.4),
    ):
        m = _base_metrics()
        m["rotor_nmpc_ge"].update(outcome=outcome, settling_time_s=settle, event_time_s=event)
        records.append(m)

    def value(m, k):
        v = m[k]
        if k == "outcome":
            return STATUS.names.index(v)
        return np.nan if v is None else float(v)

    keys = [k for k in METRIC_NAMES if k in records[0]["hover"]]
    data = {
        k: (
            ("scenario", "sample", "horizon"),
            np.array([[[value(r[n], k)] for r in records] for n in names]),
        )
        for k in keys
    }
    ds = xr.Dataset(data, coords=dict(scenario=names, sample=[0, 1, 2], horizon=[100]))
    p = claim_probabilities(ds)["rotor_l1_settles_sooner"]
    # lenient: the L1's 3 s is 25 % sooner than never, never, and the soft touchdown at 4.4 s
    # (0.75 x 4.4 = 3.3): holds in all three; strict: the crash fails it
    assert (p["holds"], p["strict"]["holds"], p["samples"]) == (3, 2, 3)
    assert p["strict"]["ci95"] == wilson_interval(2, 3) and p["verdict"] == decide(3, 3)
    heavy = claim_probabilities(ds)["heavy_l1_smaller_overshoot"]
    assert (heavy["holds"], heavy["strict"]["holds"]) == (3, 0)


def test_lag_study_does_not_count_a_diverging_run_as_a_landing():
    """experiments/lag_study.py's judgement on four hand-made runs: flying near the target, the same
    but diverging, landed, and flying 6 cm off."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "experiments" / "lag_study.py"
    spec = importlib.util.spec_from_file_location("lag_study", path)
    lag_study = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(lag_study)
    flying, landed = STATUS.names.index("flying"), STATUS.names.index("landed")

    def var(values):
        return (("tau", "l1_cutoff", "mass_factor"), np.array(values, float).reshape(4, 1, 1))

    ds = xr.Dataset(
        dict(
            outcome=var([flying, flying, landed, flying]),
            final_position_error_m=var([0.01, 0.03, 0.05, 0.06]),
            steady_altitude_error_m=var([0.01, 0.02, 0.05, 0.01]),
            diverging=var([0, 1, 0, 0]),
        ),
        coords=dict(tau=[0.0, 0.01, 0.02, 0.03], l1_cutoff=[15.0], mass_factor=[1.0]),
    )
    assert lag_study._success(ds)[:, 0, 0].tolist() == [True, False, True, False]
