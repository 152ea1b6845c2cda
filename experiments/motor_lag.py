"""The chapter-5 landing with lagging rotors: NMPC and NMPC + L1 against motor time constants.

The plant's rotors follow their commands with a first-order lag ``motor_time_constant`` (s,
``QuadParams``; 0 is the thesis' instant thrust); the NMPC and the L1 do not know it. The runs
are the sweep ``experiments/motor_lag.toml``; this prints the metrics of ``landing_nmpc_ge`` and
``landing_l1_ge`` (10 s, N = 100) for each constant from its dataset:

    quadjax sweep experiments/motor_lag.toml --out out/motor_lag     # 8 runs
    python experiments/motor_lag.py out/motor_lag
"""

import argparse
import math
import pathlib

import quadjax as qj

METRICS = ("steady_altitude_error_m", "max_overshoot_m", "max_tilt_deg", "outcome")


def record(run) -> dict:
    """The printed metrics of one run: floats (``None`` for never / no event), outcome by name."""
    out = {}
    for k in METRICS:
        v = run[k].item()
        if k == "outcome":
            out[k] = qj.STATUS.names[int(v)]
        else:
            out[k] = None if math.isnan(v) else float(v)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="the sweep's --out directory (or its results.nc)")
    a = ap.parse_args(argv)
    if not pathlib.Path(a.sweep).exists():
        ap.error(f"sweep {a.sweep!r} does not exist (quadjax sweep experiments/motor_lag.toml --out DIR)")
    try:
        ds = qj.load_sweep(a.sweep).isel(horizon=0, sample=0)
    except (FileNotFoundError, ValueError) as e:  # no sweep there, or an unfinished one
        ap.error(str(e))
    for tau in ds.plant_motor_time_constant.values:
        for n in ds.scenario.values:
            run = ds.sel(scenario=n, plant_motor_time_constant=tau)
            print(f"{n} tau={float(tau)}", record(run))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
