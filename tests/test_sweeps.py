"""Sweeps and Monte-Carlo: labelled results equal to single runs, draws, resume after SIGKILL, bad input.

Oracles: every grid point against ``quadjax.simulate`` of the same scenario run alone; draws against
their distributions' moments and against a recomputation that knows nothing of chunks; a sweep
killed part-way and resumed against an uninterrupted one (the same bits); analytic steady errors for
``run_metrics`` with per-lane (traced) sample times.
"""

import hashlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr
from _shared import TINY

import quadjax as qj
from quadjax import sweeps
from quadjax.closed_loop import STATUS, Trajectory
from quadjax.provenance import provenance

# a small sweep with everything in it: a Ts axis (two static step counts), two horizons, a rotor
# that fails (a diverging lane), Monte-Carlo draws of the start and of the UGV speed
CONFIG = dict(
    scenario="landing_l1_ge",
    duration=0.6,
    horizon=[6, 8],
    samples=2,
    seed=3,
    chunk=4,
    init_iters=5,
    grid=dict(ts=[0.01, 0.02], rotor4=[1.0, 0.0], rho=[4.0, 8.6]),
    monte_carlo=dict(start_offset={"normal": [0.0, 0.1]}, speed={"uniform": [0.3, 1.0]}),
)


# the same sweep at one Ts and one horizon (one compiled program, two chunks): the run-directory
# tests below need a finished sweep, not every axis
SMALL = dict(CONFIG, horizon=[6], grid=dict(CONFIG["grid"], ts=[0.01]))


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    ds = qj.sweep(CONFIG, out=out, progress=False)
    return ds, out


