"""The command line's reports as text: pure functions, data in, Markdown out.

``quadjax reproduce`` writes ``summary.md`` (``reproduce_summary``, plus ``claims_mc_table`` with
``--samples``), ``faults.md`` (``faults_table``) and ``cooperative.md`` (``cooperative_table``);
``quadjax fleet`` writes ``summary.md`` (``fleet_summary``); ``quadjax tune`` writes
``summary.md`` (``tune_summary``); ``quadjax sweep`` and ``quadjax sensitivity`` print
``sweep_plan_text`` / ``sweep_done_text`` and ``sensitivity_table``. Each takes plain data (the
metrics dicts of ``metrics.to_records``, the claims of ``metrics.check_claims``, a
``provenance.provenance()`` dict, sizes and times) and returns a string; none runs a simulation,
reads the clock, the machine or a file, so a script (``experiments/*.py``) renders the same tables
from the same numbers.
"""

from __future__ import annotations

import numpy as np

from .metrics import METRIC_NAMES

__all__ = [
    "DECISION_RULE",
    "cell",
    "steady_cell",
    "report_header",
    "reproduce_summary",
    "sensitivity_paragraph",
    "claims_mc_record",
    "claims_mc_table",
    "faults_table",
    "cooperative_table",
    "fleet_summary",
    "duration_text",
    "sweep_plan_text",
    "sweep_done_text",
    "tune_summary",
    "sensitivity_table",
]

#: how ``reproduce`` turns a claim's count over the perturbed runs into a verdict (``metrics.decide``)
DECISION_RULE = (
    "A claim holds when the Wilson 95 % interval of the fraction of perturbed runs in which it "
    "holds lies above 50 %, fails when it lies below, and is undecided when it contains 50 %."
)

#: the metrics of the reproduce tables (``altitude_change_m`` and ``event_time_s`` left out)
TABLE_METRICS = [m for m in METRIC_NAMES if m not in ("altitude_change_m", "event_time_s")]


def cell(v, digits: int = 4) -> str:
    """A table cell.

    Args:
      v: a metric's value (a float, an int, a bool, a status name, or ``None``).
      digits: significant digits of a float.

    Returns:
      ``"never"`` for ``None`` (an event that did not happen), a float to ``digits`` significant
      digits (``nan`` as ``"nan"``), anything else as ``str(v)``.
    """
    if v is None:
        return "never"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def steady_cell(m: dict, c: str) -> str:
    """The cell of one metric of one run.

    Args:
      m: the run's metrics (``{metric: value}``, with ``settled``).
      c: the metric's name.

    Returns:
      ``cell(m[c])``; a steady altitude error of a run that did not settle
      (``m["settled"] is False``) followed by `` (not settled)``.
    """
    text = cell(m[c])
    if c == "steady_altitude_error_m" and m.get("settled") is False:
        text += " (not settled)"
    return text


def report_header(title, n_scenarios, steps, horizon, dtype, t_sim, provenance) -> list:
    """The first lines of a reproduce report.

    Args:
      title: the report's title (the ``# `` line).
      n_scenarios: how many scenarios it covers.
      steps: NMPC steps per run.
      horizon: the NMPC horizon N.
      dtype: ``"float64"`` or ``"float32"``.
      t_sim: seconds the simulation took, compile included.
      provenance: a ``quadjax.provenance.provenance()`` dict (versions, commit, CPU, kernels).

    Returns:
      The lines (title, sizes, precision, time and provenance, a blank line), without newlines.
    """
    p = provenance
    commit = p.get("git_commit") or "no checkout"
    return [
        f"# {title}",
        "",
        f"{n_scenarios} scenarios x {steps} steps, N = {horizon}, "
        f"{dtype}; simulated (compile included) in {t_sim:.1f} s.",
        f"quadjax {p.get('quadjax_version')} ({commit}), jax {p.get('jax_version')} / jaxlib "
        f"{p.get('jaxlib_version')}, "
        f"{p.get('cpu')}, {p.get('kernels')} kernels.",
        "",
    ]


