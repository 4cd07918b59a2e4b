"""The inverse-dynamics regressor and base parameters.

``regressor(model, q, qd, qdd)`` is ``Y`` (nv, 10 nbodies + 3 nv) with

    Y @ concat(pi.ravel(), armature, damping, coulomb)
        == inverse_dynamics(model, q, qd, qdd) + damping * qd + coulomb * sign(qd)

(``pi = inertial_parameters(model)``): the joint forces a robot with viscous ``damping`` and
Coulomb friction ``coulomb`` needs for the motion. Its first ``10 nbodies + nv`` columns alone
reproduce ``inverse_dynamics`` (which has armature but no friction).

How it is computed (no autodiff of RNEA): RNEA's pass 1 gives each body's twist ``v_i`` and
acceleration ``a_i``; the Newton-Euler wrench ``f_i = I_i a_i + v_i x* I_i v_i`` is linear in
``pi_i``, ``f_i = Y_i pi_i`` (6, 10); carried to a fixed frame (world-aligned at body 0, as the
CRBA), the column block of body ``i`` in the row of dof ``j`` is ``s_j . Y_i`` when ``j``'s
body is ``i`` or an ancestor of it, else 0. O(nv nbodies) per state.

Base parameters: only some combinations of ``pi`` change the torques (a body's mass moves no
joint between it and the world, etc.). ``base_parameters(W)`` finds them from a stacked
regressor by a column-pivoted QR.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, kernels, spatial, tree
from .checks import check_state
from .dynamics import body_motion
from .inertial import symmetric3
from .joints import free_joints
from .kinematics import dof_axes, reference_poses
from .model import Model


def _body_wrench(pi, a, v):
    """``I a + v x* I v`` (6,) for the inertia of parameters ``pi`` (10,) about the frame
    origin, with ``I v = (Ibar w + h x v_l, m v_l - h x w)``."""
    m, h, Ibar = pi[0], pi[1:4], symmetric3(*pi[4:10])

    def inertia_times(x):
        w, vl = x[:3], x[3:]
        return jnp.concatenate([spatial.matvec(Ibar, w) + spatial.cross(h, vl),
                                m * vl - spatial.cross(h, w)])

    return inertia_times(a) + spatial.cross_force(v, inertia_times(v))


def _body_regressor(a, v):
    """``Y_i`` (6, 10) with ``f_i = Y_i pi_i``: the wrench of each unit parameter (exact; the
    wrench is linear in ``pi``)."""
    basis = jnp.eye(10, dtype=a.dtype)
    return jax.vmap(_body_wrench, in_axes=(0, None, None), out_axes=1)(basis, a, v)


@jax.jit
@compute.scoped
def regressor(model: Model, q, qd, qdd):
    """``Y`` (nv, 10 nbodies + 3 nv) (module notes; Pinocchio's
    ``computeJointTorqueRegressor``); columns: body 0's 10 parameters, body 1's, ..., then
    armature, viscous damping and Coulomb friction per dof. On the fused kernels where the
    model's compute options pick them (``jaxdyn.compute.kernel_path``)."""
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    path = compute.kernel_path()
    if path != "chain" and kernels.supports(model):
        return kernels.fused.regressor_one(model, q, qd, qdd,
                                           impl="xla" if path == "fused-xla" else "pallas",
                                           interpret=compute.pallas_interpret())
    return general_regressor(model, q, qd, qdd)


def general_regressor(model: Model, q, qd, qdd):
    """``regressor`` by the general kernels (the fused path's derivatives)."""
    _, S, v, a = body_motion(model, q, qd, qdd)
    X_ref_body, _ = reference_poses(model, q)
    Yb = jax.vmap(_body_regressor)(a, v)  # (nbodies, 6, 10), body frames
    to_ref = jax.vmap(jax.vmap(spatial.force_to_parent, in_axes=(None, 1), out_axes=1))
    Yw = to_ref(X_ref_body, Yb)  # (nbodies, 6, 10)
    s = dof_axes(model, X_ref_body, S)  # (nv, 6)
    supports = jnp.asarray(tree.dof_support(model), v.dtype)  # (nv, nbodies)
    Y_bodies = jnp.einsum("jk,ikl->jil", s, Yw) * supports[:, :, None]
    Y_bodies = Y_bodies.reshape(model.nv, 10 * model.nbodies)
    return jnp.concatenate([Y_bodies, joint_columns(model, qd, qdd)], axis=1)


