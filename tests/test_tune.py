"""Gradient tuning and sensitivities: gradients against central finite differences, files, bad input.

Sizes are tiny (0.3 s runs at N = 6) so the forward-mode closed loop compiles once for the module.
"""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
from quadjax import tuning as tune_mod

CONFIG = dict(
    parameters=["q_far", "l1_cutoff"],
    objective="tracking",
    effort_weight=0.1,
    optimizer="adam",
    learning_rate=0.1,
    iterations=2,
    horizon=6,
    duration=0.3,
    init_iters=5,
    train=dict(scenario="landing_l1_ge", speed=[0.5, 1.0]),
    heldout=dict(scenario="landing_l1_ge", speed=[0.8]),
)


@pytest.fixture(scope="module")
def tuned(tmp_path_factory):
    out = tmp_path_factory.mktemp("tune")
    return qj.tune(CONFIG, out=out, progress=False), out


@pytest.mark.slow  # the tuning fixture compiles the closed loop's gradient: ~2-3 min
def test_tuning_gradient_matches_central_differences(tuned):
    """The forward-mode gradient of the closed-loop objective equals central differences (float64;
    relative tolerance 1e-5 on entries of both parameters). The objective values come from the same
    compiled function as the gradient (its auxiliary output), the one ``tune`` used."""
    flat0, unravel, grad_fn = tune_mod.make_gradient(CONFIG)
    rng = np.random.default_rng(0)
    theta = flat0 + jnp.asarray(rng.normal(0.0, 0.1, flat0.shape))
    grad, _ = grad_fn(theta)
    eps = 1e-5
    names = unravel(theta)  # a dict: flattened in sorted key order, l1_cutoff first
    assert set(names) == {"q_far", "l1_cutoff"} and np.shape(names["l1_cutoff"]) == ()
    for i in (0, 1, 3, 11):  # l1_cutoff, then q_far entries 0, 2, 10
        e = jnp.zeros_like(theta).at[i].set(eps)
        fd = (float(grad_fn(theta + e)[1][0]) - float(grad_fn(theta - e)[1][0])) / (2 * eps)
        np.testing.assert_allclose(float(grad[i]), fd, rtol=1e-5, atol=1e-9, err_msg=f"entry {i}")


@pytest.mark.slow  # the tuning fixture compiles the closed loop's gradient: ~2-3 min
def test_tune_writes_its_files_and_improves(tuned):
    result, out = tuned
    assert result.train_after <= result.train_before
    assert len(result.history) == CONFIG["iterations"] + 1
    assert all(h["heldout"] is not None for h in result.history)
    for f in ("tuned.json", "history.json", "loss.png", "summary.md"):
        assert (out / f).exists(), f
    saved = json.loads((out / "tuned.json").read_text())["weights"]
    assert len(saved["q_far"]) == 13 and isinstance(saved["l1_cutoff"], float)
    w = qj.load_weights(out)
    np.testing.assert_allclose(w["q_far"], result.params["q_far"], rtol=1e-15)
    # the tuned weights are scenario() overrides
    sc = qj.scenario("landing_l1_ge", **w)
    np.testing.assert_allclose(sc.nmpc.q_far, result.params["q_far"], rtol=1e-15)
    np.testing.assert_allclose(sc.l1.cutoff, result.params["l1_cutoff"], rtol=1e-15)
    assert "held out" in (out / "summary.md").read_text()


@pytest.mark.slow  # the tuning fixture compiles the closed loop's gradient: ~2-3 min
def test_nonfinite_gradient_stops_naming_iteration_and_parameter(tuned, tmp_path, monkeypatch):
    """A NaN in the gradient of q_far at the second iteration stops the run, keeping iteration 0's
    weights on disk (the compiled gradient is wrapped, so nothing recompiles)."""
    flat0, unravel, grad_fn = tune_mod.make_gradient(CONFIG)
    calls = []

    def poisoned(theta):
        g, aux = grad_fn(theta)
        calls.append(1)
        if len(calls) == 2:
            g = g.at[3].set(jnp.nan)  # an entry of q_far
        return g, aux

    monkeypatch.setattr(tune_mod, "make_gradient", lambda config: (flat0, unravel, poisoned))
    with pytest.raises(FloatingPointError, match="iteration 1: non-finite gradient of q_far"):
        qj.tune(CONFIG, out=tmp_path, progress=False)
    kept = json.loads((tmp_path / "tuned.json").read_text())
    assert kept["iteration"] in (0, 1)
    assert json.loads((tmp_path / "history.json").read_text())["stopped"].startswith("iteration 1")


