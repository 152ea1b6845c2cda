"""Tune Q_far and Q_close by gradient descent through the whole closed loop (optax.adam).

The NMPC's state weights blend between Table 5.2's ``Q_far`` and ``Q_close`` (3.1.7). This
experiment scales each of their four blocks ``[p, q, v, omega]`` by ``exp(theta)`` (8 parameters,
``theta = 0`` is Table 5.2) and minimises a closed-loop landing objective over a small batch of
UGV speeds,

    J(theta) = mean_k |p_k - p_ref_k|^2 / d0^2  +  lam * mean_k |u_k - u_hover|^2 / u_hover^2,

(tracking error of the moving target against thrust effort, both dimensionless) with the exact
gradient of the simulated runs: NMPC real-time iterations, plant, ground effect and
touchdown logic are all differentiated. ``theta`` is the only thing that changes between steps, so
one compiled gradient (forward mode, with the runs as auxiliary output) serves the whole
optimisation.

    python experiments/tune_weights.py --out out/tune          # ~2-3 min on 2 cores
    python experiments/tune_weights.py --steps 5 --duration 1  # quick look

Writes ``history.json`` (J, |grad|, theta per step), ``summary.md`` and ``tune_weights.png`` (the
objective over the steps, and the altitude of the first scenario before and after).
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
from tqdm import tqdm  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.scenarios import stack  # noqa: E402

#: the state blocks of e = [p(3), q(4), v(3), omega(3)] that one theta entry scales
BLOCKS = (slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13))
BLOCK_NAMES = ("p", "q", "v", "omega")


def scale_weights(q, theta):
    """``q`` (13,) with block ``i`` multiplied by ``exp(theta[i])``."""
    s = jnp.concatenate(
        [jnp.full(b.stop - b.start, jnp.exp(t)) for b, t in zip(BLOCKS, theta, strict=True)]
    )
    return q * s


def make_objective(batch, config, lam):
    """``theta (8,) -> (J, trajectories)``: the closed-loop objective of the module docstring."""
    q_far0, q_close0 = batch.nmpc.q_far, batch.nmpc.q_close
    hover = qj.hover_thrust(batch.model)  # (B,)

    def objective(theta):
        sc = eqx.tree_at(
            lambda s: (s.nmpc.q_far, s.nmpc.q_close),
            batch,
            (
                jax.vmap(scale_weights, in_axes=(0, None))(q_far0, theta[:4]),
                jax.vmap(scale_weights, in_axes=(0, None))(q_close0, theta[4:]),
            ),
        )
        tr = jax.vmap(lambda s: qj.simulate(s, config))(sc)
        d0 = jnp.linalg.norm(tr.x[:, 0, :3] - tr.p_ref[:, 0], axis=-1)  # (B,) initial distance
        track = jnp.mean(jnp.sum((tr.x[:, :, :3] - tr.p_ref) ** 2, -1), axis=1) / d0**2
        effort = jnp.mean(jnp.sum((tr.u_applied - hover[:, None, None]) ** 2, -1), axis=1)
        effort = effort / hover**2
        return jnp.mean(track + lam * effort), tr

    return objective


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="landing_nmpc_ge")
    ap.add_argument("--speeds", default="0.25,0.5,1.0", help="UGV speeds (m/s) of the batch")
    ap.add_argument("--duration", type=float, default=3.0, help="seconds simulated per run")
    ap.add_argument("--horizon", type=int, default=30, help="NMPC horizon N")
    ap.add_argument("--steps", type=int, default=15, help="optimiser steps")
    ap.add_argument("--lr", type=float, default=0.2, help="adam learning rate (on log-weights)")
    ap.add_argument("--lam", type=float, default=0.1, help="weight of the thrust effort term")
    ap.add_argument("--out", default="out/tune")
    a = ap.parse_args(argv)
    if a.steps < 1 or a.duration <= 0 or a.horizon < 1:
        ap.error("--steps and --horizon must be >= 1 and --duration > 0")
    speeds = [float(v) for v in a.speeds.split(",")]
    batch = stack([qj.scenario(a.scenario, speed=v) for v in speeds])
    config = qj.SimConfig(
        steps=int(round(a.duration / 0.01)), horizon=a.horizon, init_iters=20, linearize="stages"
    )
    objective = make_objective(batch, config, a.lam)

    # Forward mode (8 tangents pushed through the loop together): the gradient equals reverse
    # mode's, and it compiles several times faster through the nested scans of the closed loop.
    # The runs come back as auxiliary output, so the first and last step give the before / after
    # trajectories without a second compiled program.
    def with_aux(th):
        J, tr = objective(th)
        return J, (J, tr)

    grad_and_aux = eqx.filter_jit(jax.jacfwd(with_aux, has_aux=True))

    theta = jnp.zeros(8)
    opt = optax.adam(a.lr)
    state = opt.init(theta)
    history = []
    t0 = time.perf_counter()
    for i in tqdm(range(a.steps + 1), desc="tuning", unit="step"):
        g, (J, tr) = grad_and_aux(theta)
        if i == 0:
            before = tr
        if not (np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g)))):
            raise SystemExit(f"step {i}: non-finite objective or gradient (J = {float(J)})")
        history.append(
            {
                "step": i,
                "J": float(J),
                "grad_norm": float(jnp.linalg.norm(g)),
                "theta": theta.tolist(),
            }
        )
        if i == a.steps:
            break
        updates, state = opt.update(g, state)
        theta = optax.apply_updates(theta, updates)
    wall = time.perf_counter() - t0

    os.makedirs(a.out, exist_ok=True)
    with open(os.path.join(a.out, "history.json"), "w") as f:
        json.dump({"args": vars(a), "history": history, "wall_s": wall}, f, indent=1)
    after = tr  # the runs at the final theta (the last loop pass evaluates it, then stops)
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    ax1.plot([h["J"] for h in history], "o-")
    ax1.set(xlabel="adam step", ylabel="J", title="closed-loop objective")
    t = np.asarray(before.t[0])
    ax2.plot(t, np.asarray(before.x[0, :, 2]), label="Table 5.2 weights")
    ax2.plot(t, np.asarray(after.x[0, :, 2]), label="tuned")
    ax2.plot(t, np.asarray(before.p_ref[0, :, 2]), "k--", label="target")
    ax2.set(xlabel="t (s)", ylabel="z (m)", title=f"{a.scenario}, UGV at {speeds[0]} m/s")
    ax2.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(a.out, "tune_weights.png"), dpi=120)
    scale = np.exp(np.asarray(theta))
    lines = [
        f"# Gradient tuning of Q_far / Q_close ({a.scenario}, speeds {speeds}, "
        f"{a.duration} s, N = {a.horizon})",
        "",
        f"J: {history[0]['J']:.6g} (Table 5.2) -> {history[-1]['J']:.6g} after {a.steps} adam "
        f"steps ({wall:.1f} s including compile).",
        "",
        "| block | Q_far scale | Q_close scale |",
        "|---|---|---|",
    ]
    lines += [f"| {n} | {scale[i]:.3g} | {scale[4 + i]:.3g} |" for i, n in enumerate(BLOCK_NAMES)]
    with open(os.path.join(a.out, "summary.md"), "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
