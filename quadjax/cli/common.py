"""What the commands share: argument checks, scenario groups, the compilation cache, the set-up
line, Dask."""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import socket
import sys
import tomllib

import jax
import numpy as np

from .. import closed_loop
from ..mpc import native
from ..native_model import LIBRARY
from ..ocp import SolverConfig
from ..options import Option, check_value, describe
from ..options import options as options_schema
from ..scenarios import SCENARIOS, stack, structure_groups
from ..sweeps.config import SEED_MAX

#: the example configs shipped with the package (``quadjax list examples``)
EXAMPLES = pathlib.Path(__file__).parent.with_name("examples")

def dtype_name(args) -> str:
    return "float32" if args.float32 else "float64"

def scenario_names(text):
    names = list(SCENARIOS) if not text else text.split(",")
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        raise ValueError(
            f"--scenarios: unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}"
        )
    if len(set(names)) != len(names):
        raise ValueError(f"--scenarios = {text!r} violates the rule: each scenario once")
    return names

#: the commands' own options, declared once (:mod:`quadjax.options`); a command's flag reads its
#: kind, rule and doc from here or from the config it sets (:func:`declared`)
CLI_OPTIONS = {name: dataclasses.replace(spec, name=name) for name, spec in dict(
    duration=Option("float", 10.0, "seconds simulated", low=0.0, low_open=True, unit="s"),
    samples=Option("int", 0, "perturbed runs per scenario (0: the nominal runs only)", low=0),
    seed=Option("int", 0, "seed of the perturbations", low=0, high=SEED_MAX),
    devices=Option("int", 1, "devices the runs are split over (0: every local device)", low=0),
    workers=Option("int", 1, "Dask worker processes on this machine", low=1),
    jobs=Option("int", os.cpu_count() or 1, "builds at once", low=1),
    n=Option("int", 4, "vehicles", low=1),
).items()}

_SAME = object()


def declared(parser, schema, name, default=_SAME, *, doc=None, flag=None, **extra):
    """Add the flag ``--name`` of the option ``name`` of ``schema`` (a config class or a
    ``{name: Option}`` dict such as :data:`CLI_OPTIONS`): its type, choices and help from the
    declaration, with this command's ``default`` and ``doc`` where they differ. :func:`check_args`
    checks its value by the same rule before the command runs (``--horizon = 0 violates the
    rule: an integer >= 1``)."""
    specs = options_schema(schema) if not isinstance(schema, dict) else schema
    spec = specs[name]
    if default is not _SAME:
        spec = dataclasses.replace(spec, default=default)
    if doc is not None:
        spec = dataclasses.replace(spec, doc=doc)
    flag = flag or "--" + name.replace("_", "-")
    kw = dict(default=spec.default, help=describe({name: spec}, name).replace("%", "%%"))
    if spec.kind == "bool":
        kw["action"] = argparse.BooleanOptionalAction
    else:
        kw["type"] = {"int": int, "float": float, "str": str}[spec.kind]
        if spec.choices is not None:
            kw["choices"] = list(spec.choices)
    kw.update(extra)
    action = parser.add_argument(flag, **kw)
    table = parser.get_default("_declared")
    if table is None:
        table = {}
        parser.set_defaults(_declared=table)
    table[action.dest] = (flag, spec)
    return action


def check_args(args) -> None:
    """Check every declared flag's value by its rule (:func:`declared`); a flag left at ``None``
    (not given, where the command has no default) is not checked."""
    for dest, (flag, spec) in (getattr(args, "_declared", None) or {}).items():
        value = getattr(args, dest)
        if value is not None:
            check_value("", flag, value, spec)


def structure_groups_of(items):
    """``[(indices, stacked scenarios)]``, one per pytree structure (a delay-aware controller's
    scenario is another program than the thesis' controller's)."""
    return [(idx, stack([items[i] for i in idx])) for idx in structure_groups(items)]