def _sensitive_mark(c) -> str:
    return " (sensitive)" if c.get("sensitive") else ""


def sensitivity_paragraph(sens) -> list:
    """The lines of ``summary.md`` that name the runs and claims that hinge on a rounding (none
    when nothing is sensitive; ``sens``: ``metrics.sensitivity`` with ``shifts_m``)."""
    runs = [n for n, r in sens["runs"].items() if r["sensitive"]]
    claims = [c for c, v in sens["claims"].items() if v["sensitive"]]
    shift = _g(abs(sens["shifts_m"][0]))
    if not runs and not claims:
        return ["", f"No run's outcome and no verdict moves when the starts move by +-{shift} m "
                "(the sensitivity twins): every nominal verdict stands."]
    lines = ["", f"**Sensitive** (the outcome or the verdict moves when the start moves by "
             f"+-{shift} m in x, the sensitivity twins): "]
    parts = [f"`{n}` ({' / '.join(sens['runs'][n]['outcomes'])}: nominal, +, -)" for n in runs]
    parts += [f"claim `{c}`" for c in claims]
    lines[-1] += "; ".join(parts) + (
        ". A sensitive nominal verdict depends on the arithmetic (CPU, build, precision): its "
        "verdict is the Monte-Carlo one (--samples).")
    return lines


def _g(x) -> str:
    return f"{x:g}"


