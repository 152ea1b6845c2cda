"""Closed loop, scenarios, metrics and CLI: short runs with a small horizon (one shared compile)."""

import json
import math
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from _shared import LOOP

import quadjax as qj
from quadjax.closed_loop import STATUS, SimConfig, simulate_batch
from quadjax.metrics import check_claims, run_metrics, to_records

CFG = LOOP  # one program for the batch of 3 and one for the single runs of this module


@pytest.fixture(scope="module")
def batch_run():
    names = ["landing_nmpc", "landing_nmpc_ge", "landing_l1_ge"]
    batch = qj.scenarios(names)
    return names, batch, simulate_batch(batch, CFG)


def test_unknown_scenario_and_bad_overrides():
    with pytest.raises(ValueError, match="unknown scenario"):
        qj.scenario("landing_on_mars")
    with pytest.raises(ValueError, match="unknown override"):
        qj.scenario("hover", wind=3.0)
    with pytest.raises(ValueError, match="speed"):
        qj.scenario("landing_nmpc", speed=-1.0)
    with pytest.raises(ValueError, match="cutoff"):
        qj.scenario("landing_l1_ge", l1_cutoff=0.0)
    with pytest.raises(ValueError, match="a > 0"):
        qj.scenario("landing_l1_ge", l1_a=-1.0)
    with pytest.raises(ValueError, match="l1_substeps"):
        SimConfig(l1_substeps=0)
    with pytest.raises(ValueError, match="steps"):
        SimConfig(steps=0)
    with pytest.raises(ValueError, match="linearize"):
        SimConfig(linearize="columns")
    with pytest.raises(ValueError, match="linearize"):
        qj.SolverConfig(linearize="rows")
    with pytest.raises(TypeError, match="SimConfig.*'nmpc_iters'.*shorthands"):
        SimConfig(nmpc_iters=2)  # neither the loop's option nor a solver shorthand
    # the shorthands are the composed solver's options, not copies of them
    composed = SimConfig(steps=7, solver=qj.SolverConfig(mode="rti", linearize="auto", horizon=9))
    assert SimConfig(steps=7, horizon=9) == composed
    assert composed.horizon == composed.solver.horizon == 9


def test_simulate_refuses_what_is_not_its_input():
    """A config that is not a SimConfig, and a batch where one scenario is expected (or the
    reverse), fail at once naming what to pass, not inside the trace."""
    sc = qj.scenario("landing_l1_ge")
    with pytest.raises(TypeError, match="config is a str, not a SimConfig"):
        qj.simulate(sc, "abc")
    with pytest.raises(TypeError, match="scenario is a dict, not a Scenario"):
        qj.simulate({"x0": 1.0}, CFG)
    with pytest.raises(ValueError, match="simulate_batch: scenarios.x0 has shape \\(13,\\).*stack"):
        qj.simulate_batch(sc, CFG)
    with pytest.raises(ValueError, match="simulate: scenario.x0 has shape \\(2, 13\\).*simulate_batch"):
        qj.simulate(qj.scenarios(["hover", "landing_nmpc"]), CFG)


def test_config_is_static():
    assert jax.tree.leaves(CFG) == []
    assert jax.tree.leaves(CFG.solver) == []


def test_trajectory_shapes_and_reference(batch_run):
    names, batch, tr = batch_run
    B, K = len(names), CFG.steps
    assert tr.x.shape == (B, K + 1, 13)
    assert tr.u_nmpc.shape == (B, K, 4)
    assert tr.status.shape == (B, K + 1)
    # the reference is the deck centre raised by the landing height, moving at 0.5 m/s along x
    t = np.asarray(tr.t[0])
    np.testing.assert_allclose(np.asarray(tr.p_ref[0, :, 0]), 0.5 * t, atol=1e-12)
    np.testing.assert_allclose(np.asarray(tr.p_ref[0, :, 2]), 0.25 + 0.05, atol=1e-12)
    # applied thrust respects the box; quaternions stay unit
    tmax = float(qj.crazyflie().t_max)
    assert np.all(np.abs(np.asarray(tr.u_applied)) <= tmax + 1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(tr.x[..., 3:7]), axis=-1), 1.0, atol=1e-12)


