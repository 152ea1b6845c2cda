"""``quadjax.Controller``: the closed loop's controller as an object stepped once per period.

Oracles: a ``simulate`` run of the same scenario (its measurements in, its commands out: the same
stage functions, compiled as another XLA program, so equal to round-off: XLA:CPU fuses multiplies
and adds into FMAs per program, which no flag turns off), the analytic hover command, a fake clock
for the accounting, JAX's own compile log for "nothing compiles while it runs".
"""

import logging

import numpy as np
import pytest
from _shared import LOOP

import quadjax as qj
from quadjax import controller as ctl_module
from quadjax.environment import ugv_position

CFG = LOOP  # the landing's simulate program is tests/test_closed_loop.py's


@pytest.fixture(scope="module")
def controller_run():
    sc = qj.scenario("landing_l1_ge")
    return sc, qj.simulate(sc, CFG), qj.Controller(sc, CFG)


def _replay(ctl, sc, tr, steps, age=None):
    us = []
    for k in range(steps):
        deck = np.asarray(ugv_position(k * sc.ts, sc.env))
        us.append(ctl.step(np.asarray(tr.x_measured[k]), deck, k * float(sc.ts), age=age))
    return np.array(us)


def _assert_commands(us, tr, steps):
    ua = np.asarray(tr.u_applied)[:steps]
    # one ulp of a 0.07 N thrust is 1.4e-17; the steps of the loop leave them a few ulp apart
    np.testing.assert_allclose(us, ua, rtol=1e-12, atol=1e-15)


def test_commands_are_the_simulated_runs(controller_run):
    """A ``simulate`` run's measurements fed to the object give that run's commands (NMPC + L1,
    after saturation), and its parts: the NMPC's and the L1's."""
    sc, tr, ctl = controller_run
    ctl.reset()
    us = _replay(ctl, sc, tr, CFG.steps)
    _assert_commands(us, tr, CFG.steps)
    np.testing.assert_allclose(ctl.last["u_nmpc"], np.asarray(tr.u_nmpc[CFG.steps - 1]),
                               rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ctl.last["u_l1"], np.asarray(tr.u_l1[CFG.steps - 1]),
                               rtol=1e-9, atol=1e-15)
    assert ctl.stats["calls"] == CFG.steps and ctl.plan.shape == (CFG.horizon, 4)
    # a reset starts the same run again, to the bit
    ctl.reset()
    again = _replay(ctl, sc, tr, 5)
    assert again.tobytes() == us[:5].tobytes()


@pytest.mark.slow  # ~30 s: its own simulate program; the default tier replays the landing and the touchdown
def test_delay_aware_controller_keeps_its_own_command_memory():
    """The delay-aware controller predicts over the delay with the commands it sent: its memory
    is the object's, and the commands are the simulated run's."""
    cfg = qj.SimConfig(steps=80, horizon=10, max_delay=3)  # tests/test_delay.py's program
    sc = qj.scenario("landing_nmpc", measurement_delay=3, delay_aware=True)
    tr = qj.simulate(sc, cfg)
    ctl = qj.Controller(sc, cfg)
    _assert_commands(_replay(ctl, sc, tr, cfg.steps), tr, cfg.steps)
    # told a wrong delay (10 ms), the object given each measurement's age from its stamp (30 ms)
    # flies the commands of the run that knew it; without the ages it does not
    wrong = qj.Controller(qj.scenario("landing_nmpc", measurement_delay=3, delay_aware=True,
                                      assumed_delay=0.01), cfg)
    _assert_commands(_replay(wrong, sc, tr, cfg.steps, age=0.03), tr, cfg.steps)
    wrong.reset()
    assert np.max(np.abs(_replay(wrong, sc, tr, cfg.steps) - np.asarray(tr.u_applied))) > 1e-6
    with pytest.raises(ValueError, match="age"):
        wrong.step(np.asarray(tr.x_measured[0]), np.zeros(3), 0.0, age=-0.01)


