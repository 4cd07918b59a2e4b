"""SO(3), SE(3) and 6D spatial algebra: the conventions every jaxdyn kernel uses.

Conventions (decided once, here):

* Spatial vectors are ordered ``[angular; linear]``: a twist is ``V = (w, v)``, a wrench is
  ``F = (m, f)``, as in Modern Robotics, Featherstone and MuJoCo. (Pinocchio orders
  ``[linear; angular]``; tests convert.)
* A rigid transform is a pair ``(R, p)`` named ``X_a_b``: the pose of frame ``b`` in frame
  ``a``. ``R`` (3, 3) maps ``b``-coordinates of a free vector to ``a``-coordinates and ``p``
  (3,) is ``b``'s origin in ``a``-coordinates, so a point maps as ``x_a = R @ x_b + p``.
  Composition: ``X_a_c = compose(X_a_b, X_b_c)``.
* A twist or wrench "in frame b" is expressed in ``b``'s coordinates and taken about ``b``'s
  origin (Featherstone's body coordinates).
* Quaternions are ``(w, x, y, z)``, unit norm, active rotation (MuJoCo's order).
* Spatial inertia of a body about a frame's origin, in that frame, is the 6x6 matrix
  ``[[I_c + m [c]x [c]x^T, m [c]x], [m [c]x^T, m 1]]`` with ``c`` the centre of mass.

Every function works on one item; ``jax.vmap`` adds batch axes. Functions that divide by an
angle stay finite, with finite derivatives, at zero angle.
"""

from __future__ import annotations

import jax.numpy as jnp

from .compute import products  # noqa: F401 (the choice in force)

# --------------------------------------------------------------------------------------------
# SO(3)

_NEXT = (1, 2, 0)
_PREV = (2, 0, 1)


# --------------------------------------------------------------------------------------------
# Small matrix products. XLA's CPU backend runs a batched dot of tiny matrices (3x3, 6x6) far
# slower than the same arithmetic written as k multiply-adds of columns, which it fuses into one
# loop over the batch (docs/design.md: a batch of 6x6 X^T I X, 230 ms -> 10 ms); on GPUs
# the dot is faster. Every kernel's per-body products go through these two functions.


# ``products()`` is the choice in force: the traced kernel's model's ``compute`` option
# (``jaxdyn.compute``: columns on the CPU, dots on GPUs by default).


def matvec(A, x):
    """``A @ x`` over the last axes: A (..., n, k), x (..., k) -> (..., n)."""
    if products() == "dot":
        return jnp.einsum("...ij,...j->...i", A, x)
    out = A[..., :, 0] * x[..., None, 0]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k] * x[..., None, k]
    return out


def matmul(A, B):
    """``A @ B`` over the last two axes: A (..., n, k), B (..., k, m) -> (..., n, m)."""
    if products() == "dot":
        return jnp.matmul(A, B)
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for k in range(1, A.shape[-1]):
        out = out + A[..., :, k, None] * B[..., None, k, :]
    return out


def transpose(A):
    """``A^T`` over the last two axes."""
    return jnp.swapaxes(A, -1, -2)


def cross(a, b):
    """``a x b`` of 3-vectors (last axis). Written with two index permutations: fewer XLA
    operations than ``jnp.cross`` (compile time is dominated by operation count)."""
    return a[..., _NEXT] * b[..., _PREV] - a[..., _PREV] * b[..., _NEXT]


def skew(w):
    """The matrix ``[w]x`` (3, 3) with ``[w]x @ u == cross(w, u)``."""
    wx, wy, wz = w[0], w[1], w[2]
    zero = jnp.zeros_like(wx)
    return jnp.stack(
        [
            jnp.stack([zero, -wz, wy]),
            jnp.stack([wz, zero, -wx]),
            jnp.stack([-wy, wx, zero]),
        ]
    )


