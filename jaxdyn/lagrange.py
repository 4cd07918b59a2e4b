"""Energies, the Lagrangian, and the Lagrangian route to the dynamics: Euler-Lagrange torques
and Christoffel symbols by automatic differentiation.

These are the slow, independent reference path (tests check RNEA, CRBA and the Coriolis
matrix against them); use ``inverse_dynamics`` and ``coriolis_matrix`` for speed.

The energies are assembled without the recursions: kinetic energy from the body twists,
``K = sum_i 1/2 V_i^T I_i V_i + 1/2 sum_j armature_j qd_j^2``, potential energy from the
centres of mass, ``P = -sum_i m_i g . c_i``.

Coordinates. Velocities of ball and free joints are body angular velocities and twists, not
derivatives of ``q``. The Lagrangian route works in a local chart around the configuration,
``q(delta) = local_chart(model, q, delta)`` with ``delta`` in the velocity space, where
``d q / d delta = 1`` at ``delta = 0``: 1-dof joints ``q + delta``, ball joints
``quat * exp(delta)``, free joints ``X * exp_SE3(delta)``. In this chart the velocity of a
trajectory through ``delta = 0`` equals ``d delta / dt`` there, and so does its acceleration
(the chart's second-order terms cancel), so the Euler-Lagrange equations and the Christoffel
symbols taken in ``delta`` are those of the model's own velocity coordinates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import compute, spatial
from .checks import check_state
from .dynamics import body_inertias, mass_matrix
from .joint_types import joint_type
from .kinematics import body_velocities, forward_kinematics
from .model import Model


@jax.jit
@compute.scoped
def kinetic_energy(model: Model, q, qd):
    """``K = 1/2 sum_i V_i^T I_i V_i + 1/2 sum_j armature_j qd_j^2`` () from the body twists."""
    q, qd = check_state(model, q=q, qd=qd)
    V = body_velocities(model, q, qd)
    I = body_inertias(model).astype(V.dtype)
    bodies = 0.5 * jnp.sum(V * spatial.matvec(I, V))
    return bodies + 0.5 * jnp.sum(model.armature * qd**2)


@jax.jit
@compute.scoped
def potential_energy(model: Model, q):
    """``P = -sum_i m_i g . c_i`` () with ``c_i`` the centres of mass in the world frame."""
    q = check_state(model, q=q)
    R, p = forward_kinematics(model, q)
    c_world = spatial.matvec(R, model.com.astype(R.dtype)) + p
    return -jnp.sum(model.mass * (c_world @ model.gravity.astype(R.dtype)))


@jax.jit
@compute.scoped
def lagrangian(model: Model, q, qd):
    """``L = K - P`` ()."""
    return kinetic_energy(model, q, qd) - potential_energy(model, q)


def local_chart(model: Model, q, delta):
    """``q(delta)`` (nq,): the configuration ``q`` moved by ``delta`` (nv,) (module notes)."""
    parts = [joint_type(jt).chart(q[model.q_slice(i)], delta[model.v_slice(i)])
             for i, jt in enumerate(model.joint_types)]
    return jnp.concatenate(parts) if parts else q


def velocity_from_qdot(model: Model, q, qdot):
    """The model's velocity (nv,) of a configuration moving at ``d q / dt = qdot`` (nq,):
    body angular velocity for quaternions, body twist for free joints."""
    parts = [joint_type(jt).velocity_from_qdot(q[model.q_slice(i)], qdot[model.q_slice(i)])
             for i, jt in enumerate(model.joint_types)]
    return jnp.concatenate(parts) if parts else qdot


def _chart_lagrangian(model: Model, q0):
    """``L(delta, delta_dot)`` in the local chart at ``q0``, and the chart's velocity map."""

    def velocity(delta, delta_dot):
        q, qdot = jax.jvp(lambda d: local_chart(model, q0, d), (delta,), (delta_dot,))
        return velocity_from_qdot(model, q, qdot)

    def L(delta, delta_dot):
        q = local_chart(model, q0, delta)
        return lagrangian(model, q, velocity(delta, delta_dot))

    return L, velocity


@jax.jit
@compute.scoped
def euler_lagrange_torques(model: Model, q, qd, qdd):
    """``tau = d/dt dL/d qd - dL/d q`` (nv,) by autodiff of the Lagrangian in the local chart:
    an independent, slow reference for ``inverse_dynamics`` (armature included, no ``f_ext``).
    """
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    L, velocity = _chart_lagrangian(model, q)
    zero = jnp.zeros_like(qd)
    # At delta = 0 the chart velocity is delta_dot; its acceleration is delta_ddot plus the
    # chart's velocity-product term, solved for here (zero for this chart; tests check it).
    _, accel_from_chart = jax.jvp(lambda d: velocity(d, qd), (zero,), (qd,))
    delta_ddot = qdd - accel_from_chart
    _, ddt = jax.jvp(jax.grad(L, argnums=1), (zero, qd), (qd, delta_ddot))
    return ddt - jax.grad(L, argnums=0)(zero, qd)


@jax.jit
@compute.scoped
def christoffel_symbols(model: Model, q):
    """Christoffel symbols of the first kind (nv, nv, nv) of the mass matrix:
    ``Gamma[i, j, k] = 1/2 (dM_ij/dq_k + dM_ik/dq_j - dM_jk/dq_i)`` (Lynch & Park, *Modern
    Robotics*, 2017, section 8.1: ``c_i = sum_jk Gamma_ijk qd_j qd_k``), derivatives in the
    local chart (module notes), by autodiff of the CRBA. ``Gamma[i, j, k] == Gamma[i, k, j]``.
    """
    q = check_state(model, q=q)
    _, velocity = _chart_lagrangian(model, q)

    def M_chart(delta):
        # M in the chart's coordinates: J^T M(q(delta)) J, with J = d velocity / d delta_dot.
        J = jax.jacfwd(lambda dd: velocity(delta, dd))(jnp.zeros_like(delta))
        Mc = J.T @ mass_matrix(model, local_chart(model, q, delta)) @ J
        return 0.5 * (Mc + Mc.T)  # exactly symmetric, so that Gamma_ijk == Gamma_ikj exactly

    zero = jnp.zeros(model.nv, jnp.result_type(q, model.dtype))
    dM = jax.jacfwd(M_chart)(zero)  # dM[i, j, k] = dM_ij / d delta_k
    return 0.5 * (dM + jnp.swapaxes(dM, 1, 2) - jnp.transpose(dM, (2, 0, 1)))
