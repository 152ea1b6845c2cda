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
from ..fleets import FLEET_SETTINGS, MISSIONS, SCHEMES, fleet
from ..options import (
    alias_help,
    check_fixed,
    check_value,
    config_field,
    configs,
    describe,
    differences,
    is_number,
    nest_aliases,
    option,
    options,
    parse,
    parse_tree,
)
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
from ..validation import check_steps
from .weights import check_weights, load_weights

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

#: the loop's default in a sweep (the steps and the horizon are set per group)
SWEEP_SIM = SimConfig()
#: the options of the loop and its solver a sweep sets itself, and why (a ``[sim]`` or
#: ``[sim.solver]`` table cannot set them)
_FIXED = {
    "steps": "is set by the sweep: duration / ts",
    "progress_every": "is set by the sweep (its progress bar counts chunks)",
    "max_delay": "is set by the sweep (the longest delay of its runs)",
    "solver.horizon": "is the sweep's own key: horizon = n or a list (a dimension)",
}
#: the flat keys older configs use for options of ``[sim]`` / ``[sim.solver]`` (documented
#: aliases; the canonical form, which the fingerprint hashes, keeps them flat)
SIM_ALIASES = {"l1_substeps": "l1_substeps", "plant_substeps": "plant_substeps",
               "rti_iters": "solver.rti_iters", "init_iters": "init_iters"}
