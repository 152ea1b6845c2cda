"""A fleet on one deck: separation constraints, the schedule, downwash, collisions, failures.

Oracles: the constraints' rows against their definitions written out per neighbour; the
horizon fields against an explicit stage-by-stage evaluation; the downwash force against its
formula for a vehicle straight below another; two vehicles whose straight paths cross against
the same fleet without coordination (which comes closer than the separation: the test can fail);
``fleet = 1`` against the single-vehicle loop to the bit; a poisoned or failed vehicle against
the same fleets without it.
"""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.constraints import DownwashCylinder, Separation, at_nodes
from quadjax.fleets import (
    FLEET_OUTCOMES,
    _downwash,
    pad_layout,
    pair_distances,
    vehicle_targets,
)
from quadjax.ocp import constraint_problem
from quadjax.scenarios import stack

PARAMS = qj.crazyflie()
#: one short loop for the fleet runs of the default tier (compiled once per fleet structure)
SHORT = qj.SimConfig(steps=250, horizon=40, init_iters=20)
#: two vehicles whose straight paths to their pads cross: each starts 0.6 m to the side of the
#: deck's axis where the other's pad is
CROSSING = dict(pads=[[0.0, -0.25], [0.0, 0.25]], start_offsets=[[0.0, 0.6, 0.0], [0.0, -0.6, 0.0]],
                slot_gap=0.0, collision_distance=0.15)


def test_separation_rows_against_their_definition():
    others = jnp.array([[[0.1, 0.0, 1.0], [5.0, 5.0, 5.0], [0.0, 0.3, 1.2]]])
    c = Separation(jnp.asarray(0.2), others, jnp.array([1.0, 0.0, 1.0]))
    x = qj.hover_state((0.0, 0.0, 1.0))
    g = at_nodes(c, 0)(x, None, None)
    d = [0.1, None, np.sqrt(0.3**2 + 0.2**2)]
    expected = [(0.04 - d[0] ** 2) / 0.4, -1.0, (0.04 - d[2] ** 2) / 0.4]
    np.testing.assert_allclose(np.asarray(g), expected, rtol=1e-14)
    assert g[0] > 0 and g[2] < 0  # 10 cm is too close, 36 cm is not


def test_downwash_cylinder_rows_against_their_definition():
    x = qj.hover_state((0.0, 0.0, 1.0))
    # straight above within the length: inside; beside: outside; far above: outside
    others = jnp.array([[[0.05, 0.0, 1.5], [0.3, 0.0, 1.0], [0.0, 0.0, 2.5]]])
    c = DownwashCylinder(jnp.asarray(0.15), jnp.asarray(1.0), others, jnp.ones(3))
    g = np.asarray(at_nodes(c, 0)(x, None, None))
    side = [(0.15**2 - 0.05**2) / 0.3, (0.15**2 - 0.09) / 0.3, 0.15**2 / 0.3]
    vertical = [(1 - 0.25) / 2, 1 / 2, (1 - 1.5**2) / 2]
    np.testing.assert_allclose(g, np.minimum(side, vertical), rtol=1e-14)
    assert g[0] > 0 and g[1] < 0 and g[2] < 0


def test_horizon_fields_give_each_stage_its_node():
    N = 5
    others = jnp.arange((N + 1) * 2 * 3, dtype=float).reshape(N + 1, 2, 3) / 10.0
    c = Separation(jnp.asarray(0.3), others, jnp.array([1.0, 1.0]))
    xs = jnp.stack([qj.hover_state((0.1 * k, 0.2, 0.3 * k)) for k in range(N + 1)])
    cons = constraint_problem((c,), PARAMS, jnp.zeros((N + 1, 13)), N, 4)
    stage = jax.vmap(cons.stage)(xs[:-1], jnp.zeros((N, 4)), cons.stage_args)
    terminal = cons.terminal(xs[-1], cons.terminal_args)
    for k in range(1, N):
        d = np.linalg.norm(np.asarray(xs[k, :3])[None] - np.asarray(others[k]), axis=1)
        np.testing.assert_allclose(np.asarray(stage[k]), (0.09 - d**2) / 0.6, rtol=1e-13)
    np.testing.assert_array_equal(np.asarray(stage[0]), -1.0)  # x_0 is measured, not decided
    d = np.linalg.norm(np.asarray(xs[-1, :3])[None] - np.asarray(others[-1]), axis=1)
    np.testing.assert_allclose(np.asarray(terminal), (0.09 - d**2) / 0.6, rtol=1e-13)


