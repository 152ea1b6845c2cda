"""Gradient tuning of the controller's weights through the closed loop, and sensitivities.

``tune(config, out=None) -> TuneResult`` minimises a closed-loop objective over a training batch of
scenarios with an optax optimiser, by the exact gradient of the simulated runs (forward mode through
every real-time iteration, the L1, the plant, ground effect and the contact logic), evaluates a
held-out batch before, during and after, and writes ``tuned.json`` (usable by ``scenario(**...)``,
``quadjax reproduce --weights`` and a sweep's ``weights`` key), ``history.json``, ``loss.png`` and
``summary.md``.

Parameters are log-scaled: a tuned array is ``initial * exp(theta)`` with ``theta = 0`` at the start,
so weights stay positive and the optimiser's steps are relative.

``sensitivity(name, wrt, metrics)`` is the forward-mode Jacobian of ``run_metrics`` with respect to
scalar ``scenario()`` overrides, as a labelled ``xarray.DataArray``.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import pathlib
import sys
import time
import warnings
from collections.abc import Mapping

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from tqdm.auto import tqdm

from . import reports, rundir
from .closed_loop import SimConfig, simulate, simulate_core
from .metrics import METRIC_NAMES, run_metrics
from .options import (
    alias_help,
    check_fixed,
    config_field,
    configs,
    describe,
    differences,
    nest_aliases,
    option,
    options,
    parse,
    parse_tree,
)
from .options import check as check_options
from .params import hover_thrust
from .provenance import provenance
from .scenarios import DEFAULTS, SCENARIOS, SETTINGS, override_names, scenario, stack
from .sweeps.config import VECTOR_NAMES, base_value, load_table
from .sweeps.run import CHUNK_RETRIES, compile_cache_options
from .sweeps.store import UNREADABLE, atomic_save, set_aside
from .sweeps.weights import TUNABLE, load_weights
from .validation import check_steps

# optax and matplotlib (through quadjax.plots) are imported where a tuning runs, not at module
# level: ``import quadjax`` imports this module, and after it ``import optax`` takes 8 % and
# ``import quadjax.plots`` 25 % of the time of ``import quadjax`` itself (0.50 s and 1.58 s
# against 6.3 s, medians of 5 fresh processes on the loaded 2-core CPU); xarray likewise (a
# fifth), where ``sensitivity`` builds its DataArray

__all__ = [
    "TUNABLE",
    "TuneConfig",
    "TuneResult",
    "parse_tune_config",
    "tracking_term",
    "effort_term",
    "tracking_objective",
    "tune",
    "make_objective",
    "run_task",
    "load_weights",
    "sensitivity",
]

OBJECTIVES = ("tracking",)
def _err(key, value, rule, kind=ValueError):
    raise kind(f"tune config: {key} = {value!r} {rule}")


#: the loop of a tuning run (its steps set by duration / ts): N = 50, 20 iterations of the first
#: solve, the stage-wise linearisation the gradient runs through
TUNE_SIM = SimConfig(init_iters=20, horizon=50, linearize="stages")
#: the options of the loop and its solver a tune config cannot set, and why
_FIXED = {
    "steps": "is set by the tune config: duration / ts",
    "progress_every": "is set by quadjax tune (its progress bar counts iterations)",
    "max_delay": "is set by the runs (their longest delay)",
    "solver.linearize": "is 'stages' in tuning: the gradient runs through the stage-wise "
    "linearisation",
}
#: the flat keys of a tune config that set options of its ``[sim]`` table (documented aliases; the
#: canonical form, which the run directory's fingerprint hashes, keeps them flat)
SIM_ALIASES = {"horizon": "solver.horizon", "init_iters": "init_iters"}


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """A validated tune config (:func:`parse_tune_config`); its keys are declared once
    (:mod:`quadjax.options`), the parser, the reference of the keys and the errors read them.
    ``sim``: the closed loop of every run (a ``[sim]`` table and its ``[sim.solver]``, or the
    flat aliases ``horizon`` and ``init_iters``)."""

    parameters: tuple = option(("q_far", "q_close"), "the tuned parameters, log-parameterised",
                               kind="names", choices=tuple(TUNABLE))
    objective: str = option("tracking", "the objective", choices=OBJECTIVES)
    effort_weight: float = option(0.1, "weight of the thrust-effort term", low=0.0)
    optimizer: str = option("adam", "an optax optimiser by name (e.g. 'adam', 'sgd', 'lion')")
    learning_rate: float = option(0.1, "step size on the log-parameters", low=0.0, low_open=True)
    iterations: int = option(20, "optimiser steps", low=1)
    duration: float = option(6.0, "seconds simulated per run", low=0.0, low_open=True)
    ts: float = option(DEFAULTS["ts"], SETTINGS["ts"].doc, unit="s", low=0.0, low_open=True)
    gradient: str = option("forward", "forward- or reverse-mode gradient of the closed loop",
                           choices=("forward", "reverse"))
    train: tuple = option((), "table: scenario = name, then overrides; a list value makes one "
                          "run per value (a vector override's: a list of lists); required",
                          kind="table")
    heldout: tuple = option((), "same form as train; never seen by the optimiser", kind="table")
    sim: SimConfig = config_field(TUNE_SIM, "the closed loop of every run: a [sim] table and its "
                                  "[sim.solver] (the steps are duration / ts)")

    def __post_init__(self):
        # the declared options' rules and the rules between them, for a TuneConfig built by hand
        # too (parse_tune_config, which builds one from a dict or a TOML file, also checks the
        # runs)
        check_options(self)
        if not isinstance(self.sim, SimConfig):
            raise TypeError(f"TuneConfig.sim = {self.sim!r} must be a quadjax.SimConfig")
        check_fixed("tune config:", "sim", self.sim, TUNE_SIM, _FIXED)
        check_steps("tune config:", "duration", self.duration, self.ts)

    horizon = property(lambda self: self.sim.horizon, doc="``sim.solver.horizon``")
    init_iters = property(lambda self: self.sim.init_iters, doc="``sim.init_iters``")

    @property
    def steps(self) -> int:
        return int(round(self.duration / self.ts))

    def sim_config(self) -> SimConfig:
        """The loop of every run: ``sim`` with the steps of ``duration / ts``."""
        return dataclasses.replace(self.sim, steps=self.steps)

    def to_dict(self):
        """The config in its canonical form (what ``tuned.json`` records and the run directory's
        fingerprint hashes): the aliases flat, the loop's other options under ``sim`` only where
        they differ from a tuning's default."""
        d = {name: getattr(self, name) for name in options(self)}
        d["train"] = [dict(scenario=s, **kw) for s, kw in self.train]
        d["heldout"] = [dict(scenario=s, **kw) for s, kw in self.heldout]
        d["parameters"] = list(self.parameters)
        d.update({name: getattr(self, name) for name in SIM_ALIASES})
        sim = differences(self.sim, TUNE_SIM, skip=SIM_ALIASES.values())
        if sim:
            d["sim"] = sim
        return d