def simulate_groups(items, config):
    """``simulate_batch`` of each structure group of ``items``; the trajectories stacked back in
    the order of ``items``."""
    parts, where = [], []
    for idx, batch in structure_groups_of(items):
        parts.append(jax.tree.map(np.asarray, closed_loop.simulate_batch(batch, config)))
        where += idx
    inverse = np.argsort(np.asarray(where))
    return jax.tree.map(lambda *a: np.concatenate(a)[inverse], *parts)

#: seconds ``--cluster`` waits for the scheduler to answer
CONNECT_TIMEOUT_S = 10

def check_dask_options(args) -> bool:
    """Validate ``--workers`` / ``--cluster`` before JAX starts; whether the sweep runs on Dask."""
    if args.workers is None and args.cluster is None:
        return False
    option = "--workers" if args.workers is not None else "--cluster"
    if args.workers is not None:
        cores = os.cpu_count() or 1
        if args.workers > cores:
            raise ValueError(
                f"--workers = {args.workers} violates the rule: at most the {cores} core(s) of this "
                "machine (each worker is a process whose XLA uses every core; a larger cluster is "
                "--cluster ADDRESS)"
            )
    if args.devices != 1:
        raise ValueError(
            f"--devices = {args.devices} applies to a sweep in this process; with {option} every "
            "worker runs on its own devices (leave --devices out)"
        )
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ValueError(
            f"{option} needs dask.distributed: pip install 'quadjax[cluster]'"
        ) from None
    if args.cluster is not None:
        from distributed.comm import parse_address, parse_host_port
        from distributed.comm.registry import get_backend

        try:
            scheme, location = parse_address(args.cluster)
            get_backend(scheme)  # an unknown scheme is a ValueError listing the known ones
            if scheme in ("tcp", "tls"):
                parse_host_port(location)
        except ValueError as e:
            raise ValueError(
                f"--cluster = {args.cluster!r} is not a scheduler address such as "
                f"tcp://host:8786 ({e})"
            ) from None
    return True

def dask_client(args):
    """``(client, cluster)``: a ``distributed.Client`` of a local cluster of ``--workers`` processes
    (one thread each; ``cluster`` is it, to close) or of the scheduler at ``--cluster`` (``cluster``
    None); a scheduler that does not answer is a ``ValueError`` naming the address."""
    from distributed import Client, LocalCluster
    from distributed.comm import parse_address, parse_host_port

    if args.workers is not None:
        cluster = LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0"
        )
        return Client(cluster), cluster
    scheme, location = parse_address(args.cluster)
    try:
        if scheme in ("tcp", "tls"):  # a plain probe first: a refused port fails at once
            socket.create_connection(parse_host_port(location), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ValueError(
            f"--cluster = {args.cluster!r}: no Dask scheduler answered there within "
            f"{CONNECT_TIMEOUT_S} s ({e})"
        ) from None
    try:
        return Client(args.cluster, timeout=CONNECT_TIMEOUT_S), None
    except Exception as e:  # whatever answered does not speak Dask's protocol (or timed out)
        raise ValueError(
            f"--cluster = {args.cluster!r}: what answered there is not a Dask scheduler "
            f"(within {CONNECT_TIMEOUT_S} s: {type(e).__name__}: {' '.join(str(e).split())[:200]})"
        ) from None

def parse_value(option, text):
    """A ``NAME=VALUE`` of ``--set`` / ``--vehicle``: the value as TOML reads it (a number, a
    boolean, a list of numbers), else the string."""
    if "=" not in text:
        raise ValueError(f"{option} {text!r} violates the rule: NAME=VALUE")
    name, value = text.split("=", 1)
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return name.strip(), parsed

def scenario_overrides(items, flags=("mission",)):
    """The ``--set NAME=VALUE`` items as ``scenario()`` keywords; a name that is a flag of its
    own (``--mission``) is one line naming the flag."""
    out = dict(parse_value("--set", t) for t in items)
    for name in flags:
        if name in out:
            raise ValueError(f"--set {name}={out[name]}: {name} is a flag of its own "
                             f"(--{name.replace('_', '-')} {out[name]})")
    return out


#: the worlds of ``quadjax fly --world``
WORLDS = ("quadjax", "mujoco", "both")

def cache_dir(no_cache, environ, configured):
    """Where this command's JAX compilation cache is: ``None`` (off: ``--no-cache`` or
    ``QUADJAX_JAX_CACHE=0``), the directory JAX already has (``JAX_COMPILATION_CACHE_DIR``), or
    ``$QUADJAX_JAX_CACHE`` / ``$XDG_CACHE_HOME/quadjax/jax-cli`` / ``~/.cache/quadjax/jax-cli``."""
    env = environ.get("QUADJAX_JAX_CACHE")
    if no_cache or env == "0":
        return None
    if env:
        return env
    if configured:
        return configured
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "quadjax", "jax-cli")

