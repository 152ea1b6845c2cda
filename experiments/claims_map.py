"""Which weights reproduce the thesis? The seven chapter-5 claims over (R, u_ref, Q scale).

The thesis gives Q_far and Q_close (Table 5.2) but no input weight R, and the fault claims depend on
it (docs/results.md). This runs the sweep ``experiments/claims_map.toml`` (all ten chapter-5
scenarios at 7 input weights x 2 input references x 3 scales of both Q sets: 420 ten-second
landings at N = 100), judges the claims (``quadjax.check_claims``) at every point, prints the
table and draws ``docs/figures/claims_map.png``:

    python experiments/claims_map.py [--out out]      # ~2 min on 2 CPU cores
"""

from __future__ import annotations

import argparse
import pathlib

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import quadjax as qj  # noqa: E402
from quadjax.metrics import CLAIMS, _records_of  # noqa: E402

HERE = pathlib.Path(__file__).parent


def verdicts(ds):
    """``{(u_ref, q_scale, r): {claim: holds}}``."""
    out = {}
    for u_ref in ds.u_ref.values:
        for qs in ds.q_scale.values:
            for r in ds.r.values:
                sub = ds.sel(u_ref=u_ref, q_scale=qs, r=r)
                claims = qj.check_claims(_records_of(sub, 0))
                out[(str(u_ref), float(qs), float(r))] = {k: v["holds"] for k, v in claims.items()}
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out", help="directory of the sweep (default: out)")
    ap.add_argument("--figure", default=str(HERE.parent / "docs/figures/claims_map.png"))
    args = ap.parse_args()
    ds = qj.sweep(HERE / "claims_map.toml", out=pathlib.Path(args.out) / "claims_map")
    v = verdicts(ds)
    rs, qss, urefs = ds.r.values, ds.q_scale.values, [str(u) for u in ds.u_ref.values]
    ids = list(CLAIMS)
    print("claims that hold (of 7), and which fail, per (u_ref, Q scale, R):\n")
    print("| u_ref | Q scale | " + " | ".join(f"R = {r:g}" for r in rs) + " |")
    print("|---|---|" + "---|" * len(rs))
    for u in urefs:
        for q in qss:
            cells = []
            for r in rs:
                h = v[(u, float(q), float(r))]
                failed = [str(ids.index(k) + 1) for k in ids if not h.get(k, False)]
                cells.append(f"{7 - len(failed)}" + (f" (no {','.join(failed)})" if failed else ""))
            print(f"| {u} | {q:g} | " + " | ".join(cells) + " |")
    print("\nclaims: " + "; ".join(f"{i + 1} {k}" for i, k in enumerate(ids)))
    allhold = [k for k, h in v.items() if all(h.get(c, False) for c in ids)]
    print(f"\nall seven hold at {len(allhold)} of {len(v)} points: {sorted(allhold)}")

    fig, axes = plt.subplots(1, len(urefs), figsize=(11, 3.6), sharey=True)
    for ax, u in zip(np.atleast_1d(axes), urefs, strict=True):
        n = np.array([[sum(v[(u, float(q), float(r))].values()) for r in rs] for q in qss])
        im = ax.imshow(n, origin="lower", cmap="RdYlGn", vmin=0, vmax=7, aspect="auto")
        for i in range(n.shape[0]):
            for j in range(n.shape[1]):
                ax.text(
                    j,
                    i,
                    str(n[i, j]),
                    ha="center",
                    va="center",
                    fontweight="bold" if n[i, j] == 7 else "normal",
                )
        ax.set_xticks(range(len(rs)), [f"{r:g}" for r in rs])
        ax.set_yticks(range(len(qss)), [f"{q:g}" for q in qss])
        ax.set_xlabel("input weight R (N^-2)")
        ax.set_title(f"u_ref = {u}")
    np.atleast_1d(axes)[0].set_ylabel("Q_far, Q_close scale")
    fig.colorbar(im, ax=axes, label="chapter-5 claims that hold (of 7)")
    fig.savefig(args.figure, dpi=110, bbox_inches="tight")
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
