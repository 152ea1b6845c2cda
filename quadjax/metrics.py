"""Per-run metrics of a closed-loop ``Trajectory`` and the thesis' chapter-5 claims checked on them.

``run_metrics`` is pure ``jax.numpy`` (vmap it over a batch, differentiate the smooth ones for tuning);
``to_records`` turns a batch into plain Python dicts (``None`` for "never"), and ``check_claims``
states which of the thesis' claims hold, with the numbers behind each verdict.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from .closed_loop import STATUS, Trajectory
from .dynamics import position, quaternion
from .mpc import RESULTS

__all__ = [
    "METRIC_NAMES",
    "SETTLE_RADIUS_M",
    "STEADY_WINDOW_S",
    "DIVERGENCE_GROWTH",
    "DIVERGENCE_FLOOR_M",
    "run_metrics",
    "TOUCHDOWN_METRICS",
    "touchdown_metrics",
    "to_records",
    "check_claims",
    "claim_probabilities",
    "wilson_interval",
    "decide",
    "CLAIMS",
    "CLAIM_SCENARIOS",
    "STRICT_READINGS",
    "SENSITIVITY_SHIFT_M",
    "sensitivity_shifts",
    "sensitivity",
]

SETTLE_RADIUS_M = 0.05
#: the keys of ``run_metrics``
METRIC_NAMES = (
    "altitude_change_m",
    "steady_altitude_error_m",
    "max_overshoot_m",
    "settling_time_s",
    "final_position_error_m",
    "max_tilt_deg",
    "solver_failures",
    "outcome",
    "touchdown_speed_mps",
    "event_time_s",
    "settled",
    "error_growth",
    "diverging",
)
#: the metrics that are booleans (a sweep's dataset stores them as 0.0 / 1.0)
BOOL_METRICS = ("settled", "diverging")

STEADY_WINDOW_S = 2.0
#: a run is diverging when the RMS position error of its last ``STEADY_WINDOW_S`` exceeds this
#: factor times that of the window before it ...
DIVERGENCE_GROWTH = 2.0
#: ... and this floor (m): a growth among sub-centimetre errors is not a divergence
DIVERGENCE_FLOOR_M = 0.01


def run_metrics(tr: Trajectory, ts):
    """Metrics of one run (a dict of scalars; NaN settling time means "never").

    ``ts`` (s) may be a tracer (vmapped per lane). steady_altitude_error_m: mean |z - z_ref| over the
    last 2 s (``round(2 / ts)`` samples, at most the whole run). max_overshoot_m: largest excursion
    past the reference altitude on the far side from the start (below it when starting above, as in
    landing; above it for hover). settling_time_s: first time after which |p - p_ref| stays < 5 cm.
    final_position_error_m, max_tilt_deg, solver_failures (RTI steps that were not successful),
    plus outcome (``STATUS`` code at the end), touchdown_speed_mps and event_time_s; a touchdown
    run (``tr.touch`` set) also has :data:`TOUCHDOWN_METRICS` (:func:`touchdown_metrics`).

    settled (bool): |p - p_ref| < 5 cm at every sample of the steady window, so that the "steady"
    metrics of a run that ends before it settles are not read as steady (they keep their values).
    error_growth: RMS |p - p_ref| over the last 2 s over that of the 2 s before (windows of
    ``min(round(2 / ts), samples // 2)`` samples; inf when only the earlier window is exactly zero,
    1 when both are, NaN when either holds a NaN error). diverging (bool): error_growth >
    ``DIVERGENCE_GROWTH`` and the last window's RMS > ``DIVERGENCE_FLOOR_M``, or a NaN error in the
    last window; a run still inside the 5 cm band can be diverging. A NaN error counts as outside
    the 5 cm band for settling_time_s and settled.

    Args:
      tr: one run's ``Trajectory`` (no batch axis: ``jax.vmap`` for a batch).
      ts: the control sample time (s).

    Returns:
      dict: metric name -> scalar array (the names above).
    """
    p = position(tr.x)
    z, z_ref = p[:, 2], tr.p_ref[:, 2]
    err = jnp.sqrt(jnp.sum((p - tr.p_ref) ** 2, axis=1))
    # the last STEADY_WINDOW_S seconds as a per-lane count of samples, so that ``ts`` may be traced
    # (a batch of lanes with different sample times)
    n_samples = z.shape[0]
    n_window = jnp.clip(jnp.round(STEADY_WINDOW_S / jnp.asarray(ts, z.dtype)), 1, n_samples)
    in_window = jnp.arange(n_samples) >= n_samples - n_window
    steady = jnp.sum(jnp.where(in_window, jnp.abs(z - z_ref), 0.0)) / n_window
    start_above = p[0, 2] > z_ref[0]
    past = jnp.where(start_above, z_ref - z, z - z_ref)
    overshoot = jnp.maximum(jnp.max(past), 0.0)
    outside = ~(err < SETTLE_RADIUS_M)  # a NaN error is outside (as for ``settled``)
    idx = jnp.arange(err.shape[0])
    last_out = jnp.max(jnp.where(outside, idx, -1))
    never = outside[-1]
    settle = jnp.where(never, jnp.nan, tr.t[jnp.minimum(last_out + 1, err.shape[0] - 1)])
    # tilt = 2 asin(sqrt(qx^2 + qy^2)) (cos tilt = 1 - 2 (qx^2 + qy^2)), with a double-where
    # square root so that its derivative is finite (zero) at the level attitude
    q = quaternion(tr.x)
    s2 = q[:, 1] ** 2 + q[:, 2] ** 2
    level = s2 <= 0.0
    s = jnp.where(level, 0.0, jnp.sqrt(jnp.where(level, 1.0, s2)))
    tilt = jnp.degrees(2.0 * jnp.arcsin(jnp.clip(s, 0.0, 1.0)))
    ok = tr.solver_result == RESULTS.successful._value
    # settled: no sample of the steady window outside the radius (a NaN error counts as outside)
    settled = ~jnp.any(in_window & ~(err < SETTLE_RADIUS_M))
    # error growth between the last two windows of min(round(2 / ts), samples // 2) samples
    n_growth = jnp.clip(
        jnp.round(STEADY_WINDOW_S / jnp.asarray(ts, z.dtype)), 1, max(n_samples // 2, 1)
    )
    last = idx >= n_samples - n_growth
    before = (idx >= n_samples - 2 * n_growth) & ~last
    ms_last = jnp.sum(jnp.where(last, err**2, 0.0)) / n_growth
    ms_before = jnp.sum(jnp.where(before, err**2, 0.0)) / n_growth
    positive = ms_before > 0.0
    growth = jnp.where(
        positive,
        jnp.sqrt(ms_last / jnp.where(positive, ms_before, 1.0)),
        jnp.where(ms_last > 0.0, jnp.inf, 1.0),
    )
    undefined = jnp.isnan(ms_last) | jnp.isnan(ms_before)  # a NaN error in either window
    growth = jnp.where(undefined, jnp.nan, growth)
    return dict(
        altitude_change_m=jnp.abs(z[0] - z_ref[0]),
        steady_altitude_error_m=steady,
        max_overshoot_m=overshoot,
        settling_time_s=settle,
        final_position_error_m=err[-1],
        max_tilt_deg=jnp.max(tilt),
        solver_failures=jnp.sum(~ok),
        outcome=tr.status[-1],
        touchdown_speed_mps=tr.touchdown_speed,
        event_time_s=tr.event_time,
        settled=settled,
        error_growth=growth,
        diverging=((growth > DIVERGENCE_GROWTH) & (ms_last > DIVERGENCE_FLOOR_M**2))
        | jnp.isnan(ms_last),
    ) | touchdown_metrics(tr)


#: a touchdown run's metrics (:func:`touchdown_metrics`)
TOUCHDOWN_METRICS = (
    "touchdown_time_s",
    "liftoff_time_s",
    "touchdown_vertical_speed_mps",
    "touchdown_horizontal_speed_mps",
    "touchdown_tilt_deg",
    "peak_contact_force_n",
    "pad_error_at_rest_m",
    "bounces",
)


def touchdown_metrics(tr: Trajectory) -> dict:
    """A touchdown run's contact metrics (``{}`` for the thesis' runs, ``tr.touch`` None): the
    first contact's time (s) and its speeds relative to the deck (vertical: sinking positive;
    horizontal), the tilt then (deg), the largest total normal force (N), the centre of mass's
    horizontal distance to the deck's centre while at rest (m; NaN never at rest) and the
    bounces (:class:`quadjax.touchdown.TouchRecord`), and the last lift-off's time (s; a
    take-off's). NaN before any contact (or lift-off)."""
    t = tr.touch
    if t is None:
        return {}
    return dict(
        touchdown_time_s=t.first_contact,
        liftoff_time_s=t.liftoff,
        touchdown_vertical_speed_mps=t.touchdown_vertical_speed,
        touchdown_horizontal_speed_mps=t.touchdown_horizontal_speed,
        touchdown_tilt_deg=t.touchdown_tilt_deg,
        peak_contact_force_n=t.peak_force,
        pad_error_at_rest_m=t.pad_error,
        bounces=t.bounces,
    )