def test_ground_effect_absent_far_from_ground(batch_run):
    # at 5 m the ground effect factor is 1 + 1.1e-5: with and without it the runs agree to ~1e-5,
    # and the L1 estimates ~nothing in the first steps
    names, _, tr = batch_run
    np.testing.assert_allclose(np.asarray(tr.x[0]), np.asarray(tr.x[1]), atol=1e-4)
    assert np.max(np.abs(np.asarray(tr.u_l1[2]))) < 2e-3


def _same_run(a, b, where):
    """Every array of two trajectories equal bit for bit (NaNs where the other has them)."""
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), where


@pytest.mark.slow  # ~30 s of single runs; test_every_chapter_5_run_equals_its_lane_in_the_batch stays
def test_vmap_equals_single_runs(batch_run):
    """A lane of a batch is its single run, bit for bit: the kernels' arithmetic is the source's
    in both (docs/development.md, the contract), and the loop's XLA code is the same per lane."""
    names, batch, tr = batch_run
    for i, name in enumerate(names):
        single = qj.simulate(qj.scenario(name), CFG)
        _same_run(single, jax.tree.map(lambda a, i=i: a[i], tr), name)


@pytest.mark.slow  # two cold compiles; a solve's lane bits stay in the default tier (test_ocp_step)
def test_every_chapter_5_run_equals_its_lane_in_the_batch():
    """``simulate`` of each chapter-5 scenario and its lane of the batch of all ten (what
    ``reproduce`` runs) give the same trajectory, bit for bit, so a reported nominal number does
    not depend on the entry point."""
    names = list(qj.SCENARIOS)
    batch = qj.scenarios(names)
    tr = simulate_batch(batch, CFG)
    for i, name in enumerate(names):
        _same_run(qj.simulate(qj.scenario(name), CFG), jax.tree.map(lambda a, i=i: a[i], tr), name)


@pytest.mark.slow  # ~20 s; the default tier keeps the vmapped solve's poisoned lane and the fault batch's rotor loss
def test_poisoned_lanes_leave_every_other_lane_exactly_as_it_was(batch_run):
    """Poison set inside the stacked arrays (a NaN initial velocity in lane 0, a plant a million
    times too heavy and an NMPC model with a 1e-9 kg mass in lane 1): lane 2 returns exactly, bit
    for bit, what it returns in the clean batch, and equals its single run."""
    names, batch, tr = batch_run
    bad = eqx.tree_at(lambda s: s.x0, batch, batch.x0.at[0, 7].set(jnp.nan))
    bad = eqx.tree_at(lambda s: s.plant.mass, bad, bad.plant.mass.at[1].set(2.7e4))
    bad = eqx.tree_at(lambda s: s.model.mass, bad, bad.model.mass.at[1].set(1e-9))
    tr_bad = simulate_batch(bad, CFG)
    assert int(tr_bad.status[0, -1]) == STATUS.names.index("diverged")
    assert float(tr_bad.x[1, 0, 2] - tr_bad.x[1, -1, 2]) > 1.0  # the heavy plant falls
    for a_bad, a in zip(jax.tree.leaves(tr_bad), jax.tree.leaves(tr), strict=True):
        np.testing.assert_array_equal(np.asarray(a_bad[2]), np.asarray(a[2]))
    single = qj.simulate(qj.scenario(names[2]), CFG)
    _same_run(jax.tree.map(lambda a: a[2], tr_bad), single, names[2])
    assert np.all(np.isfinite(np.asarray(tr_bad.x[1:])))


