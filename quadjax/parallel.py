"""Spreading a batch over several devices: the leading axis of a pytree, sharded.

XLA:CPU runs one small vmapped program on about one core. Exposing the cores as separate host
devices (``XLA_FLAGS=--xla_force_host_platform_device_count=<cores>``, set before JAX starts; see
:func:`host_device_flag`) and splitting the batch axis over them lets the work run on all of them:
:func:`vmap_sharded` runs ``jax.vmap(fn)`` on each device's block of lanes (a ``jax.shard_map``),
:func:`shard_batch` places the inputs accordingly. The same code splits a batch over several GPUs.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["shard_batch", "vmap_sharded", "vmap_chunked", "batch_devices", "host_device_flag"]

_FLAG = "--xla_force_host_platform_device_count"


def host_device_flag(n: int | None = None, environ=os.environ) -> bool:
    """Ask XLA for ``n`` host (CPU) devices (default: the machine's cores) by editing ``XLA_FLAGS``.

    Only takes effect if no JAX backend has started yet (no array made, no ``jax.devices()`` call)
    and the flag is not already set; returns whether the flag was added. Used by the CLI.
    """
    flags = environ.get("XLA_FLAGS", "")
    if _FLAG in flags:
        return False
    n = n or os.cpu_count() or 1
    if n < 2:
        return False
    environ["XLA_FLAGS"] = f"{flags} {_FLAG}={int(n)}".strip()
    return True


def batch_devices(batch: int, devices=None) -> list:
    """The devices a batch of ``batch`` lanes is split over: the largest count of the given (default:
    local) devices that divides ``batch`` evenly."""
    devices = list(jax.local_devices() if devices is None else devices)
    n = len(devices)
    while n > 1 and batch % n:
        n -= 1
    return devices[:n]


def _mesh(devices):
    return Mesh(np.array(list(devices)), ("batch",))


def vmap_chunked(fn, chunk: int | None = None):
    """``jax.vmap(fn)`` over the leading axis of every argument, ``chunk`` lanes at a time.

    ``jax.lax.map(..., batch_size=chunk)``: a loop over blocks of ``chunk`` lanes, each block one
    vmapped call, the remainder one more. Same results lane by lane as ``jax.vmap(fn)``, and
    differentiable; what changes is the working set: the solver's all-stage arrays of one block
    (~0.4 MB a lane in float64 at N = 100) stay in cache instead of streaming ~0.4 GB through memory
    at B = 1024, and the solver's batch-wide branch tests ("does any lane need the expensive path")
    are taken per block. ``chunk=None`` or ``0`` is plain ``jax.vmap``. Jit the result.
    """
    if chunk is not None and (not isinstance(chunk, int) or chunk < 0):
        raise ValueError(f"chunk = {chunk!r} violates the rule: None or an integer >= 0")
    if not chunk:
        return jax.vmap(fn)

    def run(*args):
        return jax.lax.map(lambda a: fn(*a), args, batch_size=chunk)

    return run


def vmap_sharded(fn, devices, chunk: int | None = None):
    """``jax.vmap(fn)`` over the leading axis of every argument, each device running its own lanes.

    A ``jax.shard_map`` over a one-axis mesh of ``devices`` (at least one; the batch must divide
    evenly, see :func:`batch_devices`): every device runs ``jax.vmap(fn)`` on its block of the batch
    as an independent program, so nothing inside a lane's computation crosses devices. (A jitted
    ``vmap`` of sharded inputs instead lets XLA partition one program, which turns every reduction
    over the batch, such as the solver's "do all lanes take the cheap branch" tests, into a
    cross-device all-reduce.) ``chunk``: each device runs its lanes ``chunk`` at a time
    (:func:`vmap_chunked`). Jit the result.
    """
    devices = list(devices)
    if len(devices) < 2:
        return vmap_chunked(fn, chunk)
    spec = PartitionSpec("batch")

    def run(*args):
        return jax.shard_map(
            vmap_chunked(fn, chunk),
            mesh=_mesh(devices),
            in_specs=(spec,) * len(args),
            out_specs=spec,
            check_vma=False,  # lanes never communicate; no replication to check
        )(*args)

    return run


def shard_batch(tree, devices=None):
    """Place every array leaf of ``tree`` with its leading (batch) axis split over ``devices``.

    With one usable device (or a batch that no device count > 1 divides) the tree is returned
    unchanged. Results of a jitted ``vmap`` over a sharded tree equal the unsharded ones lane by lane.
    """
    leaves = jax.tree.leaves(tree)
    if not leaves:
        return tree
    batch = int(np.shape(leaves[0])[0])
    devs = batch_devices(batch, devices)
    if len(devs) < 2:
        return tree
    sharding = NamedSharding(_mesh(devs), PartitionSpec("batch"))
    return jax.device_put(tree, sharding)
