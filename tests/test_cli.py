"""The command line as a user meets it: bad input, output directories, ``list``, the cache.

Oracles: the rule of each option (its message names the option and the rule, exit status 2, one
line, no traceback); the file system (a refused command leaves a directory as it was, a bad
argument creates nothing, ``--force`` leaves no file of the earlier run); the module's own tables
(``quadjax list`` prints every override, its default and unit). Nothing here simulates: the entry
points that compile (``simulate_batch``, a sweep's chunks, ``tune``, ``sensitivity``) are replaced
by functions that fail the test, so every case also shows that bad input fails before compiling.
"""

import contextlib
import io
import json
import math
import pathlib

import numpy as np
import pytest
import xarray as xr
from hypothesis import given
from hypothesis import strategies as st

import quadjax as qj
from quadjax import cli, closed_loop, rundir, sweeps, tuning
from quadjax.scenarios import override_table


class Compiled(Exception):
    """Raised where a command would start compiling the closed loop."""


def _never(*args, **kwargs):
    raise Compiled


@contextlib.contextmanager
def no_compile():
    """Replace the entry points that compile; restore them after (usable inside hypothesis)."""
    saved = [
        (closed_loop, "simulate_batch"),
        (sweeps.run, "run_chunk"),
        (tuning, "tune"),
        (tuning, "sensitivity"),
    ]
    old = [getattr(m, n) for m, n in saved]
    for m, n in saved:
        setattr(m, n, _never)
    try:
        yield
    finally:
        for (m, n), f in zip(saved, old, strict=True):
            setattr(m, n, f)


def _error_line(capsys, command):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"quadjax {command}: error: "), err
    return err[0]


# -------------------------------------------------------------------------------------------------
# bad arguments: one line naming the option, exit 2, nothing written, nothing compiled
NAN, INF = math.nan, math.inf
BAD_DURATIONS = st.one_of(
    st.sampled_from([NAN, INF, -INF, 0.0, -1.0, 0.004, 1e-300]),
    st.floats(max_value=0.0, allow_nan=False),
    st.floats(min_value=1e-12, max_value=0.0049),
)
BAD_REPRODUCE = st.one_of(
    st.tuples(st.just("--horizon"), st.integers(max_value=0).map(str)),
    st.tuples(st.just("--l1-substeps"), st.integers(max_value=0).map(str)),
    st.tuples(st.just("--samples"), st.integers(max_value=-1).map(str)),
    st.tuples(st.just("--samples"), st.just("1")),  # one perturbed copy: no probability
    st.tuples(st.just("--seed"), st.integers(max_value=-1).map(str)),
    st.tuples(st.just("--seed"), st.integers(min_value=2**32).map(str)),  # past a PRNG key
    st.tuples(st.just("--devices"), st.integers(max_value=-1).map(str)),
    st.tuples(st.just("--duration"), BAD_DURATIONS.map(repr)),
    st.tuples(st.just("--scenarios"), st.sampled_from(["nope", "hover,nope", "hover,hover"])),
)


def _run(argv):
    """``main(argv)`` in this process with no compiling allowed: (status, stderr lines)."""
    err = io.StringIO()
    with no_compile(), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, err.getvalue().strip().splitlines()


@given(BAD_REPRODUCE)
def test_bad_reproduce_arguments_are_one_line(tmp_path_factory, case):
    option, value = case
    out = tmp_path_factory.mktemp("r") / "out"
    rc, err = _run(["reproduce", "--out", str(out), f"{option}={value}", "--quiet"])
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("quadjax reproduce: error: "), err
    assert option in err[0]
    assert not out.exists()


@given(
    st.one_of(
        st.tuples(st.just("--horizon"), st.integers(max_value=0).map(str)),
        st.tuples(st.just("--duration"), BAD_DURATIONS.map(repr)),
    )
)
def test_bad_sensitivity_arguments_are_one_line(case):
    option, value = case
    rc, err = _run(["sensitivity", "landing_l1_ge", f"{option}={value}"])
    assert rc == 2
    assert len(err) == 1 and err[0].startswith("quadjax sensitivity: error: "), err
    assert option in err[0]


