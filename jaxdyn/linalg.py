"""Small dense symmetric positive-definite solves: Cholesky factor and solve in plain JAX, and
``spd_solve``, which picks them or LAPACK.

``jax.scipy.linalg.cho_factor``/``cho_solve`` lower to LAPACK custom calls on the CPU
(``lapack_spotrf_ffi``, ``lapack_strsm_ffi``), whose batched form splits the batch over
XLA's intra-op thread pool and blocks until it is done (``jax::ParallelBatchMap``, jaxlib
0.10.2). When every CPU device runs such a call at once (a batch spread over the cores:
``jaxdyn.use_cpu_cores``), every pool thread waits and the process hangs
(reproduced on a 2-core machine with two devices: docs/notes/cpu-speed.md). ``cholesky`` and
``cho_solve`` write the same algorithms as elementwise loops over the matrix's columns, so
XLA compiles them like the rest of a kernel, on any backend and any number of devices. On one
device LAPACK is faster (this 2-core Xeon, float32, B = 4096, 3n right-hand sides: n = 7
1.5 against 3.1 µs per solve, n = 38 53 against 78 µs), so ``spd_solve`` takes LAPACK
unless the batch may be spread over several CPU devices (``jaxdyn.cores.spread_devices``).

All take one matrix (batch with ``jax.vmap``); a matrix that is not positive definite gives
NaN, as LAPACK's factor does in JAX.

``ltl_factor`` and ``ltl_solve`` are Featherstone's LTL^T factorisation (RBDA 6.5) of a matrix
with a tree's sparsity, unrolled over its entries: with ``parents[k] < k`` each index's parent
(-1 at a root), ``A = L^T L`` has ``L``'s row ``k`` nonzero only on ``k`` and its ancestors, so
the factorisation and both triangular solves walk the tree and its structural zeros stay
zeros (no fill-in): ``sum(depth^2) / 2`` products instead of ``n^3 / 6``. A mass matrix in dof
order (``jaxdyn.tree.dof_parents``) is such a matrix; a dense one is a chain
(``parents = (-1, 0, 1, ...)``). Pinocchio's ``cholesky::decompose`` uses the same sparsity
(as ``U D U^T``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl

from . import cores


def cholesky(A):
    """Lower-triangular ``L`` with ``L L^T = A``: A (n, n) symmetric positive definite (only
    its lower triangle is read). Cholesky-Crout, one column per loop step."""
    n = A.shape[-1]
    rows = jnp.arange(n)

    def column(k, L):
        # Columns < k of L are final, the others still zero, so row k of L holds exactly the
        # l_kj (j < k) the new column needs.
        l_k = L[k]
        d = jnp.sqrt(A[k, k] - jnp.sum(l_k * l_k))
        c = (A[:, k] - jnp.sum(L * l_k, axis=-1)) / d
        return L.at[:, k].set(jnp.where(rows > k, c, jnp.where(rows == k, d, 0.0)))

    return jax.lax.fori_loop(0, n, column, jnp.zeros_like(A))


def cho_solve(L, b):
    """``x`` with ``L L^T x = b``: L (n, n) from ``cholesky``, b (n,) or (n, m)."""
    vector = b.ndim == 1
    B = b[:, None] if vector else b
    n = L.shape[-1]
    dtype = jnp.result_type(L, B)
    L, B = L.astype(dtype), B.astype(dtype)

    def forward(k, y):  # L y = b; y's rows >= k are still zero
        return y.at[k].set((B[k] - jnp.sum(L[k][:, None] * y, axis=0)) / L[k, k])

    def backward(i, x):  # L^T x = y; x's rows <= k are still zero
        k = n - 1 - i
        return x.at[k].set((y[k] - jnp.sum(L[:, k][:, None] * x, axis=0)) / L[k, k])

    if B.shape[1] > n:  # more right-hand sides than rows: A^-1 once, then one product
        return cho_solve(L, jnp.eye(n, dtype=dtype)) @ B
    y = jax.lax.fori_loop(0, n, forward, jnp.zeros_like(B))
    x = jax.lax.fori_loop(0, n, backward, jnp.zeros_like(B))
    return x[:, 0] if vector else x


def spd_factor(A):
    """A factor of A (n, n) symmetric positive definite, for ``factor_solve``: LAPACK's, or
    ``cholesky`` where the computation may run on several CPU devices (as ``spd_solve``)."""
    if cores.spread_devices() is None:
        return jsl.cho_factor(A)
    return cholesky(A)


def factor_solve(F, b):
    """``A^-1 b`` from ``F = spd_factor(A)``, b (n,) or (n, m)."""
    return jsl.cho_solve(F, b) if isinstance(F, tuple) else cho_solve(F, b)


def spd_solve(A, b):
    """``A^-1 b`` for A (n, n) symmetric positive definite, b (n,) or (n, m): by LAPACK
    (``jax.scipy.linalg.cho_solve``), or by ``cholesky``/``cho_solve`` where the computation
    may run on several CPU devices at once (module notes)."""
    return factor_solve(spd_factor(A), b)


def tree_ancestors(parents, k):
    """The indices above ``k`` in the tree ``parents``, nearest first."""
    out, i = [], parents[k]
    while i >= 0:
        out.append(i)
        i = parents[i]
    return out


def chain(n: int) -> tuple[int, ...]:
    """The tree of a dense n x n matrix for ``ltl_factor``: each index the parent of the next."""
    return tuple(range(-1, n - 1))


def ltl_factor(parents, entry):
    """``L`` as a dict ``(k, i) -> entry`` (``i`` ``k`` or one of its ancestors) with
    ``A = L^T L`` (module notes); ``entry(i, j)``: A's entries for ``j`` ``i`` or an ancestor
    (scalars, or arrays of one shape)."""
    n = len(parents)
    L = {}
    for k in range(n):
        L[k, k] = entry(k, k)
        for i in tree_ancestors(parents, k):
            L[k, i] = entry(k, i)
    for k in reversed(range(n)):
        L[k, k] = jnp.sqrt(L[k, k])
        above = tree_ancestors(parents, k)
        for i in above:
            L[k, i] = L[k, i] / L[k, k]
        for a, i in enumerate(above):
            for j in above[a:]:
                L[i, j] = L[i, j] - L[k, i] * L[k, j]
    return L


def ltl_transpose_solve(parents, L, b):
    """``y`` with ``L^T y = b`` (leaves first); ``b``: a list of n rows (scalars or arrays)."""
    y = list(b)
    for i in reversed(range(len(parents))):
        y[i] = y[i] / L[i, i]
        for j in tree_ancestors(parents, i):
            y[j] = y[j] - L[i, j] * y[i]
    return y


def ltl_lower_solve(parents, L, y):
    """``x`` with ``L x = y`` (roots first); ``y``: a list of n rows."""
    x = [None] * len(parents)
    for i in range(len(parents)):
        s = y[i]
        for j in tree_ancestors(parents, i):
            s = s - L[i, j] * x[j]
        x[i] = s / L[i, i]
    return x


def ltl_solve(parents, A, b):
    """``A^-1 b`` by ``A = L^T L``: ``A`` as ``ltl_factor``'s ``entry``, ``b`` a list of n
    rows; returns the list of the rows of the solution."""
    L = ltl_factor(parents, A)
    return ltl_lower_solve(parents, L, ltl_transpose_solve(parents, L, b))


class TreeFactor:
    """``A = L^T L`` of an (n, n) array ``A`` with the sparsity of ``parents`` (module notes),
    for solves with array right-hand sides of n rows, inside one traced function."""

    def __init__(self, A, parents):
        self.parents = tuple(parents)
        self.L = ltl_factor(self.parents, lambda i, j: A[i, j])

    def half(self, B):
        """``L^-T B`` (n, ...): ``A^-1 = L^-1 L^-T``, so ``B^T A^-1 B = half(B)^T half(B)``."""
        return jnp.stack(ltl_transpose_solve(self.parents, self.L, list(B)))

    def finish(self, Y):
        """``L^-1 Y`` (n, ...): ``A^-1 B = finish(half(B))``."""
        return jnp.stack(ltl_lower_solve(self.parents, self.L, list(Y)))

    def solve(self, B):
        """``A^-1 B`` (n, ...)."""
        return self.finish(self.half(B))
