"""``quadjax compare NEW BASE``: two reproduce directories side by side."""

from __future__ import annotations

import math

from .. import compare as compare_runs


def run(args) -> int:
    for name in ("--rtol", "--atol"):
        v = getattr(args, name[2:])
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} = {v}: a finite number >= 0")
    result = compare_runs.compare(
        compare_runs.load_run(args.new), compare_runs.load_run(args.base), args.rtol, args.atol
    )
    print(compare_runs.format_comparison(result, (args.new, args.base)))
    if args.rtol == 0 and args.atol == 0:
        return 0 if result["identical"] else 1
    return 0 if result["agree"] else 1


def add_parser(sub) -> None:
    co = sub.add_parser(
        "compare",
        help="two reproduce directories: which values moved, by how much, and whether the runs "
        "agree as two machines should (the same claims, non-sensitive metrics within --rtol)",
    )
    co.add_argument("new", help="a `quadjax reproduce` output directory")
    co.add_argument("base", help="the one to compare it with")
    co.add_argument("--rtol", type=float, default=compare_runs.RTOL,
                    help=f"relative tolerance of a non-sensitive metric (default "
                    f"{compare_runs.RTOL:g}; 0: every value identical)")
    co.add_argument("--atol", type=float, default=compare_runs.ATOL,
                    help=f"absolute tolerance next to zero (default {compare_runs.ATOL:g})")

