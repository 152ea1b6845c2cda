"""Sensitivity verdicts (``metrics.sensitivity``) and run comparison across machines
(``quadjax.compare``, ``quadjax compare``): pure data, no simulation.

Oracle: the chapter-5 records of ``tests/data/reports_before.json`` (a real reproduce run), edited
by hand into the cases a second machine produces: a rounding-level change, a real change, a
flipped outcome of a touch / crash run.
"""

import copy
import json
import pathlib

import pytest

from quadjax import compare, reports
from quadjax.cli import main
from quadjax.metrics import CLAIM_SCENARIOS, CLAIMS, check_claims, sensitivity, sensitivity_shifts

DATA = json.loads((pathlib.Path(__file__).parent / "data" / "reports_before.json").read_text())
NOMINAL = copy.deepcopy(DATA["reproduce"]["metrics"])  # a 0.5-s run: nothing has settled yet,
NOMINAL["rotor_l1_ge"].update(settling_time_s=4.82, settled=True)  # as if the L1 had (chapter 5)


def _landed(m, t=4.8):
    """The rotor-loss run of the NMPC alone ended as a soft touchdown at its landing point
    instead (settled there from the touchdown on)."""
    m = copy.deepcopy(m)
    m["rotor_nmpc_ge"].update(outcome="landed", event_time_s=t, touchdown_speed_mps=0.2,
                              settling_time_s=t)
    return m


def test_claim_scenarios_name_what_check_claims_reads():
    """Each claim is judged exactly when its scenarios ran: drop one, the claim disappears."""
    assert set(CLAIM_SCENARIOS) == set(CLAIMS)
    for cid, names in CLAIM_SCENARIOS.items():
        assert cid in check_claims(NOMINAL)
        for n in names:
            assert cid not in check_claims({k: v for k, v in NOMINAL.items() if k != n})


def test_identical_twins_are_not_sensitive():
    s = sensitivity(NOMINAL, [copy.deepcopy(NOMINAL), copy.deepcopy(NOMINAL)])
    assert not any(r["sensitive"] for r in s["runs"].values())
    assert not any(c["sensitive"] for c in s["claims"].values())


def test_a_flipped_outcome_marks_its_run_and_the_claims_that_read_it():
    """One twin of the rotor-loss run touches down where the nominal flies on: the run and claim
    5.5 are sensitive (its lenient verdict flips: the touchdown reaches the platform first),
    nothing else is."""
    s = sensitivity(NOMINAL, [_landed(NOMINAL), copy.deepcopy(NOMINAL)])
    assert [n for n, r in s["runs"].items() if r["sensitive"]] == ["rotor_nmpc_ge"]
    assert s["runs"]["rotor_nmpc_ge"]["outcomes"] == ["flying", "landed", "flying"]
    c = s["claims"]["rotor_l1_settles_sooner"]
    assert c["sensitive"] and c["runs"] == ["rotor_nmpc_ge"]
    assert c["verdicts"][0] != c["verdicts"][1]  # the verdict itself moved
    assert [k for k, v in s["claims"].items() if v["sensitive"]] == ["rotor_l1_settles_sooner"]


def test_shifts_are_1e_9_m_in_float64_and_widened_where_they_would_round_away():
    import numpy as np

    assert sensitivity_shifts(np.array([[2.0, 0, 5]]), np.float64) == (1e-9, -1e-9)
    d, m = sensitivity_shifts(np.array([[2.0, 0, 5]], np.float32), np.float32)
    assert d == -m and np.float32(2.0) + np.float32(d) != np.float32(2.0)


def test_summary_marks_sensitive_claims_and_names_the_runs():
    rep = DATA["reproduce"]
    s = sensitivity(NOMINAL, [_landed(NOMINAL), copy.deepcopy(NOMINAL)])
    s["shifts_m"] = [1e-9, -1e-9]
    claims = copy.deepcopy(rep["claims"])
    for cid, c in claims.items():
        c["sensitive"] = s["claims"][cid]["sensitive"]
    header = ["# t", ""]
    text = reports.reproduce_summary(rep["names"], NOMINAL, claims, DATA["claim_text"],
                                     {n: tuple(d) for n, d in rep["descriptions"].items()},
                                     header, s)
    row = next(line for line in text.split("\n") if line.startswith("| `rotor_l1_settles_sooner`"))
    assert row.count("(sensitive)") == 2
    assert "`rotor_nmpc_ge` (flying / landed / flying: nominal, +, -)" in text
    others = [ln for ln in text.split("\n") if ln.startswith("| `") and "rotor_l1" not in ln]
    assert not any("(sensitive)" in ln for ln in others)
    quiet = sensitivity(NOMINAL, [NOMINAL, NOMINAL]) | {"shifts_m": [1e-9, -1e-9]}
    assert "every nominal verdict stands" in "\n".join(reports.sensitivity_paragraph(quiet))


