"""Spatial algebra on scalars: the arithmetic of the batched kernels (``jaxdyn.kernels``).

Every quantity of ONE configuration is a tuple of scalar arrays, so that under ``jax.vmap``
each operation is elementwise on a (B,) vector of the batch (structure of arrays): no minor
axes of 3 or 6 for the CPU to vectorise badly, no small matrix products for XLA to lower as
batched dots. (docs/kernels.md has the measurements.)

Types (all tuples of arrays of one shape, the per-configuration "scalar"):

* ``V3``: 3-vector ``(x, y, z)``.
* ``M3``: 3x3 matrix, row-major 9-tuple.
* ``S3``: symmetric 3x3 matrix ``(xx, yy, zz, xy, xz, yz)``.
* motion / force vector: ``(V3 angular, V3 linear)`` ([angular; linear], as ``jaxdyn.spatial``).
* rigid-body inertia about the frame origin: ``(m, h, I)`` with ``h = m c`` (V3) and ``I``
  (S3) the rotational inertia about the origin.
* articulated (or any symmetric spatial) inertia: ``(A, B, C)``, the 6x6 matrix
  ``[[A, B], [B^T, C]]`` with ``A``, ``C`` (S3) and ``B`` (M3): 21 scalars.
* a transform ``(R, p)``: ``X_parent_child``, ``R`` (M3) child-to-parent rotation, ``p`` (V3)
  the child origin in parent coordinates (``jaxdyn.spatial``'s convention).
"""

from __future__ import annotations

import jax.numpy as jnp

# ---- 3-vectors -----------------------------------------------------------------------------


def add(a, b):
    return tuple(x + y for x, y in zip(a, b))


def sub(a, b):
    return tuple(x - y for x, y in zip(a, b))


def scale(s, a):
    return tuple(s * x for x in a)


def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def computed_once(tree, one):
    """``tree``'s arrays divided by ``one``, a runtime array equal to 1 (exact: ``x / 1 == x``).

    XLA duplicates cheap elementwise producers into every fusion that consumes them; on the
    CPU each output scalar of a scan step becomes its own loop fusion, so a product shared by
    21 outputs is computed 21 times. A division counts as expensive, so XLA computes it once
    and its consumers read the result: with it in its three passes the chain ABA
    (``kernels.chain.aba``) runs 1.2-1.3x faster for Talos on the CPU
    (docs/notes/cpu-speed.md). ``one`` must not be a constant, or XLA folds the division
    away."""
    return tuple(computed_once(x, one) for x in tree) if isinstance(tree, tuple) else tree / one


def tree_add(a, b):
    """Elementwise sum of two equal nested tuples."""
    if isinstance(a, tuple):
        return tuple(tree_add(x, y) for x, y in zip(a, b))
    return a + b


# ---- 3x3 matrices --------------------------------------------------------------------------


def mv(R, x):
    """``R @ x``."""
    return (R[0] * x[0] + R[1] * x[1] + R[2] * x[2],
            R[3] * x[0] + R[4] * x[1] + R[5] * x[2],
            R[6] * x[0] + R[7] * x[1] + R[8] * x[2])


def mtv(R, x):
    """``R^T @ x``."""
    return (R[0] * x[0] + R[3] * x[1] + R[6] * x[2],
            R[1] * x[0] + R[4] * x[1] + R[7] * x[2],
            R[2] * x[0] + R[5] * x[1] + R[8] * x[2])


def mm(A, B):
    """``A @ B`` of two M3."""
    return tuple(A[3 * i] * B[j] + A[3 * i + 1] * B[3 + j] + A[3 * i + 2] * B[6 + j]
                 for i in range(3) for j in range(3))


def mmt(A, B):
    """``A @ B^T`` of two M3."""
    return tuple(A[3 * i] * B[3 * j] + A[3 * i + 1] * B[3 * j + 1] + A[3 * i + 2] * B[3 * j + 2]
                 for i in range(3) for j in range(3))


def transpose(A):
    return (A[0], A[3], A[6], A[1], A[4], A[7], A[2], A[5], A[8])


def skew(p):
    """``[p]x`` as an M3."""
    z = jnp.zeros_like(p[0])
    return (z, -p[2], p[1], p[2], z, -p[0], -p[1], p[0], z)