@pytest.fixture(scope="module")
def swept_small(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep_small")
    ds = qj.sweep(SMALL, out=out, progress=False)
    return ds, out


@pytest.mark.slow
def test_dataset_layout_and_reload(swept):
    ds, out = swept
    assert list(ds.outcome.dims) == ["ts", "rotor4", "rho", "horizon", "sample"]
    np.testing.assert_array_equal(ds.ts, [0.01, 0.02])
    np.testing.assert_array_equal(ds.horizon, [6, 8])
    for name in (
        "steady_altitude_error_m",
        "max_overshoot_m",
        "settling_time_s",
        "final_position_error_m",
        "max_tilt_deg",
        "solver_failures",
        "outcome",
        "mc_speed",
        "mc_start_offset",
    ):
        assert name in ds
    assert ds.mc_start_offset.dims[-1] == "axis"
    # every lane simulates the same duration, whatever its ts
    np.testing.assert_array_equal(ds.steps.sel(ts=0.01), 60)
    np.testing.assert_array_equal(ds.steps.sel(ts=0.02), 30)
    for key in ("config", "seed", "quadjax_version", "jax_version", "dtype", "device"):
        assert key in ds.attrs
    assert ds.attrs["dtype"] == "float64"
    xr.testing.assert_identical(qj.load_sweep(out), ds)


def test_a_dataset_written_over_is_refused_against_its_chunks(swept_small, tmp_path):
    """``load_sweep`` checks ``results.nc`` against the chunks it was assembled from: a dataset
    whose values a second writer replaced (the issue's 0.0 for every run) is one line naming the
    chunk and the metric, never loaded silently."""
    import shutil

    _, out = swept_small
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    ds = qj.load_sweep(copy)
    bad = ds.copy(deep=True)
    bad["max_tilt_deg"].values[...] = 0.0
    (copy / "results.nc").unlink()
    bad.to_netcdf(copy / "results.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match=r"does not match its chunk N\d+_K\d+_\d+\.npz "
                       r"\(max_tilt_deg differs\)") as e:
        qj.load_sweep(copy)
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_grid_points_equal_single_runs(swept):
    """Each run's metrics equal those of ``simulate`` of the same scenario alone."""
    ds, _ = swept
    checked = 0
    for ts in (0.01, 0.02):
        for rotor4 in (1.0, 0.0):
            for horizon in (6, 8):
                rho, sample = (8.6, 1) if horizon == 6 else (4.0, 0)
                run = ds.sel(ts=ts, rotor4=rotor4, rho=rho, horizon=horizon, sample=sample)
                sc = qj.scenario(
                    "landing_l1_ge",
                    ts=ts,
                    rotor4=rotor4,
                    rho=rho,
                    start_offset=tuple(run.mc_start_offset.values.tolist()),
                    speed=float(run.mc_speed),
                )
                steps = round(CONFIG["duration"] / ts)
                cfg = qj.SimConfig(steps=steps, horizon=horizon, init_iters=5)
                ref = qj.run_metrics(qj.simulate(sc, cfg), ts)
                assert set(ref) == set(qj.metrics.METRIC_NAMES)
                for k, v in ref.items():
                    np.testing.assert_allclose(
                        run[k].values, np.asarray(v), rtol=1e-9, atol=1e-12, err_msg=k
                    )
                checked += 1
    assert checked == 8
    # the broken rotor is a value, not a failed sweep
    assert np.all(ds.outcome.sel(rotor4=0.0) == STATUS.names.index("diverged"))
    assert np.all(ds.outcome.sel(rotor4=1.0) == STATUS.names.index("flying"))


@pytest.mark.slow
def test_draws_paired_and_reproducible(swept):
    ds, _ = swept
    config = sweeps.parse_config(CONFIG)
    # paired (default): every grid point sees the same draws of a sample
    speed = ds.mc_speed.values.reshape(-1, config.samples)
    np.testing.assert_array_equal(speed, np.broadcast_to(speed[:1], speed.shape))
    assert speed[0, 0] != speed[0, 1]
    assert np.all((speed >= 0.3) & (speed <= 1.0))
    # the draws depend on (seed, sample) only: a recomputation with another chunk size agrees
    again = sweeps.plan.monte_carlo_draws(sweeps.parse_config(dict(CONFIG, chunk=3)), np.float64)
    np.testing.assert_array_equal(again["speed"], ds.mc_speed.values.reshape(-1))
    # and they are jax.random's draws of the documented key
    key = jax.random.fold_in(
        jax.random.fold_in(jax.random.PRNGKey(3), 1), zlib.crc32(b"speed")
    )
    np.testing.assert_allclose(
        speed[0, 1], jax.random.uniform(key, (), jnp.float64, 0.3, 1.0), rtol=0
    )


#: the variables of ``swept``'s dataset as the single module ``quadjax/sweeps.py`` computed them
#: (sha256 of dtype, shape and bytes, 16 hex digits; jax 0.10.2, float64, on the 2-core Intel Xeon
#: of docs/performance.md), before it became the package
BEFORE_THE_PACKAGE = {
    "altitude_change_m": "15f1bcc9c68963eb",
    "axis": "5c1425336e1cd0f2",
    "diverging": "f7c6342af5096082",
    "error_growth": "e1ebc5b78715ee40",
    "event_time_s": "850e04719b5c7dc6",
    "final_position_error_m": "acc5e102c9f4f833",
    "horizon": "e0b45ba40d3c795a",
    "max_overshoot_m": "f7c6342af5096082",
    "max_tilt_deg": "b4f43c6f5bf88080",
    "mc_speed": "6949df1c4fffd2e3",
    "mc_start_offset": "f35889c8af5abae8",
    "outcome": "08277679bc8aa305",
    "rho": "31c892613d1b6c88",
    "rotor4": "34763f2cb2e1e30c",
    "sample": "e54cef6dddc97f4a",
    "settled": "f7c6342af5096082",
    "settling_time_s": "5c0c32d3c2b96215",
    "solver_failures": "b5e61b684088229d",
    "steady_altitude_error_m": "aa68b18e5868e849",
    "steps": "7d5ab6def304f9ab",
    "touchdown_speed_mps": "5c0c32d3c2b96215",
    "ts": "412ceb696677d286",
}


def _digest(a):
    a = np.ascontiguousarray(a)
    return hashlib.sha256(f"{a.dtype.str}{a.shape}".encode() + a.tobytes()).hexdigest()[:16]


@pytest.mark.slow
def test_dataset_is_the_one_of_the_single_module_to_the_bit(swept):
    """The package computes, chunks, stores and reloads the same bits as the module it replaced.
    The metrics are compared where they were recorded (the same jax and CPU); the draws, the
    step counts and the coordinates everywhere."""
    ds, out = swept
    assert ds.attrs["fingerprint"] == "f7337a230fec037a"
    assert sorted(ds.variables) == sorted(BEFORE_THE_PACKAGE)
    here = (jax.__version__, provenance()["cpu"])
    names = [k for k in BEFORE_THE_PACKAGE if k.startswith("mc_") or k in ds.coords or k == "steps"]
    if here == ("0.10.2", "Intel(R) Xeon(R) Processor"):
        names = list(BEFORE_THE_PACKAGE)
    for k in names:
        assert _digest(ds[k].values) == BEFORE_THE_PACKAGE[k], k
    reloaded = qj.load_sweep(out)
    for k in names:
        assert _digest(reloaded[k].values) == BEFORE_THE_PACKAGE[k], k


def test_draw_moments_and_unpaired():
    config = sweeps.parse_config(
        dict(
            scenario="landing_nmpc",
            samples=4000,
            paired=False,
            grid=dict(l1_cutoff=[5.0, 10.0]),
            monte_carlo=dict(
                start_offset={"normal": [0.1, 0.3], "axes": "xy"},
                mass_factor={"lognormal": [0.0, 0.1]},
                speed={"normal": [1.0, 0.05], "relative": True},
            ),
        )
    )
    d = sweeps.plan.monte_carlo_draws(config, np.float64)
    off = d["start_offset"]
    assert off.shape == (8000, 3)
    np.testing.assert_array_equal(off[:, 2], 0.0)  # axes = "xy"
    np.testing.assert_allclose(off[:, :2].mean(0), 0.1, atol=4 * 0.3 / np.sqrt(8000))
    np.testing.assert_allclose(off[:, :2].std(0), 0.3, rtol=0.05)
    np.testing.assert_allclose(np.log(d["mass_factor"]).std(), 0.1, rtol=0.05)
    # unpaired: the two grid points do not share draws
    assert not np.allclose(off[:4000], off[4000:])
    # relative: multiplies the scenario's own value (0.5 m/s)
    kw = sweeps.plan.resolve_runs(config, sweeps.run_table(config), d)
    np.testing.assert_allclose(kw[7]["speed"], 0.5 * d["speed"][7], rtol=1e-15)


def test_sensing_draws_vectors_per_component_counts_rounded_and_keep_the_assumed_delay():
    """A vector's absolute draw draws each component within its own bounds; a count (the delay)
    is rounded; a drawn plant delay never reaches a delay-aware controller, which keeps the
    delay it was configured with (the scenario's 50 ms), while the thesis' controller gets no
    assumption at all."""
    high = [0.002, 0.01, 0.005, 0.05]
    config = sweeps.parse_config(dict(
        scenario=["delay50_aware_l1_ge", "landing_l1_ge"], samples=400,
        monte_carlo=dict(noise_std={"uniform": [[0.0] * 4, high]},
                         measurement_delay={"uniform": [-0.5, 1.5]})))
    d = sweeps.plan.monte_carlo_draws(config, np.float64)
    noise = d["noise_std"]
    assert noise.shape == (800, 4)
    assert np.all(noise >= 0) and np.all(noise <= np.array(high))
    np.testing.assert_allclose(noise.mean(0), np.array(high) / 2, rtol=0.15)
    assert set(np.unique(d["measurement_delay"])) == {0.0, 1.0}
    kw = sweeps.plan.resolve_runs(config, sweeps.run_table(config), d)
    runs = sweeps.run_table(config)
    for k, (name, *_) in zip(kw, runs, strict=True):
        assert k["measurement_delay"] in (0.0, 1.0) and len(k["noise_std"]) == 4
        if name == "delay50_aware_l1_ge":
            assert k["assumed_delay"] == pytest.approx(0.05)
        else:
            assert "assumed_delay" not in k
    sc = qj.scenario("delay50_aware_l1_ge", **kw[0])
    assert float(sc.assumed_delay) == pytest.approx(0.05)
    assert float(sc.env.measurement_delay) == kw[0]["measurement_delay"]
    with pytest.raises(ValueError, match="lists of 4"):
        sweeps.parse_config(dict(scenario="landing_nmpc", samples=4,
                                 monte_carlo=dict(noise_std={"uniform": [[0.0] * 3, high]})))


def test_steady_window_with_traced_ts():
    """``run_metrics`` takes the last 2 s of each lane by its own ``ts`` (analytic mean)."""
    k = 400

    def traj(ts):
        t = jnp.arange(k + 1) * ts
        x = jnp.zeros((k + 1, 13)).at[:, 2].set(t).at[:, 3].set(1.0)
        zeros = jnp.zeros((k, 4))
        return Trajectory(
            t=t,
            x=x,
            p_ref=jnp.zeros((k + 1, 3)),
            u_nmpc=zeros,
            u_l1=zeros,
            u_applied=zeros,
            thrust=zeros,
            solver_result=jnp.zeros(k, jnp.int32),
            status=jnp.zeros(k + 1, jnp.int32),
            touchdown_speed=jnp.nan,
            event_time=jnp.nan,
        )

    tss = jnp.array([0.01, 0.02, 0.004])
    steady = jax.jit(lambda ts: qj.run_metrics(traj(ts), ts)["steady_altitude_error_m"])
    got = jax.jit(jax.vmap(steady))(tss)
    for ts, g in zip([0.01, 0.02, 0.004], got, strict=True):
        n = min(round(2.0 / ts), k + 1)
        t_window = np.arange(k + 1 - n, k + 1) * ts
        np.testing.assert_allclose(g, t_window.mean(), rtol=1e-12)
        np.testing.assert_allclose(steady(ts), g, rtol=1e-13)  # one lane alone

    # with a concrete (Python float) ts, outside any jit
    concrete = qj.run_metrics(traj(0.02), 0.02)["steady_altitude_error_m"]
    np.testing.assert_allclose(concrete, got[1], rtol=1e-13)


def _mutate(**changes):
    cfg = {k: (dict(v) if isinstance(v, dict) else v) for k, v in CONFIG.items()}
    for path, value in changes.items():
        keys = path.split("__")
        target = cfg
        for k in keys[:-1]:
            target = target[k]
        if value is None:
            target.pop(keys[-1])
        else:
            target[keys[-1]] = value
    return cfg


@pytest.mark.parametrize(
    "changes, error, match",
    [
        (dict(scenario="landing_on_mars"), ValueError, "landing_on_mars.*known: hover"),
        (dict(colour="red"), ValueError, "unknown key.*colour"),
        (dict(grid__massfactor=[1.0]), ValueError, "grid.massfactor.*known:.*mass_factor"),
        (dict(grid__ts=[]), ValueError, "grid.ts.*empty"),
        (dict(grid__ts=[0.01, 0.0]), ValueError, "grid.ts = 0.0.*> 0"),
        (dict(grid__ts=["fast"]), ValueError, "grid.ts"),
        (dict(grid__rho=[-1.0]), ValueError, "grid.rho = -1.0.*rho >= 0"),
        (dict(grid__l1_cutoff=[float("nan")]), ValueError, "grid.l1_cutoff.*finite"),
        (dict(grid__inertia=[1e-5]), ValueError, "grid.inertia.*vector"),
        (dict(horizon=[]), ValueError, "horizon.*empty"),
        (dict(horizon=2.5), TypeError, "horizon = 2.5.*integer"),
        (dict(samples=0), ValueError, "samples = 0.*>= 1"),
        (dict(samples="4"), TypeError, "samples"),
        (dict(duration=-1.0), ValueError, "duration = -1.0"),
        (dict(chunk=0), ValueError, "chunk = 0"),
        (dict(monte_carlo__speed={"normal": [0.5, -0.1]}), ValueError, "speed.normal.*std >= 0"),
        (dict(monte_carlo__speed={"uniform": [1.0, 0.3]}), ValueError, "low <= high"),
        (dict(monte_carlo__speed={"gamma": [1.0, 0.3]}), ValueError, "exactly one of"),
        (dict(monte_carlo__speed={"uniform": [1.0]}), ValueError, "two finite numbers"),
        (
            dict(monte_carlo__plant_rho={"uniform": [-3.0, -1.0]}),
            ValueError,
            "monte_carlo.plant_rho.*rho >= 0",
        ),
        (dict(monte_carlo__ts={"uniform": [0.01, 0.02]}), ValueError, "grid key"),
        (dict(monte_carlo__start_offset={"normal": [0, 1], "axes": "xw"}), ValueError, "axes"),
        (dict(chunk=10**7), ValueError, "estimated .* GB.*use chunk = "),
        (dict(prediction="psychic"), ValueError, "prediction = 'psychic'.*lag_aware"),
        (dict(prediction=["stock", "stock"]), ValueError, "prediction.*repeats"),
    ],
)
def test_bad_config_fails_before_compiling(changes, error, match, monkeypatch):
    def never(*a, **k):
        raise AssertionError("a chunk ran")

    monkeypatch.setattr(sweeps.run, "run_chunk", never)
    with pytest.raises(error, match=match):
        qj.sweep(_mutate(**changes), progress=False)


class _Bar:
    def set_description(self, text):
        pass


def _fake_chunks(monkeypatch, fail_at=None):
    """``build_chunk`` / ``run_chunk`` stand-ins that log what runs where; chunk 0's run waits
    until chunk 1 is built (so a loop that does not overlap them fails, after 10 s)."""
    events, second_built = [], threading.Event()

    def build(config, runs, kwargs, indices):
        events.append(("build", indices[0]))
        if indices[0] == 1:
            second_built.set()
        return indices

    def run(config, batch, key):
        events.append(("run", batch[0], jax.config.jax_enable_x64, threading.current_thread()))
        if batch[0] == 0 and not second_built.wait(10):
            raise AssertionError("chunk 1 was not built while chunk 0 computed")
        if batch[0] == fail_at:
            raise FloatingPointError("a chunk failed")
        return {"x": np.asarray(batch)}

    monkeypatch.setattr(sweeps.run, "build_chunk", build)
    monkeypatch.setattr(sweeps.run, "run_chunk", run)
    todo = [(j, (8, 60, "stock"), [j], None) for j in range(4)]
    return events, todo


def test_the_next_chunk_is_built_while_one_computes(monkeypatch):
    """The local sweep overlaps a chunk's host work with the computation before it, computes in
    another thread under the caller's precision (a thread-local setting) and keeps the chunks in
    order."""
    events, todo = _fake_chunks(monkeypatch)
    kept = []
    with jax.enable_x64(False):
        sweeps.run._local_chunks(None, None, None, todo, lambda it, r: kept.append((it[0], r)),
                                 set(), _Bar())
    assert [(j, r["x"].tolist()) for j, r in kept] == [(j, [j]) for j in range(4)]
    runs = [e for e in events if e[0] == "run"]
    assert [e[1] for e in runs] == [0, 1, 2, 3]
    assert all(e[2] is False for e in runs)  # float32, as the caller, where x64 is on globally
    assert all(e[3] is not threading.current_thread() for e in runs)


def test_a_failed_chunk_stops_the_local_sweep(monkeypatch):
    events, todo = _fake_chunks(monkeypatch, fail_at=1)
    kept = []
    with pytest.raises(FloatingPointError, match="a chunk failed"):
        sweeps.run._local_chunks(None, None, None, todo, lambda it, r: kept.append(it[0]), set(),
                                 _Bar())
    assert kept == [0]
    assert [e[1] for e in events if e[0] == "run"] == [0, 1]  # nothing started after it


def test_directory_of_another_sweep_is_refused(swept_small, tmp_path):
    _, out = swept_small
    other = dict(SMALL, seed=4)
    with pytest.raises(ValueError, match="different config.*seed.*force"):
        qj.sweep(other, out=out, progress=False)
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="holds files of no quadjax run"):
        qj.sweep(other, out=tmp_path, progress=False)
    with pytest.raises(ValueError, match="not finished"):
        (tmp_path / "x").mkdir()
        (tmp_path / "x" / "sweep.json").write_text('{"n_runs": 3}')
        qj.load_sweep(tmp_path / "x")