def test_argparse_errors_and_version(capsys):
    assert cli.main(["reproduce", "--horizon", "ten"]) == 2
    assert "--horizon" in capsys.readouterr().err
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"quadjax {qj.__version__}"


def test_out_that_is_a_file_is_one_line(tmp_path, capsys):
    path = tmp_path / "a_file"
    path.write_text("mine")
    cfg = tmp_path / "s.toml"
    cfg.write_text('scenario = "landing_nmpc"\nduration = 0.1\n')
    for argv in (
        ["reproduce", "--out", str(path)],
        ["reproduce", "--out", str(path), "--force"],
        ["sweep", str(cfg), "--out", str(path)],
        ["tune", str(cfg), "--out", str(path)],
    ):
        with no_compile():
            assert cli.main(argv) == 2
        assert "is a file, not a directory" in _error_line(capsys, argv[0])
        assert path.read_text() == "mine"


@pytest.mark.parametrize(
    "text, match",
    [
        ('scenario = "landing_nmpc"\nduration = 0.001\n', "duration = 0.001.*control step"),
        ('scenario = "landing_nmpc"\nduration = nan\n', "duration = nan"),
        ('scenario = "landing_nmpc"\nhorizon = 0\n', "horizon = 0"),
        ('scenario = "landing_nmpc"\n[grid]\nrho = [4.0, 11.0]\n', "grid.rho = 11.0"),
        ("scenario = [\n", "not valid TOML"),
    ],
)
def test_bad_sweep_config_writes_nothing(tmp_path, capsys, text, match):
    """Validated in full before the directory is claimed: the corrected config then runs there
    (a duration shorter than ts used to be caught after ``sweep.json`` was written)."""
    import re

    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    with no_compile():
        assert cli.main(["sweep", str(cfg), "--out", str(out), "--quiet"]) == 2
    assert re.search(match, _error_line(capsys, "sweep"))
    assert not out.exists()


def test_sweep_past_the_run_limit_is_refused_at_once(tmp_path, capsys):
    cfg = tmp_path / "big.toml"
    axis = "[" + ", ".join(str(0.1 * i + 0.1) for i in range(100)) + "]"
    cfg.write_text(
        f'scenario = "landing_nmpc"\nsamples = 1000\n[grid]\nspeed = {axis}\nl1_cutoff = {axis}\n'
        f"rho = [1.0, 2.0]\n"
    )
    out = tmp_path / "out"
    with no_compile():
        assert cli.main(["sweep", str(cfg), "--out", str(out)]) == 2
    line = _error_line(capsys, "sweep")
    assert "20,000,000 runs" in line and "--allow-large" in line
    assert not out.exists()
    config = sweeps.parse_config(cfg)
    # the estimate comes from the sizes alone (a run table of 2e7 runs would take minutes)
    assert sweeps.estimate_memory(config) > 2e7 * 1000
    assert 0 < sweeps.estimate_seconds(config) < math.inf
    small = sweeps.parse_config(dict(scenario="hover"))
    sweeps.check_size(small)  # no error
    assert small.n_runs == 1


@pytest.mark.parametrize("name", ["apply_updates", "GradientTransformation", "tree_utils", "nope"])
def test_tune_config_with_a_non_optimiser_is_refused(tmp_path, capsys, name):
    cfg = tmp_path / "t.toml"
    cfg.write_text(f'optimizer = "{name}"\n[train]\nscenario = "landing_nmpc_ge"\n')
    out = tmp_path / "out"
    with no_compile():
        assert cli.main(["tune", str(cfg), "--out", str(out)]) == 2
    assert f"optimizer = '{name}'" in _error_line(capsys, "tune")
    assert not out.exists()


