"""Small dense box-constrained QPs by projected Newton (Bertsekas 1982; as used in box-DDP).

    min_x  1/2 x' H x + g' x    s.t.  lo <= x <= hi,      H symmetric positive definite (m x m)

Fixed iteration count, no Python control flow on values: jit-, vmap- and grad-friendly.
"""

from __future__ import annotations

import jax.numpy as jnp

from .lanes import branch

__all__ = ["box_qp", "masked_hessian", "ARMIJO", "LINE_STEPS"]

#: the projected-Newton line search's sufficient decrease (the native kernels are compiled with it:
#: ``native.build_flags``)
ARMIJO = 0.1
#: its steps: 1, 1/2, ..., 2^-30, then 0 (always passes); the kernels take their count
LINE_STEPS = tuple(0.5**i for i in range(31)) + (0.0,)


def masked_hessian(H, free):
    """``H`` restricted to the free set, identity on the clamped rows/columns (stays SPD)."""
    both = free[:, None] & free[None, :]
    eye = jnp.eye(H.shape[0], dtype=H.dtype)
    return jnp.where(both, H, eye)


def _matvec(H, x):
    """``H @ x`` for a small static-size ``H`` (m, m) and ``x`` (..., m), as unrolled multiply-adds.

    XLA:CPU runs tiny ``dot_general``s as library calls; under ``vmap`` (and over line-search
    candidates) these elementwise sums fuse into one loop instead.
    """
    m = H.shape[0]
    return jnp.stack([sum(H[i, j] * x[..., j] for j in range(m)) for i in range(m)], axis=-1)


def _dot(a, b):
    """``sum(a * b, -1)`` over a small static last axis, unrolled."""
    return sum(a[..., j] * b[..., j] for j in range(a.shape[-1]))


def _value(H, g, x):
    """``1/2 x' H x + g' x`` for ``x`` (..., m)."""
    return _dot(x, 0.5 * _matvec(H, x) + jnp.broadcast_to(g, x.shape))


def box_qp(H, g, lo, hi, x0, iters: int = 8, batch_branches: bool = True):
    """Solve the box QP from ``x0`` with ``iters`` projected-Newton iterations.

    Returns ``(x, free)``: the minimiser (m,) and the boolean free set (m,) at it (a coordinate is
    clamped when it sits on a bound and the gradient pushes it outward). For SPD ``H`` and ``m <= 4``
    the active set settles in a handful of iterations. The iterations are straight-line code; each
    one after the first sits under a ``lax.cond`` that skips it once the previous iteration took the
    full, unclipped Newton step without changing the clamped set (every later iteration would be a
    fixed point). Under ``vmap`` an iteration is skipped when every lane has settled
    (``batch_branches=True``, ``lanes.lane_cond``); with ``False`` all iterations always run.
    """
    x = jnp.clip(x0, lo, hi)
    steps = jnp.asarray(LINE_STEPS, dtype=H.dtype)
    cond = branch(batch_branches)

    def clamped_set(x):
        grad = g + _matvec(H, x)
        return ((x <= lo) & (grad > 0)) | ((x >= hi) & (grad < 0)), grad

    def body(x):
        clamped, grad = clamped_set(x)
        free = ~clamped
        Hf = masked_hessian(H, free)
        dx = -spd_solve(Hf, jnp.where(free, grad, 0.0))
        full = x + dx
        cand = jnp.clip(x[None, :] + steps[:, None] * dx[None, :], lo[None, :], hi[None, :])
        f0 = _value(H, g, x)
        vals = _value(H, g, cand)
        ok = vals - f0 <= ARMIJO * _dot(cand - x[None, :], grad)
        idx = jnp.argmax(ok)  # the last candidate (step 0) always passes
        xn = cand[idx]
        clamped_next, _ = clamped_set(xn)
        # full unclipped Newton step on an unchanged clamped set: a fixed point from here on
        settled = (idx == 0) & jnp.all(full == xn) & jnp.all(clamped_next == clamped)
        return xn, settled

    settled = jnp.zeros((), bool)
    for i in range(iters):
        if i == 0:
            x, settled = body(x)
        else:
            x, settled = cond(settled, lambda x: (x, jnp.ones((), bool)), body, x)
    clamped, _ = clamped_set(x)
    return x, ~clamped


def spd_solve(H, b):
    """Solve ``H X = b`` for a small SPD ``H`` (m x m, m static) by an unrolled Cholesky factorisation.

    Pure elementwise ``jax.numpy`` (no LAPACK call), which XLA:CPU fuses well for m <= 6; ``b`` may be
    a vector (m,) or a matrix (m, k).
    """
    m = H.shape[0]
    L = [[None] * m for _ in range(m)]
    for j in range(m):
        s = H[j, j] - sum(L[j][k] * L[j][k] for k in range(j))
        L[j][j] = jnp.sqrt(s)
        for i in range(j + 1, m):
            L[i][j] = (H[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = [None] * m
    for i in range(m):
        y[i] = (b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i]
    x = [None] * m
    for i in reversed(range(m)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, m))) / L[i][i]
    return jnp.stack(x)