def test_pad_layout_fits_the_deck_and_keeps_its_pitch():
    for n in (1, 2, 3, 4, 8, 16):
        pads = pad_layout(n)
        assert pads.shape == (n, 2)
        assert np.all(np.abs(pads) <= 0.5)
        if n > 1:
            d = np.asarray(pair_distances(jnp.asarray(np.c_[pads, np.zeros(n)])))
            assert np.min(d) >= 0.25 - 1e-12, n  # the 1 m deck's grid of 0.25 m cells
    np.testing.assert_allclose(pad_layout(4), [[-0.25, 0.25], [0.25, 0.25], [-0.25, -0.25],
                                               [0.25, -0.25]])


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(n=0), "n"),
        (dict(n=2.0), "n"),
        (dict(n=3, pads=[[0.0, 0.0], [0.3, 0.0]]), "pads"),  # more vehicles than pads
        (dict(n=2, pads=[[0.0, 0.0], [0.6, 0.0]]), "pads"),  # outside the 1 m deck
        (dict(n=2, pads=[[0.0, 0.0], [0.1, 0.0]]), "pads"),  # closer than the separation
        (dict(n=2, separation=0.0), "separation"),
        (dict(n=2, separation=-0.1), "separation"),
        (dict(n=2, downwash_radius=0.0), "downwash_radius"),
        (dict(n=2, transfer_speed=float("nan")), "transfer_speed"),
        (dict(n=3, order=[0, 0, 1]), "order"),
        (dict(n=2, vehicles=[{}]), "vehicles"),
        (dict(n=2, mission="hover"), "mission"),
        (dict(n=2, scheme="sequential"), "scheme"),
        (dict(n=2, start_offset=[0.1, 0.2]), "start_offset"),  # `quadjax fleet --set` values
        (dict(n=2, platform_half_size="abc"), "platform_half_size"),
        (dict(n=2, platform_half_size=[0.5, 0.5, 0.5]), "platform_half_size"),
        # a take-off starts on the pads: a start setting would silently do nothing
        (dict(n=2, mission="takeoff", start_jitter=0.1), "start_jitter"),
        (dict(n=2, mission="takeoff", start_offset=(1.0, 0.0, 0.0)), "start_offset"),
        (dict(n=2, mission="takeoff", start_offsets=[[0.0, 0.0, 1.0]] * 2), "start_offsets"),
        (dict(n=2, mission="takeoff", vehicles=[{"start_offset": (0.1, 0.0, 0.0)}, {}]),
         "start_offset"),
        (dict(n=2, cooperative=True), "cooperative"),  # the fleet's loop plans no UGV input
    ],
)
def test_bad_fleets_fail_naming_the_field(kw, field):
    with pytest.raises((ValueError, TypeError), match=field):
        qj.fleet("landing_l1_ge", **kw)


def test_a_vehicles_own_start_offset_adds_to_the_formations():
    """``vehicles[i]["start_offset"]`` moves vehicle i from its place in the formation (it was
    overwritten by the formation's offset)."""
    plain = np.asarray(qj.fleet("landing_l1_ge", n=2).vehicles.x0)
    moved = np.asarray(qj.fleet("landing_l1_ge", n=2,
                                vehicles=[{"start_offset": (0.3, -0.2, 0.1)}, {}]).vehicles.x0)
    np.testing.assert_allclose(moved[0, :3] - plain[0, :3], [0.3, -0.2, 0.1], atol=1e-12)
    np.testing.assert_array_equal(moved[1], plain[1])


def test_simulate_fleet_refuses_what_is_not_its_input():
    fl = qj.fleet("landing_l1_ge", n=2)
    with pytest.raises(TypeError, match="config is a str, not a SimConfig"):
        qj.simulate_fleet(fl, "abc")
    with pytest.raises(TypeError, match="not a FleetScenario"):
        qj.simulate_fleet(qj.scenario("landing_l1_ge"), SHORT)
    with pytest.raises(ValueError, match="simulate_fleet_batch\\(\\): pads has shape \\(2, 2\\).*stack"):
        qj.simulate_fleet_batch(fl, SHORT)
    with pytest.raises(ValueError, match="simulate_fleet\\(\\): pads has shape \\(1, 2, 2\\)"):
        qj.simulate_fleet(stack([fl]), SHORT)


def test_bad_vehicle_override_names_the_vehicle():
    with pytest.raises(ValueError, match="vehicle 1.*mass_factor"):
        qj.fleet("landing_l1_ge", n=2, vehicles=[{}, {"mass_factor": -1.0}])
    with pytest.raises(ValueError, match="unknown landing scenario"):
        qj.fleet("hover", n=2)


def test_schedule_holds_then_descends_and_takeoff_ramps_to_the_station():
    fl = qj.fleet("landing_l1_ge", n=2, slot_gap=1.0, hold_height=0.55, transfer_speed=0.25)
    deck_z, h = 0.25, 0.05
    at0 = np.asarray(vehicle_targets(fl, 0.0))
    np.testing.assert_allclose(at0[:, 2], [deck_z + h, deck_z + 0.55])  # the second waits
    np.testing.assert_allclose(at0[:, :2], np.asarray(fl.pads), atol=1e-15)
    at = np.asarray(vehicle_targets(fl, 2.0))  # one second after its slot: 0.25 m lower
    np.testing.assert_allclose(at[1, 2], deck_z + 0.55 - 0.25)
    np.testing.assert_allclose(at[:, 0], np.asarray(fl.pads[:, 0]) + 0.5 * 2.0)  # on the deck
    late = np.asarray(vehicle_targets(fl, 5.0))
    np.testing.assert_allclose(late[:, 2], deck_z + h)
    up = qj.fleet("landing_l1_ge", n=2, mission="takeoff", slot_gap=1.0)
    goal = np.asarray(up.stations) + [0.0, 0.0, deck_z]
    np.testing.assert_allclose(np.asarray(vehicle_targets(up, 60.0)), goal, atol=1e-12)
    before = np.asarray(vehicle_targets(up, 0.5))  # the second still on its pad
    np.testing.assert_allclose(before[1], [0.25 + 0.25, 0.0, deck_z + h], atol=1e-12)
    np.testing.assert_allclose(np.asarray(up.vehicles.x0[:, 0:3]), np.asarray(
        vehicle_targets(up, 0.0)), atol=1e-15)  # the take-off starts on the pads


