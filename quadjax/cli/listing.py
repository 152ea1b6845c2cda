"""``quadjax list``: scenarios, overrides, metrics, predictions, options, examples."""

from __future__ import annotations

from ..closed_loop import SimConfig
from ..fleets import FLEET_DEFAULTS, FLEET_UNITS
from ..metrics import METRIC_NAMES, TOUCHDOWN_METRICS
from ..ocp import SolverConfig
from ..options import options as options_schema
from ..options import table as options_table
from ..scenarios import FAULT_SCENARIOS, SCENARIOS, override_table
from ..sweeps import FLEET_NAMES, PREDICTIONS, SWEEP_SIM_KEYS
from ..tuning import TuneConfig
from . import common


def run(args) -> int:
    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}"
        if isinstance(v, (list, tuple)):
            return "(" + ", ".join(fmt(x) for x in v) + ")"
        return str(v)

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
            "overrides (scenario() keywords, sweep grid / monte_carlo keys): name, default, unit;"
            " a QuadParams field bare sets model and plant, model_<field> / plant_<field> one:"
        ]
        lines += [f"  {n:<28} {fmt(v):<24} {u}".rstrip() for n, v, u in override_table()]
    if what in ("all", "metrics"):
        lines += ["metrics (run_metrics; sweep data variables):"]
        lines += [f"  {n}" for n in METRIC_NAMES]
        lines += ["  and of a touchdown or take-off run: " + ", ".join(TOUCHDOWN_METRICS)]
    if what in ("all", "fleet"):
        lines += ["fleet settings (quadjax.fleet() keywords, `quadjax fleet --set`; "
                  f"{', '.join(FLEET_NAMES)} are also grid / monte_carlo keys of a sweep with "
                  "`fleet = n`): name, default, unit:"]
        lines += [f"  {n:<28} {fmt(v):<24} {FLEET_UNITS[n]}".rstrip()
                  for n, v in FLEET_DEFAULTS.items()]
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
            (SimConfig, "sim", "SimConfig: the closed loop (a sweep config takes "
             f"{', '.join(k for k in SWEEP_SIM_KEYS if k in options_schema(SimConfig))} "
             "as keys)"),
            (SolverConfig, "solver", "SolverConfig: the NMPC's solver (SimConfig(solver=...); a "
             f"sweep config takes "
             f"{', '.join(k for k in SWEEP_SIM_KEYS if k in options_schema(SolverConfig))})"),
            (TuneConfig, "tune", "a tune config (`quadjax tune`)"),
        ):
            lines += [f"options of {where}: name, default, rule, doc:"]
            lines += [f"  {prefix + '.' + n:<24} {fmt(d)!s:<10} {rule}; {doc}"
                      for n, _, d, rule, doc in options_table(cls)]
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