#: the keys of a tune config file and what each means (read from the declarations)
_TOP = {
    **{name: describe(TuneConfig, name) for name in ("parameters", "objective", "effort_weight",
                                                     "optimizer", "learning_rate", "iterations")},
    "horizon": alias_help(TUNE_SIM, "horizon", SIM_ALIASES["horizon"], "sim"),
    **{name: describe(TuneConfig, name) for name in ("duration", "ts")},
    "init_iters": alias_help(TUNE_SIM, "init_iters", SIM_ALIASES["init_iters"], "sim"),
    "gradient": describe(TuneConfig, "gradient"),
    **{name: options(TuneConfig)[name].doc for name in ("train", "heldout")},
    "sim": configs(TuneConfig)["sim"],
}


def _runs(key, table):
    if not isinstance(table, Mapping):
        _err(key, table, "must be a table: scenario = name, then overrides", TypeError)
    table = dict(table)
    name = table.pop("scenario", None)
    if not isinstance(name, str):
        _err(f"{key}.scenario", name, "must be one scenario name (a set's runs share one scenario)",
             TypeError)
    if name not in SCENARIOS:
        _err(f"{key}.scenario", name, f"is not a scenario; known: {', '.join(SCENARIOS)}")
    known = override_names()
    for k in table:
        if k not in known:
            raise ValueError(
                f"tune config: {key}.{k} is not a scenario() override; known: {', '.join(known)}"
            )

    def several(k, v):  # a list of values (one run each); a vector override's value is a list
        if not isinstance(v, list):
            return False
        if _is_vector(k, name):
            return bool(v) and all(isinstance(e, list) for e in v)
        return True

    lists = {k: v for k, v in table.items() if several(k, v)}
    for k, v in lists.items():
        if not v:
            _err(f"{key}.{k}", v, "is an empty list: the set would have no run")
        if len({json.dumps(e) for e in v}) < len(v):
            _err(f"{key}.{k}", v, "lists a value twice (the run would count twice)")
    fixed = {k: v for k, v in table.items() if k not in lists}
    runs = []
    for combo in itertools.product(*lists.values()) if lists else [()]:
        runs.append((name, dict(fixed, **dict(zip(lists, combo, strict=True)))))
    return tuple(runs)