def test_the_wake_keeps_its_momentum_and_pushes_where_the_rule_allows():
    """The downwash is the air's, not the constraint's: the wake of a hovering vehicle carries
    its weight as momentum flux at every depth (quadrature of rho u^2 over the plane against
    m g, momentum theory), and the push on a vehicle below is gain rho A u^2 (hand formula),
    also outside the constraint's cylinder (1.5 m below, where the rule allows a vehicle)."""
    from quadjax.fleets import AIR_DENSITY, wake_velocity

    weight = float(PARAMS.mass * PARAMS.gravity)
    rho = np.linspace(0.0, 1.5, 30001)
    for dz in (1e-6, 0.2, 0.7, 1.5):
        u = np.asarray(wake_velocity(PARAMS, jnp.asarray(rho**2), jnp.asarray(dz)))
        flux = AIR_DENSITY * np.trapezoid(u**2 * 2 * np.pi * rho, rho)
        np.testing.assert_allclose(flux, weight, rtol=1e-6)
    assert float(wake_velocity(PARAMS, 0.0, -0.1)) == 0.0  # nothing above the vehicle

    fl = qj.fleet("landing_l1_ge", n=3, downwash_gain=0.3)
    x = jnp.stack([qj.hover_state(p) for p in ((0.0, 0.0, 1.0), (0.05, 0.0, 2.5),
                                                (2.0, 0.0, 1.2))])
    status = jax.vmap(lambda _: qj.STATUS.flying)(jnp.arange(3))
    f = np.asarray(_downwash(fl, x, status))
    area = 4 * np.pi * float(np.mean(PARAMS.rotor_radius)) ** 2
    u0 = 2 * np.sqrt(weight / (2 * AIR_DENSITY * area))
    b0 = np.sqrt(area * np.log(2) / np.pi)
    b = b0 + 0.1 * 1.5
    u = u0 * b0 / b * np.exp(-np.log(2) * 0.05**2 / b**2)
    expected = 0.3 * AIR_DENSITY * area * u**2
    assert float(fl.downwash_length) < 1.5  # below the constraint's cylinder: allowed there
    np.testing.assert_allclose(f[0], [0.0, 0.0, -expected], rtol=1e-12)
    assert expected > 0.02 * weight
    np.testing.assert_array_equal(f[1], 0.0)  # nobody above it
    assert np.max(np.abs(f[2])) < 1e-30  # 1.95 m off the wake's axis: its Gaussian tail
    off = qj.fleet("landing_l1_ge", n=3)
    np.testing.assert_array_equal(np.asarray(_downwash(off, x, status)), 0.0)


@pytest.mark.slow  # ~35 s: the default tier keeps the crossing fleet
def test_fleet_of_one_is_the_single_vehicle_loop_to_the_bit():
    """The fleet's loop with one vehicle is the single vehicle's (unbatched) loop program,
    ``simulate_core`` jitted (``simulate`` runs the one-lane batch program, whose XLA arithmetic
    is the batch's: tests/test_closed_loop.py)."""
    import equinox as eqx

    from quadjax.closed_loop import simulate_core

    cfg = qj.SimConfig(steps=60, horizon=20, init_iters=10)
    sc = qj.scenario("landing_l1_ge")
    single = eqx.filter_jit(simulate_core)(sc, cfg.resolve(sc.nmpc.prediction_model, sc.x0.dtype))
    one = qj.simulate_fleet(qj.fleet("landing_l1_ge", n=1), cfg)
    for name in ("x", "p_ref", "u_nmpc", "u_l1", "u_applied", "thrust", "status"):
        np.testing.assert_array_equal(np.asarray(getattr(one, name))[0],
                                      np.asarray(getattr(single, name)), err_msg=name)


