"""World-frame kinematics computed once, and its analytical derivatives (Pinocchio's
``forwardKinematics`` read as ``data.oMi``, ``data.ov``, ``data.oa``, ``data.J``, and
``computeForwardKinematicsDerivatives``).

``Kinematics`` holds one pass over the tree: every body's placement ``X_world_body``, every
dof's axis ``S_k`` (6,) in the world, and every body's twist ``v_i`` and spatial
acceleration ``a_i`` (6,) in world coordinates about the world origin, ``[angular; linear]``
(the true acceleration: no gravity). With ``b(k)`` dof k's body and "k moves i" for
``tree.dof_support``:

    v_i = sum_(k moves i) S_k qd_k,      a_i = sum_(k moves i) S_k qdd_k + v_b(k) x S_k qd_k

so after the placements the velocities and accelerations are two masked sums, no recursion.

Derivatives along ``dq_j`` (the tangent space of ``q``, as ``jaxdyn.derivatives``: dof j's
body moves by the world twist ``S_j``) and ``qd_j``, for every body i that dof j moves,
``p(j)`` the parent of ``b(j)`` (``v_p = a_p = 0`` for a root), and ``x`` the motion cross
product (``spatial.cross_motion``):

    d X_i / dq_j  = S_j (a world twist: dR = [w] R, dp = w x p + u for S_j = (w, u))
    d S_k / dq_j  = S_j x S_k                       (j moves b(k), k = j's joint included)
    d v_i / dq_j  = S_j x (v_i - v_p(j)),           d v_i / dqd_j = S_j
    d a_i / dq_j  = S_j x (a_i - a_p(j)) - (S_j x v_p(j)) x (v_i - v_p(j))
    d a_i / dqd_j = (v_b(j) + v_p(j) - v_i) x S_j

(these hold for every joint type of ``jaxdyn.joint_types``: each moves its body by
``exp(S dq)`` to first order with a constant subspace in the body frame). Frame quantities
are functions of their body's ``(X_i, v_i, a_i)``; ``along`` carries these tangents through
any such function by ``jax.jvp``, one direction per dof, so a frame's derivatives cost a few
6-vector operations per dof instead of forward-mode autodiff through the tree.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, spatial, tree
from .checks import check_state
from .joints import joint_layout
from .kinematics import dof_axes, parent_transforms, world_transforms
from .model import Model

__all__ = ["Kinematics", "world_kinematics", "forward_kinematics_derivatives", "body_tangents",
           "along"]


@dataclass(frozen=True)
class Kinematics:
    """One kinematics pass (module notes): ``R`` (nbodies, 3, 3), ``p`` (nbodies, 3) the bodies'
    placements, ``S`` (nv, 6) the dof axes, ``v`` and ``a`` (nbodies, 6) the bodies' twists and
    spatial accelerations, all in the world frame about ``origin`` (3,) (the world's, or a
    fixed point near the robot for float32's digits: a change of fixed frame changes no frame
    quantity)."""

    R: jax.Array
    p: jax.Array
    S: jax.Array
    v: jax.Array
    a: jax.Array
    origin: jax.Array

    def placement(self, b: int):
        """``X_world_body`` (R, p) of body ``b``."""
        return self.R[b], self.p[b]


jax.tree_util.register_dataclass(Kinematics, data_fields=["R", "p", "S", "v", "a", "origin"],
                                 meta_fields=[])


def _parent_dof_bodies(model: Model) -> np.ndarray:
    """(nv,) the parent body of each dof's body (-1 for roots)."""
    return np.asarray(model.parents, np.int64)[joint_layout(model).dof_body]


def kinematics_pass(model: Model, q, qd, qdd, centred: bool = False) -> Kinematics:
    """``Kinematics`` at ``(q, qd, qdd)`` (checked states); ``centred``: about body 0's origin
    instead of the world's (the frame the contact functions work in)."""
    Rw, pw = world_transforms(model, parent_transforms(model, q))
    origin = pw[0] if centred else jnp.zeros(3, pw.dtype)
    X = (Rw, pw - origin)
    S = dof_axes(model, X)
    return with_motion(model, Kinematics(R=Rw, p=X[1], S=S, v=None, a=None, origin=origin),
                       qd, qdd)


def with_motion(model: Model, kin: Kinematics, qd, qdd) -> Kinematics:
    """``kin``'s placements with the twists and accelerations of ``(qd, qdd)``: two masked
    sums (module notes)."""
    S = kin.S
    support = jnp.asarray(tree.dof_support(model), S.dtype)  # (nv, nbodies)
    vJ = S * qd[:, None]
    v = support.T @ vJ
    rate = jax.vmap(spatial.cross_motion)(v[joint_layout(model).dof_body], vJ)
    a = support.T @ (S * qdd[:, None] + rate)
    return Kinematics(R=kin.R, p=kin.p, S=S, v=v, a=a, origin=kin.origin)