def _is_vector(k, name) -> bool:
    """Whether the override ``k`` takes a vector (its value in ``name`` is one): then a list of
    numbers is one value, a list of lists one run per value."""
    if k in VECTOR_NAMES:
        return True
    try:
        return np.ndim(base_value(k, name)) > 0
    except (KeyError, TypeError, ValueError):
        return False


def _is_optimizer(name, learning_rate) -> bool:
    """Whether ``optax.<name>(learning_rate)`` is a ``GradientTransformation`` (an optimiser, not
    one of optax's other functions)."""
    import optax

    fn = getattr(optax, name, None) if isinstance(name, str) and not name.startswith("_") else None
    if not callable(fn) or isinstance(fn, type):
        return False
    try:
        made = fn(learning_rate)
    except Exception:  # e.g. optax.apply_updates(0.1): not an optimiser
        return False
    return isinstance(made, optax.GradientTransformation)


def parse_tune_config(config) -> TuneConfig:
    """Validate a tune config.

    Args:
      config: a ``TuneConfig`` (returned as it is), a dict, or the path of a TOML file, with the
        keys ``parameters`` (names of ``TUNABLE``), ``objective``, ``effort_weight``,
        ``optimizer`` (an optax optimiser's name), ``learning_rate``, ``iterations``,
        ``horizon``, ``duration``, ``ts``, ``init_iters``, ``gradient`` (``"forward"`` or
        ``"reverse"``), ``train`` (required) and ``heldout`` (tables: ``scenario = name``, then
        ``scenario()`` overrides; a list value makes one run per value).

    Returns:
      The ``TuneConfig`` (every run of ``train`` and ``heldout`` built once to check it).

    Raises:
      ValueError, TypeError: naming the key, the value and the rule (unknown keys or names,
        wrong types, out-of-range numbers, a tuned parameter also fixed in a run), before
        anything is compiled. A held-out set equal to the training set warns.
    """
    if isinstance(config, TuneConfig):
        return config
    cfg = load_table(config, "tune config", _TOP)
    scalars = {name: spec.default for name, spec in options(TuneConfig).items()
               if spec.kind != "table"}
    scalars.update(parse(TuneConfig, cfg, "tune config", only=list(scalars)))
    params = scalars["parameters"]
    table = nest_aliases(cfg, cfg.get("sim", {}), SIM_ALIASES, "tune config", "sim")
    sim = parse_tree(TUNE_SIM, table, "tune config", "sim.", [f"sim.{k}" for k in _FIXED])
    if not _is_optimizer(scalars["optimizer"], scalars["learning_rate"]):
        _err("optimizer", scalars["optimizer"],
             "is not an optax optimiser (e.g. 'adam', 'sgd', 'adamw', 'lion')")
    if "train" not in cfg:
        raise ValueError("tune config: a [train] table is required (scenario = name, overrides)")
    train = _runs("train", cfg["train"])
    heldout = _runs("heldout", cfg["heldout"]) if "heldout" in cfg else ()
    for key, runs in (("train", train), ("heldout", heldout)):
        for s, kw in runs:
            for p in params:
                if p in kw:
                    _err(f"{key}.{p}", kw[p], "is a tuned parameter: it cannot also be fixed")
            try:
                scenario(s, ts=scalars["ts"], **kw)
            except (ValueError, TypeError) as e:
                raise type(e)(f"tune config: {key} run {dict(scenario=s, **kw)}: {e}") from None
    if heldout and sorted(map(repr, heldout)) == sorted(map(repr, train)):
        warnings.warn(
            "tune config: the held-out set equals the training set; its objective says nothing "
            "about generalisation",
            stacklevel=2,
        )
    return TuneConfig(train=train, heldout=heldout, sim=sim, **scalars)