#: the SimConfig / SolverConfig options a sweep config takes as keys of its own
SWEEP_SIM_KEYS = tuple(SIM_ALIASES)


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
    """A validated sweep config (``parse_config`` builds it from a dict or a TOML file).

    Every field is declared once (:mod:`quadjax.options`): the parser, the reference of the keys
    (:data:`KEYS`) and the errors read the declarations. ``sim``: the closed loop's
    :class:`quadjax.SimConfig` (its steps and horizon set per group); a config file sets it in a
    ``[sim]`` table and its solver in ``[sim.solver]``, or by the flat aliases of
    :data:`SIM_ALIASES`.
    """

    scenario: tuple = option((), "a name of quadjax.SCENARIOS or FAULT_SCENARIOS, or a list of "
                             "them (then a dimension 'scenario'); required", kind="names")
    duration: float = option(10.0, "seconds simulated by every lane, whatever its ts", low=0.0,
                             low_open=True, unit="s")
    horizon: tuple = option((100,), "NMPC horizon N: one, or a list (dimension 'horizon')",
                            kind="ints", low=1)
    samples: int = option(1, "Monte-Carlo draws per grid point (dimension 'sample'; 1: none)",
                          low=1)
    seed: int = option(0, "seed of the Monte-Carlo draws", low=0, high=SEED_MAX)
    chunk: int = option(16, "runs per compiled call and per written chunk", low=1)
    paired: bool = option(True, "the same draws at every grid point (false: fresh draws per run)")
    dtype: str = option("float64", "the float type (a config file's default: JAX's current one)",
                        choices=("float64", "float32"))
    weights: tuple = option((), "path of a tuned.json (quadjax tune), or a table of its names and "
                            "values: its weights override every run", kind="table")
    grid: tuple = option((), "table: override name -> value or list of values (Cartesian "
                         "product)", kind="table")
    monte_carlo: tuple = option((), "table: override name -> {normal|uniform|lognormal = [a, b], "
                                "relative, axes} (a vector override: relative = true scales it "
                                "by one draw, else each component is drawn, a and b numbers or "
                                "per-component lists; integer overrides are rounded)",
                                kind="table")
    scenario_is_dim: bool = option(False, "the scenario is a dimension (a list was given)")
    prediction: tuple = option(("stock",), "the NMPC's model: 'stock', 'lag_aware' "
                               "(quadjax.MotorLagModel), 'ground_effect' (quadjax."
                               "GroundEffectModel above the deck) or 'delay_aware', or a list "
                               "(dimension 'prediction')", kind="names")
    prediction_is_dim: bool = option(False, "the prediction is a dimension (a list was given)")
    fleet: int = option(0, "vehicles per run: each run is a quadjax.fleet of that many on one "
                        "deck (0: single-vehicle runs; the fleet's settings, e.g. separation or "
                        "slot_gap, become grid and monte_carlo names)", low=0)
    mission: str = option("landing", "a fleet's mission (with fleet only)", choices=MISSIONS)
    scheme: str = option("priority", "a fleet's coordination (with fleet only)", choices=SCHEMES)
    sim: SimConfig = config_field(SWEEP_SIM, "the closed loop and its solver: a [sim] table and "
                                  "its [sim.solver] (the steps and the horizon are the sweep's)")

    def __post_init__(self):
        # the declared options' rules and the rules between them, for a SweepConfig built by hand
        # too (parse_config builds one from a dict or a TOML file and also checks the names,
        # the grid and the draws)
        for name, spec in options(self).items():
            check_value("sweep config:", name, getattr(self, name), spec)
        if not self.scenario:
            raise ValueError("sweep config: 'scenario' is required (" + KEYS["scenario"] + ")")
        if not isinstance(self.sim, SimConfig):
            raise TypeError(f"sweep config: sim = {self.sim!r} must be a quadjax.SimConfig")
        check_fixed("sweep config:", "sim", self.sim, SWEEP_SIM, _FIXED)
        if not self.fleet and (self.mission, self.scheme) != ("landing", "priority"):
            key = "mission" if self.mission != "landing" else "scheme"
            raise ValueError(f"sweep config: {key} = {getattr(self, key)!r} applies to fleets "
                             "only (set fleet = n)")
        if self.fleet and "hover" in self.scenario:
            raise ValueError("sweep config: scenario = 'hover' is not a landing scenario (a fleet "
                             "lands or takes off)")
        ts_swept = dict(self.grid).get("ts")
        if ts_swept is None:
            check_steps("sweep config:", "duration", self.duration, DEFAULTS["ts"])
        for x in ts_swept or ():
            if is_number(x) and x > 0:
                check_steps("sweep config:", f"duration (at grid.ts = {x!r})", self.duration, x)

    # the flat aliases, read from the loop's config
    l1_substeps = property(lambda self: self.sim.l1_substeps, doc="``sim.l1_substeps``")
    plant_substeps = property(lambda self: self.sim.plant_substeps, doc="``sim.plant_substeps``")
    init_iters = property(lambda self: self.sim.init_iters, doc="``sim.init_iters``")
    rti_iters = property(lambda self: self.sim.solver.rti_iters, doc="``sim.solver.rti_iters``")

    def to_dict(self) -> dict:
        """The config in its canonical form, as plain data (what the manifest stores and the
        fingerprint hashes): the aliases of ``[sim]`` flat, the loop's other options under
        ``sim`` only where they differ from a sweep's default, so a config resumes the directory
        of the same config written either way."""
        out = dict(
            scenario=list(self.scenario) if self.scenario_is_dim else self.scenario[0],
            duration=self.duration,
            horizon=list(self.horizon),
            samples=self.samples,
            seed=self.seed,
            chunk=self.chunk,
            paired=self.paired,
            dtype=self.dtype,
            **{name: getattr(self, name) for name in SIM_ALIASES},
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
        sim = differences(self.sim, SWEEP_SIM, skip=SIM_ALIASES.values())  # the aliases: above
        if sim:
            out["sim"] = sim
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


#: the keys of a sweep config file and what each means (read from the declarations), in order
KEYS = {
    **{name: describe(SweepConfig, name) for name in ("scenario", "duration", "horizon",
                                                       "prediction", "samples", "seed", "chunk",
                                                       "paired", "dtype")},
    **{name: alias_help(SWEEP_SIM, name, path, "sim") for name, path in SIM_ALIASES.items()},
    **{name: options(SweepConfig)[name].doc for name in ("weights", "grid", "monte_carlo")},
    **{name: describe(SweepConfig, name) for name in ("fleet", "mission", "scheme")},
    "sim": configs(SweepConfig)["sim"],
}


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
    cfg = load_table(config, "sweep config", KEYS)
    if "scenario" not in cfg:
        raise ValueError(f"sweep config: 'scenario' is required ({KEYS['scenario']})")
    if cfg.get("dtype") is None:
        cfg["dtype"] = "float64" if jax.config.jax_enable_x64 else "float32"
    own = ("scenario", "duration", "horizon", "prediction", "samples", "seed", "chunk", "paired",
           "dtype", "fleet", "mission", "scheme")
    top = parse(SweepConfig, cfg, "sweep config", only=own)
    names = top["scenario"]
    for n in names:
        if n not in SCENARIOS and n not in FAULT_SCENARIOS:
            known = ", ".join([*SCENARIOS, *FAULT_SCENARIOS])
            _err("scenario", n, f"is not a scenario; known: {known}")
    for v in top.get("prediction", ()):
        if v not in PREDICTIONS:
            _err("prediction", v, f"is not one of {list(PREDICTIONS)}")
    sim = _parse_sim(cfg)
    fleet_n = top.get("fleet", 0)
    mission = top.get("mission", SweepConfig.mission)
    scheme = top.get("scheme", SweepConfig.scheme)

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
        grid_items.append((key, tuple(values)))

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
        if isinstance(cfg["weights"], Mapping):  # a table: the canonical form of sweep.json
            loaded = check_weights(cfg["weights"], "sweep config: weights")
        elif isinstance(cfg["weights"], (str, os.PathLike)):
            try:
                loaded = load_weights(cfg["weights"])
            except ValueError as e:
                raise ValueError(f"sweep config: weights: {e}") from None
        else:
            _err("weights", cfg["weights"], "must be the path of a tuned.json (or a table of "
                 "name = value)", TypeError)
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
    if top.get("samples", SweepConfig.samples) == 1 and mc_items:
        warnings.warn(
            "sweep config: samples = 1 runs the nominal point only; monte_carlo is ignored",
            stacklevel=2,
        )
        mc_items = []
    return SweepConfig(
        **top,
        weights=weights,
        grid=tuple(grid_items),
        monte_carlo=tuple(mc_items),
        scenario_is_dim=isinstance(cfg["scenario"], (list, tuple)),
        prediction_is_dim=isinstance(cfg.get("prediction"), (list, tuple)),
        sim=sim,
    )


def _parse_sim(cfg) -> SimConfig:
    """The sweep's loop: the ``[sim]`` table (its ``[sim.solver]`` nested) and the flat aliases
    (one option given both ways is refused)."""
    table = nest_aliases(cfg, cfg.get("sim", {}), SIM_ALIASES, "sweep config", "sim")
    return parse_tree(SWEEP_SIM, table, "sweep config", "sim.", [f"sim.{k}" for k in _FIXED])


def sweep_inputs(config) -> list:
    """The files a sweep config reads (its TOML, its ``weights``), which ``--force`` never deletes;
    a config that does not load gives what it can (``parse_config`` reports the error)."""
    if isinstance(config, SweepConfig):
        return []
    paths = [config] if isinstance(config, (str, os.PathLike)) else []
    try:
        table = load_table(config, "sweep config", KEYS)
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


#: the fleet settings a fleet sweep may sweep or draw (the scalars of ``fleets.FLEET_SETTINGS``)
FLEET_NAMES = [name for name, st in FLEET_SETTINGS.items() if st.ok is not None]


def build_run(fleet_n, mission, scheme, name, kw):
    """A run: ``scenario(name, ...)``, or of a fleet sweep ``fleet(name, fleet_n, ...)`` (every
    vehicle with the run's overrides and prediction)."""
    if not fleet_n:
        return run_scenario(name, kw)
    kw = dict(kw)
    return fleet(name, fleet_n, mission=mission, scheme=scheme,
                 **PREDICTIONS[kw.pop("prediction", "stock")], **kw)
