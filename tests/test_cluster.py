"""Sweeps on a Dask cluster: the local sweep's dataset, a worker killed mid-chunk, resume across.

Oracles: the local sweep of the same config in this process (the same dataset, attributes included,
and the same chunk files and manifest); the chunks a resume writes against those its directory
lacked; a worker process killed with SIGKILL while it computes a chunk against the undisturbed run.
The cluster is a ``distributed.LocalCluster`` of 2 worker processes, one thread each; the default
tier runs the equality, resume and command-line tests (~60 s on the 2-core CPU with a warm
compilation cache), ``-m slow`` adds the SIGKILL and ``--workers`` runs.
"""

import collections
import json
import os
import re
import shutil
import signal
import socket
import threading
import time

import jax
import numpy as np
import pytest
import xarray as xr

import quadjax as qj
from quadjax import sweeps

distributed = pytest.importorskip("distributed")

# 9 runs in chunks of 2: 5 chunks of one compiled shape, the last one padded
CONFIG = dict(
    scenario="landing_l1_ge",
    duration=0.3,
    horizon=10,
    samples=3,
    seed=2,
    chunk=2,
    init_iters=5,
    grid=dict(l1_cutoff=[5.0, 10.0, 20.0]),
    monte_carlo=dict(start_offset={"normal": [0.0, 0.2]}, speed={"uniform": [0.3, 1.0]}),
)
_TOML = """\
scenario = "landing_l1_ge"
duration = 0.3
horizon = 10
samples = 3
seed = 2
chunk = 2
init_iters = 5

[grid]
l1_cutoff = [5.0, 10.0, 20.0]

[monte_carlo]
start_offset = { normal = [0.0, 0.2] }
speed = { uniform = [0.3, 1.0] }
"""
_CACHE_ENV = (
    "JAX_COMPILATION_CACHE_DIR",
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
    "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES",
)


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    out = tmp_path_factory.mktemp("local")
    return qj.sweep(CONFIG, out=out, progress=False), out


@pytest.fixture(scope="module")
def client():
    # the workers start without this process's compilation cache in their environment: they can
    # only have it from the tasks (sweeps.compile_cache_options)
    with pytest.MonkeyPatch.context() as mp:
        for name in _CACHE_ENV:
            mp.delenv(name, raising=False)
        cluster = distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture
def writes(monkeypatch):
    """The chunk files this process writes, counted (the client writes every chunk)."""
    counts = collections.Counter()
    save = sweeps.store.atomic_save

    def counting(path, arrays):
        counts[path.name] += 1
        save(path, arrays)

    monkeypatch.setattr(sweeps.store, "atomic_save", counting)
    return counts


def _chunk_names():
    config = sweeps.parse_config(CONFIG)
    plan = sweeps.plan.group_runs(sweeps.run_table(config), config.chunk)
    return [sweeps.store.chunk_name(key, c) for key, c, _ in plan]


def _assert_same_chunks(a, b):
    names = sorted(p.name for p in (a / "chunks").glob("*.npz"))
    assert names == sorted(p.name for p in (b / "chunks").glob("*.npz")) == sorted(_chunk_names())
    for name in names:
        with np.load(a / "chunks" / name) as fa, np.load(b / "chunks" / name) as fb:
            assert sorted(fa.files) == sorted(fb.files)
            for k in fa.files:
                np.testing.assert_array_equal(fa[k], fb[k], err_msg=f"{name}: {k}")


