"""What a real-time run leaves in its directory: the timing table, the latency figure, the
comparison with the same run simulated."""

from __future__ import annotations

import math

import numpy as np

from ..reports import cell

__all__ = ["timing_markdown", "plot_latency", "compare_markdown"]

_ROWS = (
    ("compute", "controller: measurement in, command out (a split step's feedback phase)"),
    ("prepare", "controller: preparation phase, after the command (split steps)"),
    ("state_transport", "state: plant sent to controller received"),
    ("command_transport", "command: controller sent to plant received"),
    ("end_to_end", "end to end: state sent to command received"),
)


def _ms(v) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1e3:.3f}"


def timing_markdown(summary: dict, header: str, ts: float, split: bool = True) -> str:
    """``timing.md``: latencies (ms: median, p99, max) and the counts of
    :func:`quadjax.realtime.runner.timing_summary`; ``split``: the controller's real-time
    iteration was split (else its step is solved whole and has no preparation phase)."""
    n = summary["steps"]
    lines = [header, "", "| latency | median ms | p99 ms | max ms | samples |", "|---|---|---|---|---|"]
    rows = _ROWS if split else [
        ("compute", "controller: measurement in, command out (the whole step, solved from the "
         "measurement)"), *_ROWS[2:]]
    for key, text in rows:
        s = summary[key]
        lines.append(f"| {text} | {_ms(s['median'])} | {_ms(s['p99'])} | {_ms(s['max'])} | "
                     f"{s['n']} |")
    pct = (lambda c: f"{c} ({100.0 * c / n:.2f} %)") if n else str
    lines += [
        "",
        f"Periods run: {n} of {ts * 1e3:g} ms. Commands missed (not there before the period's "
        f"last physics step): {pct(summary['missed'])}; of those applied later: "
        f"{summary['late']}. "
        f"States superseded before the controller took them: {pct(summary['skipped'])}. "
        f"Measurements held (NaN or wrong): {summary['held']}. Periods whose state went out more "
        f"than a physics step late (the plant behind its clock): {pct(summary['overruns'])}; the "
        f"latest a state went out after its tick: "
        f"{_ms(summary['longest_stall'])} ms."
        + (f" The feedback phase rehearsed before a state: {summary['rehearsals']} times."
           if summary.get("rehearsals") else ""),
    ]
    return "\n".join(lines) + "\n"


def plot_latency(plant: dict, controller: dict, ts: float, path) -> None:
    """``latency.png``: histograms of the compute, transport and end-to-end latencies (ms, log
    scale) with the period and its last physics step marked, and the compute time per step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p, c = plant, controller
    series = {
        "compute": c["compute_end"] - c["compute_start"],
        "state transport": c["state_received"] - p["state_sent"],
        "command transport": p["command_received"] - c["command_sent"],
        "end to end": p["command_received"] - p["state_sent"],
    }
    if "prepare_end" in c and np.isfinite(c["prepare_end"] - c["command_sent"]).any():
        series["preparation"] = c["prepare_end"] - c["command_sent"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    finite = [v[np.isfinite(v)] * 1e3 for v in series.values()]
    lo = max(min((v.min() for v in finite if v.size), default=0.05), 0.05)
    hi = max(max((v.max() for v in finite if v.size), default=ts * 1e3), ts * 1e3)
    bins = np.geomspace(lo, hi * 1.1, 60)
    for (name, _), v in zip(series.items(), finite, strict=True):
        if v.size:
            ax.hist(v, bins=bins, histtype="step", label=name)
    ax.axvline(ts * 1e3, color="k", ls="--", lw=1, label="period")
    n = int(p.get("substeps", 10))
    ax.axvline(ts * (n - 1) / n * 1e3, color="r", ls=":", lw=1,
               label="the period's last physics step")
    ax.set(xscale="log", yscale="log", xlabel="latency (ms)", ylabel="steps")
    ax.legend(fontsize=8)
    k = np.arange(len(series["compute"]))
    bx.plot(k, series["compute"] * 1e3, ".", ms=2, label="compute")
    bx.plot(k, series["end to end"] * 1e3, ".", ms=2, label="end to end")
    missed = np.flatnonzero(p["missed"])
    if missed.size:
        bx.plot(missed, np.full(missed.size, ts * 1e3), "rx", ms=4, label="missed")
    bx.axhline(ts * 1e3, color="k", ls="--", lw=1)
    bx.set(xlabel="control step", ylabel="ms", yscale="log")
    bx.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def compare_markdown(header: str, names, metrics: dict, differences: dict) -> str:
    """``compare.md``: the run's metrics beside its lock-step and replayed twins and the largest
    state differences between them."""
    from ..reports import FLY_METRICS

    lines = [header, "", "| metric | " + " | ".join(names) + " |",
             "|---" * (len(names) + 1) + "|"]
    for m in FLY_METRICS:
        if any(m in metrics[n] for n in names):
            lines.append(f"| {m} | " + " | ".join(cell(metrics[n].get(m)) for n in names) + " |")
    lines += ["", "| states | max position difference (m) | max velocity difference (m/s) |",
              "|---|---|---|"]
    for pair, (dp, dv) in differences.items():
        lines.append(f"| {pair} | {dp:.3g} | {dv:.3g} |")
    return "\n".join(lines) + "\n"