def test_poisoned_lane_of_a_vmapped_solve():
    """The same property one level down: a vmapped ``solve_ocp`` with a NaN lane and a lane of
    absurd mass returns, for the clean lane, exactly its result in the clean batch."""
    N = 20
    params = qj.crazyflie()
    xref = jnp.tile(qj.hover_state((0.0, 0.0, 0.3)), (N + 1, 1))
    q = jnp.asarray(qj.nmpc.TABLE_5_2_Q_FAR)
    weights = qj.CostWeights(q, jnp.full(4, 1.0), q, jnp.full(4, qj.hover_thrust(params)))
    x0s = jnp.stack([qj.hover_state((2.0, 0.0, 5.0))] * 3).at[1, 0].set(1.0)
    masses = jnp.full(3, params.mass)
    cfg = qj.SolverConfig(horizon=N)

    def solve(x0, mass):
        p = eqx.tree_at(lambda p: p.mass, params, mass)
        return qj.solve_ocp(x0, xref, weights, p, 0.01, cfg)

    run = jax.jit(jax.vmap(solve))
    clean = run(x0s, masses)
    bad = run(x0s.at[0, 8].set(jnp.nan), masses.at[1].set(1e6))
    lane = lambda tree, i: jax.tree.map(lambda a: a[i], tree)
    assert lane(bad, 0).result == qj.RESULTS.nonfinite
    for a_bad, a in zip(jax.tree.leaves(bad), jax.tree.leaves(clean), strict=True):
        np.testing.assert_array_equal(np.asarray(a_bad[2]), np.asarray(a[2]))


@pytest.mark.slow
def test_contact_is_detected_not_integrated_through():
    # start 2 cm above the deck, falling at 1 m/s, under the UGV: touches within a few steps at
    # about 1 m/s (> crash speed 0.5) -> crashed, frozen on the deck, never below it
    sc = qj.scenario("landing_nmpc", speed=0.0)
    x0 = qj.hover_state((0.0, 0.0, 0.27)).at[9].set(-1.0)
    sc = eqx.tree_at(lambda s: s.x0, sc, x0)
    tr = qj.simulate(sc, CFG)
    assert int(tr.status[-1]) == STATUS.names.index("crashed")
    assert 0.9 < float(tr.touchdown_speed) < 1.2
    assert float(jnp.min(tr.x[:, 2])) >= 0.25 - 1e-12
    assert float(tr.event_time) < 0.05


def test_soft_touchdown_is_a_landing_and_rides_the_deck():
    sc = qj.scenario("landing_nmpc", speed=0.5, crash_speed=2.0)
    x0 = qj.hover_state((0.0, 0.0, 0.26)).at[9].set(-1.0).at[7].set(0.5)
    sc = eqx.tree_at(lambda s: s.x0, sc, x0)
    tr = qj.simulate(sc, CFG)
    assert int(tr.status[-1]) == STATUS.names.index("landed")
    x = np.asarray(tr.x)
    landed = np.asarray(tr.status) == STATUS.names.index("landed")
    # rides the deck: z on the deck, x advancing with the UGV at 0.5 m/s
    np.testing.assert_allclose(x[landed, 2], 0.25, atol=1e-12)
    np.testing.assert_allclose(np.diff(x[landed, 0]), 0.5 * 0.01, rtol=1e-9)


def test_metrics_against_hand_computation(batch_run):
    names, _, tr = batch_run
    tr0 = jax.tree.map(lambda a: a[0], tr)
    m = run_metrics(tr0, 0.01)
    x, pr = np.asarray(tr0.x), np.asarray(tr0.p_ref)
    z, zr = x[:, 2], pr[:, 2]
    np.testing.assert_allclose(float(m["steady_altitude_error_m"]), np.mean(np.abs(z - zr)[-200:]))
    np.testing.assert_allclose(float(m["max_overshoot_m"]), max(0.0, np.max(zr - z)))
    err = np.linalg.norm(x[:, :3] - pr, axis=1)
    np.testing.assert_allclose(float(m["final_position_error_m"]), err[-1])
    # 60 steps from 5 m: never within 5 cm -> NaN ("never")
    assert math.isnan(float(m["settling_time_s"]))
    rec = to_records(names, tr, 0.01)
    assert rec["landing_nmpc"]["settling_time_s"] is None
    json.dumps(rec)  # JSON-serialisable


