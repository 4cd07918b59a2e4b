"""Inverse dynamics (RNEA), mass matrix (CRBA), forward dynamics (ABA and Cholesky) and the
terms of ``tau = M(q) qdd + c(q, qd) + g(q) - J^T f_ext``.

All kernels take one configuration; use ``jax.vmap`` for batches. Local names follow
Featherstone (Rigid Body Dynamics Algorithms, 2008): ``Xup`` parent-to-body transform,
``S`` motion subspace, ``v``/``a`` body twist/acceleration, ``f`` body wrench, ``IC`` composite
inertia, ``IA``/``pA`` articulated inertia/bias force, ``U = IA S``, ``D = S^T U``,
``u = tau - S^T pA``. Every spatial quantity is in its body's frame.

External wrenches ``f_ext`` are (nbodies, 6) ``[torque; force]`` acting on each body,
expressed in the body frame and taken about the body frame's origin.

Armature enters the mass matrix's diagonal (as in MuJoCo's ``qM``). On a free joint's linear
dofs it also adds the velocity term ``a (w x v)`` (``free_armature_forces``) to the bias
forces, as MuJoCo does: MuJoCo's linear free-joint velocity is the world-frame velocity of
the body origin, so its armature force ``a d/dt(R v)`` is ``a R (vdot + w x v)`` (the three
linear values must be equal, as they are in MJCF, which has one armature per joint). Like
MuJoCo, the angular dofs get ``a wdot`` only; the Lagrangian with kinetic energy
``1/2 sum a qd^2`` agrees whenever the three angular values are equal too. Joint damping is
not part
of these kernels: it is the separate passive term ``joint_damping_forces(model, qd) =
-damping * qd``, which equals MuJoCo's ``qfrc_passive`` for a model without springs or fluid
forces. Simulate a damped robot with ``forward_dynamics(model, q, qd, tau +
joint_damping_forces(model, qd))``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, cores, kernels, linalg, spatial, tree
from .checks import check_external_forces, check_state
from .joints import free_joints, motion_subspaces
from .kinematics import (
    body_twists,
    dof_axes,
    joint_layout,
    joint_twists,
    motion_transforms,
    reference_poses,
)
from .model import FREE, JOINT_DIMS, Model

_mv, _mm, _T = spatial.matvec, spatial.matmul, spatial.transpose
_bmv = _mv  # per-body matrix @ vector
_bmtv = lambda A, x: _mv(_T(A), x)  # per-body matrix^T @ vector


def body_inertias(model: Model):
    """Spatial inertia of every body about its frame origin, body frame: (nbodies, 6, 6)."""
    return jax.vmap(spatial.spatial_inertia)(model.mass, model.com, model.inertia)


def _gravity_acceleration(model: Model, gravity, dtype):
    """The world's spatial acceleration that stands in for gravity: ``(0, -g)``."""
    g = (model.gravity if gravity is None else gravity).astype(dtype)
    return jnp.concatenate([jnp.zeros(3, dtype), -g])


def body_motion(model: Model, q, qd, qdd, gravity=None):
    """RNEA's pass 1 (root to leaves): the motion transforms ``X`` (nbodies, 6, 6), padded
    subspaces ``S`` (nbodies, 6, W), body twists ``v`` and spatial accelerations ``a``
    (nbodies, 6), body frames. ``a`` includes the uniform field ``-gravity`` (``gravity``:
    (3,), default the model's; pass zeros for the true accelerations)."""
    layout = joint_layout(model)
    X = motion_transforms(model, q)
    S = motion_subspaces(model, layout).astype(X.dtype)
    vJ, aJ = joint_twists(model, S, qd), joint_twists(model, S, qdd)

    def forward(x, parent):
        X_i, vJ_i, aJ_i = x
        v_parent, a_parent = parent
        v = _mv(X_i, v_parent) + vJ_i
        a = _mv(X_i, a_parent) + aJ_i + spatial.cross_motion(v, vJ_i)
        return v, a

    a0 = _gravity_acceleration(model, gravity, X.dtype)
    v, a = tree.forward_pass(model, forward, (X, vJ, aJ), (jnp.zeros_like(a0), a0))
    return X, S, v, a


