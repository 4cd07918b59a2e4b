"""Jacobians, velocities and accelerations of bodies and frames.

A *target* is a body name or a frame name (``model.frame_names``: every URDF link, including
those folded by fixed joints, and added frames), optionally moved by a point ``offset`` (3,)
given in the target's own coordinates. Its twist ``V = J(q) qd`` (6,) ``[angular; linear]`` is
expressed in one of three ways (Pinocchio's names):

* ``"local"``: in the target frame, about its origin (body Jacobian).
* ``"world"``: in world coordinates, about the world origin (spatial Jacobian).
* ``"local_world_aligned"``: world-aligned axes at the target's origin; the linear part is
  the velocity of the target point in the world, and ``point_jacobian`` is its (3, nv) block.

``frame_acceleration`` is the time derivative of ``frame_velocity`` in the same expression;
with ``qdd = 0`` it is ``Jdot qd`` (``jacobian_dot_times_qd``). Velocities of free and ball
joints are the model's body twists (``jaxdyn.spatial``), so ``J`` maps ``qd`` as is.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import compute, spatial, tree
from . import kinematics_derivatives as KD
from .checks import check_state
from .dynamics import body_motion
from .kinematics import dof_axes, parent_transforms, world_transforms
from .model import Model, unknown_name

REFERENCES = ("local", "world", "local_world_aligned")


def _resolve(model: Model, target: str):
    """(body index or -1 for the world, R (3, 3), p (3,)) of ``target`` in its body."""
    if not isinstance(target, str):
        raise TypeError(f"target must be a body or frame name (str), got {type(target)}")
    dtype = model.joint_rotation.dtype
    if target in model.body_names:
        return model.body_names.index(target), jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype)
    if target in model.frame_names:
        k = model.frame_names.index(target)
        return model.frame_bodies[k], model.frame_rotation[k], model.frame_translation[k]
    raise unknown_name(model, target, ("body", "frame"))


def _check_reference(reference: str):
    if reference not in REFERENCES:
        raise ValueError(f"reference must be one of {REFERENCES}, got {reference!r}")


def _target_pose(model, Xw, target, offset):
    """(body index, X_world_target, X_body_target) with the offset applied."""
    b, R_bt, p_bt = _resolve(model, target)
    dtype = Xw[0].dtype
    R_bt, p_bt = R_bt.astype(dtype), p_bt.astype(dtype)
    if offset is not None:
        offset = jnp.asarray(offset, dtype)
        if offset.shape != (3,):
            raise ValueError(f"offset must have shape (3,), got {offset.shape}")
        p_bt = p_bt + spatial.matvec(R_bt, offset)
    X_bt = (R_bt, p_bt)
    if b < 0:
        return b, X_bt, X_bt
    return b, spatial.compose((Xw[0][b], Xw[1][b]), X_bt), X_bt


def _express(V_local, R_wt, X_wt, reference):
    """A twist or its derivative given in the target frame, in ``reference``."""
    if reference == "local":
        return V_local
    if reference == "world":
        return spatial.motion_to_parent(X_wt, V_local)
    return jnp.concatenate([spatial.matvec(R_wt, V_local[:3]), spatial.matvec(R_wt, V_local[3:])])


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_jacobian(model: Model, q, target: str, offset=None,
                   reference: str = "local_world_aligned"):
    """Jacobian ``J`` (6, nv) of ``target`` (module notes): ``V = J qd``, ``[angular;
    linear]``, in ``reference``."""
    _check_reference(reference)
    q = check_state(model, q=q)
    Xw = world_transforms(model, parent_transforms(model, q))
    b, X_wt, _ = _target_pose(model, Xw, target, offset)
    if b < 0:
        return jnp.zeros((6, model.nv), Xw[0].dtype)
    moves = tree.dof_support(model)[:, b]  # the dof moves the target's body
    J_world = jnp.where(jnp.asarray(moves)[:, None], dof_axes(model, Xw), 0.0)  # (nv, 6)
    to_local = jax.vmap(spatial.motion_to_child, in_axes=(None, 0))
    J_local = to_local(X_wt, J_world)
    return jax.vmap(_express, in_axes=(0, None, None, None))(J_local, X_wt[0], X_wt,
                                                             reference).T


@functools.partial(jax.jit, static_argnames=("target",))
@compute.scoped
def point_jacobian(model: Model, q, target: str, offset=None):
    """Jacobian (3, nv) of the world velocity of the target point: ``pdot = J qd``."""
    return frame_jacobian(model, q, target, offset, "local_world_aligned")[3:]


def _target_motion(model, q, qd, qdd, target, offset):
    """(twist, spatial acceleration) of the target, both in its own frame, and X_world_target."""
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    Xw = world_transforms(model, parent_transforms(model, q))
    b, X_wt, X_bt = _target_pose(model, Xw, target, offset)
    dtype = Xw[0].dtype
    if b < 0:
        return jnp.zeros(6, dtype), jnp.zeros(6, dtype), X_wt
    _, _, v, a = body_motion(model, q, qd, qdd, gravity=jnp.zeros(3, dtype))
    # Frames fixed on the same body: twists and spatial accelerations transform alike.
    return spatial.motion_to_child(X_bt, v[b]), spatial.motion_to_child(X_bt, a[b]), X_wt


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_velocity(model: Model, q, qd, target: str, offset=None,
                   reference: str = "local_world_aligned"):
    """Twist ``J qd`` (6,) of ``target`` in ``reference``."""
    _check_reference(reference)
    V, _, X_wt = _target_motion(model, q, qd, jnp.zeros_like(jnp.asarray(qd)), target, offset)
    return _express(V, X_wt[0], X_wt, reference)


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_acceleration(model: Model, q, qd, qdd, target: str, offset=None,
                       reference: str = "local_world_aligned"):
    """``d/dt frame_velocity`` (6,) of ``target`` in ``reference`` (``J qdd + Jdot qd``).

    ``"local"`` and ``"world"`` give the spatial acceleration in those coordinates; for
    ``"local_world_aligned"`` the linear part is the classical acceleration of the point in
    the world (``pddot``), e.g. the centripetal and Coriolis accelerations of figure 8.2
    of Lynch & Park, *Modern Robotics* (2017).
    """
    _check_reference(reference)
    V, A, X_wt = _target_motion(model, q, qd, qdd, target, offset)
    if reference == "local_world_aligned":
        # d/dt (R w, R v) = (R dw, R (dv + w x v)) with (w, v), (dw, dv) in the target frame.
        A = A.at[3:].add(spatial.cross(V[:3], V[3:]))
    return _express(A, X_wt[0], X_wt, reference)


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def jacobian_dot_times_qd(model: Model, q, qd, target: str, offset=None,
                          reference: str = "local_world_aligned"):
    """``Jdot qd`` (6,): the target's acceleration at ``qdd = 0``."""
    zero = jnp.zeros_like(jnp.asarray(qd))
    return frame_acceleration(model, q, qd, zero, target, offset, reference)




