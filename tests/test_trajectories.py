"""Trajectory files: what ``quadjax reproduce`` plotted comes back to the bit, and redraws."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import quadjax as qj
import quadjax.closed_loop
from quadjax.plots import write_figures


def _hand_built(k=5, lanes=2, dtype=jnp.float64, ugv=False):
    """A batch of hand-built trajectories (no closed loop): distinct values in every field."""
    key = jax.random.PRNGKey(0)
    shapes = dict(
        t=(k + 1,),
        x=(k + 1, 13),
        p_ref=(k + 1, 3),
        u_nmpc=(k, 4),
        u_l1=(k, 4),
        u_applied=(k, 4),
        thrust=(k, 4),
        touchdown_speed=(),
        event_time=(),
        x_measured=(k, 13),
    )
    if ugv:
        shapes.update(ugv=(k + 1, 4), u_ugv=(k, 2))
    fields = {}
    for i, (name, shape) in enumerate(shapes.items()):
        fields[name] = jax.random.normal(jax.random.fold_in(key, i), (lanes, *shape), dtype)
    fields["event_time"] = fields["event_time"].at[0].set(jnp.nan)
    fields["solver_result"] = jnp.arange(lanes * k, dtype=jnp.int32).reshape(lanes, k) % 3
    fields["status"] = jnp.zeros((lanes, k + 1), jnp.int32).at[:, -1].set(1)
    return qj.Trajectory(**fields)


def _assert_run_equal(loaded, batch, i):
    for f in dataclasses.fields(qj.Trajectory):
        a, b = getattr(loaded, f.name), getattr(batch, f.name)
        if b is None:
            assert a is None, f.name
            continue
        b = np.asarray(b[i])
        assert a.dtype == b.dtype and a.shape == b.shape, f.name
        np.testing.assert_array_equal(a, b, err_msg=f.name)  # NaN equal to NaN


# float32 with the UGV's fields compiles its own loop: the slow tier's
@pytest.mark.parametrize("dtype, ugv", [(jnp.float64, False),
                                        pytest.param(jnp.float32, True, marks=pytest.mark.slow)])
def test_round_trip_is_bitwise(tmp_path, dtype, ugv):
    batch = _hand_built(dtype=dtype, ugv=ugv)
    path = qj.save_trajectories(tmp_path / "t.npz", ["b_run", "a_run"], batch)
    runs = qj.load_trajectories(path)
    assert list(runs) == ["b_run", "a_run"]  # the order they ran, not sorted
    for i, n in enumerate(runs):
        _assert_run_equal(runs[n], batch, i)
    assert not [p for p in tmp_path.iterdir() if p.name != "t.npz"]  # no temporary file left


def test_a_touchdown_record_round_trips_and_an_older_file_still_loads(tmp_path):
    """A touchdown run's record is stored field by field and comes back to the bit; a file
    written before a field existed (here ``liftoff``) loads with that field NaN."""
    from quadjax import touchdown as td

    rec = jax.tree.map(lambda a: jnp.stack([a, a]), td.touch_init(jnp.float64, True))
    rec = dataclasses.replace(rec, peak_force=jnp.asarray([0.5, 0.25]))
    batch = dataclasses.replace(_hand_built(), touch=rec)
    path = qj.save_trajectories(tmp_path / "t.npz", ["a", "b"], batch)
    runs = qj.load_trajectories(path)
    for i, n in enumerate(("a", "b")):
        for f in dataclasses.fields(td.TouchRecord):
            np.testing.assert_array_equal(getattr(runs[n].touch, f.name),
                                          np.asarray(getattr(rec, f.name))[i], err_msg=f.name)
    with np.load(path) as data:
        older = {k: data[k] for k in data.files if not k.endswith("touch.liftoff")}
    np.savez(tmp_path / "old.npz", **older)
    old = qj.load_trajectories(tmp_path / "old.npz")
    assert np.isnan(old["a"].touch.liftoff) and old["b"].touch.peak_force == 0.25


def test_bad_names_and_files_are_value_errors(tmp_path):
    batch = _hand_built()
    for names, rule in (
        (["a", "a"], "each name once"),
        (["a", "b/c"], "without '/'"),
        (["a"], "one lane per name"),
    ):
        with pytest.raises(ValueError, match=rule):
            qj.save_trajectories(tmp_path / "t.npz", names, batch)
    with pytest.raises(ValueError, match="no trajectory file"):
        qj.load_trajectories(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="has no 'names'"):
        qj.load_trajectories(tmp_path / "other.npz")
    np.savez(tmp_path / "partial.npz", names=np.asarray(["a"]), **{"a/t": np.zeros(3)})
    with pytest.raises(ValueError, match="lacks the field"):
        qj.load_trajectories(tmp_path / "partial.npz")
    (tmp_path / "text.npz").write_text("not an archive")
    with pytest.raises(ValueError, match="is not a trajectory file"):
        qj.load_trajectories(tmp_path / "text.npz")


@pytest.mark.slow  # ~30 s: a reproduce run of its own; the round trips stay in the default tier
def test_reproduce_writes_what_it_plotted_and_the_figures_redraw(tmp_path, monkeypatch):
    from quadjax.cli import main

    computed = []
    simulate_batch = quadjax.closed_loop.simulate_batch

    def recording(*args, **kwargs):  # the batch the command computed, as it computed it
        computed.append(simulate_batch(*args, **kwargs))
        return computed[-1]

    monkeypatch.setattr(quadjax.closed_loop, "simulate_batch", recording)
    out = tmp_path / "out"
    names = ["landing_nmpc", "landing_l1_ge"]
    argv = [
        "reproduce",
        "--out",
        str(out),
        "--scenarios",
        ",".join(names),
        "--duration",
        "0.3",
        "--horizon",
        "10",
        "--samples",
        "0",
        "--quiet",
    ]
    assert main(argv) == 0
    assert len(computed) == 1
    runs = qj.load_trajectories(out / "trajectories.npz")
    assert list(runs) == names
    for i, n in enumerate(names):
        _assert_run_equal(runs[n], computed[0], i)
    assert runs["landing_nmpc"].ugv is None and runs["landing_nmpc"].t.shape == (31,)
    drawn = sorted(p.name for p in out.glob("*.png"))
    redrawn = write_figures(list(runs), runs, tmp_path / "redrawn")
    assert sorted(p.rsplit("/", 1)[-1] for p in redrawn) == drawn
    assert drawn == ["fig_5_3_landing_nmpc.png", "fig_5_5_ground_effect.png"]
    for name in drawn:  # the same pixels (and bytes) as the figures the run drew
        assert (tmp_path / "redrawn" / name).read_bytes() == (out / name).read_bytes(), name


@pytest.mark.slow  # two more compiles: the fault batch and the 17-state joint NMPC
def test_faults_and_cooperative_write_their_trajectories(tmp_path, monkeypatch):
    from quadjax import cli
    from quadjax.cli import main

    computed = []
    simulate_batch = quadjax.closed_loop.simulate_batch
    simulate_groups = cli.common.simulate_groups
    inside_groups = []

    def recording(*args, **kwargs):
        out = simulate_batch(*args, **kwargs)
        if not inside_groups:  # a batch of the fault scenarios is recorded stitched, below
            computed.append(out)
        return out

    def recording_groups(*args, **kwargs):  # the fault scenarios, one batch per controller
        inside_groups.append(True)
        try:
            out = simulate_groups(*args, **kwargs)
        finally:
            inside_groups.pop()
        computed.append(out)
        return out

    monkeypatch.setattr(quadjax.closed_loop, "simulate_batch", recording)
    monkeypatch.setattr(cli.common, "simulate_groups", recording_groups)
    out = tmp_path / "out"
    argv = [
        "reproduce",
        "--out",
        str(out),
        "--scenarios",
        "hover,landing_l1_ge",
        "--duration",
        "0.3",
        "--horizon",
        "10",
        "--samples",
        "0",
        "--quiet",
        "--faults",
        "--cooperative",
    ]
    assert main(argv) == 0
    assert len(computed) == 3  # chapter 5, the faults, the cooperative landings (in that order)
    files = [
        ("trajectories.npz", ["hover", "landing_l1_ge"]),
        ("faults_trajectories.npz", list(qj.FAULT_SCENARIOS)),
        ("cooperative_trajectories.npz", ["landing_l1_ge"]),
    ]  # the hover has no UGV
    for (fname, names), batch in zip(files, computed, strict=True):
        runs = qj.load_trajectories(out / fname)
        assert list(runs) == names, fname
        for i, n in enumerate(names):
            _assert_run_equal(runs[n], batch, i)
    coop = qj.load_trajectories(out / "cooperative_trajectories.npz")["landing_l1_ge"]
    assert coop.ugv.shape == (31, 4) and coop.u_ugv.shape == (30, 2)
