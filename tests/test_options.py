"""The option schema: one declaration gives the checks, the plain data, the file parser and the help."""

import dataclasses
import re

import numpy as np
import pytest

import quadjax as qj
from quadjax import options as opt

CONFIGS = (qj.SolverConfig, qj.SimConfig, qj.mpc.BoxDDP, qj.mpc.AugmentedLagrangian)
#: the configs each of these composes (a field holding a config, not an option)
COMPOSED = {"solver", "inner"}


def test_every_static_field_of_the_configs_is_declared():
    for cls in CONFIGS:
        declared = set(opt.options(cls))
        fields = {f.name for f in dataclasses.fields(cls)} - COMPOSED
        assert declared == fields, cls.__name__
        for name, spec in opt.options(cls).items():
            assert spec.doc and spec.name == name
            assert getattr(cls(), name) == spec.default  # the declared default is the field's


@pytest.mark.parametrize("cls", CONFIGS, ids=lambda c: c.__name__)
def test_each_rule_rejects_a_value_just_outside_it_and_names_the_field(cls):
    for name, spec in opt.options(cls).items():
        bad = []
        if spec.kind == "floats":
            bad += [(), [1.0], ("1",), (float("nan"),)]
            if spec.low is not None:
                bad.append((1.0, spec.low if spec.low_open else spec.low - 1))
            if spec.high is not None:
                bad.append((spec.high if spec.high_open else spec.high + 1,))
        if spec.choices is not None:
            bad.append("no-such-choice")
        if spec.kind == "bool":
            bad.append(1)
        if spec.kind == "int":
            bad += [1.5, True]
        if spec.kind in ("int", "float") and spec.low is not None:
            bad.append(spec.low if spec.low_open else spec.low - 1)
        if spec.kind in ("int", "float") and spec.high is not None:
            bad.append(spec.high if spec.high_open else spec.high + 1)
        if spec.kind == "float":
            bad.append(float("nan"))
        for value in bad:
            with pytest.raises((TypeError, ValueError), match=rf"\.{name} = "):
                cls(**{name: value})


def test_a_solver_config_that_constructs_builds_its_solvers():
    """The solver's options are checked where they are declared (``SolverConfig``), so a config
    that constructs never raises later from the solvers it builds (``al_decrease = 1`` and
    ``al_penalty = 1e10`` did, inside a solve); the cross-option rule names its field."""
    edge = dict(al_decrease=float(np.nextafter(1.0, 0.0)), al_penalty=1e9, al_rti_penalty=1e9,
                al_penalty_max=1e9, al_penalty_factor=1.0)
    cfg = qj.SolverConfig(**edge)
    cfg.solver(), cfg.al_solver(), dataclasses.replace(cfg, mode="rti").al_solver()
    for kw, field in ((dict(al_penalty=2e9), "al_penalty"), (dict(al_rti_penalty=2e9),
                                                            "al_rti_penalty")):
        with pytest.raises(ValueError, match=rf"SolverConfig\.{field} = .*<= al_penalty_max"):
            qj.SolverConfig(**kw)


