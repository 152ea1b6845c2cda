#!/usr/bin/env python
"""Solver benchmark: converged solve vs CasADi+IPOPT, RTI latency, batch throughput, horizon scaling,
compile time, in float64 and/or float32.

    python benchmarks/bench_solver.py [--quick] [--float32|--float64|--both] [--out FILE.md] [--json FILE]

``jax_enable_x64`` must be fixed before any array exists, so every precision is measured in a child
process of this same script (``--precision float64|float32``, which can also be run by hand: it measures
that one precision in the current process). The parent collects the children's JSON and prints one
markdown report (all requested precisions as rows of the same tables) and writes it to ``--out``.

``--quick`` cuts the repeats, uses batch sizes up to 64, horizons (25, 100) and takes the compile times
from the warm-up calls, so a smoke test finishes in about two minutes per precision on two loaded cores
(float32 compiles about twice as fast as float64). From pytest::

    from benchmarks.bench_solver import main
    assert main(["--quick", "--float32", "--out", str(tmp_path / "b.md")]) == 0

Timing: ``time.perf_counter`` around a call and ``jax.block_until_ready`` of its result; medians
everywhere (minimums kept in the JSON). Every timed quadjax call goes through the public
``quadjax.solve_ocp`` (argument validation and ``eqx.filter_jit`` dispatch included), except the batch
section, which times ``jax.jit(jax.vmap(solve_ocp))`` (so its B = 1 row is a plain-jit single solve).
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
FLOP_PER_INSTANCE_ITER = 3.3e6  # estimate (per RTI iteration, N = 100), given, not measured
MATMUL_N = 2048
BATCH_NOISE = 0.05  # m, std of the position perturbation of the batched x0s
CHUNKS = (16, 64)  # lanes per block of quadjax.parallel.vmap_chunked in the batch section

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


def _q_far() -> list:
    """Table 5.2's far-phase state weights (used as q and q_terminal), from ``quadjax.nmpc``.

    Imported on use: ``jax_enable_x64`` must be set before quadjax is imported for a measurement."""
    from quadjax.nmpc import TABLE_5_2_Q_FAR

    return list(TABLE_5_2_Q_FAR)


def landing_instance(dtype, r: float = R_VALUES[0], horizon: int = HORIZON):
    """The benchmark instance in ``dtype``: ``(params, ts, x0, xref, weights)`` (also used by
    ``bench_ceiling.py`` and ``bench_devices.py``).

    Hover at ``X0_POS`` to hover at ``XREF_POS`` over ``horizon`` steps of ``TS``; ``q =
    q_terminal`` = Table 5.2's far weights, ``r`` on every rotor, ``u_ref`` = hover thrust; the
    Crazyflie preset."""
    import jax.numpy as jnp

    import quadjax as qj

    params = qj.crazyflie()
    x0 = qj.hover_state(X0_POS, dtype)
    xref = jnp.tile(qj.hover_state(XREF_POS, dtype), (horizon + 1, 1))
    q = jnp.asarray(_q_far(), dtype)
    u_hover = jnp.full((4,), qj.hover_thrust(params), dtype)
    weights = qj.CostWeights(q, jnp.full((4,), r, dtype), q, u_hover)
    return params, jnp.asarray(TS, dtype), x0, xref, weights


def _log(msg):
    print(f"[bench {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _stats(ts):
    return {"median_s": statistics.median(ts), "min_s": min(ts), "n": len(ts), "all_s": list(ts)}


def _cpu_model():
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def _timed(fn):
    """``(seconds, result)`` of one call, ``jax.block_until_ready`` included."""
    import jax

    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return time.perf_counter() - t0, out


def _repeat(fn, n):
    """``(list of n call times, last result)``."""
    ts, out = [], None
    for _ in range(n):
        t, out = _timed(fn)
        ts.append(t)
    return ts, out


def _result_name(sol):
    import numpy as np

    import quadjax as qj

    for name in ("successful", "max_steps_reached", "nonfinite", "line_search_failed"):
        if bool(np.all(np.asarray(sol.result == getattr(qj.RESULTS, name)))):
            return name
    return "mixed"


def _machine() -> dict:
    import jax
    import jaxlib

    return {
        "cpu_count": os.cpu_count(),
        "processor": platform.processor(),
        "cpu_model": _cpu_model(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "devices": [str(d) for d in jax.devices()],
        "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
        "x64": bool(jax.config.jax_enable_x64),
    }


# ---------------------------------------------------------------------------------------------------
# The sections, one precision, in this process
# ---------------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Warm:
    """The RTI sections' common start: the r = R_VALUES[0] instance one step into a closed loop,
    warm-started from the shifted converged solution (``warm_start``)."""

    params: Any
    ts: Any
    x0: Any
    xref: Any
    weights: Any
    u_guess: Any


def warm_start(dtype, converged) -> _Warm:
    import quadjax as qj

    params, ts, _, xref, weights = landing_instance(dtype)
    # x0 = the state one step later, as in a closed loop; u = shift_guess(converged u)
    return _Warm(params, ts, converged.x[1], xref, weights, qj.shift_guess(converged.u))


def bench_converge(precision, dtype, plan, first_call):
    """1. Converged solve from the hover guess, every r of R_VALUES: ``(rows, {r: solution})``."""
    import quadjax as qj

    cfg = qj.SolverConfig(horizon=HORIZON)
    rows, solutions = [], {}
    for r in R_VALUES:
        params, ts_, x0, xref, w = landing_instance(dtype, r)
        f = functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg)
        t_first, sol = _timed(f)
        first_call.setdefault("converge", t_first)
        ts, sol = _repeat(f, plan["converge_reps"])
        solutions[r] = sol
        row = {
            "r": r,
            "first_call_s": t_first,
            **_stats(ts),
            "iterations": int(sol.stats.iterations),
            "result": _result_name(sol),
            "cost": float(sol.cost),
            "dtype": str(sol.u.dtype),
        }
        _log(
            f"{precision} converge r={r}: {row['median_s'] * 1e3:.2f} ms, {row['iterations']} it, "
            f"cost {row['cost']:.10g}"
        )
        rows.append(row)
    return rows, solutions


def bench_ipopt(precision, dtype, plan, converge):
    """1. The same instances solved by the CasADi/IPOPT oracle (``quadjax.testing.ipopt``)."""
    import numpy as np

    ipopt = {"available": False}
    try:
        import casadi  # noqa: F401

        from quadjax.testing.ipopt import build_solver, solve_ipopt

        ipopt["available"] = True
    except ImportError as e:  # casadi missing
        ipopt["error"] = repr(e)
        return ipopt
    t0 = time.perf_counter()
    build_solver(HORIZON)
    ipopt["build_s"] = time.perf_counter() - t0
    rows = []
    for r, qrow in zip(R_VALUES, converge, strict=True):
        params, _, x0, xref, w = landing_instance(dtype, r)
        m, g = float(params.mass), float(params.gravity)
        kw = dict(
            u_ref=np.full(4, m * g / 4.0),
            t_min=float(np.min(np.asarray(params.t_min))),
            t_max=float(np.max(np.asarray(params.t_max))),
        )
        q = np.asarray(_q_far())
        data = (np.asarray(x0, np.float64), np.asarray(xref, np.float64), q, r * np.ones(4), q, TS)
        res = [solve_ipopt(*data, **kw) for _ in range(plan["ipopt_reps"])]
        ts = [x["solve_time_s"] for x in res]
        c = res[-1]["cost"]
        row = {
            "r": r,
            **_stats(ts),
            "iterations": res[-1]["iterations"],
            "status": res[-1]["status"],
            "success": res[-1]["success"],
            "cost": c,
            "rel_cost_diff": (qrow["cost"] - c) / abs(c),
            "time_ratio_ipopt_over_quadjax": statistics.median(ts) / qrow["median_s"],
        }
        _log(
            f"{precision} ipopt r={r}: {row['median_s'] * 1e3:.1f} ms, {row['iterations']} it, "
            f"cost {c:.10g}, rel diff {row['rel_cost_diff']:.2e}"
        )
        rows.append(row)
    ipopt["rows"] = rows
    return ipopt


def _rti_call(warm: _Warm, cfg, xref=None, u_guess=None):
    """A zero-argument RTI call of ``solve_ocp`` from the warm start (for timing)."""
    import quadjax as qj

    xref = warm.xref if xref is None else xref
    u_guess = warm.u_guess if u_guess is None else u_guess
    return functools.partial(
        qj.solve_ocp, warm.x0, xref, warm.weights, warm.params, warm.ts, cfg, u_guess
    )


def bench_rti(precision, plan, warm: _Warm, first_call):
    """2. Single-instance RTI latency, rti_iters = 1 and 2, from the warm start."""
    import quadjax as qj

    rows = []
    for iters in (1, 2):
        f = _rti_call(warm, qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=iters))
        t_first, _ = _timed(f)
        if iters == 1:
            first_call["rti"] = t_first
        ts, sol = _repeat(f, plan["rti_calls"])
        row = {
            "rti_iters": iters,
            "first_call_s": t_first,
            **_stats(ts),
            "iterations": int(sol.stats.iterations),
            "result": _result_name(sol),
            "cost": float(sol.cost),
        }
        _log(
            f"{precision} rti iters={iters}: {row['median_s'] * 1e3:.3f} ms (min {row['min_s'] * 1e3:.3f})"
        )
        rows.append(row)
    return rows


#: (riccati, integrator) of each variant of section 2b; ratios are against all-native
KERNEL_VARIANTS = {
    "native": ("native", "native"),
    "jax sweep": ("jax", "native"),
    "jax integrator": ("native", "jax"),
    "all jax": ("jax", "jax"),
}


def bench_kernels(precision, dtype, plan, warm: _Warm):
    """2b. Native kernels vs jax.numpy (riccati x integrator), calls alternated in this process."""
    import quadjax as qj

    sweep_ab = {"available": qj.mpc.native.available(), "variants": KERNEL_VARIANTS}
    if not sweep_ab["available"]:
        return sweep_ab
    params, ts_, x0, xref, w = landing_instance(dtype)

    def converge(ric, integ):
        cfg = qj.SolverConfig(horizon=HORIZON, riccati=ric, integrator=integ)
        return functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg)

    def rti(ric, integ):
        cfg = qj.SolverConfig(
            horizon=HORIZON, mode="rti", rti_iters=1, riccati=ric, integrator=integ
        )
        return _rti_call(warm, cfg)

    cases = {"converge": converge, "rti": rti}
    n_ab = {"converge": plan["converge_reps"] * 3, "rti": plan["rti_calls"]}
    for name, make in cases.items():
        fns = {v: make(*ri) for v, ri in KERNEL_VARIANTS.items()}
        for f in fns.values():
            _timed(f)
        ts = {v: [] for v in fns}
        for _ in range(n_ab[name]):  # alternate, so drift hits every variant alike
            for v, f in fns.items():
                ts[v].append(_timed(f)[0])
        row = {v: _stats(t) for v, t in ts.items()}
        base = row["native"]["median_s"]
        row["ratio_over_native"] = {v: row[v]["median_s"] / base for v in KERNEL_VARIANTS}
        sweep_ab[name] = row
        _log(
            f"{precision} kernels A/B {name}: "
            + ", ".join(
                f"{v} {row[v]['median_s'] * 1e3:.3f} ms ({row['ratio_over_native'][v]:.2f}x)"
                for v in KERNEL_VARIANTS
            )
        )
    return sweep_ab


def bench_batch(precision, dtype, plan, warm: _Warm, rti_rows):
    """3. Batch RTI throughput, ``jax.jit(jax.vmap(solve_ocp))`` per Jacobian layout and block size.

    The fastest layout at the largest B is the last row (the throughput and FLOP-rate figure)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj
    from quadjax.parallel import vmap_chunked

    def batched_for(linearize, chunk):
        cfg = qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1, linearize=linearize)
        solve = vmap_chunked(
            lambda x, u: qj.solve_ocp(x, warm.xref, warm.weights, warm.params, warm.ts, cfg, u),
            chunk,
        )
        return jax.jit(lambda X, u: solve(X, jnp.broadcast_to(u, (X.shape[0], *u.shape))))

    # (linearize, chunk): all-stage Jacobians as one vmap, or CHUNKS lanes at a time
    # (quadjax.parallel.vmap_chunked); Jacobians inside the jax sweep; stage by stage in a scan
    layouts = [("stages", 0), *(("stages", c) for c in CHUNKS), ("sweep", 0), ("scan", 0)]
    batched_by = {lay: batched_for(*lay) for lay in layouts}
    batch = []
    # every B with the all-stages Jacobians; B >= 16 also the other layouts; chunks below B only
    plan_rows = [(B, lay) for B in plan["batch_sizes"] for lay in layouts]
    plan_rows = [
        (B, lay) for B, lay in plan_rows if lay == ("stages", 0) or (B >= 16 and lay[1] < B)
    ]
    for B, lay in plan_rows:
        lin, chunk = lay
        rng = np.random.default_rng(B)
        X = np.tile(np.asarray(warm.x0, np.float64), (B, 1))
        X[:, :3] += BATCH_NOISE * rng.standard_normal((B, 3))
        X = jnp.asarray(X, dtype)
        f = lambda X=X, lay=lay: batched_by[lay](X, warm.u_guess)
        t_first, _ = _timed(f)
        ts, sol = _repeat(f, plan["batch_reps"])
        med = statistics.median(ts)
        n_ok = int(np.sum(np.asarray(sol.result == qj.RESULTS.successful)))
        row = {
            "B": B,
            "linearize": lin,
            "chunk": chunk,
            "first_call_s": t_first,
            **_stats(ts),
            "solves_per_s": B / med,
            "per_instance_s": med / B,
            "n_successful": n_ok,
            "n_finite_cost": int(np.sum(np.isfinite(np.asarray(sol.cost)))),
        }
        _log(
            f"{precision} batch B={B} {lin} chunk={chunk}: {med * 1e3:.2f} ms/call, "
            f"{B / med:.1f} solves/s"
        )
        batch.append(row)
    # the largest B, in its fastest layout, is the throughput (and FLOP-rate) figure
    biggest = max(r["B"] for r in batch)
    best_big = min((r for r in batch if r["B"] == biggest), key=lambda r: r["median_s"])
    batch.remove(best_big)
    batch.append(best_big)
    b1 = batch[0]["median_s"] if batch[0]["B"] == 1 else None
    for row in batch:
        row["speedup_vs_B1_sequential"] = (b1 * row["B"] / row["median_s"]) if b1 else None
        row["speedup_vs_single_solve_ocp"] = rti_rows[0]["median_s"] * row["B"] / row["median_s"]
    return batch