# ---------------------------------------------------------------------------------------------------
# the objective


def tracking_term(tr):
    """Mean over the run of ``|p - p_ref|^2 / |p(0) - p_ref(0)|^2`` (one ``Trajectory``)."""
    d0 = jnp.sum((tr.x[0, :3] - tr.p_ref[0]) ** 2)
    return jnp.mean(jnp.sum((tr.x[:, :3] - tr.p_ref) ** 2, axis=-1)) / d0


def effort_term(tr, model):
    """Mean over the run of ``|u - u_hover|^2 / u_hover^2`` of the applied command."""
    hover = hover_thrust(model)
    return jnp.mean(jnp.sum((tr.u_applied - hover) ** 2, axis=-1)) / hover**2


def tracking_objective(tr, sc, effort_weight):
    """The ``"tracking"`` objective of one run: ``tracking_term + effort_weight * effort_term``."""
    return tracking_term(tr) + effort_weight * effort_term(tr, sc.model)


def _get(sc, path):
    obj = sc
    for p in path:
        obj = getattr(obj, p)
    return obj


def _apply(batch, theta, base):
    """The batch with every tuned field set to ``base * exp(theta)``."""
    names = list(theta)
    return eqx.tree_at(
        lambda s: [_get(s, TUNABLE[n][0]) for n in names],
        batch,
        [base[n] * jnp.exp(theta[n])[None] for n in names],  # (B, ...) x (1, ...)
    )


def _batch(config, runs):
    return stack([scenario(s, ts=config.ts, **kw) for s, kw in runs])


def _objective_fn(config, batch):
    """``theta -> (J, per-run J)``; ``batch``'s tuned fields are the base values."""
    sim = config.sim_config().resolve(batch.nmpc.prediction_model, batch.x0.dtype)  # kernel
    # choices before tracing
    base = {n: _get(batch, TUNABLE[n][0]) for n in config.parameters}

    def objective(theta):
        sc = _apply(batch, theta, base)

        def one(s):
            return tracking_objective(simulate_core(s, sim), s, config.effort_weight)

        per_run = jax.vmap(one)(sc)
        return jnp.mean(per_run), per_run

    return objective


_GRADIENTS = {}


def make_gradient(config):
    """``(theta0, unravel, grad_fn)`` of the training objective of ``config``: ``theta0`` the flat
    log-parameters at the start (zeros), ``grad_fn(theta) -> (dJ/dtheta, (J, per-run J))``, jitted,
    forward or reverse mode as ``config.gradient`` says. Cached per config, so a second call (a
    finite-difference check, a second tuning run) reuses the compiled function."""
    config = parse_tune_config(config)
    key = (json.dumps(config.to_dict(), sort_keys=True, default=str), tracking_objective)
    if key in _GRADIENTS:
        return _GRADIENTS[key]
    train = _batch(config, config.train)
    objective = _objective_fn(config, train)
    theta0 = {n: jnp.zeros_like(_get(train, TUNABLE[n][0])[0]) for n in config.parameters}
    flat0, unravel = ravel_pytree(theta0)

    def f(flat):
        J, per_run = objective(unravel(flat))
        return J, (J, per_run)

    diff = jax.jacfwd if config.gradient == "forward" else jax.grad
    _GRADIENTS[key] = (flat0, unravel, eqx.filter_jit(diff(f, has_aux=True)))
    return _GRADIENTS[key]


_OBJECTIVES = {}


def make_objective(config):
    """``(theta0, unravel, objective_fn)`` of ``config``'s training runs without the gradient:
    ``objective_fn(theta) -> (J, per-run J)``, jitted, cached per config (the held-out
    objective of a tuning is this function of a config whose train runs are the held-out ones)."""
    config = parse_tune_config(config)
    key = (json.dumps(config.to_dict(), sort_keys=True, default=str), tracking_objective)
    if key not in _OBJECTIVES:
        train = _batch(config, config.train)
        objective = _objective_fn(config, train)
        theta0 = {n: jnp.zeros_like(_get(train, TUNABLE[n][0])[0]) for n in config.parameters}
        flat0, unravel = ravel_pytree(theta0)
        _OBJECTIVES[key] = (flat0, unravel, eqx.filter_jit(lambda fl: objective(unravel(fl))))
    return _OBJECTIVES[key]