def _counting_gradient():
    """The tuning's gradient function, counting its calls in ``calls``; ``counted(theta,
    stop_at=k)`` raises ``KeyboardInterrupt`` at the k-th call (an interrupt mid-tuning)."""
    flat0, unravel, grad_fn = tune_mod.make_gradient(CONFIG)
    calls = []

    def counted(theta, stop_at=None):
        calls.append(1)
        if len(calls) == stop_at:
            raise KeyboardInterrupt
        return grad_fn(theta)

    return flat0, unravel, counted, calls


@pytest.mark.slow  # the tuning fixture compiles the closed loop's gradient: ~2-3 min
def test_a_damaged_checkpoint_resumes_from_the_one_before_or_starts_over(tuned, tmp_path,
                                                                       monkeypatch, capsys):
    """Interrupted in its third iteration, with its checkpoint then truncated: the rerun sets it
    aside (named on stderr), resumes from the one before (iteration 1: two gradients computed
    again, not one) and ends with the uninterrupted run's weights; with both checkpoints garbage
    it warns and starts over, to the same weights."""
    reference, _ = tuned
    flat0, unravel, counted, calls = _counting_gradient()

    def interrupted(out):
        calls.clear()
        monkeypatch.setattr(tune_mod, "make_gradient",
                            lambda c: (flat0, unravel, lambda t: counted(t, stop_at=3)))
        with pytest.raises(KeyboardInterrupt):
            qj.tune(CONFIG, out=out, progress=False)
        calls.clear()
        monkeypatch.setattr(tune_mod, "make_gradient", lambda c: (flat0, unravel, counted))

    def same_as_reference(result):
        for name in CONFIG["parameters"]:
            np.testing.assert_array_equal(result.params[name], reference.params[name])

    ck = tmp_path / tune_mod.CHECKPOINT
    interrupted(tmp_path)
    assert ck.is_file() and (tmp_path / "checkpoint.previous.npz").is_file()
    ck.write_bytes(ck.read_bytes()[:100])  # truncated
    capsys.readouterr()
    same_as_reference(qj.tune(CONFIG, out=tmp_path, progress=False))
    assert len(calls) == 2  # iterations 1 and 2, from the checkpoint before the damaged one
    err = capsys.readouterr().err
    assert "checkpoint.npz does not load" in err and "checkpoint.previous.npz" in err
    assert (tmp_path / "checkpoint.npz.corrupt").is_file()
    other = tmp_path / "other"
    interrupted(other)
    for name in (tune_mod.CHECKPOINT, "checkpoint.previous.npz"):
        (other / name).write_bytes(b"garbage, not a zip")
    with pytest.warns(UserWarning, match="starts over"):
        same_as_reference(qj.tune(CONFIG, out=other, progress=False))
    assert len(calls) == CONFIG["iterations"] + 1  # every gradient again, iteration 0 included


@pytest.mark.slow  # the tuning fixture compiles the closed loop's gradient: ~2-3 min
def test_an_interrupted_tuning_resumes_from_its_last_iteration(tuned, tmp_path, monkeypatch):
    """Interrupted in its second iteration, the same tuning run again goes on from the checkpoint
    of the first: the same objectives and weights as the run that was never interrupted (the
    gradient is deterministic), with only the iterations left computed."""
    reference, _ = tuned
    flat0, unravel, counted, calls = _counting_gradient()

    monkeypatch.setattr(
        tune_mod, "make_gradient", lambda c: (flat0, unravel, lambda t: counted(t, stop_at=2))
    )
    with pytest.raises(KeyboardInterrupt):
        qj.tune(CONFIG, out=tmp_path, progress=False)
    assert (tmp_path / tune_mod.CHECKPOINT).is_file()
    calls.clear()
    monkeypatch.setattr(tune_mod, "make_gradient", lambda c: (flat0, unravel, counted))
    result = qj.tune(CONFIG, out=tmp_path, progress=False)
    assert len(calls) == CONFIG["iterations"]  # iterations 1 and 2; 0 came from the checkpoint
    for key in ("train", "heldout", "grad_norm"):
        np.testing.assert_array_equal(
            [h[key] for h in result.history], [h[key] for h in reference.history], err_msg=key
        )
    for name in CONFIG["parameters"]:
        np.testing.assert_array_equal(result.params[name], reference.params[name])
    assert result.best_iteration == reference.best_iteration
    saved = qj.load_weights(tmp_path)
    np.testing.assert_array_equal(saved["q_far"], reference.params["q_far"])
    # another config in the same directory does not take the checkpoint
    other = dict(CONFIG, learning_rate=0.05)
    calls.clear()
    qj.tune(other, out=tmp_path, progress=False)
    assert len(calls) == CONFIG["iterations"] + 1


