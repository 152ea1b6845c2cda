"""The option schema: one declaration gives the checks, the plain data, the file parser and the help."""

import dataclasses

import pytest

import quadjax as qj
from quadjax import options as opt


def test_every_static_field_of_the_configs_is_declared():
    for cls in (qj.SolverConfig, qj.SimConfig):
        declared = set(opt.options(cls))
        fields = {f.name for f in dataclasses.fields(cls)} - {"solver"}
        assert declared == fields, cls.__name__
        for name, spec in opt.options(cls).items():
            assert spec.doc and spec.name == name
            assert getattr(cls(), name) == spec.default  # the declared default is the field's


@pytest.mark.parametrize("cls", [qj.SolverConfig, qj.SimConfig])
def test_each_rule_rejects_a_value_just_outside_it_and_names_the_field(cls):
    for name, spec in opt.options(cls).items():
        bad = []
        if spec.choices is not None:
            bad.append("no-such-choice")
        if spec.kind == "bool":
            bad.append(1)
        if spec.kind == "int":
            bad += [1.5, True]
        if spec.kind in ("int", "float") and spec.low is not None:
            bad.append(spec.low if spec.low_open else spec.low - 1)
        if spec.kind == "float":
            bad.append(float("nan"))
        for value in bad:
            with pytest.raises((TypeError, ValueError), match=rf"\.{name} = "):
                cls(**{name: value})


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