def run_task(config, which: str, index: int, flat, x64: bool = True, cache=None):
    """One run of a tuning, alone: the task a Dask worker runs for ``tune(..., client=)``.

    Args:
      config: the ``TuneConfig``.
      which: ``"train"`` (the run's objective and its gradient) or ``"heldout"`` (the objective).
      index: the run's position in ``config.train`` / ``config.heldout``.
      flat: the flat log-parameters (numpy) at which to evaluate.
      x64: the client's ``jax_enable_x64`` (a worker process starts in float32).
      cache: ``sweeps.compile_cache_options()`` of the client (workers that share its disk reuse
        its compiled programs), applied before anything compiles.

    Returns:
      ``(J, gradient)`` (a float and a numpy array; the gradient is ``None`` for a held-out run).
      The same value as the run's lane of the batched objective to round-off, not to the bit: a
      batch of one lane differs from a lane of a batch in the last bits.
    """
    jax.config.update("jax_enable_x64", x64)
    for name, value in (cache or {}).items():
        if getattr(jax.config, name) != value:
            jax.config.update(name, value)
    config = parse_tune_config(config)
    runs = config.train if which == "train" else config.heldout
    alone = dataclasses.replace(config, train=(runs[index],), heldout=())
    theta = jnp.asarray(flat)
    if which == "train":
        g, (J, _) = make_gradient(alone)[2](theta)
        return float(J), np.asarray(g)
    J, _ = make_objective(alone)[2](theta)
    return float(J), None


def _on_cluster(client, config, which, flat):
    """``(J, gradient or None)`` of the mean over ``which``'s runs, each run a task of
    :func:`run_task` (a killed worker's task is rerun)."""
    cache = compile_cache_options()
    x64 = bool(jax.config.jax_enable_x64)
    runs = config.train if which == "train" else config.heldout
    futures = [
        client.submit(run_task, config, which, i, np.asarray(flat), x64, cache, pure=False,
                      retries=CHUNK_RETRIES)
        for i in range(len(runs))
    ]
    results = client.gather(futures)
    J = float(np.mean([j for j, _ in results]))
    if which != "train":
        return J, None
    return J, np.mean(np.stack([g for _, g in results]), axis=0)


@dataclasses.dataclass
class TuneResult:
    """What ``tune`` found: ``params`` (name -> tuned array, numpy), ``initial`` (the same at
    the start), ``history`` (per iteration: train J, held-out J, gradient norm), ``best_iteration``,
    ``train_before`` / ``train_after`` and ``heldout_before`` / ``heldout_after`` objectives."""

    params: dict
    initial: dict
    history: list
    best_iteration: int
    train_before: float
    train_after: float
    heldout_before: float | None
    heldout_after: float | None
    stopped: str | None = None

    def weights(self) -> dict:
        """The tuned values as ``scenario()`` overrides (lists of floats / floats)."""
        return {k: np.asarray(v).tolist() for k, v in self.params.items()}


def _write_json(path, data):
    tmp = path.with_name(".tmp-" + path.name)
    tmp.write_text(json.dumps(data, indent=2))
    os.replace(tmp, path)


#: the file of ``tune``'s state after each iteration, from which the same tuning resumes
CHECKPOINT = "checkpoint.npz"


def _previous(path):
    return path.with_name(path.stem + ".previous" + path.suffix)


def _write_checkpoint(path, run_id, next_iteration, flat, state, best, history):
    """The iterate, the optimiser's state, the best iterate and the history before iteration
    ``next_iteration``, written atomically (a reader sees the whole file or the previous one);
    the checkpoint before it is kept as ``checkpoint.previous.npz``, to resume from when this one
    does not load."""
    if path.is_file():
        os.replace(path, _previous(path))
    leaves = jax.tree_util.tree_leaves(state)
    meta = dict(run_id=run_id, next_iteration=next_iteration, best_objective=best[0],
                best_iteration=best[1], history=history, n_state=len(leaves))
    atomic_save(path, dict(
        meta=np.asarray(json.dumps(meta)),
        flat=np.asarray(flat),
        best_flat=np.asarray(best[2]),
        **{f"state_{k}": np.asarray(leaf) for k, leaf in enumerate(leaves)},
    ))


