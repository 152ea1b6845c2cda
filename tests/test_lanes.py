"""``lane_cond``: lax.cond's values lane by lane, a real branch under vmap, derivatives intact."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from quadjax.mpc.lanes import all_lanes, lane_cond


def _f(x):
    return lane_cond(x > 0, jnp.sin, lambda x: x**3, x)


def _oracle(x):  # the per-lane semantics, written independently
    return jnp.where(x > 0, jnp.sin(x), x**3)


XS = jnp.array([1.0, -2.0, 3.0, -0.5])


def test_values_unbatched_and_batched_equal_the_per_lane_branch():
    for x in XS:
        np.testing.assert_allclose(_f(x), _oracle(x), rtol=1e-15)
    np.testing.assert_allclose(jax.vmap(_f)(XS), _oracle(XS), rtol=1e-15)
    np.testing.assert_allclose(jax.vmap(_f)(jnp.abs(XS)), jnp.sin(jnp.abs(XS)), rtol=1e-15)
    both = jnp.stack([XS, -XS])
    np.testing.assert_allclose(jax.vmap(jax.vmap(_f))(both), _oracle(both), rtol=1e-15)


def test_under_vmap_the_branch_stays_a_cond_on_an_unbatched_predicate():
    jaxpr = jax.make_jaxpr(jax.vmap(_f))(XS)
    conds = [e for e in jaxpr.jaxpr.eqns if e.primitive.name == "cond"]
    assert len(conds) == 1 and conds[0].invars[0].aval.shape == ()
    # plain lax.cond under vmap: a select, both branches always run
    plain = jax.make_jaxpr(jax.vmap(lambda x: jax.lax.cond(x > 0, jnp.sin, lambda x: x**3, x)))(XS)
    assert not any(e.primitive.name == "cond" for e in plain.jaxpr.eqns)


def test_all_lanes_reduces_over_the_batch_only_under_vmap():
    assert bool(all_lanes(jnp.array(True))) and not bool(all_lanes(jnp.array(False)))
    out = jax.vmap(all_lanes)(jnp.array([True, False]))
    assert out.shape == (2,) and not bool(out.any())  # the unbatched answer, broadcast
    assert bool(jax.vmap(all_lanes)(jnp.array([True, True])).all())


def test_derivatives_match_the_per_lane_branch():
    g = jax.vmap(jax.grad(_f))(XS)
    g_ref = jax.vmap(jax.grad(_oracle))(XS)
    np.testing.assert_allclose(g, g_ref, rtol=1e-14)
    g2 = jax.grad(lambda x: jnp.sum(jax.vmap(_f)(x)))(XS)
    np.testing.assert_allclose(g2, g_ref, rtol=1e-14)
    J = jax.jacfwd(jax.vmap(_f))(XS)
    np.testing.assert_allclose(J, jnp.diag(g_ref), rtol=1e-14)
