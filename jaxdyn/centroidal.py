"""Centroidal dynamics: the centre of mass, the centroidal momentum and its rate, and the
"mixed" velocity representation of a floating base.

Frames: everything is in world axes, spatial vectors ``[angular; linear]``. The centroidal
momentum ``h_G = A_G(q) qd`` (6,) is the robot's spatial momentum about its centre of mass
``c``: angular momentum about ``c``, then linear momentum ``m cdot``.

How (no autodiff; every quantity as in the CRBA, in a world-aligned frame at body 0's origin,
so float32 keeps its digits where the robot is): with ``I_i`` the bodies' spatial inertias in
that frame, ``IC_b`` their subtree sums and ``s_k`` the axis of dof ``k``, column ``k`` of
the momentum matrix about the frame's origin is ``IC_b(k) s_k`` (Orin & Goswami's centroidal
momentum matrix); moved to ``c``: ``A_G = [1, -[c]x; 0, 1] A_O``. Its rate at ``qdd = 0``,
``dA_G qd``, is the same move of the sum of the bodies' net wrenches ``I_i a_i + v_i x* I_i
v_i`` at ``qdd = 0`` without gravity (the move's own rate adds ``cdot x m cdot = 0``).
``I_G`` is the sum of the ``I_i`` about ``c``. The Jacobian of a subtree's centre of mass has
column ``lin(IC s_k) / m_subtree``, ``IC`` the composite inertia of the deeper of dof ``k``'s
body and the subtree's root.

Mixed representation (most legged-robot code): a free joint's velocity as the linear velocity
of the body origin in world axes and the angular velocity in world (``angular="world"``) or
body (``angular="body"``) axes, instead of jaxdyn's body twist; ``to_mixed_*`` and
``from_mixed_*`` convert velocities, accelerations and generalised forces (forces so that
the power ``tau . qd`` is the same in both).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, spatial, tree
from .checks import check_state
from .dynamics import body_inertias, body_motion
from .joints import free_joints
from .kinematics import dof_axes, joint_layout, reference_poses
from .model import Model

ANGULAR = ("world", "body")


def _frames(model: Model, q):
    """Bodies' poses in the reference frame (world axes, origin at body 0's origin), that
    origin in the world, the bodies' inertias (nbodies, 6, 6) in the reference frame and the
    dof axes (nv, 6)."""
    X_ref, origin = reference_poses(model, q)
    I = jax.vmap(spatial.inertia_to_parent)(X_ref, body_inertias(model).astype(origin.dtype))
    return X_ref, origin, I, dof_axes(model, X_ref)


def _checked_frames(model: Model, q, body: str | None):
    """``(b, origin, I, s)``: ``body``'s index (None: the whole robot) and ``_frames``'s
    origin, inertias and dof axes at the checked ``q``."""
    q = check_state(model, q=q)
    b = _body_index(model, body)
    _, origin, I, s = _frames(model, q)
    return b, origin, I, s


def _com_of(I):
    """(mass, centre of mass) of a spatial inertia ``[[I_o, [h]x], [[h]x^T, m 1]]``."""
    m = I[3, 3]
    h = jnp.stack([I[2, 4], I[0, 5], I[1, 3]])  # [h]x = [[0, -h3, h2], [h3, 0, -h1], ...]
    return m, h / m


def _move_to(c, f):
    """A momentum or wrench ``[angular; linear]`` (about the reference origin) about ``c``."""
    return jnp.concatenate([f[..., :3] - jnp.cross(c, f[..., 3:]), f[..., 3:]], axis=-1)


def _body_index(model: Model, body: str | None):
    if body is None:
        return None
    return model.body_index(body)


@jax.jit
@compute.scoped
def total_mass(model: Model):
    """The robot's mass () (the sum over its bodies)."""
    return jnp.sum(model.mass)


@functools.partial(jax.jit, static_argnames=("body",))
@compute.scoped
def center_of_mass(model: Model, q, body: str | None = None):
    """Centre of mass (3,) in the world, of the robot or of the subtree of ``body``."""
    b, origin, I, _ = _checked_frames(model, q, body)
    IC = jnp.sum(I, axis=0) if b is None else tree.subtree_sums(model, I)[b]
    return _com_of(IC)[1] + origin