def rigid_body_forces(model: Model, q, qd, qdd, f_ext=None, gravity=None):
    """RNEA without the armature's ``armature * qdd`` (its velocity term on free joints
    included): the chain kernels where they apply, else the general one."""
    if kernels.supports(model):
        tau = kernels.rnea(model, q, qd, qdd, f_ext, gravity)
    else:
        tau = rnea_general(model, q, qd, qdd, f_ext, gravity)
    return tau + free_armature_forces(model, qd) if model.has_floating_base else tau


def free_armature_forces(model: Model, qd):
    """The velocity term of free joints' armature (nv,): ``a * (w x v)`` on each free joint's
    linear dofs, with ``(w, v)`` its twist ``qd`` (body frame) and ``a`` their armature;
    zero elsewhere (module notes). Part of the bias and Coriolis forces."""
    out = jnp.zeros_like(qd)
    for _, _, sv in free_joints(model):
        lin = slice(sv.start + 3, sv.stop)
        out = out.at[lin].set(model.armature[lin] * spatial.cross(qd[sv][:3], qd[lin]))
    return out


def rnea_general(model: Model, q, qd, qdd, f_ext=None, gravity=None):
    """RNEA for any joint types (ball joints included), on padded 6 x W joint blocks."""
    layout = joint_layout(model)
    X, S, v, a = body_motion(model, q, qd, qdd, gravity)

    # Net wrench on each body (Newton-Euler), then pass 2 (leaves to root): accumulate.
    I = body_inertias(model).astype(X.dtype)
    f = _bmv(I, a) + jax.vmap(spatial.cross_force)(v, _bmv(I, v))
    if f_ext is not None:
        f = f - f_ext
    f = tree.backward_pass(model, lambda X_i, f_i: _mv(X_i.T, f_i), X, f)
    return layout.unpad(_bmtv(S, f))


@jax.jit
@cores.spread_batch
@compute.scoped
def inverse_dynamics(model: Model, q, qd, qdd, f_ext=None):
    """Joint forces that produce ``qdd``: ``tau = M(q) qdd + h(q, qd) - J^T f_ext`` (RNEA).

    Args:
        model: the robot.
        q: (nq,) configuration. qd: (nv,) velocity. qdd: (nv,) acceleration.
        f_ext: optional (nbodies, 6) external wrench on each body, body frame.
    Returns:
        tau: (nv,) generalised forces (armature included; damping not: see module notes).
    """
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    f_ext = check_external_forces(model, f_ext)
    fused = _fused_inverse_dynamics(model, q, qd, qdd, f_ext)
    if fused is not None:
        return fused
    return rigid_body_forces(model, q, qd, qdd, f_ext) + model.armature * qdd


def _fused_inverse_dynamics(model: Model, q, qd, qdd, f_ext):
    """``inverse_dynamics`` by ``jaxdyn.kernels.fused`` where the model's compute options pick
    it (``jaxdyn.compute.kernel_path``: the default on GPUs); else None."""
    path = compute.kernel_path()
    if path == "chain" or not kernels.supports(model):
        return None
    return kernels.fused.inverse_dynamics_one(
        model, q, qd, qdd, f_ext, impl="xla" if path == "fused-xla" else "pallas",
        interpret=compute.pallas_interpret(), reference=chain_inverse_dynamics)


def chain_inverse_dynamics(model: Model, q, qd, qdd, f_ext):
    """``inverse_dynamics`` by the chain kernels (the fused path's derivatives in the model)."""
    return rigid_body_forces(model, q, qd, qdd, f_ext) + model.armature * qdd


def chain_rnea_partials(model: Model, q, qd, qdd, f_ext):
    """(d ID / d q (tangent space), d ID / d qd, M) by the chain kernels' analytical recursions
    (``derivatives.inverse_dynamics_derivatives`` on a model they take; the fused path's
    single states)."""
    dq, dqd, M = kernels.rnea_derivatives(model, q, qd, qdd, f_ext)
    if model.has_floating_base:  # the free joints' armature velocity term
        dqd = dqd + jax.jacfwd(lambda v: free_armature_forces(model, v))(qd)
    return dq, dqd, M + jnp.diag(model.armature.astype(M.dtype))


