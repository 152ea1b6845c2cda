"""What the solver benchmarks share: the landing instance, timing, the machine header, Markdown
tables and the one-child-process-per-precision driver.

Used by ``bench_solve.py`` (converged solve vs IPOPT), ``bench_rti_single.py`` (one RTI, horizon
scaling), ``bench_kernels.py`` (native kernels vs jax.numpy), ``bench_batch.py`` (batched
layouts) and ``bench_solver.py`` (all of them in one report), and for the instance by
``bench_ceiling.py`` and ``bench_devices.py``.

Timing: ``time.perf_counter`` around a call and ``jax.block_until_ready`` of its result; medians
everywhere (minimums kept in the JSON); A/B comparisons alternate their calls (``alternate``) so
that the machine's drift hits every variant alike.

``jax_enable_x64`` must be fixed before any array exists, so every precision is measured in a child
process of the calling script (``--precision float64|float32``, which can also be run by hand: it
measures that one precision in the current process); the parent collects the children's JSON and
prints one markdown report (``main``). Nothing here imports jax or quadjax at module level.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]

# ---------------------------------------------------------------------------------------------------
# The benchmark instance (the landing problem)
# ---------------------------------------------------------------------------------------------------
R_VALUES = (
    1000.0,
    1.0,
)  # converged solve: both; the RTI / batch / horizon sections use R_VALUES[0]
TS = 0.01
X0_POS = (2.0, 0.0, 5.0)
XREF_POS = (0.0, 0.0, 0.3)
HORIZON = 100

#: repeats and sizes of every section (each script reads the keys of its own sections)
FULL = dict(
    converge_reps=7,
    ipopt_reps=5,
    rti_calls=100,
    batch_reps=5,
    batch_sizes=(1, 64, 1024),
    horizon_calls=50,
    horizons=(25, 50, 100, 200),
    matmul_reps=5,
    compile_steady=5,
    fresh_compile=True,
)
QUICK = dict(
    converge_reps=3,
    ipopt_reps=2,
    rti_calls=20,
    batch_reps=2,
    batch_sizes=(1, 64),
    horizon_calls=10,
    horizons=(25, 100),
    matmul_reps=2,
    compile_steady=0,
    fresh_compile=False,
)
#: a fresh static config (rtol nudged) is a cache miss for filter_jit and any persistent cache
FRESH_RTOL = 1e-10 * (1 + 1e-6)


def q_far() -> list:
    """Table 5.2's far-phase state weights (used as q and q_terminal), from ``quadjax.nmpc``.

    Imported on use: ``jax_enable_x64`` must be set before quadjax is imported for a measurement."""
    from quadjax.nmpc import TABLE_5_2_Q_FAR

    return list(TABLE_5_2_Q_FAR)


def landing_instance(dtype, r: float = R_VALUES[0], horizon: int = HORIZON):
    """The benchmark instance in ``dtype``: ``(params, ts, x0, xref, weights)``.

    Hover at ``X0_POS`` to hover at ``XREF_POS`` over ``horizon`` steps of ``TS``; ``q =
    q_terminal`` = Table 5.2's far weights, ``r`` on every rotor, ``u_ref`` = hover thrust; the
    Crazyflie preset."""
    import jax.numpy as jnp

    import quadjax as qj

    params = qj.crazyflie()
    x0 = qj.hover_state(X0_POS, dtype)
    xref = jnp.tile(qj.hover_state(XREF_POS, dtype), (horizon + 1, 1))
    q = jnp.asarray(q_far(), dtype)
    u_hover = jnp.full((4,), qj.hover_thrust(params), dtype)
    weights = qj.CostWeights(q, jnp.full((4,), r, dtype), q, u_hover)
    return params, jnp.asarray(TS, dtype), x0, xref, weights


@dataclasses.dataclass(frozen=True)
class Warm:
    """The RTI sections' common start: the r = R_VALUES[0] instance one step into a closed loop,
    warm-started from the shifted converged solution (``warm_start``)."""

    params: Any
    ts: Any
    x0: Any
    xref: Any
    weights: Any
    u_guess: Any


def warm_start(dtype, converged) -> Warm:
    """``Warm`` from the converged solution of the r = R_VALUES[0] instance."""
    import quadjax as qj

    params, ts, _, xref, weights = landing_instance(dtype)
    # x0 = the state one step later, as in a closed loop; u = shift_guess(converged u)
    return Warm(params, ts, converged.x[1], xref, weights, qj.shift_guess(converged.u))


def converged_warm_start(dtype) -> Warm:
    """``warm_start`` from a converged solve of its own (untimed): for a script that does not
    time the converged solve itself."""
    import jax

    import quadjax as qj

    params, ts_, x0, xref, w = landing_instance(dtype)
    sol = jax.block_until_ready(
        qj.solve_ocp(x0, xref, w, params, ts_, qj.SolverConfig(horizon=HORIZON))
    )
    return warm_start(dtype, sol)


def rti_call(warm: Warm, cfg, xref=None, u_guess=None):
    """A zero-argument RTI call of ``solve_ocp`` from the warm start (for timing)."""
    import quadjax as qj

    xref = warm.xref if xref is None else xref
    u_guess = warm.u_guess if u_guess is None else u_guess
    return functools.partial(
        qj.solve_ocp, warm.x0, xref, warm.weights, warm.params, warm.ts, cfg, u_guess
    )


def instance_text() -> str:
    """The instance, one line of the report's header."""
    return (
        f"- instance: x0 = hover_state({X0_POS}), xref = {HORIZON + 1} x hover_state({XREF_POS}), "
        f"q = q_terminal = {q_far()}, u_ref = hover thrust, ts = {TS}, N = {HORIZON}; RTI/batch/horizon "
        f"sections use r = {R_VALUES[0]:g}, warm start = shift_guess(converged u), x0 = converged x[1]"
    )