def test_the_nmpcs_solver_options_are_the_solvers_declarations():
    """``SolverConfig`` composes the generic solvers' options (``option_like``): the same kind,
    rule and unit, so a value the solver would refuse the config refuses first, in the same
    words; only the defaults and docs that are the NMPC's own differ."""
    shared = {"max_iters": (qj.mpc.BoxDDP, "max_iters"), "rti_iters": (qj.mpc.BoxDDP, "max_iters"),
              "rtol": (qj.mpc.BoxDDP, "rtol"), "boxqp_iters": (qj.mpc.BoxDDP, "boxqp_iters"),
              "mu_init": (qj.mpc.BoxDDP, "mu_init"),
              "batch_branches": (qj.mpc.BoxDDP, "batch_branches"),
              "riccati_blocks": (qj.mpc.BoxDDP, "riccati_blocks"),
              "al_iters": (qj.mpc.AugmentedLagrangian, "outer_iters"),
              "al_rti_iters": (qj.mpc.AugmentedLagrangian, "outer_iters"),
              "al_penalty": (qj.mpc.AugmentedLagrangian, "penalty_init"),
              "al_rti_penalty": (qj.mpc.AugmentedLagrangian, "penalty_init"),
              "al_penalty_factor": (qj.mpc.AugmentedLagrangian, "penalty_factor"),
              "al_penalty_max": (qj.mpc.AugmentedLagrangian, "penalty_max"),
              "al_decrease": (qj.mpc.AugmentedLagrangian, "decrease"),
              "constraint_tol": (qj.mpc.AugmentedLagrangian, "ctol")}
    ours = opt.options(qj.SolverConfig)
    for name, (cls, theirs) in shared.items():
        a, b = ours[name], opt.options(cls)[theirs]
        assert (a.kind, a.rule, a.unit) == (b.kind, b.rule, b.unit), name
    assert ours["max_iters"].default == 250 and opt.options(qj.mpc.BoxDDP)["max_iters"].default == 50
    for kw, (cls, theirs, value) in {"al_decrease": (qj.mpc.AugmentedLagrangian, "decrease", 1.0),
                                     "boxqp_iters": (qj.mpc.BoxDDP, "boxqp_iters", 0)}.items():
        with pytest.raises(ValueError) as mine:
            qj.SolverConfig(**{kw: value})
        with pytest.raises(ValueError) as solvers:
            cls(**{theirs: value})
        assert str(mine.value).split("violates")[1] == str(solvers.value).split("violates")[1]


def test_the_solvers_rules_between_options():
    with pytest.raises(ValueError, match=r"BoxDDP\.mu_max = 1e-10 violates the rule: mu_max >= "):
        qj.mpc.BoxDDP(mu_max=1e-10)
    with pytest.raises(ValueError, match=r"BoxDDP\.riccati = 'native' .*'stages' or 'scan'"):
        qj.mpc.BoxDDP(riccati="native", linearize="sweep")
    with pytest.raises(ValueError, match=r"AugmentedLagrangian\.penalty_init = .*<= penalty_max"):
        qj.mpc.AugmentedLagrangian(penalty_init=2e9)
    # a line search read from a file: a TOML list is the tuple
    assert opt.parse(qj.mpc.BoxDDP, {"steps": [1, 0.5]}, "x") == {"steps": (1.0, 0.5)}


def test_the_file_parser_uses_the_same_rules_under_the_files_owner():
    kw = opt.parse(qj.SolverConfig, {"horizon": 20, "rtol": 1, "other": "x"}, "sweep config")
    assert kw == {"horizon": 20, "rtol": 1.0} and isinstance(kw["rtol"], float)
    with pytest.raises(ValueError) as err:
        opt.parse(qj.SolverConfig, {"horizon": 0}, "sweep config")
    assert str(err.value) == "sweep config: horizon = 0 violates the rule: an integer >= 1"


def test_help_and_plain_data_come_from_the_declaration():
    line = opt.describe(qj.SolverConfig, "mode")
    assert line.endswith("(one of 'converge', 'rti'; default 'converge')")
    data = opt.to_dict(qj.SolverConfig(horizon=7))
    assert data["horizon"] == 7 and list(data) == list(opt.options(qj.SolverConfig))
    assert [row[0] for row in opt.table(qj.SimConfig)][:2] == ["steps", "l1_substeps"]


def test_batch_decides_the_auto_layout_in_one_place(monkeypatch):
    """linearize="auto" is "stages" alone and in small batches; from SWEEP_BATCH lanes on it is
    "sweep" when the native rollouts are unavailable, and stays "stages" with them."""
    from quadjax import ocp

    cfg = qj.SolverConfig(mode="rti", linearize="auto", riccati="jax", integrator="jax")
    assert cfg.resolve().linearize == "stages"
    assert cfg.resolve(batch=ocp.SWEEP_BATCH - 1).linearize == "stages"
    assert cfg.resolve(batch=ocp.SWEEP_BATCH).linearize == "sweep"
    native = dataclasses.replace(cfg, integrator="auto")
    if native.resolve().integrator == "native":
        assert native.resolve(batch=64).linearize == "stages"