def bench_flops(precision, dtype, plan, big):
    """3. The estimated FLOP rate of the batch row ``big`` against a measured matmul peak."""
    import jax
    import jax.numpy as jnp

    # machine peak: square matmul in this precision's dtype
    n = MATMUL_N
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), dtype)
    b = jax.random.normal(jax.random.PRNGKey(1), (n, n), dtype)
    mm = jax.jit(jnp.dot)
    jax.block_until_ready(mm(a, b))
    ts, _ = _repeat(lambda: mm(a, b), plan["matmul_reps"])
    peak = 2.0 * n**3 / statistics.median(ts)
    achieved = FLOP_PER_INSTANCE_ITER * big["B"] * 1 / big["median_s"]
    _log(
        f"{precision} flops: achieved ~{achieved / 1e9:.2f} GFLOP/s, matmul peak {peak / 1e9:.1f} GFLOP/s"
    )
    return {
        "B": big["B"],
        "flop_per_instance_iter_estimate": FLOP_PER_INSTANCE_ITER,
        "achieved_flops_estimate": achieved,
        "matmul_n": n,
        "matmul_dtype": str(a.dtype),
        "matmul": _stats(ts),
        "peak_flops_measured": peak,
        "fraction_of_peak": achieved / peak,
    }


def bench_horizon(precision, dtype, plan, warm: _Warm):
    """4. RTI time vs horizon N (the warm start cut or padded with its last input)."""
    import jax.numpy as jnp
    import numpy as np

    import quadjax as qj

    rows = []
    u_np = np.asarray(warm.u_guess)
    for Nh in plan["horizons"]:
        cfg = qj.SolverConfig(horizon=Nh, mode="rti", rti_iters=1)
        uh = (
            u_np[:Nh]
            if Nh <= HORIZON
            else np.concatenate([u_np, np.repeat(u_np[-1:], Nh - HORIZON, 0)])
        )
        uh = jnp.asarray(uh, dtype)
        xr = landing_instance(dtype, horizon=Nh)[3]
        f = _rti_call(warm, cfg, xr, uh)
        t_first, _ = _timed(f)
        ts, _ = _repeat(f, plan["horizon_calls"])
        rows.append({"N": Nh, "first_call_s": t_first, **_stats(ts)})
        _log(f"{precision} horizon N={Nh}: {statistics.median(ts) * 1e3:.3f} ms")
    base = rows[0]
    for row in rows:
        row["ratio_to_first"] = row["median_s"] / base["median_s"]
        row["ratio_over_N_ratio"] = row["ratio_to_first"] / (row["N"] / base["N"])
    return rows