# -------------------------------------------------------------------------------------------------
# output directories
def test_rundir_states(tmp_path):
    out = tmp_path / "run"
    assert rundir.check(out, "tune", {"a": 1}) == "new"
    assert rundir.prepare(out, "tune", {"a": 1}) == "new"
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["command"] == "tune" and manifest["fingerprint"] == rundir.fingerprint({"a": 1})
    assert rundir.prepare(out, "tune", {"a": 1}) == "same"
    (out / "tuned.json").write_text("{}")
    with pytest.raises(ValueError, match="different config \\(differs in a\\).*--force"):
        rundir.prepare(out, "tune", {"a": 2})
    with pytest.raises(ValueError, match="a run of `quadjax tune`"):
        rundir.prepare(out, "reproduce", {"a": 1})
    assert rundir.prepare(out, "reproduce", {"b": 1}, force=True) == "replace"
    # the tune's files are gone; the lock file is the lock's (this process holds it)
    assert sorted(p.name for p in out.iterdir()) == [rundir.LOCK, "run.json"]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert rundir.prepare(empty, "plot", {}) == "new"
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="files of no quadjax run"):
        rundir.check(foreign, "tune", {})
    (foreign / ".git").mkdir()
    with pytest.raises(ValueError, match="git checkout"):
        rundir.check(foreign, "tune", {}, force=True)


def _tree(folder):
    return sorted((str(p.relative_to(folder)), p.stat().st_size, p.stat().st_mtime_ns)
                  for p in folder.rglob("*"))


