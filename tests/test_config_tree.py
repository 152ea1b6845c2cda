"""The sweep and tune configs as one tree: the loop and its solver in ``[sim]`` / ``[sim.solver]``
tables, the flat keys as aliases, and a canonical form that keeps existing run directories.

Oracles: fingerprints recorded at c7129c2, before the configs nested ``SimConfig`` (a directory
written then resumes); ``SimConfig`` / ``SolverConfig`` built by hand for a group's loop; the
round trip ``parse(to_dict(c)) == c``; messages naming the key, its value and its rule.
"""

import dataclasses

import pytest

import quadjax as qj
from quadjax import rundir, sweeps, tuning
from quadjax.sweeps.plan import sim_config

#: sweep configs and their fingerprints at c7129c2 (the flat form; no dtype left to the default)
BEFORE = {
    "two scenarios, two predictions": (dict(
        scenario=["landing_l1_ge", "landing_nmpc"], duration=0.5, horizon=[5, 7],
        prediction=["stock", "lag_aware"], l1_substeps=2, plant_substeps=3, rti_iters=2,
        init_iters=4, samples=3, paired=False, dtype="float32", grid=dict(rho=[4.0]),
        monte_carlo=dict(mass_factor={"lognormal": [0.0, 0.1]})), "82b2cd34ff365524"),
    "a fleet taking off": (dict(
        scenario="landing_l1_ge", duration=0.5, horizon=3, fleet=3, mission="takeoff",
        scheme="jacobi", dtype="float64", grid=dict(separation=[0.3])), "7791247f4d6402f7"),
}
#: ``rundir.fingerprint(parse_tune_config(path).to_dict())`` at c7129c2: the run directory of a tuning
TUNE_BEFORE = {
    "quadjax/examples/tune_example.toml": "a001d8b6ce876af8",
    "experiments/tune_full_landing.toml": "50ebcab76d4c46b6",
    "experiments/tune_weights.toml": "5ab6dbeef069a84f",
}


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_a_sweep_written_before_the_nesting_resumes(name):
    config, fingerprint = BEFORE[name]
    assert sweeps.parse_config(config).fingerprint() == fingerprint


@pytest.mark.parametrize("path", sorted(TUNE_BEFORE))
def test_a_tuning_written_before_the_nesting_resumes(path):
    import pathlib

    root = pathlib.Path(__file__).resolve().parents[1]
    config = tuning.parse_tune_config(root / path)
    assert rundir.fingerprint(config.to_dict()) == TUNE_BEFORE[path]


def test_an_alias_and_its_table_are_one_config():
    flat = sweeps.parse_config(dict(scenario="hover", duration=0.5, l1_substeps=2, rti_iters=3))
    nested = sweeps.parse_config(dict(scenario="hover", duration=0.5,
                                      sim=dict(l1_substeps=2, solver=dict(rti_iters=3))))
    mixed = sweeps.parse_config(dict(scenario="hover", duration=0.5, rti_iters=3,
                                     sim=dict(l1_substeps=2)))
    assert flat == nested == mixed
    assert flat.fingerprint() == nested.fingerprint() == mixed.fingerprint()
    assert (flat.l1_substeps, flat.rti_iters) == (2, 3)
    # an option given at its default hashes as one not given
    default = qj.options.options(qj.SolverConfig)["max_iters"].default
    same = sweeps.parse_config(dict(scenario="hover", duration=0.5, l1_substeps=2, rti_iters=3,
                                    sim=dict(solver=dict(max_iters=default))))
    assert same.fingerprint() == flat.fingerprint()


def test_a_solver_option_of_the_table_reaches_every_groups_loop():
    config = sweeps.parse_config(dict(
        scenario="hover", duration=0.3, horizon=[4, 6], l1_substeps=2,
        sim=dict(rti_split=True, solver=dict(rti_iters=2, max_iters=30, al_penalty=20.0))))
    by_hand = qj.SimConfig(steps=30, l1_substeps=2, rti_split=True,
                           solver=qj.SolverConfig(mode="rti", linearize="auto", horizon=6,
                                                  rti_iters=2, max_iters=30, al_penalty=20.0))
    assert sim_config(config, (6, 30)) == by_hand
    assert sim_config(config, (4, 30)).horizon == 4
    assert config.to_dict()["sim"] == dict(rti_split=True,
                                           solver=dict(max_iters=30, al_penalty=20.0))
    plain = sweeps.parse_config(dict(scenario="hover", duration=0.3, horizon=[4, 6],
                                     l1_substeps=2, rti_iters=2))
    assert "sim" not in plain.to_dict() and plain.fingerprint() != config.fingerprint()


