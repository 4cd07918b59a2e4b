"""Forward kinematics: joint transforms, body poses, body velocities."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import compute, spatial, tree
from .checks import check_state
from .joints import joint_layout, joint_transforms, motion_subspaces
from .model import Model


def parent_transforms(model: Model, q):
    """``X_parent_body`` of every body at ``q`` (Featherstone's Xup):
    (R (nbodies, 3, 3), p (nbodies, 3))."""
    Rj, pj = joint_transforms(model, q, joint_layout(model))
    R0, p0 = model.joint_rotation.astype(Rj.dtype), model.joint_translation.astype(Rj.dtype)
    return spatial.matmul(R0, Rj), spatial.matvec(R0, pj) + p0


def motion_transforms(model: Model, q):
    """The 6x6 motion transforms from each parent's frame to its body's frame at ``q``:
    (nbodies, 6, 6) (``motion_to_child`` as a matrix; its transpose carries wrenches from
    the body to the parent). The recursions use these: one matrix product per step."""
    return jax.vmap(spatial.motion_transform_matrix)(parent_transforms(model, q))


def world_transforms(model: Model, Xup):
    """``X_world_body`` of every body from the parent transforms ``Xup`` (root to leaves)."""
    R, p = Xup
    world = (jnp.eye(3, dtype=R.dtype), jnp.zeros(3, R.dtype))
    return tree.forward_pass(model, lambda X, X_w_parent: spatial.compose(X_w_parent, X),
                             (R, p), world)


@jax.jit
@compute.scoped
def forward_kinematics(model: Model, q):
    """Pose of every body in the world frame.

    Args:
        model: the robot. q: (nq,) configuration.
    Returns:
        (R, p): R (nbodies, 3, 3) maps body-frame vectors to world; p (nbodies, 3) is each body
        frame's origin in the world frame (``X_world_body``).
    """
    q = check_state(model, q=q)
    return world_transforms(model, parent_transforms(model, q))


@jax.jit
@compute.scoped
def frame_poses(model: Model, q):
    """Pose of every named frame (``model.frame_names``) in the world frame.

    Returns:
        (R (nframes, 3, 3), p (nframes, 3)).
    """
    R_b, p_b = forward_kinematics(model, q)
    # The world is the extra body slot at the end.
    R_b = jnp.concatenate([R_b, jnp.eye(3, dtype=R_b.dtype)[None]])
    p_b = jnp.concatenate([p_b, jnp.zeros((1, 3), p_b.dtype)])
    idx = jnp.array([b if b >= 0 else model.nbodies for b in model.frame_bodies], jnp.int32)
    return jax.vmap(spatial.compose)((R_b[idx], p_b[idx]),
                                     (model.frame_rotation, model.frame_translation))


def joint_twists(model: Model, S, qd):
    """Joint twists ``S_i qd_i`` (nbodies, 6) from padded subspaces ``S`` (nbodies, 6, W)."""
    return spatial.matvec(S, joint_layout(model).pad(qd))


@jax.jit
@compute.scoped
def body_velocities(model: Model, q, qd):
    """Twist of every body in its own frame, [angular; linear], shape (nbodies, 6)."""
    q, qd = check_state(model, q=q, qd=qd)
    X = motion_transforms(model, q)
    S = motion_subspaces(model, joint_layout(model)).astype(X.dtype)
    return body_twists(model, X, S, qd)[1]


def body_twists(model: Model, X, S, qd):
    """``(vJ, v)`` (nbodies, 6) each: the joint twists ``S_i qd_i`` and the body twists, body
    frames, from the motion transforms ``X`` and padded subspaces ``S``."""
    vJ = joint_twists(model, S, qd)
    return vJ, propagate_velocities(model, X, vJ)


def propagate_velocities(model: Model, X, vJ):
    """Root to leaves: ``v_i = X_i v_parent + vJ_i`` with X the (nbodies, 6, 6) motion
    transforms."""
    step = lambda x, v_parent: spatial.matvec(x[0], v_parent) + x[1]
    return tree.forward_pass(model, step, (X, vJ), jnp.zeros(6, vJ.dtype))


def reference_poses(model: Model, q):
    """The bodies' poses ``X_ref_body`` (R (nbodies, 3, 3), p (nbodies, 3)) in the frame the
    vectorised kernels (CRBA, Coriolis, regressor, centroidal) work in: world axes, origin at
    body 0's origin, so float32 keeps its digits where the robot is; and that origin (3,) in
    the world."""
    Rw, pw = world_transforms(model, parent_transforms(model, q))
    return (Rw, pw - pw[0]), pw[0]


def dof_axes(model: Model, X_frame_body, S=None):
    """Every dof's motion axis (nv, 6) ``[angular; linear]`` in the frame ``X_frame_body``
    (the bodies' poses in it, e.g. ``reference_poses`` or ``forward_kinematics``) maps body
    motions to; ``S``: the padded subspaces (nbodies, 6, W) (default the model's)."""
    if S is None:
        S = motion_subspaces(model, joint_layout(model)).astype(X_frame_body[0].dtype)
    to_frame = jax.vmap(jax.vmap(spatial.motion_to_parent, in_axes=(None, 1), out_axes=1))
    return dof_columns(model, to_frame(X_frame_body, S))


def dof_columns(model: Model, Y):
    """Per-body padded columns ``Y`` (nbodies, 6, W) as one row per dof (nv, 6)."""
    return Y.transpose(0, 2, 1).reshape(-1, 6)[joint_layout(model).dof_flat]
