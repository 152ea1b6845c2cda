"""Parameter sweeps and Monte-Carlo runs of the closed loop, as labelled datasets that reload and resume.

``sweep(config, out=None)`` runs the Cartesian product of a grid of ``scenario()`` overrides, over one
or several horizons, with ``samples`` Monte-Carlo draws per grid point, and returns an
``xarray.Dataset``: one dimension per grid key (plus ``scenario`` when several are named, then
``horizon`` and ``sample``), every metric of ``run_metrics`` as a data variable, the drawn values as
``mc_<name>``, and the config, seed, versions, dtype and device as attributes.

How it runs:

* Runs are grouped by their static shape, ``(horizon, steps, prediction)`` with ``steps =
  round(duration / ts)`` and ``prediction`` the NMPC's model structure (``"stock"``,
  ``"lag_aware"``, ``"ground_effect"``): one compiled batch per group, so every lane simulates
  ``duration`` seconds whatever its ``ts``, and controllers with different models share a sweep.
* A group runs ``chunk`` runs at a time, in one vmapped call (sharded over the local devices as
  ``simulate_batch`` does); the last chunk of a group is padded with copies of its last run, so each
  group compiles once and every chunk computes the same bits however the sweep was interrupted.
* With ``out``, each chunk is written atomically (temporary file, then ``os.replace``) as soon as it
  finishes; a rerun with the same ``out`` loads the chunks that exist and runs the rest, and the
  result equals that of an uninterrupted run. A directory that holds a different config, another
  command's run or other files is refused unless ``force=True``, which deletes its contents
  (``quadjax.rundir``: ``run.json`` names the run). The dataset is written as ``out/results.nc``
  (netCDF4 via h5netcdf) and reloaded by ``load_sweep(out)``.
* With ``client`` (a ``dask.distributed.Client``) the chunks are tasks on its cluster
  (``compute_chunk``: the same code, the same lanes); this process still writes every chunk, the
  manifest and the dataset, so a cluster sweep and a local one resume each other and give the same
  dataset. A chunk whose worker dies is run again; each chunk is written once.
* More than ``MAX_RUNS`` runs, or an estimated memory above 80 % of the machine's, is refused
  before anything is enumerated unless ``allow_large=True`` (``check_size``); scenarios are built
  one chunk at a time.
* Monte-Carlo draws are ``jax.random`` draws from ``fold_in(PRNGKey(seed), sample)`` (``paired =
  true``, the default: every grid point sees the same ``samples`` perturbations, so differences
  between grid points are paired comparisons) or ``fold_in(PRNGKey(seed), run_index)`` (``paired =
  false``), then folded with a hash of the variable's name. Chunking and sharding never change them.
* A lane that crashes or diverges is a value of ``outcome`` (``STATUS``), never a failed sweep. A
  bad config raises ``ValueError`` / ``TypeError`` naming the key before anything is compiled.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
import tempfile
import warnings
import zlib
from collections.abc import Mapping

import numpy as np

from .scenarios import (
    DEFAULTS,
    FAULT_SCENARIOS,
    OWN_DEFAULTS,
    SCENARIOS,
    VEHICLE_FIELDS,
    override_names,
)

__all__ = [
    "SweepConfig",
    "Draw",
    "parse_config",
    "sweep",
    "load_sweep",
    "run_table",
    "estimate_memory",
    "estimate_seconds",
    "check_size",
    "MAX_RUNS",
    "DISTRIBUTIONS",
]

#: distribution name -> meaning of its two parameters
DISTRIBUTIONS = {
    "normal": ("mean", "std"),
    "uniform": ("low", "high"),
    "lognormal": ("mu", "sigma"),  # exp(mu + sigma * N(0, 1)): positive factors
}
#: overrides whose value is a vector: not a grid axis (``start_offset`` is a Monte-Carlo variable)
_VECTOR_NAMES = {"platform_half_size", "start_offset", "q_far", "q_close", "noise_std"} | {
    f"{p}inertia" for p in ("", "model_", "plant_")
}
_TOP_KEYS = {
    "scenario": "a name of quadjax.SCENARIOS or FAULT_SCENARIOS, or a list of them (then a "
    "dimension 'scenario')",
    "duration": "seconds simulated by every lane, whatever its ts (default 10.0)",
    "horizon": "NMPC horizon N: an int or a list of ints (dimension 'horizon'; default 100)",
    "prediction": "the NMPC's model: 'stock' (default), 'lag_aware' (quadjax.MotorLagModel) or "
    "'ground_effect' (quadjax.GroundEffectModel above the deck), or a list (dimension 'prediction')",
    "samples": "Monte-Carlo draws per grid point (dimension 'sample'; default 1 = none)",
    "seed": "seed of the Monte-Carlo draws (default 0)",
    "chunk": "runs per compiled call and per written chunk (default 16)",
    "paired": "true (default): the same draws at every grid point; false: fresh draws per run",
    "dtype": "'float64' or 'float32' (default: JAX's current default float type)",
    "l1_substeps": "L1 samples per NMPC step (default 1)",
    "plant_substeps": "RK4 plant steps per L1 sample (default 1)",
    "rti_iters": "SQP iterations per control step (default 1)",
    "init_iters": "iterations of the converged solve at t = 0 (default 40)",
    "weights": "path of a tuned.json (quadjax tune): its weights override every run",
    "grid": "table: override name -> value or list of values (Cartesian product)",
    "monte_carlo": "table: override name -> {normal|uniform|lognormal = [a, b], relative, axes}",
    "fleet": "vehicles per run: each run is a quadjax.fleet of that many on one deck (an integer "
    ">= 1; the fleet's settings, e.g. separation or slot_gap, become grid and monte_carlo names)",
    "mission": "a fleet's mission: 'landing' (default) or 'takeoff' (with fleet only)",
    "scheme": "a fleet's coordination: 'priority' (default), 'jacobi' or 'none' (with fleet only)",
}
_FILE_VERSION = 1


def _err(key, value, rule, kind=ValueError):
    raise kind(f"sweep config: {key} = {value!r} {rule}")


@dataclasses.dataclass(frozen=True)
class Draw:
    """One Monte-Carlo variable: ``dist`` of ``DISTRIBUTIONS`` with parameters ``(a, b)``.

    ``relative``: the draw multiplies the run's value instead of replacing it. ``axes`` (only for
    ``start_offset``): the coordinates of the start position the draw is added to, e.g. ``"xy"``.
    """

    dist: str
    a: float
    b: float
    relative: bool = False
    axes: str = "xyz"

    def sample(self, key, shape, dtype):
        import jax
        import jax.numpy as jnp

        if self.dist == "uniform":
            return jax.random.uniform(key, shape, dtype, self.a, self.b)
        z = jax.random.normal(key, shape, dtype)
        return self.a + self.b * z if self.dist == "normal" else jnp.exp(self.a + self.b * z)

    def to_dict(self):
        out = {self.dist: [self.a, self.b]}
        if self.relative:
            out["relative"] = True
        if self.axes != "xyz":
            out["axes"] = self.axes
        return out


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    """A validated sweep config (``parse_config`` builds it from a dict or a TOML file)."""

    scenario: tuple
    duration: float = 10.0
    horizon: tuple = (100,)
    samples: int = 1
    seed: int = 0
    chunk: int = 16
    paired: bool = True
    dtype: str = "float64"
    l1_substeps: int = 1
    plant_substeps: int = 1
    rti_iters: int = 1
    init_iters: int = 40
    weights: tuple = ()  # ((name, value), ...) from a tuned.json, applied to every run
    grid: tuple = ()  # ((name, (values...)), ...) in the config's order
    monte_carlo: tuple = ()  # ((name, Draw), ...)
    scenario_is_dim: bool = False
    prediction: tuple = ("stock",)
    prediction_is_dim: bool = False
    fleet: int = 0  # vehicles per run (0: single-vehicle runs)
    mission: str = "landing"
    scheme: str = "priority"

    def to_dict(self) -> dict:
        """The config as plain data (what the manifest stores and the fingerprint hashes)."""
        out = dict(
            scenario=list(self.scenario) if self.scenario_is_dim else self.scenario[0],
            duration=self.duration,
            horizon=list(self.horizon),
            samples=self.samples,
            seed=self.seed,
            chunk=self.chunk,
            paired=self.paired,
            dtype=self.dtype,
            l1_substeps=self.l1_substeps,
            plant_substeps=self.plant_substeps,
            rti_iters=self.rti_iters,
            init_iters=self.init_iters,
            weights={k: v for k, v in self.weights},
            grid={k: list(v) for k, v in self.grid},
            monte_carlo={k: d.to_dict() for k, d in self.monte_carlo},
        )
        if self.prediction_is_dim or self.prediction != ("stock",):  # older sweeps keep their hash
            out["prediction"] = (
                list(self.prediction) if self.prediction_is_dim else self.prediction[0]
            )
        if self.fleet:
            out.update(fleet=self.fleet, mission=self.mission, scheme=self.scheme)
        return out

    def fingerprint(self) -> str:
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @property
    def dims(self) -> list:
        """``[(name, values)]`` of the dataset's dimensions, in order."""
        dims = [("scenario", self.scenario)] if self.scenario_is_dim else []
        dims += list(self.grid)
        if self.prediction_is_dim:
            dims.append(("prediction", self.prediction))
        return dims + [("horizon", self.horizon), ("sample", tuple(range(self.samples)))]

    @property
    def shape(self) -> tuple:
        return tuple(len(v) for _, v in self.dims)

    @property
    def n_runs(self) -> int:
        return int(np.prod(self.shape))


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def _is_number(v):
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


