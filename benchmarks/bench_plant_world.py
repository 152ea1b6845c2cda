"""The real-time plant's world stepped one control period at a time (a timing, not a test).

``python benchmarks/bench_plant_world.py [--periods 300] [--repeats 3]``

Builds :class:`quadjax.worlds.native.PlantWorld` of ``landing_l1_ge`` with the touchdown mission
(float64, 1 ms physics steps, ten a period) and times ``step`` (one compiled period at the hover
thrust) over ``--periods`` periods, ``--repeats`` times. The baseline is that world; the
cooperative one (``cooperative=True``: its UGV driven from a velocity setpoint each period, one
more compiled call) is printed beside it as a ratio, both in this process. Medians and p99 in ms.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.worlds.native import PlantWorld  # noqa: E402


def _time(world, periods, repeats):
    u = np.full(4, float(qj.hover_thrust(qj.crazyflie())))
    medians, p99s = [], []
    for _ in range(repeats):
        world.reset()
        t = []
        for _ in range(periods):
            t0 = time.perf_counter()
            world.step(u)
            t.append(time.perf_counter() - t0)
        medians.append(np.median(t) * 1e3)
        p99s.append(np.percentile(t, 99) * 1e3)
    return float(np.median(medians)), float(np.median(p99s))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--periods", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    config = qj.SimConfig(steps=args.periods, plant_substeps=10)
    rows = []
    for name, kw in (("stock", {}), ("cooperative", dict(cooperative=True))):
        sc = qj.scenario("landing_l1_ge", mission="touchdown", **kw)
        t0 = time.perf_counter()
        world = PlantWorld(sc, config)
        build = time.perf_counter() - t0
        rows.append((name, build, *_time(world, args.periods, args.repeats)))
    base = rows[0][2]
    print(f"PlantWorld.step, {args.periods} periods x {args.repeats}, 10 physics steps a period "
          f"(float64, {jax.devices()[0].device_kind}):")
    for name, build, med, p99 in rows:
        print(f"  {name:<12} build {build:5.1f} s  step median {med:.3f} ms  p99 {p99:.3f} ms  "
              f"({med / base:.2f}x the stock world)")


if __name__ == "__main__":
    main()
