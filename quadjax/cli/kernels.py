"""``quadjax kernels``: the native C++ kernels built now, in parallel."""

from __future__ import annotations

import sys
import time

import jax

from ..mpc import native
from ..native_model import LIBRARY
from . import common

#: the prediction models ``quadjax kernels`` builds by default: those of the chapter-5 loops and
#: of the lag-aware NMPC (the stock model's hand-written kernels, MotorLagModel's generated ones)
KERNEL_PREDICTIONS = ("stock", "lag_aware")


def run(args) -> int:
    """Build (or find in the cache) the native kernels the solver would build on first use, all
    at once on ``--jobs`` threads: one compiler each, so a machine's first run, a CI's test
    workers or a cluster's sweep workers find them built (``quadjax.mpc.native``'s cache)."""
    import concurrent.futures

    from ..model import native_kernels
    from ..predictions import PREDICTIONS
    from ..scenarios import scenario

    bad = [p for p in args.predictions if p not in PREDICTIONS]
    if bad:
        raise ValueError(f"--predictions {bad[0]!r}: one of {', '.join(PREDICTIONS)}")
    t0 = time.perf_counter()
    jax.config.update("jax_enable_x64", True)
    kw = dict(lag_aware=dict(lag_aware=True), ground_effect=dict(predict_ground_effect=True),
              cooperative=dict(cooperative=True), offset_free=dict(offset_free=True))
    models = {p: scenario("landing_l1_ge", **kw.get(p, {})).nmpc.prediction_model
              for p in args.predictions}
    work = [("riccati sweep", args.dtypes[0], lambda d: native.available())]
    work += [(f"{p} ({type(m).__name__})", d, lambda d, m=m: native_kernels(m, d) is not None)
             for p, m in models.items() for d in args.dtypes]

    def run(item):
        what, dtype, build = item
        t = time.perf_counter()
        ok = build(dtype)
        return what, dtype, ok, time.perf_counter() - t

    failed = 0
    with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
        for what, dtype, ok, dt in pool.map(run, work):
            failed += not ok
            print(f"quadjax kernels: {what}, {dtype}: {'ready' if ok else 'unavailable'} "
                  f"({dt:.1f} s)", file=sys.stderr)
    reason = native.unavailable_reason() or LIBRARY.unavailable_reason()
    where = native.cache_dir()
    print(f"quadjax kernels: {len(work) - failed} of {len(work)} ready in {where} "
          f"({time.perf_counter() - t0:.1f} s)" + (f"; {reason}" if reason else ""),
          file=sys.stderr)
    return 0 if not failed else 1


def add_parser(sub) -> None:
    ke = sub.add_parser(
        "kernels", help="build the native C++ kernels now, in parallel (else on first use)")
    ke.add_argument("--predictions", nargs="+", default=list(KERNEL_PREDICTIONS),
                    metavar="NAME", help="prediction models whose kernels to build (default: "
                    f"{' '.join(KERNEL_PREDICTIONS)}; `quadjax list predictions`)")
    ke.add_argument("--dtypes", nargs="+", default=["float64"], choices=["float64", "float32"],
                    help="precisions (default: float64)")
    common.declared(ke, common.CLI_OPTIONS, "jobs", doc="compilers at once (default: the CPU "
                    "count)")

