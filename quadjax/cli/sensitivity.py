"""``quadjax sensitivity NAME``: d metric / d parameter of one scenario."""

from __future__ import annotations

import sys
import time

import jax

from .. import reports, tuning
from ..closed_loop import SimConfig
from ..ocp import SolverConfig
from ..scenarios import DEFAULTS
from ..validation import check_steps
from . import common


def run(args) -> int:
    check_steps("", "--duration", args.duration, DEFAULTS["ts"])
    jax.config.update("jax_enable_x64", True)
    cache = common.compile_cache(args.no_cache)
    cfg = SimConfig(steps=int(round(args.duration / DEFAULTS["ts"])), horizon=args.horizon,
                    init_iters=20)
    wrt = args.wrt.split(",")
    metrics = args.metrics.split(",") if args.metrics else None
    t0 = time.perf_counter()

    def started():
        print(f"sensitivity: compiling and running the forward-mode derivative of "
              f"{args.scenario} ({cfg.steps} steps, N = {args.horizon}, {len(wrt)} "
              f"direction(s); 2-3 min on 2 cores from a cold compilation cache) ...", file=sys.stderr,
              flush=True)

    # validates its names first, then says it compiles
    fixed = dict(common.parse_value("--set", t) for t in args.set)
    da = tuning.sensitivity(args.scenario, wrt, metrics, config=cfg, on_start=started, **fixed)
    print(f"sensitivity: done in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    common.report_setup("sensitivity", "float64", cache)
    text = reports.sensitivity_table(
        args.scenario, args.duration, args.horizon, da.attrs["at"], list(da.metric.values),
        list(da.parameter.values), da.value.values, da.values,
    )
    print(text, end="")
    return 0


def add_parser(sub) -> None:
    se = sub.add_parser("sensitivity", help="d metric / d parameter of one scenario (forward mode)")
    se.add_argument("scenario", help="a name of quadjax.SCENARIOS")
    se.add_argument(
        "--wrt",
        default="mass_factor,rho,speed,l1_cutoff,l1_a",
        help="comma-separated scalar scenario() overrides (default mass_factor,rho,speed,l1_cutoff,l1_a)",
    )
    se.add_argument(
        "--metrics",
        default="",
        help="comma-separated run_metrics names (default: the continuous ones, "
        + ", ".join(tuning.SENSITIVITY_METRICS)
        + ")",
    )
    common.declared(se, common.CLI_OPTIONS, "duration", 6.0)
    common.declared(se, SolverConfig, "horizon", 50)
    se.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a scenario() override held fixed (repeatable; a TOML value: "
                    "--set 'start_offset=[-2, 0, -4.7]')")
    se.add_argument("--no-cache", action="store_true", help="no persistent compilation cache")

