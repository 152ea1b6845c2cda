"""What a 100 Hz wall clock costs a call that is fast back to back (a timing, not a test).

``python benchmarks/bench_paced_call.py [--calls 500] [--gap-ms 10]``

The real-time controller's feedback phase costs 0.05 ms back to back but 0.3-0.5 ms when it runs
once a period. This separates the controller from the machine: three calls that have nothing of
the controller in them, each timed back to back (the baseline) and then with the gap of a control
period before each call, filled by a busy-wait on the clock (the thread never sleeps, so the
difference is not a wake-up):

* a trivial ``jax.jit`` program of a (13,) vector, JAX's asynchronous dispatch (its default);
* the same with ``jax_cpu_enable_async_dispatch`` off (the program on the calling thread);
* a NumPy 200 x 200 matrix product (no JAX at all).

Prints medians and p99 in ms and the paced / back-to-back ratio of the medians, per call and
dispatch. Run it on a quiet machine; the figures are the machine's (its caches, its scheduler, a
virtual machine's hypervisor), not quadjax's.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from quadjax.provenance import provenance


def timed(f, calls: int, gap: float) -> np.ndarray:
    """``calls`` calls of ``f``, each after a busy-wait of ``gap`` s from the last tick (ms)."""
    for _ in range(20):
        f()
    lat = np.empty(calls)
    tick = time.perf_counter()
    for k in range(calls):
        if gap:
            tick += gap
            while time.perf_counter() < tick:
                pass
        t0 = time.perf_counter()
        f()
        lat[k] = time.perf_counter() - t0
    return lat * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--calls", type=int, default=500)
    ap.add_argument("--gap-ms", type=float, default=10.0)
    args = ap.parse_args(argv)
    prog = jax.jit(lambda v: v * 2.0 + 1.0)
    v = np.ones(13, np.float32)
    a = np.ones((200, 200))
    call = lambda: np.asarray(prog(v))  # noqa: E731
    rows = [("trivial jax.jit program, async dispatch", call, True),
            ("trivial jax.jit program, sync dispatch", call, False),
            ("NumPy 200 x 200 matrix product", lambda: a @ a, True)]
    prov = provenance()
    print(f"machine: {prov['cpu']} ({prov['cpu_count']} cores), jax {prov['jax_version']}; "
          f"{args.calls} calls, gap {args.gap_ms:g} ms (busy-wait)")
    print("| call | back to back median / p99 (ms) | paced median / p99 (ms) | paced / back to "
          "back |")
    print("|---|---|---|---|")
    for label, f, asynchronous in rows:
        jax.config.update("jax_cpu_enable_async_dispatch", asynchronous)
        base = timed(f, args.calls, 0.0)
        paced = timed(f, args.calls, args.gap_ms * 1e-3)
        print(f"| {label} | {np.median(base):.4f} / {np.percentile(base, 99):.4f} | "
              f"{np.median(paced):.4f} / {np.percentile(paced, 99):.4f} | "
              f"{np.median(paced) / np.median(base):.1f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