def joint_columns(model: Model, qd, qdd):
    """(nv, 3 nv): the regressor's last columns, of the armature, viscous damping and Coulomb
    friction (one state)."""
    return jnp.concatenate([_armature_columns(model, qd, qdd), jnp.diag(qd),
                            jnp.diag(jnp.sign(qd))], axis=1)


def _armature_columns(model: Model, qd, qdd):
    """(nv, nv): the regressor of the armature, ``diag(qdd + w x v)`` with ``w x v`` on each
    free joint's linear dofs (``dynamics.free_armature_forces``) and 0 elsewhere."""
    rate = qdd
    for _, _, sv in free_joints(model):
        rate = rate.at[sv.start + 3:sv.stop].add(spatial.cross(qd[sv][:3], qd[sv][3:]))
    return jnp.diag(rate)


def parameter_vector(model: Model, coulomb=None):
    """``concat(pi.ravel(), armature, damping, coulomb)`` (10 nbodies + 3 nv,), the vector
    ``regressor`` multiplies (``coulomb`` defaults to zeros)."""
    from .inertial import inertial_parameters

    coulomb = jnp.zeros(model.nv, model.dtype) if coulomb is None else jnp.asarray(coulomb)
    return jnp.concatenate([inertial_parameters(model).ravel(), model.armature, model.damping,
                            coulomb.astype(model.dtype)])


class BaseParameters(NamedTuple):
    """The identifiable combinations of a parameter vector (NumPy).

    Attributes:
        independent: (r,) indices of the columns kept (base columns).
        projection: (r, p) ``B`` with ``beta = B @ params`` the base parameters, such that
            ``W @ params == W[:, independent] @ beta`` for every regressor ``W`` of the model.
        rank: r.
    """

    independent: np.ndarray
    projection: np.ndarray
    rank: int

    def base(self, params):
        """``beta = B @ params``."""
        return self.projection @ np.asarray(params)

    def columns(self, W):
        """The base regressor ``W[..., independent]``."""
        return np.asarray(W)[..., self.independent]

    def full(self, beta):
        """A parameter vector (p,) with these base parameters: ``beta`` on the base columns,
        0 elsewhere (``base(full(beta)) == beta``; it predicts the same torques as any other
        vector with the same ``beta``)."""
        p = np.zeros(self.projection.shape[1])
        p[self.independent] = np.asarray(beta)
        return p


def base_parameters(W, rtol: float = 1e-8) -> BaseParameters:
    """Base parameters from a stacked regressor ``W`` (N, p) of many random states, by QR with
    column pivoting: the first ``r`` pivots (``r`` the numerical rank at ``rtol``) are the
    base columns, and the others are ``W_d = W_b K``, so ``beta = pi_b + K pi_d``.
    """
    import scipy.linalg

    W = np.asarray(W, np.float64)
    if W.ndim != 2:
        raise ValueError(f"W must be a stacked regressor of shape (N, p), got {W.shape}")
    _, R, perm = scipy.linalg.qr(W, mode="economic", pivoting=True)
    diag = np.abs(np.diag(R))
    rank = int(np.sum(diag > rtol * diag[0])) if diag.size and diag[0] > 0 else 0
    b, d = perm[:rank], perm[rank:]
    K = scipy.linalg.solve_triangular(R[:rank, :rank], R[:rank, rank:])  # W_d = W_b K
    B = np.zeros((rank, W.shape[1]))
    B[:, b] = np.eye(rank)
    B[:, d] = K
    order = np.argsort(b)  # keep base columns in their natural order
    return BaseParameters(b[order], B[order], rank)