def _int_key(cfg, key, default, lo):
    v = cfg.get(key, default)
    if not _is_int(v):
        _err(key, v, "must be an integer", TypeError)
    if v < lo:
        _err(key, v, f"violates the rule: >= {lo}")
    return int(v)


def _as_list(key, v):
    values = list(v) if isinstance(v, (list, tuple)) else [v]
    if not values:
        _err(key, v, "is an empty list: give at least one value")
    return values


def load_table(config, what: str, known: dict) -> dict:
    """A config as a dict: a mapping as it is, or the path of a TOML file read with ``tomllib``;
    ``ValueError`` / ``TypeError`` prefixed with ``what`` otherwise, or for a key not in ``known``
    (name -> meaning, listed in the message)."""
    if isinstance(config, (str, os.PathLike)):
        import tomllib

        path = pathlib.Path(config)
        if not path.is_file():
            raise ValueError(f"{what}: no such file {str(path)!r}")
        with open(path, "rb") as f:
            try:
                config = tomllib.load(f)
            except tomllib.TOMLDecodeError as e:
                raise ValueError(f"{what} {str(path)!r}: not valid TOML: {e}") from None
    if not isinstance(config, Mapping):
        raise TypeError(f"{what} must be a dict or a TOML path, got {type(config).__name__}")
    unknown = set(config) - set(known)
    if unknown:
        raise ValueError(
            f"{what}: unknown key(s) {sorted(unknown)}; known: "
            + "; ".join(f"{k} ({v})" for k, v in known.items())
        )
    return dict(config)