def test_a_damaged_chunk_is_set_aside_and_computed_again(swept_small, tmp_path, capsys):
    """A truncated chunk and one overwritten with garbage: the rerun names each, moves it to
    ``*.corrupt``, computes its runs again and ends with the uninterrupted run's dataset."""
    import shutil

    ds, out = swept_small
    copy = tmp_path / "sweep"
    shutil.copytree(out, copy)
    (copy / "results.nc").unlink()
    first, second = sorted((copy / "chunks").glob("*.npz"))[:2]
    first.write_bytes(first.read_bytes()[:200])
    second.write_bytes(b"not a chunk at all")
    capsys.readouterr()
    xr.testing.assert_identical(qj.sweep(SMALL, out=copy, progress=False), ds)
    err = capsys.readouterr().err
    for chunk in (first, second):
        assert f"{chunk} does not load" in err
        assert chunk.with_name(chunk.name + ".corrupt").is_file() and chunk.is_file()


def test_a_chunk_missing_a_metric_is_run_again(swept_small, tmp_path):
    """A chunk written before a metric existed is recomputed on resume, not mixed in."""
    import shutil

    ds, out = swept_small
    copy = tmp_path / "sweep"
    shutil.copytree(out, copy)
    (copy / "results.nc").unlink()
    chunk = sorted((copy / "chunks").glob("*.npz"))[0]
    with np.load(chunk) as f:
        old = {k: f[k] for k in f.files if k != "diverging"}
    np.savez(chunk, **old)
    xr.testing.assert_identical(qj.sweep(SMALL, out=copy, progress=False), ds)
    with np.load(chunk) as f:
        assert "diverging" in f.files


