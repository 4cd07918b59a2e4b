"""Per-joint math: joint transform, motion subspace, configuration integration.

Joint coordinates (``q``) and velocities (``qd``) per joint type:

* revolute / continuous: angle (1,), angular rate (1,) about ``axis``.
* prismatic: displacement (1,), rate (1,) along ``axis``.
* ball: unit quaternion ``(w, x, y, z)`` (4,); angular velocity in the child frame (3,).
* free: position of the body origin in the parent frame (3,) then its orientation quaternion
  (4,); the body twist ``[angular; linear]`` in the body frame (6,).

For all of these the motion subspace ``S`` is constant in the child frame, so the joint's
velocity-product term ``c_J`` (Featherstone's notation) is zero.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import spatial
from .model import BALL, CONTINUOUS, FREE, JOINT_DIMS, PRISMATIC, REVOLUTE, Model


def joint_transform(joint_type: str, axis, qi):
    """``X_joint_child`` (R (3, 3), p (3,)) of one joint at its coordinates ``qi``."""
    dtype = axis.dtype
    if joint_type in (REVOLUTE, CONTINUOUS):
        return spatial.rotation_about_axis(axis, qi[0]), jnp.zeros(3, dtype)
    if joint_type == PRISMATIC:
        return jnp.eye(3, dtype=dtype), axis * qi[0]
    if joint_type == BALL:
        return spatial.quat_to_matrix(qi), jnp.zeros(3, dtype)
    if joint_type == FREE:
        return spatial.quat_to_matrix(qi[3:7]), qi[0:3]
    raise ValueError(f"unknown joint type {joint_type!r}")


def motion_subspace(joint_type: str, axis):
    """Motion subspace ``S`` (6, nv_joint) in the child frame: joint twist = ``S @ qd_i``."""
    dtype = axis.dtype
    zero3 = jnp.zeros(3, dtype)
    if joint_type in (REVOLUTE, CONTINUOUS):
        return jnp.concatenate([axis, zero3])[:, None]
    if joint_type == PRISMATIC:
        return jnp.concatenate([zero3, axis])[:, None]
    if joint_type == BALL:
        return jnp.concatenate([jnp.eye(3, dtype=dtype), jnp.zeros((3, 3), dtype)])
    if joint_type == FREE:
        return jnp.eye(6, dtype=dtype)
    raise ValueError(f"unknown joint type {joint_type!r}")


def neutral_configuration(model: Model):
    """``q`` (nq,) with every angle and displacement 0 and every quaternion the identity."""
    parts = []
    for jt in model.joint_types:
        nq = JOINT_DIMS[jt][0]
        qi = jnp.zeros(nq, model.dtype)
        if jt == BALL:
            qi = qi.at[0].set(1.0)
        elif jt == FREE:
            qi = qi.at[3].set(1.0)
        parts.append(qi)
    return jnp.concatenate(parts) if parts else jnp.zeros(0, model.dtype)


def random_configuration(model: Model, key, position_range: float = 1.0):
    """A random ``q`` (nq,): 1-dof joints uniform within their limits (``[-pi, pi]`` where
    unlimited), quaternions uniform on SO(3), free-joint positions uniform in
    ``[-position_range, position_range]``."""
    keys = jax.random.split(key, max(model.nbodies, 1))
    parts = []
    for i, jt in enumerate(model.joint_types):
        if jt in (REVOLUTE, CONTINUOUS, PRISMATIC):
            lo = jnp.where(jnp.isfinite(model.q_lower[i]), model.q_lower[i], -jnp.pi)
            hi = jnp.where(jnp.isfinite(model.q_upper[i]), model.q_upper[i], jnp.pi)
            parts.append(jax.random.uniform(keys[i], (1,), model.dtype, lo, hi))
        else:
            k1, k2 = jax.random.split(keys[i])
            quat = jax.random.normal(k1, (4,), model.dtype)
            quat = quat / jnp.linalg.norm(quat)
            if jt == FREE:
                pos = jax.random.uniform(k2, (3,), model.dtype, -position_range, position_range)
                parts.append(jnp.concatenate([pos, quat]))
            else:
                parts.append(quat)
    return jnp.concatenate(parts) if parts else jnp.zeros(0, model.dtype)


def integrate_configuration(model: Model, q, qd, dt):
    """``q`` moved by the velocity ``qd`` for a time ``dt``, keeping quaternions unit.

    1-dof joints: ``q + dt * qd``. Ball: ``quat * exp(dt * omega)`` (exact for constant body
    angular velocity). Free: orientation as ball; position ``p + dt * R @ v`` with ``R`` the
    orientation at the start of the step (so the world-frame linear velocity ``R @ v`` is held
    constant, as MuJoCo's ``mj_integratePos`` does).

    Args:
        q: (nq,) configuration. qd: (nv,) velocity. dt: scalar time step.
    Returns:
        (nq,) the new configuration.
    """
    from .checks import check_state

    q, qd = check_state(model, q=q, qd=qd)
    parts = []
    for i, jt in enumerate(model.joint_types):
        qi, vi = q[model.q_slice(i)], qd[model.v_slice(i)]
        if jt == BALL:
            parts.append(spatial.quat_integrate(qi, vi, dt))
        elif jt == FREE:
            R = spatial.quat_to_matrix(qi[3:7])
            pos = qi[0:3] + dt * (R @ vi[3:6])
            parts.append(jnp.concatenate([pos, spatial.quat_integrate(qi[3:7], vi[0:3], dt)]))
        else:
            parts.append(qi + dt * vi)
    return jnp.concatenate(parts) if parts else q