@pytest.mark.slow  # ~60 s: the default tier resumes a cluster run locally (the same chunks)
def test_cluster_sweep_is_the_local_sweep(local, client, writes, tmp_path):
    """The same dataset to the bit, attributes included (the workers' devices are this machine's
    CPU, so even ``device`` agrees), the same chunk files and manifest; each chunk written once."""
    ds_local, out_local = local
    out = tmp_path / "cluster"
    ds = qj.sweep(CONFIG, out=out, client=client, progress=False)
    xr.testing.assert_identical(ds, ds_local)
    xr.testing.assert_identical(qj.load_sweep(out), ds_local)
    _assert_same_chunks(out, out_local)
    assert json.loads((out / "sweep.json").read_text()) == json.loads(
        (out_local / "sweep.json").read_text()
    )
    assert writes == {name: 1 for name in _chunk_names()}
    # the tasks set the workers' dtype and compilation cache to this process's
    assert set(client.run(lambda: jax.config.jax_enable_x64).values()) == {True}
    caches = client.run(lambda: jax.config.jax_compilation_cache_dir)
    assert set(caches.values()) == {jax.config.jax_compilation_cache_dir}


@pytest.mark.slow  # ~30 s: two fresh workers trace the closed loop again
def test_a_worker_killed_mid_chunk_costs_its_chunk(local, client, writes, tmp_path):
    """SIGKILL of a worker process while it computes a chunk: the chunk runs again elsewhere, the
    dataset is the undisturbed one, and every chunk is written once."""
    ds_local, _ = local
    client.restart()  # fresh workers: every first chunk traces the closed loop (seconds)
    out = tmp_path / "killed"
    result, errors = {}, []

    def run():
        try:
            result["ds"] = qj.sweep(CONFIG, out=out, client=client, progress=False)
        except BaseException as e:  # noqa: B036 (reported by the test below)
            errors.append(e)

    thread = threading.Thread(target=run)
    thread.start()
    victim = key = None
    deadline = time.monotonic() + 300
    while victim is None and time.monotonic() < deadline and thread.is_alive():
        for worker, keys in client.processing().items():
            mine = [k for k in keys if str(k).startswith("quadjax-chunk-")]
            if mine:
                victim, key = worker, mine[0]
                break
        else:
            time.sleep(0.01)
    assert victim is not None, "no chunk was seen on a worker"
    pid = client.run(os.getpid, workers=[victim])[victim]
    name = _chunk_names()[int(str(key).rsplit("-", 1)[1])]
    os.kill(pid, signal.SIGKILL)
    assert not (out / "chunks" / name).exists(), "the chunk was done before the kill"
    thread.join(600)
    assert not thread.is_alive() and not errors, errors
    xr.testing.assert_identical(result["ds"], ds_local)
    assert writes == {n: 1 for n in _chunk_names()}
    client.wait_for_workers(2, timeout=120)  # the nanny started a new process
    assert pid not in client.run(os.getpid).values()


@pytest.mark.slow  # the cluster fixtures (~50 s) and two cluster sweeps: the extra [cluster]
def test_resume_a_cluster_run_locally_and_the_reverse(local, client, writes, tmp_path):
    """A directory of either kind missing chunks (an interrupted run) is finished by the other,
    which computes only the missing chunks; both give the local sweep's dataset."""
    ds_local, out_local = local
    missing = _chunk_names()[1::2]

    def interrupted(src, dst):
        shutil.copytree(src, dst)
        (dst / "results.nc").unlink()
        for name in missing:
            (dst / "chunks" / name).unlink()
        return dst

    # a cluster run, finished here
    qj.sweep(CONFIG, out=tmp_path / "cluster", client=client, progress=False)
    writes.clear()
    out = interrupted(tmp_path / "cluster", tmp_path / "cluster_then_local")
    xr.testing.assert_identical(qj.sweep(CONFIG, out=out, progress=False), ds_local)
    assert writes == {n: 1 for n in missing}
    _assert_same_chunks(out, out_local)
    # a local run, finished on the cluster
    writes.clear()
    out = interrupted(out_local, tmp_path / "local_then_cluster")
    ds = qj.sweep(CONFIG, out=out, client=client, progress=False)
    xr.testing.assert_identical(ds, ds_local)
    assert writes == {n: 1 for n in missing}
    _assert_same_chunks(out, out_local)