_KILL_TOML = """\
scenario = "landing_nmpc_ge"
duration = 1.5
horizon = 6
samples = 3
seed = 1
chunk = 2
init_iters = 5

[grid]
l1_cutoff = [5.0, 10.0, 20.0, 30.0]

[monte_carlo]
start_offset = { normal = [0.0, 0.2] }
"""


def _when_chunks(proc, out, n):
    """Wait (5 minutes at most) until the sweep process ``proc`` has written ``n`` chunks into
    ``out`` or ended; returns the chunks' folder."""
    chunks = out / "chunks"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if chunks.is_dir() and len(list(chunks.glob("N*.npz"))) >= n:
            break
        time.sleep(0.005)
    return chunks


@pytest.mark.slow  # ~50-70 s from a cold cache: docs/development.md, test tiers
def test_sigkill_then_resume_gives_the_uninterrupted_dataset(tmp_path):
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(_KILL_TOML)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "quadjax", "sweep", str(cfg), "--out", str(out), "--quiet"]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    chunks = _when_chunks(proc, out, 2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = len(list(chunks.glob("N*.npz")))
    assert 1 <= written < 6, f"the kill did not land part-way ({written} of 6 chunks)"
    assert not (out / "results.nc").exists()
    with pytest.raises(ValueError, match="not finished"):
        qj.load_sweep(out)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    resumed = qj.load_sweep(out)
    # the uninterrupted run, in this process
    import tomllib

    fresh = qj.sweep(tomllib.loads(_KILL_TOML), out=tmp_path / "fresh", progress=False)
    xr.testing.assert_identical(resumed, fresh)  # same draws, same bits
    # a rerun of a finished sweep computes nothing and returns the same dataset
    again = qj.sweep(tomllib.loads(_KILL_TOML), out=tmp_path / "fresh", progress=False)
    xr.testing.assert_identical(again, fresh)


@pytest.mark.slow  # a subprocess's cold compile; the default tier interrupts a sweep in-process
def test_ctrl_c_keeps_the_chunk_in_flight_and_exits_130(tmp_path):
    """SIGINT to a running ``quadjax sweep``: the chunk being computed is kept (said so), the
    command ends with one line and exit status 130, no traceback; the rerun resumes to the
    uninterrupted dataset (``test_sigkill_then_resume_gives_the_uninterrupted_dataset``)."""
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(_KILL_TOML)
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "quadjax", "sweep", str(cfg), "--out", str(out)]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    chunks = _when_chunks(proc, out, 1)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    written = len(list(chunks.glob("N*.npz")))
    if written == 6:
        pytest.skip("the sweep finished before the interrupt landed")
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "quadjax sweep: interrupted; what was written to" in err
    # the chunk in flight when the signal came is kept (none is in flight only in the instant
    # between keeping one and starting the next)
    if "keeping the chunk being computed" in err:
        assert written >= 2


