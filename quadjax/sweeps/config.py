"""A sweep's config: the TOML / dict schema, ``SweepConfig``, ``Draw`` and ``parse_config``.

Also what the schema needs to know of a run without running it: ``load_table`` (a TOML file or a
dict, its keys checked; the tune config reads its file with it too), ``base_value`` (an override's
value when nobody sets it), ``PREDICTIONS`` and ``build_run`` (the scenario or fleet of one run,
which ``parse_config`` builds for every grid value to fail early).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import pathlib
import tomllib
import warnings
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..closed_loop import SimConfig
from ..fleets import MISSIONS, SCHEMES, fleet
from ..ocp import SolverConfig
from ..options import Option, describe, is_int, is_number, options, parse
from ..params import crazyflie
from ..predictions import PREDICTIONS as registered_predictions
from ..scenarios import (
    DEFAULTS,
    FAULT_SCENARIOS,
    OWN_DEFAULTS,
    SCENARIOS,
    VEHICLE_FIELDS,
    override_names,
    scenario,
)
from .weights import load_weights

__all__ = [
    "DISTRIBUTIONS",
    "Draw",
    "SweepConfig",
    "load_table",
    "parse_config",
    "base_value",
    "PREDICTIONS",
    "FLEET_NAMES",
    "SWEEP_SIM_KEYS",
    "sweep_inputs",
    "VECTOR_NAMES",
    "VECTOR_LENGTHS",
    "SEED_MAX",
    "run_scenario",
    "build_run",
]

#: distribution name -> meaning of its two parameters
DISTRIBUTIONS = {
    "normal": ("mean", "std"),
    "uniform": ("low", "high"),
    "lognormal": ("mu", "sigma"),  # exp(mu + sigma * N(0, 1)): positive factors
}


#: overrides whose value is a vector: not a grid axis (``start_offset`` is a Monte-Carlo variable)
VECTOR_NAMES = {"platform_half_size", "start_offset", "q_far", "q_close", "noise_std"} | {
    f"{p}inertia" for p in ("", "model_", "plant_")
}
#: a vector override's length: an absolute Monte-Carlo draw of it draws each component on its own
#: (its parameters numbers, or lists of this length)
VECTOR_LENGTHS = {"platform_half_size": 2, "start_offset": 3, "q_far": 13, "q_close": 13,
                  "noise_std": 4, **{f"{p}inertia": 3 for p in ("", "model_", "plant_")}}


#: the largest seed: JAX's PRNG keys take 32 bits (a larger seed would repeat a smaller one's
#: draws in float32 and overflow in float64)
SEED_MAX = 2**32 - 1

#: the sweep's own scalar keys, declared once (quadjax.options); the loop's and the solver's keys
#: are those of SimConfig and SolverConfig, so their rules and docs are read from there
_OWN_SCHEMA = {
    "samples": Option("int", 1, "Monte-Carlo draws per grid point (dimension 'sample'; 1: none)",
                      low=1, name="samples"),
    "seed": Option("int", 0, "seed of the Monte-Carlo draws", low=0, high=SEED_MAX, name="seed"),
    "chunk": Option("int", 16, "runs per compiled call and per written chunk", low=1,
                    name="chunk"),
}
_SIM_SCHEMA = {name: spec for name, spec in options(SimConfig).items()
               if name in ("l1_substeps", "plant_substeps", "init_iters")}
_SIM_SCHEMA["rti_iters"] = options(SolverConfig)["rti_iters"]
#: the SimConfig / SolverConfig options a sweep config takes as keys of its own
SWEEP_SIM_KEYS = tuple(_SIM_SCHEMA)
#: every scalar key read through the schema, in the order of the manifest
_SCHEMA = {**_OWN_SCHEMA, **_SIM_SCHEMA}

_TOP_KEYS = {
    "scenario": "a name of quadjax.SCENARIOS or FAULT_SCENARIOS, or a list of them (then a "
    "dimension 'scenario')",
    "duration": "seconds simulated by every lane, whatever its ts (default 10.0)",
    "horizon": "NMPC horizon N: an int or a list of ints (dimension 'horizon'; default 100)",
    "prediction": "the NMPC's model: 'stock' (default), 'lag_aware' (quadjax.MotorLagModel) or "
    "'ground_effect' (quadjax.GroundEffectModel above the deck), or a list (dimension 'prediction')",
    "samples": describe(_SCHEMA, "samples"),
    "seed": describe(_SCHEMA, "seed"),
    "chunk": describe(_SCHEMA, "chunk"),
    "paired": "true (default): the same draws at every grid point; false: fresh draws per run",
    "dtype": "'float64' or 'float32' (default: JAX's current default float type)",
    "l1_substeps": describe(_SCHEMA, "l1_substeps"),
    "plant_substeps": describe(_SCHEMA, "plant_substeps"),
    "rti_iters": describe(_SCHEMA, "rti_iters"),
    "init_iters": describe(_SCHEMA, "init_iters"),
    "weights": "path of a tuned.json (quadjax tune): its weights override every run",
    "grid": "table: override name -> value or list of values (Cartesian product)",
    "monte_carlo": "table: override name -> {normal|uniform|lognormal = [a, b], relative, axes} "
    "(a vector override: relative = true scales it by one draw, else each component is drawn, "
    "a and b numbers or per-component lists; integer overrides are rounded)",
    "fleet": "vehicles per run: each run is a quadjax.fleet of that many on one deck (an integer "
    ">= 1; the fleet's settings, e.g. separation or slot_gap, become grid and monte_carlo names)",
    "mission": "a fleet's mission: 'landing' (default) or 'takeoff' (with fleet only)",
    "scheme": "a fleet's coordination: 'priority' (default), 'jacobi' or 'none' (with fleet only)",
}


def _draw_param(p, n):
    """A draw's parameter: a finite number, or (``n``: a vector's absolute draw) a list of ``n``
    finite numbers, one per component; ``None`` if it is neither."""
    def finite(c):
        return is_number(c) and math.isfinite(c)

    if n is not None and isinstance(p, (list, tuple)) and len(p) == n and all(map(finite, p)):
        return tuple(float(c) for c in p)
    return float(p) if finite(p) else None


def _err(key, value, rule, kind=ValueError):
    raise kind(f"sweep config: {key} = {value!r} {rule}")


@dataclasses.dataclass(frozen=True)
class Draw:
    """One Monte-Carlo variable: ``dist`` of ``DISTRIBUTIONS`` with parameters ``(a, b)``.

    ``relative``: the draw multiplies the run's value instead of replacing it. ``axes`` (only for
    ``start_offset``): the coordinates of the start position the draw is added to, e.g. ``"xy"``.
    """

    dist: str
    a: float | tuple
    b: float | tuple
    relative: bool = False
    axes: str = "xyz"

    def sample(self, key, shape, dtype):
        a, b = (jnp.asarray(p, dtype) if isinstance(p, tuple) else p for p in (self.a, self.b))
        if self.dist == "uniform":
            return jax.random.uniform(key, shape, dtype, a, b)
        z = jax.random.normal(key, shape, dtype)
        return a + b * z if self.dist == "normal" else jnp.exp(a + b * z)

    def to_dict(self):
        out = {self.dist: [list(p) if isinstance(p, tuple) else p for p in (self.a, self.b)]}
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

    def __post_init__(self):
        # the types and ranges of the fields, for a SweepConfig built by hand (parse_config, which
        # builds one from a dict or a TOML file, checks everything else)
        where = "SweepConfig (build one with quadjax.sweeps.parse_config(dict or TOML path))"
        if not isinstance(self.scenario, tuple) or not self.scenario or not all(
            isinstance(n, str) for n in self.scenario
        ):
            raise TypeError(f"{where}: scenario = {self.scenario!r} must be a non-empty tuple of "
                            "scenario names")
        if not (isinstance(self.duration, (int, float)) and math.isfinite(self.duration)
                and self.duration > 0):
            raise ValueError(f"{where}: duration = {self.duration!r} must be a number > 0 (s)")
        for name in ("samples", "chunk", "l1_substeps", "plant_substeps", "rti_iters"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{where}: {name} = {v!r} must be an integer >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or not (
            0 <= self.seed <= SEED_MAX
        ):
            raise ValueError(f"{where}: seed = {self.seed!r} must be an integer in [0, {SEED_MAX}]")
        if not isinstance(self.horizon, tuple) or not self.horizon:
            raise TypeError(f"{where}: horizon = {self.horizon!r} must be a non-empty tuple of ints")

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
        """A hash of ``to_dict()`` (keys sorted: the grid's order is not in it, and a resume checks
        it against the manifest's, ``store.prepare_out``)."""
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


def _int_key(cfg, key, default, lo):
    v = cfg.get(key, default)
    if not is_int(v):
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
        path = pathlib.Path(config)
        if path.is_dir():
            raise ValueError(f"{what}: {str(path)!r} is a directory, not a TOML config file")
        if not path.is_file():
            raise ValueError(f"{what}: no such file {str(path)!r}")
        with open(path, "rb") as f:
            try:
                config = tomllib.load(f)
            except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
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

    Args:
      config: a ``SweepConfig`` (returned as it is), a dict, or the path of a TOML file, with the
        keys of docs/sweeps.md (``scenario`` required; ``duration``,
        ``horizon``, ``prediction``, ``samples``, ``seed``, ``chunk``, ``paired``, ``dtype``,
        ``l1_substeps``, ``plant_substeps``, ``rti_iters``, ``init_iters``, ``weights``, ``grid``,
        ``monte_carlo``, ``fleet``, ``mission``, ``scheme``; an unknown key's error lists them
        with their meanings).

    Returns:
      The ``SweepConfig``: its ``to_dict()`` is what ``sweep.json`` stores and its
      ``fingerprint()`` hashes, so the same config resumes the same directory.

    Raises:
      ValueError, TypeError: naming the key, the value and the rule, for unknown keys, scenario or
        override names (listing the known ones), empty lists, wrong types, out-of-range values
        and grid values that give an invalid scenario, before anything is compiled.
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
    if not is_number(duration):
        _err("duration", duration, "must be a number of seconds", TypeError)
    if not (math.isfinite(duration) and duration > 0):
        _err("duration", duration, "violates the rule: finite and > 0")
    horizons = _as_list("horizon", cfg.get("horizon", 100))
    for n in horizons:
        if not is_int(n):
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
        if key in VECTOR_NAMES:
            _err(f"grid.{key}", v, "is a vector-valued override: not a grid axis (use scalars)")
        values = _as_list(f"grid.{key}", v)
        for x in values:
            if not isinstance(x, (bool, int, float, str, np.integer, np.floating)):
                _err(f"grid.{key}", x, "must be a number, a boolean or a string", TypeError)
            if is_number(x) and not math.isfinite(x):
                _err(f"grid.{key}", x, "violates the rule: finite")
        if len(set(values)) != len(values):
            _err(f"grid.{key}", values, "repeats a value")
        if key == "ts":
            for x in values:
                if not is_number(x) or not x > 0:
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
        relative = spec.get("relative", False)
        if not isinstance(relative, bool):
            _err(f"{where}.relative", relative, "must be true or false", TypeError)
        n = VECTOR_LENGTHS.get(key) if not relative else None
        if (key in VECTOR_NAMES - {"start_offset"} and not relative and not (
                isinstance(params, (list, tuple)) and all(isinstance(p, (list, tuple))
                                                          for p in params))):
            _err(where, spec, "is a vector-valued override: drawn as a relative factor "
                 "(relative = true: one draw scales the whole vector) or per component, both "
                 f"parameters lists of {n} (start_offset is added)")

        parsed = ([_draw_param(p, n) for p in params] if isinstance(params, (list, tuple))
                  and len(params) == 2 else [None])
        if any(p is None for p in parsed):
            _err(f"{where}.{dist}", params, f"must be two finite numbers {DISTRIBUTIONS[dist]}"
                 + (f" (or lists of {n}: one per component)" if n else ""))
        a, b = parsed
        lo, hi = np.broadcast_arrays(np.asarray(a), np.asarray(b))
        if dist in ("normal", "lognormal") and np.any(hi < 0):
            _err(f"{where}.{dist}", params, f"violates the rule: {DISTRIBUTIONS[dist][1]} >= 0")
        if dist == "uniform" and np.any(lo > hi):
            _err(f"{where}.uniform", params, "violates the rule: low <= high")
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
                build_run(fleet_n, mission, scheme, names[0], {key: v})
            except (ValueError, TypeError) as e:
                raise type(e)(
                    f"sweep config: grid.{key} = {v!r} gives an invalid scenario: {e}"
                ) from None
    scalars = {name: spec.default for name, spec in _SCHEMA.items()}
    scalars.update(parse(_SCHEMA, cfg, "sweep config"))
    if scalars["samples"] == 1 and mc_items:
        warnings.warn(
            "sweep config: samples = 1 runs the nominal point only; monte_carlo is ignored",
            stacklevel=2,
        )
        mc_items = []
    return SweepConfig(
        scenario=tuple(names),
        duration=float(duration),
        horizon=tuple(int(n) for n in horizons),
        paired=paired,
        dtype=dtype,
        **{name: int(v) for name, v in scalars.items()},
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


def sweep_inputs(config) -> list:
    """The files a sweep config reads (its TOML, its ``weights``), which ``--force`` never deletes;
    a config that does not load gives what it can (``parse_config`` reports the error)."""
    if isinstance(config, SweepConfig):
        return []
    paths = [config] if isinstance(config, (str, os.PathLike)) else []
    try:
        table = load_table(config, "sweep config", _TOP_KEYS)
    except (OSError, ValueError, TypeError):
        return paths
    weights = table.get("weights")
    return paths + ([weights] if isinstance(weights, (str, os.PathLike)) else [])


def base_value(name, scenario_name):
    """The value an override has in a scenario when nobody sets it (for ``relative`` draws)."""
    settings = (SCENARIOS.get(scenario_name) or FAULT_SCENARIOS[scenario_name])[1]
    if name in settings:
        return settings[name]
    if name in OWN_DEFAULTS:
        return OWN_DEFAULTS[name]
    if name in DEFAULTS:
        return DEFAULTS[name]
    field = name.split("_", 1)[1] if name.split("_", 1)[0] in ("model", "plant") else name
    if field in VEHICLE_FIELDS:
        return np.asarray(getattr(crazyflie(), field))
    raise ValueError(f"no base value for {name!r}")  # pragma: no cover


#: the ``prediction`` values and the ``scenario()`` keywords each stands for
class _Predictions(Mapping):
    """The ``prediction`` values of a sweep and the ``scenario()`` keywords each stands for: every
    name of the registry (``quadjax.predictions.PREDICTIONS``, a user's registered ones included)
    and ``"delay_aware"`` (the NMPC and L1 that know the measurement delay: a controller, not a
    prediction model, swept on the same axis)."""

    def _names(self):
        return [*registered_predictions, "delay_aware"]

    def __getitem__(self, name):
        if name == "delay_aware":
            return {"delay_aware": True}
        if name not in registered_predictions:
            raise KeyError(name)
        return {} if name == "stock" else {"prediction": name}

    def __iter__(self):
        return iter(self._names())

    def __len__(self):
        return len(self._names())


#: the ``prediction`` values and the ``scenario()`` keywords each stands for (a live view of the
#: registry)
PREDICTIONS = _Predictions()


def run_scenario(name, kw):
    """``scenario(name, **kw)`` with a run's ``prediction`` turned into its keywords."""
    kw = dict(kw)
    return scenario(name, **PREDICTIONS[kw.pop("prediction", "stock")], **kw)


#: the fleet settings a fleet sweep may sweep or draw (the scalars of ``fleets.FLEET_DEFAULTS``)
FLEET_NAMES = [
    "start_spacing", "start_jitter", "station_height", "slot_gap", "hold_height",
    "transfer_speed", "separation", "separation_margin", "downwash_radius", "downwash_length",
    "downwash_gain", "collision_distance",
]


def build_run(fleet_n, mission, scheme, name, kw):
    """A run: ``scenario(name, ...)``, or of a fleet sweep ``fleet(name, fleet_n, ...)`` (every
    vehicle with the run's overrides and prediction)."""
    if not fleet_n:
        return run_scenario(name, kw)
    kw = dict(kw)
    return fleet(name, fleet_n, mission=mission, scheme=scheme,
                 **PREDICTIONS[kw.pop("prediction", "stock")], **kw)