def test_a_second_writer_is_refused_and_changes_nothing(tmp_path, capsys):
    """Another process holds a sweep directory (it prepared it for the same sweep): this one is
    refused, by the API (``rundir.Busy`` naming the holder's process) and by ``quadjax sweep``
    (one line, exit 2), and nothing in the directory changes; once the holder is gone, the same
    run goes on."""
    import subprocess
    import sys

    config = pathlib.Path(qj.__file__).parent / "examples" / "sweep_example.toml"
    out = tmp_path / "sweep"
    holder = (
        "import sys, jax; jax.config.update('jax_enable_x64', True); "
        "from quadjax import rundir; from quadjax.sweeps import parse_config; "
        f"c = parse_config({str(config)!r}); "
        f"rundir.prepare({str(out)!r}, 'sweep', c.to_dict(), run_id=c.fingerprint()); "
        "print('held', flush=True); sys.stdin.read()"
    )
    proc = subprocess.Popen([sys.executable, "-c", holder], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "held"
        before = _tree(out)
        config_ = sweeps.parse_config(config)
        with pytest.raises(rundir.Busy, match=rf"process {proc.pid} \(`quadjax sweep`\)"):
            rundir.prepare(out, "sweep", config_.to_dict(), run_id=config_.fingerprint())
        capsys.readouterr()
        assert cli.main(["sweep", str(config), "--out", str(out), "--quiet"]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
        assert len(err) == 1 and err[0].startswith("quadjax sweep: error: --out")
        assert f"is being written by process {proc.pid}" in err[0] and str(out) in err[0]
        assert _tree(out) == before
    finally:
        proc.communicate("")
    assert rundir.prepare(out, "sweep", config_.to_dict(), run_id=config_.fingerprint()) == "same"
    rundir.release(out)


def test_force_never_deletes_the_commands_inputs(tmp_path, capsys):
    """``--force`` replaces the run in --out, not what the command reads: a sweep plotted into its
    own directory, a config or weights file inside --out."""
    sw = _fake_sweep(tmp_path / "sw")
    assert cli.main(["plot", str(sw), "--out", str(sw), "--force"]) == 2
    assert "an input of this command" in _error_line(capsys, "plot")
    assert (sw / "results.nc").is_file()
    d = tmp_path / "d"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds .*tune.toml.*an input"):
        rundir.check(d, "tune", {}, force=True, inputs=[d / "tune.toml"])
    with pytest.raises(ValueError, match="an input"):
        rundir.check(d, "tune", {}, force=True, inputs=[d])
    # a directory no quadjax run wrote is never emptied, not even with --force
    with pytest.raises(ValueError, match="files of no quadjax run .*notes.txt.*nothing was deleted"):
        rundir.check(d, "tune", {}, force=True, inputs=[tmp_path / "tune.toml", None])
    assert (d / "notes.txt").read_text() == "mine"


def test_force_replaces_only_a_quadjax_run_and_lists_what_it_removed(tmp_path, capsys):
    """A user's directory (files and a folder, no run.json) is refused even with --force, also
    through a symlink; an earlier run's directory is emptied and its entries listed."""
    user = tmp_path / "user"
    (user / "sub").mkdir(parents=True)
    for name in ("notes.txt", "data.csv", "sub/keep.txt"):
        (user / name).write_text("mine")
    link = tmp_path / "link"
    link.symlink_to(user)
    for out in (user, link):
        with pytest.raises(ValueError, match="files of no quadjax run.*data.csv, notes.txt, sub/"):
            rundir.prepare(out, "tune", {"a": 1}, force=True)
    assert sorted(str(p.relative_to(user)) for p in user.rglob("*")) == [
        "data.csv", "notes.txt", "sub", "sub/keep.txt"]
    run = tmp_path / "run"
    rundir.prepare(run, "tune", {"a": 1})
    (run / "tuned.json").write_text("{}")
    rundir.release(run)  # the run ends: what it wrote is recorded
    assert json.loads((run / "run.json").read_text())["files"] == ["run.json", "tuned.json"]
    (run / "notes.txt").write_text("mine, added later")
    with pytest.raises(ValueError, match="files it did not write: notes.txt.*nothing was deleted"):
        rundir.prepare(run, "tune", {"a": 2}, force=True)
    assert (run / "notes.txt").is_file() and (run / "tuned.json").is_file()
    (run / "notes.txt").unlink()
    capsys.readouterr()
    assert rundir.prepare(run, "tune", {"a": 2}, force=True) == "replace"
    err = capsys.readouterr().err
    assert "removed the earlier run's 2 entries" in err and "run.json, tuned.json" in err
    rundir.release(run)


def test_unwritable_out_and_unreadable_sweep_are_one_line(tmp_path, capsys):
    """An --out that cannot be made (below a file) and a results.nc that is not netCDF are one
    line naming the path, not an OSError's traceback; a sweep's results.nc itself may be DIR."""
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="--out .*cannot be written"):
        rundir.prepare(f / "sub", "tune", {})
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "results.nc").write_text("not netCDF")
    assert cli.main(["plot", str(bad)]) == 2
    assert "not a readable sweep result" in _error_line(capsys, "plot")
    sw = _fake_sweep(tmp_path / "sw")
    assert cli.main(["plot", str(sw / "results.nc")]) == 0
    assert any(p.suffix == ".png" for p in (sw / "plots").iterdir())


def test_plot_select_reads_bools_as_words(tmp_path, monkeypatch):
    """``--select ge=False`` selects False (``bool("False")`` is True)."""
    dims = ["ge", "horizon", "sample"]
    ds = xr.Dataset(
        {"steady_altitude_error_m": (dims, np.ones((2, 1, 2))),
         "outcome": (dims, np.zeros((2, 1, 2), dtype=np.int64))},
        coords=dict(ge=[False, True], horizon=[6], sample=[0, 1]),
        attrs=dict(fingerprint="bools"),
    )
    (tmp_path / "s").mkdir()
    ds.to_netcdf(tmp_path / "s" / "results.nc", engine="h5netcdf")
    seen = []
    monkeypatch.setattr(
        "quadjax.plots.write_sweep_figures", lambda ds, out, **kw: seen.append(kw["select"]) or []
    )
    for word, value in (("False", False), ("false", False), ("0", False), ("True", True)):
        assert cli.main(["plot", str(tmp_path / "s"), "--select", f"ge={word}", "--force"]) == 0
        assert seen[-1] == {"ge": value}, word
    assert cli.main(["plot", str(tmp_path / "s"), "--select", "ge=maybe"]) == 2