def bench_compile(precision, dtype, plan, warm: _Warm, first_call, converge, rti, batch):
    """5. First-call (trace + compile + one run) times: fresh configs, or the warm-up calls."""
    import quadjax as qj

    rows = []
    if plan["fresh_compile"]:
        # a fresh static config (rtol nudged) is a cache miss for filter_jit and for any persistent cache
        rtol = 1e-10 * (1 + 1e-6)
        params, ts_, x0, xref, w = landing_instance(dtype)
        cfg = qj.SolverConfig(horizon=HORIZON, rtol=rtol)
        fresh = {
            "converge": functools.partial(qj.solve_ocp, x0, xref, w, params, ts_, cfg, None),
            "rti": _rti_call(
                warm, qj.SolverConfig(horizon=HORIZON, mode="rti", rti_iters=1, rtol=rtol)
            ),
        }
        for name, f in fresh.items():
            t_first, _ = _timed(f)
            ts, _ = _repeat(f, plan["compile_steady"])
            steady = statistics.median(ts)
            rows.append(
                {
                    "solve": name,
                    "first_call_s": t_first,
                    "steady_s": steady,
                    "compile_s": t_first - steady,
                    "source": "fresh config (rtol nudged)",
                }
            )
            _log(f"{precision} compile {name}: first call {t_first:.2f} s")
    else:
        steady = {"converge": converge[0]["median_s"], "rti": rti[0]["median_s"]}
        for name in ("converge", "rti"):
            rows.append(
                {
                    "solve": name,
                    "first_call_s": first_call[name],
                    "steady_s": steady[name],
                    "compile_s": first_call[name] - steady[name],
                    "source": "warm-up call (first in process)",
                }
            )
    big = batch[-1]
    rows.append(
        {
            "solve": f"jit(vmap) RTI, B={big['B']}",
            "first_call_s": big["first_call_s"],
            "steady_s": big["median_s"],
            "compile_s": big["first_call_s"] - big["median_s"],
            "source": "warm-up call",
        }
    )
    return rows