def test_a_late_ugv_report_is_the_deck_of_d_steps_ago(controller_run):
    """The UGV's report 3 steps late (``ugv_delay``): the loop's controller is the object fed
    the deck of 3 steps ago (the start's before the start), leading it by the 30 ms it assumes
    (``assumed_ugv_delay``); the trajectory's reference is the true target, and the late
    report is not harmless. Both are values of the landing's programs (nothing compiles)."""
    sc, tr0, _ = controller_run
    d = 3
    late = qj.scenario("landing_l1_ge", ugv_delay=d, assumed_ugv_delay=0.03)
    tr = qj.simulate(late, CFG)
    ctl = qj.Controller(late, CFG)
    us = []
    for k in range(CFG.steps):
        deck = np.asarray(ugv_position(max(k - d, 0) * late.ts, late.env))
        us.append(ctl.step(np.asarray(tr.x_measured[k]), deck, k * float(late.ts)))
    _assert_commands(np.array(us), tr, CFG.steps)
    np.testing.assert_array_equal(tr.p_ref, tr0.p_ref)  # the true target above the deck
    assert np.max(np.abs(np.asarray(tr.u_applied - tr0.u_applied))) > 1e-6


def test_a_deck_age_per_call_is_that_periods_lead(controller_run):
    """``ctl.step(..., deck_age=a)``: the object of the thesis' controller (no lead), told each
    deck report's age, gives the commands of the loop whose controller leads the late report
    by ``a`` (the run of the test above); a negative age is one line."""
    _, _, ctl = controller_run
    d = 3
    late = qj.scenario("landing_l1_ge", ugv_delay=d, assumed_ugv_delay=0.03)
    tr = qj.simulate(late, CFG)
    ctl.reset()
    us = []
    for k in range(CFG.steps):
        deck = np.asarray(ugv_position(max(k - d, 0) * late.ts, late.env))
        us.append(ctl.step(np.asarray(tr.x_measured[k]), deck, k * float(late.ts),
                           deck_age=0.03))
    _assert_commands(np.array(us), tr, CFG.steps)
    with pytest.raises(ValueError, match="deck_age = -0.01") as e:
        ctl.step(np.asarray(tr.x_measured[0]), deck, 0.0, deck_age=-0.01)
    assert "\n" not in str(e.value)


def test_leading_a_late_report_by_its_age_is_the_true_target():
    """``lead_reference``: a report ``a`` s old of a target moving at constant velocity ``v``,
    led by ``a`` with the velocity estimate (4.2.13) of two such reports, is the target now;
    with ``a = 0`` it is the report, to the bit."""
    import jax.numpy as jnp

    from quadjax.reference import estimate_velocity, lead_reference

    p0, v, ts, a = np.array([0.3, -1.0, 0.05]), np.array([1.5, 0.2, 0.0]), 0.01, 0.05
    for t in (0.2, 1.0, 3.7):
        rep, rep_prev = p0 + v * (t - a), p0 + v * (t - ts - a)
        v_hat = estimate_velocity(jnp.asarray(rep), jnp.asarray(rep_prev), ts)
        np.testing.assert_allclose(lead_reference(jnp.asarray(rep), v_hat, a), p0 + v * t,
                                   rtol=0, atol=1e-12)
        same = lead_reference(jnp.asarray(rep), v_hat, 0.0)
        assert np.asarray(same).tobytes() == np.asarray(rep).tobytes()


def test_hover_at_rest_commands_the_hover_thrust():
    """At rest on its reference (the deck below it by the landing height), the NMPC's command is
    the hover thrust m g / 4 per rotor, the analytic equilibrium (R on u - hover)."""
    target = np.array([0.0, 0.0, 1.0])
    x0 = np.asarray(qj.hover_state(tuple(target)))
    ctl = qj.Controller(qj.scenario("hover"), CFG)
    ctl.reset(x0)
    deck = target - np.array([0.0, 0.0, float(ctl.scenario.landing_height)])
    for _ in range(3):
        u = ctl.step(x0, deck, 0.0)
    np.testing.assert_allclose(u, float(qj.hover_thrust(ctl.scenario.model)), rtol=1e-6)


def test_nothing_compiles_while_it_runs(controller_run, caplog):
    """2,000 steps, reset included: JAX logs no compilation (``jax_log_compiles``), and the
    process's memory stays flat (less than 20 MB between step 500 and step 2,000)."""
    import resource

    import jax

    sc, tr, ctl = controller_run
    ctl.reset()
    x = np.asarray(tr.x_measured[0])
    deck = np.asarray(ugv_position(0.0, sc.env))
    with jax.log_compiles(True), caplog.at_level(logging.DEBUG):
        caplog.clear()
        for k in range(2000):
            if k == 500:
                rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            ctl.step(x, deck, 0.01 * k)
        ctl.reset(x)
        ctl.step(x, deck, 0.0)
    compiles = [r.getMessage() for r in caplog.records if "ompil" in r.getMessage()]
    assert compiles == []
    grown_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss
    assert grown_kb < 20_000