# -------------------------------------------------------------------------------------------------
# the prediction registry
def test_a_named_prediction_is_its_shorthand_and_builds_the_same_scenario():
    import jax

    for name, flag in [("lag_aware", "lag_aware"), ("ground_effect", "predict_ground_effect"),
                       ("offset_free", "offset_free")]:
        by_name = qj.scenario("landing_l1_ge", prediction=name)
        by_flag = qj.scenario("landing_l1_ge", **{flag: True})
        assert type(by_name.nmpc.prediction_model) is type(by_flag.nmpc.prediction_model)
        for a, b in zip(jax.tree.leaves(by_name), jax.tree.leaves(by_flag), strict=True):
            assert (a == b).all()


def test_two_structures_are_refused_naming_both():
    with pytest.raises(ValueError, match="prediction='lag_aware', cooperative=True are exclusive"):
        qj.scenario("landing_l1_ge", prediction="lag_aware", cooperative=True)
    with pytest.raises(ValueError, match="prediction = 'fast'.*one of"):
        qj.scenario("landing_l1_ge", prediction="fast")


def test_a_registered_prediction_reaches_the_nmpc():
    from quadjax import predictions

    seen = []

    def factory(req):
        seen.append((req.kind, float(req.landing_height)))
        return qj.Prediction(qj.GroundEffectModel(surface_height=0.25), u_ref=None)

    qj.register_prediction("deck_guess", factory)
    try:
        sc = qj.scenario("landing_l1_ge", prediction="deck_guess", landing_height=0.1)
        assert isinstance(sc.nmpc.prediction_model, qj.GroundEffectModel)
        assert float(sc.nmpc.prediction_model.surface_height) == 0.25
        assert seen == [("landing", 0.1)]
        with pytest.raises(ValueError, match="built-in"):
            qj.register_prediction("stock", factory)
    finally:
        predictions.PREDICTIONS.pop("deck_guess")


# -------------------------------------------------------------------------------------------------
# the scenario as a validated spec
def test_the_spec_is_checked_before_any_array_and_builds_the_scenario():
    import importlib

    import jax

    sc_mod = importlib.import_module("quadjax.scenarios")  # the module (quadjax.scenarios is a function)
    spec = sc_mod.scenario_spec("fast_l1_ge", q_scale=2.0, plant_mass=0.05)
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.name = "hover"
    assert spec.own["l1"] is True and spec.plant_vehicle == {"mass": 0.05}
    assert {"q_scale", "plant_mass"} <= spec.overridden
    built, direct = sc_mod.build(spec), qj.scenario("fast_l1_ge", q_scale=2.0, plant_mass=0.05)
    for a, b in zip(jax.tree.leaves(built), jax.tree.leaves(direct), strict=True):
        assert (a == b).all()
    # the table entry's own settings: the 1.5 m/s UGV of section 5.3
    env, start, height = sc_mod.build_environment(spec, sc_mod.build_vehicles(spec)[0])
    assert float(env.ugv_velocity[0]) == 1.5 and start.tolist() == [2.0, 0.0, 5.0] and height == 0.05
    with pytest.raises(ValueError, match="q_scale"):
        sc_mod.scenario_spec("fast_l1_ge", q_scale=-1.0)


# -------------------------------------------------------------------------------------------------
# every config of the package
#: static fields not declared with option() yet, by config: the sweep config is still checked by
#: hand, the tuner's runs and parameters are tables (a test fails when an entry is no longer needed)
UNDECLARED = {}


def _package_configs():
    """``{dotted name: class}`` of every config of the package: a class named ``*Config`` or one
    with an ``option()`` field (the solvers are their configs, as optimistix' are)."""
    import importlib
    import inspect
    import pkgutil

    found = {}
    for info in pkgutil.walk_packages(qj.__path__, "quadjax."):
        if info.name.endswith("__main__"):
            continue
        try:
            module = importlib.import_module(info.name)
        except ImportError:  # an optional extra (mujoco, cyclonedds) that is not installed
            continue
        for name, cls in vars(module).items():
            if not (inspect.isclass(cls) and cls.__module__ == module.__name__
                    and dataclasses.is_dataclass(cls)):
                continue
            if name.endswith("Config") or opt.options(cls):
                found[f"{cls.__module__}.{name}"] = cls
    return found