def placement(kin: Kinematics, b: int, X_bc):
    """The placement (R, p) in ``kin``'s frame of a frame at ``X_bc`` on body ``b``, or
    (``b < 0``) fixed in the world at ``X_bc``."""
    if b < 0:
        return X_bc[0], X_bc[1] - kin.origin
    return spatial.compose(kin.placement(b), X_bc)


@jax.jit
@compute.scoped
def world_kinematics(model: Model, q, qd=None, qdd=None) -> Kinematics:
    """Pinocchio's ``forwardKinematics`` in the world frame (``data.oMi``, ``data.ov``,
    ``data.oa``) and ``computeJointJacobians`` (``data.J``, columns here rows): a
    ``Kinematics`` (module notes). ``qd``, ``qdd`` default to zero."""
    q = check_state(model, q=q)
    zero = jnp.zeros(model.nv, q.dtype)
    qd = zero if qd is None else qd
    qdd = zero if qdd is None else qdd
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    return kinematics_pass(model, q, qd, qdd)


def body_tangents(model: Model, kin: Kinematics, bodies):
    """The tangents of bodies ``bodies`` (a static tuple of body indices) along every dof:
    ``(dX, dv_dq, da_dq, dv_dqd, da_dqd)``, each (nv, len(bodies), 6), row j the derivative
    along ``dq_j`` (``dX``: the placement's, as a world twist) or ``qd_j`` (module notes;
    zero where dof j does not move the body)."""
    bodies = np.asarray(bodies, np.int64)
    moves = jnp.asarray(tree.dof_support(model)[:, bodies], kin.S.dtype)[..., None]
    parent = _parent_dof_bodies(model)
    pad = lambda x: jnp.concatenate([x, jnp.zeros((1, 6), x.dtype)])  # index -1: zero
    v_p, a_p = pad(kin.v)[parent], pad(kin.a)[parent]                  # (nv, 6)
    v_b = kin.v[joint_layout(model).dof_body]
    S = kin.S
    cross = jax.vmap(jax.vmap(spatial.cross_motion, in_axes=(None, 0)), in_axes=(0, 0))
    cross_b = jax.vmap(jax.vmap(spatial.cross_motion, in_axes=(0, None)), in_axes=(0, 0))
    v_i, a_i = kin.v[bodies][None], kin.a[bodies][None]                # (1, n, 6)
    rel_v = v_i - v_p[:, None]
    dv_dq = cross(S, rel_v)
    da_dq = cross(S, a_i - a_p[:, None]) - cross(jax.vmap(spatial.cross_motion)(S, v_p), rel_v)
    da_dqd = cross_b(v_b[:, None] + v_p[:, None] - v_i, S)
    dX = jnp.broadcast_to(S[:, None], dv_dq.shape)
    return tuple(moves * t for t in (dX, dv_dq, da_dq, dX, da_dqd))


def placement_tangent(X, twist):
    """The tangent (dR, dp) of a placement ``X`` = (R, p) moved by a world ``twist`` (6,)."""
    R, p = X
    w, u = twist[:3], twist[3:]
    return spatial.matmul(spatial.skew(w), R), spatial.cross(w, p) + u


def along(fn, primals, tangents):
    """``d fn`` along each of a batch of directions: ``fn(*primals)``'s jvp for every row of
    ``tangents`` (a tuple matching ``primals``, each leaf with a leading direction axis;
    placements' tangents as ``placement_tangent`` gives them), stacked on the leading axis."""
    return jax.vmap(lambda t: jax.jvp(fn, primals, t)[1])(tangents)


@jax.jit
@compute.scoped
def forward_kinematics_derivatives(model: Model, q, qd, qdd):
    """Pinocchio's ``computeForwardKinematicsDerivatives`` read by ``getJointVelocityDerivatives``
    and ``getJointAccelerationDerivatives`` in the world frame: the derivatives of every body's
    world twist ``v_i`` and spatial acceleration ``a_i`` (``world_kinematics``).

    Returns:
        ``(dv_dq, dv_dqd, da_dq, da_dqd)``, each (nbodies, 6, nv); ``d/dq`` in the tangent
        space of ``q`` (``jaxdyn.derivatives``), rows ``[angular; linear]``.
    """
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    kin = kinematics_pass(model, q, qd, qdd)
    _, dv_dq, da_dq, dv_dqd, da_dqd = body_tangents(model, kin, tuple(range(model.nbodies)))
    return tuple(t.transpose(1, 2, 0) for t in (dv_dq, dv_dqd, da_dq, da_dqd))