# ---------------------------------------------------------------------------------------------------
# Timing
# ---------------------------------------------------------------------------------------------------
def log(msg):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def stats(ts):
    return {"median_s": statistics.median(ts), "min_s": min(ts), "n": len(ts), "all_s": list(ts)}


def timed(fn):
    """``(seconds, result)`` of one call, ``jax.block_until_ready`` included."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return time.perf_counter() - t0, out


def repeat(fn, n):
    """``(list of n call times, last result)``."""
    ts, out = [], None
    for _ in range(n):
        t, out = timed(fn)
        ts.append(t)
    return ts, out


def alternate(fns: dict, n: int) -> dict:
    """``{name: list of n call times}``, the calls of ``fns`` alternated (each warmed up first),
    so that drift hits every variant alike."""
    for f in fns.values():
        timed(f)
    ts = {v: [] for v in fns}
    for _ in range(n):
        for v, f in fns.items():
            ts[v].append(timed(f)[0])
    return ts


def result_name(sol):
    import numpy as np

    import quadjax as qj

    for name in ("successful", "max_steps_reached", "nonfinite", "line_search_failed"):
        if bool(np.all(np.asarray(sol.result == getattr(qj.RESULTS, name)))):
            return name
    return "mixed"


# ---------------------------------------------------------------------------------------------------
# Provenance
# ---------------------------------------------------------------------------------------------------
def ensure_worktree(root: Path, commit: str, path: Path) -> Path:
    """A ``git worktree`` of ``commit`` (of the repository at ``root``) at ``path``: the one there
    if it holds that commit, else a new one (an old worktree of another commit is replaced)."""
    sha = subprocess.run(
        ["git", "-C", str(root), "rev-parse", commit], check=True, capture_output=True, text=True
    ).stdout.strip()
    if path.exists():
        have = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        if have == sha:
            return path
        subprocess.run(["git", "-C", str(root), "worktree", "remove", "--force", str(path)],
                       check=True)
    subprocess.run(["git", "-C", str(root), "worktree", "add", "--detach", str(path), sha],
                   check=True, capture_output=True)
    return path


def cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def machine() -> dict:
    import jax
    import jaxlib

    return {
        "cpu_count": os.cpu_count(),
        "processor": platform.processor(),
        "cpu_model": cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "devices": [str(d) for d in jax.devices()],
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        "x64": bool(jax.config.jax_enable_x64),
    }


def start_precision(precision: str, quick: bool) -> tuple:
    """Set ``jax_enable_x64`` for ``precision`` (before any array exists), initialise the backend
    and return ``(plan, dtype, out)`` (``QUICK`` or ``FULL``; ``out`` the result's provenance)."""
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import jax.numpy as jnp

    plan = QUICK if quick else FULL
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    jax.block_until_ready(jnp.ones(3) + 1)  # backend initialisation outside every timed call
    out = {
        "precision": precision,
        "quick": quick,
        "machine": machine(),
        "plan": {k: list(v) if isinstance(v, tuple) else v for k, v in plan.items()},
    }
    return plan, dtype, out


def finish_precision(out: dict) -> dict:
    out["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return out


def header(title: str, results: list) -> list:
    """The report's title and machine / provenance lines."""
    m = results[0]["machine"]
    quick = any(r["quick"] for r in results)
    return [
        title + (" (--quick: few repeats, noisy)" if quick else ""),
        "",
        f"- machine: os.cpu_count()={m['cpu_count']}, platform.processor()={m['processor']!r}, "
        f"cpu model={m['cpu_model']!r}, {m['platform']}",
        f"- python {m['python']}, jax {m['jax']}, jaxlib {m['jaxlib']}, jax.devices()={m['devices']}",
        "- load average at start: "
        + ", ".join(
            f"{r['precision']}: {g(r['machine']['loadavg_start'][0], '.2f')}"
            for r in results
            if r["machine"].get("loadavg_start")
        ),
        instance_text(),
        "- all times are medians of wall time (time.perf_counter + jax.block_until_ready)",
        "",
    ]


# ---------------------------------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------------------------------
def ms(s):
    return "n/a" if s is None else f"{s * 1e3:.3g}" if s * 1e3 < 100 else f"{s * 1e3:.0f}"


def g(x, fmt=".3g"):
    return "n/a" if x is None else format(x, fmt)


def table(header_, rows):
    lines = ["| " + " | ".join(header_) + " |", "|" + "|".join("---" for _ in header_) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def first_call_row(name, first_call_s, steady_s, source) -> dict:
    """A row of section 5 (compile time)."""
    return {
        "solve": name,
        "first_call_s": first_call_s,
        "steady_s": steady_s,
        "compile_s": first_call_s - steady_s,
        "source": source,
    }


def fresh_compile_row(precision, name, f, plan) -> dict:
    """Section 5's row of a fresh-config call ``f``: its first call and the median of
    ``plan["compile_steady"]`` more."""
    t_first, _ = timed(f)
    ts, _ = repeat(f, plan["compile_steady"])
    log(f"{precision} compile {name}: first call {t_first:.2f} s")
    return first_call_row(name, t_first, statistics.median(ts), "fresh config (rtol nudged)")


def compile_section(results: list) -> list:
    """Section 5, the first-call rows of every result (``res["compile"]``)."""
    rows = [
        [
            res["precision"],
            row["solve"],
            f"{row['first_call_s']:.2f}",
            ms(row["steady_s"]),
            f"{row['compile_s']:.2f}",
            row["source"],
        ]
        for res in results
        for row in res.get("compile", [])
    ]
    if not rows:
        return []
    return [
        "## 5. Compile time (first call: trace + compile + one run)",
        "",
        table(
            ["precision", "solve", "first call s", "steady ms", "first - steady s", "measured on"],
            rows,
        ),
        "",
    ]


# ---------------------------------------------------------------------------------------------------
# The driver: one child process per precision
# ---------------------------------------------------------------------------------------------------
def parser(description: str, ipopt: bool = False):
    p = argparse.ArgumentParser(
        description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--quick", action="store_true", help="few repeats, small sizes (smoke test)")
    grp = p.add_mutually_exclusive_group()
    grp.add_argument(
        "--float64",
        dest="precisions",
        action="store_const",
        const=["float64"],
        help="float64 only (default)",
    )
    grp.add_argument(
        "--float32", dest="precisions", action="store_const", const=["float32"], help="float32 only"
    )
    grp.add_argument(
        "--both",
        dest="precisions",
        action="store_const",
        const=["float64", "float32"],
        help="float64 and float32, one child process each",
    )
    grp.add_argument(
        "--precision",
        choices=["float64", "float32"],
        help="measure this precision in THIS process (what the parent runs in its children)",
    )
    p.add_argument("--out", help="write the markdown report here")
    p.add_argument("--json", help="write the raw results (JSON) here")
    if ipopt:
        p.add_argument(
            "--skip-ipopt", action="store_true", help="do not run the CasADi/IPOPT reference"
        )
    return p


def main(argv, script, description, run_precision, render, ipopt=False) -> int:
    """The command line of a benchmark script: ``run_precision(precision, quick, **kw) -> dict``
    in this process (``--precision``) or in one child process of ``script`` per precision, then
    ``render(results) -> str`` printed and written to ``--out``."""
    args = parser(description, ipopt).parse_args(argv)
    kw = {"skip_ipopt": args.skip_ipopt} if ipopt else {}
    results, rc = [], 0
    if args.precision:  # measure in-process
        results.append(run_precision(args.precision, args.quick, **kw))
    else:
        for prec in args.precisions or ["float64"]:
            with tempfile.TemporaryDirectory() as d:
                jpath = os.path.join(d, "res.json")
                cmd = [
                    sys.executable,
                    str(Path(script).resolve()),
                    "--precision",
                    prec,
                    "--json",
                    jpath,
                ]
                cmd += ["--quick"] if args.quick else []
                cmd += ["--skip-ipopt"] if kw.get("skip_ipopt") else []
                log(f"running {prec} child: {' '.join(cmd)}")
                t0 = time.perf_counter()
                proc = subprocess.run(cmd, cwd=str(REPO), stdout=subprocess.DEVNULL)
                log(
                    f"{prec} child finished in {time.perf_counter() - t0:.0f} s (rc={proc.returncode})"
                )
                if proc.returncode != 0 or not os.path.exists(jpath):
                    rc = 1
                    continue
                with open(jpath) as f:
                    results.append(json.load(f))
    report = render(results)
    if rc:
        report += "\n\n**A child process failed; its precision is missing above (see stderr).**\n"
    print(report)
    if args.out:
        Path(args.out).write_text(report + "\n")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results if not args.precision else results[0], f, indent=1)
    return rc