@pytest.mark.slow  # ~25 s each: the default tier's fleet-of-one and crossing loops hold the fleet
@pytest.mark.parametrize("mission", ["landing", "takeoff"])
def test_each_vehicle_starts_towards_its_own_reference(mission):
    """Each vehicle's controller starts with its own first reference (its pad, or its hold point
    above it), so the first step's velocity estimate (4.2.13) is the deck's 0.5 m/s; it started
    from the deck's centre, an estimate of 25-45 m/s that stretched the first horizon 25-45 m."""
    from quadjax.fleets import _fleet_init
    from quadjax.reference import estimate_velocity

    fl = qj.fleet("landing_l1_ge", n=4, mission=mission)
    loops = eqx.filter_jit(_fleet_init)(fl, qj.SimConfig(steps=5, horizon=6, init_iters=3))
    ts = float(np.asarray(fl.vehicles.ts)[0])
    np.testing.assert_allclose(np.asarray(loops.nmpc.p_ref_prev),
                               np.asarray(vehicle_targets(fl, 0.0)), rtol=0, atol=1e-12)
    v = jax.vmap(estimate_velocity, in_axes=(0, 0, None))(
        vehicle_targets(fl, ts), loops.nmpc.p_ref_prev, ts)
    if mission == "landing":  # every vehicle waits or descends with the deck
        np.testing.assert_allclose(np.asarray(v), np.tile([0.5, 0.0, 0.0], (4, 1)), atol=1e-9)
    else:  # the first in the order already climbs: at most the deck's and the transfer speed
        speed = np.linalg.norm(np.asarray(v), axis=1)
        assert np.all(speed <= 0.5 + float(fl.transfer_speed) + 1e-9), speed


@pytest.fixture(scope="module")
def crossing():
    """The crossing pair with the prioritised scheme (the uncoordinated pair, its own program,
    is run by its test in the slow tier)."""
    fl = qj.fleet("landing_l1_ge", n=2, scheme="priority", **CROSSING)
    return {"priority": (fl, qj.simulate_fleet(fl, SHORT))}


@pytest.mark.slow
def test_crossing_paths_keep_the_separation(crossing):
    fl, tr = crossing["priority"]
    m = qj.fleet_metrics(tr, fl)
    assert float(m["min_distance_m"]) >= float(fl.separation), float(m["min_distance_m"])
    assert int(m["collisions"]) == 0 and int(m["lost"]) == 0
    # the paths did cross: vehicle 0 (first in the order) flew across the deck's axis to its
    # pad's side, the other gave way
    x = np.asarray(tr.x)
    assert x[0, 0, 1] > 0.5 and x[0, -1, 1] < 0.0
    assert x[1, 0, 1] < -0.5
    # steps with the rows unmet, per vehicle: the first in the order has no rows (it yields to
    # nobody), the count is the solver results' (a numpy count of the two codes)
    from quadjax.mpc import RESULTS

    codes = np.asarray(tr.solver_result)
    unmet = np.isin(codes, [RESULTS.constraints_violated._value, RESULTS.infeasible._value])
    np.testing.assert_array_equal(np.asarray(m["rows_unmet_steps"]), unmet.sum(axis=1))
    assert int(m["rows_unmet_steps"][0]) == 0


@pytest.mark.slow  # ~30 s: the fleet loop without constraints is one more cold compile
def test_without_coordination_the_same_pair_collides():
    fl = qj.fleet("landing_l1_ge", n=2, scheme="none", **CROSSING)
    tr = qj.simulate_fleet(fl, SHORT)
    m = qj.fleet_metrics(tr, fl)
    assert float(m["min_distance_m"]) < float(fl.collision_distance)
    collided = qj.STATUS.names.index("collided")
    assert np.all(np.asarray(tr.status[:, -1]) == collided)
    assert FLEET_OUTCOMES[int(m["fleet_outcome"])] == "vehicle_lost"
    # both frozen where they met
    k = int(np.argmax(np.asarray(tr.status[0]) == collided))
    np.testing.assert_array_equal(np.asarray(tr.x[:, k]), np.asarray(tr.x[:, -1]))


@pytest.mark.slow
def test_a_failed_or_poisoned_vehicle_leaves_the_others_flying():
    """Vehicle 1 of one fleet loses rotor 4, vehicle 2 of another starts from NaN: the others
    fly on, and the first fleet, batched beside the poisoned one, is the fleet batched beside a
    copy of itself, to the bit."""
    nominal = qj.fleet("landing_l1_ge", n=3, slot_gap=0.0)
    failed = qj.fleet("landing_l1_ge", n=3, slot_gap=0.0, vehicles=[{}, {"rotor4": 0.0}, {}])
    poisoned = eqx_set_x0(nominal, 2, jnp.nan)
    batch = qj.simulate_fleet_batch(stack([failed, poisoned]), SHORT)
    status = np.asarray(batch.status[:, :, -1])
    flying = qj.STATUS.names.index("flying")
    assert status[0, 1] != flying and status[1, 2] == qj.STATUS.names.index("diverged")
    for f, others in ((0, (0, 2)), (1, (0, 1))):
        for i in others:
            assert status[f, i] == flying, (f, i)
            assert np.all(np.isfinite(np.asarray(batch.x[f, i])))
    alone = qj.simulate_fleet_batch(stack([failed, failed]), SHORT)
    np.testing.assert_array_equal(np.asarray(batch.x[0]), np.asarray(alone.x[1]))


def eqx_set_x0(fl, i, value):
    import equinox as eqx

    return eqx.tree_at(lambda f: f.vehicles.x0, fl, fl.vehicles.x0.at[i].set(value))


