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

Every core of one CPU, by default: ``use_cpu_cores()`` at start-up (before JAX's first
computation) gives JAX one CPU device per usable core, and from then on the public kernels
decorated with ``spread_batch`` split a ``jax.vmap`` batch of at least
``MIN_STATES_PER_DEVICE`` states per device across them, inside whatever ``jit`` the user
wrote: no other change to user code. Each device runs the one-device program on its rows:
its values are one device's to the last bit (float64 inverse dynamics bitwise; the
partitioned program is compiled apart: ``tests/test_parallel.py``).

Several hosts: call ``jax.distributed.initialize()`` on every process first; ``batch_mesh()``
then spans every process's devices, and ``shard`` builds the global array from each
process's own rows (``jax.make_array_from_process_local_data``).
"""

from __future__ import annotations

import functools
import inspect
import os

import jax
import jax.numpy as jnp
import numpy as np
from jax.custom_derivatives import SymbolicZero
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"
#: ``spread_batch`` splits a batch only when each CPU device gets at least this many states
#: (smaller batches stay on one device: below it, splitting measured no faster; docs/batching.md).
MIN_STATES_PER_DEVICE = 256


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


def _pad(x, multiple):
    """Pad the leading axis to a multiple of ``multiple`` by repeating the last row."""
    extra = -np.shape(x)[0] % multiple
    if not extra:
        return x
    return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])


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
                placed.append(shard(jax.tree_util.tree_map(lambda x: _pad(x, n), a), mesh))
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


# ---- every core of one CPU ---------------------------------------------------------------


def usable_cores() -> int:
    """The cores this process may run on (``os.sched_getaffinity``; ``os.cpu_count`` where the
    platform has no affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


def use_cpu_cores(n: int | None = None) -> int:
    """Give JAX ``n`` CPU devices (default: one per usable core), so that jaxdyn's batched
    kernels spread large batches over every core (``spread_batch``). Call it once at start-up,
    before JAX's first computation: JAX fixes its device count when its CPU backend starts.

    Returns:
        the number of CPU devices JAX will have.
    Raises:
        RuntimeError: JAX has already started with another device count.
    """
    n = usable_cores() if n is None else int(n)
    if n < 1:
        raise ValueError(f"use_cpu_cores needs n >= 1, got {n}")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError as e:
        have = len(jax.devices("cpu"))
        if have == n:
            return n
        raise RuntimeError(
            f"jaxdyn.use_cpu_cores({n}): JAX has already started with {have} CPU device(s); "
            "call it right after `import jaxdyn`, before any JAX computation") from e
    return n


def spread_devices():
    """The CPU devices a batch is spread over, or None: only where the computation runs on the
    CPU in one process that has several CPU devices."""
    if jax.default_backend() != "cpu" or jax.process_count() > 1:
        return None
    devices = jax.local_devices(backend="cpu")
    return devices if len(devices) > 1 else None


def dense_tangent(primal, tangent):
    """A dense tangent for ``jax.jvp`` in place of a ``custom_jvp`` symbolic zero."""
    if not isinstance(tangent, SymbolicZero):
        return tangent
    if jnp.issubdtype(jnp.result_type(primal), jnp.inexact):
        return jnp.zeros_like(primal)
    return np.zeros(np.shape(primal), jax.dtypes.float0)


def spread_batch(fn):
    """Decorator for a kernel of ONE state, ``fn(model, *arrays)``: where JAX has several CPU
    devices (``use_cpu_cores``) and computes on the CPU, its ``jax.vmap`` over a batch of at
    least ``MIN_STATES_PER_DEVICE`` states per device splits the batch across the devices
    (``with_sharding_constraint`` on the batched inputs and outputs; a batch that does not
    divide is padded by repeating its last row, and cut back). Otherwise it is ``fn``.

    Each device runs ``fn``'s one-device program on its rows (values within the last bit of
    one device's: ``tests/test_parallel.py``). Derivatives are ``fn``'s own (``custom_jvp``:
    the tangents are ``jax.jvp`` of ``fn``, linear, so reverse mode transposes them). Put it
    under ``jax.jit``; keyword arguments are bound to ``fn``'s signature."""
    signature = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if spread_devices() is None:
            return fn(*args, **kwargs)
        bound = signature.bind(*args, **kwargs)
        bound.apply_defaults()
        return _spreading(fn)(*bound.args)

    return wrapper


@functools.cache
def _spreading(fn):
    """``fn`` with the custom rules of ``spread_batch``."""

    @jax.custom_batching.custom_vmap
    def one(*args):
        return fn(*args)

    @one.def_vmap
    def one_vmap(axis_size, in_batched, *args):
        axes = tuple(jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched)))
        devices = spread_devices()
        if devices is None or axis_size < MIN_STATES_PER_DEVICE * len(devices):
            out = jax.vmap(fn, in_axes=axes, axis_size=axis_size)(*args)
        else:
            sharding = batch_sharding(batch_mesh(devices))
            split = lambda x: jax.lax.with_sharding_constraint(_pad(x, len(devices)), sharding)
            args = tuple(jax.tree_util.tree_map(lambda x, b: split(x) if b else x, a, ab)
                         for a, ab in zip(args, in_batched))
            padded = axis_size + (-axis_size % len(devices))
            out = jax.vmap(fn, in_axes=axes, axis_size=padded)(*args)
            out = jax.tree_util.tree_map(
                lambda y: jax.lax.with_sharding_constraint(y, sharding)[:axis_size], out)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    @jax.custom_jvp
    def differentiable(*args):
        return one(*args)

    @functools.partial(differentiable.defjvp, symbolic_zeros=True)
    def differentiable_jvp(primals, tangents):
        dense = jax.tree_util.tree_map(dense_tangent, primals, tangents,
                                       is_leaf=lambda t: t is None)
        return one(*primals), jax.jvp(fn, primals, dense)[1]

    return differentiable