def test_cli_sweep_reports_bad_config(tmp_path, capsys):
    from quadjax.cli import main

    cfg = tmp_path / "bad.toml"
    cfg.write_text('scenario = "landing_nmpc"\nsamples = -2\n')
    assert main(["sweep", str(cfg), "--out", str(tmp_path / "o")]) == 2
    assert "samples = -2" in capsys.readouterr().err
    assert main(["sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o")]) == 2


def test_example_config_parses():
    """The README's config parses as written."""
    path = pathlib.Path(__file__).resolve().parents[1] / "quadjax" / "examples" / "sweep_example.toml"
    config = sweeps.parse_config(path)
    assert config.n_runs == 2 * 2 * 3 * 2 * 2 * 2 * 4
    assert [d for d, _ in config.dims] == [
        "ts",
        "l1_cutoff",
        "l1_a",
        "mass_factor",
        "rho",
        "horizon",
        "sample",
    ]


def test_scenario_vehicle_overrides():
    sc = qj.scenario("landing_nmpc", rho=4.0, model_drag=0.0, plant_mass=0.03, mass_factor=2.0)
    np.testing.assert_array_equal(sc.model.rho, 4.0)
    np.testing.assert_array_equal(sc.plant.rho, 4.0)
    np.testing.assert_array_equal(sc.model.drag, 0.0)
    np.testing.assert_array_equal(sc.plant.drag, 4e-4)
    np.testing.assert_allclose(sc.plant.mass, 0.06, rtol=1e-15)
    np.testing.assert_array_equal(sc.model.mass, 0.027)
    with pytest.raises(ValueError, match="plant_rho = .*rho >= 0|rho.*violates"):
        qj.scenario("landing_nmpc", plant_rho=-1.0)
    with pytest.raises(ValueError, match="unknown override.*plant_colour.*known:"):
        qj.scenario("landing_nmpc", plant_colour=1.0)
    with pytest.raises(ValueError, match="start_offset"):
        qj.scenario("landing_nmpc", start_offset=(1.0, 2.0))
    np.testing.assert_allclose(
        qj.scenario("landing_nmpc", start_offset=(0.1, 0.0, -0.2)).x0[:3], [2.1, 0.0, 4.8]
    )