@pytest.mark.slow
def test_fleet_of_four_lands_on_its_pads_within_2cm():
    fl = qj.fleet("landing_l1_ge", n=4)
    tr = qj.simulate_fleet(fl, qj.SimConfig(steps=900, horizon=100))
    m = qj.fleet_metrics(tr, fl)
    assert np.all(np.asarray(m["target_error_m"]) < 0.02), m["target_error_m"]
    assert FLEET_OUTCOMES[int(m["fleet_outcome"])] == "success"
    # on its own pad: the final horizontal position relative to the deck is the pad
    rel = np.asarray(tr.x[:, -1, 0:2] - tr.p_ref[:, -1, 0:2])
    assert np.all(np.abs(rel) < 0.02)


@pytest.mark.slow
def test_takeoff_of_four_reaches_its_stations():
    fl = qj.fleet("landing_l1_ge", n=4, mission="takeoff")
    tr = qj.simulate_fleet(fl, qj.SimConfig(steps=800, horizon=100))
    m = qj.fleet_metrics(tr, fl)
    goal = np.asarray(fl.stations) + np.asarray([0.0, 0.0, 0.25])
    np.testing.assert_allclose(np.asarray(tr.x[:, -1, 0:3]), goal, atol=0.02)
    assert float(m["min_distance_m"]) >= float(fl.separation)


@pytest.mark.slow
def test_fleet_sweep_is_the_fleets_run_directly(tmp_path):
    """``fleet = 2`` in a sweep config: every run a fleet, per-vehicle metrics on a ``vehicle``
    dimension, each equal to the bit to the same fleet run through ``simulate_fleet_batch``."""
    from quadjax.sweeps import fleet_lane_metrics, parse_config

    cfg = dict(scenario="landing_l1_ge", fleet=2, duration=0.3, horizon=10, init_iters=5,
               chunk=1, grid={"separation": [0.2, 0.22]})
    ds = qj.sweep(cfg, progress=False)
    assert ds.target_error_m.dims == ("separation", "horizon", "sample", "vehicle")
    config = qj.SimConfig(steps=30, horizon=10, init_iters=5)
    for j, sep in enumerate((0.2, 0.22)):
        fl = qj.fleet("landing_l1_ge", 2, separation=sep)
        # the sweep's own compiled program (one lane, its outputs)
        m = qj.simulate_fleet_batch(stack([fl]), config, outputs=fleet_lane_metrics)
        np.testing.assert_array_equal(ds.target_error_m.values[j, 0, 0],
                                      np.asarray(m["target_error_m"])[0])
        assert ds.fleet_outcome.values[j, 0, 0] == int(m["fleet_outcome"][0])
    with pytest.raises(ValueError, match="mission"):
        parse_config(dict(scenario="landing_l1_ge", mission="takeoff"))
    with pytest.raises(ValueError, match="separation"):
        parse_config(dict(scenario="landing_l1_ge", grid={"separation": [0.2]}))
    with pytest.raises(ValueError, match="grid.separation"):
        parse_config(dict(scenario="landing_l1_ge", fleet=2, grid={"separation": [-0.2]}))


