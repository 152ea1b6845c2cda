"""Branches that stay branches under ``vmap``.

Under ``jax.vmap`` a ``lax.cond`` on a batched predicate becomes a ``select``: both branches run for
every lane. The solver's branches are all of one kind (a cheap path that almost every lane takes,
such as "the full step was accepted", and an expensive general path), so that costs it the expensive
path on every call. :func:`lane_cond` keeps the branch: under ``vmap`` its predicate is reduced over
the batch (the cheap path runs when every lane takes it) and otherwise the general path runs for all
lanes with the cheap result selected lane by lane, which is what the ``select`` computed. Results
are the same as ``lax.cond``'s, lane by lane; derivatives pass through the branches as through
``lax.cond`` (the predicate has none).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["all_lanes", "lane_cond", "branch"]


@jax.custom_batching.custom_vmap
def all_lanes(pred):
    """``pred`` itself; under ``vmap``: whether it holds in every lane (an unbatched boolean)."""
    return pred


@all_lanes.def_vmap
def _all_lanes_vmap(axis_size, in_batched, pred):
    (batched,) = in_batched
    return (jnp.all(pred) if batched else pred), False


def lane_cond(pred, fast, slow, *operands):
    """``lax.cond(pred, fast, slow, *operands)`` that skips ``slow`` under ``vmap`` when ``pred`` holds
    in every lane. ``slow`` must be correct for every lane; ``fast`` should be cheap (it also runs
    whenever ``slow`` does)."""

    def mixed(*ops):
        a, b = fast(*ops), slow(*ops)
        return jax.tree.map(lambda x, y: jnp.where(pred, x, y), a, b)

    return jax.lax.cond(all_lanes(pred), fast, mixed, *operands)


def branch(batch_branches: bool):
    """``lane_cond`` when ``batch_branches`` (static), else ``lax.cond``."""
    return lane_cond if batch_branches else jax.lax.cond