@pytest.mark.parametrize("config", [
    dict(scenario="hover"),
    dict(BEFORE["two scenarios, two predictions"][0]),
    dict(BEFORE["a fleet taking off"][0]),
    dict(scenario="landing_l1_ge", duration=0.2, weights=dict(l1_cutoff=12.0),
         sim=dict(plant_substeps=2, solver=dict(mode="converge", rtol=1e-6))),
], ids=["plain", "lists", "fleet", "weights and solver"])
def test_the_canonical_form_parses_back_to_its_config(config):
    parsed = sweeps.parse_config(config)
    assert sweeps.parse_config(parsed.to_dict()) == parsed


def test_a_toml_file_takes_the_nested_tables(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text('scenario = "hover"\nduration = 0.2\n\n[sim]\nplant_substeps = 2\n\n'
                    '[sim.solver]\nrti_iters = 2\nmax_iters = 12\n')
    config = sweeps.parse_config(path)
    assert (config.plant_substeps, config.rti_iters, config.sim.solver.max_iters) == (2, 2, 12)


@pytest.mark.parametrize("changes, error, match", [
    (dict(sim=dict(steps=3)), ValueError, r"sim\.steps = 3 is set by the sweep: duration / ts"),
    (dict(sim=dict(solver=dict(horizon=3))), ValueError, r"sim\.solver\.horizon = 3 is the "
     "sweep's own key"),
    (dict(sim=dict(substeps=2)), ValueError, r"sim\.substeps is not an option of SimConfig; "
     r"known: sim\.l1_substeps, sim\.plant_substeps"),
    (dict(sim=dict(solver=dict(max_iter=3))), ValueError, r"sim\.solver\.max_iter is not an "
     r"option of SolverConfig; known: .*sim\.solver\.max_iters"),
    (dict(sim=dict(solver=dict(max_iters=0))), ValueError, r"sim\.solver\.max_iters = 0 violates "
     "the rule: an integer >= 1"),
    (dict(sim=dict(rti_split="yes")), TypeError, r"sim\.rti_split = 'yes' violates the rule: "
     "true or false"),
    (dict(l1_substeps=2, sim=dict(l1_substeps=2)), ValueError, "l1_substeps = 2 is also set as "
     r"sim\.l1_substeps: give it once"),
    (dict(sim=dict(solver=dict(al_penalty=1e12))), ValueError, r"sim\.solver: "
     "SolverConfig.al_penalty .* al_penalty <= al_penalty_max"),
    (dict(sim=3), TypeError, "sim = 3 must be a table"),
    (dict(sim=dict(solver=[1])), TypeError, r"sim\.solver = \[1\] must be a table"),
    (dict(horizon=[3, 3]), ValueError, r"horizon = \[3, 3\] repeats a value"),
    (dict(duration=0.001), ValueError, "duration = 0.001 violates the rule: at least one control "
     "step"),
], ids=lambda v: str(v)[:40] if isinstance(v, dict) else "")
def test_a_bad_nested_option_is_named_with_its_rule(changes, error, match):
    with pytest.raises(error, match=match):
        sweeps.parse_config({"scenario": "hover", "duration": 0.5, **changes})


def test_a_config_built_by_hand_is_checked_by_its_declarations():
    with pytest.raises(ValueError, match="sweep config: horizon = 0 violates the rule"):
        sweeps.SweepConfig(scenario=("hover",), horizon=(0,))
    with pytest.raises(ValueError, match=r"sim\.steps = 5 is set by the sweep"):
        sweeps.SweepConfig(scenario=("hover",), sim=qj.SimConfig(steps=5))
    with pytest.raises(ValueError, match="mission = 'takeoff' applies to fleets only"):
        sweeps.SweepConfig(scenario=("hover",), mission="takeoff")
    config = tuning.parse_tune_config(dict(train=dict(scenario="landing_l1_ge"), horizon=12))
    with pytest.raises(ValueError, match=r"sim\.solver\.linearize = 'sweep'"):
        dataclasses.replace(config, sim=dataclasses.replace(
            config.sim, solver=dataclasses.replace(config.sim.solver, linearize="sweep")))


def test_a_tunings_loop_is_its_table():
    config = tuning.parse_tune_config(dict(train=dict(scenario="landing_l1_ge"), duration=0.5,
                                           horizon=12, sim=dict(l1_substeps=2)))
    assert config.sim_config() == qj.SimConfig(steps=50, horizon=12, init_iters=20, l1_substeps=2,
                                               linearize="stages")
    assert config.to_dict()["horizon"] == 12 and config.to_dict()["sim"] == dict(l1_substeps=2)