def _read_checkpoint(path, run_id, state0):
    """``(next iteration, flat, optimiser state, best, history)`` of the tuning ``run_id`` from
    ``path``; ``None`` when there is none, or it is another tuning's (a different config). A
    checkpoint that does not load (truncated, garbage) is set aside (``*.corrupt``, said on
    stderr) and the one before it (``checkpoint.previous.npz``) read instead; with neither the
    tuning starts over, with a warning."""
    for candidate in (path, _previous(path)):
        if not candidate.is_file():
            continue
        try:
            resumed = _load_checkpoint(candidate, run_id, state0)
        except UNREADABLE as e:
            set_aside(candidate, e, "tune")
            continue
        if candidate != path and resumed is not None:
            print(f"tune: resuming from {candidate.name}, one iteration earlier", file=sys.stderr)
        return resumed
    if any(path.parent.glob(path.name + ".corrupt*")):
        warnings.warn("tune: no checkpoint loads; the tuning starts over", stacklevel=3)
    return None


def _load_checkpoint(path, run_id, state0):
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        if meta["run_id"] != run_id:
            return None
        leaves, tree = jax.tree_util.tree_flatten(state0)
        if meta["n_state"] != len(leaves):
            return None
        state = jax.tree_util.tree_unflatten(
            tree, [jnp.asarray(z[f"state_{k}"], leaf.dtype) for k, leaf in enumerate(leaves)]
        )
        flat, best_flat = jnp.asarray(z["flat"]), jnp.asarray(z["best_flat"])
    best_j = meta["best_objective"]
    best = (math.inf if best_j is None else best_j, meta["best_iteration"], best_flat)
    return meta["next_iteration"], flat, state, best, meta["history"]