def test_force_refuses_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "notes.txt").write_text("mine")
    monkeypatch.chdir(tmp_path)
    for path in (".", str(tmp_path), str(tmp_path.parent)):
        with pytest.raises(ValueError, match="working, home or root"):
            rundir.check(path, "tune", {}, force=True)
    assert (tmp_path / "notes.txt").read_text() == "mine"


def test_a_sweep_written_before_run_json_still_resumes(tmp_path):
    config = sweeps.parse_config(dict(scenario="hover", duration=0.1))
    legacy = {"fingerprint": config.fingerprint(), "config": config.to_dict()}
    (tmp_path / "sweep.json").write_text(json.dumps(legacy))
    assert rundir.check(tmp_path, "sweep", config.to_dict(), run_id=config.fingerprint()) == "same"
    other = sweeps.parse_config(dict(scenario="hover", duration=0.2))
    with pytest.raises(ValueError, match="different config \\(differs in duration\\)"):
        rundir.check(tmp_path, "sweep", other.to_dict(), run_id=other.fingerprint())


def _reproduce(out, *extra):
    return ["reproduce", "--out", str(out), "--scenarios", "hover", "--duration", "0.1", *extra]


def test_reproduce_into_a_tune_directory_is_refused_then_forced(tmp_path, capsys):
    out = tmp_path / "out"
    rundir.prepare(out, "tune", {"iterations": 3})
    (out / "tuned.json").write_text("{}")
    with no_compile():
        assert cli.main(_reproduce(out, "--quiet")) == 2
    assert "holds a run of `quadjax tune`" in _error_line(capsys, "reproduce")
    assert (out / "tuned.json").exists()
    # --force: the directory is emptied and claimed before the run starts
    (out / "fig_5_9_rotor.png").write_text("a stale figure")
    with no_compile(), pytest.raises(Compiled):
        cli.main(_reproduce(out, "--quiet", "--force"))
    assert sorted(p.name for p in out.iterdir()) == [rundir.LOCK, "run.json"]
    manifest = json.loads((out / "run.json").read_text())
    assert manifest["command"] == "reproduce" and manifest["arguments"]["scenarios"] == ["hover"]
    # the same arguments again: the same run (goes on); others: refused
    with no_compile(), pytest.raises(Compiled):
        cli.main(_reproduce(out, "--quiet"))
    capsys.readouterr()
    with no_compile():
        assert cli.main(_reproduce(out, "--quiet", "--horizon", "7")) == 2
    assert "differs in horizon" in _error_line(capsys, "reproduce")


def _fake_sweep(path, fingerprint="abc"):
    """A finished sweep's directory without running one: rho x horizon x sample, a vector draw."""
    rng = np.random.default_rng(0)
    dims = ["rho", "horizon", "sample"]
    ds = xr.Dataset(
        {
            "steady_altitude_error_m": (dims, rng.uniform(0, 1e-2, (2, 1, 3))),
            "outcome": (dims, np.zeros((2, 1, 3), dtype=np.int64)),
            "mc_start_offset": (dims + ["axis"], rng.normal(size=(2, 1, 3, 3))),
        },
        coords=dict(rho=[4.0, 8.6], horizon=[6], sample=[0, 1, 2], axis=["x", "y", "z"]),
        attrs=dict(fingerprint=fingerprint),
    )
    path.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path / "results.nc", engine="h5netcdf")
    return path


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--select", "rho=5.0"], ["--select", "5.0", "not a value of rho"]),
        (["--select", "mass=1"], ["--select", "DIM=VALUE"]),
        (["--select", "rho"], ["--select", "DIM=VALUE"]),
        (["--metric", "mc_start_offset"], ["--metric", "vector"]),
        (["--metric", "nope"], ["--metric", "not a variable"]),
        (["--x", "mass"], ["--x", "not a dimension"]),
    ],
)
def test_bad_plot_arguments_are_one_line(tmp_path, capsys, extra, words):
    sweep_dir = _fake_sweep(tmp_path / "sweep")
    assert cli.main(["plot", str(sweep_dir), *extra]) == 2
    line = _error_line(capsys, "plot")
    assert all(w in line for w in words), line
    assert not (sweep_dir / "plots").exists()


