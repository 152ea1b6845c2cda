"""Cost of the tuning gradient through a whole closed-loop landing (time, compile, peak memory).

    python benchmarks/bench_tune.py                       # forward mode, 10-s landing, N = 100
    python benchmarks/bench_tune.py --gradient reverse    # reverse mode (no checkpointing)
    python benchmarks/bench_tune.py --duration 2 --horizon 30   # a quick look

One training run (``landing_nmpc_ge`` at 0.5 m/s), Q_far and Q_close tuned (26 log-parameters),
the objective of ``quadjax.tune``. Prints the time of the first call (trace + compile + one
gradient), the median of three more gradient calls, the primal objective's time for comparison,
and the process's peak resident memory (``ru_maxrss``).
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402

from quadjax import tuning  # noqa: E402


def _timed(fn, x, repeats=3):
    """(seconds of the first call, median seconds of ``repeats`` more)."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(x))
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(x))
        times.append(time.perf_counter() - t0)
    return first, statistics.median(times)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--horizon", type=int, default=100)
    ap.add_argument("--gradient", choices=("forward", "reverse"), default="forward")
    a = ap.parse_args()
    config = dict(
        parameters=["q_far", "q_close"],
        duration=a.duration,
        horizon=a.horizon,
        init_iters=40,
        gradient=a.gradient,
        train=dict(scenario="landing_nmpc_ge", speed=0.5),
    )
    cfg = tuning.parse_tune_config(config)
    objective = tuning._objective_fn(cfg, tuning._batch(cfg, cfg.train))
    theta0, unravel, grad_fn = tuning.make_gradient(cfg)
    primal = eqx.filter_jit(lambda t: objective(unravel(t))[0])
    primal_first, primal_s = _timed(primal, theta0)
    first, grad_s = _timed(grad_fn, theta0)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    print(
        f"# bench_tune: {a.gradient} gradient of the tracking objective, one {a.duration}-s landing, "
        f"N = {a.horizon}, 26 parameters, jax {jax.__version__}\n\n"
        f"| quantity | value |\n|---|---|\n"
        f"| objective, first call (compile + run) | {primal_first:.1f} s |\n"
        f"| objective, median of 3 | {primal_s:.2f} s |\n"
        f"| gradient, first call (compile + run) | {first:.1f} s |\n"
        f"| gradient, median of 3 | {grad_s:.2f} s ({grad_s / primal_s:.1f}x the objective) |\n"
        f"| peak resident memory of the process | {rss:.2f} GB |"
    )


if __name__ == "__main__":
    main()
