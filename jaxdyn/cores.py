"""Every core of one CPU: JAX CPU devices, one per core, and the public kernels' batches split
over them.

One XLA CPU device runs a vmapped kernel mostly on one core. ``use_cpu_cores()`` at start-up
(before JAX's first computation: JAX fixes its device count when it starts) gives JAX one CPU
device per usable core, and from then on the public kernels decorated with ``spread_batch``
split a ``jax.vmap`` batch of at least ``MIN_STATES_PER_DEVICE`` states per device across
them, inside whatever ``jit`` the user wrote: no other change to user code. Each device runs
the one-device program on its rows: its values are one device's to the last bit (float64
inverse dynamics bitwise; the partitioned program is compiled apart:
``tests/test_parallel.py``). docs/batching.md has the measurements and the caveats.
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

#: The mesh axis of a batch split over devices (``jaxdyn.parallel`` uses the same).
AXIS = "batch"
#: ``spread_batch`` splits a batch only when each CPU device gets at least this many states
#: (smaller batches stay on one device; docs/batching.md).
MIN_STATES_PER_DEVICE = 256


def pad_rows(x, multiple):
    """Pad the leading axis to a multiple of ``multiple`` by repeating the last row."""
    extra = -np.shape(x)[0] % multiple
    if not extra:
        return x
    return jnp.concatenate([x, jnp.repeat(x[-1:], extra, axis=0)])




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
            sharding = NamedSharding(Mesh(np.asarray(devices), (AXIS,)), P(AXIS))
            split = lambda x: jax.lax.with_sharding_constraint(pad_rows(x, len(devices)),
                                                               sharding)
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
