"""Figures in the spirit of the thesis' Figures 5.1-5.10 (matplotlib, Agg backend, PNG files).

Importing this module selects the Agg backend (files, no windows), except inside a Jupyter kernel
(which asks for its inline backend through ``MPLBACKEND``), where a notebook shows the figures."""

from __future__ import annotations

import os
import warnings
from collections.abc import Mapping

import matplotlib

if "inline" not in os.environ.get("MPLBACKEND", ""):
    matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .closed_loop import STATUS  # noqa: E402
from .dynamics import LAYOUT  # noqa: E402
from .environment import ugv_position  # noqa: E402
from .touchdown import PHASES  # noqa: E402

__all__ = [
    "plot_run",
    "plot_compare",
    "write_figures",
    "plot_sweep_line",
    "plot_sweep_heatmap",
    "plot_success_map",
    "success_share",
    "write_sweep_figures",
    "plot_cooperative",
    "plot_fleet",
    "animate_fleet",
]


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
    idx = np.nonzero(st != STATUS.names.index("flying"))[0]
    if idx.size:
        ax.axvline(d["t"][idx[0]], color="k", ls=":", lw=1)
        ax.text(
            d["t"][idx[0]], ax.get_ylim()[1], " " + STATUS.names[st[idx[0]]], va="top", fontsize=8
        )


def plot_run(d, title):
    """Position/altitude error, attitude error and per-rotor thrusts of one run (Figures 5.1, 5.3).

    Args:
      d: one run's arrays, a dict with ``t``, ``x``, ``p_ref``, ``thrust`` and ``status`` (numpy).
      title: the figure's title.

    Returns:
      matplotlib.figure.Figure: the figure (three panels).
    """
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

    Args:
      runs: a list of ``(label, arrays dict)``, the dicts as for ``plot_run``.
      title: the figure's title.
      quantity: ``"altitude"`` or ``"position"``.
      zoom: ``None`` or ``(ymin, ymax)`` of the second panel (default ``(-0.02, 0.02)``).
      l1_thrust: ``None`` or one run's arrays dict (with ``u_l1``) for a third panel.

    Returns:
      matplotlib.figure.Figure: the figure.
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
    """Write the chapter-5 figures for whichever scenarios ran; returns the list of PNG paths.

    trajs: one ``Trajectory`` batched over the runs (lane ``i`` is ``names[i]``, as
    ``simulate_batch`` returns it), or a mapping ``{name: Trajectory}`` of single runs, as
    ``quadjax.load_trajectories`` returns it: ``write_figures(list(runs), runs, out_dir)`` redraws
    the figures of a ``quadjax reproduce`` directory from its ``trajectories.npz``.

    Args:
      names: the scenario names of the runs.
      trajs: a batched ``Trajectory`` or a mapping ``{name: Trajectory}``.
      out_dir: the directory the PNG files are written to.

    Returns:
      list: the paths of the PNG files written.
    """
    os.makedirs(out_dir, exist_ok=True)
    if isinstance(trajs, Mapping):
        data = {n: _arrays(trajs[n]) for n in names}
    else:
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


# ---------------------------------------------------------------------------------------------------
# sweeps (an ``xarray.Dataset`` of ``quadjax.sweep``)


def _reduce_to(ds, keep, select):
    """Select every dimension but ``keep`` and ``sample`` at ``select`` (default: its first value)."""
    select = dict(select or {})
    fixed = {}
    for d in ds.outcome.dims:
        if d in keep or d == "sample":
            continue
        fixed[d] = select.get(d, ds[d].values[0])
    return ds.sel(fixed), fixed


def _fixed_text(fixed):
    return ", ".join(f"{k} = {v}" for k, v in fixed.items() if k != "axis")


def _check_dims(ds, *dims):
    for d in dims:
        if d is not None and d not in ds.outcome.dims:
            raise ValueError(
                f"plot: {d!r} is not a dimension of the sweep; known: {list(ds.outcome.dims)}"
            )