@pytest.mark.slow
def test_a_plant_unlike_the_model_changes_the_flight():
    """The plant's own parameters reach the simulation (not only its mass)."""
    cfg = TINY  # a point of the module's sweep (ts = 0.02, horizon 6): its single-run program
    nominal = qj.simulate(qj.scenario("landing_nmpc"), cfg)
    heavy_inertia = qj.simulate(qj.scenario("landing_nmpc", plant_inertia=(5e-5, 5e-5, 6e-5)), cfg)
    same = qj.simulate(qj.scenario("landing_nmpc", model_rho=1.0), cfg)  # the NMPC ignores rho
    np.testing.assert_array_equal(qj.scenario("landing_nmpc", model_rho=1.0).plant.rho, 8.6)
    assert not np.allclose(nominal.x[:, 10:], heavy_inertia.x[:, 10:])
    np.testing.assert_array_equal(nominal.x, same.x)


def test_weights_file_overrides_every_run(tmp_path):
    import json

    q = [float(i + 1) for i in range(13)]
    (tmp_path / "tuned.json").write_text(json.dumps({"weights": {"q_far": q, "l1_a": 2.0}}))
    config = sweeps.parse_config(dict(CONFIG, weights=str(tmp_path / "tuned.json")))
    kwargs = sweeps.plan.resolve_runs(config, sweeps.run_table(config), sweeps.plan.monte_carlo_draws(config, np.float64))
    assert all(kw["q_far"] == q and kw["l1_a"] == 2.0 for kw in kwargs)
    np.testing.assert_array_equal(qj.scenario("landing_l1_ge", **kwargs[0]).nmpc.q_far, q)
    assert config.fingerprint() != sweeps.parse_config(CONFIG).fingerprint()
    with pytest.raises(ValueError, match="weights.*l1_cutoff.*swept"):
        (tmp_path / "bad.json").write_text(json.dumps({"weights": {"l1_cutoff": 3.0}}))
        sweeps.parse_config(
            dict(CONFIG, weights=str(tmp_path / "bad.json"), grid=dict(l1_cutoff=[1.0]))
        )


MIXED_CONFIG = dict(
    scenario=["landing_l1_ge", "delay_aware_l1_ge", "landing_nmpc_ge"],
    duration=0.3,
    horizon=6,
    chunk=2,
    init_iters=5,
)


def _runs(config):
    config = sweeps.parse_config(config)
    runs = sweeps.run_table(config)
    draws = sweeps.plan.monte_carlo_draws(config, np.float64)
    return config, runs, sweeps.plan.resolve_runs(config, runs, draws)