def _py(v):
    v = np.asarray(v).item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_records(names, trajs: Trajectory, ts) -> dict:
    """Batch metrics as ``{scenario: {metric: value}}`` with ``None`` for never / no event."""
    m = jax.vmap(lambda tr: run_metrics(tr, ts))(trajs)
    return {name: _record({k: v[i] for k, v in m.items()}) for i, name in enumerate(names)}


def _record(values) -> dict:
    """One run's metrics as plain Python: ``None`` for never / no event, outcome by name."""
    rec = {k: _py(v) for k, v in values.items()}
    rec["outcome"] = STATUS.names[int(rec["outcome"])]
    rec["solver_failures"] = int(rec["solver_failures"])
    for k in BOOL_METRICS:
        if rec.get(k) is not None:
            rec[k] = bool(rec[k])
    return rec


#: the metrics the claims compare as numbers
_COMPARED = ("altitude_change_m", "steady_altitude_error_m", "max_overshoot_m",
             "final_position_error_m", "max_tilt_deg")


def _fmt(x, unit="", digits=4):
    return "never" if x is None else f"{x:.{digits}g}{unit}"


#: claim id -> the thesis' words
CLAIMS = {
    "hover_no_overshoot": "5.1: hover converges to [0, 0, 5] without overshoot",
    "landing_no_overshoot": "5.2: landing without ground effect converges without overshoot",
    "ground_effect_raises_error": "5.2: ground effect raises the steady altitude error well above "
    "the undisturbed case (~9x in the thesis)",
    "l1_removes_ground_effect_error": "5.2: the L1 brings the steady altitude error back near the "
    "undisturbed value",
    "fast_l1_removes_error": "5.3: at 1.5 m/s the L1 removes the altitude error",
    "heavy_l1_smaller_overshoot": "5.4: with double mass the NMPC overshoots the reference and the "
    "L1's overshoot is much smaller",
    "rotor_l1_settles_sooner": "5.5: with rotor 4 at 50 % the L1 reaches the platform much sooner",
}

