"""Touchdowns in two engines: quadjax's own plant (compliant feet) and MuJoCo (its own contact).

    python experiments/touchdown_engines.py [--duration 10] [--out experiments/results]

Every chapter-5 landing scenario with ``mission="touchdown"``, the braking and the turning UGV,
and the real legs 1 cm longer and shorter than the model's. quadjax's runs are one vmapped call;
MuJoCo's fly the same controller (``quadjax.Controller``, one compiled program for all) in
lock-step, both at a 1 ms physics step. Writes ``touchdown_engines.md`` (the table of
docs/results.md) and ``touchdown_engines.json`` into ``--out``. Needs ``pip install
'quadjax[mujoco]'``.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.cli import TOUCHDOWN_EXTRA  # noqa: E402
from quadjax.metrics import to_records  # noqa: E402
from quadjax.reports import cell  # noqa: E402
from quadjax.scenarios import DEFAULTS, SCENARIOS, stack  # noqa: E402
from quadjax.worlds import mujoco as qm  # noqa: E402

#: the chapter-5 landings, then the runs ``reproduce --touchdown`` adds
CASES = {
    **{n: (n, {}) for n, (_, s) in SCENARIOS.items() if s.get("kind") != "hover"},
    **{label: (name, kw) for label, (name, kw, _) in TOUCHDOWN_EXTRA.items()},
}
COLUMNS = ("outcome", "touchdown_time_s", "touchdown_vertical_speed_mps",
           "touchdown_horizontal_speed_mps", "touchdown_tilt_deg", "pad_error_at_rest_m")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--out", default="experiments/results")
    args = ap.parse_args(argv)
    os.makedirs(args.out, exist_ok=True)
    ts = DEFAULTS["ts"]
    cfg = qj.SimConfig(steps=int(round(args.duration / ts)), plant_substeps=10)
    labels = list(CASES)
    scs = [qj.scenario(n, mission="touchdown", **kw) for n, kw in CASES.values()]
    t0 = time.perf_counter()
    own = to_records(labels, qj.simulate_batch(stack(scs), cfg), ts)
    print(f"quadjax: {len(labels)} runs in {time.perf_counter() - t0:.1f} s")
    mj = {}
    for label, sc in zip(labels, scs, strict=True):
        t0 = time.perf_counter()
        tr = qm.fly(sc, cfg)
        mj[label] = to_records([label], jax.tree.map(lambda a: np.asarray(a)[None], tr), ts)[label]
        print(f"mujoco {label}: {mj[label]['outcome']} ({time.perf_counter() - t0:.1f} s)")
    lines = ["| run | engine | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 2) + "|"]
    for label in labels:
        for engine, rec in (("quadjax", own[label]), ("MuJoCo", mj[label])):
            cells = [cell(rec.get(c)) for c in COLUMNS]
            lines.append(f"| {label} | {engine} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(os.path.join(args.out, "touchdown_engines.md"), "w") as f:
        f.write(text)
    with open(os.path.join(args.out, "touchdown_engines.json"), "w") as f:
        json.dump(dict(quadjax=own, mujoco=mj, provenance=qj.provenance.provenance()), f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
