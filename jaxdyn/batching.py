"""Batches larger than memory: evaluate a kernel chunk by chunk, compiling once.

Two tools, for the two ways a batch can be too large:

* ``chunked(fn, chunk_size)``: the *inputs* do not fit on the device. Arrays stay on the
  host (NumPy); each chunk is copied to the device, evaluated by one compiled ``vmap(fn)``
  and copied back while the next chunk is already queued. The last chunk is padded to
  ``chunk_size`` (by repeating its last row), so every chunk has the same shape and nothing
  recompiles.
* ``map_batched(fn, *args, batch_size)``: the inputs fit but the *intermediates* of a plain
  ``vmap`` do not (e.g. a Jacobian per state). ``jax.lax.map`` with ``batch_size``: a
  ``lax.scan`` over chunks, ``vmap`` inside each, usable inside ``jit`` and ``grad``.

Both map over the leading axis of every array argument; pass shared arguments (the model)
through ``functools.partial`` or a closure::

    tau = jaxdyn.chunked(lambda q, qd, qdd: jaxdyn.inverse_dynamics(model, q, qd, qdd),
                         chunk_size=65536)(Q, QD, QDD)          # NumPy in, NumPy out
"""

from __future__ import annotations

import functools

import jax
import numpy as np

__all__ = ["chunked", "map_batched"]


def chunked(fn, chunk_size: int):
    """``vmap(fn)`` over the leading axis of its arguments, ``chunk_size`` rows at a time.

    Args:
        fn: a function of single (unbatched) arrays, returning a pytree of arrays.
        chunk_size: rows per device call (>= 1).
    Returns:
        a function of batched host arrays (NumPy or anything ``np.asarray`` takes), all with the
        same leading size N, returning ``fn``'s pytree with NumPy leaves of leading size N.
        It compiles once per ``chunk_size`` (and input dtypes), whatever N is.
    """
    if int(chunk_size) < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    chunk_size = int(chunk_size)
    batched = jax.jit(jax.vmap(fn))

    @functools.wraps(fn)
    def run(*arrays):
        arrays = [np.asarray(a) for a in arrays]
        sizes = {a.shape[0] if a.ndim else None for a in arrays}
        if len(sizes) != 1 or None in sizes:
            raise ValueError("chunked: every argument needs the same leading (batch) axis, "
                             f"got shapes {[a.shape for a in arrays]}")
        (n,) = sizes
        if n == 0:
            raise ValueError("chunked: the batch is empty")
        pending, results = None, []
        for start in range(0, n, chunk_size):
            stop = min(start + chunk_size, n)
            chunk = [_pad_rows(a[start:stop], chunk_size) for a in arrays]
            out = batched(*chunk)  # dispatched asynchronously
            if pending is not None:
                results.append(_to_host(*pending))
            pending = (out, stop - start)
        results.append(_to_host(*pending))
        return jax.tree_util.tree_map(lambda *parts: np.concatenate(parts), *results)

    return run


def _pad_rows(a: np.ndarray, size: int) -> np.ndarray:
    if len(a) == size:
        return a
    return np.concatenate([a, np.repeat(a[-1:], size - len(a), axis=0)])


def _to_host(out, rows: int):
    return jax.tree_util.tree_map(lambda x: np.asarray(x)[:rows], out)


def map_batched(fn, *args, batch_size: int):
    """``fn`` mapped over the leading axis of ``args`` with at most ``batch_size`` states in
    flight: ``jax.lax.map(..., batch_size=batch_size)``. Traceable (``jit``, ``grad``)."""
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    return jax.lax.map(lambda xs: fn(*xs), args, batch_size=int(batch_size))