#: claim id -> the scenarios its verdict reads (``check_claims`` judges it when all of them ran)
CLAIM_SCENARIOS = {
    "hover_no_overshoot": ("hover",),
    "landing_no_overshoot": ("landing_nmpc",),
    "ground_effect_raises_error": ("landing_nmpc", "landing_nmpc_ge"),
    "l1_removes_ground_effect_error": ("landing_nmpc", "landing_nmpc_ge", "landing_l1_ge"),
    "fast_l1_removes_error": ("fast_nmpc_ge", "fast_l1_ge"),
    "heavy_l1_smaller_overshoot": ("heavy_nmpc_ge", "heavy_l1_ge"),
    "rotor_l1_settles_sooner": ("rotor_nmpc_ge", "rotor_l1_ge"),
}

#: claim id -> what its strict reading adds, where the thesis says more than the lenient verdict
#: asks: the NMPC alone survives the fault (neither crashed nor diverged at the end of the run; a
#: soft touchdown on the deck survives)
STRICT_READINGS = {
    "heavy_l1_smaller_overshoot": "the NMPC alone survives ('The algorithm is again able to "
    "compensate for the additional weight', 5.4) and overshoots >= 1 cm, and the L1 at most half "
    "as much",
    "rotor_l1_settles_sooner": "the NMPC alone survives ('The NMPC proved again its robustness and "
    "avoided crashing the UAV', 5.5), and the L1 reaches the platform at least 25 % sooner",
}
#: the outcomes at the end of a run that count as surviving (the strict readings)
SURVIVED = ("flying", "landed")

#: "no overshoot": an overshoot below this fraction of the commanded altitude change counts as none
OVERSHOOT_TOL_FRAC = 0.01
#: an overshoot below this counts as none when judging whether the NMPC overshoots at all (5.4)
OVERSHOOT_TOL_M = 0.01


