"""Batches split across devices (and hosts) with ``jax.sharding``: no pmap glue.

A 1-D device mesh with one axis, ``"batch"``, is all there is. Batched arrays are placed with
``NamedSharding(mesh, P("batch"))`` (their leading axis split across the devices); everything
else, a model included, is replicated (``P()``). ``jax.jit`` then partitions a vmapped kernel
(GSPMD): each device computes its slice of the batch and, where the computation reduces over
the batch (a mean loss, its gradient with respect to replicated model parameters), XLA
inserts the all-reduce. Nothing in the kernels knows about devices.

    fn = jaxdyn.parallel.shard_batch(lambda q, qd, qdd: jaxdyn.inverse_dynamics(model, q, qd, qdd))
    tau = fn(Q, QD, QDD)               # (B, nv), B split across jax.devices()

For a gradient over a sharded batch, place the data with ``shard`` and the parameters with
``replicate`` and ``jax.jit`` the loss as usual: ``jax.jit(jax.grad(loss))(replicate(model),
*shard((Q, QD, QDD)))``. A batch of models (one per sample, e.g. for identification over many
robots) is sharded like any other batched argument: ``in_axes=0`` for the model.

Every core of one CPU without any of this: ``jaxdyn.use_cpu_cores()`` (``jaxdyn.cores``).

Several hosts: call ``jax.distributed.initialize()`` on every process first; ``batch_mesh()``
then spans every process's devices, and ``shard`` builds the global array from each
process's own rows (``jax.make_array_from_process_local_data``).
"""

from __future__ import annotations

import functools

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from .cores import AXIS, pad_rows


def batch_mesh(devices=None) -> Mesh:
    """A 1-D mesh with axis ``"batch"`` over ``devices`` (default: every device of every
    process, ``jax.devices()``)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("batch_mesh needs at least one device")
    return Mesh(np.asarray(devices), (AXIS,))


def batch_sharding(mesh: Mesh | None = None) -> NamedSharding:
    """Leading axis split over the mesh's ``"batch"`` axis."""
    return NamedSharding(mesh or batch_mesh(), P(AXIS))


def replicated(mesh: Mesh | None = None) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh or batch_mesh(), P())


def _check_divisible(x, n_devices):
    if np.ndim(x) == 0:
        raise ValueError("a batched argument must have a leading batch axis, got a scalar")
    if np.shape(x)[0] % n_devices:
        raise ValueError(f"batch size {np.shape(x)[0]} is not divisible by the {n_devices} "
                         "devices of the mesh (shard_batch pads; shard does not)")


def shard(tree, mesh: Mesh | None = None):
    """Place every array of ``tree`` with its leading axis split across the mesh. With several
    processes each passes its own rows (its share of the global batch)."""
    mesh = mesh or batch_mesh()
    sharding = batch_sharding(mesh)
    n = mesh.devices.size

    def place(x):
        if jax.process_count() > 1:
            return jax.make_array_from_process_local_data(sharding, np.asarray(x))
        _check_divisible(x, n)
        return jax.device_put(x, sharding)

    return jax.tree_util.tree_map(place, tree)


def replicate(tree, mesh: Mesh | None = None):
    """Place every array of ``tree`` (a model, parameters) in full on every device."""
    return jax.device_put(tree, replicated(mesh or batch_mesh()))


def shard_batch(fn, in_axes=0, mesh: Mesh | None = None):
    """``jax.vmap(fn, in_axes)``, jitted, with the batched arguments split across the mesh's
    devices and the others (``in_axes`` None, e.g. a model) replicated.

    Args:
        fn: a function of one sample (any jaxdyn kernel, or a composition of them).
        in_axes: as for ``jax.vmap``, but only 0 (batched over the leading axis) or None
            (replicated), per argument or for all.
        mesh: a 1-D mesh with axis ``"batch"`` (default ``batch_mesh()``: all devices).
    Returns:
        A function of the batched arguments. A batch whose size is not a multiple of the
        number of devices is padded (repeating its last sample) and the outputs are cut back,
        so any batch size works; outputs stay sharded over the batch.
    """
    mesh = mesh or batch_mesh()
    n = mesh.devices.size
    batched = jax.jit(jax.vmap(fn, in_axes=in_axes))

    @functools.wraps(fn)
    def run(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        if len(axes) != len(args):
            raise ValueError(f"in_axes has {len(axes)} entries for {len(args)} arguments")
        sizes = set()
        placed = []
        for a, ax in zip(args, axes):
            if ax is None:
                placed.append(replicate(a, mesh))
            elif ax == 0:
                leaves = jax.tree_util.tree_leaves(a)
                sizes.update(np.shape(x)[0] for x in leaves)
                placed.append(shard(jax.tree_util.tree_map(lambda x: pad_rows(x, n), a), mesh))
            else:
                raise ValueError(f"shard_batch supports in_axes 0 or None, got {ax!r}")
        if len(sizes) != 1:
            raise ValueError(f"batched arguments must share one batch size, got {sorted(sizes)}")
        (size,) = sizes
        out = batched(*placed)
        if size % n:
            out = jax.tree_util.tree_map(lambda y: y[:size], out)
        return out

    return run

