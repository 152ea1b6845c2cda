"""The closed loop linearised at hover: spectral radii behind docs/model_notes.md ("L1 with
lagging rotors").

    python experiments/lag_stability.py       # ~3 min on 2 CPU cores (most of it compiling)

Prints rho(A) of :func:`quadjax.stability.loop_matrix` (< 1: locally stable) for

1. the hover loop against the NMPC horizon N (Table 5.2 weights, no lag);
2. motor time constant x L1 cutoff, for the thesis' L1 (predictor driven by the command), the
   L1 tracking the known lag, and that L1 with the plant's lag 1.5x / 0.5x the model's;
3. the default cutoff rule ``min(15, 0.3 / tau)`` against 15 rad/s, with the stock and the
   lag-aware NMPC, and lag errors.
"""

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax import stability  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

TAUS = [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.075, 0.1, 0.15]
CUTOFFS = [3.0, 6.0, 10.0, 15.0, 25.0, 40.0]
radius = eqx.filter_jit(jax.vmap(lambda s: stability.spectral_radius(stability.loop_matrix(s))))


def table(title, make):
    r = np.asarray(radius(stack([make(t, c) for t in TAUS for c in CUTOFFS])))
    r = r.reshape(len(TAUS), len(CUTOFFS))
    print(f"\n{title}\n| tau (ms) | " + " | ".join(f"{c:g} rad/s" for c in CUTOFFS) + " |")
    print("|---|" + "---|" * len(CUTOFFS))
    for t, row in zip(TAUS, r, strict=True):
        print(f"| {1e3 * t:g} | " + " | ".join(f"{v:.4f}" for v in row) + " |")


def main():
    print("1. hover loop (NMPC + L1, no lag) against the horizon N:")
    sc = qj.scenario("landing_l1_ge")
    for n in (20, 25, 30, 40, 50, 100):
        rho = float(stability.spectral_radius(stability.loop_matrix(sc, horizon=n)))
        print(f"   N = {n:3d}: rho = {rho:.4f}")

    L1 = "landing_l1_ge"
    table(
        "2a. thesis L1 (the lag unknown): plant_motor_time_constant = tau",
        lambda t, c: qj.scenario(L1, plant_motor_time_constant=t, l1_cutoff=c),
    )
    table(
        "2b. L1 tracking the known lag: motor_time_constant = tau (model and plant)",
        lambda t, c: qj.scenario(L1, motor_time_constant=t, l1_cutoff=c),
    )
    for ratio in (1.5, 0.5):
        table(
            f"2c. L1 tracking a lag of tau, the plant's {ratio:g} tau",
            lambda t, c, ratio=ratio: qj.scenario(
                L1, model_motor_time_constant=t, plant_motor_time_constant=ratio * t, l1_cutoff=c
            ),
        )

    print("\n3. the default cutoff min(15, 0.3 / tau) against 15 rad/s")
    print("| NMPC | plant / model lag | tau (ms) | cutoff | NMPC alone | rule | 15 rad/s |")
    print("|---|---|---|---|---|---|---|")
    taus = TAUS[1:]
    for lag_aware in (False, True):
        for ratio in (1.0, 1.5):

            def kw(t, ratio=ratio, lag_aware=lag_aware):
                return dict(
                    model_motor_time_constant=t,
                    plant_motor_time_constant=ratio * t,
                    lag_aware=lag_aware,
                )

            alone = radius(stack([qj.scenario("landing_nmpc", **kw(t)) for t in taus]))
            rule = radius(stack([qj.scenario(L1, **kw(t)) for t in taus]))
            c15 = radius(stack([qj.scenario(L1, l1_cutoff=15.0, **kw(t)) for t in taus]))
            for i, t in enumerate(taus):
                cut = float(qj.scenario(L1, **kw(t)).l1.cutoff)
                name = "lag-aware" if lag_aware else "thesis"
                print(
                    f"| {name} | {ratio:g} | {1e3 * t:g} | {cut:.1f} | {float(alone[i]):.4f} "
                    f"| {float(rule[i]):.4f} | {float(c15[i]):.4f} |"
                )


if __name__ == "__main__":
    main()
