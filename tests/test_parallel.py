"""Batch sharding over devices: device choice, the XLA flag, and sharded == unsharded lane by lane.

The equality check needs several devices, which XLA fixes when it starts, so it runs in a child
process with ``--xla_force_host_platform_device_count=2``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from quadjax.parallel import (
    batch_devices,
    host_device_flag,
    shard_batch,
    vmap_chunked,
    vmap_sharded,
)


def test_batch_devices_takes_the_largest_count_that_divides():
    devs = ["d0", "d1", "d2", "d3"]
    assert batch_devices(8, devs) == devs
    assert batch_devices(6, devs) == ["d0", "d1", "d2"]
    assert batch_devices(7, devs) == ["d0"]
    assert batch_devices(10, devs) == ["d0", "d1"]


def test_host_device_flag_edits_only_an_unset_flag():
    env = {}
    assert (
        host_device_flag(3, env) and env["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    )
    assert not host_device_flag(4, env)  # already set: left alone
    env = {"XLA_FLAGS": "--xla_cpu_something=1"}
    assert host_device_flag(2, env)
    assert env["XLA_FLAGS"] == "--xla_cpu_something=1 --xla_force_host_platform_device_count=2"
    assert not host_device_flag(1, {})  # one device: nothing to ask for


def test_importing_quadjax_leaves_the_device_count_to_the_cli():
    """The CLI's --devices edits XLA_FLAGS after ``import quadjax``: the import must start no JAX
    backend (an array made at import time fixed the count at one device)."""
    child = (
        "import quadjax.cli\n"
        "from quadjax.parallel import host_device_flag\n"
        "assert host_device_flag(2)\n"
        "import jax\n"
        "print(len(jax.local_devices()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run([sys.executable, "-c", child], env=env, capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.split()[-1] == "2", out.stderr[-2000:]


def test_shard_batch_on_one_device_is_the_identity():
    tree = {"a": jnp.arange(6.0).reshape(3, 2), "b": jnp.ones(3)}
    out = shard_batch(tree, devices=jax.local_devices()[:1])
    assert out is tree


_CHILD = textwrap.dedent(
    """
    import jax, numpy as np
    jax.config.update("jax_enable_x64", True)
    import quadjax as qj
    assert len(jax.devices()) == 2, jax.devices()
    cfg = qj.SimConfig(steps=20, horizon=10, init_iters=10)
    batch = qj.scenarios(["landing_l1_ge", "heavy_nmpc_ge"])
    a = qj.simulate_batch(batch, cfg)
    assert len(a.x.sharding.device_set) == 2, a.x.sharding
    b = qj.simulate_batch(batch, cfg, shard=False)
    assert len(b.x.sharding.device_set) == 1
    np.testing.assert_allclose(np.asarray(a.x), np.asarray(b.x), rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(a.status), np.asarray(b.status))
    c = qj.simulate_batch(batch, cfg, chunk=1)  # one lane a block on each device
    np.testing.assert_allclose(np.asarray(c.x), np.asarray(b.x), rtol=0, atol=1e-9)
    print("OK")
    """
)


@pytest.mark.slow
def test_sharded_batch_equals_unsharded_on_two_host_devices():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    env.pop("JAX_ENABLE_X64", None)
    out = subprocess.run(
        [sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0 and "OK" in out.stdout, out.stderr[-3000:]


def test_vmap_sharded_on_one_device_is_vmap():
    fn = lambda x, y: (jnp.sin(x) * y, jnp.sum(x))
    xs, ys = jnp.arange(6.0).reshape(3, 2), jnp.arange(3.0)[:, None]
    got = jax.jit(vmap_sharded(fn, jax.local_devices()[:1]))(xs, ys)
    want = jax.vmap(fn)(xs, ys)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))


def test_vmap_chunked_is_vmap_lane_by_lane():
    """Blocks that divide the batch, one that does not (a remainder), one larger than the batch;
    derivatives too."""
    fn = lambda x, y: (jnp.sin(x) * y, jnp.sum(x**2))
    xs, ys = jnp.arange(14.0).reshape(7, 2), jnp.arange(7.0)[:, None]
    want = jax.vmap(fn)(xs, ys)
    for chunk in (0, 1, 3, 7, 16):
        got = jax.jit(vmap_chunked(fn, chunk))(xs, ys)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_allclose(g, w, rtol=1e-15)
    g = jax.grad(lambda x: jnp.sum(vmap_chunked(fn, 3)(x, ys)[1]))(xs)
    np.testing.assert_allclose(g, 2 * xs, rtol=1e-15)
    with pytest.raises(ValueError, match="chunk"):
        vmap_chunked(fn, -1)
