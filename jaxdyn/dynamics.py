"""Inverse dynamics (RNEA), mass matrix (CRBA), forward dynamics (ABA and Cholesky) and the
terms of ``tau = M(q) qdd + c(q, qd) + g(q) - J^T f_ext``.

All kernels take one configuration; use ``jax.vmap`` for batches. Local names follow
Featherstone (Rigid Body Dynamics Algorithms, 2008): ``Xup`` parent-to-body transform,
``S`` motion subspace, ``v``/``a`` body twist/acceleration, ``f`` body wrench, ``IC`` composite
inertia, ``IA``/``pA`` articulated inertia/bias force, ``U = IA S``, ``D = S^T U``,
``u = tau - S^T pA``. Every spatial quantity is in its body's frame.

External wrenches ``f_ext`` are (nbodies, 6) ``[torque; force]`` acting on each body,
expressed in the body frame and taken about the body frame's origin.

Armature enters the mass matrix's diagonal (as in MuJoCo's ``qM``). Joint damping is not part
of these kernels: it is the separate passive term ``joint_damping_forces(model, qd) =
-damping * qd``, which equals MuJoCo's ``qfrc_passive`` for a model without springs or fluid
forces. Simulate a damped robot with ``forward_dynamics(model, q, qd, tau +
joint_damping_forces(model, qd))``.
"""

from __future__ import annotations

import jax.numpy as jnp
import jax.scipy.linalg as jsl

from . import spatial, tree
from .checks import check_external_forces, check_state
from .kinematics import motion_subspaces, parent_transforms
from .model import Model


def _body_inertias(model: Model):
    return [spatial.spatial_inertia(model.mass[i], model.com[i], model.inertia[i])
            for i in range(model.nbodies)]


def _gravity_acceleration(model: Model, gravity):
    """The world's spatial acceleration that stands in for gravity: ``(0, -g)``."""
    g = model.gravity if gravity is None else gravity
    return jnp.concatenate([jnp.zeros(3, g.dtype), -g])


def _rnea(model: Model, q, qd, qdd, f_ext=None, gravity=None):
    Xup = parent_transforms(model, q)
    S = motion_subspaces(model)
    I = _body_inertias(model)

    # Pass 1 (root to leaves): body twists and accelerations, then the net wrench per body.
    def forward(i, parent_state):
        v_parent, a_parent = parent_state
        vJ = S[i] @ qd[model.v_slice(i)]
        v = spatial.motion_to_child(Xup[i], v_parent) + vJ
        a = (spatial.motion_to_child(Xup[i], a_parent) + S[i] @ qdd[model.v_slice(i)]
             + spatial.cross_motion(v, vJ))
        return v, a

    a0 = _gravity_acceleration(model, gravity).astype(jnp.result_type(q, qd, model.dtype))
    va = tree.forward_pass(model, forward, (jnp.zeros_like(a0), a0))
    f = [I[i] @ a + spatial.cross_force(v, I[i] @ v) for i, (v, a) in enumerate(va)]
    if f_ext is not None:
        f = [f[i] - f_ext[i] for i in range(model.nbodies)]

    # Pass 2 (leaves to root): accumulate wrenches, project onto the joints.
    f = tree.backward_pass(model, f, lambda i, fi: spatial.force_to_parent(Xup[i], fi))
    return jnp.concatenate([S[i].T @ f[i] for i in range(model.nbodies)])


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
    return _rnea(model, q, qd, qdd, f_ext) + model.armature * qdd


def bias_forces(model: Model, q, qd, f_ext=None):
    """``h(q, qd) = c(q, qd) + g(q)`` (nv,) (minus ``J^T f_ext`` if given): MuJoCo's
    ``qfrc_bias``."""
    q, qd = check_state(model, q=q, qd=qd)
    return _rnea(model, q, qd, jnp.zeros_like(qd), check_external_forces(model, f_ext))


def gravity_forces(model: Model, q):
    """``g(q)`` (nv,): the joint forces that hold the robot still against gravity."""
    q = check_state(model, q=q)
    zero = jnp.zeros(model.nv, jnp.result_type(q, model.dtype))
    return _rnea(model, q, zero, zero)


def coriolis_forces(model: Model, q, qd):
    """``c(q, qd)`` (nv,): Coriolis and centripetal forces, quadratic in ``qd``."""
    q, qd = check_state(model, q=q, qd=qd)
    return _rnea(model, q, qd, jnp.zeros_like(qd), gravity=jnp.zeros_like(model.gravity))


def joint_damping_forces(model: Model, qd):
    """Passive viscous joint forces ``-damping * qd`` (nv,) (MuJoCo's ``qfrc_passive``
    without springs)."""
    qd = check_state(model, qd=qd)
    return -model.damping * qd


