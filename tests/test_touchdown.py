"""Touchdown: the feet's contact against analytic mechanics and an independent wrench, the
outcome logic on drops whose answer is known, and the mission's scenario rules.

The closed-loop touchdowns (the chapter-5 landings ending on the deck) are in the slow tier
(``test_touchdown_closed_loop.py``)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import touchdown as td
from quadjax.plant import STATUS, Flight, status_codes
from quadjax.rotations import quat_to_rotmat

G = 9.81
DT = 1e-3


def _world(speed=0.0, **kw):
    sc = qj.scenario("landing_l1_ge", mission="touchdown", speed=speed, **kw)
    return sc.plant, sc.env, sc.crash_speed


def _state(p, v=(0.0, 0.0, 0.0), tilt_deg=0.0, w=(0.0, 0.0, 0.0)):
    a = np.deg2rad(tilt_deg)
    x = np.zeros(13)
    x[:3], x[3:7], x[7:10], x[10:] = p, [np.cos(a / 2), np.sin(a / 2), 0, 0], v, w
    return jnp.asarray(x)


@jax.jit
def _flight(x0, plant, env, crash_speed, thrust, steps, resting=False):
    """``steps`` plant steps of DT under a constant per-rotor ``thrust``; returns the states
    (steps, 13), the status codes (steps,) and the final flight."""
    model = qj.QuadrotorModel()
    u = jnp.full(4, thrust)
    nan = jnp.full((), jnp.nan)
    flight = Flight(STATUS.where(resting, STATUS.landed, STATUS.flying), jnp.zeros(()), nan, nan,
                    td.touch_init(jnp.float64, resting))

    def body(carry, _):
        x, fl = carry
        xn = td.plant_step(x, u, fl.t, model, plant, env, DT)
        xn, fl = qj.plant.touch_update(x, xn, fl, plant, env, crash_speed, DT)
        return (xn, fl), (xn, status_codes(fl.status))

    (_, flight), (xs, codes) = jax.lax.scan(body, (x0, flight), None, length=steps.shape[0])
    return xs, codes, flight


def _fly(x0, plant, env, crash_speed, steps, thrust=0.0, resting=False):
    xs, codes, flight = _flight(x0, plant, env, crash_speed, jnp.asarray(thrust), jnp.zeros(steps),
                                jnp.asarray(resting))
    return np.asarray(xs), np.asarray(codes), flight


def _deck(env):
    return np.asarray(env.ugv_position0)


def test_standing_vehicle_sinks_by_its_weight_over_four_springs():
    plant, env, crash = _world()
    c = _deck(env)
    leg = float(plant.leg_length)
    xs, codes, flight = _fly(_state(c + [0, 0, leg]), plant, env, crash, 1500)
    k = float(env.contact_stiffness)
    sink = float(plant.mass) * G / (4 * k)  # static equilibrium of four equal springs
    assert xs[-1, 2] - c[2] == pytest.approx(leg - sink, abs=1e-7)
    assert STATUS.names[codes[-1]] == "landed"
    assert float(flight.touch.pad_error) < 1e-9


@pytest.mark.slow  # its own plant program; the default tier keeps standing, riding and drops
def test_sliding_vehicle_decelerates_at_mu_g():
    plant, env, crash = _world()
    c = _deck(env)
    v0 = 1.0
    x0 = _state(c + [0, 0, float(plant.leg_length) - float(plant.mass) * G / 400.0], v=(v0, 0, 0))
    xs, _, _ = _fly(x0, plant, env, crash, 100)
    mu = float(env.friction)
    # Coulomb friction at slip speeds far above FRICTION_SPEED: v(t) = v0 - mu g t (to the
    # regularisation's v_s^2 / (2 v^2) and the normal force's ringing)
    t = 0.1
    assert xs[99, 7] == pytest.approx(v0 - mu * G * t, rel=0.02)


def test_a_vehicle_at_rest_on_the_moving_deck_rides_with_it():
    plant, env, crash = _world(speed=0.5)
    c = _deck(env)
    sink = float(plant.mass) * G / (4 * float(env.contact_stiffness))
    x0 = _state(c + [0, 0, float(plant.leg_length) - sink], v=(0.5, 0, 0))
    xs, codes, _ = _fly(x0, plant, env, crash, 1000)
    deck_end = np.asarray(qj.environment.ugv_position(1.0, env))
    assert np.abs(xs[-1, :2] - deck_end[:2]).max() < 1e-4
    assert abs(xs[-1, 7] - 0.5) < 1e-4
    assert STATUS.names[codes[-1]] == "landed"


def test_contact_wrench_equals_the_world_frame_moment_about_the_centre_of_mass():
    plant, env, _ = _world()
    c = _deck(env)
    x = _state(c + [0.0, 0.0, 0.03], v=(0.2, -0.1, -0.3), tilt_deg=40.0, w=(1.0, -2.0, 0.5))
    force, torque, fn = td.contact_wrench(x, 0.0, plant, env)
    assert np.count_nonzero(np.asarray(fn)) == 2  # tilted about x: the two low feet touch
    # independently: each foot's force from its own penetration and slip, the moment r x f in
    # the world frame, rotated into the body
    R = np.asarray(quat_to_rotmat(x[3:7]))
    b = np.asarray(qj.params.feet(plant))
    p, v, w = np.asarray(x[:3]), np.asarray(x[7:10]), np.asarray(x[10:])
    k, cd, mu = float(env.contact_stiffness), float(env.contact_damping), float(env.friction)
    F, M = np.zeros(3), np.zeros(3)
    for bi in b:
        r = R @ bi
        pf, vf = p + r, v + R @ np.cross(w, bi)
        d = c[2] - pf[2]
        if d <= 0:
            continue
        n = max(k * d - cd * min(d / td.CONTACT_DAMPING_DEPTH, 1.0) * vf[2], 0.0)
        vt = vf[:2]
        ft = -mu * n * vt / np.sqrt(vt @ vt + td.FRICTION_SPEED**2)
        f = np.array([ft[0], ft[1], n])
        F += f
        M += np.cross(r, f)
    np.testing.assert_allclose(force, F, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(torque, R.T @ M, rtol=1e-12, atol=1e-15)


def test_a_drop_lands_at_the_free_fall_speed_and_a_high_drop_crashes():
    plant, env, crash = _world()
    c = _deck(env)
    leg = float(plant.leg_length)
    for h, outcome in ((0.002, "landed"), (0.05, "crashed")):
        _, codes, flight = _fly(_state(c + [0, 0, leg + h]), plant, env, crash, 1200)
        assert STATUS.names[codes[-1]] == outcome
        expected = np.sqrt(2 * G * h)  # free fall (drag: under 0.1 %)
        # recorded at the end of the first step in contact: within one step of free fall of it
        assert abs(float(flight.touch.touchdown_vertical_speed) - expected) <= G * DT


@pytest.mark.slow  # its own plant programs; the default tier keeps the drops onto the deck
def test_a_drop_beside_the_deck_misses_it_and_a_steep_one_tips_over():
    plant, env, crash = _world()
    c = _deck(env)
    half = float(env.platform_half_size[0])
    leg = float(plant.leg_length)
    beside = _state([c[0] + half + 0.2, c[1], leg + 0.002])
    _, codes, _ = _fly(beside, plant, env, crash, 300)
    assert STATUS.names[codes[-1]] == "missed_deck"
    steep = _state(c + [0, 0, 0.04], tilt_deg=70.0)
    _, codes, _ = _fly(steep, plant, env, crash, 300)
    assert STATUS.names[codes[-1]] == "tipped_over"


def test_a_landed_vehicle_slides_off_a_braking_deck_without_friction():
    plant, env, crash = _world(speed=0.5, maneuver_time=0.6, brake_decel=2.0, friction=0.0)
    env = eqx.tree_at(lambda e: e.platform_half_size, env, jnp.asarray([0.05, 0.05]))
    c = _deck(env)
    sink = float(plant.mass) * G / (4 * float(env.contact_stiffness))
    x0 = _state(c + [0, 0, float(plant.leg_length) - sink], v=(0.5, 0, 0))
    _, codes, _ = _fly(x0, plant, env, crash, 1500)
    names = [STATUS.names[k] for k in codes]
    assert "landed" in names  # at rest on the deck for REST_TIME before the brake
    assert names[-1] == "slid_off"


def test_deck_frame_turns_with_the_ugv_and_stops_turning_when_it_stops():
    _, env, _ = _world(speed=0.5, maneuver_time=1.0, turn_rate=0.3, brake_decel=0.25)
    c, psi, v, r = td.deck_frame(2.0, env)
    # the heading is the direction of travel: psi = atan2(v_y, v_x) while moving
    assert float(psi) == pytest.approx(np.arctan2(float(v[1]), float(v[0])), abs=1e-12)
    assert float(r) == pytest.approx(0.3)
    _, psi_stop, v_stop, r_stop = td.deck_frame(4.0, env)  # stopped at t = 1 + 0.5 / 0.25 = 3
    assert float(r_stop) == 0.0 and float(jnp.abs(v_stop).max()) < 1e-12
    assert float(psi_stop) == pytest.approx(0.3 * 2.0, abs=1e-12)


def test_mission_phases_follow_the_measurements():
    sc = qj.scenario("landing_l1_ge", mission="touchdown")
    prm, model = sc.touchdown, sc.model
    deck, vd = jnp.asarray([1.0, 0.0, 0.25]), jnp.zeros(3)  # a standing deck, reported each step
    h = sc.landing_height
    ms = td.mission_init(deck, prm)
    hover = jnp.concatenate([deck + jnp.asarray([0.0, 0.0, 1.0]) * h, jnp.asarray([1.0, 0, 0, 0]),
                             vd, jnp.zeros(3)])
    ref = td.mission_reference(ms, 3.0, deck, h, model, prm)
    ms, (on, _, _) = td.mission_step(ms, hover, 3.0, deck, ref, h, model, prm, 0.01)
    assert td.PHASES[int(ms.phase)] == "descend" and not bool(on)
    # the reference sinks at sink_rate to its floor below the model's rest height
    r1 = td.mission_reference(ms, 3.5, deck, h, model, prm)
    assert float(r1[2] - deck[2]) == pytest.approx(float(h - 0.5 * prm.sink_rate))
    r_end = td.mission_reference(ms, 100.0, deck, h, model, prm)
    assert float(r_end[2] - deck[2]) == pytest.approx(float(model.leg_length - prm.floor_depth))
    # resting on the deck (the model's rest height), the reference below: a stall, confirmed
    resting = hover.at[2].set(deck[2] + model.leg_length)
    t = 10.0
    needed = int(round(float(prm.confirm) / 0.01))  # control steps of confirmation
    for i in range(needed):
        ms, (on, frac, _) = td.mission_step(ms, resting, t, deck, r_end, h, model, prm, 0.01)
        assert td.PHASES[int(ms.phase)] == ("settle" if i == needed - 1 else "descend")
        t += 0.01
    assert bool(on) and float(frac) == 0.0
    t -= 0.01
    # sinking past fall_depth while settling: it was flying
    low = resting.at[2].add(-float(prm.fall_depth) - 1e-3)
    fell, _ = td.mission_step(ms, low, t, deck, r_end, h, model, prm, 0.01)
    assert td.PHASES[int(fell.phase)] == "descend"
    # still resting when the fade is over: down, the rotors at idle
    ms, (on, frac, idle) = td.mission_step(ms, resting, t + float(prm.settle_time), deck, r_end,
                                           h, model, prm, 0.01)
    assert td.PHASES[int(ms.phase)] == "down" and float(frac) == 1.0
    assert float(idle) == 0.0


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(leg_length=0.0), "leg_length"),
        (dict(plant_leg_length=-0.01), "leg_length"),
        (dict(contact_stiffness=-1.0), "contact_stiffness"),
        (dict(friction=-0.1), "friction"),
        (dict(contact_damping=-1.0), "contact_damping"),
        (dict(t_min=-0.1), "t_min"),
        (dict(plant_t_min=-0.1), "plant_t_min"),
        (dict(platform_half_size=(0.02, 0.5)), "platform_half_size"),
        (dict(idle_thrust=-0.01), "idle_thrust"),
    ],
)
def test_bad_touchdown_input_is_one_line_naming_the_field(kw, field):
    with pytest.raises(ValueError) as e:
        qj.scenario("landing_l1_ge", mission="touchdown", **kw)
    msg = str(e.value)
    assert field in msg and "\n" not in msg


def test_mission_rules():
    with pytest.raises(ValueError, match="mission"):
        qj.scenario("landing_l1_ge", mission="land")
    with pytest.raises(ValueError, match="landing scenario"):
        qj.scenario("hover", mission="touchdown")
    with pytest.raises(ValueError, match="cooperative"):  # a cooperative touchdown exists
        qj.scenario("landing_l1_ge", mission="takeoff", cooperative=True)
    sc = qj.scenario("landing_l1_ge", mission="touchdown")
    assert float(jnp.max(sc.model.t_min)) == 0.0 and float(jnp.max(sc.plant.t_min)) == 0.0
    assert float(sc.landing_height) == pytest.approx(0.2)
    # the thesis' scenario is untouched by the new fields
    thesis = qj.scenario("landing_l1_ge")
    assert thesis.touchdown is None and float(jnp.min(thesis.model.t_min)) < 0


def test_fit_contact_raises_plant_substeps_to_the_contact_step():
    sc = qj.scenarios.stack([qj.scenario("landing_l1_ge", mission="touchdown")])
    cfg = qj.closed_loop.fit_contact(qj.SimConfig(steps=10), sc)
    assert cfg.plant_substeps == 10
    thesis = qj.scenarios.stack([qj.scenario("landing_l1_ge")])
    assert qj.closed_loop.fit_contact(qj.SimConfig(steps=10), thesis).plant_substeps == 1


@pytest.fixture(scope="module")
def standing_deck_landing():
    """Two touchdowns on a standing UGV from 20 cm above its deck: the model's legs, and real
    legs 1 cm longer (3 s each; the chapter-5 touchdowns are in the slow tier)."""
    kw = dict(speed=0.0, start_offset=(-2.0, 0.0, -4.55))  # Table 5.3's start over the deck
    scs = [qj.scenario("landing_l1_ge", mission="touchdown", **kw),
           qj.scenario("landing_l1_ge", mission="touchdown", plant_leg_length=0.025, **kw)]
    return scs, qj.simulate_batch(qj.scenarios.stack(scs), qj.SimConfig(steps=300))


def test_closed_loop_touches_down_rests_and_idles(standing_deck_landing):
    scs, tr = standing_deck_landing
    for i, sc in enumerate(scs):
        assert STATUS.names[int(tr.status[i, -1])] == "landed", i
        phase = np.asarray(tr.phase[i])
        assert td.PHASES[phase[-1]] == "down"
        down = phase == td.PHASES.index("down")
        # down: the rotors at idle, every rotor, every step
        np.testing.assert_array_equal(np.asarray(tr.u_applied[i])[down], 0.0)
        # settling and down: the L1 frozen (its input does not move)
        held = phase >= td.PHASES.index("settle")
        u_l1 = np.asarray(tr.u_l1[i])[held]
        np.testing.assert_array_equal(u_l1, np.broadcast_to(u_l1[0], u_l1.shape))
        touch = jax.tree.map(lambda a, i=i: np.asarray(a)[i], tr.touch)
        assert touch.touchdown_vertical_speed < 0.5 * float(sc.crash_speed)
        assert touch.pad_error < 0.005 and touch.bounces == 0
        # at rest on its real legs: the centre of mass the plant's legs above the deck, less the
        # springs' static sink (the rotors at idle carry nothing)
        deck = float(sc.env.ugv_position0[2])
        sink = float(sc.plant.mass) * G / (4 * float(sc.env.contact_stiffness))
        assert float(tr.x[i, -1, 2]) - deck == pytest.approx(float(sc.plant.leg_length) - sink,
                                                             abs=1e-6)
    # the metrics of a touchdown run
    m = qj.metrics.run_metrics(jax.tree.map(lambda a: a[0], tr), scs[0].ts)
    assert set(qj.metrics.TOUCHDOWN_METRICS) <= set(m)
    assert float(m["touchdown_time_s"]) == pytest.approx(float(tr.touch.first_contact[0]))


@pytest.mark.slow
def test_the_touchdown_animation_draws_the_feet_on_the_deck(standing_deck_landing, tmp_path):
    """``quadjax fly``'s touchdown.gif: frames around the first contact, the vehicle drawn in the
    deck's frame; at rest its feet's lowest point is on the deck's top (to the springs' sink)."""
    from PIL import Image

    from quadjax.plots import animate_touchdown

    scs, tr = standing_deck_landing
    runs = [(f"run {i}", jax.tree.map(lambda a, i=i: np.asarray(a)[i], tr), sc)
            for i, sc in enumerate(scs)]
    path = animate_touchdown(runs, tmp_path / "touchdown.gif", every=50)  # 0.5 s a frame
    with Image.open(path) as im:
        assert im.n_frames >= 4
    x = np.asarray(tr.x[0, -1])
    R = np.asarray(quat_to_rotmat(x[3:7]))
    lowest = x[2] + (np.asarray(qj.params.feet(scs[0].plant)) @ R.T)[:, 2].min()
    sink = float(scs[0].plant.mass) * G / (4 * float(scs[0].env.contact_stiffness))
    assert lowest - float(scs[0].env.ugv_position0[2]) == pytest.approx(-sink, abs=1e-6)


@pytest.mark.slow  # ~15 s: the object's compile; tests/test_controller.py replays the landing
def test_the_controller_object_flies_the_touchdown_of_the_simulation(standing_deck_landing):
    """The touchdown mission through ``quadjax.Controller``: a run's measurements and the deck's
    reports in, that run's commands and phases out (the same stage functions; round-off apart,
    as tests/test_controller.py says why)."""
    scs, tr = standing_deck_landing
    sc = scs[0]
    one = jax.tree.map(lambda a: a[0], tr)
    ctl = qj.Controller(sc, qj.SimConfig(steps=300))
    us, phases = [], []
    for k in range(300):
        deck = np.asarray(qj.environment.ugv_position(k * sc.ts, sc.env))
        us.append(ctl.step(np.asarray(one.x_measured[k]), deck, k * float(sc.ts)))
        phases.append(td.PHASES.index(ctl.last["phase"]))
    np.testing.assert_allclose(np.array(us), np.asarray(one.u_applied), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(phases, np.asarray(one.phase))


@pytest.mark.slow  # ~2 min: the chapter-5 landing and the touchdown set over 9.5 s
def test_reproduce_touchdown_lands_every_l1_landing(tmp_path):
    import json

    from quadjax.cli import main

    out = tmp_path / "out"
    rc = main(["reproduce", "--out", str(out), "--scenarios", "landing_l1_ge,rotor_l1_ge",
               "--duration", "9.5", "--samples", "0", "--touchdown", "--quiet"])
    assert rc == 0
    runs = json.loads((out / "touchdown.json").read_text())
    names = {"landing_l1_ge", "rotor_l1_ge", "brake_l1_ge", "turn_l1_ge",
             "landing_l1_ge_legs+1cm", "landing_l1_ge_legs-1cm"}
    assert names <= set(runs)
    for n in names:
        assert runs[n]["outcome"] == "landed", n
        assert runs[n]["touchdown_vertical_speed_mps"] < 0.5, n
        assert runs[n]["pad_error_at_rest_m"] < 0.02, n
    assert (out / "touchdown.png").stat().st_size > 0
    assert "| landing_l1_ge | landed |" in (out / "touchdown.md").read_text()
    # the thesis' own runs are the hover above the deck, as before
    assert json.loads((out / "metrics.json").read_text())["landing_l1_ge"]["outcome"] == "flying"


def test_a_resting_vehicle_lifts_off_when_its_thrust_beats_its_weight():
    """The take-off's start: at rest on the deck (landed since t = 0); below its weight it stays,
    above it it lifts off (flying again, the lift-off time recorded, no bounce counted)."""
    plant, env, crash = _world()
    c = _deck(env)
    sink = float(plant.mass) * G / (4 * float(env.contact_stiffness))
    x0 = _state(c + [0, 0, float(plant.leg_length) - sink])
    hover = float(qj.hover_thrust(plant))
    _, codes, flight = _fly(x0, plant, env, crash, 300, thrust=0.9 * hover, resting=True)
    assert {STATUS.names[k] for k in codes} == {"landed"}
    assert np.isnan(float(flight.touch.liftoff))
    xs, codes, flight = _fly(x0, plant, env, crash, 300, thrust=1.2 * hover, resting=True)
    assert STATUS.names[codes[-1]] == "flying" and int(flight.touch.bounces) == 0
    # clear by 5 mm after rising 5 mm + the springs' sink at a net upward acceleration between
    # 0.2 g (the thrust's excess alone) and 1.2 g (with the springs' full push at the start)
    rise = td.BOUNCE_CLEARANCE + sink
    assert (np.sqrt(2 * rise / (1.2 * G)) < float(flight.touch.liftoff)
            <= np.sqrt(2 * rise / (0.2 * G)) + DT)


def test_takeoff_starts_at_rest_on_the_deck_and_spins_up():
    sc = qj.scenario("landing_l1_ge", mission="takeoff")
    deck = np.asarray(sc.env.ugv_position0)
    sink = float(sc.plant.mass) * G / (4 * float(sc.env.contact_stiffness))
    np.testing.assert_allclose(np.asarray(sc.x0[:3]), deck + [0, 0, float(sc.plant.leg_length)
                                                              - sink], atol=1e-15)
    np.testing.assert_array_equal(np.asarray(sc.x0[7:10]), np.asarray(sc.env.ugv_velocity))
    assert float(sc.landing_height) == 1.0 and float(sc.touchdown.takeoff) == 1.0
    ms = td.mission_init(jnp.asarray(deck), sc.touchdown)
    assert td.PHASES[int(ms.phase)] == "spinup"
    y = sc.x0.at[7:10].set(0.0)  # at rest on a deck reported standing
    ref = td.mission_reference(ms, 0.1, jnp.asarray(deck), sc.landing_height, sc.model,
                               sc.touchdown)
    ms1, (on, frac, _) = td.mission_step(ms, y, 0.1, jnp.asarray(deck), ref, sc.landing_height,
                                         sc.model, sc.touchdown, 0.01)
    assert bool(on) and float(frac) == pytest.approx(1 - 0.1 / float(sc.touchdown.settle_time))
    # off the deck: airborne, the closed loop (and the L1) takes over; a take-off never descends
    up = y.at[2].add(0.02)
    ms2, (on, _, _) = td.mission_step(ms1, up, 0.11, jnp.asarray(deck), ref, sc.landing_height,
                                      sc.model, sc.touchdown, 0.01)
    assert td.PHASES[int(ms2.phase)] == "approach" and not bool(on)
    hover = y.at[2].set(deck[2] + float(sc.landing_height))
    ms3, _ = td.mission_step(ms2, hover, 5.0, jnp.asarray(deck), ref, sc.landing_height, sc.model,
                             sc.touchdown, 0.01)
    assert td.PHASES[int(ms3.phase)] == "approach"


@pytest.mark.slow  # ~1.5 min: the take-off's closed loop, and MuJoCo's
def test_takeoff_lifts_off_and_reaches_its_hover_in_both_engines():
    from quadjax.worlds import mujoco as qm

    cfg = qj.SimConfig(steps=300, plant_substeps=10)
    for name in ("landing_l1_ge", "rotor_l1_ge"):
        sc = qj.scenario(name, mission="takeoff")
        tq = qj.simulate(sc, cfg)
        target = np.asarray(tq.p_ref[-1])
        assert STATUS.names[int(tq.status[0])] == "landed"
        assert STATUS.names[int(tq.status[-1])] == "flying", name
        assert 0 < float(tq.touch.liftoff) < 0.2 and int(tq.touch.bounces) == 0
        assert np.abs(np.asarray(tq.x[-1, :3]) - target).max() < 0.01, name
        if name == "landing_l1_ge":
            tm = qm.fly(sc, cfg)
            assert STATUS.names[int(tm.status[-1])] == "flying"
            assert np.abs(tm.x[:, :3] - np.asarray(tq.x)[:, :3]).max() < 0.005


def test_a_takeoff_tracks_its_hover_in_every_phase_and_a_held_one_waits_for_its_turn():
    """The spin-up's reference is the hover point (it was NaN: the solver fell back to its own
    plan for the whole spin-up); a held take-off (a fleet's later slot) rests at idle, the L1
    frozen, until ``go``, then spins up."""
    sc = qj.scenario("landing_l1_ge", mission="takeoff")
    deck = jnp.asarray(sc.env.ugv_position0)
    h, model, prm = sc.landing_height, sc.model, sc.touchdown
    expected = np.asarray(deck) + [0.0, 0.0, float(h)]
    y = sc.x0.at[7:10].set(0.0)
    for hold in (False, True):
        ms = td.mission_init(deck, prm, hold=hold)
        assert td.PHASES[int(ms.phase)] == ("down" if hold else "spinup")
        np.testing.assert_array_equal(np.asarray(td.mission_reference(ms, 0.3, deck, h, model,
                                                                      prm)), expected)
    held = td.mission_init(deck, prm, hold=True)
    ref = td.mission_reference(held, 0.3, deck, h, model, prm)
    waiting, (on, frac, idle) = td.mission_step(held, y, 0.3, deck, ref, h, model, prm, 0.01,
                                                go=False)
    assert td.PHASES[int(waiting.phase)] == "down" and bool(on) and float(frac) == 1.0
    going, (on, frac, _) = td.mission_step(waiting, y, 0.31, deck, ref, h, model, prm, 0.01,
                                           go=True)
    assert td.PHASES[int(going.phase)] == "spinup" and bool(on) and float(frac) == 1.0
    assert float(going.phase_start) == pytest.approx(0.31)
    # a landing's descent waits for its turn too
    land = qj.scenario("landing_l1_ge", mission="touchdown")
    ms = td.mission_init(deck, land.touchdown)
    hover = jnp.concatenate([deck + jnp.asarray([0.0, 0.0, 1.0]) * land.landing_height,
                             jnp.asarray([1.0, 0, 0, 0]), jnp.zeros(6)])
    ref = td.mission_reference(ms, 3.0, deck, land.landing_height, land.model, land.touchdown)
    for go, phase in ((False, "approach"), (True, "descend")):
        nxt, _ = td.mission_step(ms, hover, 3.0, deck, ref, land.landing_height, land.model,
                                 land.touchdown, 0.01, go=go)
        assert td.PHASES[int(nxt.phase)] == phase
