"""A fleet as processes: the plant and one controller a vehicle, exchanging plans.

Oracles: :func:`quadjax.simulate_fleet` (one program, every vehicle's plan read from the fleet's
memory) for a lock-step run whose controllers exchange their plans as messages; a shifted plan
against its nodes written out; the crossing pair's controllers deaf to each other's plans (the
run's separation must come from the exchange).
"""

import dataclasses

import numpy as np
import pytest

import quadjax as qj
from quadjax.realtime import transport as tr
from quadjax.realtime.fleet import FleetRunSpec, check_fleet, fleet_timing, run_fleet, shift_plan

#: two vehicles whose straight paths to their pads cross (tests/test_fleet.py's pair)
CROSSING = dict(scheme="priority", pads=[[0.0, -0.25], [0.0, 0.25]],
                start_offsets=[[0.0, 0.6, 0.0], [0.0, -0.6, 0.0]], slot_gap=0.0,
                collision_distance=0.15)
#: the pair until the separation has bound (from step 167 on), N = 40
SPEC = FleetRunSpec("landing_l1_ge", 2, CROSSING, steps=250, horizon=40, clock="lockstep")


def test_a_shifted_plan_drops_its_first_nodes_and_repeats_its_last():
    plan = np.arange(15.0).reshape(5, 3)
    np.testing.assert_array_equal(shift_plan(plan, 0, 4), plan)
    np.testing.assert_array_equal(shift_plan(plan, 2, 4), plan[[2, 3, 4, 4, 4]])
    for m, p in ((5, plan), (-1, plan), (0, plan[:0]), (0, np.full((5, 3), np.nan))):
        out = shift_plan(p, m, 4)  # older than the horizon, from the future, none: no plan
        assert out.shape == (5, 3) and np.all(np.isnan(out))


def test_what_the_fleet_runner_does_not_model_is_one_line():
    for kw, name in ((dict(downwash_gain=0.5), "downwash_gain"),
                     (dict(measurement_delay=2), "measurement_delay"),
                     (dict(delay_jitter=0.5), "delay_jitter")):
        with pytest.raises(ValueError, match=name) as e:
            check_fleet(qj.fleet("landing_l1_ge", n=2, **kw))
        assert "\n" not in str(e.value)


def test_cli_bad_fleet_input_is_one_line(tmp_path, capsys):
    from quadjax.cli import main

    for extra, text in ((["--fleet", "1"], "2 <= fleet"),
                        (["--fleet", "2", "--plant", "mujoco"], "quadjax's plant only"),
                        (["--fleet", "2", "--set", "downwash_gain=0.3"], "downwash_gain"),
                        (["--fleet", "2", "--set", "separation=-1"], "separation"),
                        (["--fleet", "2", "--timestep", "0.003"], "whole number")):
        assert main(["realtime", "landing_l1_ge", "--transport", "pipe", "--out",
                     str(tmp_path / "x"), *extra]) == 2
        err = capsys.readouterr().err
        assert text in err and err.count("\n") == 1, err
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def simulated():
    fl, config = SPEC.build()
    return fl, qj.simulate_fleet(fl, config)


@pytest.mark.slow
def test_a_lockstep_fleet_exchanging_plans_is_simulate_fleet(simulated):
    """Three threads (the plant and the two controllers) exchanging ROS 2 messages in lock-step
    fly the crossing pair of ``simulate_fleet`` to round-off, through the periods where the
    separation binds (a vehicle alone against a lane of a ``vmap``)."""
    fl, sim = simulated
    out = run_fleet(SPEC, "local")
    for i in range(2):
        np.testing.assert_allclose(out["plant"]["vehicles"][i]["xs"], np.asarray(sim.x[i]),
                                   rtol=0, atol=1e-11)
        np.testing.assert_allclose(out["vehicles"][i]["u"], np.asarray(sim.u_applied[i]),
                                   rtol=0, atol=1e-11)
        # lock-step: every neighbour's plan of the period, none shifted
        np.testing.assert_array_equal(out["vehicles"][i]["plan_age"], 0)
    assert out["plant"]["collisions"] == 0
    d = np.linalg.norm(np.asarray(sim.x[0, :, :3]) - np.asarray(sim.x[1, :, :3]), axis=1)
    np.testing.assert_allclose(out["plant"]["min_distance"], d, atol=1e-11)
    s = fleet_timing(out, 0.01)
    assert [v["steps"] for v in s] == [250, 250] and all(v["missed"] == 0 for v in s)


@pytest.mark.slow
def test_a_fleet_in_processes_over_dds_in_lockstep(simulated, monkeypatch):
    """The same over DDS (Cyclone, loopback) in three processes: ROS 2's topics and bytes."""
    pytest.importorskip("cyclonedds")
    from test_realtime import LOOPBACK

    monkeypatch.setenv("CYCLONEDDS_URI", LOOPBACK)
    _, sim = simulated
    spec = dataclasses.replace(SPEC, steps=80)
    out = run_fleet(spec, "dds", domain=42)
    for i in range(2):
        np.testing.assert_allclose(out["plant"]["vehicles"][i]["xs"],
                                   np.asarray(sim.x[i, :81]), rtol=0, atol=1e-11)


def test_the_fleets_layout_names_every_topic_once():
    layout = tr.fleet_layout(2)
    published = [t for own in layout.publishes.values() for t in own]
    assert sorted(published) == sorted(layout.topics) and len(set(published)) == len(published)
    assert layout.readers("/cf1/plan") == ("cf2",)
