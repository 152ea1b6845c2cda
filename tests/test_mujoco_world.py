"""MuJoCo as a second world: its generated model against ``QuadParams`` (the torque map, mass and
inertia to round-off), its deck against the UGV's path, its contact carrying a landed vehicle,
and (slow tier) the controller flying in it: the same flight as quadjax's plant before contact,
a landing on the deck after."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax.plant import STATUS

mujoco = pytest.importorskip("mujoco")
from quadjax.worlds import mujoco as qm  # noqa: E402


@pytest.fixture(scope="module")
def world():
    sc = qj.scenario("landing_l1_ge", mission="touchdown", plant_mass=0.03,
                     plant_inertia=(2.1e-5, 2.6e-5, 3.5e-5), plant_c_tau=4.1e-3,
                     plant_arm_length=0.046)
    return sc, qm.MujocoWorld(sc)


def test_the_model_is_the_plants_mass_inertia_and_torque_map(world):
    sc, w = world
    m, d = w.model, w.data
    assert m.body_mass[w._quad] == float(sc.plant.mass)
    np.testing.assert_array_equal(m.body_inertia[w._quad], np.asarray(sc.plant.inertia))
    rng = np.random.default_rng(0)
    for _ in range(3):
        x = np.asarray(sc.x0).copy()
        q = rng.normal(size=4)
        x[3:7] = q / np.linalg.norm(q)
        u = rng.uniform(0.0, 0.15, 4)
        w.reset(x)
        d.ctrl[:] = u
        mujoco.mj_forward(m, d)
        R = np.asarray(qj.rotations.quat_to_rotmat(x[3:7]))
        # the free joint: the world-frame force R e3 sum(T) and the body torque P T of (3.1.4)
        np.testing.assert_allclose(d.qfrc_actuator[3:6], R[:, 2] * u.sum(), rtol=1e-12,
                                   atol=1e-16)
        np.testing.assert_allclose(d.qfrc_actuator[6:9], np.asarray(qj.torque_map(sc.plant)) @ u,
                                   rtol=1e-12, atol=1e-16)


def test_the_feet_are_the_plants_and_the_deck_follows_the_ugv(world):
    sc, w = world
    w.reset()
    m, d = w.model, w.data
    R = np.asarray(qj.rotations.quat_to_rotmat(sc.x0[3:7]))
    feet = np.asarray(qj.params.feet(sc.plant))
    for i, fid in enumerate(w._feet):
        lowest = d.geom_xpos[fid] - np.array([0.0, 0.0, m.geom_size[fid][0]])
        np.testing.assert_allclose(lowest, np.asarray(sc.x0[:3]) + R @ feet[i], atol=1e-15)
    top = d.geom_xpos[w._deck_geom][2] + m.geom_size[w._deck_geom][2]
    assert top == pytest.approx(float(sc.env.ugv_position0[2]), abs=1e-15)
    for _ in range(30):
        w.step(np.zeros(4))
    t = w.t
    c = np.asarray(qj.environment.ugv_position(t, sc.env))
    np.testing.assert_allclose(d.qpos[0:2], c[:2], atol=1e-12)
    np.testing.assert_allclose(d.qvel[0:2], np.asarray(qj.environment.ugv_velocity_at(t, sc.env))
                               [:2], atol=1e-12)


def test_friction_carries_a_vehicle_resting_on_the_moving_deck():
    sc = qj.scenario("landing_l1_ge", mission="touchdown")
    w = qm.MujocoWorld(sc)
    c = np.asarray(sc.env.ugv_position0)
    x = np.array(qj.hover_state(tuple(c + [0.0, 0.0, float(sc.plant.leg_length)])))
    x[7:10] = np.asarray(sc.env.ugv_velocity)
    w.reset(x)
    for _ in range(100):  # 1 s, rotors idle
        x = w.step(np.zeros(4))
    c1 = np.asarray(qj.environment.ugv_position(w.t, sc.env))
    assert np.abs(x[:2] - c1[:2]).max() < 1e-3  # carried, not left behind
    assert abs(x[7] - float(sc.env.ugv_velocity[0])) < 1e-3
    on_deck, on_ground, force = w.contacts()
    assert on_deck.all() and not on_ground.any()
    assert force == pytest.approx(float(sc.plant.mass) * 9.81, rel=1e-3)


def test_a_fleets_model_is_each_vehicles_plant_on_one_deck():
    """A fleet's MJCF: one body per vehicle with its own plant's mass, inertia and torque map
    (a heavy vehicle beside nominal ones), the feet at its start, all on one deck; the bridge's
    states and commands are per vehicle (a command to one vehicle moves none of the others)."""
    fl = qj.fleet("landing_l1_ge", n=3, mission="takeoff", contact=True,
                  vehicles=[{}, {"mass_factor": 2.0}, {}])
    w = qm.MujocoWorld(fl.vehicles)
    m, d = w.model, w.data
    assert w.n == 3 and qm.vehicle_count(fl.vehicles) == 3
    for i in range(3):
        assert m.body_mass[w._quads[i]] == float(fl.vehicles.plant.mass[i])
        np.testing.assert_array_equal(m.body_inertia[w._quads[i]],
                                      np.asarray(fl.vehicles.plant.inertia[i]))
    np.testing.assert_array_equal(w.states(), np.asarray(fl.vehicles.x0))
    u = np.zeros((3, 4))
    u[1] = np.linspace(0.01, 0.04, 4)
    d.ctrl[:] = u.reshape(-1)
    mujoco.mj_forward(m, d)
    for i in range(3):
        torque = d.qfrc_actuator[3 + 6 * i + 3:3 + 6 * i + 6]
        if i != 1:
            np.testing.assert_array_equal(torque, 0.0)
    plant1 = jax.tree.map(lambda a: a[1], fl.vehicles.plant)
    np.testing.assert_allclose(d.qfrc_actuator[12:15], np.asarray(qj.torque_map(plant1)) @ u[1],
                               rtol=1e-12, atol=1e-16)
    # resting on their pads, rotors idle: each carries its own weight on the deck
    for _ in range(20):
        w.step(np.zeros((3, 4)))
    on_deck, on_ground, force = w.fleet_contacts()
    assert on_deck.all() and not on_ground.any()
    np.testing.assert_allclose(force, np.asarray(fl.vehicles.plant.mass) * 9.81, rtol=2e-3)


def test_bad_input_is_one_line():
    sc = qj.scenario("landing_l1_ge")
    with pytest.raises(ValueError, match="timestep <= the control period"):
        qm.mjcf(sc, timestep=0.02)
    with pytest.raises(ValueError, match="whole number"):
        qm.mjcf(sc, timestep=0.003)


def test_without_mujoco_the_error_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(ImportError, match=r"quadjax\[mujoco\]"):
        qm.require_mujoco()


@pytest.mark.slow  # ~1.5 min: the controller compiled, 6 s flown in both engines
def test_before_contact_mujoco_flies_the_plants_flight_and_then_lands():
    sc = qj.scenario("landing_l1_ge", mission="touchdown")
    cfg = qj.SimConfig(steps=950, plant_substeps=10)  # both engines at 1 ms
    tm = qm.fly(sc, cfg)
    tq = qj.simulate(sc, cfg)
    first = float(tq.touch.first_contact)
    before = np.asarray(tq.t) < first - 0.1
    # a wrong frame, sign or torque map would part them by metres: they agree to 0.1 mm
    err = np.abs(tm.x[before, :3] - np.asarray(tq.x)[before, :3]).max()
    assert err < 1e-4, err
    assert STATUS.names[tm.status[-1]] == "landed"
    assert float(tm.touch.touchdown_vertical_speed) < float(sc.crash_speed)



def test_fly_bad_input_is_one_line(tmp_path, capsys, monkeypatch):
    from quadjax.cli import main

    out = str(tmp_path / "o")
    assert main(["fly", "landing_l1_ge", "--timestep", "0.02", "--out", out]) == 2
    assert "--timestep = 0.02" in capsys.readouterr().err
    assert main(["fly", "landing_l1_ge", "--timestep", "0.003", "--out", out]) == 2
    assert "whole number of timesteps" in capsys.readouterr().err
    assert main(["fly", "hover", "--out", out]) == 2
    assert "landing scenario" in capsys.readouterr().err
    monkeypatch.setitem(sys.modules, "mujoco", None)
    assert main(["fly", "landing_l1_ge", "--world", "mujoco", "--out", out]) == 2
    err = capsys.readouterr().err
    assert "quadjax[mujoco]" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # nothing written before every input passed


@pytest.mark.slow  # ~2 min: the controller and the loop compiled, 9 s flown in each world
def test_fly_both_worlds_writes_the_run_and_what_differs(tmp_path):
    import json

    from quadjax.cli import main

    out = tmp_path / "fly"
    assert main(["fly", "landing_l1_ge", "--duration", "9", "--out", str(out), "--quiet"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["quadjax"]["outcome"] == m["mujoco"]["outcome"] == "landed"
    assert (out / "touchdown.png").stat().st_size > 0
    summary = (out / "summary.md").read_text()
    assert "| outcome | landed | landed |" in summary and "Differs" in summary
    runs = qj.load_trajectories(out / "trajectories.npz")
    assert set(runs) == {"quadjax", "mujoco"} and runs["mujoco"].touch is not None


@pytest.mark.slow  # ~2.5 min: the fleet's controllers compiled, 14 s flown in both engines
def test_a_contact_fleet_lands_in_mujoco_as_in_quadjaxs_plant():
    """Four vehicles on one MuJoCo deck, their controllers one compiled object
    (:class:`quadjax.fleets.FleetController`): before the first contact the flights equal quadjax's
    fleet to 0.1 mm, and every vehicle ends resting on its pad in both engines."""
    fl = qj.fleet("landing_l1_ge", n=4, contact=True)
    cfg = qj.SimConfig(steps=1400, horizon=50)
    tm = qm.fly_fleet(fl, cfg)
    tq = qj.simulate_fleet(fl, cfg)
    first = float(np.min(np.asarray(tq.touch.first_contact)))
    before = np.asarray(tq.t[0]) < first - 0.1
    err = np.abs(tm.x[:, before, :3] - np.asarray(tq.x)[:, before, :3]).max()
    assert err < 1e-4, err
    landed = STATUS.names.index("landed")
    assert np.all(tm.status[:, -1] == landed) and np.all(np.asarray(tq.status[:, -1]) == landed)
    for tr in (tm, tq):
        m = qj.fleet_metrics(jax.tree.map(jnp.asarray, tr), fl)
        assert int(m["fleet_outcome"]) == 0 and np.all(np.asarray(m["target_error_m"]) < 0.02)


def test_a_cooperative_ugvs_deck_in_mujoco_is_where_its_twists_drive_it():
    """A cooperative UGV in MuJoCo's world: its deck body moves as the UGV's velocity servo
    and plant drive it from the ``/ugv/cmd_vel`` setpoint, not along the scenario's path. With
    no drivetrain lag the servo's boxed acceleration and the yaw rate integrate in closed form:
    the speed rises at ``accel_max`` to the setpoint, the heading turns at the yaw rate."""
    from quadjax.realtime.runner import RunSpec, make_world

    spec = RunSpec("landing_l1_ge", overrides=dict(cooperative=True), steps=20, plant="mujoco")
    sc, config = spec.build()
    w = make_world(spec, sc, config)
    g0 = np.asarray(sc.ugv0)
    accel = float(sc.nmpc.prediction_model.ugv.accel_max)
    yaw_rate, ts = 0.2, float(sc.ts)
    w.command_ugv(g0[3] + 10.0, yaw_rate)  # more than a period can reach: the box holds
    hover = np.full(4, float(qj.hover_thrust(sc.plant)))
    for k in range(20):
        w.step(hover)
        t = (k + 1) * ts
        g = w.ugv[-1]
        assert g[3] == pytest.approx(g0[3] + accel * t, abs=1e-12)
        assert g[2] == pytest.approx(g0[2] + yaw_rate * t, abs=1e-12)
        # MuJoCo's deck body (slide x, slide y, hinge) is at the UGV's position, heading along
        # the period's chord (as quadjax's plant's deck: quadjax.cooperative.deck_segment)
        chord = g[:2] - w.ugv[-2][:2]
        np.testing.assert_allclose(w.world.data.qpos[0:2], g[:2], rtol=0, atol=1e-12)
        assert w.world.data.qpos[2] == pytest.approx(np.arctan2(chord[1], chord[0]), abs=1e-12)
        np.testing.assert_allclose(w.deck(k + 1)[0][:2], g[:2], rtol=0, atol=1e-15)
    scripted = np.asarray(qj.environment.ugv_position(20 * ts, sc.env))
    assert abs(float(w.ugv[-1][0]) - scripted[0]) > 0.01  # off the scenario's path
    np.testing.assert_allclose(np.asarray(w.ugv_commands)[:, 0], accel, atol=1e-12)