def test_every_config_of_the_package_declares_its_static_fields():
    import equinox as eqx

    configs = _package_configs()
    assert {"quadjax.ocp.SolverConfig", "quadjax.closed_loop.SimConfig", "quadjax.mpc.ddp.BoxDDP",
            "quadjax.mpc.constrained.AugmentedLagrangian"} <= set(configs)
    undeclared = {}
    for where, cls in configs.items():
        module_like = issubclass(cls, eqx.Module)
        for f in dataclasses.fields(cls):
            if module_like and not f.metadata.get("static"):
                continue  # an array or a pytree: a traced value, not an option
            if "option" in f.metadata:
                continue
            if "config" in f.metadata:  # a composed config (SimConfig.solver, SweepConfig.sim)
                default = f.default
                assert type(default) in configs.values(), (where, f.name)
                continue
            undeclared.setdefault(where, set()).add(f.name)
    expected = {k: ({f.name for f in dataclasses.fields(configs[k])} if v == "all" else v)
                for k, v in UNDECLARED.items()}
    assert undeclared == expected


def test_the_loop_config_takes_its_declared_defaults_by_name_or_position():
    """``SimConfig`` restates none of its defaults: an option not given is its declaration's."""
    declared = opt.options(qj.SimConfig)
    c = qj.SimConfig(30, 2)
    assert (c.steps, c.l1_substeps) == (30, 2)
    assert all(getattr(c, n) == s.default for n, s in declared.items() if n not in ("steps",
                                                                                    "l1_substeps"))
    assert qj.SimConfig(steps=30, horizon=7).horizon == 7  # a solver shorthand
    with pytest.raises(TypeError, match="at most 7 options by position"):
        qj.SimConfig(*range(1, 9))
    with pytest.raises(TypeError, match="'steps' by position and by name"):
        qj.SimConfig(5, steps=6)


def test_an_array_option_checks_shape_finiteness_rule_and_off():
    """The kind of ``scenario()``'s overrides and the fleet's settings (``"array"``)."""
    spec = opt.Option("array", (0.0, 0.0), "half sizes", unit="m", shape=[(), (2,)],
                      text="every half size >= 0 (m)", ok=lambda a: a >= 0, name="half")
    for good in (0.5, (0.5, 0.2), np.array([1.0, 2.0])):
        opt.check_value("f()", "half", good, spec)
    with pytest.raises(ValueError, match=r"f\(\): half = \[-1.0, 0.0\] violates the rule: every "
                       r"half size >= 0 \(m\)"):
        opt.check_value("f()", "half", (-1.0, 0.0), spec)
    with pytest.raises(ValueError, match=r"violates the rule: shape \(\) or \(2,\)"):
        opt.check_value("f()", "half", (1.0, 2.0, 3.0), spec)
    with pytest.raises(ValueError, match="finite"):
        opt.check_value("f()", "half", float("nan"), spec)
    with pytest.raises(TypeError, match="a real number"):
        opt.check_value("f()", "half", "wide", spec)
    with pytest.raises(TypeError):
        opt.check_value("f()", "half", None, spec)
    off = opt.Option("array", None, "a limit", optional=True, name="limit")
    opt.check_value("f()", "limit", None, off)
    assert off.rule == "a finite number, or None (off)"


def test_every_override_and_fleet_setting_is_an_option_with_its_rule():
    from quadjax import fleets
    from quadjax.scenarios import DEFAULTS, OWN_SETTINGS, SETTINGS

    declared = {**SETTINGS, **OWN_SETTINGS, **fleets.FLEET_SETTINGS}
    assert all(isinstance(s, opt.Option) for s in declared.values())
    assert DEFAULTS == {n: s.default for n, s in SETTINGS.items()}
    assert fleets.FLEET_DEFAULTS == {n: s.default for n, s in fleets.FLEET_SETTINGS.items()}
    # a fleet setting's rule is its message (one declaration, read by fleet())
    rule = fleets.FLEET_SETTINGS["separation"].rule
    with pytest.raises(ValueError, match=re.escape(f"separation = -0.2 violates the rule: {rule}")):
        qj.fleet("landing_l1_ge", 2, separation=-0.2)