def test_scenarios_of_another_kind_are_a_group_of_their_own():
    """A delay-aware scenario beside plain ones has another controller structure: its runs form a
    group of their own (before, the first chunk stacked a plain and a delay-aware scenario and the
    sweep failed there), and a sweep of one kind keeps its groups and chunk names."""
    config, runs, kwargs = _runs(MIXED_CONFIG)
    structures = sweeps.plan.run_structures(config, runs, kwargs)
    assert structures == [0, 1, 0]
    plan = sweeps.plan.group_runs(runs, config.chunk, structures)
    assert [(key, idx) for key, _, idx in plan] == [
        ((6, 30, "stock", 0), [0, 2]),
        ((6, 30, "stock", 1), [1]),
    ]
    names = [sweeps.store.chunk_name(key, c) for key, c, _ in plan]
    assert names == ["N6_K30_00000.npz", "N6_K30_s1_00000.npz"]
    for _, _, idx in plan:
        sweeps.run.build_chunk(config, runs, kwargs, idx)
    with pytest.raises(ValueError, match=r"run 1 \(delay_aware_l1_ge.*another structure"):
        sweeps.run.build_chunk(config, runs, kwargs, [0, 1])
    one = _runs(dict(MIXED_CONFIG, scenario=["landing_l1_ge", "landing_nmpc_ge"]))
    assert sweeps.plan.run_structures(*one) == [0, 0]


def test_a_resume_with_the_grid_keys_in_another_order_is_refused(tmp_path):
    """Swapping two grid keys keeps the fingerprint but reorders the dimensions and the runs: a
    resume refuses it (it resumed, each chunk's results landing on other grid points)."""
    grid = dict(l1_cutoff=[5.0, 15.0], l1_a=[1.0, 10.0])
    a = sweeps.parse_config(dict(scenario="landing_l1_ge", grid=grid))
    b = sweeps.parse_config(dict(scenario="landing_l1_ge", grid=dict(reversed(grid.items()))))
    assert a.fingerprint() == b.fingerprint()
    out, _ = sweeps.store.prepare_out(tmp_path / "s", a, False, "cpu")
    sweeps.store.prepare_out(out, a, False, "cpu")  # the same order resumes
    with pytest.raises(ValueError, match="grid keys in the order \\['l1_cutoff', 'l1_a'\\]"):
        sweeps.store.prepare_out(out, b, False, "cpu")


def test_resume_reads_only_the_metrics_the_code_has_and_warns_on_other_versions(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, runs=np.array([0, 1]), a=np.ones(2), retired=np.zeros(2))
    assert set(sweeps.store.load_chunk(path, [0, 1], ("a",))) == {"a"}
    config = sweeps.parse_config(dict(scenario="landing_l1_ge"))
    out, _ = sweeps.store.prepare_out(tmp_path / "s", config, False, "cpu")
    manifest = json.loads((out / "sweep.json").read_text())
    (out / "sweep.json").write_text(json.dumps(dict(manifest, jax_version="0.0.1")))
    with pytest.warns(UserWarning, match="other versions \\(jax 0.0.1 ->"):
        sweeps.store.prepare_out(out, config, False, "cpu")


def test_force_spares_the_sweeps_weights_file(tmp_path):
    from quadjax import rundir

    out = tmp_path / "out"
    out.mkdir()
    (out / "tuned.json").write_text("{}")
    cfg = tmp_path / "s.toml"
    cfg.write_text(f'scenario = "landing_l1_ge"\nweights = "{out / "tuned.json"}"\n')
    inputs = sweeps.config.sweep_inputs(str(cfg))
    assert [str(p) for p in inputs] == [str(cfg), str(out / "tuned.json")]
    with pytest.raises(ValueError, match="an input of this command"):
        rundir.check(out, "sweep", {}, force=True, inputs=inputs)


def test_a_delay_not_shorter_than_its_run_is_refused_at_validation():
    """A delayed scenario in a run too short for its delay fails before anything runs, naming the
    run (it failed when its chunk was computed)."""
    with pytest.raises(ValueError, match=r"run 1 \(delay50_aware_l1_ge.*measurement_delay = 5.*4 steps"):
        sweeps.sweep(dict(MIXED_CONFIG, scenario=["landing_l1_ge", "delay50_aware_l1_ge"],
                          duration=0.04), None, progress=False)


@pytest.mark.parametrize("error", [ValueError("run 1 is bad"), KeyboardInterrupt()])
def test_the_chunk_in_flight_is_kept_when_the_next_fails_or_is_interrupted(monkeypatch, error):
    """Building the next chunk fails (an invalid run) or the user interrupts: the chunk being
    computed meanwhile is still written, so a rerun resumes after it."""
    from tqdm import tqdm

    config, runs, kwargs = _runs(dict(MIXED_CONFIG, scenario="landing_l1_ge", chunk=1,
                                      grid=dict(rho=[4.0, 6.0, 8.0])))
    plan = sweeps.plan.group_runs(runs, config.chunk)
    todo = [(j, key, idx, None) for j, (key, _, idx) in enumerate(plan)]
    built = []

    def build(config, runs, kwargs, indices):
        if built:
            raise error
        built.append(indices)
        return np.asarray(indices, float)

    monkeypatch.setattr(sweeps.run, "build_chunk", build)
    monkeypatch.setattr(sweeps.run, "run_chunk", lambda config, batch, key: {"m": batch})
    kept = []
    with pytest.raises(type(error)):
        sweeps.run._local_chunks(config, runs, kwargs, todo,
                                 lambda item, res: kept.append((item[0], res["m"].tolist())),
                                 set(), tqdm(disable=True))
    assert kept == [(0, [0.0])]