def test_accounting_with_a_fake_clock(controller_run, monkeypatch):
    """Latency and misses are counted from the clock: with a clock that advances 4 ms inside
    every other call and 20 ms inside the others (a 10 ms period), half the calls miss."""
    sc, tr, ctl = controller_run
    ctl.reset()
    ticks = iter(np.cumsum([0.0] + [0.004, 0.0, 0.020, 0.0] * 10))
    monkeypatch.setattr(ctl_module.time, "perf_counter", lambda: float(next(ticks)))
    x, deck = np.asarray(tr.x_measured[0]), np.asarray(ugv_position(0.0, sc.env))
    for k in range(10):
        ctl.step(x, deck, 0.01 * k)
    assert ctl.stats["calls"] == 10 and ctl.stats["misses"] == 5
    lat = ctl.latency()
    assert lat["max"] == pytest.approx(0.020) and lat["median"] == pytest.approx(0.012)


def test_bad_measurements_are_refused_or_held(controller_run):
    """A state of the wrong shape is one clear error; a NaN state or deck is held: the plan's
    input for the instant is applied, nothing is solved (the memory is unchanged), it is counted."""
    sc, tr, ctl = controller_run
    ctl.reset()
    x, deck = np.asarray(tr.x_measured[0]), np.asarray(ugv_position(0.0, sc.env))
    ctl.step(x, deck, 0.0)
    with pytest.raises(ValueError, match=r"shape \(12,\), not \(13,\)"):
        ctl.step(x[:12], deck, 0.01)
    with pytest.raises(ValueError, match="deck has shape"):
        ctl.step(x, deck[:2], 0.01)
    before = ctl.plan.copy()
    expect = ctl.plan_input()
    u = ctl.step(np.full(13, np.nan), deck, 0.01)
    assert ctl.stats["held"] == 1 and u.tobytes() == expect.tobytes()
    assert ctl.plan.tobytes() == before.tobytes()
    ctl.step(x, np.array([np.nan, 0.0, 0.0]), 0.02)
    assert ctl.stats["held"] == 2


def test_scenarios_it_cannot_run_are_one_line():
    with pytest.raises(ValueError, match="l1_substeps"):
        qj.Controller(qj.scenario("landing_l1_ge"), qj.SimConfig(steps=10, horizon=10,
                                                                 l1_substeps=2))
    with pytest.raises(TypeError, match="not a Scenario"):
        qj.Controller("landing_l1_ge", CFG)


@pytest.mark.slow  # ~35 s: the joint loop's simulate and the object compiled cold
def test_the_cooperative_controller_gives_the_runs_thrusts_and_ugv_commands():
    """The cooperative controller as an object: handed a ``simulate`` run's measurements and the
    UGV's states, it gives that run's thrusts and the UGV's commands (the joint NMPC's, in the
    UGV's box); a UGV state of the wrong shape is one line (the split iteration:
    tests/test_cooperative_split.py)."""
    cfg = qj.SimConfig(steps=40, horizon=10, init_iters=5)
    sc = qj.scenario("landing_l1_ge", cooperative=True)
    tr = qj.simulate(sc, cfg)
    ctl = qj.Controller(sc, cfg)
    us, ws = [], []
    for k in range(cfg.steps):
        us.append(ctl.step(np.asarray(tr.x_measured[k]), np.asarray(tr.ugv[k]), k * 0.01))
        ws.append(ctl.last["ugv_command"])
    _assert_commands(np.array(us), tr, cfg.steps)
    np.testing.assert_allclose(np.array(ws), np.asarray(tr.u_ugv), rtol=1e-12, atol=1e-15)
    with pytest.raises(ValueError, match="deck_age with a cooperative controller"):
        ctl.step(np.asarray(tr.x_measured[0]), np.asarray(tr.ugv[0]), 0.0, deck_age=0.01)
    with pytest.raises(ValueError, match=r"ugv has shape \(3,\), not \(4,\)"):
        ctl.step(np.asarray(tr.x_measured[0]), np.zeros(3))
    # the UGV's state reported 3 steps late (ugv_delay): the joint NMPC of the loop is the
    # object fed the UGV's state of 3 steps ago (its start's before the start)
    d = 3
    late = qj.scenario("landing_l1_ge", cooperative=True, ugv_delay=d)
    tr = qj.simulate(late, cfg)
    ctl = qj.Controller(late, cfg)
    us = [ctl.step(np.asarray(tr.x_measured[k]), np.asarray(tr.ugv[max(k - d, 0)]), k * 0.01)
          for k in range(cfg.steps)]
    _assert_commands(np.array(us), tr, cfg.steps)