def tune(config, out=None, *, progress: bool = True, client=None) -> TuneResult:
    """Tune ``config.parameters`` by gradient (see the module docstring).

    Args:
      config: a ``TuneConfig``, a dict or a TOML path (``parse_tune_config``).
      out: a directory for ``tuned.json`` (rewritten with the best weights so far after every
        iteration), ``history.json``, ``loss.png`` and ``summary.md``
        (``reports.tune_summary``), and ``checkpoint.npz`` (the iterate, the optimiser's state,
        the best iterate and the history after every iteration): the same config tuned into the
        same ``out`` again resumes from it, to the bit of a run never interrupted (another
        config starts afresh). ``None`` writes nothing.
      progress: a tqdm bar (train and held-out objectives) on stderr.
      client: a ``dask.distributed.Client``: every iteration's gradient is the mean of one task
        per training run (:func:`run_task`, retried when a worker dies), the held-out objective
        likewise; the optimiser stays here. The objectives and gradients equal the local ones to
        round-off, not to the bit (docs/tuning.md). ``None``: one vmapped, compiled call here.

    Returns:
      The ``TuneResult``: the best iterate's parameters (by training objective), the initial
      ones, the history (per iteration: train and held-out objective, gradient norm, time) and
      the objectives before and after.

    Raises:
      ValueError, TypeError: a bad config (``parse_tune_config``), before anything is compiled.
      FloatingPointError: a non-finite objective or gradient, naming the iteration and the
        parameter, after the best weights so far are on disk.
    """
    import optax
    config = parse_tune_config(config)
    train = _batch(config, config.train)
    held = _batch(config, config.heldout) if config.heldout else None
    flat0, unravel, grad_fn = make_gradient(config)
    held_fn = None
    if client is not None:
        def grad_fn(fl):  # noqa: F811 (the cluster's gradient, same contract)
            J, g = _on_cluster(client, config, "train", fl)
            return g, (J, None)

        if held is not None:
            held_fn = lambda fl: _on_cluster(client, config, "heldout", fl)[0]  # noqa: E731
    elif held is not None:
        held_obj = _objective_fn(config, held)
        held_fn = eqx.filter_jit(lambda flat: held_obj(unravel(flat))[0])

    opt = getattr(optax, config.optimizer)(config.learning_rate)
    state = opt.init(flat0)
    flat = flat0
    base = {n: np.asarray(_get(train, TUNABLE[n][0])[0]) for n in config.parameters}
    out = None if out is None else pathlib.Path(out)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    history, best = [], (math.inf, 0, flat0)
    stopped = None
    first = 0
    run_id = rundir.fingerprint(config.to_dict())
    resumed = None if out is None else _read_checkpoint(out / CHECKPOINT, run_id, state)
    if resumed is not None:  # the same tuning, interrupted: go on from its last iteration
        first, flat, state, best, history = resumed
    t0 = time.perf_counter() - (history[-1]["time_s"] if history else 0.0)

    def values(fl):
        th = unravel(fl)
        return {n: base[n] * np.exp(np.asarray(th[n])) for n in config.parameters}

    origin = provenance()

    def save_best():
        if out is not None:
            _write_json(
                out / "tuned.json",
                dict(
                    weights={k: np.asarray(v).tolist() for k, v in values(best[2]).items()},
                    iteration=best[1],
                    train_objective=best[0] if math.isfinite(best[0]) else None,
                    config=config.to_dict(),
                    provenance=origin,
                ),
            )

    # one gradient per iterate: iterations 0 .. config.iterations (the last one judges the final
    # weights), so the bar's total is iterations + 1 evaluations; the first one compiles
    name = "tune" if not first else f"tune (resumed at iteration {first})"
    bar = tqdm(
        range(first, config.iterations + 1),
        desc=f"{name}: compiling the gradient",
        unit="gradient",
        initial=first,
        total=config.iterations + 1,
        disable=not progress,
    )
    for i in bar:
        g, (J, _) = grad_fn(flat)
        if i == first:
            bar.set_description(name)
        J = float(J)
        g = np.asarray(g)
        H = float(held_fn(flat)) if held_fn is not None else None
        g_named = unravel(jnp.asarray(g))
        bad = [n for n in config.parameters if not np.all(np.isfinite(np.asarray(g_named[n])))]
        if math.isfinite(J) and J < best[0]:
            best = (J, i, flat)
            save_best()
        if not math.isfinite(J) or bad:
            stopped = (
                f"iteration {i}: non-finite "
                + ("objective" if not math.isfinite(J) else f"gradient of {', '.join(bad)}")
                + f"; the best weights so far (iteration {best[1]}) are kept"
            )
            save_best()
            if out is not None:
                _write_json(
                    out / "history.json", dict(history=history, stopped=stopped, provenance=origin)
                )
            raise FloatingPointError("tune: " + stopped)
        history.append(
            dict(
                iteration=i,
                train=J,
                heldout=H,
                grad_norm=float(np.linalg.norm(g)),
                time_s=time.perf_counter() - t0,
            )
        )
        bar.set_postfix(train=f"{J:.4g}", heldout="-" if H is None else f"{H:.4g}")
        if i == config.iterations:
            break
        updates, state = opt.update(jnp.asarray(g), state, flat)
        flat = optax.apply_updates(flat, updates)
        if out is not None:
            _write_checkpoint(out / CHECKPOINT, run_id, i + 1, flat, state, best, history)
    result = TuneResult(
        params=values(best[2]),
        initial={n: base[n] for n in config.parameters},
        history=history,
        best_iteration=best[1],
        train_before=history[0]["train"],
        train_after=best[0],
        heldout_before=history[0]["heldout"],
        heldout_after=history[best[1]]["heldout"],
        stopped=stopped,
    )
    if out is not None:
        _write_json(
            out / "history.json",
            dict(history=history, config=config.to_dict(), provenance=origin),
        )
        _loss_plot(history, out / "loss.png")
        (out / "summary.md").write_text(reports.tune_summary(config, result))
    return result


def _loss_plot(history, path):
    from .plots import plt

    fig, ax = plt.subplots(figsize=(6, 4))
    it = [h["iteration"] for h in history]
    ax.plot(it, [h["train"] for h in history], "o-", label="train")
    if history[0]["heldout"] is not None:
        ax.plot(it, [h["heldout"] for h in history], "s--", label="held out")
    ax.set(xlabel="iteration", ylabel="objective", title="closed-loop objective")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------
# sensitivities