PREDICTION_CONFIG = dict(
    scenario="landing_l1_ge",
    duration=0.3,
    horizon=6,
    chunk=2,
    init_iters=5,
    prediction=["stock", "lag_aware"],
    grid=dict(motor_time_constant=[0.0, 0.05]),
)


def test_prediction_is_a_dimension_and_a_group():
    """A ``prediction`` list is a dimension after the grid's; its values group the runs (a model
    structure compiles apart) and reach ``scenario()`` as its keywords."""
    config = sweeps.parse_config(PREDICTION_CONFIG)
    assert [d for d, _ in config.dims] == ["motor_time_constant", "prediction", "horizon", "sample"]
    runs = sweeps.run_table(config)
    keys = {key for key, _, _ in sweeps.plan.group_runs(runs, config.chunk)}
    assert keys == {(6, 30, "stock", 0), (6, 30, "lag_aware", 0)}
    lanes = [sweeps.config.run_scenario(name, point) for name, point, _, _ in runs]
    models = [type(sc.nmpc.prediction_model).__name__ for sc in lanes]
    assert models == ["QuadrotorModel", "MotorLagModel"] * 2
    # a sweep without the key keeps the fingerprint it had before the key existed
    plain = sweeps.parse_config(dict(scenario="landing_l1_ge"))
    assert "prediction" not in plain.to_dict()
    single = sweeps.parse_config(dict(scenario="landing_l1_ge", prediction="lag_aware"))
    assert [d for d, _ in single.dims] == ["horizon", "sample"]
    assert sweeps.run_table(single)[0][1] == {"prediction": "lag_aware"}


@pytest.mark.slow
def test_prediction_models_share_one_sweep(tmp_path):
    """Controllers with different model structures (13 and 17 states) in one dataset, each point
    equal to its run alone, and it reloads."""
    ds = qj.sweep(PREDICTION_CONFIG, out=tmp_path / "p", progress=False)
    assert list(ds.prediction.values) == ["stock", "lag_aware"]
    cfg = qj.SimConfig(steps=30, horizon=6, init_iters=5)
    for tau in (0.0, 0.05):
        for pred in ("stock", "lag_aware"):
            sc = qj.scenario(
                "landing_l1_ge", motor_time_constant=tau, lag_aware=pred == "lag_aware"
            )
            ref = qj.run_metrics(qj.simulate(sc, cfg), 0.01)
            got = ds.sel(motor_time_constant=tau, prediction=pred, horizon=6, sample=0)
            np.testing.assert_allclose(
                got.final_position_error_m, ref["final_position_error_m"], rtol=1e-9
            )
    lag = ds.sel(motor_time_constant=0.05, horizon=6, sample=0).final_position_error_m
    assert float(lag.sel(prediction="stock")) != float(lag.sel(prediction="lag_aware"))
    back = qj.load_sweep(tmp_path / "p")
    assert list(back.prediction.values) == ["stock", "lag_aware"]


def test_q_scale_scales_both_weight_sets():
    base = qj.scenario("landing_nmpc")
    sc = qj.scenario("landing_nmpc", q_scale=3.0)
    np.testing.assert_array_equal(sc.nmpc.q_far, 3.0 * np.asarray(qj.nmpc.TABLE_5_2_Q_FAR))
    np.testing.assert_array_equal(sc.nmpc.q_close, 3.0 * np.asarray(base.nmpc.q_close))
    np.testing.assert_array_equal(sc.nmpc.r, base.nmpc.r)
    with pytest.raises(ValueError, match="q_scale = 0.0 violates the rule: q_scale > 0"):
        qj.scenario("landing_nmpc", q_scale=0.0)


@pytest.mark.parametrize(
    "path", sorted([*(pathlib.Path(__file__).resolve().parents[1] / "experiments").glob("*.toml"),
                    *(pathlib.Path(__file__).resolve().parents[1] / "quadjax" / "examples").glob("*.toml")]),
    ids=lambda p: p.name,
)
def test_every_shipped_config_parses_as_a_sweep_or_a_tune(path):
    """The experiments are configs of the tools: each TOML file is a valid sweep or tune config
    (a tune config has a [train] table), checked without running it."""
    import tomllib

    from quadjax.tuning import parse_tune_config

    table = tomllib.loads(path.read_text())
    if "train" in table:
        assert parse_tune_config(path).iterations >= 1
    else:
        config = sweeps.parse_config(path)
        assert config.n_runs >= 1 and sweeps.estimate_seconds(config) > 0