def test_settling_time_on_synthetic_trajectory():
    K = 100
    t = jnp.arange(K + 1) * 0.01
    err = jnp.where(t < 0.5, 1.0, 0.01)
    x = jnp.zeros((K + 1, 13)).at[:, 3].set(1.0).at[:, 2].set(err)
    tr = qj.Trajectory(
        t=t,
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
    m = run_metrics(tr, 0.01)
    np.testing.assert_allclose(float(m["settling_time_s"]), 0.5, atol=1e-12)
    np.testing.assert_allclose(float(m["max_overshoot_m"]), 0.0)  # starts above, never below


def test_claims_logic():
    from test_metrics import _base_metrics  # the chapter-5 pattern of metrics, hand-built

    metrics = _base_metrics()
    metrics["rotor_nmpc_ge"]["settling_time_s"] = None
    claims = check_claims(metrics)
    assert set(claims) == set(qj.metrics.CLAIMS)
    assert all(c["holds"] for c in claims.values()), claims
    metrics["landing_l1_ge"]["steady_altitude_error_m"] = 9e-3  # L1 removes only 10 %
    metrics["rotor_l1_ge"]["settling_time_s"] = None
    claims = check_claims(metrics)
    assert not claims["l1_removes_ground_effect_error"]["holds"]
    assert not claims["rotor_l1_settles_sooner"]["holds"]
    # both arms timed by the same event: from when on the run stays within 5 cm of its landing
    # point; a soft touchdown there counts from when it settled, one farther off never reaches it
    metrics["rotor_nmpc_ge"].update(outcome="landed", event_time_s=4.0, settling_time_s=4.0)
    metrics["rotor_l1_ge"]["settling_time_s"] = 3.5
    assert not check_claims(metrics)["rotor_l1_settles_sooner"]["holds"]
    metrics["rotor_l1_ge"]["settling_time_s"] = 2.9
    assert check_claims(metrics)["rotor_l1_settles_sooner"]["holds"]
    metrics["rotor_nmpc_ge"]["settling_time_s"] = None  # touched down 16 cm off: never reached
    metrics["rotor_l1_ge"]["settling_time_s"] = 4.82
    assert check_claims(metrics)["rotor_l1_settles_sooner"]["holds"]
    metrics["rotor_nmpc_ge"].update(outcome="crashed", settling_time_s=1.0)  # a crash never does
    assert check_claims(metrics)["rotor_l1_settles_sooner"]["holds"]


def _reproduce_smoke(out, *extra):
    from quadjax.cli import main

    return main(
        [
            "reproduce",
            "--out",
            str(out),
            "--scenarios",
            "landing_nmpc,landing_l1_ge",
            "--duration",
            "0.3",
            "--horizon",
            "10",  # the batch program of tests/test_trajectories.py's reproduce
            "--quiet",
            *extra,
        ]
    )


def test_cli_reproduce_smoke(tmp_path):
    """The main command, its runs, sensitivity twins, claims and figures (no Monte-Carlo: its
    sweep is one more cold compile, ``test_cli_reproduce_monte_carlo`` in the slow tier; the
    sweep's claims are tested in tests/test_sweeps.py)."""
    from quadjax.cli import main

    out = tmp_path / "out"
    assert _reproduce_smoke(out, "--samples", "0") == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"landing_nmpc", "landing_l1_ge", "provenance", "sensitivity"}
    # the sensitivity twins ran beside each scenario: 0.3 s from 5 m up, nothing can flip
    sens = metrics["sensitivity"]
    assert sens["shifts_m"] == [1e-9, -1e-9]
    assert sens["runs"]["landing_l1_ge"] == {"sensitive": False,
                                             "outcomes": ["flying", "flying", "flying"]}
    assert "steady_altitude_error_m" in metrics["landing_nmpc"]
    assert metrics["landing_nmpc"]["settled"] is False  # 0.3 s: still 5 m away
    assert metrics["provenance"]["argv"] == sys.argv and metrics["provenance"]["dtype"] == "float64"
    claims = json.loads((out / "claims.json").read_text())
    # the only claim these two scenarios can judge
    assert set(claims) == {"landing_no_overshoot", "provenance"}
    assert claims["landing_no_overshoot"]["holds"] is False  # 0.3 s: still 5 m away
    assert claims["landing_no_overshoot"]["strict"] is False
    assert claims["landing_no_overshoot"]["sensitive"] is False
    assert not (out / "claims_mc.json").exists()
    summary = (out / "summary.md").read_text()
    assert summary.startswith("# quadjax reproduce") and "(not settled)" in summary
    assert list(out.glob("*.png"))
    assert main(["reproduce", "--out", str(out), "--scenarios", "nope"]) == 2