def run_precision(precision: str, quick: bool, skip_ipopt: bool = False) -> dict:
    """Every section in ``precision`` in this process (sets ``jax_enable_x64`` first)."""
    import jax

    jax.config.update("jax_enable_x64", precision == "float64")
    import jax.numpy as jnp

    plan = QUICK if quick else FULL
    dtype = jnp.float64 if precision == "float64" else jnp.float32
    jax.block_until_ready(jnp.ones(3) + 1)  # backend initialisation outside every timed call
    out = {
        "precision": precision,
        "quick": quick,
        "machine": _machine(),
        "plan": {k: list(v) if isinstance(v, tuple) else v for k, v in plan.items()},
    }
    first_call = {}  # the first (compiling) call of each solve, for section 5 without fresh_compile
    out["converge"], solutions = bench_converge(precision, dtype, plan, first_call)
    out["ipopt"] = (
        {"available": False} if skip_ipopt else bench_ipopt(precision, dtype, plan, out["converge"])
    )
    warm = warm_start(dtype, solutions[R_VALUES[0]])
    out["rti"] = bench_rti(precision, plan, warm, first_call)
    out["sweep_ab"] = bench_kernels(precision, dtype, plan, warm)
    out["batch"] = bench_batch(precision, dtype, plan, warm, out["rti"])
    out["flops"] = bench_flops(precision, dtype, plan, out["batch"][-1])
    out["horizon"] = bench_horizon(precision, dtype, plan, warm)
    out["compile"] = bench_compile(
        precision, dtype, plan, warm, first_call, out["converge"], out["rti"], out["batch"]
    )
    out["machine"]["loadavg_end"] = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    return out


