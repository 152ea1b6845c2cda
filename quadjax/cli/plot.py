"""``quadjax plot DIR``: the figures of a finished sweep."""

from __future__ import annotations

import os

from .. import rundir
from ..sweeps import load_sweep


def run(args) -> int:
    from ..plots import write_sweep_figures
    if not os.path.exists(args.dir):
        raise ValueError(f"DIR {args.dir!r} does not exist (give a sweep's --out directory)")
    # a sweep's directory, or its results.nc: the figures go beside it by default
    here = args.dir if os.path.isdir(args.dir) else os.path.dirname(os.path.abspath(args.dir))
    out = args.out or os.path.join(here, "plots")
    rundir.check_not_file(out)  # before reading the sweep
    try:
        ds = load_sweep(args.dir)
    except FileNotFoundError as e:
        raise ValueError(f"DIR: {e}") from None
    dims = list(ds.outcome.dims)
    for option, d in (("--x", args.x), ("--y", args.y)):
        if d is not None and d not in dims:
            raise ValueError(f"{option} {d!r} is not a dimension of the sweep; known: {dims}")
    if args.x is not None and args.x == args.y:
        raise ValueError(f"--x and --y are both {args.x!r}: the heatmap needs two dimensions")
    scalars = [v for v in ds.data_vars if set(ds[v].dims) <= set(dims)]
    if args.metric not in ds.data_vars:
        raise ValueError(
            f"--metric {args.metric!r} is not a variable of the sweep; known: {scalars}"
        )
    if args.metric not in scalars:
        raise ValueError(
            f"--metric {args.metric!r} is a vector (dimensions {list(ds[args.metric].dims)}): "
            f"plot a scalar one; known: {scalars}"
        )
    select = {}
    for item in args.select:
        key, sep, value = item.partition("=")
        if not sep or key not in dims or key == "sample":
            raise ValueError(
                f"--select {item!r}: give DIM=VALUE with DIM a dimension; known: "
                f"{[d for d in dims if d != 'sample']}"
            )
        values = ds[key].values.tolist()
        if isinstance(values[0], bool):  # bool("False") is True: read the words
            v = {"true": True, "1": True, "false": False, "0": False}.get(value.lower())
        else:
            try:
                v = type(values[0])(value)
            except ValueError:
                v = None
        if v not in values:
            raise ValueError(f"--select {item!r}: {value!r} is not a value of {key}: {values}")
        select[key] = v
    rundir.prepare(out, "plot", {"sweep": ds.attrs.get("fingerprint")}, force=args.force,
                   inputs=[args.dir])
    paths = write_sweep_figures(ds, out, metric=args.metric, x=args.x, y=args.y, select=select)
    print("wrote " + ", ".join(paths))
    return 0


def add_parser(sub) -> None:
    pl = sub.add_parser(
        "plot", help="figures of a finished sweep (metric lines, heatmap, success map)"
    )
    pl.add_argument("dir", help="the sweep's --out directory")
    pl.add_argument("--metric", default="steady_altitude_error_m", help="data variable to plot")
    pl.add_argument("--x", default=None, help="dimension on the x axis (default: every swept one)")
    pl.add_argument(
        "--y",
        default=None,
        help="second dimension of the heatmap and success map (with --x or alone; the other from "
        "the swept ones)",
    )
    pl.add_argument(
        "--select",
        action="append",
        default=[],
        metavar="DIM=VALUE",
        help="value of a dimension that is not plotted (default: its first value); repeatable",
    )
    pl.add_argument("--out", default=None, help="directory for the PNGs (default: DIR/plots)")
    pl.add_argument(
        "--force",
        action="store_true",
        help="replace a directory holding another run (deletes its contents); plots of the same "
        "sweep are added or rewritten",
    )