def check_claims(metrics: dict) -> dict:
    """Verdicts ``{claim: {"holds": bool, "evidence": str, "strict": bool}}`` for the claims whose
    scenarios ran. ``holds`` is the lenient reading; ``strict`` equals it except for the claims of
    ``STRICT_READINGS`` (5.4, 5.5), whose strict reading also asks that the NMPC alone survives, as
    the thesis reports; those verdicts carry ``strict_evidence`` too."""
    out = {}
    # a value that is NaN in the run (None in the records) compares as NaN: the claim fails
    # rather than the check raising (the times keep None: "never" has a meaning of its own)
    metrics = {
        name: {k: (math.nan if v is None and k in _COMPARED else v) for k, v in m.items()}
        for name, m in metrics.items()
    }

    def have(*names):
        return all(n in metrics for n in names)

    def event(name):
        m = metrics[name]
        return (
            ""
            if m["outcome"] == "flying"
            else f" [{m['outcome']} at {_fmt(m['event_time_s'], ' s')}]"
        )

    def no_overshoot(name):
        m = metrics[name]
        tol = OVERSHOOT_TOL_FRAC * m["altitude_change_m"]
        holds = (
            m["max_overshoot_m"] < tol
            and m["settling_time_s"] is not None
            and m["outcome"] == "flying"
        )
        return dict(
            holds=bool(holds),
            evidence=(
                f"overshoot {_fmt(m['max_overshoot_m'], ' m')} past the reference altitude (tolerance "
                f"{OVERSHOOT_TOL_FRAC:.0%} of the {_fmt(m['altitude_change_m'], ' m', 3)} altitude change = "
                f"{_fmt(tol, ' m', 3)}), settles within {SETTLE_RADIUS_M} m in "
                f"{_fmt(m['settling_time_s'], ' s')}{event(name)}"
            ),
        )

    if have("hover"):
        out["hover_no_overshoot"] = no_overshoot("hover")
    if have("landing_nmpc"):
        out["landing_no_overshoot"] = no_overshoot("landing_nmpc")
    if have("landing_nmpc", "landing_nmpc_ge"):
        a = metrics["landing_nmpc"]["steady_altitude_error_m"]
        b = metrics["landing_nmpc_ge"]["steady_altitude_error_m"]
        ratio = b / a if a > 0 else math.inf
        holds = b > 3.0 * a and b > 1e-4
        out["ground_effect_raises_error"] = dict(
            holds=bool(holds),
            evidence=(
                f"steady altitude error {_fmt(a, ' m')} without ground effect, {_fmt(b, ' m')} with it "
                f"(ratio {_fmt(ratio, 'x', 3)}; the thesis saw ~9x; holds if > 3x and > 0.1 mm)"
            ),
        )
    if have("landing_nmpc", "landing_nmpc_ge", "landing_l1_ge"):
        a = metrics["landing_nmpc"]["steady_altitude_error_m"]
        b = metrics["landing_nmpc_ge"]["steady_altitude_error_m"]
        c = metrics["landing_l1_ge"]["steady_altitude_error_m"]
        holds = abs(c - a) <= 0.25 * abs(b - a) and metrics["landing_l1_ge"]["outcome"] == "flying"
        out["l1_removes_ground_effect_error"] = dict(
            holds=bool(holds),
            evidence=(
                f"steady altitude error: NMPC {_fmt(a, ' m')} (no ground effect), NMPC {_fmt(b, ' m')}, "
                f"NMPC + L1 {_fmt(c, ' m')} (with ground effect); holds if the L1 removes >= 75 % of the "
                f"ground-effect increase{event('landing_l1_ge')}"
            ),
        )
    if have("fast_nmpc_ge", "fast_l1_ge"):
        b = metrics["fast_nmpc_ge"]["steady_altitude_error_m"]
        c = metrics["fast_l1_ge"]["steady_altitude_error_m"]
        holds = c <= 0.25 * b and metrics["fast_l1_ge"]["outcome"] == "flying"
        out["fast_l1_removes_error"] = dict(
            holds=bool(holds),
            evidence=(
                f"steady altitude error at 1.5 m/s: NMPC {_fmt(b, ' m')}, NMPC + L1 {_fmt(c, ' m')}; "
                f"holds if the L1 removes >= 75 %{event('fast_l1_ge')}"
            ),
        )
    if have("heavy_nmpc_ge", "heavy_l1_ge"):
        a = metrics["heavy_nmpc_ge"]
        c = metrics["heavy_l1_ge"]
        nmpc_hit = a["outcome"] in ("crashed", "landed")
        l1_ok = c["outcome"] == "flying"
        holds = l1_ok and (
            (nmpc_hit and c["max_overshoot_m"] < a["max_overshoot_m"])
            or (
                a["max_overshoot_m"] >= OVERSHOOT_TOL_M
                and c["max_overshoot_m"] <= 0.5 * a["max_overshoot_m"]
            )
        )
        out["heavy_l1_smaller_overshoot"] = dict(
            holds=bool(holds),
            evidence=(
                f"overshoot below the reference: NMPC {_fmt(a['max_overshoot_m'], ' m')}"
                f"{event('heavy_nmpc_ge')}, NMPC + L1 {_fmt(c['max_overshoot_m'], ' m')}{event('heavy_l1_ge')}"
                f"; holds if the L1 stays clear of the deck and either the NMPC alone hits it or the NMPC"
                f" overshoots >= 1 cm and the L1 at most half as much (an overshoot equal to the landing"
                f" height means the deck was reached)"
            ),
            strict=bool(
                l1_ok
                and a["outcome"] in SURVIVED
                and a["max_overshoot_m"] >= OVERSHOOT_TOL_M
                and c["max_overshoot_m"] <= 0.5 * a["max_overshoot_m"]
            ),
            strict_evidence=_strict_evidence("heavy_l1_smaller_overshoot", a),
        )
    if have("rotor_nmpc_ge", "rotor_l1_ge"):

        def reach(m):
            # when the platform is reached, the same event for both arms: from when on the run
            # stays within SETTLE_RADIUS_M of its landing point (the thesis' landing is that point,
            # 'slightly above the UGV platform'); a soft touchdown away from it, a crash or a
            # divergence never reaches it
            if m["outcome"] not in SURVIVED or m["settling_time_s"] is None:
                return math.inf
            return m["settling_time_s"]

        a, c = metrics["rotor_nmpc_ge"], metrics["rotor_l1_ge"]
        ta, tc = reach(a), reach(c)
        holds = tc < math.inf and tc <= 0.75 * ta

        def show(t):
            return "never" if t == math.inf else f"{t:.3g} s"

        out["rotor_l1_settles_sooner"] = dict(
            holds=bool(holds),
            evidence=(
                f"time to reach the platform (for both arms: from when on the run stays within "
                f"{SETTLE_RADIUS_M} m of its landing point; a touchdown farther off, a crash or a "
                f"divergence never reaches it): NMPC {show(ta)}{event('rotor_nmpc_ge')}, NMPC + L1 "
                f"{show(tc)}{event('rotor_l1_ge')}; holds if the L1 gets there at least 25 % sooner"
            ),
            strict=bool(holds and a["outcome"] in SURVIVED),
            strict_evidence=_strict_evidence("rotor_l1_settles_sooner", a),
        )
    for verdict in out.values():
        verdict.setdefault("strict", verdict["holds"])
    return out


