"""The backward Riccati sweep of one Gauss-Newton iteration, in ``jax.numpy``: the reference that
:mod:`quadjax.mpc.ddp` runs (or differentiates) and that the C++ kernel of
:mod:`quadjax.mpc.native` computes to round-off (``riccati.cc``). Below both, so neither imports
the other for it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .boxqp import box_qp, masked_hessian, spd_solve
from .lanes import branch

__all__ = ["riccati_sweep", "backward_sweep", "stage_qp", "mm"]


#: ``lax.scan`` unroll factor of the backward sweep (tuned on XLA:CPU).
UNROLL_BACKWARD = 1
#: Which small products are written as multiply-and-sum (one fused elementwise loop) rather than
#: ``dot_general`` (slow on XLA:CPU when tiny). Measured: the value-function update products
#: (m x m, m x n) win single-instance (~15 %) at no batched cost; the ``F``-products (n x n_z) and the
#: rollout feedback ``K dx`` do not help single-instance and cost ~15 % under ``vmap``.
SUM_VALUE_UPDATE = True
SUM_F_PRODUCTS = False
SUM_FEEDBACK = False


def mm(a, b, as_sum):
    """``a @ b`` for 1-D/2-D operands, as multiply-and-sum when ``as_sum`` (static)."""
    if not as_sum:
        return a @ b
    if a.ndim == 2 and b.ndim == 2:
        return jnp.sum(a[:, :, None] * b[None, :, :], axis=1)
    if a.ndim == 2:
        return jnp.sum(a * b[None, :], axis=1)
    if b.ndim == 2:
        return jnp.sum(a[:, None] * b, axis=0)
    return jnp.sum(a * b)


def stage_qp(H, Qu, Qux, du_lo, du_hi, boxqp_iters, batch_branches):
    """``(k, K)`` of one stage: the box QP ``min 1/2 k'Hk + Qu'k, du_lo <= k <= du_hi`` from ``k = 0``
    and the feedback ``K = -Hf^{-1} Qux`` on its free set (as in ``ddp``)."""
    # Projected Newton from 0 (ddp/boxqp): nothing clamped at 0 and the Newton step strictly inside
    # the box -> the first iteration takes that step and every later one is a fixed point.
    zero = jnp.zeros_like(Qu)
    x0 = jnp.clip(zero, du_lo, du_hi)
    clamped0 = ((x0 <= du_lo) & (Qu > 0)) | ((x0 >= du_hi) & (Qu < 0))
    sol = spd_solve(H, jnp.concatenate([Qu[:, None], Qux], axis=1))
    k_free = -sol[:, 0]
    K_free = -sol[:, 1:]
    easy = ~jnp.any(clamped0) & jnp.all(x0 == 0) & jnp.all(k_free > du_lo) & jnp.all(k_free < du_hi)

    def hard(_):
        k, free = box_qp(H, Qu, du_lo, du_hi, zero, boxqp_iters, batch_branches)
        Hf = masked_hessian(H, free)
        K = -spd_solve(Hf, jnp.where(free[:, None], Qux, 0.0))
        return k, K

    return branch(batch_branches)(easy, lambda _: (k_free, K_free), hard, None)


def backward_sweep(stage, seq, VxN, VxxN, mu, boxqp_iters, batch_branches):
    """The backward Riccati sweep over ``seq`` (reversed); ``stage(inp) -> (F, l_z, l_zz, u, lo, hi)``."""
    n = VxN.shape[0]
    dtype = VxN.dtype

    def body(carry, inp):
        Vx, Vxx, dv1, dv2 = carry
        Fk, qz, qzz, u, lo, hi = stage(inp)
        m = u.shape[0]
        Qz = qz + mm(Vx, Fk, SUM_F_PRODUCTS)
        VF = mm(Vxx, Fk, SUM_F_PRODUCTS)
        Qzz = qzz + mm(Fk.T, VF, SUM_F_PRODUCTS)
        Qx, Qu = Qz[:n], Qz[n:]
        Qxx, Quu, Qux = Qzz[:n, :n], Qzz[n:, n:], Qzz[n:, :n]
        Quu = 0.5 * (Quu + Quu.T)
        H = Quu + mu * jnp.eye(m, dtype=dtype)
        k, K = stage_qp(H, Qu, Qux, lo - u, hi - u, boxqp_iters, batch_branches)
        s = SUM_VALUE_UPDATE
        Quu_k = mm(Quu, k, s)
        Vx = Qx + mm(Quu_k + Qu, K, s) + mm(k, Qux, s)
        # K' Quu K + K' Qux + Qux' K has the symmetric part of K' (Quu K + 2 Qux): one product
        S = mm(K.T, mm(Quu, K, s) + 2.0 * Qux, s)
        Vxx = Qxx + 0.5 * (S + S.T)
        return (Vx, Vxx, dv1 + mm(k, Qu, s), dv2 + 0.5 * mm(k, Quu_k, s)), (k, K)

    zero = jnp.zeros((), dtype)
    (_, _, dv1, dv2), (ks, Ks) = jax.lax.scan(
        body, (VxN, VxxN, zero, zero), seq, reverse=True, unroll=UNROLL_BACKWARD
    )
    return ks, Ks, dv1, dv2


def riccati_sweep(F, lz, lzz, us, lower, upper, VxN, VxxN, mu, boxqp_iters=6, batch_branches=True):
    """The backward sweep of one Gauss-Newton iteration (the reference, in ``jax.numpy``).

    ``F`` (N, n, n + m) stage Jacobians ``[A B]``, ``lz`` (N, n + m) and ``lzz`` (N, n + m, n + m)
    the stage cost's gradient and Gauss-Newton Hessian, ``us``/``lower``/``upper`` (N, m) the
    current inputs and their box, ``VxN``/``VxxN`` the terminal value's gradient and Hessian, ``mu``
    the regularisation of ``Q_uu``. Returns ``(ks (N, m), Ks (N, m, n), dv1, dv2)``: the step and
    feedback of every stage and the model's decrease terms (``-(dv1 + dv2)`` at the full step).
    ``native.riccati_sweep`` computes the same in C++.
    """
    return backward_sweep(
        lambda inp: inp, (F, lz, lzz, us, lower, upper), VxN, VxxN, mu, boxqp_iters, batch_branches
    )