def parse_config(config) -> SweepConfig:
    """Validate a sweep config (a ``SweepConfig``, a dict, or the path of a TOML file).

    Raises ``ValueError`` / ``TypeError`` naming the key, the value and the rule, for unknown keys,
    scenario or override names (listing the known ones), empty lists, wrong types and out-of-range
    values, before anything is compiled.
    """
    if isinstance(config, SweepConfig):
        return config
    cfg = load_table(config, "sweep config", _TOP_KEYS)
    if "scenario" not in cfg:
        raise ValueError(f"sweep config: 'scenario' is required ({_TOP_KEYS['scenario']})")
    names = _as_list("scenario", cfg["scenario"])
    for n in names:
        if n not in SCENARIOS and n not in FAULT_SCENARIOS:
            known = ", ".join([*SCENARIOS, *FAULT_SCENARIOS])
            _err("scenario", n, f"is not a scenario; known: {known}")
    if len(set(names)) != len(names):
        _err("scenario", names, "names a scenario twice")
    duration = cfg.get("duration", 10.0)
    if not _is_number(duration):
        _err("duration", duration, "must be a number of seconds", TypeError)
    if not (math.isfinite(duration) and duration > 0):
        _err("duration", duration, "violates the rule: finite and > 0")
    horizons = _as_list("horizon", cfg.get("horizon", 100))
    for n in horizons:
        if not _is_int(n):
            _err("horizon", n, "must be an integer (or a list of them)", TypeError)
        if n < 1:
            _err("horizon", n, "violates the rule: >= 1")
    if len(set(horizons)) != len(horizons):
        _err("horizon", horizons, "repeats a value")
    predictions = _as_list("prediction", cfg.get("prediction", "stock"))
    for v in predictions:
        if v not in PREDICTIONS:
            _err("prediction", v, f"is not one of {list(PREDICTIONS)}")
    if len(set(predictions)) != len(predictions):
        _err("prediction", predictions, "repeats a value")
    dtype = cfg.get("dtype")
    if dtype is None:
        import jax

        dtype = "float64" if jax.config.jax_enable_x64 else "float32"
    if dtype not in ("float64", "float32"):
        _err("dtype", dtype, "must be 'float64' or 'float32'")
    paired = cfg.get("paired", True)
    if not isinstance(paired, bool):
        _err("paired", paired, "must be true or false", TypeError)

    fleet_n = _int_key(cfg, "fleet", 0, 1) if "fleet" in cfg else 0
    mission = cfg.get("mission", "landing")
    scheme = cfg.get("scheme", "priority")
    if not fleet_n and ("mission" in cfg or "scheme" in cfg):
        _err("mission" if "mission" in cfg else "scheme", cfg.get("mission", scheme),
             "applies to fleets only (set fleet = n)")
    from .fleets import MISSIONS, SCHEMES

    if mission not in MISSIONS:
        _err("mission", mission, f"is not one of {list(MISSIONS)}")
    if scheme not in SCHEMES:
        _err("scheme", scheme, f"is not one of {list(SCHEMES)}")
    if fleet_n and "hover" in names:
        _err("scenario", "hover", "is not a landing scenario (a fleet lands or takes off)")

    grid = cfg.get("grid", {})
    if not isinstance(grid, Mapping):
        _err("grid", grid, "must be a table of override -> value(s)", TypeError)
    known = override_names() + (FLEET_NAMES if fleet_n else [])
    grid_items = []
    for key, v in grid.items():
        if key not in known:
            raise ValueError(
                f"sweep config: grid.{key} is not a scenario() override; known: {', '.join(known)}"
            )
        if key in _VECTOR_NAMES:
            _err(f"grid.{key}", v, "is a vector-valued override: not a grid axis (use scalars)")
        values = _as_list(f"grid.{key}", v)
        for x in values:
            if not isinstance(x, (bool, int, float, str, np.integer, np.floating)):
                _err(f"grid.{key}", x, "must be a number, a boolean or a string", TypeError)
            if _is_number(x) and not math.isfinite(x):
                _err(f"grid.{key}", x, "violates the rule: finite")
        if len(set(values)) != len(values):
            _err(f"grid.{key}", values, "repeats a value")
        if key == "ts":
            for x in values:
                if not _is_number(x) or not x > 0:
                    _err("grid.ts", x, "violates the rule: a number > 0")
                if round(duration / x) < 1:
                    _err("grid.ts", x, f"is longer than the duration {duration} s")
        grid_items.append((key, tuple(values)))
    if "ts" not in grid and round(duration / DEFAULTS["ts"]) < 1:
        _err("duration", duration, f"is shorter than one control step (ts = {DEFAULTS['ts']} s)")

    mc = cfg.get("monte_carlo", {})
    if not isinstance(mc, Mapping):
        _err("monte_carlo", mc, "must be a table of override -> distribution", TypeError)
    mc_items = []
    for key, spec in mc.items():
        where = f"monte_carlo.{key}"
        if key not in known:
            raise ValueError(
                f"sweep config: {where} is not a scenario() override; known: {', '.join(known)}"
            )
        if key in _VECTOR_NAMES - {"start_offset"}:
            _err(where, spec, "is a vector-valued override: only start_offset can be drawn")
        if key in grid:
            _err(where, spec, "is also a grid key: a name is either swept or drawn")
        if not isinstance(spec, Mapping):
            _err(where, spec, "must be a table such as { normal = [0.0, 0.3] }", TypeError)
        dists = [d for d in spec if d in DISTRIBUTIONS]
        extra = set(spec) - set(DISTRIBUTIONS) - {"relative", "axes"}
        if len(dists) != 1 or extra:
            _err(
                where,
                dict(spec),
                f"needs exactly one of {sorted(DISTRIBUTIONS)} (optional: relative, axes)",
            )
        dist = dists[0]
        params = spec[dist]
        if (
            not isinstance(params, (list, tuple))
            or len(params) != 2
            or not all(_is_number(p) and math.isfinite(p) for p in params)
        ):
            _err(f"{where}.{dist}", params, f"must be two finite numbers {DISTRIBUTIONS[dist]}")
        a, b = float(params[0]), float(params[1])
        if dist in ("normal", "lognormal") and b < 0:
            _err(f"{where}.{dist}", params, f"violates the rule: {DISTRIBUTIONS[dist][1]} >= 0")
        if dist == "uniform" and a > b:
            _err(f"{where}.uniform", params, "violates the rule: low <= high")
        relative = spec.get("relative", False)
        if not isinstance(relative, bool):
            _err(f"{where}.relative", relative, "must be true or false", TypeError)
        axes = spec.get("axes", "xyz")
        if key != "start_offset" and "axes" in spec:
            _err(f"{where}.axes", axes, "applies to start_offset only")
        if key == "start_offset" and relative:
            _err(f"{where}.relative", relative, "does not apply to an offset (it is added)")
        if (
            not isinstance(axes, str)
            or not axes
            or set(axes) - set("xyz")
            or len(set(axes)) != len(axes)
        ):
            _err(f"{where}.axes", axes, "must be a non-empty subset of 'xyz'")
        if key == "ts":
            _err(where, spec, "ts fixes the number of steps: sweep it on the grid instead")
        mc_items.append((key, Draw(dist, a, b, relative, axes)))

    weights = ()
    if "weights" in cfg:
        from .tuning import load_weights

        if not isinstance(cfg["weights"], (str, os.PathLike)):
            _err("weights", cfg["weights"], "must be the path of a tuned.json", TypeError)
        try:
            loaded = load_weights(cfg["weights"])
        except ValueError as e:
            raise ValueError(f"sweep config: weights: {e}") from None
        for k in loaded:
            if k in grid or k in mc:
                _err("weights", cfg["weights"], f"sets {k!r}, which is also swept or drawn")
        weights = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in loaded.items())
    for key, values in grid_items:  # cheap (no compile): a bad value fails here, naming its key
        for v in values:
            try:
                _build(fleet_n, mission, scheme, names[0], {key: v})
            except (ValueError, TypeError) as e:
                raise type(e)(
                    f"sweep config: grid.{key} = {v!r} gives an invalid scenario: {e}"
                ) from None
    samples = _int_key(cfg, "samples", 1, 1)
    if samples == 1 and mc_items:
        warnings.warn(
            "sweep config: samples = 1 runs the nominal point only; monte_carlo is ignored",
            stacklevel=2,
        )
        mc_items = []
    return SweepConfig(
        scenario=tuple(names),
        duration=float(duration),
        horizon=tuple(int(n) for n in horizons),
        samples=samples,
        seed=_int_key(cfg, "seed", 0, 0),
        chunk=_int_key(cfg, "chunk", 16, 1),
        paired=paired,
        dtype=dtype,
        l1_substeps=_int_key(cfg, "l1_substeps", 1, 1),
        plant_substeps=_int_key(cfg, "plant_substeps", 1, 1),
        rti_iters=_int_key(cfg, "rti_iters", 1, 1),
        init_iters=_int_key(cfg, "init_iters", 40, 1),
        weights=weights,
        grid=tuple(grid_items),
        monte_carlo=tuple(mc_items),
        scenario_is_dim=isinstance(cfg["scenario"], (list, tuple)),
        prediction=tuple(predictions),
        prediction_is_dim=isinstance(cfg.get("prediction"), (list, tuple)),
        fleet=fleet_n,
        mission=mission,
        scheme=scheme,
    )


