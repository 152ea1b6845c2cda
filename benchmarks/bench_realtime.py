"""The plant and the controller in two processes at 100 Hz on a wall clock (a timing, not a test).

``python benchmarks/bench_realtime.py [--duration 60] [--transport dds pipe] [--plant quadjax]
[--dispatch sync async] [--rehearse-ms 0 0.5]``

``--transport dds-classes``: DDS with each message converted to and from Cyclone DDS' Python
classes (as before the raw CDR path; ``quadjax.realtime.transport.connect(raw=False)``).

Each run is ``quadjax.realtime.runner.run`` of ``landing_l1_ge`` (mission touchdown, float64,
N = 100, 1 ms physics steps): the plant in one process publishing ``/cf1/odom`` and ``/ugv/odom``
each tick, the controller in another answering on ``/cf1/rotor_thrust``. It prints, per transport
and plant: the controller's compute (measurement in, command out), the state's and the command's
transport, the end-to-end latency (state sent to command received; median, p99, max), the missed
commands, the plant's overruns and the longest stall, and the landing's outcome beside its
lock-step twin (``quadjax.simulate``). ``--dispatch``: the controller process' JAX dispatch
(``RunSpec.dispatch``; default ``sync``, the runner's); ``--rehearse-ms``: how long before each
state is due the controller rehearses its feedback phase (``RunSpec.rehearse_lead``, ms; 0:
never). The baseline, run in this process first: the same
controller stepped back to back (``quadjax.Controller``, the measurements of a ``simulate`` run),
its median the denominator of the ratios.
"""

from __future__ import annotations

import argparse
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.environment import ugv_position  # noqa: E402
from quadjax.metrics import to_records  # noqa: E402
from quadjax.provenance import provenance  # noqa: E402
from quadjax.realtime.runner import RunSpec, run, timing_summary, trajectory  # noqa: E402


def _ms(s):
    return f"{s['median'] * 1e3:.3f} / {s['p99'] * 1e3:.3f} / {s['max'] * 1e3:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--transport", nargs="+", default=["dds", "pipe"])
    ap.add_argument("--plant", nargs="+", default=["quadjax"])
    ap.add_argument("--scenario", default="landing_l1_ge")
    ap.add_argument("--mission", default="touchdown")
    ap.add_argument("--dispatch", nargs="+", default=["sync"], choices=["sync", "async"])
    ap.add_argument("--rehearse-ms", nargs="+", type=float, default=[0.0])
    args = ap.parse_args(argv)
    steps = int(round(args.duration / 0.01))
    spec0 = RunSpec(args.scenario, mission=args.mission, steps=steps, horizon=100)
    sc, config = spec0.build()
    sim = qj.simulate(sc, config)
    ctl = qj.Controller(sc, config)
    lat = []
    xs = np.asarray(sim.x_measured)
    decks = np.asarray(jax.vmap(lambda t: ugv_position(t, sc.env))(np.arange(steps) * 0.01))
    for k in range(min(steps, 2000)):
        t0 = time.perf_counter()
        ctl.feedback(xs[k], decks[k], k * 0.01)
        lat.append(time.perf_counter() - t0)
        ctl.prepare()
    base = float(np.median(lat))
    prov = provenance()
    print(f"machine: {prov['cpu']} ({prov['cpu_count']} cores), {prov['platform']}, jax "
          f"{prov['jax_version']}, git {prov['git_commit']}")
    print(f"baseline: the split Controller's feedback phase back to back (its preparation run "
          f"after each), median {base * 1e3:.3f} ms, p99 "
          f"{np.percentile(lat, 99) * 1e3:.3f} ms ({len(lat)} steps)")
    m_sim = to_records(["sim"], jax.tree.map(lambda a: np.asarray(a)[None], sim), 0.01)["sim"]
    print(f"lock-step twin (simulate): outcome {m_sim['outcome']}, touchdown time "
          f"{m_sim['touchdown_time_s']} s")
    print("| plant | transport | compute ms (median / p99 / max) | state transport | command "
          "transport | end to end | missed | overruns | longest stall ms | start-up s | "
          "outcome | touchdown time s | end-to-end / baseline |")
    print("|---" * 13 + "|")
    runs = [(p, t, d, r) for p in args.plant for t in args.transport for d in args.dispatch
            for r in args.rehearse_ms]
    for plant, transport, dispatch, lead in runs:
        spec = RunSpec(**{**spec0.__dict__, "plant": plant, "dispatch": dispatch,
                          "rehearse_lead": lead * 1e-3})
        # "dds-classes": DDS through Cyclone's Python classes (the bytes converted both ways)
        out = run(spec, transport.split("-")[0], raw=False if transport == "dds-classes" else None)
        s = timing_summary(out["plant"], out["controller"], 0.01)
        tr = trajectory(sc, steps, out["plant"], out["controller"])
        m = to_records(["rt"], jax.tree.map(lambda a: np.asarray(a)[None], tr), 0.01)["rt"]
        landing = m["touchdown_time_s"]
        print(f"| {plant} | {transport}, {dispatch}, rehearse {lead:g} ms | {_ms(s['compute'])} | "
              f"{_ms(s['state_transport'])} | {_ms(s['command_transport'])} | {_ms(s['end_to_end'])} | "
              f"{s['missed']} / {s['steps']} | {s['overruns']} | "
              f"{s['longest_stall'] * 1e3:.2f} | {out['startup_s']:.1f} | {m['outcome']} | "
              f"{landing} | {s['end_to_end']['median'] / base:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