def rotation_about_axis(axis, angle):
    """Rotation matrix (3, 3) of ``angle`` about the unit ``axis`` (3,) (Rodrigues)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    K = skew(axis)
    return jnp.eye(3, dtype=K.dtype) + s * K + (1.0 - c) * matmul(K, K)


# --------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z)


def quat_multiply(a, b):
    """Hamilton product ``a * b`` of two quaternions (4,)."""
    aw, av = a[0], a[1:]
    bw, bv = b[0], b[1:]
    w = aw * bw - jnp.dot(av, bv)
    v = aw * bv + bw * av + cross(av, bv)
    return jnp.concatenate([w[None], v])


def quat_to_matrix(quat):
    """Rotation matrix (3, 3) of a quaternion (4,); the quaternion is normalised first."""
    quat = quat / jnp.linalg.norm(quat)
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
        ]
    )


def matrix_to_quat(R):
    """Quaternion (4,) (w >= 0) of a rotation matrix (3, 3). NumPy-friendly, for loaders."""
    import numpy as np

    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0] * 4
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    q = np.asarray(q)
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def _sinc_half(theta_sq):
    """``sin(t/2)/t`` as a function of ``t**2``, finite with finite derivatives at ``t = 0``."""
    small = theta_sq < 1e-8
    safe = jnp.where(small, 1.0, theta_sq)
    t = jnp.sqrt(safe)
    exact = jnp.sin(0.5 * t) / t
    taylor = 0.5 - theta_sq / 48.0
    return jnp.where(small, taylor, exact)


def quat_exp(rotvec):
    """Unit quaternion (4,) of the rotation vector ``rotvec`` (3,) (angle * axis)."""
    theta_sq = jnp.dot(rotvec, rotvec)
    small = theta_sq < 1e-8
    t = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    w = jnp.where(small, 1.0 - theta_sq / 8.0, jnp.cos(0.5 * t))
    return jnp.concatenate([w[None], _sinc_half(theta_sq) * rotvec])


def inverse3(A):
    """Inverse of 3x3 matrices A (..., 3, 3) by cofactors: with columns a0, a1, a2, the rows
    of ``A^-1`` are ``a1 x a2, a2 x a0, a0 x a1`` over ``det A = a0 . (a1 x a2)``.

    A handful of fused vector operations and no LAPACK call (ABA's pivots; see
    ``spd_solve``)."""
    a0, a1, a2 = A[..., :, 0], A[..., :, 1], A[..., :, 2]
    rows = jnp.stack([cross(a1, a2), cross(a2, a0), cross(a0, a1)], axis=-2)
    det = jnp.sum(a0 * rows[..., 0, :], axis=-1)
    return rows / det[..., None, None]


def spd_solve(A, b):
    """``A^-1 b`` for symmetric positive-definite A (..., n, n), n = 3 or 6, and b (..., n).

    n = 6 by the Schur complement of the lower-right block: with ``A = [[P, Q], [Q^T, R]]``,
    ``S = P - Q R^-1 Q^T``, ``x1 = S^-1 (b1 - Q R^-1 b2)``, ``x2 = R^-1 (b2 - Q^T x1)`` (for
    one rigid body's spatial inertia, R is ``m 1`` and S its rotational inertia about the
    centre of mass). The 3x3 inverses are ``inverse3``.

    ABA's 6x6 free-joint pivot uses it: LAPACK custom calls there hung XLA's CPU runtime on
    several forced host devices (docs/design.md). Its error stays within a few ulps times
    the condition number, as LU's (tests/test_spatial.py), in a few fused vector operations.
    """
    n = A.shape[-1]
    if A.shape[-2:] == (3, 3) and b.shape[-1] == 3:
        return matvec(inverse3(A), b)
    if A.shape[-2:] != (6, 6) or b.shape[-1] != 6:
        raise ValueError(f"spd_solve: expected A (..., 3, 3) or (..., 6, 6) and b (..., n), "
                         f"got A {A.shape} and b {b.shape} (n = {n})")
    P, Q, R = A[..., :3, :3], A[..., :3, 3:], A[..., 3:, 3:]
    b1, b2 = b[..., :3], b[..., 3:]
    R_inv = inverse3(R)
    Q_R_inv = matmul(Q, R_inv)
    S = P - matmul(Q_R_inv, transpose(Q))
    x1 = matvec(inverse3(S), b1 - matvec(Q_R_inv, b2))
    x2 = matvec(R_inv, b2 - matvec(transpose(Q), x1))
    return jnp.concatenate([x1, x2], axis=-1)


def quat_conjugate(quat):
    """Inverse rotation of a unit quaternion (4,)."""
    return quat * jnp.asarray([1.0, -1.0, -1.0, -1.0], quat.dtype)


def quat_log(quat):
    """Rotation vector (3,) (angle * axis, angle in [0, pi]) of a unit quaternion (4,): the
    inverse of ``quat_exp`` (``quat`` and ``-quat`` give the same vector). Finite with finite
    derivatives at the identity."""
    quat = jnp.where(quat[0] < 0, -quat, quat)
    w, xyz = quat[0], quat[1:]
    n_sq = jnp.dot(xyz, xyz)
    small = n_sq < 1e-12
    n = jnp.sqrt(jnp.where(small, 1.0, n_sq))
    # 2 atan2(n, w) / n, and its Taylor series 2/w (1 - n^2 / (3 w^2)) near the identity
    factor = jnp.where(small, 2.0 / w * (1.0 - n_sq / (3.0 * w * w)),
                       2.0 * jnp.arctan2(n, w) / n)
    return factor * xyz


def quat_integrate(quat, omega_local, dt):
    """Rotate ``quat`` by the body-frame angular velocity ``omega_local`` (3,) over ``dt``.

    Exact for constant ``omega_local``: ``quat * exp(omega_local * dt)``, renormalised.
    """
    out = quat_multiply(quat, quat_exp(omega_local * dt))
    return out / jnp.linalg.norm(out)


# --------------------------------------------------------------------------------------------
# SE(3) as (R, p)


def compose(X_a_b, X_b_c):
    """``X_a_c`` from ``X_a_b`` and ``X_b_c`` (each a pair (R (3, 3), p (3,)))."""
    R_ab, p_ab = X_a_b
    R_bc, p_bc = X_b_c
    return matmul(R_ab, R_bc), matvec(R_ab, p_bc) + p_ab


def inverse_transform(X_a_b):
    """``X_b_a`` of a transform ``X_a_b`` (a pair (R (3, 3), p (3,)))."""
    R, p = X_a_b
    Rt = transpose(R)
    return Rt, -matvec(Rt, p)


# --------------------------------------------------------------------------------------------
# Spatial (6D) vectors, [angular; linear]


def motion_to_child(X_parent_child, m_parent):
    """A twist/motion (6,) in the parent frame re-expressed in the child frame."""
    R, p = X_parent_child
    w, v = m_parent[:3], m_parent[3:]
    return jnp.concatenate([matvec(R.T, w), matvec(R.T, v + cross(w, p))])


def motion_to_parent(X_parent_child, m_child):
    """A twist/motion (6,) in the child frame re-expressed in the parent frame."""
    R, p = X_parent_child
    w = matvec(R, m_child[:3])
    v = matvec(R, m_child[3:])
    return jnp.concatenate([w, v + cross(p, w)])


def force_to_parent(X_parent_child, f_child):
    """A wrench (6,) in the child frame re-expressed in the parent frame."""
    R, p = X_parent_child
    f = matvec(R, f_child[3:])
    n = matvec(R, f_child[:3]) + cross(p, f)
    return jnp.concatenate([n, f])


def motion_transform_matrix(X_parent_child):
    """The 6x6 matrix of ``motion_to_child``: parent coordinates to child coordinates."""
    R, p = X_parent_child
    Rt = R.T
    zero = jnp.zeros_like(R)
    return jnp.block([[Rt, zero], [-matmul(Rt, skew(p)), Rt]])


def cross_motion(v, m):
    """``v x m`` (6,) of two motion vectors: the derivative of ``m`` moving with twist ``v``."""
    w, vl = v[:3], v[3:]
    mw, mv = m[:3], m[3:]
    return jnp.concatenate([cross(w, mw), cross(w, mv) + cross(vl, mw)])


def cross_force(v, f):
    """``v x* f`` (6,) of a motion vector ``v`` and a wrench ``f``."""
    w, vl = v[:3], v[3:]
    n, fl = f[:3], f[3:]
    return jnp.concatenate([cross(w, n) + cross(vl, fl), cross(w, fl)])


def spatial_inertia(mass, com, inertia_com):
    """Spatial inertia (6, 6) about the frame origin from mass (), centre of mass (3,) and
    rotational inertia about the centre of mass (3, 3), all in the same frame."""
    C = skew(com)
    top_left = inertia_com + mass * matmul(C, C.T)
    eye = jnp.eye(3, dtype=C.dtype)
    return jnp.block([[top_left, mass * C], [mass * C.T, mass * eye]])


def inertia_to_parent(X_parent_child, I_child):
    """Spatial inertia (6, 6) in the child frame re-expressed in the parent frame:
    ``X^T I X`` with ``X = motion_transform_matrix(X_parent_child)``."""
    X = motion_transform_matrix(X_parent_child)
    return matmul(matmul(X.T, I_child), X)