def plot_sweep_line(ds, metric, x, hue=None, select=None, ax=None):
    """``metric`` against the sweep dimension ``x``: the median over the Monte-Carlo samples and a
    10-90 % band, one line per value of ``hue``; other dimensions at ``select`` (default: their first
    value). NaN values (e.g. a settling time of "never") are left out of the median and the band.

    Args:
      ds: a sweep's ``xarray.Dataset`` (``quadjax.sweep`` / ``quadjax.load_sweep``).
      metric: the data variable to plot.
      x: the dimension on the x axis.
      hue: ``None`` or a dimension with one line per value.
      select: ``None`` or a mapping ``{dimension: value}`` for the other dimensions.
      ax: ``None`` (a new figure) or a matplotlib ``Axes``.

    Returns:
      matplotlib.axes.Axes: the axes drawn on.

    Raises:
      ValueError: an unknown dimension or metric.
    """
    _check_dims(ds, x, hue)
    if metric not in ds:
        raise ValueError(
            f"plot: {metric!r} is not a variable of the sweep; known: {list(ds.data_vars)}"
        )
    sub, fixed = _reduce_to(ds, {x, hue}, select)
    ax = ax or plt.subplots(figsize=(6, 4))[1]
    hues = [None] if hue is None else list(sub[hue].values)
    xs = sub[x].values
    for h in hues:
        da = sub[metric] if h is None else sub[metric].sel({hue: h})
        vals = np.asarray(da.transpose(x, "sample").values, dtype=float)
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(vals, axis=1)
            lo, hi = np.nanpercentile(vals, [10, 90], axis=1)
        label = None if h is None else f"{hue} = {h}"
        (line,) = ax.plot(xs, med, "o-", label=label)
        if vals.shape[1] > 1:
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2)
    finite = np.asarray(sub[metric].values, dtype=float)
    finite = finite[np.isfinite(finite)]
    if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
        ax.set_yscale("log")
    units = ds[metric].attrs.get("units")
    ax.set_xlabel(x)
    ax.set_ylabel(metric if units is None else f"{metric} [{units}]")
    n = ds.sizes["sample"]
    ax.set_title(
        f"median over {n} sample(s)"
        + (", 10-90 % band" if n > 1 else "")
        + (f"; {_fixed_text(fixed)}" if fixed else ""),
        fontsize=8,
    )
    if hue is not None:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def _grid_image(ax, values, xs, ys, x, y, cmap, label, fmt, vmin=None, vmax=None):
    im = ax.imshow(values, origin="lower", aspect="auto", cmap=cmap, vmin=vmin, vmax=vmax)
    ax.set_xticks(range(len(xs)), [f"{v:g}" if isinstance(v, float) else str(v) for v in xs])
    ax.set_yticks(range(len(ys)), [f"{v:g}" if isinstance(v, float) else str(v) for v in ys])
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    for i in range(len(ys)):
        for j in range(len(xs)):
            v = values[i, j]
            ax.text(
                j, i, "n/a" if not np.isfinite(v) else fmt(v), ha="center", va="center", fontsize=7
            )
    plt.colorbar(im, ax=ax, label=label)