def reproduce_summary(names, metrics, claims, claim_text, descriptions, header,
                      sensitivity=None) -> str:
    """``summary.md`` of ``quadjax reproduce``: the metrics table, the claims table, the scenarios.

    Args:
      names: the scenarios, in the table's order.
      metrics: ``{name: {metric: value}}`` (``metrics.to_records``).
      claims: ``{claim id: {"holds", "strict", "evidence"[, "strict_evidence"]}}``
        (``metrics.check_claims``).
      claim_text: ``{claim id: what the thesis claims}`` (``metrics.CLAIMS``).
      descriptions: ``{name: (description, settings)}`` (``quadjax.SCENARIOS``).
      header: the first lines (``report_header``).
      sensitivity: ``None``, or ``metrics.sensitivity`` (with ``shifts_m``): a sensitive claim's
        verdicts are marked and the sensitive runs named after the claims.

    Returns:
      The Markdown text (no trailing newline after the last line).
    """
    cols = TABLE_METRICS
    lines = [
        *header,
        "## Metrics",
        "",
        "| scenario | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(steady_cell(metrics[n], c) for c in cols) + " |")
    lines += [
        "",
        "A steady altitude error marked (not settled) averages a window in which the run was not "
        "within 5 cm of its reference throughout (the `settled` metric).",
        "",
        "## The thesis' claims",
        "",
        "The strict reading of 5.4 and 5.5 also asks that the NMPC alone survives the fault, as the "
        "thesis reports; the lenient one counts its crash as a pass.",
        "",
        "| claim | holds (lenient) | strict | evidence |",
        "|---|---|---|---|",
    ]
    for cid, c in claims.items():
        evidence = c["evidence"] + (f"; {c['strict_evidence']}" if "strict_evidence" in c else "")
        lines.append(
            f"| `{cid}`: {claim_text[cid]} | {'yes' if c['holds'] else '**no**'}"
            f"{_sensitive_mark(c)} | {'yes' if c['strict'] else '**no**'}{_sensitive_mark(c)} | "
            f"{evidence} |"
        )
    if sensitivity is not None:
        lines += sensitivity_paragraph(sensitivity)
    lines += ["", "Scenarios: " + "; ".join(f"`{n}` {descriptions[n][0]}" for n in names), ""]
    return "\n".join(lines)


def claims_mc_record(probs, claims, samples, seed, perturbations, provenance) -> dict:
    """The content of ``claims_mc.json`` (``reproduce --samples``).

    Args:
      probs: ``metrics.claim_probabilities`` of the perturbed runs; each claim (and its
        ``strict`` reading) gets a ``nominal`` entry, in place.
      claims: the nominal run's ``metrics.check_claims``; a claim missing from it is
        ``nominal = None``.
      samples: perturbed runs per scenario.
      seed: their seed.
      perturbations: the ``monte_carlo`` table of the perturbations.
      provenance: a ``quadjax.provenance.provenance()`` dict.

    Returns:
      ``{samples, seed, perturbations, decision (DECISION_RULE), claims (probs), provenance}``.
    """
    for cid, p in probs.items():
        p["nominal"] = bool(claims[cid]["holds"]) if cid in claims else None
        p["strict"]["nominal"] = bool(claims[cid]["strict"]) if cid in claims else None
        if "sensitive" in claims.get(cid, {}):  # reproduce's runs carry it (metrics.sensitivity)
            p["sensitive"] = bool(claims[cid]["sensitive"])
    return dict(
        samples=samples,
        seed=seed,
        perturbations=perturbations,
        decision=DECISION_RULE,
        claims=probs,
        provenance=provenance,
    )


def claims_mc_table(probs, samples, seed, claim_text, preset="start") -> str:
    """The section of ``summary.md`` on the claims over perturbed runs (``reproduce --samples``).

    Args:
      probs: ``{claim id: {"holds", "samples", "ci95", "verdict", "nominal", "strict": {...}}}``
        (``claims_mc_record``'s ``claims``).
      samples: perturbed runs per scenario.
      seed: their seed.
      claim_text: ``{claim id: what the thesis claims}`` (``metrics.CLAIMS``).
      preset: ``reproduce --perturb``: ``"start"``, ``"physical"`` or ``"sensing"``.

    Returns:
      The Markdown section, starting with a blank line and ending with a newline.
    """
    physical = ("" if preset == "start" else
                ", and draws the plant's mass N(1, 5 %), inertia N(1, 10 %), each rotor's "
                "efficiency N(1, 3 %), drag lognormal(0, 0.3), rho N(1, 10 %) (factors of the "
                "run's own values) and a motor time constant U(0, 20 ms)")
    if preset == "sensing":
        physical += (", and senses with a measurement delay of 0 or 1 control step (equally "
                     "likely) and each noise block's std U(0, [2 mm, 0.5 deg, 5 mm/s, "
                     "0.05 rad/s])")
    lines = [
        "",
        f"## The claims over {samples} perturbed runs (seed {seed}"
        + ("" if preset == "start" else f", {preset} perturbations") + ")",
        "",
        "Each sample moves every scenario's start by N(0, 5 cm) in x and y and scales its UGV speed "
        f"by N(1, 5 %){physical}, the same draw for every scenario of the sample (paired). "
        + DECISION_RULE,
        "",
        "| claim | nominal (lenient / strict) | lenient: holds in (95 % interval) | "
        "strict: holds in (95 % interval) |",
        "|---|---|---|---|",
    ]

    def fraction(p):
        lo, hi = p["ci95"]
        verdict = p["verdict"] if p["verdict"] == "holds" else f"**{p['verdict']}**"
        return f"{verdict}: {p['holds']} / {p['samples']} ({lo:.0%} - {hi:.0%})"

    for cid, p in probs.items():
        yes = {True: "yes", False: "**no**", None: "-"}
        lines.append(
            f"| `{cid}`: {claim_text[cid]} | {yes[p['nominal']]} / {yes[p['strict']['nominal']]}"
            f"{_sensitive_mark(p)} | {fraction(p)} | {fraction(p['strict'])} |"
        )
    sensitive = [cid for cid, p in probs.items() if p.get("sensitive")]
    if sensitive:
        lines += ["", "A claim marked (sensitive) rests on a run whose outcome moves with a rounding "
                  "(the sensitivity twins above): its nominal verdict is no evidence, its verdict is "
                  "the one over the perturbed runs: " + "; ".join(
                      f"`{c}` {probs[c]['verdict']} (strict: {probs[c]['strict']['verdict']})"
                      for c in sensitive) + "."]
    return "\n".join(lines) + "\n"


def faults_table(names, metrics, descriptions, header) -> str:
    """``faults.md`` of ``reproduce --faults``.

    Args:
      names: the fault scenarios, in the table's order.
      metrics: ``{name: {metric: value}}`` (``metrics.to_records``).
      descriptions: ``{name: (description, settings)}`` (``quadjax.FAULT_SCENARIOS``).
      header: the first lines (``report_header``).
      sensitivity: ``None``, or ``metrics.sensitivity`` (with ``shifts_m``): a sensitive claim's
        verdicts are marked and the sensitive runs named after the claims.

    Returns:
      The Markdown text (no trailing newline after the last line).
    """
    return _runs_table(names, metrics, TABLE_METRICS, header, "scenario", "Scenarios",
                       {n: descriptions[n][0] for n in names})


def _runs_table(names, metrics, cols, header, first, legend, descriptions) -> str:
    """A Markdown table of one row per run (``first``: the first column's title) with the
    metrics ``cols`` (a metric a run lacks: ``never``), then ``legend: `name` description; ...``."""
    lines = [
        *header,
        f"| {first} | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    for n in names:
        lines.append(f"| {n} | " + " | ".join(cell(metrics[n].get(c)) for c in cols) + " |")
    lines += ["", f"{legend}: " + "; ".join(f"`{n}` {descriptions[n]}" for n in names), ""]
    return "\n".join(lines)


#: the columns of the touchdown table (``reproduce --touchdown``)
TOUCHDOWN_COLUMNS = ("outcome", "touchdown_time_s", "touchdown_vertical_speed_mps",
                     "touchdown_horizontal_speed_mps", "touchdown_tilt_deg",
                     "peak_contact_force_n", "pad_error_at_rest_m", "bounces")


def touchdown_table(names, metrics, descriptions, header) -> str:
    """``touchdown.md`` of ``reproduce --touchdown``: each run's outcome on the deck and its
    touchdown (:data:`quadjax.metrics.TOUCHDOWN_METRICS`).

    Args:
      names: the touchdown runs, in the table's order.
      metrics: ``{name: {metric: value}}`` (``metrics.to_records``).
      descriptions: ``{name: text}`` of each run.
      header: the first lines (``report_header``).

    Returns:
      The Markdown text (no trailing newline after the last line).
    """
    return _runs_table(names, metrics, TOUCHDOWN_COLUMNS, header, "run", "Runs", descriptions)


#: the rows of ``quadjax fly``'s table
FLY_METRICS = ("outcome", "event_time_s", "touchdown_time_s", "liftoff_time_s",
               "touchdown_vertical_speed_mps",
               "touchdown_horizontal_speed_mps", "touchdown_tilt_deg", "peak_contact_force_n",
               "pad_error_at_rest_m", "bounces", "settling_time_s", "steady_altitude_error_m",
               "max_overshoot_m", "max_tilt_deg", "final_position_error_m")


def fly_summary(name, mission, duration, horizon, timestep, worlds, metrics, wall) -> str:
    """``summary.md`` of ``quadjax fly``: the run's metrics in each world, side by side, and
    what differs (a changed outcome, or a number apart by more than 1 % and 1 mm / 1 mm/s)."""
    lines = [f"# quadjax fly: {name}, mission {mission}", "",
             f"{duration} s, N = {horizon}, physics step {timestep * 1000:g} ms, float64; "
             + ", ".join(f"{w} {wall[w]:.1f} s" for w in worlds) + ".", "",
             "| metric | " + " | ".join(worlds) + " |", "|---" * (len(worlds) + 1) + "|"]
    rows = [m for m in FLY_METRICS if any(m in metrics[w] for w in worlds)]
    for m in rows:
        lines.append(f"| {m} | " + " | ".join(cell(metrics[w].get(m)) for w in worlds) + " |")
    if len(worlds) == 2:
        a, b = (metrics[w] for w in worlds)
        moved = []
        for m in rows:
            x, y = a.get(m), b.get(m)
            if isinstance(x, str) or isinstance(y, str) or x is None or y is None:
                if x != y:
                    moved.append(m)
            elif abs(x - y) > max(0.01 * max(abs(x), abs(y)), 1e-3):
                moved.append(m)
        lines += ["", "Differs (outcome, or beyond 1 % and 1e-3): " + (", ".join(moved) or
                                                                     "nothing")]
    return "\n".join(lines) + "\n"


#: the metrics of the cooperative table
COOPERATIVE_METRICS = ("settling_time_s", "steady_altitude_error_m", "max_tilt_deg", "outcome")


def cooperative_table(landings, leader_follower, cooperative, header) -> str:
    """``cooperative.md`` of ``reproduce --cooperative``: each landing scenario's leader-follower
    row (the thesis' numbers) beside its cooperative one.

    Args:
      landings: the landing scenarios, in the table's order.
      leader_follower: ``{name: {metric: value}}`` of the thesis' runs.
      cooperative: the same of the cooperative runs, with ``ugv_effort`` and
        ``ugv_max_accel_mps2``.
      header: the first lines (``report_header``).

    Returns:
      The Markdown text, ending with a newline.
    """
    cols = COOPERATIVE_METRICS
    lines = [
        *header,
        "| scenario | arm | " + " | ".join(cols) + " | UGV effort (int a^2 + r^2) | UGV max accel |",
        "|---" * (len(cols) + 4) + "|",
    ]
    for n in landings:
        lf, co = leader_follower[n], cooperative[n]
        lines.append(f"| {n} | leader-follower | " + " | ".join(cell(lf[c]) for c in cols)
                     + " | 0 | 0 |")
        lines.append(
            f"| {n} | cooperative | " + " | ".join(cell(co[c]) for c in cols)
            + f" | {cell(co['ugv_effort'])} | {cell(co['ugv_max_accel_mps2'])} |"
        )
    return "\n".join(lines) + "\n"


def fleet_summary(title, duration, horizon, wall_s, fleet, vehicles) -> str:
    """``summary.md`` of ``quadjax fleet``.

    Args:
      title: what flew (``"4 x landing_l1_ge, landing, priority"``).
      duration: seconds simulated.
      horizon: the NMPC horizon N.
      wall_s: seconds the simulation took, compile included.
      fleet: the fleet's scalar metrics (``fleet_outcome`` as its name).
      vehicles: the per-vehicle metrics, lists over the vehicles (``outcome`` as names,
        ``target_error_m``, ``settling_time_s``, ``max_tilt_deg``, ``solver_failures``).

    Returns:
      The Markdown text, ending with a newline.
    """
    lines = [f"# quadjax fleet: {title}", "",
             f"{duration} s, N = {horizon}, float64; simulated (compile included) in "
             f"{wall_s:.1f} s.", "",
             "| fleet | value |", "|---|---|"]
    lines += [f"| {k} | {cell(v)} |" for k, v in fleet.items()]
    lines += ["", "| vehicle | outcome | target error (m) | settling time (s) | max tilt (deg) |"
              " solver failures |", "|---|---|---|---|---|---|"]
    for i in range(len(vehicles["outcome"])):
        lines.append(
            f"| {i} | {vehicles['outcome'][i]} | {cell(vehicles['target_error_m'][i])} | "
            f"{cell(vehicles['settling_time_s'][i])} | "
            f"{cell(vehicles['max_tilt_deg'][i])} | {vehicles['solver_failures'][i]} |")
    return "\n".join(lines) + "\n"


def duration_text(seconds: float) -> str:
    """A duration for a person.

    Args:
      seconds: the duration.

    Returns:
      Whole seconds below 2 minutes, whole minutes below 2 hours, else whole hours with
      thousands separators (``"42 s"``, ``"17 min"``, ``"1,234 h"``).
    """
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:,.0f} h"


def sweep_plan_text(config, where, seconds, memory_bytes) -> str:
    """The line ``quadjax sweep`` prints before it starts.

    Args:
      config: the ``SweepConfig`` (its runs, duration, dimensions, dtype, chunk).
      where: on what the chunks run (``"on 1 device(s)"``, a Dask cluster's description).
      seconds: the estimated simulation time (``sweeps.estimate_seconds``).
      memory_bytes: the estimated peak memory (``sweeps.estimate_memory``).
    """
    return (
        f"quadjax sweep: {config.n_runs} runs of {config.duration} s "
        f"({' x '.join(f'{n} {len(v)}' for n, v in config.dims)}), {config.dtype}, "
        f"{config.chunk} runs per compiled chunk, {where}; "
        f"estimated {duration_text(seconds)} of simulation on a 2-core CPU "
        f"plus compiling, {memory_bytes / 1e9:.1f} GB"
    )


def sweep_done_text(out, n_runs, wall_s, counts) -> str:
    """The line ``quadjax sweep`` prints at the end.

    Args:
      out: the sweep's directory.
      n_runs: its runs.
      wall_s: seconds the sweep took.
      counts: ``{outcome name: runs}`` (zero counts are left out).
    """
    return (
        f"wrote {out}/results.nc ({n_runs} runs in {wall_s:.1f} s; "
        + ", ".join(f"{n} {c}" for n, c in counts.items() if c)
        + f"); reload with quadjax.load_sweep({out!r}), plot with `quadjax plot {out}`"
    )


def tune_summary(config, result) -> str:
    """``summary.md`` of ``quadjax tune``.

    Args:
      config: the ``TuneConfig`` (parameters, objective, optimiser, sizes, the run sets).
      result: the ``TuneResult`` (objectives before and after, the best iteration, the initial
        and tuned parameters).

    Returns:
      The Markdown text, ending with a newline; a change is given in percent of its start.
    """

    def pct(a, b):
        return "" if a is None or b is None or a == 0 else f" ({(b - a) / a:+.1%})"

    r = result
    lines = [
        f"# quadjax tune: {', '.join(config.parameters)}",
        "",
        f"{config.objective} objective, effort weight {config.effort_weight}; {config.optimizer} "
        f"lr {config.learning_rate}, {config.iterations} iterations, N = {config.horizon}, "
        f"{config.duration} s per run, {len(config.train)} training and {len(config.heldout)} "
        f"held-out runs; best at iteration {r.best_iteration}.",
        "",
        "| objective | before | after |",
        "|---|---|---|",
        f"| train | {r.train_before:.5g} | {r.train_after:.5g}{pct(r.train_before, r.train_after)} |",
    ]
    if r.heldout_before is not None:
        lines.append(
            f"| held out | {r.heldout_before:.5g} | {r.heldout_after:.5g}"
            f"{pct(r.heldout_before, r.heldout_after)} |"
        )
    lines += ["", "| parameter | before | after |", "|---|---|---|"]
    for n in config.parameters:
        b = np.atleast_1d(r.initial[n])
        a = np.atleast_1d(r.params[n])
        lines.append(
            f"| {n} | {', '.join(f'{v:.4g}' for v in b)} | {', '.join(f'{v:.4g}' for v in a)} |"
        )
    return "\n".join(lines) + "\n"


def sensitivity_table(scenario, duration, horizon, at, metrics, parameters, values, jacobian) -> str:
    """What ``quadjax sensitivity`` prints: a title line and a Markdown table of each metric's
    value and its derivatives.

    Args:
      scenario: the scenario's name.
      duration: seconds simulated.
      horizon: the NMPC horizon N.
      at: the point, as text (the DataArray's ``at`` attribute).
      metrics: the metrics' names (rows).
      parameters: the parameters' names (columns).
      values: the metrics' values, ``(len(metrics),)``.
      jacobian: ``d metric / d parameter``, ``(len(metrics), len(parameters))``.

    Returns:
      The text, lines joined by newlines, ending with a newline.
    """
    lines = [
        f"d metric / d parameter, {scenario}, {duration} s, N = {horizon} "
        f"(forward mode), at {at}",
        "| metric | value | " + " | ".join(f"d/d {p}" for p in parameters) + " |",
        "|---" * (len(parameters) + 2) + "|",
    ]
    for i, m in enumerate(metrics):
        row = " | ".join(f"{v:.4g}" for v in jacobian[i])
        lines.append(f"| {m} | {float(values[i]):.4g} | {row} |")
    return "\n".join(lines) + "\n"