# ---------------------------------------------------------------------------------------------------
# the runs


def base_value(name, scenario_name):
    """The value an override has in a scenario when nobody sets it (for ``relative`` draws)."""
    settings = (SCENARIOS.get(scenario_name) or FAULT_SCENARIOS[scenario_name])[1]
    if name in settings:
        return settings[name]
    if name in OWN_DEFAULTS:
        return OWN_DEFAULTS[name]
    if name in DEFAULTS:
        return DEFAULTS[name]
    from .params import crazyflie

    field = name.split("_", 1)[1] if name.split("_", 1)[0] in ("model", "plant") else name
    if field in VEHICLE_FIELDS:
        return np.asarray(getattr(crazyflie(), field))
    raise ValueError(f"no base value for {name!r}")  # pragma: no cover


def _draws(config: SweepConfig, dtype) -> dict:
    """Monte-Carlo values ``{name: array (n_runs,) or (n_runs, 3)}``, run order of ``run_table``."""
    if not config.monte_carlo:
        return {}
    import jax
    import jax.numpy as jnp

    n, samples = config.n_runs, config.samples
    if config.paired:
        indices = np.arange(samples)
    else:
        indices = np.arange(n)
    root = jax.random.PRNGKey(config.seed)
    out = {}
    for name, draw in config.monte_carlo:
        tag = zlib.crc32(name.encode()) & 0x7FFFFFFF
        shape = (3,) if name == "start_offset" else ()

        def one(i, draw=draw, tag=tag, shape=shape):
            key = jax.random.fold_in(jax.random.fold_in(root, i), tag)
            return draw.sample(key, shape, dtype)

        values = np.asarray(jax.vmap(one)(jnp.asarray(indices)), dtype=np.float64)
        if name == "start_offset":
            mask = np.array([c in draw.axes for c in "xyz"])
            values = np.where(mask, values, 0.0)
        if config.paired:  # the sample index is the last axis of the run order
            values = np.take(values, np.arange(n) % samples, axis=0)
        out[name] = values
    return out


#: the ``prediction`` values and the ``scenario()`` keywords each stands for
PREDICTIONS = {
    "stock": {},
    "lag_aware": {"lag_aware": True},
    "ground_effect": {"predict_ground_effect": True},
    "cooperative": {"cooperative": True},  # the joint UAV + UGV NMPC (quadjax.cooperative)
    "delay_aware": {"delay_aware": True},  # the NMPC and L1 that know the measurement delay
    "offset_free": {"offset_free": True},  # the NMPC that predicts the L1's unmatched force
}


def _scenario(name, kw):
    """``scenario(name, **kw)`` with a run's ``prediction`` turned into its keywords."""
    from .scenarios import scenario

    kw = dict(kw)
    return scenario(name, **PREDICTIONS[kw.pop("prediction", "stock")], **kw)


#: the fleet settings a fleet sweep may sweep or draw (the scalars of ``fleets.FLEET_DEFAULTS``)
FLEET_NAMES = [
    "start_spacing", "start_jitter", "station_height", "slot_gap", "hold_height",
    "transfer_speed", "separation", "separation_margin", "downwash_radius", "downwash_length",
    "downwash_gain", "collision_distance",
]


