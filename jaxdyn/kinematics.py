"""Forward kinematics: joint transforms, body poses, body velocities."""

from __future__ import annotations

import jax.numpy as jnp

from . import spatial, tree
from .checks import check_state
from .joints import joint_transform, motion_subspace
from .model import Model


def parent_transforms(model: Model, q):
    """Per body ``X_parent_body`` at ``q``: a list of (R (3, 3), p (3,)) (Featherstone's Xup)."""
    out = []
    for i, jt in enumerate(model.joint_types):
        X_joint = joint_transform(jt, model.joint_axis[i], q[model.q_slice(i)])
        out.append(spatial.compose((model.joint_rotation[i], model.joint_translation[i]), X_joint))
    return out


def motion_subspaces(model: Model):
    """Per body motion subspace ``S`` (6, nv_i) in the body frame."""
    return [motion_subspace(jt, model.joint_axis[i]) for i, jt in enumerate(model.joint_types)]


def world_transforms(model: Model, Xup):
    """``X_world_body`` per body (list of (R, p)) from the parent transforms ``Xup``."""
    dtype = model.dtype
    world = (jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype))
    return tree.forward_pass(model, lambda i, X_w_parent: spatial.compose(X_w_parent, Xup[i]), world)


def forward_kinematics(model: Model, q):
    """Pose of every body in the world frame.

    Args:
        model: the robot. q: (nq,) configuration.
    Returns:
        (R, p): R (nbodies, 3, 3) maps body-frame vectors to world; p (nbodies, 3) is each body
        frame's origin in the world frame (``X_world_body``).
    """
    q = check_state(model, q=q)
    X = world_transforms(model, parent_transforms(model, q))
    return jnp.stack([x[0] for x in X]), jnp.stack([x[1] for x in X])


def frame_poses(model: Model, q):
    """Pose of every named frame (``model.frame_names``) in the world frame.

    Returns:
        (R (nframes, 3, 3), p (nframes, 3)).
    """
    R_b, p_b = forward_kinematics(model, q)
    dtype = R_b.dtype
    Rs, ps = [], []
    for k, b in enumerate(model.frame_bodies):
        X_b_f = (model.frame_rotation[k], model.frame_translation[k])
        X_w_b = (jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype)) if b < 0 else (R_b[b], p_b[b])
        R, p = spatial.compose(X_w_b, X_b_f)
        Rs.append(R)
        ps.append(p)
    return jnp.stack(Rs), jnp.stack(ps)


def body_velocities(model: Model, q, qd):
    """Twist of every body in its own frame, [angular; linear], shape (nbodies, 6)."""
    q, qd = check_state(model, q=q, qd=qd)
    Xup = parent_transforms(model, q)
    S = motion_subspaces(model)

    def step(i, v_parent):
        return spatial.motion_to_child(Xup[i], v_parent) + S[i] @ qd[model.v_slice(i)]

    v = tree.forward_pass(model, step, jnp.zeros(6, dtype=jnp.result_type(q, model.dtype)))
    return jnp.stack(v)