@pytest.mark.slow  # the Monte-Carlo sweep's cold compile
def test_cli_reproduce_monte_carlo(tmp_path):
    out = tmp_path / "out"
    assert _reproduce_smoke(out) == 0
    # by default 8 perturbed copies: 0 / 8 is a decided failure
    mc = json.loads((out / "claims_mc.json").read_text())
    p = mc["claims"]["landing_no_overshoot"]
    assert (mc["samples"], p["holds"], p["verdict"], p["strict"]["verdict"]) == (
        8,
        0,
        "fails",
        "fails",
    )
    assert "**fails**: 0 / 8 (0% - 32%)" in (out / "summary.md").read_text()


@pytest.mark.slow  # ~25 s cold; the touchdown tests run plant sub-steps in the default tier
def test_l1_and_plant_substeps_agree_with_single_rate():
    # no disturbance (ground effect off, far from the deck): the L1 estimates ~nothing, so running it
    # and the plant at twice the rate changes the trajectory only by integration error (the single
    # rate is CFG, the single-run program of this module)
    sc = qj.scenario("landing_l1_ge", ge=False)
    fine = SimConfig(steps=60, horizon=20, init_iters=20, l1_substeps=2, plant_substeps=2)
    a, b = qj.simulate(sc, fine), qj.simulate(sc, CFG)
    assert np.max(np.abs(np.asarray(a.u_l1))) < 1e-3
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), atol=1e-4)
    assert not np.allclose(np.asarray(a.x), np.asarray(b.x), atol=1e-13)  # it did run differently


@pytest.mark.slow
def test_closed_loop_derivative_matches_finite_differences():
    # d(final altitude error)/d(r) through the whole closed loop (NMPC RTIs, L1, plant), forward mode
    cfg = SimConfig(steps=20, horizon=10, init_iters=10)
    base = qj.scenario("landing_l1_ge")

    def f(r):
        sc = eqx.tree_at(lambda s: s.nmpc.r, base, r * jnp.ones(4))
        tr = qj.simulate(sc, cfg)
        return tr.x[-1, 2] - tr.p_ref[-1, 2]

    r0 = jnp.asarray(1000.0)
    _, d = jax.jvp(f, (r0,), (jnp.ones(()),))
    h = 1e-2
    fd = (f(r0 + h) - f(r0 - h)) / (2 * h)
    np.testing.assert_allclose(float(d), float(fd), rtol=1e-4)


@pytest.mark.slow
def test_near_the_deck_ground_effect_offsets_the_nmpc_and_the_l1_removes_it():
    """The chapter-5 behaviour in the default tier: 4 s from 0.2 m above the landing reference
    (the deck moving at 0.5 m/s, N = 50). Without ground effect the NMPC has no steady offset; the
    ground-effect cushion pushes it up by centimetres; the L1 removes >= 95 % of that."""
    names = ["landing_nmpc", "landing_nmpc_ge", "landing_l1_ge"]
    batch = qj.scenarios(names, start_offset=(-2.0, 0.0, -4.5))
    tr = simulate_batch(batch, SimConfig(steps=400, horizon=50, init_iters=20))
    m = to_records(names, tr, 0.01)
    assert all(m[n]["outcome"] == "flying" for n in names)
    assert np.all(np.asarray(tr.x[:, -1, 2]) > 0.25)  # above the deck, not on it
    plain, ge, l1 = (m[n]["steady_altitude_error_m"] for n in names)
    assert plain < 1e-4
    assert 0.01 < ge < 0.05  # the cushion lifts the NMPC-only vehicle by centimetres
    assert l1 < 0.05 * ge
    # the offset is upward (the cushion adds lift the NMPC does not predict)
    assert float(tr.x[1, -1, 2] - tr.p_ref[1, -1, 2]) > 0.01