def _build(fleet_n, mission, scheme, name, kw):
    """A run: ``scenario(name, ...)``, or of a fleet sweep ``fleet(name, fleet_n, ...)`` (every
    vehicle with the run's overrides and prediction)."""
    if not fleet_n:
        return _scenario(name, kw)
    from .fleets import fleet

    kw = dict(kw)
    return fleet(name, fleet_n, mission=mission, scheme=scheme,
                 **PREDICTIONS[kw.pop("prediction", "stock")], **kw)


def _run(config, name, kw):
    return _build(config.fleet, config.mission, config.scheme, name, kw)


def run_table(config: SweepConfig) -> list:
    """Every run as ``(scenario, overrides, horizon, steps)`` in the dataset's C order (no draws).

    ``overrides`` holds the run's ``prediction`` unless it is ``"stock"``."""
    config = parse_config(config)
    runs = []
    for idx in np.ndindex(*config.shape):
        point, scen, horizon = {}, config.scenario[0], None
        if config.prediction[0] != "stock":
            point["prediction"] = config.prediction[0]
        for (name, values), i in zip(config.dims, idx, strict=True):
            if name == "scenario":
                scen = values[i]
            elif name == "horizon":
                horizon = values[i]
            elif name == "prediction":
                point.pop("prediction", None)
                if values[i] != "stock":
                    point[name] = values[i]
            elif name != "sample":
                point[name] = values[i]
        ts = point.get("ts", DEFAULTS["ts"])
        runs.append((scen, point, horizon, int(round(config.duration / ts))))
    return runs


def _resolve(config, runs, draws):
    """Per-run ``scenario()`` keyword arguments: the grid point plus the draws (relative draws
    multiply the value the run would have without them)."""
    relative = {name for name, d in config.monte_carlo if d.relative}
    out = []
    fixed = {k: list(v) if isinstance(v, tuple) else v for k, v in config.weights}
    for i, (scen, point, _, _) in enumerate(runs):
        kw = dict(fixed, **point)
        for name, values in draws.items():
            v = values[i]
            if name == "start_offset":
                kw[name] = tuple(float(c) for c in v)
            elif name in relative:
                base = np.asarray(point.get(name, base_value(name, scen)), dtype=float)
                kw[name] = float(base) * float(v) if base.ndim == 0 else (base * float(v)).tolist()
            else:
                kw[name] = float(v)
        if config.fleet:  # each vehicle's own start draws (start_jitter): paired as the others
            sample = i % config.samples if config.paired else i
            kw["jitter_seed"] = config.seed * _JITTER_STRIDE + sample
        out.append(kw)
    return out


#: a fleet sweep's ``jitter_seed`` of sample ``s``: ``seed * _JITTER_STRIDE + s``
_JITTER_STRIDE = 1_000_003


def _check_scenarios(config, runs, kwargs):
    """Build a scenario for every grid value alone, for the extreme draws alone, and for the first
    run (cheap, no compile), so that a bad value fails with its key before anything compiles."""
    name0 = config.scenario[0]
    tries = [(f"grid.{key}", v, name0, {key: v}) for key, values in config.grid for v in values]
    for key, _ in config.monte_carlo:
        size = np.array([np.linalg.norm(np.atleast_1d(kw[key])) for kw in kwargs])
        for i in sorted({int(np.argmin(size)), int(np.argmax(size))}):
            tries.append((f"monte_carlo.{key}", kwargs[i][key], runs[i][0], {key: kwargs[i][key]}))
    for i in range(len(runs)) if len(runs) <= 64 else (0, len(runs) - 1):
        tries.append(("the run", dict(scenario=runs[i][0], **kwargs[i]), runs[i][0], kwargs[i]))
    for key, value, name, kw in tries:
        try:
            _run(config, name, kw)
        except (ValueError, TypeError) as e:
            raise type(e)(
                f"sweep config: {key} = {value!r} gives an invalid scenario: {e}"
            ) from None


# memory model of one compiled chunk (bytes per lane); see docs/performance.md
_TRAJ_FLOATS_PER_STEP = 48  # the scan's stacked outputs per control step
_SOLVER_FLOATS_PER_STAGE = 600  # all-stage Jacobians, cost terms, rollouts of one lane
_FIXED_BYTES = 1.5e9  # the compiler, XLA's buffers, the Python process


#: runs a sweep may have without ``allow_large`` (``quadjax sweep --allow-large``)
MAX_RUNS = 10_000_000
#: the run table and the per-run ``scenario()`` keywords held in Python (bytes per run: a base and
#: a share per grid key and draw; measured with tracemalloc on a 100,000-run sweep)
_TABLE_BYTES_PER_RUN = 250
_TABLE_BYTES_PER_KEY = 150
#: seconds per control step and horizon stage of one lane (a 10-s landing at N = 100 every 0.24 s:
#: 14,800 per hour on a 2-core CPU, benchmarks/bench_sweep.py); compiling comes on top
_SECONDS_PER_STAGE_STEP = 2.4e-6


def _steps_values(config: SweepConfig) -> list:
    """The step counts of the sweep's runs, one per ``ts`` of the grid (or the default ts)."""
    ts_values = dict(config.grid).get("ts", (DEFAULTS["ts"],))
    return [int(round(config.duration / ts)) for ts in ts_values]


def estimate_memory(config: SweepConfig, chunk: int | None = None) -> float:
    """Estimated peak memory (bytes) of the sweep: its largest compiled chunk, the run table and
    the results (computed from the config's sizes, without enumerating the runs)."""
    chunk = config.chunk if chunk is None else chunk
    itemsize = 8 if config.dtype == "float64" else 4
    steps = max(_steps_values(config))
    lanes_in_block = min(chunk, 64)
    per_lane = max(config.fleet, 1) * itemsize * (
        steps * _TRAJ_FLOATS_PER_STEP * config.l1_substeps
        + (max(config.horizon) + 1) * _SOLVER_FLOATS_PER_STAGE
    )
    results = config.n_runs * 40 * 8
    keys = len(config.grid) + len(config.monte_carlo)
    table = config.n_runs * (_TABLE_BYTES_PER_RUN + _TABLE_BYTES_PER_KEY * keys)
    return _FIXED_BYTES + chunk * per_lane + lanes_in_block * per_lane + results + table