@pytest.mark.slow
def test_joint_plan_is_no_worse_than_the_distributed_fixed_point():
    """The centralised OCP's optimum is feasible and costs at most what the prioritised scheme's
    fixed point costs (which is feasible for the joint problem too), and at least what the two
    vehicles' own optima ignoring each other cost."""
    from quadjax.fleet_ocp import distributed_plan, joint_plan

    kw = dict(pads=[[0.0, -0.25], [0.0, 0.25]], slot_gap=0.0,
              start_offsets=[[-2.0, 0.15, -4.45], [-2.0, -0.15, -4.45]])
    fl = qj.fleet("landing_l1_ge", 2, **kw)
    cfg = qj.SolverConfig(horizon=30)
    joint = joint_plan(fl, fl.vehicles.x0, 0.0, cfg)
    dist = distributed_plan(fl, fl.vehicles.x0, 0.0, cfg)
    free = distributed_plan(qj.fleet("landing_l1_ge", 2, scheme="none", **kw), fl.vehicles.x0,
                            0.0, cfg)
    assert float(joint.max_violation) < 1e-5 and float(dist.max_violation) < 1e-5
    assert float(free.min_distance) < 0.25 < float(joint.min_distance) + 1e-5
    assert float(free.total) <= float(joint.total) <= float(dist.total) * (1 + 1e-6)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--n", "0"], "--n"),
        (["--n", "2", "--vehicle", "5:rotor4=0.5"], "--vehicle"),
        (["--n", "2", "--vehicle", "rotor4=0.5"], "--vehicle"),
        (["--n", "2", "--set", "separation=-1"], "separation"),
        (["--n", "2", "--set", "pads=[[0, 0], [0.1, 0]]"], "pads"),
        (["--n", "2", "--duration", "nan"], "--duration"),
        (["--n", "2", "--set", "no_such_thing=1"], "no_such_thing"),
        (["--n", "2", "--contact", "--set", "t_min=-0.1"], "t_min"),
        (["--n", "2", "--contact", "--set", "cooperative=true"], "cooperative"),
    ],
)
def test_fleet_command_refuses_bad_input_in_one_line(argv, needle, tmp_path, capsys):
    from quadjax.cli import main

    assert main(["fleet", *argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "out").exists()  # nothing written


@pytest.mark.slow
def test_fleet_command_writes_its_run(tmp_path):
    from quadjax.cli import main
    from quadjax.trajectories import load_trajectories

    out = tmp_path / "fleet"
    argv = ["fleet", "--n", "2", "--duration", "0.2", "--horizon", "10", "--quiet",
            "--no-animation", "--vehicle", "1:mass_factor=1.2", "--out", str(out)]
    assert main(argv) == 0
    import json

    record = json.loads((out / "fleet.json").read_text())
    assert record["fleet"]["fleet_outcome"] in FLEET_OUTCOMES
    assert len(record["vehicles"]["target_error_m"]) == 2
    runs = load_trajectories(out / "trajectories.npz")
    assert list(runs) == ["vehicle_0", "vehicle_1"] and runs["vehicle_0"].x.shape == (21, 13)
    assert (out / "fleet.png").stat().st_size > 0 and (out / "summary.md").exists()
    assert main([*argv[:-2], "--set", "separation=0.21", "--out", str(out)]) == 2  # another run


def test_start_jitter_draws_each_vehicle_and_a_sweep_pairs_them_by_sample():
    """``start_jitter`` moves each vehicle's start by its own seeded N(0, jitter) draw in x and
    y; a fleet sweep seeds them from its seed and the sample, the same at every grid point."""
    from quadjax.sweeps import parse_config, run_table
    from quadjax.sweeps.plan import monte_carlo_draws, resolve_runs

    nominal = qj.fleet("landing_l1_ge", 3)
    moved = qj.fleet("landing_l1_ge", 3, start_jitter=0.05, jitter_seed=7)
    draws = np.random.default_rng(7).normal(0.0, 0.05, (3, 2))
    delta = np.asarray(moved.vehicles.x0 - nominal.vehicles.x0)
    np.testing.assert_allclose(delta[:, 0:2], draws, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(delta[:, 2:], 0.0)
    with pytest.raises(ValueError, match="jitter_seed"):
        qj.fleet("landing_l1_ge", 2, jitter_seed=-1)
    with pytest.raises(ValueError, match="start_jitter"):
        qj.fleet("landing_l1_ge", 2, start_jitter=-0.1)
    config = parse_config(dict(scenario="landing_l1_ge", fleet=2, samples=3, seed=2,
                               grid={"start_jitter": [0.02, 0.05]}))
    runs = run_table(config)
    kwargs = resolve_runs(config, runs, monte_carlo_draws(config, np.float64))
    seeds = [kw["jitter_seed"] for kw in kwargs]
    assert seeds[:3] == seeds[3:] and len(set(seeds[:3])) == 3  # paired, one per sample


def test_a_contact_fleet_flies_touchdown_missions_from_its_pads():
    """``contact=True``: every vehicle's touchdown mission (a physical thrust box); a take-off
    starts at rest on its own pad (the single take-off's start moved by the pad), the later
    slots held; the turns and the neighbours' view follow the schedule and the missions."""
    from quadjax.fleets import fleet_view, mission_states, vehicle_turns
    from quadjax.touchdown import PHASES

    land = qj.fleet("landing_l1_ge", n=4, contact=True)
    assert land.contact and float(land.vehicles.touchdown.takeoff[0]) == 0.0
    assert np.all(np.asarray(land.vehicles.plant.t_min) >= 0)
    up = qj.fleet("landing_l1_ge", n=4, mission="takeoff", contact=True)
    single = qj.scenario("landing_l1_ge", mission="takeoff")
    pads = np.asarray(up.pads)
    np.testing.assert_allclose(np.asarray(up.vehicles.x0[:, :3]),
                               np.asarray(single.x0[:3]) + np.c_[pads, np.zeros(4)], atol=1e-15)
    np.testing.assert_allclose(np.asarray(up.vehicles.landing_height), 0.2)
    deck0 = jnp.asarray(single.env.ugv_position0)
    ms = mission_states(up, deck0)
    assert [PHASES[int(p)] for p in ms.phase] == ["spinup", "down", "down", "down"]
    np.testing.assert_allclose(np.asarray(ms.deck_prev[:, :2]), np.asarray(deck0[:2]) + pads)
    slots = np.asarray(up.slots)
    for t in (0.0, slots[2], slots[2] + 0.01):
        np.testing.assert_array_equal(np.asarray(vehicle_turns(up, t)), t >= slots)
    # a landing's turn: its hold over, the reference down at landing_height above its pad
    hold_end = slots + (float(land.hold_height) - 0.2) / float(land.transfer_speed)
    hold_end[0] = 0.0
    for t in (0.0, 1.0, 2.0):
        np.testing.assert_array_equal(np.asarray(vehicle_turns(land, t)), t >= hold_end - 1e-12)
    phase = jnp.asarray([PHASES.index(p) for p in ("approach", "settle", "down", "descend")])
    flying, landed = fleet_view(land, None, phase)  # the controllers' own view (no plant status)
    np.testing.assert_array_equal(np.asarray(flying), [True, True, False, True])
    np.testing.assert_array_equal(np.asarray(landed), [False, False, True, False])


@pytest.mark.parametrize("kw, field", [
    (dict(contact="yes"), "contact"),
    (dict(contact=True, vehicles=[{"mission": "touchdown"}, {}]), "vehicles[i].mission"),
    (dict(contact=True, pads=[[0.49, 0.0], [-0.25, 0.0]]), "feet's half span"),
    (dict(contact=True, vehicles=[{}, {"arm_length": 0.4}]), "vehicle 1's feet"),
])
def test_bad_contact_fleets_fail_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=field.replace("[", r"\[").replace("]", r"\]")):
        qj.fleet("landing_l1_ge", n=2, **kw)


@pytest.mark.slow  # ~3 min: the contact fleet's loop compiled, 14 s of landing and 4 s of take-off
def test_a_contact_fleet_of_four_lands_on_and_takes_off_from_its_pads():
    """Every vehicle ends resting on its own pad (status ``landed``: all feet on the deck, at
    rest for 0.5 s), one at a time by its slot, with the separation held through touchdown; the
    take-off starts at rest on the pads and reaches the stations."""
    cfg = qj.SimConfig(steps=1400, horizon=50)
    fl = qj.fleet("landing_l1_ge", n=4, contact=True)
    tr = qj.simulate_fleet(fl, cfg)
    m = qj.fleet_metrics(tr, fl)
    landed = qj.STATUS.names.index("landed")
    assert np.all(np.asarray(tr.status[:, -1]) == landed)
    assert FLEET_OUTCOMES[int(m["fleet_outcome"])] == "success"
    assert np.all(np.asarray(m["target_error_m"]) < 0.02), m["target_error_m"]
    assert float(m["min_distance_m"]) >= float(fl.separation)
    assert np.all(np.asarray(m["touchdown_vertical_speed_mps"]) < float(fl.vehicles.crash_speed[0]))
    # on its own pad: the resting position relative to the deck's centre is the pad
    deck = np.asarray(qj.environment.ugv_position(tr.t[0, -1], jax.tree.map(lambda a: a[0],
                                                                         fl.vehicles.env)))
    np.testing.assert_allclose(np.asarray(tr.x[:, -1, :2]) - deck[:2], np.asarray(fl.pads),
                               atol=0.02)
    up = qj.fleet("landing_l1_ge", n=4, mission="takeoff", contact=True)
    tu = qj.simulate_fleet(up, qj.SimConfig(steps=400, horizon=50))
    assert np.all(np.asarray(tu.status[:, 0]) == landed)
    assert np.all(np.asarray(tu.status[:, -1]) == qj.STATUS.names.index("flying"))
    lift = np.asarray(tu.touch.liftoff)
    # each lifts off after its slot, within the spin-up
    assert np.all((lift > np.asarray(up.slots)) & (lift < np.asarray(up.slots) + 0.2)), lift
    assert float(qj.fleet_metrics(tu, up)["min_distance_m"]) >= float(up.separation)


def test_fleet_command_names_the_mujoco_extra(tmp_path, capsys, monkeypatch):
    import sys

    from quadjax.cli import main

    monkeypatch.setitem(sys.modules, "mujoco", None)
    out = tmp_path / "out"
    assert main(["fleet", "--n", "2", "--contact", "--world", "mujoco", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "quadjax[mujoco]" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.slow
def test_the_fleet_controller_gives_the_fleets_commands(crossing):
    """``FleetController`` (the fleet's controllers as one object, for another engine) fed the
    crossing pair's measurements gives that run's commands: the same stage functions, the plans
    and the separation rows from the controllers' own memory (no plant status; the pair flies
    throughout, so the plant's statuses would say the same)."""
    fl, tr = crossing["priority"]
    assert np.all(np.asarray(tr.status) == qj.STATUS.names.index("flying"))
    ctl = qj.FleetController(fl, SHORT)
    deck = np.asarray(jax.vmap(qj.environment.ugv_position, in_axes=(0, None))(
        jnp.asarray(tr.t[0]), jax.tree.map(lambda a: a[0], fl.vehicles.env)))
    y = np.asarray(tr.x_measured)
    u = np.stack([ctl.step(y[:, k], deck[k]) for k in range(60)], axis=1)
    np.testing.assert_allclose(u, np.asarray(tr.u_applied)[:, :60], rtol=0, atol=1e-12)
    np.testing.assert_allclose(ctl.last["p_ref"], np.asarray(tr.p_ref)[:, 59], atol=1e-12)
    with pytest.raises(ValueError, match=r"shape \(2, 13\)"):
        ctl.step(y[0, 0], deck[0])


@pytest.mark.slow
def test_vehicle_controllers_exchanging_plans_give_the_fleets_commands(crossing):
    """The distributed MPC distributed: one ``VehicleController`` per vehicle, each publishing
    its plan and then solving with its neighbour's publication of the period, gives the crossing
    pair's commands (to round-off: a lane alone against the lane of a ``vmap``). The exchange is
    what keeps them apart: the yielding vehicle deaf to its neighbour's plan (NaN: nothing
    usable) departs from the run once the separation binds, the leader does not."""
    fl, tr = crossing["priority"]
    vcs = [qj.VehicleController(fl, i, SHORT) for i in range(fl.size)]
    deck = np.asarray(jax.vmap(qj.environment.ugv_position, in_axes=(0, None))(
        jnp.asarray(tr.t[0]), jax.tree.map(lambda a: a[0], fl.vehicles.env)))
    y = np.asarray(tr.x_measured)
    steps = y.shape[1]

    def run(deaf):
        for v in vcs:
            v.reset()
        u = np.zeros((fl.size, steps, 4))
        for k in range(steps):
            pubs = [v.publish(y[i, k]) for i, v in enumerate(vcs)]
            plans = np.stack([p for p, _ in pubs])
            resting = np.array([r for _, r in pubs])
            if deaf:
                plans[:] = np.nan
            for i, v in enumerate(vcs):
                u[i, k] = v.step(y[i, k], deck[k], plans, resting)
        return u

    u_run = np.asarray(tr.u_applied)
    np.testing.assert_allclose(run(False), u_run, rtol=0, atol=1e-12)
    np.testing.assert_allclose(vcs[1].last["p_ref"], np.asarray(tr.p_ref)[1, steps - 1], atol=1e-12)
    gap = np.abs(run(True) - u_run).max(axis=(1, 2))
    assert gap[0] < 1e-12 and gap[1] > 1e-2, gap
    with pytest.raises(ValueError, match=r"plans.*shape \(2, 41, 3\)"):
        vcs[0].step(y[0, 0], deck[0], np.zeros((1, 41, 3)), [False, False])
    with pytest.raises(ValueError, match="a vehicle of the fleet, 0 ... 1"):
        qj.VehicleController(fl, 2, SHORT)


@pytest.mark.slow  # ~50 s: the split fleet loop and three split controllers compiled
def test_split_fleet_controllers_give_the_split_fleets_commands():
    """The real-time iteration split for a fleet (``SimConfig(rti_split=True)``): the
    ``FleetController``'s feedback phase (the commands from each vehicle's law, no solve, no
    plan) then its preparation (the solves with the separation) give ``simulate_fleet``'s split
    run of the crossing pair; ``VehicleController``s sending each command before reading their
    neighbours' plans give it too (to round-off), and deaf to the plans in their preparation
    the yielding one departs: the plans reach the solve through the preparation alone."""
    cfg = dataclasses.replace(SHORT, rti_split=True)
    fl = qj.fleet("landing_l1_ge", n=2, scheme="priority", **CROSSING)
    tr = qj.simulate_fleet(fl, cfg)
    assert float(qj.fleet_metrics(tr, fl)["min_distance_m"]) >= float(fl.separation)
    deck = np.asarray(jax.vmap(qj.environment.ugv_position, in_axes=(0, None))(
        jnp.asarray(tr.t[0]), jax.tree.map(lambda a: a[0], fl.vehicles.env)))
    y, u_run = np.asarray(tr.x_measured), np.asarray(tr.u_applied)
    steps = y.shape[1]

    ctl = qj.FleetController(fl, cfg)
    u = np.zeros((fl.size, steps, 4))
    for k in range(steps):
        u[:, k] = ctl.feedback(y[:, k], deck[k])
        ctl.prepare()
    np.testing.assert_allclose(u, u_run, rtol=0, atol=1e-12)
    assert len(ctl.stats["feedback_s"]) == len(ctl.stats["prepare_s"]) == steps

    vcs = [qj.VehicleController(fl, i, cfg) for i in range(fl.size)]

    def run(deaf):
        for v in vcs:
            v.reset()
        for k in range(steps):
            pubs = [v.publish(y[i, k]) for i, v in enumerate(vcs)]
            for i, v in enumerate(vcs):  # every command out before any plan is read
                u[i, k] = v.feedback(y[i, k], deck[k])
            plans = np.stack([p for p, _ in pubs])
            if deaf:
                plans[:] = np.nan
            for v in vcs:
                v.prepare(plans, [r for _, r in pubs])
        return u.copy()

    np.testing.assert_allclose(run(False), u_run, rtol=0, atol=1e-12)
    gap = np.abs(run(True) - u_run).max(axis=(1, 2))
    assert gap[0] < 1e-12 and gap[1] > 1e-2, gap
    with pytest.raises(ValueError, match="has not run"):
        vcs[0].feedback(y[0, 0], deck[0])
        vcs[0].feedback(y[0, 0], deck[0])
    with pytest.raises(ValueError, match=r"deck.*shape \(3,\)"):
        ctl.feedback(y[:, 0], deck[0][:2])