def _strict_evidence(cid, nmpc) -> str:
    survived = nmpc["outcome"] in SURVIVED
    return f"strict reading: {STRICT_READINGS[cid]}; the NMPC alone ends {nmpc['outcome']}" + (
        "" if survived else f" (at {_fmt(nmpc['event_time_s'], ' s')}): it did not survive"
    )


#: the sensitivity twins' shift of the start (``quadjax reproduce``): a run is judged again from
#: its start moved by +- this in x, far below anything a sensor or the thesis could resolve
SENSITIVITY_SHIFT_M = 1e-9


def sensitivity_shifts(x0, dtype) -> tuple:
    """The two shifts of the start's x that make a run's sensitivity twins: ``+-SENSITIVITY_SHIFT_M``,
    widened to 4 units in the last place of the largest start coordinate where that is larger (in
    float32 1e-9 m next to 2 m would round away)."""
    ulp = float(np.spacing(np.asarray(np.max(np.abs(np.asarray(x0)[..., 0])), dtype)))
    d = max(SENSITIVITY_SHIFT_M, 4.0 * ulp)
    return (d, -d)


def sensitivity(nominal: dict, twins: list) -> dict:
    """Which runs and claims hinge on a rounding: the nominal records against the same scenarios
    run from starts moved by a negligible amount (``sensitivity_shifts``).

    A run is ``sensitive`` when its outcome (``STATUS`` name) differs in a twin; a claim is
    ``sensitive`` when its verdict (lenient or strict) differs in a twin or it reads a sensitive
    run (``CLAIM_SCENARIOS``). A sensitive claim's nominal verdict is an accident of the
    arithmetic (the CPU, the build, float32): its verdict is the Monte-Carlo one.

    Args:
      nominal: ``{scenario: record}`` (``to_records``) of the nominal runs.
      twins: a list of such dicts, one per shift, for the same scenarios.

    Returns:
      ``{"runs": {scenario: {"sensitive", "outcomes"}}, "claims": {claim: {"sensitive",
      "verdicts", "runs"}}}``: the outcomes nominal first, then the twins'; ``verdicts`` the
      ``[lenient, strict]`` pairs in the same order; ``runs`` the claim's sensitive runs.
    """
    runs = {}
    for name, m in nominal.items():
        outcomes = [m["outcome"], *(t[name]["outcome"] for t in twins)]
        runs[name] = dict(sensitive=len(set(outcomes)) > 1, outcomes=outcomes)
    judged = [check_claims(nominal), *(check_claims(t) for t in twins)]
    claims = {}
    for cid in judged[0]:
        verdicts = [[bool(j[cid]["holds"]), bool(j[cid]["strict"])] for j in judged]
        on = [n for n in CLAIM_SCENARIOS.get(cid, ()) if runs.get(n, {}).get("sensitive")]
        flips = any(v != verdicts[0] for v in verdicts[1:])
        claims[cid] = dict(sensitive=bool(flips or on), verdicts=verdicts, runs=on)
    return dict(runs=runs, claims=claims)


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple:
    """The Wilson score interval (95 % for the default ``z``) of a proportion of ``k`` in ``n``."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


#: a claim's decision threshold: it ``holds`` when the 95 % interval of the fraction of perturbed
#: runs in which it holds lies above this, ``fails`` when below, and is ``undecided`` otherwise
DECISION_THRESHOLD = 0.5


def decide(k: int, n: int) -> str:
    """``"holds"``, ``"fails"`` or ``"undecided"`` for a claim that held in ``k`` of ``n`` runs:
    whether the Wilson 95 % interval lies above ``DECISION_THRESHOLD``, below it, or contains it
    (with n = 8: holds from 7 / 8, fails up to 1 / 8)."""
    lo, hi = wilson_interval(k, n)
    if lo > DECISION_THRESHOLD:
        return "holds"
    if hi < DECISION_THRESHOLD:
        return "fails"
    return "undecided"


def _records_of(ds, sample) -> dict:
    """``{scenario: {metric: value}}`` of one Monte-Carlo sample of a sweep over scenarios (the
    metrics the dataset has: one written before a metric existed lacks it)."""
    out = {}
    for name in ds.scenario.values:
        run = ds.sel(scenario=name, sample=sample).isel(horizon=0)
        out[str(name)] = _record({k: run[k].values for k in METRIC_NAMES if k in run})
    return out


def _proportion(k: int, n: int) -> dict:
    return dict(
        holds=k, samples=n, fraction=k / n, ci95=wilson_interval(k, n), verdict=decide(k, n)
    )


def claim_probabilities(ds) -> dict:
    """How often each chapter-5 claim holds over the paired Monte-Carlo samples of a sweep whose
    dimension ``scenario`` holds the chapter-5 scenarios (``quadjax reproduce --samples``).

    Sample ``s`` of every scenario shares its draws (``paired``), so each sample is one complete
    perturbed chapter 5 and ``check_claims`` judges it as a whole. Returns ``{claim: {"holds": k,
    "samples": n, "fraction": k / n, "ci95": (lo, hi), "verdict": decide(k, n), "strict": {the same
    for the strict reading}}}`` (Wilson interval).
    """
    counts, strict = {}, {}
    n = int(ds.sizes["sample"])
    for s in range(n):
        for cid, verdict in check_claims(_records_of(ds, s)).items():
            counts[cid] = counts.get(cid, 0) + bool(verdict["holds"])
            strict[cid] = strict.get(cid, 0) + bool(verdict["strict"])
    return {
        cid: dict(_proportion(k, n), strict=_proportion(strict[cid], n))
        for cid, k in counts.items()
    }