def _frame_motion(X_bt, reference):
    """``(X_world_body, v, a) -> (V, A)`` of a frame fixed at ``X_bt`` on a body with world
    twist ``v`` and spatial acceleration ``a`` (``jaxdyn.kinematics_derivatives``), in
    ``reference`` (``frame_velocity``, ``frame_acceleration``)."""

    def motion(R, p, v, a):
        X_wt = spatial.compose((R, p), X_bt)
        V, A = spatial.motion_to_child(X_wt, v), spatial.motion_to_child(X_wt, a)
        if reference == "local_world_aligned":
            A = A.at[3:].add(spatial.cross(V[:3], V[3:]))
        return _express(V, X_wt[0], X_wt, reference), _express(A, X_wt[0], X_wt, reference)

    return motion


def _frame_derivatives(model, q, qd, qdd, target, offset, reference):
    """``(dV/dq, dA/dq, dV/dqd, dA/dqd)`` (nv, 6) each: the analytical derivatives
    (``jaxdyn.kinematics_derivatives``) of the target's twist and acceleration."""
    kin = KD.kinematics_pass(model, q, qd, qdd)
    b, _, X_bt = _target_pose(model, (kin.R, kin.p), target, offset)
    if b < 0:
        zero = jnp.zeros((model.nv, 6), kin.S.dtype)
        return zero, zero, zero, zero
    dX, dv_dq, da_dq, dv_dqd, da_dqd = (t[:, 0] for t in KD.body_tangents(model, kin, (b,)))
    R, p = kin.placement(b)
    dR, dp = jax.vmap(KD.placement_tangent, in_axes=(None, 0))((R, p), dX)
    motion = _frame_motion(X_bt, reference)
    primals = (R, p, kin.v[b], kin.a[b])
    dV_dq, dA_dq = KD.along(motion, primals, (dR, dp, dv_dq, da_dq))
    still = jnp.zeros_like(dR), jnp.zeros_like(dp)
    dV_dqd, dA_dqd = KD.along(motion, primals, (*still, dv_dqd, da_dqd))
    return dV_dq, dA_dq, dV_dqd, dA_dqd


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_velocity_derivatives(model: Model, q, qd, target: str, offset=None,
                               reference: str = "local_world_aligned"):
    """``(dV/dq, dV/dqd)``, each (6, nv), of ``frame_velocity`` (``dq`` in the tangent space of
    ``q``; ``dV/dqd`` is the frame Jacobian): Pinocchio's ``getFrameVelocityDerivatives``
    (rows ``[angular; linear]`` here, ``[linear; angular]`` there), from the analytical
    kinematics derivatives (``jaxdyn.kinematics_derivatives``). For
    ``"local_world_aligned"`` Pinocchio's ``dV/dq`` is the world one moved to the frame's
    origin, leaving out the origin's own motion: this one, the derivative of
    ``frame_velocity``, adds ``w x dp/dq`` to its linear rows (tests/test_frame_derivatives.py)."""
    _check_reference(reference)
    q, qd = check_state(model, q=q, qd=qd)
    dV_dq, _, dV_dqd, _ = _frame_derivatives(model, q, qd, jnp.zeros_like(qd), target, offset,
                                             reference)
    return dV_dq.T, dV_dqd.T


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_acceleration_derivatives(model: Model, q, qd, qdd, target: str, offset=None,
                                   reference: str = "local_world_aligned"):
    """``(dA/dq, dA/dqd, dA/dqdd)``, each (6, nv), of ``frame_acceleration`` (``dq`` in the
    tangent space of ``q``; ``dA/dqdd`` is the frame Jacobian), from the analytical
    kinematics derivatives. For ``"local"`` and ``"world"`` this is Pinocchio's
    ``getFrameAccelerationDerivatives``; for ``"local_world_aligned"`` jaxdyn's acceleration
    is the derivative of the world-aligned twist (its linear part the classical acceleration),
    Pinocchio's the spatial acceleration with world axes, so the two differ there."""
    _check_reference(reference)
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    _, dA_dq, dV_dqd, dA_dqd = _frame_derivatives(model, q, qd, qdd, target, offset, reference)
    return dA_dq.T, dA_dqd.T, dV_dqd.T