def test_plot_heatmap_pair_from_x_or_y_alone(tmp_path, capsys):
    """A lone --x or --y takes its slot of the heatmap's pair; the other is the next swept one."""
    rng = np.random.default_rng(1)
    dims = ["rho", "mass", "horizon", "sample"]
    ds = xr.Dataset(
        {
            "steady_altitude_error_m": (dims, rng.uniform(0, 1e-2, (2, 3, 1, 2))),
            "settling_time_s": (dims, rng.uniform(2, 4, (2, 3, 1, 2))),
            "outcome": (dims, np.zeros((2, 3, 1, 2), dtype=np.int64)),
        },
        coords=dict(rho=[4.0, 8.6], mass=[0.03, 0.04, 0.05], horizon=[6], sample=[0, 1]),
        attrs=dict(fingerprint="pair"),
    )
    (tmp_path / "s").mkdir()
    ds.to_netcdf(tmp_path / "s" / "results.nc", engine="h5netcdf")
    for extra, pair in ((["--y", "rho"], "mass_rho"), (["--x", "mass"], "mass_rho"), ([], "rho_mass")):
        out = tmp_path / f"plots{len(extra)}{pair}{extra[:1]}"
        assert cli.main(["plot", str(tmp_path / "s"), "--out", str(out), *extra]) == 0
        names = {p.name for p in out.iterdir()}
        assert {f"heatmap_{pair}_steady_altitude_error_m.png", f"success_{pair}.png"} <= names
    capsys.readouterr()
    assert cli.main(["plot", str(tmp_path / "s"), "--x", "rho", "--y", "rho"]) == 2
    assert "two dimensions" in _error_line(capsys, "plot")


def test_plot_directory_of_another_sweep(tmp_path, capsys):
    a, b = _fake_sweep(tmp_path / "a", "aaa"), _fake_sweep(tmp_path / "b", "bbb")
    plots = tmp_path / "plots"
    assert cli.main(["plot", str(a), "--out", str(plots), "--select", "rho=8.6"]) == 0
    capsys.readouterr()
    first = sorted(p.name for p in plots.iterdir())
    assert "run.json" in first and any(n.endswith(".png") for n in first)
    assert cli.main(["plot", str(a), "--out", str(plots)]) == 0  # the same sweep: rewritten
    assert cli.main(["plot", str(b), "--out", str(plots)]) == 2
    assert "--force" in _error_line(capsys, "plot")
    assert cli.main(["plot", str(tmp_path / "none")]) == 2
    assert "does not exist" in _error_line(capsys, "plot")


# -------------------------------------------------------------------------------------------------
# list, override_names, the cache
def test_list_prints_every_override_with_default_and_unit(capsys):
    assert cli.main(["list"]) == 0
    out = capsys.readouterr().out
    for name in [*qj.SCENARIOS, *qj.FAULT_SCENARIOS, "lag_aware", "steady_altitude_error_m"]:
        assert name in out
    rows = {line.split()[0]: line for line in out.splitlines() if line.startswith("  ")}
    for name, default, unit in override_table():
        assert name in rows
        if default is None:
            assert rows[name].split()[1] == "None"
        assert f" {unit or '-'} " in rows[name]
    assert rows["plant_mass"].split()[1:3] == ["0.027", "kg"]
    assert rows["l1_cutoff"].split()[1:4] == ["15", "rad/s", "l1_cutoff"]  # then its rule


def test_the_documented_override_names_call():
    assert qj.scenarios.override_names() == qj.override_names()
    assert {"rho", "plant_mass", "l1_cutoff", "wind_force"} <= set(qj.override_names())


