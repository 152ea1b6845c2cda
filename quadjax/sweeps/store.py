"""A sweep's files: the chunk files, the manifest (``sweep.json``) and its fingerprint, the dataset
assembled from the chunks, its netCDF file and ``load_sweep``."""

from __future__ import annotations

import json
import os
import pathlib
import sys
import tempfile
import warnings
import zipfile

import jax
import numpy as np

from .. import rundir
from ..closed_loop import STATUS
from ..fleets import FLEET_OUTCOMES
from ..metrics import SETTLE_RADIUS_M
from ..provenance import provenance
from ..version import __version__

__all__ = [
    "chunk_name",
    "atomic_save",
    "load_chunk",
    "prepare_out",
    "assemble_dataset",
    "write_netcdf",
    "write_provenance",
    "load_sweep",
]

#: the layout of ``sweep.json`` (``file_version``)
_FILE_VERSION = 1

# xarray is imported where a dataset is made or read, not at module level: ``import quadjax``
# imports this module, and ``import xarray`` (with pandas) after ``import quadjax`` takes a fifth
# of the time of ``import quadjax`` itself (1.3 s against 6.3 s, medians of 5 fresh processes on
# the loaded 2-core CPU), paid by every command and script that never touches a sweep


def chunk_name(key, c):
    """The file name of chunk ``c`` of the group ``key = (horizon, steps, prediction, structure)``
    (the structure class named only where it is not 0: a sweep's first kind of scenario)."""
    pred = "" if key[2] == "stock" else f"_{key[2]}"
    kind = f"_s{key[3]}" if len(key) > 3 and key[3] else ""
    return f"N{key[0]}_K{key[1]}{pred}{kind}_{c:05d}.npz"


