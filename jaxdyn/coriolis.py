"""The Coriolis matrix ``C(q, qd)`` (nv, nv) and the time derivative of the mass matrix,
in O(nv^2) per configuration after O(nbodies) kinematics, without forming Christoffel
symbols.

With every quantity in one fixed frame (world-aligned, at body 0's origin, as the CRBA),
``s_k`` the axis of dof ``k`` and ``I_i``, ``v_i`` body ``i``'s spatial inertia and twist:

    M = sum_i J_i^T I_i J_i,  C = sum_i J_i^T (I_i Jdot_i + B_i J_i),
    B_i = 1/2 (v_i x* I_i - I_i v_i x + (I_i v_i) xbar*),

where ``(f xbar*) v = v x* f`` (Echeandia & Wensing, "Numerical methods to compute the
Coriolis matrix and Christoffel symbols for rigid-body systems", JCND 2021). In this frame
column ``k`` of every ``J_i`` that dof ``k`` moves is ``s_k`` and of ``Jdot_i`` it is
``sdot_k = v_b(k) x s_k``, so, with ``IC``, ``BC`` the subtree sums of ``I`` and ``B``:

    C[j, k] = s_j . (IC_b(k) sdot_k + BC_b(k) s_k)   if b(j) is b(k) or an ancestor,
    C[j, k] = s_j . (IC_b(j) sdot_k + BC_b(j) s_k)   if b(k) is a strict ancestor of b(j),

and 0 otherwise. This ``C`` satisfies ``C qd = c(q, qd)`` and makes ``Mdot - 2 C``
skew-symmetric; ``Mdot = C + C^T``. For 1-dof joints it is the Christoffel ``C`` (tests
check both).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import compute, spatial, tree
from .checks import check_state
from .dynamics import body_inertias
from .joints import free_joints, motion_subspaces
from .kinematics import (
    body_twists,
    dof_columns,
    joint_layout,
    motion_transforms,
    reference_poses,
)
from .model import Model

_mv, _mm, _T = spatial.matvec, spatial.matmul, spatial.transpose


def _crm(v):
    """``v x`` as a 6x6 matrix (motion cross product)."""
    w, u = spatial.skew(v[:3]), spatial.skew(v[3:])
    return jnp.block([[w, jnp.zeros_like(w)], [u, w]])


def _bar_crf(f):
    """``f xbar*``: the 6x6 matrix with ``(f xbar*) v = v x* f``."""
    n, fl = spatial.skew(f[:3]), spatial.skew(f[3:])
    return -jnp.block([[n, fl], [fl, jnp.zeros_like(fl)]])


def _coriolis_operator(I, v):
    """``B = 1/2 (v x* I - I v x + (I v) xbar*)`` (6, 6) of one body (any fixed frame)."""
    vx = _crm(v)
    return 0.5 * (_mm(-_T(vx), I) - _mm(I, vx) + _bar_crf(_mv(I, v)))


@jax.jit
@compute.scoped
def coriolis_matrix(model: Model, q, qd):
    """Coriolis and centripetal matrix ``C(q, qd)`` (nv, nv): ``C qd = c(q, qd)`` (the
    ``coriolis_forces``) and ``Mdot - 2 C`` is skew-symmetric (module notes for the
    algorithm)."""
    q, qd = check_state(model, q=q, qd=qd)
    X_ref_body, _ = reference_poses(model, q)
    dtype = X_ref_body[0].dtype
    S = motion_subspaces(model, joint_layout(model)).astype(dtype)
    _, v_body = body_twists(model, motion_transforms(model, q), S, qd)
    v = jax.vmap(spatial.motion_to_parent)(X_ref_body, v_body)  # (nbodies, 6), fixed frame
    I = jax.vmap(spatial.inertia_to_parent)(X_ref_body, body_inertias(model).astype(dtype))
    B = jax.vmap(_coriolis_operator)(I, v)
    b = joint_layout(model).dof_body
    IC_d, BC_d = tree.subtree_sums(model, I)[b], tree.subtree_sums(model, B)[b]  # (nv, 6, 6)

    to_ref = jax.vmap(jax.vmap(spatial.motion_to_parent, in_axes=(None, 1), out_axes=1))
    Sw = to_ref(X_ref_body, S)  # (nbodies, 6, W): the dof axes, per body
    Sdot = jax.vmap(jax.vmap(spatial.cross_motion, in_axes=(None, 1), out_axes=1))(v, Sw)
    s, sdot = dof_columns(model, Sw), dof_columns(model, Sdot)  # (nv, 6) each
    F = _mv(IC_d, sdot) + _mv(BC_d, s)  # column k of the upper part
    upper = s @ F.T  # [j, k] = s_j . F_k
    P, Q = _mv(IC_d, s), _mv(_T(BC_d), s)  # row j of the lower part
    lower = P @ sdot.T + Q @ s.T  # [j, k] = P_j . sdot_k + Q_j . s_k

    keep_upper = tree.dof_ancestry(model)  # b(j) is b(k) or an ancestor of it
    keep_lower = keep_upper.T & (b[:, None] != b[None, :])
    C = jnp.where(keep_upper, upper, jnp.where(keep_lower, lower, 0.0))
    # A free joint's armature velocity term a (w x v) on its linear dofs (jaxdyn.dynamics):
    # a [w]x, skew-symmetric (the armature adds a constant to M).
    for _, _, sv in free_joints(model):
        lin = slice(sv.start + 3, sv.stop)
        C = C.at[lin, lin].add(model.armature[lin, None].astype(dtype) * spatial.skew(qd[sv][:3]))
    return C


@jax.jit
@compute.scoped
def mass_matrix_time_derivative(model: Model, q, qd):
    """``d/dt M(q)`` (nv, nv) along the velocity ``qd``: ``C + C^T``."""
    C = coriolis_matrix(model, q, qd)
    return C + C.T


__all__ = ["coriolis_matrix", "mass_matrix_time_derivative"]