#: the metrics :func:`sensitivity` differentiates by default: those that vary continuously
SENSITIVITY_METRICS = (
    "steady_altitude_error_m",
    "max_overshoot_m",
    "settling_time_s",
    "final_position_error_m",
    "max_tilt_deg",
    "touchdown_speed_mps",
    "event_time_s",
)


def sensitivity(name, wrt, metrics=None, *, config=None, on_start=None, **overrides):
    """``d metric / d parameter`` of one closed-loop run, forward mode, as an ``xarray.DataArray``
    with dimensions ``(metric, parameter)`` (coordinate ``value``: the metrics themselves).

    ``name``: a scenario of ``SCENARIOS``; ``wrt``: scalar ``scenario()`` overrides (``rho``,
    ``speed``, ``mass_factor``, ``l1_cutoff``, ``plant_drag``, ...), taken at their values in
    ``overrides`` or the scenario's own, each once; ``metrics``: names of ``run_metrics``
    (default: the continuous ones, ``SENSITIVITY_METRICS``), checked before tracing.
    ``config``: a ``SimConfig`` (default 6 s, N = 50). Metrics that are piecewise
    constant (``outcome``, ``solver_failures``) have derivative 0. A metric whose value is NaN (a
    settling time of "never", the touchdown speed of a run that never touched down) has NaN
    derivatives: it is undefined at the point, not insensitive to the parameters.
    ``on_start``: ``None`` or a function of no arguments called once every name is checked,
    before the compile (the command line says it is compiling).
    """
    import xarray as xr

    if name not in SCENARIOS:
        raise ValueError(f"sensitivity: unknown scenario {name!r}; known: {', '.join(SCENARIOS)}")
    wrt = [wrt] if isinstance(wrt, str) else list(wrt)
    if not wrt:
        raise ValueError("sensitivity: wrt is empty; name at least one scenario() override")
    known = override_names()
    for w in wrt:
        if w not in known:
            raise ValueError(
                f"sensitivity: {w!r} is not a scenario() override; known: {', '.join(known)}"
            )
    if len(set(wrt)) < len(wrt):
        raise ValueError(f"sensitivity: wrt names a parameter twice: {wrt}")
    metrics = (
        list(SENSITIVITY_METRICS)
        if metrics is None
        else ([metrics] if isinstance(metrics, str) else list(metrics))
    )
    for k in metrics:
        if k not in METRIC_NAMES:
            raise ValueError(
                f"sensitivity: unknown metric {k!r}; known: {', '.join(METRIC_NAMES)}"
            )
    point = {}
    for w in wrt:
        v = overrides.get(w, base_value(w, name))
        if isinstance(v, (bool, str)) or v is None or np.ndim(v) != 0:
            raise ValueError(
                f"sensitivity: {w!r} = {v!r} is not a scalar number (a switch, a choice or a "
                f"vector); differentiate with respect to scalar overrides"
            )
        point[w] = float(v)
    config = config or SimConfig(steps=600, horizon=50, init_iters=20)
    rest = {k: v for k, v in overrides.items() if k not in wrt}
    scenario(name, **rest, **point)  # validates the point before tracing

    def f(v):
        sc = scenario(name, **rest, **dict(zip(wrt, v, strict=True)))
        m = run_metrics(simulate(sc, config), sc.ts)
        for k in metrics:
            if k not in m:
                raise ValueError(f"sensitivity: unknown metric {k!r}; known: {list(m)}")
        return jnp.stack([jnp.asarray(m[k], jnp.result_type(float)) for k in metrics])

    v0 = jnp.asarray([point[w] for w in wrt])
    if on_start is not None:
        on_start()
    value, jac = eqx.filter_jit(lambda v: (f(v), jax.jacfwd(f)(v)))(v0)
    value = np.asarray(value)
    # a NaN metric is a constant NaN under jnp.where, whose tangent is 0: undefined, not flat
    jac = np.where(np.isnan(value)[:, None], np.nan, np.asarray(jac))
    da = xr.DataArray(
        jac,
        dims=("metric", "parameter"),
        coords=dict(metric=metrics, parameter=wrt),
        name="sensitivity",
        attrs=dict(scenario=name, at=json.dumps(point)),
    )
    da.coords["value"] = ("metric", value)
    return da
