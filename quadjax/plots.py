"""Figures in the spirit of the thesis' Figures 5.1-5.10 (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .closed_loop import STATUS  # noqa: E402

__all__ = ["plot_run", "plot_compare", "write_figures"]


def _arrays(tr, i=None):
    get = (lambda a: np.asarray(a)) if i is None else (lambda a: np.asarray(a[i]))
    return {
        k: get(getattr(tr, k))
        for k in ("t", "x", "p_ref", "u_nmpc", "u_l1", "u_applied", "thrust", "status")
    }


def _attitude_error(x):
    # |1_q - q' o q_ref| with q_ref = identity: (1 - w, x, y, z) (4.2.7)
    e = np.stack([1.0 - x[:, 3], x[:, 4], x[:, 5], x[:, 6]], axis=1)
    return e


def _mark_event(ax, d):
    st = d["status"]
    idx = np.nonzero(st != STATUS.flying)[0]
    if idx.size:
        ax.axvline(d["t"][idx[0]], color="k", ls=":", lw=1)
        ax.text(
            d["t"][idx[0]], ax.get_ylim()[1], " " + STATUS.names[st[idx[0]]], va="top", fontsize=8
        )


def plot_run(d, title):
    """Position/altitude error, attitude error and per-rotor thrusts of one run (Figures 5.1, 5.3)."""
    t = d["t"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 9), sharex=True)
    e = d["x"][:, :3] - d["p_ref"]
    for j, lab in enumerate(("x", "y", "z")):
        axes[0].plot(t, e[:, j], label=f"e_{lab}")
    axes[0].set_ylabel("position error (m)")
    axes[0].legend(loc="upper right")
    axes[0].grid(alpha=0.3)
    _mark_event(axes[0], d)
    ea = _attitude_error(d["x"])
    for j, lab in enumerate(("w", "x", "y", "z")):
        axes[1].plot(t, ea[:, j], label=f"e_q{lab}")
    axes[1].set_ylabel("attitude error (4.2.7)")
    axes[1].legend(loc="upper right")
    axes[1].grid(alpha=0.3)
    for j in range(4):
        axes[2].plot(t[:-1], d["thrust"][:, j], label=f"T{j}")
    axes[2].set_ylabel("rotor thrust (N)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right")
    axes[2].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def plot_compare(runs, title, *, quantity="altitude", zoom=None, l1_thrust=None):
    """NMPC against NMPC + L1 on shared axes (Figures 5.5-5.9); optionally the L1 thrust (5.8, 5.10).

    runs: list of (label, arrays dict). quantity: "altitude" (z - z_ref) or "position" (|p - p_ref|).
    zoom: optional (ymin, ymax) for an inset-like second panel on the steady state.
    """
    n = 2 + (l1_thrust is not None)
    fig, axes = plt.subplots(n, 1, figsize=(8, 3.2 * n), sharex=True)
    for label, d in runs:
        if quantity == "altitude":
            y = d["x"][:, 2] - d["p_ref"][:, 2]
        else:
            y = np.linalg.norm(d["x"][:, :3] - d["p_ref"], axis=1)
        axes[0].plot(d["t"], y, label=label)
        axes[1].plot(d["t"], y, label=label)
    ylab = (
        "altitude error z - z_ref (m)"
        if quantity == "altitude"
        else "position error |p - p_ref| (m)"
    )
    axes[0].set_ylabel(ylab)
    axes[0].legend()
    axes[0].grid(alpha=0.3)
    for _, d in runs:
        _mark_event(axes[0], d)
    axes[1].set_ylim(*(zoom or (-0.02, 0.02)))
    axes[1].set_ylabel("zoom (m)")
    axes[1].grid(alpha=0.3)
    if l1_thrust is not None:
        d = l1_thrust
        for j in range(4):
            axes[2].plot(d["t"][:-1], d["u_l1"][:, j], label=f"u_L1,{j}")
        axes[2].set_ylabel("L1 thrust (N)")
        axes[2].legend(loc="upper right")
        axes[2].grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def write_figures(names, trajs, out_dir):
    """Write the chapter-5 figures for whichever scenarios ran; returns the list of PNG paths."""
    os.makedirs(out_dir, exist_ok=True)
    data = {n: _arrays(trajs, i) for i, n in enumerate(names)}
    paths = []

    def save(fig, fname):
        p = os.path.join(out_dir, fname)
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    if "hover" in data:
        save(
            plot_run(data["hover"], "Hover to [0, 0, 5] (NMPC), cf. Figures 5.1-5.2"),
            "fig_5_1_hover.png",
        )
    if "landing_nmpc" in data:
        save(
            plot_run(
                data["landing_nmpc"], "Landing at 0.5 m/s, no ground effect (NMPC), cf. Figure 5.3"
            ),
            "fig_5_3_landing_nmpc.png",
        )
    trio = [
        (lab, data[n])
        for n, lab in (
            ("landing_nmpc", "NMPC, no ground effect"),
            ("landing_nmpc_ge", "NMPC, ground effect"),
            ("landing_l1_ge", "NMPC + L1, ground effect"),
        )
        if n in data
    ]
    if trio:
        save(
            plot_compare(
                trio, "Altitude error with ground effect, cf. Figures 5.4-5.5", zoom=(-0.01, 0.03)
            ),
            "fig_5_5_ground_effect.png",
        )
    pairs = [
        (
            "fast",
            "Landing at 1.5 m/s with ground effect, cf. Figure 5.6",
            "altitude",
            (-0.02, 0.02),
            False,
            "fig_5_6_fast.png",
        ),
        (
            "heavy",
            "Plant mass 2 m with ground effect, cf. Figures 5.7-5.8",
            "altitude",
            (-0.1, 0.1),
            True,
            "fig_5_7_heavy.png",
        ),
        (
            "rotor",
            "Rotor 4 at 50 % with ground effect, cf. Figures 5.9-5.10",
            "position",
            (0.0, 0.3),
            True,
            "fig_5_9_rotor.png",
        ),
    ]
    for prefix, title, qty, zoom, with_l1, fname in pairs:
        a, b = f"{prefix}_nmpc_ge", f"{prefix}_l1_ge"
        runs = [(lab, data[n]) for n, lab in ((a, "NMPC"), (b, "NMPC + L1")) if n in data]
        if runs:
            save(
                plot_compare(
                    runs, title, quantity=qty, zoom=zoom, l1_thrust=data.get(b) if with_l1 else None
                ),
                fname,
            )
    return paths
