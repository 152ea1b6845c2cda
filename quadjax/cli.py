"""Command line: ``quadjax reproduce --out DIR`` runs chapter 5 and writes metrics, claims and figures."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def _reproduce(args) -> int:
    if args.devices != 1:
        # before any JAX backend starts: one host device per core, the batch sharded over them
        from .parallel import host_device_flag

        host_device_flag(args.devices or None)
    import jax

    if not args.float32:
        jax.config.update("jax_enable_x64", True)
    from tqdm import tqdm

    from . import closed_loop
    from .closed_loop import SimConfig, simulate_batch
    from .metrics import CLAIMS, check_claims, to_records
    from .parallel import batch_devices
    from .plots import write_figures
    from .scenarios import SCENARIOS, scenarios

    names = list(SCENARIOS) if not args.scenarios else args.scenarios.split(",")
    unknown = [n for n in names if n not in SCENARIOS]
    if unknown:
        print(
            f"error: unknown scenario(s) {unknown}; known: {', '.join(SCENARIOS)}", file=sys.stderr
        )
        return 2
    if args.duration <= 0:
        print(f"error: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return 2
    ts = 0.01
    steps = int(round(args.duration / ts))
    every = max(1, steps // 50)
    config = SimConfig(
        steps=steps, horizon=args.horizon, l1_substeps=args.l1_substeps, progress_every=every
    )
    batch = scenarios(names)
    os.makedirs(args.out, exist_ok=True)

    print(
        f"quadjax reproduce: {len(names)} scenarios x {steps} NMPC steps (N = {args.horizon}, "
        f"Ts = {ts} s, {'float32' if args.float32 else 'float64'}), one vmapped compiled call "
        f"on {len(batch_devices(len(names)))} device(s)"
    )
    t0 = time.perf_counter()
    bar = tqdm(total=steps, desc="compiling + simulating", unit="step", disable=args.quiet)
    seen = {"k": 0, "compiled": False}

    def hook(k):
        if not seen["compiled"]:
            seen["compiled"] = True
            bar.set_description(f"simulating (compiled in {time.perf_counter() - t0:.0f} s)")
        bar.update(max(0, k - seen["k"]))
        seen["k"] = k

    closed_loop._PROGRESS_HOOKS.append(hook)
    try:
        trajs = simulate_batch(batch, config)
        jax.block_until_ready(trajs)
    finally:
        closed_loop._PROGRESS_HOOKS.remove(hook)
    bar.update(steps - seen["k"])
    bar.close()
    t_sim = time.perf_counter() - t0

    metrics = to_records(names, trajs, ts)
    claims = check_claims(metrics)
    with open(os.path.join(args.out, "metrics.json"), "w") as f:
        json.dump(metrics, f, indent=2)
    with open(os.path.join(args.out, "claims.json"), "w") as f:
        json.dump(claims, f, indent=2)
    figs = write_figures(names, trajs, args.out)
    summary = _summary(names, metrics, claims, CLAIMS, SCENARIOS, t_sim, config, args)
    with open(os.path.join(args.out, "summary.md"), "w") as f:
        f.write(summary)
    print(summary)
    print(
        f"wrote {args.out}/metrics.json, claims.json, summary.md and {len(figs)} figures "
        f"in {time.perf_counter() - t0:.1f} s"
    )
    return 0


def _cell(v, digits=4):
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _summary(names, metrics, claims, claim_text, scenarios, t_sim, config, args) -> str:
    cols = [
        "steady_altitude_error_m",
        "max_overshoot_m",
        "settling_time_s",
        "final_position_error_m",
        "max_tilt_deg",
        "solver_failures",
        "outcome",
        "touchdown_speed_mps",
    ]
    lines = [
        "# quadjax reproduce: thesis chapter 5",
        "",
        f"{len(names)} scenarios x {config.steps} steps, N = {config.horizon}, "
        f"{'float32' if args.float32 else 'float64'}; simulated (compile included) in {t_sim:.1f} s.",
        "",
        "## Metrics",
        "",
        "| scenario | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(_cell(metrics[n][c]) for c in cols) + " |")
    lines += ["", "## The thesis' claims", "", "| claim | holds | evidence |", "|---|---|---|"]
    for cid, c in claims.items():
        lines.append(
            f"| `{cid}`: {claim_text[cid]} | {'yes' if c['holds'] else '**no**'} | {c['evidence']} |"
        )
    lines += ["", "Scenarios: " + "; ".join(f"`{n}` {scenarios[n][0]}" for n in names), ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="quadjax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    rep = sub.add_parser(
        "reproduce", help="run the thesis' chapter-5 scenarios and check its claims"
    )
    rep.add_argument("--out", default="out", help="output directory (default: out)")
    rep.add_argument("--scenarios", default="", help="comma-separated subset (default: all)")
    rep.add_argument("--duration", type=float, default=10.0, help="seconds per run (default 10)")
    rep.add_argument("--horizon", type=int, default=100, help="NMPC horizon N (default 100)")
    rep.add_argument(
        "--l1-substeps", type=int, default=1, help="L1 samples per NMPC step (default 1)"
    )
    rep.add_argument("--float32", action="store_true", help="run in float32 (default float64)")
    rep.add_argument("--quiet", action="store_true", help="no progress bar")
    rep.add_argument(
        "--devices",
        type=int,
        default=1,
        help="CPU devices to shard the scenarios over (default 1: one device, results independent "
        "of the machine's core count; 0: one per core, ~15%% faster on 2 cores; ignored if "
        "XLA_FLAGS already sets a host device count)",
    )
    args = parser.parse_args(argv)
    if args.command == "reproduce":
        return _reproduce(args)
    return 2  # pragma: no cover


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