@jax.jit
@cores.spread_batch
@compute.scoped
def bias_forces(model: Model, q, qd, f_ext=None):
    """``h(q, qd) = c(q, qd) + g(q)`` (nv,) (minus ``J^T f_ext`` if given): MuJoCo's
    ``qfrc_bias``."""
    q, qd = check_state(model, q=q, qd=qd)
    f_ext = check_external_forces(model, f_ext)
    zero = jnp.zeros_like(qd)  # so the armature's qdd term is zero (its velocity term stays)
    fused = _fused_inverse_dynamics(model, q, qd, zero, f_ext)
    return rigid_body_forces(model, q, qd, zero, f_ext) if fused is None else fused


@jax.jit
@cores.spread_batch
@compute.scoped
def gravity_forces(model: Model, q):
    """``g(q)`` (nv,): the joint forces that hold the robot still against gravity."""
    q = check_state(model, q=q)
    zero = jnp.zeros(model.nv, jnp.result_type(q, model.dtype))
    fused = _fused_inverse_dynamics(model, q, zero, zero, None)
    return rigid_body_forces(model, q, zero, zero) if fused is None else fused


@jax.jit
@cores.spread_batch
@compute.scoped
def coriolis_forces(model: Model, q, qd):
    """``c(q, qd)`` (nv,): Coriolis and centripetal forces, quadratic in ``qd``."""
    q, qd = check_state(model, q=q, qd=qd)
    return rigid_body_forces(model, q, qd, jnp.zeros_like(qd),
                             gravity=jnp.zeros_like(model.gravity))


@jax.jit
@compute.scoped
def joint_damping_forces(model: Model, qd):
    """Passive viscous joint forces ``-damping * qd`` (nv,) (MuJoCo's ``qfrc_passive``
    without springs)."""
    qd = check_state(model, qd=qd)
    return -model.damping * qd


@jax.jit
@cores.spread_batch
@compute.scoped
def mass_matrix(model: Model, q):
    """Joint-space mass matrix ``M(q)`` (nv, nv), symmetric positive definite, armature on
    the diagonal.

    Composite-rigid-body algorithm in a world-aligned frame at body 0's origin, vectorised
    over bodies: ``M[d1, d2] = Sw_d1^T IC_b(d2) Sw_d2`` when dof d1's body is d2's body or one
    of its ancestors, with ``Sw`` the dof axes and ``IC`` the subtree inertias in that frame.
    """
    q = check_state(model, q=q)
    path = compute.kernel_path()
    if kernels.supports(model) and path != "chain":
        return kernels.fused.mass_matrix_one(
            model, q, impl="xla" if path == "fused-xla" else "pallas",
            interpret=compute.pallas_interpret(), reference=_chain_mass_matrix)
    if kernels.supports(model):
        return _chain_mass_matrix(model, q)
    return mass_matrix_general(model, q)


def _chain_mass_matrix(model: Model, q):
    """``mass_matrix`` by the chain kernels (the fused path's derivatives)."""
    return kernels.crba(model, q) + jnp.diag(model.armature).astype(q.dtype)


def mass_matrix_general(model: Model, q):
    """CRBA for any joint types, vectorised over bodies (see ``mass_matrix``)."""
    X_ref_body, _ = reference_poses(model, q)
    dtype = X_ref_body[0].dtype
    # Subtree (composite) inertias and the dof axes in the reference frame; F = IC s per dof.
    Iw = jax.vmap(spatial.inertia_to_parent)(X_ref_body, body_inertias(model).astype(dtype))
    IC = tree.subtree_sums(model, Iw)
    s = dof_axes(model, X_ref_body)  # (nv, 6)
    F = _mv(IC[joint_layout(model).dof_body], s)
    # Keep entries where d1's body is d2's or an ancestor, with d1 <= d2 (ancestors' dofs come
    # first), then mirror, so that M is exactly symmetric.
    keep = tree.dof_ancestry(model) & np.triu(np.ones((model.nv, model.nv), bool))
    upper = jnp.where(keep, s @ F.T, 0.0)
    return upper + jnp.triu(upper, 1).T + jnp.diag(model.armature).astype(dtype)


