"""One table of joint types: everything jaxdyn knows about a joint type, in one class each.

Each type gives its sizes and the math of one joint (no model):

* ``nq``, ``nv``: coordinates and velocities. ``transform(axis, q)``: ``X_joint_child``
  (R (3, 3), p (3,)); ``subspace(axis)``: the motion subspace ``S`` (6, nv) in the child
  frame (constant for every type here, so the joint's velocity-product term is zero).
* ``neutral(dtype)``, ``random(key, lower, upper, position_range, dtype)``: configurations.
* ``integrate(q, v, dt)`` and ``difference(q0, q1, dt)``: the explicit step
  ``jaxdyn.integrate_configuration`` takes and its inverse.
* ``chart(q, delta)``: the local chart of ``jaxdyn.local_chart`` (``delta`` (nv,)), and
  ``velocity_from_qdot(q, qdot)``: the velocity of a configuration moving at ``qdot`` (nq,).
* ``urdf``: the URDF ``<joint type>`` it loads from (None: none); ``mjcf``: the MuJoCo joint
  type it is written as and read from; ``limited``: it has position limits (``q_lower``,
  ``q_upper``); ``unit``: of its coordinate, for messages; ``rotation``: where a quaternion
  joint's orientation sits, ``(q slice, v slice)`` of the unit quaternion and its 3 body
  angular rates (None for 1-dof joints).

Coordinates and velocities:

* revolute / continuous: angle (1,), rate (1,) about ``axis``;
* prismatic: displacement (1,), rate (1,) along ``axis``;
* ball: unit quaternion ``(w, x, y, z)`` (4,); angular velocity in the child frame (3,);
* free: position of the body origin in the parent frame (3,) then its orientation quaternion
  (4,); the body twist ``[angular; linear]`` in the body frame (6,).

A new joint type is one class here and one entry in ``JOINT_TYPES``; the kernels, loaders
and configuration functions read this table.
"""

from __future__ import annotations

from types import MappingProxyType

import jax
import jax.numpy as jnp

from . import spatial

REVOLUTE = "revolute"
CONTINUOUS = "continuous"
PRISMATIC = "prismatic"
BALL = "ball"
FREE = "free"
#: Not a joint type of a Model: loaders and the builder fold fixed joints away.
FIXED = "fixed"


def _rotation_rate(quat0, quat1, dt):
    """Body-frame angular velocity (3,) that turns ``quat0`` into ``quat1`` in ``dt``."""
    return spatial.quat_log(spatial.quat_multiply(spatial.quat_conjugate(quat0), quat1)) / dt


def _angular_velocity(quat, dquat):
    """Body angular velocity (3,) of a (not necessarily unit) quaternion moving at ``dquat``."""
    conj = jnp.array([1.0, -1.0, -1.0, -1.0], quat.dtype)
    return 2.0 * spatial.quat_multiply(quat * conj, dquat)[1:] / jnp.dot(quat, quat)


def _random_quaternion(key, dtype):
    quat = jax.random.normal(key, (4,), dtype)
    return quat / jnp.linalg.norm(quat)


def _se3_exp_translation(phi, rho):
    """``V(phi) rho``, the translation of ``exp_SE3((phi, rho))``, as its series to third
    order (every derivative at 0 that the chart's users take is exact)."""
    a = spatial.cross(phi, rho)
    return rho + 0.5 * a + spatial.cross(phi, a) / 6.0


class JointType:
    """A 1-dof joint's defaults (Euclidean coordinate); subclasses override (module notes)."""

    name: str
    nq = 1
    nv = 1
    urdf: str | None = None
    mjcf: str
    limited = True
    unit = "rad"
    rotation: tuple[slice, slice] | None = None

    def transform(self, axis, q):
        raise NotImplementedError

    def subspace(self, axis):
        raise NotImplementedError

    def neutral(self, dtype):
        return jnp.zeros(self.nq, dtype)

    def random(self, key, lower, upper, position_range, dtype):
        """Uniform within the limits intersected with ``[-r, r]`` (``r``: pi for angles,
        ``position_range`` for displacements); the limits alone where that is empty (URDFs
        often write "unlimited" as +-1e16)."""
        r = position_range if self.unit == "m" else jnp.pi
        clo, chi = jnp.maximum(lower, -r), jnp.minimum(upper, r)
        lo, hi = jnp.where(clo <= chi, clo, lower), jnp.where(clo <= chi, chi, upper)
        return jax.random.uniform(key, (1,), dtype, lo, hi)

    def integrate(self, q, v, dt):
        return q + dt * v

    def difference(self, q0, q1, dt):
        return (q1 - q0) / dt

    def chart(self, q, delta):
        return q + delta

    def velocity_from_qdot(self, q, qdot):
        return qdot

    def __repr__(self):
        return f"JointType({self.name!r}, nq={self.nq}, nv={self.nv})"


class Revolute(JointType):
    """Rotation about ``axis`` (the angle is limited)."""

    name, urdf, mjcf = REVOLUTE, "revolute", "hinge"

    def transform(self, axis, q):
        return spatial.rotation_about_axis(axis, q[0]), jnp.zeros(3, axis.dtype)

    def subspace(self, axis):
        return jnp.concatenate([axis, jnp.zeros(3, axis.dtype)])[:, None]


class Continuous(Revolute):
    """Rotation about ``axis`` without limits."""

    name, urdf, mjcf = CONTINUOUS, "continuous", "hinge"
    limited = False