@pytest.mark.slow
def test_cli_sweep_on_a_cluster(local, client, tmp_path):
    """``quadjax sweep --cluster ADDRESS`` writes the local sweep's dataset."""
    from quadjax.cli import main

    ds_local, _ = local
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(_TOML)
    out = tmp_path / "cli"
    address = client.scheduler.address
    assert main(["sweep", str(cfg), "--out", str(out), "--cluster", address, "--quiet"]) == 0
    xr.testing.assert_identical(qj.load_sweep(out), ds_local)
    assert len(client.nthreads()) == 2  # the command's own client left the cluster as it was


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    "options, match",
    [
        (["--workers", "0"], r"--workers = 0 violates the rule: an integer >= 1"),
        (["--workers", "999"], r"--workers = 999 violates the rule: at most the \d+ core"),
        (["--workers", "1", "--cluster", "tcp://127.0.0.1:8786"], r"not allowed with"),
        (["--workers", "1", "--devices", "0"], r"--devices = 0 applies to a sweep in this"),
        (["--cluster", "localhost"], r"--cluster = 'localhost' is not a scheduler address"),
        (["--cluster", "carrier-pigeon://x"], r"--cluster = .*unknown address scheme"),
        (["--cluster", "tcp://127.0.0.1:PORT"], r"--cluster = .*: no Dask scheduler answered"),
    ],
)
def test_cli_bad_cluster_options_fail_before_anything_runs(options, match, tmp_path, capsys,
                                                           monkeypatch):
    from quadjax import cli

    def never(*a, **k):
        raise AssertionError("a sweep ran")

    monkeypatch.setattr(sweeps, "sweep", never)
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(_TOML)
    options = [o.replace("PORT", str(_free_port())) for o in options]
    out = tmp_path / "o"
    assert cli.main(["sweep", str(cfg), "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 or "usage:" in err, err
    assert re.search(match, err), err
    assert not out.exists()


@pytest.mark.slow
def test_cli_sweep_on_local_workers(local, tmp_path):
    """``quadjax sweep --workers 2`` starts its own local cluster and writes the same dataset."""
    from quadjax.cli import main

    ds_local, _ = local
    cfg = tmp_path / "sweep.toml"
    cfg.write_text(_TOML)
    out = tmp_path / "workers"
    assert main(["sweep", str(cfg), "--out", str(out), "--workers", "2", "--quiet"]) == 0
    xr.testing.assert_identical(qj.load_sweep(out), ds_local)


# -------------------------------------------------------------------------------------------------
# tuning on the cluster: one task per training run and iteration
_TUNE = dict(
    parameters=["q_far"], iterations=2, horizon=8, duration=0.2, init_iters=3,
    learning_rate=0.05, train=dict(scenario="landing_l1_ge", speed=[0.4, 0.7]),
    heldout=dict(scenario="landing_l1_ge", speed=0.55),
)


@pytest.mark.slow  # ~4 min on the 2-core CPU: the closed loop's gradient compiles here and on each worker
def test_cluster_tuning_is_the_local_tuning_to_round_off(client):
    """Every iteration's training and held-out objective, and the tuned weights, of a tuning whose
    gradients are tasks (one per run) equal the local vmapped tuning's to 1e-10 relative: the
    runs are the same, only the batch they are computed in differs (a lane of a batch of two
    against a batch of one, which differ in the last bits)."""
    from quadjax import tuning

    here = tuning.tune(_TUNE, progress=False)
    there = tuning.tune(_TUNE, progress=False, client=client)
    for a, b in zip(here.history, there.history, strict=True):
        np.testing.assert_allclose(b["train"], a["train"], rtol=1e-10)
        np.testing.assert_allclose(b["heldout"], a["heldout"], rtol=1e-10)
        np.testing.assert_allclose(b["grad_norm"], a["grad_norm"], rtol=1e-8)
    np.testing.assert_allclose(there.params["q_far"], here.params["q_far"], rtol=1e-9)
    # and the tuning moved: the test could fail
    assert here.history[-1]["train"] != here.history[0]["train"]