def mass_matrix(model: Model, q):
    """Joint-space mass matrix ``M(q)`` (nv, nv), symmetric positive definite (CRBA),
    armature on the diagonal."""
    q = check_state(model, q=q)
    Xup = parent_transforms(model, q)
    S = motion_subspaces(model)

    # Pass 1 (leaves to root): composite inertia of each subtree, in its root body's frame.
    IC = tree.backward_pass(model, _body_inertias(model),
                            lambda i, ICi: spatial.inertia_to_parent(Xup[i], ICi))

    # Pass 2: for each body, carry F = IC S up the chain to fill row blocks of M.
    M = jnp.zeros((model.nv, model.nv), jnp.result_type(q, model.dtype))
    for i in range(model.nbodies):
        F = IC[i] @ S[i]
        si = model.v_slice(i)
        M = M.at[si, si].set(S[i].T @ F)
        j = i
        for k in tree.ancestors(model, i):
            F = _forces_to_parent(Xup[j], F)
            block = S[k].T @ F
            sk = model.v_slice(k)
            M = M.at[sk, si].set(block)
            M = M.at[si, sk].set(block.T)
            j = k
    return M + jnp.diag(model.armature)


def _forces_to_parent(X, F):
    """``force_to_parent`` on every column of F (6, n)."""
    return jnp.stack([spatial.force_to_parent(X, F[:, c]) for c in range(F.shape[1])], axis=1)


def forward_dynamics(model: Model, q, qd, tau, f_ext=None):
    """Joint accelerations ``qdd = M^-1 (tau + J^T f_ext - h)`` by the articulated-body
    algorithm (ABA), O(nbodies).

    Args:
        q: (nq,) configuration. qd: (nv,) velocity. tau: (nv,) joint forces.
        f_ext: optional (nbodies, 6) external wrench per body, body frame.
    Returns:
        qdd: (nv,).
    """
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    f_ext = check_external_forces(model, f_ext)
    Xup = parent_transforms(model, q)
    S = motion_subspaces(model)
    I = _body_inertias(model)
    nb = model.nbodies

    # Pass 1 (root to leaves): twists, velocity-product accelerations c, bias forces pA.
    v = tree.forward_pass(
        model,
        lambda i, vp: spatial.motion_to_child(Xup[i], vp) + S[i] @ qd[model.v_slice(i)],
        jnp.zeros(6, jnp.result_type(q, qd, model.dtype)),
    )
    c = [spatial.cross_motion(v[i], S[i] @ qd[model.v_slice(i)]) for i in range(nb)]
    pA = [spatial.cross_force(v[i], I[i] @ v[i]) for i in range(nb)]
    if f_ext is not None:
        pA = [pA[i] - f_ext[i] for i in range(nb)]

    # Pass 2 (leaves to root): articulated inertias IA and bias forces pA.
    U, Dinv, u = [None] * nb, [None] * nb, [None] * nb

    def to_parent(i, IA_pA):
        IA, p = IA_pA
        si = model.v_slice(i)
        U[i] = IA @ S[i]
        D = S[i].T @ U[i] + jnp.diag(model.armature[si])
        Dinv[i] = _inverse_spd(D)
        u[i] = tau[si] - S[i].T @ p
        Ia = IA - U[i] @ Dinv[i] @ U[i].T
        pa = p + Ia @ c[i] + U[i] @ (Dinv[i] @ u[i])
        return spatial.inertia_to_parent(Xup[i], Ia), spatial.force_to_parent(Xup[i], pa)

    tree.backward_pass(model, list(zip(I, pA)), to_parent,
                       add=lambda a, b: (a[0] + b[0], a[1] + b[1]))

    # Pass 3 (root to leaves): accelerations.
    qdd = [None] * nb

    def accelerate(i, a_parent):
        a = spatial.motion_to_child(Xup[i], a_parent) + c[i]
        qdd[i] = Dinv[i] @ (u[i] - U[i].T @ a)
        return a + S[i] @ qdd[i]

    a0 = _gravity_acceleration(model, None).astype(v[0].dtype)
    tree.forward_pass(model, accelerate, a0)
    return jnp.concatenate(qdd)


def _inverse_spd(D):
    """Inverse of a small symmetric positive-definite matrix (1x1 stays a division)."""
    if D.shape == (1, 1):
        return 1.0 / D
    return jnp.linalg.inv(D)


def forward_dynamics_cholesky(model: Model, q, qd, tau, f_ext=None):
    """``qdd`` (nv,) by forming ``M`` (CRBA) and ``h`` (RNEA) and a Cholesky solve, O(n^3).

    Same contract as ``forward_dynamics``; often faster for small robots on accelerators.
    """
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    M = mass_matrix(model, q)
    h = bias_forces(model, q, qd, f_ext)
    return jsl.cho_solve(jsl.cho_factor(M), tau - h)


# Featherstone's algorithm names, as documented aliases.
rnea = inverse_dynamics
crba = mass_matrix
aba = forward_dynamics