@functools.partial(jax.jit, static_argnames=("body",))
@compute.scoped
def com_jacobian(model: Model, q, body: str | None = None):
    """``J_c`` (3, nv): ``cdot = J_c qd``, of the robot or of the subtree of ``body``."""
    b, _, I, s = _checked_frames(model, q, body)
    IC = tree.subtree_sums(model, I)
    dof_body = joint_layout(model).dof_body
    if b is None:  # every body: the root subtrees' sums
        deeper = IC[dof_body]
        m = jnp.sum(model.mass).astype(I.dtype)
        moves = np.ones(model.nv, bool)
    else:
        below = tree.ancestor_mask(model)[b, dof_body]  # the dof's body is b or below it
        above = tree.dof_support(model)[:, b]  # the dof's body is b or an ancestor of b
        deeper = jnp.where(jnp.asarray(below)[:, None, None], IC[dof_body], IC[b][None])
        m = IC[b][3, 3]
        moves = below | above
    cols = jnp.einsum("kij,kj->ki", deeper, s)[:, 3:]
    return jnp.where(jnp.asarray(moves)[:, None], cols, 0.0).T / m


@functools.partial(jax.jit, static_argnames=("body",))
@compute.scoped
def center_of_mass_velocity(model: Model, q, qd, body: str | None = None):
    """``cdot`` (3,) in the world, of the robot or of the subtree of ``body``."""
    q, qd = check_state(model, q=q, qd=qd)
    return com_jacobian(model, q, body) @ qd


@jax.jit
@compute.scoped
def centroidal_momentum_matrix(model: Model, q):
    """``A_G`` (6, nv): ``h_G = A_G qd``, the momentum about the centre of mass, world axes,
    ``[angular; linear]`` (module notes)."""
    q = check_state(model, q=q)
    _, _, I, s = _frames(model, q)
    IC = tree.subtree_sums(model, I)
    A_O = jnp.einsum("kij,kj->ik", IC[joint_layout(model).dof_body], s)  # (6, nv)
    c = _com_of(jnp.sum(I, axis=0))[1]
    return _move_to(c, A_O.T).T


@jax.jit
@compute.scoped
def centroidal_momentum(model: Model, q, qd):
    """``h_G`` (6,): angular momentum about the centre of mass and linear momentum, world
    axes."""
    q, qd = check_state(model, q=q, qd=qd)
    return centroidal_momentum_matrix(model, q) @ qd


@jax.jit
@compute.scoped
def centroidal_momentum_rate_bias(model: Model, q, qd):
    """``dA_G/dt qd`` (6,): ``d h_G / dt = A_G qdd + dA_G/dt qd``."""
    q, qd = check_state(model, q=q, qd=qd)
    X_ref, _, I_ref, _ = _frames(model, q)
    zero = jnp.zeros_like(qd)
    _, _, v, a = body_motion(model, q, qd, zero, gravity=jnp.zeros(3, qd.dtype))
    I = body_inertias(model).astype(v.dtype)
    f = jnp.einsum("bij,bj->bi", I, a) + jax.vmap(spatial.cross_force)(
        v, jnp.einsum("bij,bj->bi", I, v))
    f_ref = jax.vmap(spatial.force_to_parent)(X_ref, f)
    c = _com_of(jnp.sum(I_ref, axis=0))[1]
    return _move_to(c, jnp.sum(f_ref, axis=0))


@jax.jit
@compute.scoped
def centroidal_inertia(model: Model, q):
    """``I_G`` (6, 6): the composite inertia of the whole robot about its centre of mass,
    world axes, ``[[I_c, 0], [0, m 1]]``."""
    q = check_state(model, q=q)
    _, _, I, _ = _frames(model, q)
    total = jnp.sum(I, axis=0)
    m, c = _com_of(total)
    I_c = total[:3, :3] - m * (jnp.dot(c, c) * jnp.eye(3, dtype=c.dtype) - jnp.outer(c, c))
    z = jnp.zeros((3, 3), c.dtype)
    return jnp.block([[I_c, z], [z, m * jnp.eye(3, dtype=c.dtype)]])


# ---- the mixed representation of free joints ----------------------------------------------