@jax.jit
@cores.spread_batch
@compute.scoped
def forward_dynamics(model: Model, q, qd, tau, f_ext=None):
    """Joint accelerations ``qdd = M^-1 (tau + J^T f_ext - h)`` by the articulated-body
    algorithm (ABA), O(nbodies), or by ``forward_dynamics_cholesky`` where the model's
    compute options choose it (``jaxdyn.compute``: ``forward="cholesky"``).

    Args:
        q: (nq,) configuration. qd: (nv,) velocity. tau: (nv,) joint forces.
        f_ext: optional (nbodies, 6) external wrench per body, body frame.
    Returns:
        qdd: (nv,).
    """
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    f_ext = check_external_forces(model, f_ext)
    if compute.forward_route() == "cholesky":
        return _cholesky_forward_dynamics(model, q, qd, tau, f_ext)
    path = compute.kernel_path()
    if path != "chain" and kernels.supports(model):
        return kernels.fused.forward_dynamics_one(
            model, q, qd, tau, f_ext, impl="xla" if path == "fused-xla" else "pallas",
            interpret=compute.pallas_interpret(), reference=chain_inverse_dynamics,
            single=_chain_forward_dynamics)
    return _chain_forward_dynamics(model, q, qd, tau, f_ext)


def _chain_forward_dynamics(model: Model, q, qd, tau, f_ext):
    """``forward_dynamics`` by the chain ABA (the general one for other joint types)."""
    if model.has_floating_base:  # the free joints' armature velocity term (module notes)
        tau = tau - free_armature_forces(model, qd)
    if kernels.supports(model):
        return kernels.aba(model, q, qd, tau, f_ext)
    return forward_dynamics_general(model, q, qd, tau, f_ext)


def forward_dynamics_general(model: Model, q, qd, tau, f_ext=None):
    """ABA for any joint types, on padded 6 x W joint blocks (free joints apart).

    Free joints (always on root bodies) are solved apart, after pass 2, with their full 6x6
    articulated inertia; every other body works at the width of the widest OTHER joint (1
    for a floating-base robot with 1-dof joints) instead of 6.
    """
    layout = joint_layout(model)
    X = motion_transforms(model, q)
    dtype = X.dtype
    S = motion_subspaces(model, layout).astype(dtype)
    I = body_inertias(model).astype(dtype)
    c, pA = _aba_velocity_terms(model, X, S, I, qd, f_ext)
    tau_pad = layout.pad(tau.astype(dtype))
    # Padded (unused) columns get a unit pivot so that D stays invertible; their qdd is 0.
    pivot = layout.pad(model.armature.astype(dtype)) + jnp.asarray(~layout.column_mask, dtype)
    free = np.array([jt == FREE for jt in model.joint_types])
    narrow = max([JOINT_DIMS[jt][1] for jt in model.joint_types if jt != FREE], default=1)
    inputs = (X, S[:, :, :narrow], c, tau_pad[:, :narrow], pivot[:, :narrow])
    IA, pA = tree.backward_pass(model, _aba_to_parent, inputs, (I, pA))
    U, Dinv, u, _, _ = jax.vmap(_articulate)(inputs, IA, pA)

    a0 = _gravity_acceleration(model, None, dtype)
    a_free, qdd_free = _free_root_accelerations(model, free, X, c, IA, pA, tau_pad, pivot, a0)

    # Pass 3 (root to leaves): accelerations (free bodies take theirs from above).
    def accelerate(x, parent):
        X_i, S_i, c_i, U_i, Dinv_i, u_i, is_free, a_free_i = x
        a = _mv(X_i, parent[0]) + c_i
        qdd_i = _mv(Dinv_i, u_i - _mv(U_i.T, a))
        a = jnp.where(is_free, a_free_i, a + _mv(S_i, qdd_i))
        return a, qdd_i

    _, qdd = tree.forward_pass(
        model, accelerate, (X, inputs[1], c, U, Dinv, u, jnp.asarray(free), a_free),
        (a0, jnp.zeros(narrow, dtype)))
    qdd = jnp.zeros((model.nbodies, layout.width), dtype).at[:, :narrow].set(qdd)
    qdd = jnp.where(free[:, None], qdd_free[:, :layout.width], qdd)
    return layout.unpad(qdd)