def estimate_seconds(config: SweepConfig) -> float:
    """A rough time (s) of the sweep's simulations on a 2-core CPU like the one of
    ``benchmarks/results_2core_cpu.md`` (compiling, about a minute per static shape, not included)."""
    steps = float(np.mean(_steps_values(config)))
    stages = float(np.mean([n + 1 for n in config.horizon]))
    vehicles = max(config.fleet, 1)
    return config.n_runs * vehicles * steps * stages * config.rti_iters * _SECONDS_PER_STAGE_STEP


def check_size(config: SweepConfig, allow_large: bool = False) -> None:
    """Refuse a sweep of more than ``MAX_RUNS`` runs, or one whose estimated memory exceeds 80 %
    of the memory available, unless ``allow_large`` (``ValueError`` saying which and by how much;
    nothing is enumerated or built before)."""
    if config.n_runs > MAX_RUNS and not allow_large:
        hours = estimate_seconds(config) / 3600
        raise ValueError(
            f"sweep config: {config.n_runs:,} runs ({' x '.join(str(n) for n in config.shape)}) "
            f"is more than {MAX_RUNS:,} (about {hours:,.0f} h of simulation on a 2-core CPU, "
            f"{estimate_memory(config) / 1e9:,.1f} GB); shrink the grid or the samples, or pass "
            "--allow-large (allow_large=True)"
        )
    if not allow_large:
        _check_memory(config)


def _available_memory() -> float:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return float(line.split()[1]) * 1024
    except OSError:  # pragma: no cover
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def _check_memory(config):
    need, have = estimate_memory(config), _available_memory()
    if need <= 0.8 * have:
        return
    fits = [
        c
        for c in (512, 256, 128, 64, 32, 16, 8, 4, 2, 1)
        if estimate_memory(config, c) <= 0.8 * have
    ]
    hint = (
        f"use chunk = {fits[0]}" if fits else "no chunk size fits: shorten the runs or the horizon"
    )
    raise ValueError(
        f"sweep config: chunk = {config.chunk} needs an estimated {need / 1e9:.1f} GB, more than "
        f"80 % of the {have / 1e9:.1f} GB available; {hint} (or --allow-large, allow_large=True)"
    )


# ---------------------------------------------------------------------------------------------------
# running and writing


def _lane_metrics(tr, sc):
    from .metrics import run_metrics

    return run_metrics(tr, sc.ts)


#: the per-vehicle metrics a fleet sweep keeps (dimension ``vehicle``), beside the fleet's scalars
FLEET_VEHICLE_METRICS = ("outcome", "target_error_m", "settling_time_s", "max_tilt_deg",
                         "solver_failures")
#: the fleet's scalar metrics (``fleets.fleet_metrics``)
FLEET_METRIC_NAMES = ("fleet_outcome", "min_distance_m", "min_distance_time_s", "collisions",
                      "lost", "all_settled_time_s")


def fleet_lane_metrics(tr, fl):
    from .fleets import fleet_metrics

    m = fleet_metrics(tr, fl)
    return {k: m[k] for k in (*FLEET_METRIC_NAMES, *FLEET_VEHICLE_METRICS)}


def _metric_names(config) -> tuple:
    from .metrics import METRIC_NAMES

    return (*FLEET_METRIC_NAMES, *FLEET_VEHICLE_METRICS) if config.fleet else METRIC_NAMES