class Prismatic(JointType):
    """Translation along ``axis``."""

    name, urdf, mjcf = PRISMATIC, "prismatic", "slide"
    unit = "m"

    def transform(self, axis, q):
        return jnp.eye(3, dtype=axis.dtype), axis * q[0]

    def subspace(self, axis):
        return jnp.concatenate([jnp.zeros(3, axis.dtype), axis])[:, None]


class Ball(JointType):
    """Any rotation: a unit quaternion and the body angular velocity."""

    name, mjcf = BALL, "ball"
    nq, nv = 4, 3
    limited = False
    rotation = (slice(0, 4), slice(0, 3))

    def transform(self, axis, q):
        return spatial.quat_to_matrix(q), jnp.zeros(3, axis.dtype)

    def subspace(self, axis):
        return jnp.concatenate([jnp.eye(3, dtype=axis.dtype), jnp.zeros((3, 3), axis.dtype)])

    def neutral(self, dtype):
        return jnp.zeros(4, dtype).at[0].set(1.0)

    def random(self, key, lower, upper, position_range, dtype):
        """Uniform on SO(3) (the same draw as a free joint's orientation)."""
        return _random_quaternion(jax.random.split(key)[0], dtype)

    def integrate(self, q, v, dt):
        """``quat * exp(dt * omega)``: exact for a constant body angular velocity."""
        return spatial.quat_integrate(q, v, dt)

    def difference(self, q0, q1, dt):
        """``log(q0^-1 q1) / dt`` (the shorter rotation)."""
        return _rotation_rate(q0, q1, dt)

    def chart(self, q, delta):
        return spatial.quat_multiply(q, spatial.quat_exp(delta))

    def velocity_from_qdot(self, q, qdot):
        return _angular_velocity(q, qdot)


class Free(JointType):
    """A floating body: position and orientation in the parent, the body twist."""

    name, mjcf = FREE, "free"
    nq, nv = 7, 6
    limited = False
    unit = "m"
    rotation = (slice(3, 7), slice(0, 3))

    def transform(self, axis, q):
        return spatial.quat_to_matrix(q[3:7]), q[0:3]

    def subspace(self, axis):
        return jnp.eye(6, dtype=axis.dtype)

    def neutral(self, dtype):
        return jnp.zeros(7, dtype).at[3].set(1.0)

    def random(self, key, lower, upper, position_range, dtype):
        """Position uniform in ``[-position_range, position_range]^3``, orientation uniform
        on SO(3)."""
        k_rot, k_pos = jax.random.split(key)
        pos = jax.random.uniform(k_pos, (3,), dtype, -position_range, position_range)
        return jnp.concatenate([pos, _random_quaternion(k_rot, dtype)])

    def integrate(self, q, v, dt):
        """Orientation as a ball joint; position ``p + dt R v`` with ``R`` the orientation
        at the start (the world linear velocity ``R v`` held, as MuJoCo's
        ``mj_integratePos``)."""
        R = spatial.quat_to_matrix(q[3:7])
        return jnp.concatenate([q[0:3] + dt * (R @ v[3:6]),
                                spatial.quat_integrate(q[3:7], v[0:3], dt)])

    def difference(self, q0, q1, dt):
        """Angular part as a ball joint; linear ``R0^T (p1 - p0) / dt`` (this SO(3) x R^3
        step's inverse, not an SE(3) logarithm)."""
        R0 = spatial.quat_to_matrix(q0[3:7])
        return jnp.concatenate([_rotation_rate(q0[3:7], q1[3:7], dt),
                                R0.T @ (q1[0:3] - q0[0:3]) / dt])

    def chart(self, q, delta):
        """``q * exp_SE3(delta)`` (translation to third order: ``_se3_exp_translation``)."""
        quat = q[3:7]
        R = spatial.quat_to_matrix(quat)
        pos = q[0:3] + spatial.matvec(R, _se3_exp_translation(delta[:3], delta[3:]))
        return jnp.concatenate([pos, spatial.quat_multiply(quat, spatial.quat_exp(delta[:3]))])

    def velocity_from_qdot(self, q, qdot):
        v = spatial.matvec(spatial.quat_to_matrix(q[3:7]).T, qdot[0:3])
        return jnp.concatenate([_angular_velocity(q[3:7], qdot[3:7]), v])


#: The joint types a Model body may have, by name.
JOINT_TYPES = MappingProxyType({t.name: t for t in (Revolute(), Continuous(), Prismatic(),
                                                    Ball(), Free())})

#: ``(nq, nv)`` of each joint type.
JOINT_DIMS = MappingProxyType({name: (t.nq, t.nv) for name, t in JOINT_TYPES.items()})

#: URDF ``<joint type>`` -> joint type (``fixed`` is folded away; others are not supported).
FROM_URDF = MappingProxyType({t.urdf: name for name, t in JOINT_TYPES.items() if t.urdf})

#: MuJoCo joint type -> joint type (the first listed: a MuJoCo hinge becomes ``revolute``,
#: with or without limits).
FROM_MJCF = MappingProxyType({t.mjcf: name for name, t in reversed(JOINT_TYPES.items())})


def joint_type(name: str) -> JointType:
    """The table entry of ``name``; a ``ValueError`` names the known types otherwise."""
    try:
        return JOINT_TYPES[name]
    except KeyError:
        raise ValueError(f"unknown joint type {name!r}; known: {sorted(JOINT_TYPES)}") from None