def atomic_save(path: pathlib.Path, arrays: dict):
    """``np.savez(path, **arrays)`` through a temporary file in the same directory and
    ``os.replace``: a reader sees the whole file or none (a writer killed mid-write leaves a
    ``.tmp-*`` file, which ``prepare_out`` removes)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


#: what reading a damaged ``.npz`` raises (truncated: a bad zip; garbage: not a zip or a pickle)
UNREADABLE = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile)


def set_aside(path: pathlib.Path, why, what: str = "sweep") -> pathlib.Path:
    """Move a file that does not load to ``<name>.corrupt`` (``.corrupt-2``, ... if taken), say so
    in one line on stderr, and return the new path: the file is kept for a look, never read
    again."""
    new = path.with_name(path.name + ".corrupt")
    k = 2
    while new.exists():
        new = path.with_name(f"{path.name}.corrupt-{k}")
        k += 1
    os.replace(path, new)
    reason = " ".join(str(why).split()) or type(why).__name__
    print(f"{what}: {path} does not load ({type(why).__name__}: {reason}); moved to {new.name}",
          file=sys.stderr)
    return new


def load_chunk(path: pathlib.Path, indices, names) -> dict | None:
    """The metrics of a chunk file written before (``{name: array}``), or ``None`` when there is
    none, when it holds other runs than ``indices``, or when it lacks one of ``names`` (a chunk
    written before a metric existed is run again, not mixed in). A file that does not load (a
    truncated or overwritten chunk) is set aside (:func:`set_aside`) and its runs computed
    again."""
    if not path.exists():
        return None
    try:
        with np.load(path) as f:
            if np.array_equal(f["runs"], indices) and set(names) <= set(f.files):
                return {k: np.asarray(f[k]) for k in names}  # a metric no longer made stays out
    except UNREADABLE as e:
        set_aside(path, e)
    return None


def _manifest(config, device):
    return dict(
        file_version=_FILE_VERSION,
        fingerprint=config.fingerprint(),
        config=config.to_dict(),
        quadjax_version=__version__,
        jax_version=jax.__version__,
        device=device,
        n_runs=config.n_runs,
    )


def prepare_out(out, config, force, device, inputs=()):
    """Claim ``out`` for this sweep (``quadjax.rundir``: the same fingerprint resumes, another run
    is refused unless ``force``, which deletes it) and write ``sweep.json``; ``device`` is the text
    of the devices that compute the chunks (this process's, or the workers' of a cluster)."""
    out = pathlib.Path(out)
    chunks = out / "chunks"
    manifest_path = out / "sweep.json"
    state = rundir.prepare(
        out, "sweep", config.to_dict(), force=force, option="--out", run_id=config.fingerprint(),
        inputs=inputs,
    )
    if state == "same" and manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        order = list(old.get("config", {}).get("grid", {}))  # as written: in the config's order
        if order and order != [k for k, _ in config.grid]:
            raise ValueError(
                f"sweep: --out {str(out)!r} holds this sweep with its grid keys in the order "
                f"{order}, which orders its dimensions and runs; put the keys back in that order "
                f"to resume it, or use another --out"
            )
        if old.get("device") != device:
            warnings.warn(
                f"sweep: resuming a sweep started on {old.get('device')} on {device}; "
                f"chunks computed here may differ from the others in the last bits",
                stacklevel=3,
            )
        versions = {"quadjax": (old.get("quadjax_version"), __version__),
                    "jax": (old.get("jax_version"), jax.__version__)}
        changed = [f"{k} {a} -> {b}" for k, (a, b) in versions.items() if a is not None and a != b]
        if changed:
            warnings.warn(
                f"sweep: resuming a sweep started with other versions ({', '.join(changed)}); "
                f"chunks computed here may differ from the others",
                stacklevel=3,
            )
    chunks.mkdir(parents=True, exist_ok=True)
    for stale in chunks.glob(".tmp-*"):  # a chunk whose writer was killed mid-write
        stale.unlink(missing_ok=True)
    manifest = _manifest(config, device)
    tmp = manifest_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, manifest_path)
    return out, chunks


def assemble_dataset(config, runs, plan, results, draws, device):
    """The sweep's ``xarray.Dataset`` from its chunks' metrics.

    Args:
      config: the ``SweepConfig``.
      runs: its ``run_table``.
      plan: its ``group_runs`` (``[(group key, chunk, run indices)]``).
      results: per entry of ``plan``, the chunk's ``{metric: array (runs in the chunk, ...)}``.
      draws: ``monte_carlo_draws`` (``{name: array (n_runs,) or (n_runs, 3)}``).
      device: the text of the devices that computed the chunks (the ``device`` attribute).

    Returns:
      One data variable per metric (dimensions ``config.dims``, plus ``vehicle`` for a fleet's
      per-vehicle metrics), ``steps``, ``mc_<name>`` per draw, units and flag meanings as
      attributes, and the config, fingerprint, seed, versions, dtype and device as the dataset's.
    """
    import xarray as xr

    n = config.n_runs
    shape = config.shape
    names = [k for k in results[0]]
    flat = {}
    for k in names:
        dtype = results[0][k].dtype
        fill = -1 if np.issubdtype(dtype, np.integer) else np.nan
        tail = results[0][k].shape[1:]  # (vehicles,) of a fleet's per-vehicle metric
        arr = np.full((n, *tail), fill,
                      dtype=np.int64 if np.issubdtype(dtype, np.integer) else np.float64)
        for (_, _, idx), res in zip(plan, results, strict=True):
            arr[np.asarray(idx)] = res[k]
        flat[k] = arr
    dims = [d for d, _ in config.dims]
    coords = {}
    for d, values in config.dims:
        coords[d] = np.asarray(values)
    data = {k: (dims + ["vehicle"] * (v.ndim - 1), v.reshape(shape + v.shape[1:]))
            for k, v in flat.items()}
    if config.fleet:
        coords["vehicle"] = np.arange(config.fleet)
    data["steps"] = (dims, np.array([r[3] for r in runs], dtype=np.int64).reshape(shape))
    for name, values in draws.items():
        if values.ndim == 1:
            data[f"mc_{name}"] = (dims, values.reshape(shape))
        elif name == "start_offset":
            data[f"mc_{name}"] = (dims + ["axis"], values.reshape(shape + (3,)))
            coords["axis"] = np.array(["x", "y", "z"])
        else:  # another vector's absolute draw: its components along a dimension of its own
            n = values.shape[-1]
            data[f"mc_{name}"] = (dims + [f"{name}_component"], values.reshape(shape + (n,)))
    ds = xr.Dataset(data, coords=coords)
    ds["outcome"].attrs.update(
        flag_values=np.arange(len(STATUS.names), dtype=np.int64),
        flag_meanings=" ".join(STATUS.names),
        long_name="closed-loop status at the end of the run (quadjax.STATUS)",
    )
    units = dict(
        altitude_change_m="m",
        steady_altitude_error_m="m",
        max_overshoot_m="m",
        settling_time_s="s",
        final_position_error_m="m",
        max_tilt_deg="degree",
        touchdown_speed_mps="m/s",
        event_time_s="s",
    )
    for k, u in units.items():
        if k in ds:
            ds[k].attrs["units"] = u
    if config.fleet:
        ds["fleet_outcome"].attrs.update(
            flag_values=np.arange(len(FLEET_OUTCOMES), dtype=np.int64),
            flag_meanings=" ".join(FLEET_OUTCOMES),
            long_name="the fleet's outcome (quadjax.fleets.FLEET_OUTCOMES)",
        )
        for k, u in (("min_distance_m", "m"), ("target_error_m", "m"),
                     ("all_settled_time_s", "s"), ("min_distance_time_s", "s")):
            ds[k].attrs["units"] = u
    ds["settling_time_s"].attrs["long_name"] = (
        f"first time after which the position error stays < {SETTLE_RADIUS_M} m (NaN: never)"
    )
    for name, d in config.monte_carlo:
        ds[f"mc_{name}"].attrs["distribution"] = json.dumps(d.to_dict())
    ds.attrs.update(
        title="quadjax sweep",
        config=json.dumps(config.to_dict()),
        fingerprint=config.fingerprint(),
        seed=config.seed,
        scenario=",".join(config.scenario),
        duration_s=config.duration,
        quadjax_version=__version__,
        jax_version=jax.__version__,
        dtype=config.dtype,
        device=device,
    )
    return ds


def write_netcdf(ds, path: pathlib.Path):
    """Write ``ds`` to ``path`` (netCDF4 via h5netcdf) through a temporary file and
    ``os.replace``."""
    tmp = path.with_name(f".tmp-{os.getpid()}-{path.name}")  # this process's own
    try:
        ds.to_netcdf(tmp, engine="h5netcdf")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def load_sweep(out):
    """Reload the dataset of a finished sweep from its directory (or the ``results.nc`` itself).

    Args:
      out: the sweep's ``out`` directory (``quadjax sweep --out``), or its ``results.nc``.

    Returns:
      The ``xarray.Dataset`` ``sweep`` returned, loaded into memory (the file is closed).

    Raises:
      FileNotFoundError: for a directory without a sweep.
      ValueError: for a directory whose sweep was interrupted (it names the chunks written;
        rerun the same command to finish it), or a file that is not a readable result.
    """
    import xarray as xr

    path = pathlib.Path(out)
    if path.is_dir():
        if not (path / "results.nc").exists():
            if (path / "sweep.json").exists():
                meta = json.loads((path / "sweep.json").read_text())
                n_chunks = len(list((path / "chunks").glob("*.npz")))
                raise ValueError(
                    f"load_sweep: the sweep in {str(path)!r} is not finished ({n_chunks} chunk(s) "
                    f"of {meta['n_runs']} runs written); rerun the same command to resume it"
                )
            raise FileNotFoundError(f"load_sweep: {str(path)!r} holds no sweep (no results.nc)")
        path = path / "results.nc"
    try:
        ds = xr.load_dataset(path, engine="h5netcdf")
    except OSError as e:  # not netCDF / HDF5, or a truncated file
        raise ValueError(f"load_sweep: {str(path)!r} is not a readable sweep result ({e})") from None
    check_against_chunks(ds, path)
    return ds


def check_against_chunks(ds, path: pathlib.Path) -> None:
    """``ValueError`` unless every chunk beside ``path`` (``chunks/*.npz``) holds, bit for bit,
    the values the dataset has for its runs (a ``results.nc`` written by another process, or over
    by one, no longer matches the chunks it was assembled from). Nothing to check without
    chunks."""
    chunks = sorted((path.parent / "chunks").glob("*.npz"))
    if not chunks:
        return
    n, nd = int(ds["steps"].size), ds["steps"].ndim  # the runs, in the sweep's order
    for chunk in chunks:
        try:
            with np.load(chunk) as f:
                runs = np.asarray(f["runs"])
                values = {k: np.asarray(f[k]) for k in f.files if k != "runs"}
        except UNREADABLE as e:
            raise ValueError(f"load_sweep: the chunk {chunk.name} beside {str(path)!r} does not "
                             f"load ({type(e).__name__}); rerun the sweep's command to recompute "
                             "it") from None
        for k, v in values.items():
            if k not in ds:
                continue
            flat = ds[k].values.reshape((n, *ds[k].shape[nd:]))
            if not np.array_equal(flat[runs].astype(v.dtype), v, equal_nan=v.dtype.kind == "f"):
                raise ValueError(
                    f"load_sweep: {str(path)!r} does not match its chunk {chunk.name} ({k} "
                    "differs): the dataset was written over or damaged; delete it and rerun the "
                    "sweep's command to assemble it again from the chunks"
                )


def write_provenance(out: pathlib.Path):
    """Write ``provenance.json`` (``quadjax.provenance``) into the sweep directory ``out``: beside
    the dataset, not in it, so that a resumed sweep's bits equal an uninterrupted one's."""
    tmp = out / "provenance.json.tmp"
    tmp.write_text(json.dumps(provenance(), indent=2))
    os.replace(tmp, out / "provenance.json")