# ---------------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------------
def _ms(s):
    return "n/a" if s is None else f"{s * 1e3:.3g}" if s * 1e3 < 100 else f"{s * 1e3:.0f}"


def _g(x, fmt=".3g"):
    return "n/a" if x is None else format(x, fmt)


def _table(header, rows):
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def render(results: list) -> str:
    if not results:
        return "# quadjax solver benchmark\n\n(no results)\n"
    m = results[0]["machine"]
    quick = any(r["quick"] for r in results)
    parts = [
        "# quadjax solver benchmark" + (" (--quick: few repeats, noisy)" if quick else ""),
        "",
        f"- machine: os.cpu_count()={m['cpu_count']}, platform.processor()={m['processor']!r}, "
        f"cpu model={m['cpu_model']!r}, {m['platform']}",
        f"- python {m['python']}, jax {m['jax']}, jaxlib {m['jaxlib']}, jax.devices()={m['devices']}",
        "- load average at start: "
        + ", ".join(
            f"{r['precision']}: {_g(r['machine']['loadavg_start'][0], '.2f')}"
            for r in results
            if r["machine"].get("loadavg_start")
        ),
        f"- instance: x0 = hover_state({X0_POS}), xref = {HORIZON + 1} x hover_state({XREF_POS}), "
        f"q = q_terminal = {_q_far()}, u_ref = hover thrust, ts = {TS}, N = {HORIZON}; RTI/batch/horizon "
        f"sections use r = {R_VALUES[0]:g}, warm start = shift_guess(converged u), x0 = converged x[1]",
        "- all times are medians of wall time (time.perf_counter + jax.block_until_ready)",
        "",
    ]

    rows = []
    for res in results:
        ip = {row["r"]: row for row in res["ipopt"].get("rows", [])}
        for row in res["converge"]:
            i = ip.get(row["r"])
            rows.append(
                [
                    res["precision"],
                    f"{row['r']:g}",
                    f"{_ms(row['median_s'])} (n={row['n']})",
                    row["iterations"],
                    row["result"],
                    f"{row['cost']:.10g}",
                    f"{_ms(i['median_s'])} (n={i['n']})" if i else "n/a",
                    i["iterations"] if i else "n/a",
                    f"{i['cost']:.10g}" if i else "n/a",
                    _g(i["rel_cost_diff"], ".2e") if i else "n/a",
                    _g(i["time_ratio_ipopt_over_quadjax"], ".1f") if i else "n/a",
                ]
            )
    parts += [
        "## 1. Converged solve (mode='converge', hover guess) vs CasADi + IPOPT",
        "",
        _table(
            [
                "precision",
                "r",
                "quadjax ms",
                "iters",
                "result",
                "quadjax cost",
                "IPOPT ms (build excl.)",
                "IPOPT iters",
                "IPOPT cost",
                "rel. cost diff (qj-ip)/ip",
                "IPOPT / quadjax time",
            ],
            rows,
        ),
    ]
    builds = [
        f"{r['precision']}: {r['ipopt']['build_s']:.2f} s"
        for r in results
        if r["ipopt"].get("build_s")
    ]
    if builds:
        parts += ["", "IPOPT nlpsol build (excluded above): " + ", ".join(builds)]
    parts.append("")

    rows = [
        [
            res["precision"],
            row["rti_iters"],
            _ms(row["median_s"]),
            _ms(row["min_s"]),
            row["n"],
            row["iterations"],
            row["result"],
            f"{row['cost']:.8g}",
        ]
        for res in results
        for row in res["rti"]
    ]
    parts += [
        "## 2. Real-time iteration, single instance (solve_ocp, N=100, warm start)",
        "",
        _table(
            [
                "precision",
                "rti_iters",
                "median ms",
                "min ms",
                "calls",
                "iterations done",
                "result",
                "cost",
            ],
            rows,
        ),
        "",
    ]

    ab_rows = []
    for res in results:
        ab = res.get("sweep_ab", {})
        for name in ("converge", "rti"):
            if name in ab and "ratio_over_native" in ab[name]:
                r_ = ab[name]
                ab_rows.append(
                    [res["precision"], name]
                    + [
                        f"{_ms(r_[v]['median_s'])} / {_ms(r_[v]['min_s'])} "
                        f"({_g(r_['ratio_over_native'][v], '.2f')}x)"
                        for v in ab["variants"]
                    ]
                    + [r_["native"]["n"]]
                )
    if ab_rows:
        variants_ = next(r["sweep_ab"]["variants"] for r in results if "variants" in r["sweep_ab"])
        parts += [
            "## 2b. Native kernels vs jax.numpy (SolverConfig.riccati, SolverConfig.integrator), "
            "calls alternated in one process",
            "",
            "ms median / min (time over all-native). Variants (riccati, integrator): "
            + "; ".join(f"{v} = {ri}" for v, ri in variants_.items())
            + ".",
            "",
            _table(
                ["precision", "solve", *(f"{v} ms" for v in variants_), "calls"],
                ab_rows,
            ),
            "",
        ]

    rows = []
    for res in results:
        for row in res["batch"]:
            rows.append(
                [
                    res["precision"],
                    row["B"],
                    row.get("linearize", "stages")
                    + (f", {row['chunk']}-lane blocks" if row.get("chunk") else ""),
                    _ms(row["median_s"]),
                    f"{row['solves_per_s']:.1f}",
                    f"{row['per_instance_s'] * 1e6:.0f}",
                    _g(row["speedup_vs_B1_sequential"], ".2f"),
                    _g(row["speedup_vs_single_solve_ocp"], ".2f"),
                    f"{row['n_successful']}/{row['B']}",
                ]
            )
    parts += [
        "## 3. Batch throughput: jax.jit(jax.vmap(solve_ocp)) or, with blocks, "
        "jax.jit(quadjax.parallel.vmap_chunked(solve_ocp, chunk)); RTI rti_iters=1, perturbed x0",
        "",
        _table(
            [
                "precision",
                "B",
                "linearize",
                "ms / call",
                "RTI solves / s",
                "us / instance",
                "speedup vs B x (B=1 call)",
                "speedup vs B x (single solve_ocp)",
                "successful",
            ],
            rows,
        ),
        "",
    ]
    rows = [
        [
            res["precision"],
            res["flops"]["B"],
            f"{res['flops']['achieved_flops_estimate'] / 1e9:.3g}",
            f"{res['flops']['peak_flops_measured'] / 1e9:.3g} ({res['flops']['matmul_dtype']})",
            f"{res['flops']['fraction_of_peak'] * 100:.2g} %",
        ]
        for res in results
    ]
    parts += [
        _table(
            [
                "precision",
                "B",
                "achieved GFLOP/s (ESTIMATE: 3.3 MFLOP / instance-iteration)",
                f"measured peak GFLOP/s ({MATMUL_N}^2 jnp.dot, 2n^3/t)",
                "fraction of peak",
            ],
            rows,
        ),
        "",
        "The achieved rate is an estimate from the assumed 3.3 MFLOP per instance-iteration, "
        "not a counted number; the peak is measured in the row's dtype (float64 for float64).",
        "",
    ]

    rows = [
        [
            res["precision"],
            row["N"],
            _ms(row["median_s"]),
            _ms(row["min_s"]),
            _g(row["ratio_to_first"], ".2f"),
            _g(row["ratio_over_N_ratio"], ".2f"),
        ]
        for res in results
        for row in res["horizon"]
    ]
    parts += [
        "## 4. RTI time vs horizon (solve_ocp, rti_iters=1)",
        "",
        _table(
            ["precision", "N", "median ms", "min ms", "ratio to first N", "ratio / (N / N_first)"],
            rows,
        ),
        "",
        "ratio / (N / N_first) = 1 means linear; < 1 means fixed per-call overhead.",
        "",
    ]

    rows = [
        [
            res["precision"],
            row["solve"],
            f"{row['first_call_s']:.2f}",
            _ms(row["steady_s"]),
            f"{row['compile_s']:.2f}",
            row["source"],
        ]
        for res in results
        for row in res["compile"]
    ]
    parts += [
        "## 5. Compile time (first call: trace + compile + one run)",
        "",
        _table(
            ["precision", "solve", "first call s", "steady ms", "first - steady s", "measured on"],
            rows,
        ),
        "",
    ]
    return "\n".join(parts)