def from_array(a):
    """A (..., k) array to the k-tuple of its (...)-shaped entries (a V3 for k = 3)."""
    return tuple(a[..., i] for i in range(a.shape[-1]))


def from_matrix(a):
    """A (..., 3, 3) array to the M3 of its (...)-shaped entries."""
    return tuple(a[..., i, j] for i in range(3) for j in range(3))


# ---- symmetric 3x3 -------------------------------------------------------------------------

_SYM = ((0, 3, 4), (3, 1, 5), (4, 5, 2))  # S3 slot of entry (i, j)
_UPPER = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def sym_full(S):
    """An S3 as an M3."""
    return tuple(S[_SYM[i][j]] for i in range(3) for j in range(3))


def sym_of(M):
    """The S3 of a (symmetric) M3's upper triangle."""
    return tuple(M[3 * i + j] for i, j in _UPPER)


def smv(S, x):
    """``S @ x`` for an S3."""
    return (S[0] * x[0] + S[3] * x[1] + S[4] * x[2],
            S[3] * x[0] + S[1] * x[1] + S[5] * x[2],
            S[4] * x[0] + S[5] * x[1] + S[2] * x[2])


def rotate_sym(R, S):
    """``R S R^T`` (S3) of an S3."""
    RS = mm(R, sym_full(S))
    return tuple(RS[3 * i] * R[3 * j] + RS[3 * i + 1] * R[3 * j + 1] + RS[3 * i + 2] * R[3 * j + 2]
                 for i, j in _UPPER)


def outer_sym(a, s):
    """``s a a^T`` as an S3."""
    return tuple(s * a[i] * a[j] for i, j in _UPPER)


def outer(a, b, s):
    """``s a b^T`` (M3)."""
    return tuple(s * a[i] * b[j] for i in range(3) for j in range(3))


# ---- spatial vectors (motion, force) -------------------------------------------------------


def motion_to_child(X, m):
    """Motion vector from the parent's frame to the child's: ``(R^T w, R^T (v - p x w))``."""
    R, p = X
    w, v = m
    return mtv(R, w), mtv(R, sub(v, cross(p, w)))


def motion_to_parent(X, m):
    """Motion vector from the child's frame to the parent's: ``(R w, R v + p x R w)``."""
    R, p = X
    w = mv(R, m[0])
    return w, add(mv(R, m[1]), cross(p, w))


def force_to_parent(X, f):
    """Force vector from the child's frame to the parent's: ``(R n + p x R f, R f)``."""
    R, p = X
    fp = mv(R, f[1])
    return add(mv(R, f[0]), cross(p, fp)), fp


def cross_motion(v, m):
    """``v x m`` (motion cross product)."""
    return cross(v[0], m[0]), add(cross(v[0], m[1]), cross(v[1], m[0]))


def cross_force(v, f):
    """``v x* f`` (force cross product)."""
    return add(cross(v[0], f[0]), cross(v[1], f[1])), cross(v[0], f[1])


def spatial_add(a, b):
    return add(a[0], b[0]), add(a[1], b[1])


def spatial_dot(a, b):
    return dot(a[0], b[0]) + dot(a[1], b[1])


# ---- rigid-body inertia (m, h, I) about the frame origin -----------------------------------


def body_inertia(mass, com, inertia_com):
    """``(m, h, I_o)`` from the mass, centre of mass (V3) and inertia about it (M3). The
    off-diagonal entries are averaged with their mirror, so derivatives with respect to the
    matrix are symmetric."""
    h = scale(mass, com)
    cc = dot(com, com)
    I = tuple(0.5 * (inertia_com[3 * i + j] + inertia_com[3 * j + i])
              + mass * ((cc if i == j else 0.0) - com[i] * com[j]) for i, j in _UPPER)
    return mass, h, I


def inertia_times(I, m):
    """Momentum of motion ``m`` under inertia ``(m, h, I)``: ``(I w + h x v, m v - h x w)``."""
    mass, h, Io = I
    w, v = m
    return add(smv(Io, w), cross(h, v)), sub(scale(mass, v), cross(h, w))


