"""A model's joints together: the padded joint space (``JointLayout``), every body's joint
transform and motion subspace, and configurations (neutral, random, integrate, difference).

The math of one joint of each type lives in ``jaxdyn.joint_types`` (coordinates, velocities
and conventions are listed there); the functions here apply it to all bodies, grouped by
type.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, spatial
from .joint_types import FREE, JOINT_DIMS, joint_type
from .model import Model


def joint_transform(joint_type_name: str, axis, qi):
    """``X_joint_child`` (R (3, 3), p (3,)) of one joint at its coordinates ``qi``."""
    return joint_type(joint_type_name).transform(axis, qi)


def motion_subspace(joint_type_name: str, axis):
    """Motion subspace ``S`` (6, nv_joint) in the child frame: joint twist = ``S @ qd_i``."""
    return joint_type(joint_type_name).subspace(axis)


class JointLayout:
    """Static index maps for the padded joint space: every body gets ``width`` velocity
    columns (the model's largest joint nv); unused columns point at a zero slot.

    Attributes (NumPy, static):
        width: W = max nv over joints.
        v_index: (nbodies, W) index into ``concat(qd, [0])`` of each column.
        column_mask: (nbodies, W) True for real columns.
        dof_flat: (nv,) index of each dof in the flattened (nbodies * W) padded vector.
        dof_body: (nv,) the body each dof moves.
        groups: {joint_type: (bodies (k,), q_index (k, nq_type))}.
    """

    def __init__(self, joint_types: tuple[str, ...]):
        nq_per = [JOINT_DIMS[t][0] for t in joint_types]
        dims = [JOINT_DIMS[t][1] for t in joint_types]
        q_offsets = np.cumsum([0] + nq_per)[:-1]
        v_offsets = np.cumsum([0] + dims)[:-1]
        nb, nv = len(joint_types), int(sum(dims))
        self.width = W = max(dims) if dims else 1
        self.v_index = np.full((nb, W), nv, dtype=np.int32)
        self.column_mask = np.zeros((nb, W), dtype=bool)
        self.dof_flat = np.zeros(nv, dtype=np.int32)
        self.dof_body = np.zeros(nv, dtype=np.int32)
        for i, n in enumerate(dims):
            o = int(v_offsets[i])
            self.v_index[i, :n] = np.arange(o, o + n)
            self.column_mask[i, :n] = True
            self.dof_flat[o:o + n] = i * W + np.arange(n)
            self.dof_body[o:o + n] = i
        self.groups = {}
        for jt in dict.fromkeys(joint_types):
            bodies = np.array([i for i, t in enumerate(joint_types) if t == jt], np.int32)
            q_index = np.array([np.arange(q_offsets[i], q_offsets[i] + JOINT_DIMS[jt][0])
                                for i in bodies], np.int32)
            self.groups[jt] = (bodies, q_index)

    def pad(self, x):
        """(nv,) velocity-space vector to (nbodies, W) columns."""
        return jnp.concatenate([x, jnp.zeros(1, x.dtype)])[self.v_index]

    def unpad(self, x_padded):
        """(nbodies, W) columns back to the (nv,) vector."""
        return x_padded.reshape(-1)[self.dof_flat]


_layout = functools.lru_cache(maxsize=256)(JointLayout)


def joint_layout(model: Model) -> JointLayout:
    """The model's padded joint-space index maps (cached per joint-type tuple)."""
    return _layout(model.joint_types)


def free_joints(model: Model) -> list[tuple[int, slice, slice]]:
    """(body, q slice, v slice) of every free joint."""
    return [(i, model.q_slice(i), model.v_slice(i))
            for i, jt in enumerate(model.joint_types) if jt == FREE]


def joint_transforms(model: Model, q, layout: JointLayout):
    """``X_joint_child`` of every body at ``q``: (R (nbodies, 3, 3), p (nbodies, 3)),
    computed per joint type for all bodies of that type at once."""
    nb = model.nbodies
    dtype = jnp.result_type(q, model.dtype)
    R = jnp.zeros((nb, 3, 3), dtype)
    p = jnp.zeros((nb, 3), dtype)
    for jt, (bodies, q_index) in layout.groups.items():
        Rg, pg = jax.vmap(lambda a, qi, jt=jt: joint_transform(jt, a, qi))(
            model.joint_axis[bodies].astype(dtype), q[q_index])
        R = R.at[bodies].set(Rg)
        p = p.at[bodies].set(pg)
    return R, p


def motion_subspaces(model: Model, layout: JointLayout):
    """Padded motion subspaces ``S`` (nbodies, 6, W) in the body frames (zero columns where
    a joint has fewer than W dofs)."""
    nb, W = model.nbodies, layout.width
    S = jnp.zeros((nb, 6, W), model.dtype)
    for jt, (bodies, _) in layout.groups.items():
        Sg = jax.vmap(lambda a, jt=jt: motion_subspace(jt, a))(model.joint_axis[bodies])
        S = S.at[bodies, :, : Sg.shape[-1]].set(Sg)
    return S


def _per_joint(model: Model, parts):
    """The per-joint pieces concatenated in ``q`` or ``qd`` order."""
    return jnp.concatenate(parts) if parts else jnp.zeros(0, model.dtype)


def neutral_configuration(model: Model):
    """``q`` (nq,) with every angle and displacement 0 and every quaternion the identity."""
    return _per_joint(model, [joint_type(jt).neutral(model.dtype) for jt in model.joint_types])


def random_configuration(model: Model, key, position_range: float = 1.0):
    """A random ``q`` (nq,): 1-dof joints uniform within their limits intersected with
    ``[-pi, pi]`` (revolute, continuous) or ``[-position_range, position_range]`` (prismatic;
    the limits alone where the intersection is empty: URDFs often write "unlimited" as
    +-1e16), quaternions uniform on SO(3), free-joint positions uniform in
    ``[-position_range, position_range]``."""
    keys = jax.random.split(key, max(model.nbodies, 1))
    return _per_joint(model, [
        joint_type(jt).random(keys[i], model.q_lower[i], model.q_upper[i], position_range,
                              model.dtype)
        for i, jt in enumerate(model.joint_types)])


@jax.jit
@compute.scoped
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
    return _per_joint(model, [
        joint_type(jt).integrate(q[model.q_slice(i)], qd[model.v_slice(i)], dt)
        for i, jt in enumerate(model.joint_types)])


@jax.jit
@compute.scoped
def difference_configuration(model: Model, q0, q1, dt):
    """The velocity that ``integrate_configuration`` turns ``q0`` into ``q1`` with in ``dt``:
    ``integrate_configuration(model, q0, difference_configuration(model, q0, q1, dt), dt) ==
    q1``. (Pinocchio's ``difference`` divided by ``dt`` for 1-dof and ball joints; for free
    joints it inverts this module's SO(3) x R^3 step, not an SE(3) exponential.)

    1-dof joints: ``(q1 - q0) / dt``. Ball: ``log(q0^-1 q1) / dt`` (the shorter rotation).
    Free: angular part as ball; linear ``R0^T (p1 - p0) / dt`` with ``R0`` the orientation in
    ``q0``.

    Args:
        q0, q1: (nq,) configurations. dt: scalar time (nonzero).
    Returns:
        (nv,) velocity.
    """
    from .checks import check_vector

    q0 = check_vector(model, "q0", q0, model.nq, "nq")
    q1 = check_vector(model, "q1", q1, model.nq, "nq")
    return _per_joint(model, [
        joint_type(jt).difference(q0[model.q_slice(i)], q1[model.q_slice(i)], dt)
        for i, jt in enumerate(model.joint_types)])


# --------------------------------------------------------------------------------------------
# MuJoCo's velocity coordinates: a free joint's linear velocity in the world frame


def world_velocity(model: Model, q, qd):
    """MuJoCo's ``qvel`` coordinates in jaxdyn's dof order: ``qd`` (nv,) with every free
    joint's body-frame linear velocity ``v`` replaced by ``R v`` (the world-frame velocity of
    the body origin)."""
    for _, sq, sv in free_joints(model):
        R = spatial.quat_to_matrix(q[sq][3:7])
        qd = qd.at[sv.start + 3:sv.stop].set(R @ qd[sv][3:6])
    return qd


def body_velocity(model: Model, q, w):
    """Inverse of ``world_velocity`` at ``q``."""
    for _, sq, sv in free_joints(model):
        R = spatial.quat_to_matrix(q[sq][3:7])
        w = w.at[sv.start + 3:sv.stop].set(R.T @ w[sv][3:6])
    return w


def world_acceleration(model: Model, q, qd, qdd):
    """Time derivative of ``world_velocity``: free joints' linear part ``R (vdot + w x v)``."""
    for _, sq, sv in free_joints(model):
        R = spatial.quat_to_matrix(q[sq][3:7])
        w, v = qd[sv][0:3], qd[sv][3:6]
        qdd = qdd.at[sv.start + 3:sv.stop].set(R @ (qdd[sv][3:6] + jnp.cross(w, v)))
    return qdd


def body_acceleration(model: Model, q, qd, wdot):
    """Inverse of ``world_acceleration`` at ``(q, qd)``."""
    for _, sq, sv in free_joints(model):
        R = spatial.quat_to_matrix(q[sq][3:7])
        w, v = qd[sv][0:3], qd[sv][3:6]
        wdot = wdot.at[sv.start + 3:sv.stop].set(R.T @ wdot[sv][3:6] - jnp.cross(w, v))
    return wdot


def world_velocity_matrix(model: Model, q):
    """``W`` (nv, nv) with ``world_velocity(model, q, qd) == W @ qd``: the identity with each
    free joint's rotation ``R`` on its linear dofs (orthogonal, so ``W^-1 = W^T``)."""
    dtype = jnp.result_type(q, model.dtype)
    W = jnp.eye(model.nv, dtype=dtype)
    for _, sq, sv in free_joints(model):
        R = spatial.quat_to_matrix(q[sq][3:7])
        W = W.at[sv.start + 3:sv.stop, sv.start + 3:sv.stop].set(R)
    return W