# ---------------------------------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------------------------------
def _parser():
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--quick", action="store_true", help="few repeats, B <= 64 (smoke test)")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--float64",
        dest="precisions",
        action="store_const",
        const=["float64"],
        help="float64 only (default)",
    )
    g.add_argument(
        "--float32", dest="precisions", action="store_const", const=["float32"], help="float32 only"
    )
    g.add_argument(
        "--both",
        dest="precisions",
        action="store_const",
        const=["float64", "float32"],
        help="float64 and float32, one child process each",
    )
    g.add_argument(
        "--precision",
        choices=["float64", "float32"],
        help="measure this precision in THIS process (what the parent runs in its children)",
    )
    p.add_argument("--out", help="write the markdown report here")
    p.add_argument("--json", help="write the raw results (JSON) here")
    p.add_argument(
        "--skip-ipopt", action="store_true", help="do not run the CasADi/IPOPT reference"
    )
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    results, rc = [], 0
    if args.precision:  # measure in-process
        results.append(run_precision(args.precision, args.quick, args.skip_ipopt))
    else:
        for prec in args.precisions or ["float64"]:
            with tempfile.TemporaryDirectory() as d:
                jpath = os.path.join(d, "res.json")
                cmd = [
                    sys.executable,
                    str(Path(__file__).resolve()),
                    "--precision",
                    prec,
                    "--json",
                    jpath,
                ]
                cmd += ["--quick"] if args.quick else []
                cmd += ["--skip-ipopt"] if args.skip_ipopt else []
                _log(f"running {prec} child: {' '.join(cmd)}")
                t0 = time.perf_counter()
                proc = subprocess.run(cmd, cwd=str(REPO), stdout=subprocess.DEVNULL)
                _log(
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


if __name__ == "__main__":
    sys.exit(main())