def test_cache_directory_rules(tmp_path):
    home_cache = str(tmp_path / "xdg" / "quadjax" / "jax-cli")
    env = {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    assert cli.common.cache_dir(False, env, None) == home_cache
    assert cli.common.cache_dir(True, env, None) is None
    assert cli.common.cache_dir(False, dict(env, QUADJAX_JAX_CACHE="0"), "/mine") is None
    assert cli.common.cache_dir(False, dict(env, QUADJAX_JAX_CACHE="/x"), "/mine") == "/x"
    assert cli.common.cache_dir(False, env, "/mine") == "/mine"  # JAX_COMPILATION_CACHE_DIR wins


def test_list_options_prints_each_declared_option_once_with_its_rule(capsys):
    from quadjax import options as opt

    assert cli.main(["list", "options"]) == 0
    rows = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()
            if line.startswith("  ")}
    for prefix, cls in (("sim", qj.SimConfig), ("sim.solver", qj.SolverConfig),
                        ("sweep", qj.SweepConfig), ("tune", qj.tuning.TuneConfig)):
        for name, spec in opt.options(cls).items():
            if cls is qj.SweepConfig and name not in sweeps.config.KEYS:
                assert f"{prefix}.{name}" not in rows  # set from the file's form, not a key
                continue
            assert spec.rule in rows[f"{prefix}.{name}"] and spec.doc in rows[f"{prefix}.{name}"]


def test_list_examples_names_the_configs_shipped_with_the_package(capsys):
    assert cli.main(["list", "examples"]) == 0
    paths = [line.split()[1] for line in capsys.readouterr().out.splitlines()
             if line.startswith("  ")]
    assert {pathlib.Path(p).name for p in paths} >= {"sweep_example.toml", "tune_example.toml"}
    assert all(pathlib.Path(p).is_file() for p in paths)


def test_empty_and_unusable_out_and_a_short_position_are_one_line(tmp_path, capsys):
    """``--out ""`` is refused (it meant ``.``), a 5,000-character ``--out`` is a line naming
    ``--out`` (not an OSError), ``hover_state`` of two coordinates is refused (it returned a
    12-element state)."""
    for out, words in (("", "--out is empty"), ("a" * 5000, "5000 characters")):
        assert cli.main(["reproduce", "--out", out, "--samples", "0"]) == 2
        line = _error_line(capsys, "reproduce")
        assert words in line and len(line) < 300
    with pytest.raises(ValueError, match=r"shape \(2,\), not \(3,\)"):
        qj.hover_state((0.0, 0.0))
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(128, 256)))
    for command in ("sweep", "tune"):
        for config, words in ((tmp_path, "is a directory, not a TOML config file"),
                              (binary, "not valid TOML")):
            assert cli.main([command, str(config), "--out", str(tmp_path / "o")]) == 2
            line = _error_line(capsys, command)
            assert words in line and str(config) in line


def test_kernels_builds_what_the_solver_would_and_refuses_an_unknown_model(capsys):
    """``quadjax kernels``: the stock kernels and the Riccati sweep ready (built here or found in
    the cache), one line per library and a total; an unknown prediction model or a job count
    below 1 is one line, status 2, before anything builds."""
    from quadjax.mpc import native

    assert cli.main(["kernels", "--predictions", "stock", "--jobs", "1"]) == (
        0 if native.available() else 1)
    err = capsys.readouterr().err
    assert "riccati sweep, float64" in err and "stock (QuadrotorModel), float64" in err
    assert "2 of 2 ready" in err or not native.available()
    assert cli.main(["kernels", "--predictions", "nope"]) == 2
    assert "nope" in _error_line(capsys, "kernels")
    assert cli.main(["kernels", "--jobs", "0"]) == 2
    assert "--jobs" in _error_line(capsys, "kernels")


def test_a_set_naming_a_flag_is_one_line_naming_the_flag():
    from quadjax.cli.common import scenario_overrides

    assert scenario_overrides(["speed=0.5", "cooperative=true"]) == dict(speed=0.5,
                                                                          cooperative=True)
    with pytest.raises(ValueError, match=r"--set mission=touchdown: mission is a flag of its "
                                         r"own \(--mission touchdown\)"):
        scenario_overrides(["mission=touchdown"])
