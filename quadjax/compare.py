"""Two ``quadjax reproduce`` run directories compared: which values moved, by how much, and whether
the runs agree as runs on two machines should (``quadjax compare NEW BASE``).

The rule (docs/development.md, "Numbers that travel"): on the same machine and build every value
is identical; across machines and builds

* every claim's verdict is the same, except a claim that is *sensitive* in either run (its
  nominal verdict moves with a rounding, ``metrics.sensitivity``), which is compared by its
  Monte-Carlo verdict (``claims_mc.json``) where both runs have one;
* every run that is sensitive in neither has the same outcome and every numeric metric within
  ``rtol`` (relative to the larger magnitude, with ``atol`` for values at zero);
* a sensitive run's metrics are listed, never judged.

Only data in, text out: no JAX, no simulation.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["RTOL", "ATOL", "PROVENANCE_KEYS", "compare", "load_run", "format_comparison"]

#: the relative tolerance of a metric across machines where the compiled kernels run (their
#: arithmetic is the source's on every CPU; XLA's own fused code around them is not)
RTOL = 1e-9
#: a metric's absolute tolerance next to zero (metres, seconds, degrees)
ATOL = 1e-12
#: what the report prints of each run's provenance
PROVENANCE_KEYS = ("git_commit", "cpu", "cpu_isa", "kernels", "native_compiler", "native_flags",
                   "jax_version", "jaxlib_version", "dtype")


def load_run(folder) -> dict:
    """``metrics.json``, ``claims.json`` and (when present) ``claims_mc.json`` of a reproduce run;
    ``ValueError`` naming the file when one is missing or not JSON."""
    folder = Path(folder)
    out = {}
    for name, required in (("metrics", True), ("claims", True), ("claims_mc", False)):
        path = folder / f"{name}.json"
        if not path.exists():
            if required:
                raise ValueError(f"{path}: no such file (not a `quadjax reproduce` directory?)")
            continue
        try:
            out[name] = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path}: not readable JSON ({e})") from None
    return out


def _numeric(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _close(a, b, rtol, atol) -> bool:
    if a is None or b is None:
        return a is b
    if _numeric(a) and _numeric(b):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return abs(a - b) <= max(atol, rtol * max(abs(a), abs(b)))
    return a == b


def _rel(a, b) -> float:
    if not (_numeric(a) and _numeric(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b), 1e-300)


def _sensitive_runs(run) -> set:
    sens = run["metrics"].get("sensitivity", {})
    return {n for n, r in sens.get("runs", {}).items() if r.get("sensitive")}


def _sensitive_claims(run) -> set:
    return {c for c, v in run["claims"].items()
            if isinstance(v, dict) and v.get("sensitive")}


def compare(new, base, rtol: float = RTOL, atol: float = ATOL) -> dict:
    """Compare two loaded runs (``load_run``).

    Returns ``{"identical": bool, "agree": bool, "claims": [...], "metrics": [...], "sensitive":
    sorted runs, "sensitive_claims": sorted claims, "provenance": (new, base)}``: ``identical``
    when every shared value is equal, ``agree`` when the runs meet the rule of the module
    docstring; each list entry a dict with ``key``, ``new``, ``base``, ``status`` (``"equal"``,
    ``"within"``, ``"moved"``, ``"sensitive"``) and for numbers ``rel`` (relative difference).
    """
    sens = _sensitive_runs(new) | _sensitive_runs(base)
    sens_claims = _sensitive_claims(new) | _sensitive_claims(base)
    claims = []
    for cid in sorted(set(new["claims"]) & set(base["claims"]) - {"provenance"}):
        a, b = new["claims"][cid], base["claims"][cid]
        va, vb = (a["holds"], a["strict"]), (b["holds"], b["strict"])
        status = "equal" if va == vb else "moved"
        if cid in sens_claims:
            mc = [r.get("claims_mc", {}).get("claims", {}).get(cid) for r in (new, base)]
            if None in mc:  # no Monte-Carlo verdict to judge by: equal, or not judged
                status = "equal" if va == vb else "sensitive"
            else:
                ma = (mc[0]["verdict"], mc[0]["strict"]["verdict"])
                mb = (mc[1]["verdict"], mc[1]["strict"]["verdict"])
                va, vb = ma, mb
                status = "equal" if ma == mb else "moved"
        claims.append(dict(key=cid, new=va, base=vb, status=status))
    metrics = []
    for name in sorted(set(new["metrics"]) & set(base["metrics"]) - {"provenance", "sensitivity"}):
        a, b = new["metrics"][name], base["metrics"][name]
        for k in sorted(set(a) & set(b)):
            x, y = a[k], b[k]
            equal = _close(x, y, 0.0, 0.0)
            if equal:
                status = "equal"
            elif name in sens:
                status = "sensitive"
            else:
                status = "within" if _close(x, y, rtol, atol) else "moved"
            entry = dict(key=f"{name}/{k}", new=x, base=y, status=status)
            if _numeric(x) and _numeric(y):
                entry["rel"] = _rel(x, y)
            metrics.append(entry)
    everything = claims + metrics
    return dict(
        identical=all(e["status"] == "equal" for e in everything),
        agree=all(e["status"] in ("equal", "within", "sensitive") for e in everything),
        claims=claims,
        metrics=metrics,
        sensitive=sorted(sens),
        sensitive_claims=sorted(sens_claims),
        provenance=tuple(r["metrics"].get("provenance", {}) for r in (new, base)),
        rtol=rtol,
        atol=atol,
    )


def _show(v) -> str:
    return f"{v:.17g}" if isinstance(v, float) else repr(v)


def format_comparison(result, names=("new", "base")) -> str:
    """The comparison as text: both provenances, every value that is not equal, a verdict."""
    lines = []
    for label, prov in zip(names, result["provenance"], strict=True):
        parts = [f"{k}={prov.get(k)}" for k in PROVENANCE_KEYS if k in prov]
        lines.append(f"{label}: " + ("; ".join(parts) or "(no provenance)"))
    for group in ("claims", "metrics"):
        entries = result[group]
        moved = [e for e in entries if e["status"] != "equal"]
        counts = {s: sum(e["status"] == s for e in entries)
                  for s in ("equal", "within", "moved", "sensitive")}
        lines.append(f"{group}: {len(entries)} compared: " + ", ".join(
            f"{n} {s}" for s, n in counts.items() if n))
        for e in moved:
            rel = f" (relative {e['rel']:.2e})" if "rel" in e else ""
            lines.append(f"  [{e['status']}] {e['key']}: {_show(e['new'])} vs "
                         f"{_show(e['base'])}{rel}")
    if result["sensitive"] or result["sensitive_claims"]:
        lines.append("sensitive (not judged by value): runs " + (
            ", ".join(result["sensitive"]) or "none") + "; claims " + (
            ", ".join(result["sensitive_claims"]) or "none") + " (judged by their Monte-Carlo "
            "verdicts where both runs have them)")
    if result["identical"]:
        verdict = "identical: every shared value is the same"
    elif result["agree"]:
        verdict = (f"agree: the same claims, every non-sensitive metric within rtol "
                   f"{result['rtol']:g} (atol {result['atol']:g})")
    else:
        verdict = (f"DISAGREE: a claim or a non-sensitive metric moved beyond rtol "
                   f"{result['rtol']:g} (atol {result['atol']:g})")
    lines.append(verdict)
    return "\n".join(lines)