def inertia_to_parent(X, I):
    """A rigid-body inertia from the child's frame to the parent's (about its origin)."""
    R, p = X
    mass, h, Io = I
    hr = mv(R, h)
    Ir = rotate_sym(R, Io)
    d = mass * dot(p, p) + 2 * dot(p, hr)
    shift = tuple((d if i == j else 0.0) - mass * p[i] * p[j] - p[i] * hr[j] - hr[i] * p[j]
                  for i, j in _UPPER)
    return mass, add(hr, scale(mass, p)), add(Ir, shift)


# ---- symmetric spatial (articulated) inertia (A, B, C) -------------------------------------


def articulated(I):
    """A rigid-body inertia as a symmetric spatial matrix ``[[I_o, [h]x], [[h]x^T, m 1]]``."""
    mass, h, Io = I
    z = jnp.zeros_like(mass)
    return Io, skew(h), (mass, mass, mass, z, z, z)


def articulated_times(IA, m):
    """``IA @ m`` for a symmetric spatial matrix."""
    A, B, C = IA
    return add(smv(A, m[0]), mv(B, m[1])), add(mtv(B, m[0]), smv(C, m[1]))


def articulated_minus_outer(IA, U, s):
    """``IA - s U U^T`` for a spatial vector ``U``."""
    A, B, C = IA
    u1, u2 = U
    return (sub(A, outer_sym(u1, s)), sub(B, outer(u1, u2, s)), sub(C, outer_sym(u2, s)))


def _cross_columns(p, M):
    """``[p]x M`` (M3): ``p`` crossed with each column of ``M``."""
    cols = [cross(p, (M[j], M[3 + j], M[6 + j])) for j in range(3)]
    return tuple(cols[j][i] for i in range(3) for j in range(3))


def articulated_to_parent(X, IA, one=None):
    """``X^T IA X``: a symmetric spatial inertia from the child's frame to the parent's.

    Rotate the blocks (``R A R^T`` ...), then shift by ``P = [p]x``:
    ``A + P B^T + B P^T - P C P``, ``B + P C``, ``C`` (the products with ``P`` as cross
    products: no multiplications by its zeros). Given ``one`` (``computed_once``), the
    rotated blocks are computed once for all 21 outputs.
    """
    R, p = X
    A, B, C = IA
    A, B, C = rotate_sym(R, A), mmt(mm(R, B), R), rotate_sym(R, C)
    if one is not None:
        A, B, C = computed_once((A, B, C), one)
    PC = _cross_columns(p, sym_full(C))
    PBt = _cross_columns(p, transpose(B))
    # P C P = -(P (P C)^T)^T, and P C P is symmetric: -P (P C)^T.
    PCP = tuple(-x for x in _cross_columns(p, transpose(PC)))
    A = tuple(A[k] + PBt[3 * i + j] + PBt[3 * j + i] - PCP[3 * i + j]
              for k, (i, j) in enumerate(_UPPER))
    return A, add(B, PC), C


def articulated_rows(IA):
    """A symmetric spatial matrix as 6 rows of 6 scalars."""
    A, B, C = IA
    Af, Bt, Cf = sym_full(A), transpose(B), sym_full(C)
    return ([list(Af[3 * i:3 * i + 3] + B[3 * i:3 * i + 3]) for i in range(3)]
            + [list(Bt[3 * i:3 * i + 3] + Cf[3 * i:3 * i + 3]) for i in range(3)])


def articulated_to_array(IA):
    """A symmetric spatial matrix as a (..., 6, 6) array."""
    return jnp.stack([jnp.stack(row, axis=-1) for row in articulated_rows(IA)], axis=-2)


def cholesky_solve(A, b):
    """``A^-1 b`` for a symmetric positive-definite n x n ``A`` given as rows of scalars
    (lists), by an unrolled Cholesky factorisation: a few dozen scalar operations, no LAPACK
    call and no small batched matrices (a free root's 6x6 ABA pivot)."""
    n = len(b)
    L = [[None] * n for _ in range(n)]
    for i in range(n):
        for j in range(i + 1):
            s = A[i][j] - sum(L[i][k] * L[j][k] for k in range(j))
            L[i][j] = jnp.sqrt(s) if i == j else s / L[j][j]
    y = []
    for i in range(n):
        y.append((b[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * n
    for i in reversed(range(n)):
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, n))) / L[i][i]
    return x
