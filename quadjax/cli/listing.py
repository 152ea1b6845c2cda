"""``quadjax list``: scenarios, overrides, metrics, predictions, options, examples."""

from __future__ import annotations

from ..closed_loop import SimConfig
from ..fleets import FLEET_SETTINGS
from ..metrics import METRIC_NAMES, TOUCHDOWN_METRICS
from ..ocp import SolverConfig
from ..options import options as options_schema
from ..scenarios import (
    FAULT_SCENARIOS,
    OWN_SETTINGS,
    SCENARIOS,
    SETTINGS,
    override_names,
    override_table,
)
from ..sweeps import FLEET_NAMES, PREDICTIONS, SweepConfig
from ..sweeps.config import KEYS as SWEEP_KEYS
from ..sweeps.config import SIM_ALIASES
from ..tuning import SIM_ALIASES as TUNE_ALIASES
from ..tuning import TuneConfig
from . import common


def run(args) -> int:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (list, tuple)):
            return "(" + ", ".join(fmt(x) for x in v) + ")"
        return str(v)

    def rows(specs, prefix=""):
        """One kind of table for every declaration: name, default, unit, rule; doc."""
        return [f"  {prefix + n:<28} {fmt(st.default)!s:<10} {st.unit or '-':<8} {st.rule}; "
                f"{st.doc}" for n, st in specs.items()]

    what = args.what
    lines = []
    if what in ("all", "scenarios"):
        lines += ["scenarios (the thesis' chapter 5; `quadjax reproduce`):"]
        lines += [f"  {n:<16} {d}" for n, (d, _) in SCENARIOS.items()]
    if what in ("all", "faults"):
        lines += ["fault scenarios (`quadjax reproduce --faults`, a sweep's scenario):"]
        lines += [f"  {n:<22} {d}" for n, (d, _) in FAULT_SCENARIOS.items()]
    if what in ("all", "missions"):
        lines += ["missions (scenario(name, mission=...), `quadjax fly --mission`):",
                  "  hover_above      the thesis' reference, landing_height above the deck "
                  "(default)",
                  "  touchdown        descend onto the deck, detect the touchdown, idle the rotors",
                  "  takeoff          from rest on the deck, rotors idle, to landing_height above it"]
    if what in ("all", "overrides"):
        lines += [
            "overrides (scenario() keywords, sweep grid / monte_carlo keys): name, default, unit, "
            "rule; doc;"
            " a QuadParams field bare sets model and plant, model_<field> / plant_<field> one:"
        ]
        declared = {**SETTINGS, **OWN_SETTINGS}
        lines += rows({n: declared[n] for n in override_names() if n in declared})
        lines += [f"  {n:<28} {fmt(v)!s:<10} {u or '-':<8} a vehicle field (QuadParams)"
                  for n, v, u in override_table() if n not in declared]
    if what in ("all", "metrics"):
        lines += ["metrics (run_metrics; sweep data variables):"]
        lines += [f"  {n}" for n in METRIC_NAMES]
        lines += ["  and of a touchdown or take-off run: " + ", ".join(TOUCHDOWN_METRICS)]
    if what in ("all", "fleet"):
        lines += ["fleet settings (quadjax.fleet() keywords, `quadjax fleet --set`; "
                  f"{', '.join(FLEET_NAMES)} are also grid / monte_carlo keys of a sweep with "
                  "`fleet = n`): name, default, unit, rule; doc:"]
        lines += rows(FLEET_SETTINGS)
    if what in ("all", "predictions"):
        lines += ["prediction models (scenario(name, prediction=...), a sweep's `prediction`):"]
        lines += [
            f"  {n:<14} "
            + (", ".join(f"scenario({k}={v!r})" for k, v in kw.items()) or "the stock model")
            for n, kw in PREDICTIONS.items()
        ]
    if what in ("all", "examples"):
        lines += ["example configs shipped with the package (copy one and edit it):"]
        lines += [f"  {p.stem:<16} {p}" for p in sorted(common.EXAMPLES.glob("*.toml"))]
    if what in ("all", "options"):
        for cls, prefix, where in (
            (SweepConfig, "sweep", "a sweep config (`quadjax sweep`; its tables: docs/sweeps.md)"),
            (TuneConfig, "tune", "a tune config (`quadjax tune`; aliases: " + ", ".join(
                f"{k} = sim.{v}" for k, v in TUNE_ALIASES.items()) + ")"),
            (SimConfig, "sim", "SimConfig: the closed loop (a sweep's or a tune config's [sim] "
             "table; a sweep's aliases: " + ", ".join(f"{k} = sim.{v}" for k, v in SIM_ALIASES.items())
             + ")"),
            (SolverConfig, "sim.solver", "SolverConfig: the NMPC's solver (SimConfig(solver="
             "...); a config's [sim.solver] table)"),
        ):
            lines += [f"options of {where}: name, default, unit, rule; doc:"]
            specs = options_schema(cls)
            if cls is SweepConfig:  # the keys of a config file (not the fields it sets itself)
                specs = {n: st for n, st in specs.items() if n in SWEEP_KEYS}
            lines += rows(specs, prefix + ".")
    print("\n".join(lines))
    return 0


def add_parser(sub) -> None:
    ls = sub.add_parser(
        "list", help="scenarios, fault scenarios, overrides (defaults, units), metrics, models, "
        "options"
    )
    ls.add_argument(
        "what",
        nargs="?",
        default="all",
        choices=["all", "scenarios", "faults", "missions", "overrides", "metrics",
                 "predictions", "fleet", "options", "examples"],
        help="what to list (default: all)",
    )