def _groups(runs, chunk):
    """``[(group_key, c, [run indices])]``: the runs of one static shape, in order, cut into chunks
    (``c`` numbers the chunks of a group)."""
    by_key = {}
    for i, (_, point, horizon, steps) in enumerate(runs):
        by_key.setdefault((horizon, steps, point.get("prediction", "stock")), []).append(i)
    return [
        (key, c // chunk, idx[c : c + chunk])
        for key, idx in sorted(by_key.items())
        for c in range(0, len(idx), chunk)
    ]


def _chunk_name(key, c):
    pred = "" if key[2] == "stock" else f"_{key[2]}"
    return f"N{key[0]}_K{key[1]}{pred}_{c:05d}.npz"


def _atomic_save(path: pathlib.Path, arrays: dict):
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


def _dispatch_chunk(config, runs, kwargs, indices, key):
    """Start the metrics of the runs ``indices`` (one group), padded to ``config.chunk`` lanes.

    Returns the not-yet-finished device arrays (JAX dispatches asynchronously), so the caller can
    build the next chunk while this one runs."""
    from .closed_loop import simulate_batch
    from .scenarios import stack

    padded = list(indices) + [indices[-1]] * (config.chunk - len(indices))
    batch = stack([_run(config, runs[i][0], kwargs[i]) for i in padded])
    if config.fleet:
        from .fleets import simulate_fleet_batch

        return simulate_fleet_batch(batch, _sim_config(config, key), outputs=fleet_lane_metrics)
    return simulate_batch(batch, _sim_config(config, key), outputs=_lane_metrics)


def _sim_config(config, key):
    """The ``SimConfig`` of a group ``(horizon, steps, prediction)`` (validated on construction)."""
    from .closed_loop import SimConfig

    horizon, steps, _ = key
    return SimConfig(
        steps=steps,
        horizon=horizon,
        l1_substeps=config.l1_substeps,
        plant_substeps=config.plant_substeps,
        rti_iters=config.rti_iters,
        init_iters=config.init_iters,
    )


def _finish_chunk(pending, n):
    import jax

    return {k: np.asarray(v)[:n] for k, v in jax.device_get(pending).items()}


def _device_text():
    import jax

    devs = jax.local_devices()
    kinds = sorted({f"{d.platform}:{getattr(d, 'device_kind', '?')}" for d in devs})
    return f"{len(devs)} x {', '.join(kinds)}"


# ---------------------------------------------------------------------------------------------------
# chunks as tasks on a Dask cluster (``sweep(..., client=)``)

#: retries of a chunk task that raised; a chunk whose worker died is rescheduled by the Dask
#: scheduler itself (up to ``distributed.scheduler.allowed-failures`` deaths, 3 by default)
CHUNK_RETRIES = 2
_CACHE_OPTIONS = (
    "jax_enable_compilation_cache",
    "jax_compilation_cache_dir",
    "jax_persistent_cache_min_compile_time_secs",
    "jax_persistent_cache_min_entry_size_bytes",
)


def compile_cache_options() -> dict:
    """This process's JAX persistent-compilation-cache settings, which ``compute_chunk`` applies on
    a worker (workers that share a disk with this process reuse each other's compiled programs)."""
    import jax

    return {name: getattr(jax.config, name) for name in _CACHE_OPTIONS}


def compute_chunk(config, lanes, key, cache=None):
    """The metrics of one chunk of a sweep: the task a Dask worker runs for ``sweep(..., client=)``.

    Args:
      config: the ``SweepConfig``.
      lanes: ``[(run index, scenario name, scenario() keywords)]`` of the chunk's runs in order,
        from the client's ``run_table`` and draws (the lanes of the local sweep, to the bit).
      key: the chunk's group ``(horizon, steps, prediction)``.
      cache: ``compile_cache_options()`` of the client, applied here before anything compiles
        (``None`` keeps this process's settings; a worker keeps the cache it first compiled with).

    Returns ``({metric: array (len(lanes), ...)}, device text)``: what the local sweep writes for
    the chunk, computed by the same code (padded to ``config.chunk`` lanes, the same ``SimConfig``,
    the config's dtype: ``jax_enable_x64`` is set to it first, as a worker process starts in
    float32). Pure: the same arguments give the same bits on the same kind of device.
    """
    import jax

    jax.config.update("jax_enable_x64", config.dtype == "float64")
    for name, value in (cache or {}).items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
    indices = [i for i, _, _ in lanes]
    runs = {i: (name,) for i, name, _ in lanes}
    kwargs = {i: kw for i, _, kw in lanes}
    pending = _dispatch_chunk(config, runs, kwargs, indices, key)
    return _finish_chunk(pending, len(indices)), _device_text()


def _cluster_device_text(client):
    """The devices of a cluster's workers (their distinct ``_device_text``s, joined); waits for a
    first worker to connect."""
    if not client.nthreads():
        client.wait_for_workers(1)
    texts = sorted(set(client.run(_device_text).values()))
    if len(texts) > 1:
        warnings.warn(
            f"sweep: the workers have different devices ({'; '.join(texts)}): chunks computed on "
            f"different devices may differ in the last bits",
            stacklevel=3,
        )
    return "; ".join(texts)


def _cluster_text(client):
    threads = client.nthreads()
    return f"{len(threads)} dask worker(s), {sum(threads.values())} thread(s)"


def _cluster_chunks(client, config, runs, kwargs, todo, store, device):
    """Compute the chunks ``todo`` (``[(plan index, key, run indices, path)]``) as
    ``compute_chunk`` tasks on ``client``'s cluster and ``store(item, metrics)`` each here as it
    arrives, once (a duplicate result is ignored).

    A task is keyed by the sweep's fingerprint and the chunk, submitted with ``CHUNK_RETRIES``; a
    chunk whose worker dies is run again by the scheduler. At most 4 tasks per worker thread (16 at
    least) are in flight. A task that fails for good raises here; the chunks stored so far stay,
    and the same sweep resumes from them."""
    from distributed import as_completed

    cache = compile_cache_options()
    prefix = f"quadjax-chunk-{config.fingerprint()}"
    window = max(16, 4 * sum(client.nthreads().values()))
    items = iter(todo)
    in_flight = {}

    def submit():
        item = next(items, None)
        if item is None:
            return None
        j, key, idx, _ = item
        lanes = [(i, runs[i][0], kwargs[i]) for i in idx]
        future = client.submit(
            compute_chunk, config, lanes, key, cache, key=f"{prefix}-{j}", retries=CHUNK_RETRIES
        )
        in_flight[future.key] = (item, future)
        return future

    first = [f for f in (submit() for _ in range(window)) if f is not None]
    ready = as_completed(first)
    stored, warned = set(), False
    try:
        for future in ready:
            item, _ = in_flight.pop(future.key, (None, None))
            res, where = future.result()
            future.release()
            if item is None or item[0] in stored:
                continue
            stored.add(item[0])
            if where != device and not warned:
                warned = True
                warnings.warn(
                    f"sweep: a chunk ran on {where}, not on {device} (a worker that joined "
                    f"later): it may differ from the others in the last bits",
                    stacklevel=3,
                )
            store(item, res)
            following = submit()
            if following is not None:
                ready.add(following)  # the iterator takes futures added while it runs
    finally:
        for _, future in in_flight.values():
            future.cancel()


def _manifest(config, device):
    import jax

    from . import __version__

    return dict(
        file_version=_FILE_VERSION,
        fingerprint=config.fingerprint(),
        config=config.to_dict(),
        quadjax_version=__version__,
        jax_version=jax.__version__,
        device=device,
        n_runs=config.n_runs,
    )


def _prepare_out(out, config, force, device):
    """Claim ``out`` for this sweep (``quadjax.rundir``: the same fingerprint resumes, another run
    is refused unless ``force``, which deletes it) and write ``sweep.json``; ``device`` is the text
    of the devices that compute the chunks (``_device_text``, or the workers' of a cluster)."""
    from . import rundir

    out = pathlib.Path(out)
    chunks = out / "chunks"
    manifest_path = out / "sweep.json"
    state = rundir.prepare(
        out, "sweep", config.to_dict(), force=force, option="--out", run_id=config.fingerprint()
    )
    if state == "same" and manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        if old.get("device") != device:
            warnings.warn(
                f"sweep: resuming a sweep started on {old.get('device')} on {device}; "
                f"chunks computed here may differ from the others in the last bits",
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


def sweep(
    config,
    out=None,
    *,
    force: bool = False,
    progress: bool = True,
    allow_large: bool = False,
    client=None,
):
    """Run a sweep (see the module docstring) and return its ``xarray.Dataset``.

    Args:
      config: a ``SweepConfig``, a dict, or the path of a TOML file (keys: ``_TOP_KEYS``; the
        README's "Sweeps" section shows one).
      out: a directory to write chunks, ``sweep.json`` and ``results.nc`` into, and to resume from.
        ``None`` keeps everything in memory.
      force: replace a directory that holds a different sweep or another run (its contents are
        deleted first; ``quadjax.rundir``).
      progress: a tqdm bar (runs done, runs/s, time left) on stderr.
      allow_large: run more than ``MAX_RUNS`` runs, or past the memory estimate (``check_size``).
      client: a ``dask.distributed.Client``: every chunk still to compute is a task
        (``compute_chunk``) on its cluster, retried when its worker dies; this process writes the
        chunks, ``sweep.json`` and the dataset as without it, so the result, resume and the
        fingerprint are those of a local sweep (``docs/sweeps.md``). ``None``: this process
        computes them.

    The dtype of the config must be JAX's current default (``jax_enable_x64`` on for float64):
    set it before any array exists (``quadjax sweep`` does it for you).
    """
    import jax

    config = parse_config(config)
    current = "float64" if jax.config.jax_enable_x64 else "float32"
    if config.dtype != current:
        raise ValueError(
            f"sweep config: dtype = {config.dtype!r} but JAX runs in {current}: call "
            f"jax.config.update('jax_enable_x64', {config.dtype == 'float64'}) before creating any "
            f"array (the CLI does it for you)"
        )
    check_size(config, allow_large)
    if out is not None:
        from . import rundir

        rundir.check(out, "sweep", config.to_dict(), force=force, run_id=config.fingerprint())
    runs = run_table(config)
    draws = _draws(config, np.float64 if config.dtype == "float64" else np.float32)
    kwargs = _resolve(config, runs, draws)
    _check_scenarios(config, runs, kwargs)
    plan = _groups(runs, config.chunk)
    for key in {key for key, _, _ in plan}:
        _sim_config(config, key)
    device = _device_text() if client is None else _cluster_device_text(client)
    chunks_dir = None
    if out is not None:
        out, chunks_dir = _prepare_out(out, config, force, device)

    from tqdm.auto import tqdm

    metric_names = _metric_names(config)
    results = [None] * len(plan)
    todo = []
    for j, (key, c, idx) in enumerate(plan):
        path = None if chunks_dir is None else chunks_dir / _chunk_name(key, c)
        if path is not None and path.exists():
            with np.load(path) as f:
                # a chunk written before a metric existed is run again, not mixed in
                if np.array_equal(f["runs"], idx) and set(metric_names) <= set(f.files):
                    results[j] = {k: f[k] for k in f.files if k != "runs"}
                    continue
        todo.append((j, key, idx, path))
    done = sum(len(idx) for (_, _, idx), r in zip(plan, results, strict=True) if r is not None)
    bar = tqdm(
        total=config.n_runs,
        initial=done,
        unit="run",
        desc="sweep",
        disable=not progress,
        dynamic_ncols=True,
    )
    compiled = set()

    def store(item, res):
        j, key, idx, path = item
        if path is not None:
            _atomic_save(path, dict(runs=np.asarray(idx), **res))
        results[j] = res
        if key not in compiled:
            compiled.add(key)
            bar.set_description(f"sweep N={key[0]} steps={key[1]} {key[2]}")
        bar.update(len(idx))

    def finish(item, pending):
        store(item, _finish_chunk(pending, len(item[2])))

    try:
        if client is not None:
            bar.set_description(f"sweep on {_cluster_text(client)}")
            compiled.update(key for _, key, _, _ in todo)  # the workers compile; one description
            _cluster_chunks(client, config, runs, kwargs, todo, store, device)
            todo = []
        previous = None
        for item in todo:
            key = item[1]
            if key not in compiled and (previous is None or previous[0][1] != key):
                if previous is not None:  # finish the last chunk of a group before compiling
                    finish(*previous)
                    previous = None
                bar.set_description(f"sweep N={key[0]} steps={key[1]} {key[2]} (compiling)")
            pending = _dispatch_chunk(config, runs, kwargs, item[2], key)
            if previous is not None:
                finish(*previous)
            previous = (item, pending)
        if previous is not None:
            finish(*previous)
    finally:
        bar.close()
    ds = _dataset(config, runs, plan, results, draws, device)
    if out is not None:
        _write_netcdf(ds, out / "results.nc")
        # beside the dataset, not in it: a resumed sweep's bits equal an uninterrupted one's
        from .provenance import provenance

        tmp = out / "provenance.json.tmp"
        tmp.write_text(json.dumps(provenance(), indent=2))
        os.replace(tmp, out / "provenance.json")
    return ds


def _dataset(config, runs, plan, results, draws, device):
    import jax
    import xarray as xr

    from . import __version__
    from .closed_loop import STATUS
    from .metrics import SETTLE_RADIUS_M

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
        else:
            data[f"mc_{name}"] = (dims + ["axis"], values.reshape(shape + (3,)))
            coords["axis"] = np.array(["x", "y", "z"])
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
        from .fleets import FLEET_OUTCOMES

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


def _write_netcdf(ds, path: pathlib.Path):
    tmp = path.with_name(".tmp-" + path.name)
    ds.to_netcdf(tmp, engine="h5netcdf")
    os.replace(tmp, path)


def load_sweep(out):
    """Reload the dataset of a finished sweep from its directory (or the ``results.nc`` itself).

    Raises ``FileNotFoundError`` for a directory without a sweep, and ``ValueError`` for one whose
    sweep was interrupted (rerun the same command to finish it).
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
    return xr.load_dataset(path, engine="h5netcdf")