def _check_angular(angular):
    if angular not in ANGULAR:
        raise ValueError(f"angular must be one of {ANGULAR}, got {angular!r}")


def _free_rotations(model: Model, q):
    """(velocity offset, R world-from-body) of every free joint (rotation in its parent: for
    a free root, in the world)."""
    return [(sv.start, model.joint_rotation[i].astype(q.dtype)
             @ spatial.quat_to_matrix(q[sq][3:7])) for i, sq, sv in free_joints(model)]


def _rotate(model, q, x, angular, inverse=False):
    """Free joints' 6-blocks of ``x``: linear always rotated to (from) world axes, angular too
    when ``angular == "world"``."""
    for o, R in _free_rotations(model, q):
        M = R.T if inverse else R
        w, lin = x[o:o + 3], x[o + 3:o + 6]
        x = x.at[o + 3:o + 6].set(M @ lin)
        if angular == "world":
            x = x.at[o:o + 3].set(M @ w)
    return x


def _convert(model, q, x, kind: str, angular: str, inverse: bool = False):
    """Checked ``_rotate`` of a velocity or force (``kind``: ``"qd"`` or ``"tau"``): a free
    joint's velocity and its dual force take the same rotation (orthogonal)."""
    _check_angular(angular)
    q, x = check_state(model, **{"q": q, kind: x})
    return _rotate(model, q, x, angular, inverse)


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def to_mixed_velocity(model: Model, q, qd, angular: str = "world"):
    """``qd`` with every free joint's body twist replaced by (angular velocity in ``angular``
    axes, linear velocity of the body origin in world axes)."""
    return _convert(model, q, qd, "qd", angular)


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def from_mixed_velocity(model: Model, q, qd_mixed, angular: str = "world"):
    """Inverse of ``to_mixed_velocity``."""
    return _convert(model, q, qd_mixed, "qd", angular, inverse=True)


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def to_mixed_acceleration(model: Model, q, qd, qdd, angular: str = "world"):
    """The time derivative of ``to_mixed_velocity``: free joints' linear part ``R (vdot +
    w x v)``, angular ``R wdot`` (world axes; ``w x w = 0``) or ``wdot`` (body axes)."""
    _check_angular(angular)
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    for o, _ in _free_rotations(model, q):
        w, v = qd[o:o + 3], qd[o + 3:o + 6]
        qdd = qdd.at[o + 3:o + 6].add(jnp.cross(w, v))
    return _rotate(model, q, qdd, angular)


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def from_mixed_acceleration(model: Model, q, qd, qdd_mixed, angular: str = "world"):
    """Inverse of ``to_mixed_acceleration`` at ``(q, qd)`` (``qd`` jaxdyn's velocity)."""
    _check_angular(angular)
    q, qd, qdd_mixed = check_state(model, q=q, qd=qd, qdd=qdd_mixed)
    qdd = _rotate(model, q, qdd_mixed, angular, inverse=True)
    for o, _ in _free_rotations(model, q):
        w, v = qd[o:o + 3], qd[o + 3:o + 6]
        qdd = qdd.at[o + 3:o + 6].add(-jnp.cross(w, v))
    return qdd


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def to_mixed_force(model: Model, q, tau, angular: str = "world"):
    """Generalised forces dual to ``to_mixed_velocity`` (``tau_mixed . qd_mixed == tau .
    qd``): a free joint's [torque; force] in the same axes as its mixed velocity."""
    return _convert(model, q, tau, "tau", angular)


@functools.partial(jax.jit, static_argnames=("angular",))
@compute.scoped
def from_mixed_force(model: Model, q, tau_mixed, angular: str = "world"):
    """Inverse of ``to_mixed_force``."""
    return _convert(model, q, tau_mixed, "tau", angular, inverse=True)


__all__ = ["total_mass", "center_of_mass", "center_of_mass_velocity", "com_jacobian",
           "centroidal_momentum_matrix", "centroidal_momentum", "centroidal_momentum_rate_bias",
           "centroidal_inertia", "to_mixed_velocity", "from_mixed_velocity",
           "to_mixed_acceleration", "from_mixed_acceleration", "to_mixed_force",
           "from_mixed_force"]
