"""The reports of the command line: byte for byte the text the command line wrote before they
moved into ``quadjax.reports``.

Oracle: ``tests/data/reports_before.json``, the inputs (metrics, claims, fleet and tuning records,
provenance, sizes) and the Markdown files of a ``quadjax reproduce --samples 2 --faults
--cooperative``, a ``quadjax fleet`` and a ``quadjax tune`` run made with the renderers still inside
``quadjax/cli.py`` and ``quadjax/tuning.py``. No simulation runs here.
"""

import copy
import json
import math
import pathlib
import re
import types

import numpy as np
import pytest

from quadjax import reports

DATA = json.loads((pathlib.Path(__file__).parent / "data" / "reports_before.json").read_text())


def _header(md, title_lines=5):
    """The first lines of a golden report and the simulated time they give."""
    lines = md.split("\n")[:title_lines]
    t_sim = float(re.search(r"in ([0-9.]+) s\.", lines[2]).group(1))
    return lines, t_sim


def test_reproduce_header_is_the_one_written():
    rep = DATA["reproduce"]
    lines, t_sim = _header(rep["summary_md"])
    title = lines[0].removeprefix("# ")
    got = reports.report_header(title, len(rep["names"]), rep["steps"], rep["horizon"],
                                "float64", t_sim, DATA["provenance"])
    assert got == lines
    # a run without a commit says so
    other = reports.report_header(title, 1, 2, 3, "float32", 0.04, {})
    assert other[2] == "1 scenarios x 2 steps, N = 3, float32; simulated (compile included) in 0.0 s."
    assert "(no checkout)" in other[3]


def test_reproduce_summary_and_claims_over_samples_are_the_ones_written():
    rep = DATA["reproduce"]
    header, _ = _header(rep["summary_md"])
    descriptions = {n: tuple(d) for n, d in rep["descriptions"].items()}
    text = reports.reproduce_summary(rep["names"], rep["metrics"], rep["claims"],
                                     DATA["claim_text"], descriptions, header)
    text += reports.claims_mc_table(rep["claims_mc"], rep["samples"], rep["seed"],
                                    DATA["claim_text"])
    assert text == rep["summary_md"]


def test_claims_over_samples_record_is_the_one_written():
    rep = DATA["reproduce"]
    written = rep["claims_mc_record"]
    probs = copy.deepcopy(written["claims"])
    for p in probs.values():  # as metrics.claim_probabilities returns them
        del p["nominal"], p["strict"]["nominal"]
    record = reports.claims_mc_record(probs, rep["claims"], written["samples"], written["seed"],
                                      written["perturbations"], DATA["provenance"])
    assert record.pop("provenance") == DATA["provenance"]
    assert record == written
    assert written["decision"] == reports.DECISION_RULE


def test_faults_table_is_the_one_written():
    f = DATA["faults"]
    header, _ = _header(f["md"])
    text = reports.faults_table(f["names"], f["metrics"],
                                {n: tuple(d) for n, d in f["descriptions"].items()}, header)
    assert text == f["md"]


def test_cooperative_table_is_the_one_written():
    c = DATA["cooperative"]
    header, _ = _header(c["md"])
    text = reports.cooperative_table(c["landings"], DATA["reproduce"]["metrics"],
                                     c["cooperative"], header)
    assert text == c["md"]


def test_fleet_summary_is_the_one_written():
    f = DATA["fleet"]
    rec, a = f["record"], f["record"]["arguments"]
    title = f"{a['n']} x {a['scenario']}, {a['mission']}, {a['scheme']}"
    text = reports.fleet_summary(title, a["duration"], a["horizon"], rec["wall_s"], rec["fleet"],
                                 rec["vehicles"])
    assert text == f["md"]


def test_tune_summary_is_the_one_written():
    t = DATA["tune"]
    cfg = t["config"]
    config = types.SimpleNamespace(
        parameters=tuple(cfg["parameters"]), objective="tracking", effort_weight=0.1,
        optimizer="adam", learning_rate=0.1, iterations=cfg["iterations"], horizon=cfg["horizon"],
        duration=cfg["duration"], train=(cfg["train"],), heldout=(cfg["heldout"],),
    )
    h = t["history"]
    best = t["iteration"]
    result = types.SimpleNamespace(
        params={k: np.asarray(v) for k, v in t["tuned"].items()},
        initial={k: np.asarray(v) for k, v in t["initial"].items()},
        best_iteration=best, train_before=h[0]["train"], train_after=t["train_objective"],
        heldout_before=h[0]["heldout"], heldout_after=h[best]["heldout"],
    )
    assert reports.tune_summary(config, result) == t["md"]
    # without a held-out set there is no held-out row
    config.heldout = ()
    result.heldout_before = result.heldout_after = None
    assert "| held out |" not in reports.tune_summary(config, result)


@pytest.mark.parametrize(
    "value, text",
    [(None, "never"), (0.0, "0"), (1 / 3, "0.3333"), (math.nan, "nan"), (12345.6, "1.235e+04"),
     (3, "3"), (True, "True"), ("crashed", "crashed")],
)
def test_cell(value, text):
    assert reports.cell(value) == text


def test_steady_cell_marks_an_unsettled_run():
    m = dict(steady_altitude_error_m=0.01, settled=False, max_tilt_deg=2.0)
    assert reports.steady_cell(m, "steady_altitude_error_m") == "0.01 (not settled)"
    assert reports.steady_cell(dict(m, settled=True), "steady_altitude_error_m") == "0.01"
    assert reports.steady_cell(m, "max_tilt_deg") == "2"


@pytest.mark.parametrize("seconds, text", [(5, "5 s"), (119.4, "119 s"), (600, "10 min"),
                                           (7200, "2 h"), (3.6e7, "10,000 h")])
def test_duration_text(seconds, text):
    assert reports.duration_text(seconds) == text


def test_sweep_lines():
    config = types.SimpleNamespace(
        n_runs=4, duration=0.05, dims=[("rho", (4.0, 8.6)), ("horizon", (3,)), ("sample", (0,))],
        dtype="float64", chunk=16,
    )
    assert reports.sweep_plan_text(config, "on 1 device(s)", 0.2, 1.5e9) == (
        "quadjax sweep: 4 runs of 0.05 s (rho 2 x horizon 1 x sample 1), float64, 16 runs per "
        "compiled chunk, on 1 device(s); estimated 0 s of simulation on a 2-core CPU plus "
        "compiling, 1.5 GB"
    )
    assert reports.sweep_done_text("out/s", 4, 12.34, {"flying": 3, "crashed": 0, "landed": 1}) == (
        "wrote out/s/results.nc (4 runs in 12.3 s; flying 3, landed 1); reload with "
        "quadjax.load_sweep('out/s'), plot with `quadjax plot out/s`"
    )


def test_sensitivity_table():
    text = reports.sensitivity_table("hover", 6.0, 50, '{"rho": 4.0}', ["max_tilt_deg"],
                                     ["rho", "speed"], np.array([1.5]), np.array([[0.25, -2e-5]]))
    assert text == (
        'd metric / d parameter, hover, 6.0 s, N = 50 (forward mode), at {"rho": 4.0}\n'
        "| metric | value | d/d rho | d/d speed |\n"
        "|---|---|---|---|\n"
        "| max_tilt_deg | 1.5 | 0.25 | -2e-05 |\n"
    )