@pytest.mark.parametrize(
    "changes, error, match",
    [
        (dict(parameters=["q_middle"]), ValueError, "q_middle.*one of 'q_far'"),
        (dict(parameters=[]), ValueError, "non-empty"),
        (dict(sim=dict(solver=dict(linearize="sweep"))), ValueError, "linearize.*'stages'"),
        (dict(sim=dict(steps=10)), ValueError, "sim.steps = 10 is set by.*duration / ts"),
        (dict(horizon=8, sim=dict(solver=dict(horizon=9))), ValueError, "horizon = 8.*give it once"),
        (dict(learning_rate=0.0), ValueError, "learning_rate = 0.0.*> 0"),
        (dict(iterations=0), ValueError, "iterations = 0"),
        (dict(optimizer="newton"), ValueError, "optimizer = 'newton'"),
        (dict(objective="comfort"), ValueError, "objective = 'comfort'"),
        (dict(train=dict(scenario="landing_l1_ge", speed=[])), ValueError, "train.speed.*empty"),
        (dict(train=dict(scenario="nowhere")), ValueError, "train.scenario = 'nowhere'"),
        (dict(train=dict(scenario="landing_l1_ge", sped=1.0)), ValueError, "train.sped"),
        (dict(train=dict(scenario="landing_l1_ge", speed=-1.0)), ValueError, "speed"),
        (dict(colour=1), ValueError, "unknown key"),
        (dict(train=dict(scenario=["landing_l1_ge"])), TypeError, "one scenario name"),
        (dict(train=dict(scenario="landing_l1_ge", speed=[0.5, 0.5])), ValueError, "twice"),
    ],
)
def test_bad_tune_config(changes, error, match):
    with pytest.raises(error, match=match):
        tune_mod.parse_tune_config(dict(CONFIG, **changes))


def test_a_vector_override_is_one_value_and_a_list_of_them_one_run_each():
    """``wind_force = [0.0, 0.02, 0.0]`` is one wind (before, three runs of a scalar wind)."""
    one = tune_mod.parse_tune_config(
        dict(CONFIG, train=dict(scenario="landing_l1_ge", wind_force=[0.0, 0.02, 0.0]))
    )
    assert one.train == (("landing_l1_ge", {"wind_force": [0.0, 0.02, 0.0]}),)
    two = tune_mod.parse_tune_config(
        dict(CONFIG, train=dict(scenario="landing_l1_ge", wind_force=[[0.0, 0.02, 0.0], [0.01, 0.0, 0.0]]))
    )
    assert [kw["wind_force"] for _, kw in two.train] == [[0.0, 0.02, 0.0], [0.01, 0.0, 0.0]]


def test_a_tune_config_built_by_hand_checks_its_options():
    with pytest.raises(ValueError, match="TuneConfig.learning_rate = 0.0"):
        tune_mod.TuneConfig(learning_rate=0.0)
    with pytest.raises(ValueError, match="TuneConfig.objective = 'comfort'"):
        tune_mod.TuneConfig(objective="comfort")


def test_heldout_equal_to_train_warns():
    with pytest.warns(UserWarning, match="equals the training set"):
        tune_mod.parse_tune_config(dict(CONFIG, heldout=CONFIG["train"]))