def plot_sweep_heatmap(ds, metric, x, y, select=None, ax=None):
    """The median over the samples of ``metric`` on the ``x`` x ``y`` grid (other dimensions at
    ``select``, default their first value).

    Args:
      ds: a sweep's ``xarray.Dataset``.
      metric: the data variable to plot.
      x: the dimension on the x axis.
      y: the dimension on the y axis.
      select: ``None`` or a mapping ``{dimension: value}`` for the other dimensions.
      ax: ``None`` (a new figure) or a matplotlib ``Axes``.

    Returns:
      matplotlib.axes.Axes: the axes drawn on.

    Raises:
      ValueError: an unknown dimension.
    """
    _check_dims(ds, x, y)
    sub, fixed = _reduce_to(ds, {x, y}, select)
    vals = np.asarray(sub[metric].transpose(y, x, "sample").values, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.nanmedian(vals, axis=2)
    ax = ax or plt.subplots(figsize=(6, 4.5))[1]
    units = ds[metric].attrs.get("units")
    _grid_image(
        ax,
        med,
        sub[x].values,
        sub[y].values,
        x,
        y,
        "viridis",
        metric if units is None else f"{metric} [{units}]",
        lambda v: f"{v:.3g}",
    )
    ax.set_title(f"median {metric}" + (f"; {_fixed_text(fixed)}" if fixed else ""), fontsize=8)
    return ax


def success_share(ds):
    """Per grid point, the share of the samples whose position error settles within 5 cm
    (``settling_time_s`` finite).

    Args:
      ds: a sweep's ``xarray.Dataset`` (with ``settling_time_s`` and a ``sample`` dimension).

    Returns:
      xarray.DataArray: the share in [0, 1] at every grid point.
    """
    return np.isfinite(ds.settling_time_s).mean("sample")


def plot_success_map(ds, x, y, select=None, ax=None):
    """Landing success on the ``x`` x ``y`` grid: the share of runs that settle within 5 cm of the
    target (``success_share``); other dimensions at ``select`` (default their first value).

    Args:
      ds: a sweep's ``xarray.Dataset``.
      x: the dimension on the x axis.
      y: the dimension on the y axis.
      select: ``None`` or a mapping ``{dimension: value}`` for the other dimensions.
      ax: ``None`` (a new figure) or a matplotlib ``Axes``.

    Returns:
      matplotlib.axes.Axes: the axes drawn on.

    Raises:
      ValueError: an unknown dimension.
    """
    _check_dims(ds, x, y)
    sub, fixed = _reduce_to(ds, {x, y}, select)
    share = np.asarray(success_share(sub).transpose(y, x).values, dtype=float)
    ax = ax or plt.subplots(figsize=(6, 4.5))[1]
    _grid_image(
        ax,
        share,
        sub[x].values,
        sub[y].values,
        x,
        y,
        "RdYlGn",
        "share settled within 5 cm",
        lambda v: f"{v:.0%}",
        0.0,
        1.0,
    )
    n = ds.sizes["sample"]
    ax.set_title(
        f"landing success over {n} sample(s)" + (f"; {_fixed_text(fixed)}" if fixed else ""),
        fontsize=8,
    )
    return ax


def write_sweep_figures(ds, out_dir, metric="steady_altitude_error_m", x=None, y=None, select=None):
    """Write the standard figures of a sweep into ``out_dir``; returns their paths.

    ``metric`` against every swept dimension (or ``x``), one line per horizon when there are
    several; with two swept dimensions or more, a heatmap of ``metric`` and a landing-success map
    over ``x`` and ``y``, a missing one taken from the other swept dimensions in order.

    Args:
      ds: a sweep's ``xarray.Dataset``.
      out_dir: the directory the PNG files are written to.
      metric: the data variable to plot.
      x: ``None`` (every swept dimension) or one dimension.
      y: ``None`` or the heatmap's second dimension (with ``x`` ``None``, the first is the
        first other swept dimension).
      select: ``None`` or a mapping ``{dimension: value}`` for the other dimensions.

    Returns:
      list: the paths of the PNG files written.
    """
    os.makedirs(out_dir, exist_ok=True)
    swept = [d for d in ds.outcome.dims if d not in ("sample", "horizon") and ds.sizes[d] > 1]
    if ds.sizes["horizon"] > 1:
        swept.append("horizon")
    _check_dims(ds, x, y)
    if x is not None and x == y:
        raise ValueError(f"plot: x and y are both {x!r}: the heatmap needs two dimensions")
    paths = []
    hue = "horizon" if ds.sizes["horizon"] > 1 else None
    for d in [x] if x is not None else swept:
        fig, ax = plt.subplots(figsize=(6, 4))
        plot_sweep_line(ds, metric, d, hue=None if d == hue else hue, select=select, ax=ax)
        fig.tight_layout()
        p = os.path.join(out_dir, f"{metric}_vs_{d}.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    # the heatmap's pair: x and y where given, the first other swept dimensions for the rest
    rest = iter(d for d in swept if d not in (x, y))
    pair = [d if d is not None else next(rest, None) for d in (x, y)]
    pair = pair if None not in pair else []
    if len(pair) == 2:
        for name, fn in (
            ("heatmap", lambda ax: plot_sweep_heatmap(ds, metric, *pair, select=select, ax=ax)),
            ("success", lambda ax: plot_success_map(ds, *pair, select=select, ax=ax)),
        ):
            fig, ax = plt.subplots(figsize=(6.5, 4.5))
            fn(ax)
            fig.tight_layout()
            p = os.path.join(
                out_dir,
                f"{name}_{pair[0]}_{pair[1]}"
                + (f"_{metric}" if name == "heatmap" else "")
                + ".png",
            )
            fig.savefig(p, dpi=110)
            plt.close(fig)
            paths.append(p)
    return paths


def plot_touchdown(runs, path):
    """Touchdowns: for each ``(title, trajectory, scenario)`` of ``runs`` (one run each, numpy or
    JAX), the height of the centre of mass above the deck with its reference and the model's
    rest height (the feet on the deck) over the last seconds before and after first contact
    (first row), and the total rotor thrust with the mission's phase (second row). Writes
    ``path`` (PNG) and returns it."""
    cols = len(runs)
    fig, axes = plt.subplots(2, cols, figsize=(3.4 * cols, 6.0), squeeze=False, sharex="col")
    for j, (title, tr, sc) in enumerate(runs):
        t, x, p_ref = np.asarray(tr.t), np.asarray(tr.x), np.asarray(tr.p_ref)
        deck = np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(jnp.asarray(t), sc.env))
        first = float(np.asarray(tr.touch.first_contact))
        t0 = first if np.isfinite(first) else t[-1]
        window = (t >= t0 - 2.5) & (t <= t0 + 1.5)
        top, low = axes[:, j]
        top.plot(t[window], (x[:, 2] - deck[:, 2])[window] * 100, label="centre of mass")
        top.plot(t[window], (p_ref[:, 2] - deck[:, 2])[window] * 100, "--", lw=1, label="reference")
        top.axhline(float(np.asarray(sc.model.leg_length)) * 100, color="k", lw=0.8, ls=":",
                    label="model's legs on the deck")
        if np.isfinite(first):
            top.axvline(first, color="tab:red", lw=0.8, label="first contact")
        top.set_title(title, fontsize=9)
        top.set_ylabel("height above the deck (cm)")
        top.set_ylim(-1, 25)
        u = np.asarray(tr.u_applied).sum(axis=1)
        low.plot(t[:-1][window[:-1]], u[window[:-1]], color="tab:green", label="total thrust (N)")
        weight = float(np.asarray(sc.plant.mass)) * float(np.asarray(sc.plant.gravity))
        low.axhline(weight, color="k", lw=0.8, ls=":", label="weight (N)")
        phase = np.asarray(tr.phase)
        for k, name in enumerate(PHASES[1:], start=1):
            on = (phase == k) & window[:-1]
            if on.any():
                low.fill_between(t[:-1], 0, 1, where=on, alpha=0.12,
                                 transform=low.get_xaxis_transform(), label=name)
        low.set_xlabel("t (s)")
        if j == 0:
            top.legend(fontsize=7)
            low.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def animate_touchdown(runs, path, fps=25, every=4, before=1.5, after=1.0):
    """An animation of touchdowns, side by side in one side view: for each ``(label, trajectory,
    scenario)`` of ``runs`` (one run each; the engines of ``quadjax fly``) the vehicle drawn in the
    deck's frame (its arms and feet in the body's x-z plane as its attitude turns them, x along
    the deck's centre) over the deck's top, from ``before`` s before the first contact to
    ``after`` s after it (the last 2.5 s without one); one frame every ``every`` control steps at
    ``fps`` frames a second. ``path`` ends in ``.gif`` (Pillow) or ``.mp4`` (ffmpeg). Returns
    ``path``.

    Args:
      runs: ``(label, Trajectory, Scenario)`` tuples (a touchdown or take-off scenario's).
      path: the animation written.
      fps: frames per second.
      every: control steps per frame.
      before: seconds shown before the first contact (of the earliest run).
      after: seconds shown after it.

    Returns:
      str | pathlib.Path: the ``path`` given.
    """
    from .params import feet, rotor_positions
    from .rotations import quat_to_rotmat

    colors = plt.cm.tab10(np.arange(len(runs)) % 10)
    tracks = []
    for label, tr, sc in runs:
        t, x = np.asarray(tr.t), np.asarray(tr.x)
        deck = np.asarray(jax.vmap(ugv_position, in_axes=(0, None))(jnp.asarray(t), sc.env))
        R = np.asarray(jax.vmap(quat_to_rotmat)(jnp.asarray(x[:, 3:7])))
        body = np.concatenate([np.c_[np.asarray(rotor_positions(sc.plant)), np.zeros(4)],
                               np.asarray(feet(sc.plant))])  # (8, 3): rotors, then feet
        points = x[:, None, :3] + np.einsum("kij,pj->kpi", R, body) - deck[:, None, :]
        first = float(np.asarray(tr.touch.first_contact)) if tr.touch is not None else np.nan
        tracks.append((label, t, points, first))
    firsts = [f for *_, f in tracks if np.isfinite(f)]
    t_all = tracks[0][1]
    t0 = min(firsts) - before if firsts else t_all[-1] - before - after
    t1 = min(firsts) + after if firsts else t_all[-1]
    frames = [k for k in range(0, len(t_all), every) if t0 <= t_all[k] <= t1]
    half = float(np.asarray(runs[0][2].env.platform_half_size)[0])
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.fill_between([-half, half], -0.02, 0.0, color="0.55", label="deck")
    ax.axhline(0.0, color="0.3", lw=0.8)
    # a close-up of the deck's centre: the vehicle spans 0.1 m; above 0.3 m it is not landing yet
    ax.set_xlim(-0.2, 0.2)
    ax.set_ylim(-0.02, 0.3)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x relative to the deck's centre (m)")
    ax.set_ylabel("height above the deck (m)")
    arms, legs = [], []
    for (label, *_), c in zip(tracks, colors, strict=True):
        arms.append(ax.plot([], [], "-o", color=c, ms=3, lw=2, label=label)[0])
        legs.append([ax.plot([], [], "-", color=c, lw=1)[0] for _ in range(4)])
    ax.legend(fontsize=7, loc="upper right")
    text = ax.set_title("")
    fig.tight_layout()

    def draw(k):
        for (_, t, p, _), arm, leg in zip(tracks, arms, legs, strict=True):
            q = p[min(k, len(t) - 1)]
            order = np.argsort(q[:4, 0])
            arm.set_data(q[:4][order, 0], q[:4][order, 2])
            for i in range(4):
                leg[i].set_data([q[i, 0], q[4 + i, 0]], [q[i, 2], q[4 + i, 2]])
        text.set_text(f"touchdown, t = {t_all[k]:.2f} s")
        return [*arms, *[a for row in legs for a in row], text]

    return _save_animation(fig, draw, frames, path, fps, dpi=90)


def _save_animation(fig, draw, frames, path, fps, dpi):
    """Write ``draw``'s ``frames`` of ``fig`` to ``path`` (``.gif``: Pillow, else ffmpeg) and close
    the figure; returns ``path``."""
    from matplotlib import animation

    anim = animation.FuncAnimation(fig, draw, frames=frames, blit=False)
    writer = (animation.PillowWriter(fps=fps) if str(path).endswith(".gif")
              else animation.FFMpegWriter(fps=fps))
    anim.save(path, writer=writer, dpi=dpi)
    plt.close(fig)
    return path


def plot_cooperative(pairs, path):
    """Cooperative against leader-follower landings: for each ``(title, leader_follower,
    cooperative)`` of ``pairs`` (single ``Trajectory``s, numpy or JAX), the top view of the
    quadrotor's and the deck's paths (first row), the approach relative to the deck (horizontal
    distance to the landing point against height above it, second row), and the UGV's speed with
    both arms' distance to the landing point over time (third row). Writes ``path`` (PNG).

    Args:
      pairs: a list of ``(title, leader_follower, cooperative)``, one column each.
      path: the PNG file written.

    Returns:
      str | pathlib.Path: the ``path`` given.
    """
    cols = len(pairs)
    fig, axes = plt.subplots(3, cols, figsize=(3.6 * cols, 9.6), squeeze=False)
    arms = (("leader-follower", "tab:gray"), ("cooperative", "tab:blue"))
    for j, (title, lf, coop) in enumerate(pairs):
        top, side, low = axes[:, j]
        for tr, (arm, color) in zip((lf, coop), arms, strict=True):
            x, p_ref, t = np.asarray(tr.x), np.asarray(tr.p_ref), np.asarray(tr.t)
            top.plot(x[:, 0], x[:, 1], color=color, label=f"UAV ({arm})")
            top.plot(p_ref[:, 0], p_ref[:, 1], "--", color=color, lw=1, label=f"deck ({arm})")
            rel = x[:, :3] - p_ref
            side.plot(np.linalg.norm(rel[:, :2], axis=1), rel[:, 2], color=color, label=arm)
            low.plot(t, np.linalg.norm(rel, axis=1), ":", color=color,
                     label=f"distance to target ({arm}), m")
            route = np.linalg.norm(np.diff(p_ref[:, :2], axis=0), axis=1) / np.diff(t)
            speed = np.asarray(tr.ugv)[1:, 3] if tr.ugv is not None else route
            low.plot(t[1:], speed, color=color, lw=1.5 if tr.ugv is not None else 1,
                     label=f"UGV speed ({arm}), m/s")
        top.set_title(title, fontsize=9)
        top.set_xlabel("x (m)")
        top.set_ylabel("y (m)")
        lo, hi = top.get_ylim()
        if hi - lo < 1.0:  # a straight route: show it straight, not its round-off
            mid = 0.5 * (lo + hi)
            top.set_ylim(mid - 0.5, mid + 0.5)
        side.set_xlabel("horizontal distance to the landing point (m)")
        side.set_ylabel("height above it (m)")
        low.set_xlabel("t (s)")
        low.set_ylim(bottom=0)
        if j == 0:
            top.legend(fontsize=6)
            side.legend(fontsize=6)
            low.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _fleet_arrays(tr, fl):
    x, p_ref, t = np.asarray(tr.x), np.asarray(tr.p_ref), np.asarray(tr.t)[0]
    env = fl.vehicles.env
    deck0 = np.asarray(env.ugv_position0)[0]
    half = np.asarray(env.platform_half_size)[0]
    deck = deck0[None] + t[:, None] * np.asarray(env.ugv_velocity)[0][None]
    return x, p_ref, t, deck, half


def _pairs(n):
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def plot_fleet(tr, fl, path, title="fleet"):
    """A fleet run (``quadjax.simulate_fleet``'s stacked ``Trajectory`` and its
    ``FleetScenario``): the top view of every vehicle's path with the deck (its outline at the
    start and the end, its centre's path dashed) and each pad's end position, the side view
    (x against height) and the distance between each pair of vehicles over time with the
    separation and the collision distance. Writes ``path`` (PNG); returns it.

    Args:
      tr: the fleet's ``Trajectory`` (``quadjax.simulate_fleet``).
      fl: its ``FleetScenario``.
      path: the PNG file written.
      title: the figure's title.

    Returns:
      str | pathlib.Path: the ``path`` given.
    """
    x, p_ref, t, deck, half = _fleet_arrays(tr, fl)
    n = x.shape[0]
    colors = plt.cm.tab10(np.arange(n) % 10)
    fig, (top, side, dist) = plt.subplots(1, 3, figsize=(15, 4.6))
    for k, ls in ((0, ":"), (-1, "-")):
        c = deck[k]
        top.add_patch(plt.Rectangle((c[0] - half[0], c[1] - half[1]), 2 * half[0], 2 * half[1],
                                    fill=False, ls=ls, color="0.4", lw=1))
        side.plot([c[0] - half[0], c[0] + half[0]], [c[2], c[2]], ls, color="0.4", lw=3)
    top.plot(deck[:, 0], deck[:, 1], "--", color="0.6", lw=1, label="deck centre")
    for i in range(n):
        top.plot(x[i, :, 0], x[i, :, 1], color=colors[i], lw=1.2, label=f"vehicle {i}")
        top.plot(x[i, 0, 0], x[i, 0, 1], "o", color=colors[i], ms=4)
        top.plot(p_ref[i, -1, 0], p_ref[i, -1, 1], "x", color=colors[i], ms=6)
        side.plot(x[i, :, 0], x[i, :, 2], color=colors[i], lw=1.2)
        side.plot(p_ref[i, -1, 0], p_ref[i, -1, 2], "x", color=colors[i], ms=6)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title(f"{title}: top view (o start, x target at the end)", fontsize=9)
    top.legend(fontsize=6, loc="best")
    side.set_xlabel("x (m)")
    side.set_ylabel("z (m)")
    side.set_title("side view (the deck at the start and the end)", fontsize=9)
    pos = np.swapaxes(x[:, :, LAYOUT.position], 0, 1)
    for i, j in _pairs(n):
        dist.plot(t, np.linalg.norm(pos[:, i] - pos[:, j], axis=1), lw=1, label=f"{i}-{j}")
    dist.axhline(float(np.asarray(fl.separation)), color="tab:red", ls="--", lw=1,
                 label="separation")
    dist.axhline(float(np.asarray(fl.collision_distance)), color="k", ls=":", lw=1,
                 label="collision")
    dist.set_yscale("log")
    dist.set_xlabel("t (s)")
    dist.set_ylabel("distance between vehicles (m)")
    dist.set_title("pairwise distances", fontsize=9)
    if n <= 8:
        dist.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def animate_fleet(tr, fl, path, fps=20, every=5, title="fleet"):
    """A short animation of a fleet run (top and side views following the deck): one frame
    every ``every`` control steps at ``fps`` frames a second; ``path`` ends in ``.gif``
    (Pillow, which matplotlib requires) or ``.mp4`` (needs ffmpeg). Returns ``path``.

    Args:
      tr: the fleet's ``Trajectory`` (``quadjax.simulate_fleet``).
      fl: its ``FleetScenario``.
      path: the animation written (``.gif`` or ``.mp4``).
      fps: frames per second.
      every: control steps per frame.
      title: the animation's title.

    Returns:
      str | pathlib.Path: the ``path`` given.
    """
    x, p_ref, t, deck, half = _fleet_arrays(tr, fl)
    n = x.shape[0]
    colors = plt.cm.tab10(np.arange(n) % 10)
    fig, (top, side) = plt.subplots(1, 2, figsize=(9, 4))
    lo = np.min(x[:, :, LAYOUT.position], axis=(0, 1)) - 0.3
    hi = np.max(x[:, :, LAYOUT.position], axis=(0, 1)) + 0.3
    lo = np.minimum(lo, np.min(deck, axis=0) - half[0] - 0.1)
    hi = np.maximum(hi, np.max(deck, axis=0) + half[0] + 0.1)
    top.set_xlim(lo[0], hi[0])
    top.set_ylim(min(lo[1], -1.0), max(hi[1], 1.0))
    top.set_aspect("equal", adjustable="box")
    side.set_xlim(lo[0], hi[0])
    side.set_ylim(0.0, hi[2])
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    side.set_xlabel("x (m)")
    side.set_ylabel("z (m)")
    rect = plt.Rectangle((0, 0), 2 * half[0], 2 * half[1], fill=True, alpha=0.2, color="0.4")
    top.add_patch(rect)
    (slab,) = side.plot([], [], color="0.4", lw=4)
    dots = top.scatter(x[:, 0, 0], x[:, 0, 1], c=colors, s=25, zorder=3)
    sdots = side.scatter(x[:, 0, 0], x[:, 0, 2], c=colors, s=25, zorder=3)
    trails = [top.plot([], [], color=colors[i], lw=0.8)[0] for i in range(n)]
    strails = [side.plot([], [], color=colors[i], lw=0.8)[0] for i in range(n)]
    label = fig.suptitle("")
    frames = list(range(0, x.shape[1], every))

    def draw(k):
        c = deck[k]
        rect.set_xy((c[0] - half[0], c[1] - half[1]))
        slab.set_data([c[0] - half[0], c[0] + half[0]], [c[2], c[2]])
        dots.set_offsets(x[:, k, LAYOUT.position][:, :2])
        sdots.set_offsets(x[:, k, [0, 2]])
        for i in range(n):
            trails[i].set_data(x[i, : k + 1, 0], x[i, : k + 1, 1])
            strails[i].set_data(x[i, : k + 1, 0], x[i, : k + 1, 2])
        label.set_text(f"{title}, t = {t[k]:.2f} s")
        return [rect, slab, dots, sdots, label, *trails, *strails]

    return _save_animation(fig, draw, frames, path, fps, dpi=80)
