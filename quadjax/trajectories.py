"""Trajectory files: the closed-loop runs a command computed, written so that they can be reloaded.

``quadjax reproduce --out DIR`` writes ``DIR/trajectories.npz`` (and, with ``--faults`` /
``--cooperative``, ``faults_trajectories.npz`` / ``cooperative_trajectories.npz``); a figure is
redrawn from one without simulating again::

    runs = quadjax.load_trajectories("DIR/trajectories.npz")
    quadjax.plots.write_figures(list(runs), runs, "DIR/redrawn")

The file is a plain NumPy ``.npz`` (no pickled objects): ``names`` (the scenario names, in the
order they ran) and, for each name and each field of its ``Trajectory`` that is not ``None``, the
array ``"<name>/<field>"`` at the dtype the run used (float64, or float32 with ``--float32``).
"""

from __future__ import annotations

import dataclasses
import os
import tempfile

import jax
import numpy as np

from .closed_loop import Trajectory
from .touchdown import TouchRecord

__all__ = ["load_trajectories", "save_trajectories"]

#: the fields of ``Trajectory`` in the order it declares them
FIELDS = tuple(f.name for f in dataclasses.fields(Trajectory))
#: the fields every stored run has (the others are ``None`` in some runs: hand-built ones, runs
#: without a UGV)
REQUIRED = tuple(f.name for f in dataclasses.fields(Trajectory) if f.default is dataclasses.MISSING)


def save_trajectories(path, names, trajs: Trajectory) -> str:
    """Write the runs ``trajs`` (one ``Trajectory`` batched over its leading axis, lane ``i`` the
    run of ``names[i]``, as ``simulate_batch`` returns it) to the ``.npz`` file ``path``; returns
    ``path``.

    Through a temporary file in the same directory and ``os.replace``: an interrupted write never
    leaves a truncated file. Raises ``ValueError`` if a name repeats, contains ``/`` or the batch
    does not have ``len(names)`` lanes.
    """
    names = [str(n) for n in names]
    if len(set(names)) != len(names):
        raise ValueError(f"names = {names!r} violates the rule: each name once")
    bad = [n for n in names if "/" in n or not n]
    if bad:
        raise ValueError(f"names {bad!r} violate the rule: non-empty and without '/'")
    arrays = {"names": np.asarray(names, dtype=np.str_)}
    for field, value in _flat_fields(trajs):
        value = np.asarray(jax.device_get(value))
        if value.ndim == 0 or value.shape[0] != len(names):
            raise ValueError(
                f"Trajectory.{field} has shape {value.shape} which violates the rule: a leading "
                f"axis of one lane per name ({len(names)})"
            )
        for i, n in enumerate(names):
            arrays[f"{n}/{field}"] = value[i]
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=".trajectories-", suffix=".npz", dir=directory)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return path


def load_trajectories(path) -> dict[str, Trajectory]:
    """The runs of a file ``save_trajectories`` (or ``quadjax reproduce``) wrote, as
    ``{name: Trajectory}`` in the order they ran; each ``Trajectory`` is one run (no batch axis),
    its fields NumPy arrays equal to the bit to those computed (``None`` where the run had none).

    Raises ``ValueError`` naming the path if it is no such file (a missing file, one without
    ``names``, or a run without one of the fields every ``Trajectory`` has).
    """
    try:
        data = np.load(path, allow_pickle=False)
    except (FileNotFoundError, IsADirectoryError):
        raise ValueError(f"no trajectory file {os.fspath(path)!r}") from None
    except (OSError, ValueError) as e:  # not an npz, or one holding pickled objects
        raise ValueError(f"{os.fspath(path)!r} is not a trajectory file: {e}") from None
    with data:
        if "names" not in data.files:
            raise ValueError(f"{os.fspath(path)!r} is not a trajectory file: it has no 'names'")
        runs = {}
        for n in data["names"].tolist():
            missing = [f for f in REQUIRED if f"{n}/{f}" not in data.files]
            if missing:
                raise ValueError(
                    f"{os.fspath(path)!r}: the run {n!r} lacks the field(s) {missing} that every "
                    "Trajectory has"
                )
            fields = {f: data[f"{n}/{f}"] for f in FIELDS if f"{n}/{f}" in data.files}
            touch = [f for f in TOUCH_FIELDS if f"{n}/touch.{f}" in data.files]
            if touch:  # a field the file predates is NaN (never happened)
                fields["touch"] = TouchRecord(**{
                    f: data[f"{n}/touch.{f}"] if f in touch else np.asarray(np.nan)
                    for f in TOUCH_FIELDS})
            runs[n] = Trajectory(**fields)
    return runs


#: a touchdown run's record (``Trajectory.touch``) is stored field by field, ``name/touch.<field>``
TOUCH_FIELDS = tuple(f.name for f in dataclasses.fields(TouchRecord))


def _flat_fields(trajs: Trajectory):
    """``(key, array)`` of every stored field of ``trajs``: the arrays, and the touchdown
    record's fields as ``touch.<field>``."""
    for field in FIELDS:
        value = getattr(trajs, field)
        if value is None:
            continue
        if field == "touch":
            for f in TOUCH_FIELDS:
                yield f"touch.{f}", getattr(value, f)
            continue
        yield field, value