def test_load_weights_rejects_bad_files(tmp_path):
    p = tmp_path / "tuned.json"
    p.write_text(json.dumps({"weights": {"q_far": [1.0] * 12}}))
    with pytest.raises(ValueError, match="q_far has shape"):
        qj.load_weights(p)
    p.write_text(json.dumps({"weights": {"q_near": [1.0] * 13}}))
    with pytest.raises(ValueError, match="q_near"):
        qj.load_weights(p)
    with pytest.raises(ValueError, match="no such file"):
        qj.load_weights(tmp_path / "missing.json")


# ~50 s of forward-mode compiles; the tuning gradient's own finite-difference test (default tier)
# covers the same derivative path through the closed loop
@pytest.mark.slow
def test_sensitivity_matches_central_differences():
    cfg = qj.SimConfig(steps=30, horizon=6, init_iters=5)
    wrt = ["mass_factor", "l1_cutoff", "speed"]
    metrics = ["final_position_error_m", "max_tilt_deg"]
    da = qj.sensitivity("landing_l1_ge", wrt, metrics, config=cfg)
    assert da.dims == ("metric", "parameter")
    point = dict(mass_factor=1.0, l1_cutoff=15.0, speed=0.5)

    def metric(**kw):
        sc = qj.scenario("landing_l1_ge", **{**point, **kw})
        m = qj.run_metrics(qj.simulate(sc, cfg), sc.ts)
        return np.array([float(m[k]) for k in metrics])

    for w in wrt:
        h = 1e-6 * max(1.0, abs(point[w]))
        fd = (metric(**{w: point[w] + h}) - metric(**{w: point[w] - h})) / (2 * h)
        np.testing.assert_allclose(da.sel(parameter=w).values, fd, rtol=1e-5, atol=1e-8, err_msg=w)
    np.testing.assert_allclose(da.value.values, metric(), rtol=1e-12)
    with pytest.raises(ValueError, match="not a scenario\\(\\) override"):
        qj.sensitivity("landing_l1_ge", ["wind"], config=cfg)


def test_sensitivity_of_a_nan_metric_is_nan(monkeypatch):
    """The closed loop replaced by closed forms of the plant mass m = mass_factor x m0: d(m^2)/d
    mass_factor = 2 m m0, and a metric that is NaN at the point (as "never" is) has NaN derivatives,
    although jnp.where gives its constant a zero tangent."""
    def fake_metrics(sc, ts):
        m = sc.plant.mass
        return dict(square=m**2, never=jnp.where(m > 0, jnp.nan, m), flat=0.0 * m + 1.0)

    monkeypatch.setattr(tune_mod, "simulate", lambda sc, config: sc)
    monkeypatch.setattr(tune_mod, "run_metrics", fake_metrics)
    monkeypatch.setattr(tune_mod, "METRIC_NAMES", ("square", "never", "flat"))
    m0 = float(qj.crazyflie().mass)
    da = qj.sensitivity(
        "landing_l1_ge", ["mass_factor"], ["square", "never", "flat"], mass_factor=1.5
    )
    np.testing.assert_allclose(da.sel(metric="square").values, [2 * 1.5 * m0 * m0], rtol=1e-12)
    assert np.isnan(da.sel(metric="never").values).all()
    assert np.isnan(da.value.sel(metric="never").values)
    np.testing.assert_array_equal(da.sel(metric="flat").values, [0.0])  # finite and flat: 0


def test_sensitivity_checks_its_names_before_tracing(monkeypatch):
    def traced(*a, **k):
        raise AssertionError("traced")

    monkeypatch.setattr(tune_mod, "simulate", traced)
    with pytest.raises(ValueError, match="names a parameter twice"):
        qj.sensitivity("landing_l1_ge", ["speed", "speed"])
    with pytest.raises(ValueError, match="unknown metric 'tilt'.*max_tilt_deg"):
        qj.sensitivity("landing_l1_ge", ["speed"], ["tilt"])


def test_example_config_parses():
    """The README's tuning config parses as written (3 training and 2 held-out runs)."""
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "quadjax" / "examples" / "tune_example.toml"
    config = tune_mod.parse_tune_config(path)
    assert config.parameters == ("q_far", "q_close") and config.steps == 600
    assert [kw["speed"] for _, kw in config.train] == [0.25, 0.5, 1.0]
    assert [kw["speed"] for _, kw in config.heldout] == [0.4, 0.8]