def compile_cache(no_cache: bool):
    """Turn JAX's persistent compilation cache on for this command (a rerun loads the compiled
    programs instead of compiling them; the numbers are the same); returns its directory or None."""
    path = cache_dir(no_cache, os.environ, jax.config.jax_compilation_cache_dir)
    if path is None:
        jax.config.update("jax_enable_compilation_cache", False)
        return None
    if path != jax.config.jax_compilation_cache_dir:
        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path

def kernel_text(dtype) -> tuple[str, bool]:
    """Which kernels the solver runs here, and whether they are the native ones."""
    resolved = SolverConfig().resolve(None, dtype)
    if (resolved.riccati, resolved.integrator) == ("native", "native"):
        return "native C++ kernels (Riccati sweep, quadrotor Jacobians and rollouts)", True
    if jax.default_backend() != "cpu":
        reason = f"the backend is {jax.default_backend()} and they run on the CPU only"
    else:
        reason = native.unavailable_reason() or LIBRARY.unavailable_reason()
        reason = reason or "they disagree with the JAX step on this machine"
    return f"native kernels unavailable ({reason}); the solver runs on the JAX path", False

def report_setup(command, dtype, cache):
    """One line on stderr: the kernels in use (a warning without the native ones) and the cache."""
    text, native_ok = kernel_text(dtype)
    cache_text = f"compilation cache {cache}" if cache else "no compilation cache"
    print(
        f"quadjax {command}: {'' if native_ok else 'warning: '}{text}; {cache_text}",
        file=sys.stderr,
        flush=True,
    )


def out_options(p, what):
    p.add_argument(
        "--force",
        action="store_true",
        help=f"replace a directory holding another run (deletes its contents, never this "
        f"command's inputs); {what}",
    )
    p.add_argument(
        "--no-cache",
        action="store_true",
        help="no persistent compilation cache (default: $QUADJAX_JAX_CACHE or "
        "~/.cache/quadjax/jax-cli; QUADJAX_JAX_CACHE=0 also turns it off)",
    )



def dask_options(p, cluster: str, workers: str) -> None:
    """``--cluster ADDRESS`` / ``--workers N`` (exclusive; :func:`check_dask_options` checks them),
    ``cluster`` and ``workers`` what each does for the command."""
    on = p.add_mutually_exclusive_group()
    on.add_argument("--cluster", metavar="ADDRESS", default=None,
                    help=cluster + " (pip install 'quadjax[cluster]')")
    declared(on, CLI_OPTIONS, "workers", None, doc=workers, metavar="N")


def timed_run(say, runner, spec, transport: str, domain: int):
    """``(result, wall s)`` of a real-time run ``runner(spec, transport, domain, progress)``,
    each side's readiness said (``say``) as it comes."""
    import time

    def progress(what, role):
        if what == "ready":
            say(f"{role} ready")

    t0 = time.perf_counter()
    out = runner(spec, transport, domain, progress=progress)
    return out, time.perf_counter() - t0


def start_realtime_run(args, arguments: dict, cache) -> None:
    """The last checks of a real-time run, then its directory: Cyclone DDS for
    ``--transport dds`` (the extras last: every argument's own error comes first), the run
    directory prepared (``arguments`` its record), the setup line."""
    from .. import rundir

    if args.transport == "dds":
        from ..realtime import transport

        try:
            transport.require_cyclonedds()
        except ImportError as e:
            raise ValueError(str(e)) from None
    rundir.prepare(args.out, "realtime", arguments, force=args.force)
    report_setup("realtime", "float64", cache)