def _write(folder, metrics, claims, sens=None, mc=None, cpu="CPU A"):
    folder.mkdir()
    prov = {"cpu": cpu, "native_flags": "-O3 -march=native -ffp-contract=off", "kernels": "native"}
    m = dict(metrics, provenance=prov)
    if sens is not None:
        m["sensitivity"] = sens
    (folder / "metrics.json").write_text(json.dumps(m))
    (folder / "claims.json").write_text(json.dumps(dict(claims, provenance=prov)))
    if mc is not None:
        (folder / "claims_mc.json").write_text(json.dumps(mc))
    return folder


def _run(folder, metrics, sens_runs=(), sens_claims=(), mc=None, cpu="CPU A"):
    claims = check_claims(metrics)
    for cid, c in claims.items():
        c["sensitive"] = cid in sens_claims
    sens = {"runs": {n: {"sensitive": n in sens_runs, "outcomes": []} for n in metrics}}
    return _write(folder, metrics, claims, sens, mc, cpu)


def test_compare_identical_within_and_moved(tmp_path, capsys):
    """The same run: identical (exit 0 even at rtol 0). A metric moved by 1e-12 relative: not
    identical, but within 1e-9 (exit 0), while the exact guard fails (exit 1). Moved by 1e-6:
    the runs disagree (exit 1), and the report names the value and both CPUs."""
    a = _run(tmp_path / "a", NOMINAL)
    assert main(["compare", str(a), str(a), "--rtol", "0", "--atol", "0"]) == 0
    near = copy.deepcopy(NOMINAL)
    near["landing_l1_ge"]["max_tilt_deg"] *= 1 + 1e-12
    b = _run(tmp_path / "b", near, cpu="CPU B")
    assert main(["compare", str(b), str(a)]) == 0
    out = capsys.readouterr().out
    assert "agree" in out and "[within] landing_l1_ge/max_tilt_deg" in out
    assert "cpu=CPU B" in out and "cpu=CPU A" in out and "-ffp-contract=off" in out
    assert main(["compare", str(b), str(a), "--rtol", "0", "--atol", "0"]) == 1
    far = copy.deepcopy(NOMINAL)
    far["landing_l1_ge"]["max_tilt_deg"] *= 1 + 1e-6
    c = _run(tmp_path / "c", far)
    assert main(["compare", str(c), str(a)]) == 1
    assert "[moved] landing_l1_ge/max_tilt_deg" in capsys.readouterr().out


def test_compare_judges_a_sensitive_claim_by_its_monte_carlo_verdict(tmp_path, capsys):
    """Machine B's rotor-loss run touches down (its nominal 5.5 verdict flips), and both runs mark
    it sensitive: its metrics are not judged, and the claim compares by the Monte-Carlo verdicts,
    which agree; with different Monte-Carlo verdicts the runs disagree."""
    def mc(verdict):
        claims = {cid: {"verdict": "holds", "strict": {"verdict": "holds"}} for cid in CLAIMS}
        claims["rotor_l1_settles_sooner"]["verdict"] = verdict
        return {"claims": claims}

    sens = dict(sens_runs=("rotor_nmpc_ge",), sens_claims=("rotor_l1_settles_sooner",))
    a = _run(tmp_path / "a", NOMINAL, mc=mc("undecided"), **sens)
    b = _run(tmp_path / "b", _landed(NOMINAL), mc=mc("undecided"), **sens)
    assert check_claims(_landed(NOMINAL))["rotor_l1_settles_sooner"]["holds"] != check_claims(
        NOMINAL)["rotor_l1_settles_sooner"]["holds"]
    assert main(["compare", str(b), str(a)]) == 0
    out = capsys.readouterr().out
    assert "[sensitive] rotor_nmpc_ge/outcome" in out and "agree" in out
    c = _run(tmp_path / "c", _landed(NOMINAL), mc=mc("holds"), **sens)
    assert main(["compare", str(c), str(a)]) == 1
    # not sensitive in either run: the flipped verdict is a disagreement
    d = _run(tmp_path / "d", NOMINAL)
    e = _run(tmp_path / "e", _landed(NOMINAL))
    assert main(["compare", str(e), str(d)]) == 1
    assert "[moved] rotor_l1_settles_sooner" in capsys.readouterr().out


def test_compare_bad_input_is_one_line(tmp_path, capsys):
    assert main(["compare", str(tmp_path), str(tmp_path)]) == 2
    assert "metrics.json: no such file" in capsys.readouterr().err
    a = _run(tmp_path / "a", NOMINAL)
    assert main(["compare", str(a), str(a), "--rtol", "-1"]) == 2
    (tmp_path / "a" / "claims.json").write_text("{")
    with pytest.raises(ValueError, match="claims.json: not readable JSON"):
        compare.load_run(a)