def test_cli_reports_bad_input(tmp_path, capsys):
    from quadjax.cli import main

    assert main(["sensitivity", "landing_l1_ge", "--wrt", "wind"]) == 2
    assert "wind" in capsys.readouterr().err
    assert main(["sensitivity", "landing_l1_ge", "--wrt", "ge"]) == 2
    assert "not a scalar number" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text('iterations = 0\n[train]\nscenario = "landing_nmpc_ge"\n')
    assert main(["tune", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "iterations = 0" in capsys.readouterr().err
    assert (
        main(["reproduce", "--weights", str(tmp_path / "none.json"), "--out", str(tmp_path)]) == 2
    )


def _quadratic_tuning(monkeypatch):
    """The tuning loop around a stand-in objective with a known minimum, ``sum((theta - c)^2)``
    (no closed loop compiles): the checkpoint and resume machinery in the default tier. Returns
    ``calls`` (a list the gradient appends to) and ``stop`` (``stop[0] = k`` interrupts the k-th
    gradient)."""
    from jax.flatten_util import ravel_pytree

    config = tune_mod.parse_tune_config(CONFIG)
    train = tune_mod._batch(config, config.train)
    theta0 = {n: jnp.zeros_like(tune_mod._get(train, tune_mod.TUNABLE[n][0])[0])
              for n in config.parameters}
    flat0, unravel = ravel_pytree(theta0)
    c = jnp.linspace(-0.3, 0.4, flat0.size)
    calls, stop = [], [None]

    def grad_fn(flat):
        calls.append(1)
        if len(calls) == stop[0]:
            raise KeyboardInterrupt
        J = jnp.sum((flat - c) ** 2)
        return 2.0 * (flat - c), (J, jnp.stack([J, J]))

    def objective_fn(config, batch):
        return lambda theta: (jnp.sum((ravel_pytree(theta)[0] - c) ** 2), None)

    monkeypatch.setattr(tune_mod, "make_gradient", lambda cfg: (flat0, unravel, grad_fn))
    monkeypatch.setattr(tune_mod, "_objective_fn", objective_fn)
    return calls, stop


def test_interrupted_and_damaged_tunings_resume_to_the_uninterrupted_weights(tmp_path,
                                                                            monkeypatch, capsys):
    """The checkpoint machinery on a stand-in objective (the closed loop's gradient is the slow
    tier's): an interrupt mid-run resumes from the last iteration; a truncated checkpoint is set
    aside (named on stderr) and the one before resumes; two garbage checkpoints warn and start
    over; every path ends with the weights of the run never interrupted."""
    calls, stop = _quadratic_tuning(monkeypatch)
    reference = qj.tune(CONFIG, out=tmp_path / "ref", progress=False)
    n = CONFIG["iterations"] + 1

    def interrupted(out, at):
        calls.clear()
        stop[0] = at
        with pytest.raises(KeyboardInterrupt):
            qj.tune(CONFIG, out=out, progress=False)
        calls.clear()
        stop[0] = None

    def same(result):
        for name in CONFIG["parameters"]:
            np.testing.assert_array_equal(result.params[name], reference.params[name])

    interrupted(tmp_path / "a", 2)
    same(qj.tune(CONFIG, out=tmp_path / "a", progress=False))
    assert len(calls) == n - 1  # iteration 0 came from the checkpoint
    interrupted(tmp_path / "b", 3)
    ck = tmp_path / "b" / tune_mod.CHECKPOINT
    ck.write_bytes(ck.read_bytes()[:100])  # truncated
    capsys.readouterr()
    same(qj.tune(CONFIG, out=tmp_path / "b", progress=False))
    assert len(calls) == n - 1  # from the checkpoint before the damaged one
    err = capsys.readouterr().err
    assert "checkpoint.npz does not load" in err and (tmp_path / "b" / "checkpoint.npz.corrupt"
                                                      ).is_file()
    interrupted(tmp_path / "c", 3)
    for name in (tune_mod.CHECKPOINT, "checkpoint.previous.npz"):
        (tmp_path / "c" / name).write_bytes(b"garbage, not a zip")
    with pytest.warns(UserWarning, match="starts over"):
        same(qj.tune(CONFIG, out=tmp_path / "c", progress=False))
    assert len(calls) == n