def _aba_velocity_terms(model: Model, X, S, I, qd, f_ext):
    """ABA's pass 1 (root to leaves): each body's velocity-product acceleration ``c = v x
    vJ`` and bias force ``pA = v x* I v - f_ext`` (nbodies, 6)."""
    vJ, v = body_twists(model, X, S, qd)
    c = jax.vmap(spatial.cross_motion)(v, vJ)
    pA = jax.vmap(spatial.cross_force)(v, _bmv(I, v))
    return c, (pA if f_ext is None else pA - f_ext)


def _articulate(x, IA, pA_i):
    """One body of ABA's pass 2: ``U = IA S``, ``D^-1``, ``u = tau - S^T pA``, and the
    articulated inertia and bias force ``Ia``, ``pa`` it passes on (its frame)."""
    _, S_i, c_i, tau_i, pivot_i = x
    U = _mm(IA, S_i)
    Dinv = _inverse_spd(_mm(S_i.T, U) + jnp.diag(pivot_i))
    u = tau_i - _mv(S_i.T, pA_i)
    Ia = IA - _mm(_mm(U, Dinv), U.T)
    pa = pA_i + _mv(Ia, c_i) + _mv(U, _mv(Dinv, u))
    return U, Dinv, u, Ia, pa


def _aba_to_parent(x, IA_pA):
    """ABA's pass 2 step: ``Ia`` and ``pa`` carried to the parent's frame."""
    *_, Ia, pa = _articulate(x, *IA_pA)
    X_i = x[0]
    return _mm(_mm(X_i.T, Ia), X_i), _mv(X_i.T, pa)


def _free_root_accelerations(model: Model, free, X, c, IA, pA, tau_pad, pivot, a0):
    """Free (root) bodies' spatial accelerations and joint accelerations (nbodies, 6) each
    (zero for other bodies): with ``S = 1``, ``qdd = (IA + armature)^-1 (tau - pA - IA a')``
    and ``a = a' + qdd``, ``a' = X a0 + c`` the acceleration with the joint locked. (What a
    free root would pass on goes to the world and is dropped in pass 2.)"""
    dtype = X.dtype
    a_free = jnp.zeros((model.nbodies, 6), dtype)
    qdd_free = jnp.zeros((model.nbodies, 6), dtype)
    if not free.any():
        return a_free, qdd_free
    fb = np.flatnonzero(free)
    a_locked = _bmv(X[fb], jnp.broadcast_to(a0, (len(fb), 6))) + c[fb]
    D = IA[fb] + jax.vmap(jnp.diag)(pivot[fb])
    rhs = tau_pad[fb] - pA[fb] - _bmv(IA[fb], a_locked)
    qf = jax.vmap(spatial.spd_solve)(D, rhs)
    return a_free.at[fb].set(a_locked + qf), qdd_free.at[fb].set(qf)


def _inverse_spd(D):
    """Inverse of a joint's symmetric positive-definite pivot D (1x1 or 3x3): a division, or
    ``spatial.inverse3`` (no LAPACK call inside ABA's scans)."""
    if D.shape == (1, 1):
        return 1.0 / D
    return spatial.inverse3(D)


@jax.jit
@cores.spread_batch
@compute.scoped
def forward_dynamics_cholesky(model: Model, q, qd, tau, f_ext=None):
    """``qdd`` (nv,) by forming ``M`` (CRBA) and ``h`` (RNEA) and solving with M's sparse
    factorisation ``M = L^T L`` (Featherstone's LTL, RBDA 6.5; Pinocchio's ``crba`` +
    ``cholesky::decompose`` / ``solve``): O(n d^2) for a tree of depth d, no fill-in.

    Same contract as ``forward_dynamics``. On the CPU it runs 1.1-1.2x faster than the ABA
    for the Panda and slower for larger trees (docs/performance.md), and in float32 its
    errors are 10-100x the ABA's (M's condition number enters; the ABA never forms M).
    """
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    return _cholesky_forward_dynamics(model, q, qd, tau, f_ext)


def _cholesky_forward_dynamics(model: Model, q, qd, tau, f_ext):
    """``forward_dynamics_cholesky`` of a checked state (the Cholesky route of
    ``forward_dynamics``)."""
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, f_ext)
    return linalg.TreeFactor(M, tree.dof_parents(model)).solve(tau - h)


# Featherstone's algorithm names, as documented aliases.
rnea = inverse_dynamics
crba = mass_matrix
aba = forward_dynamics
