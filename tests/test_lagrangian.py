"""Newton-Euler (RNEA/CRBA) against the Lagrangian computed by autodiff.

The Lagrangian is assembled independently of the recursions: kinetic energy from body
twists, K = sum_i 1/2 V_i^T I_i V_i (+ armature), potential energy from the heights of the
centres of mass, P = -sum_i m_i g . c_i. Joints with quaternions are handled in a local chart
q(delta) = integrate_configuration(q0, delta), where delta lives in the velocity space.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import assert_close
from models import get, random_state

import jaxdyn
from jaxdyn import spatial

# Every joint type (free, revolute, continuous, prismatic, ball, folded fixed) and the seed's
# arm; fixed-base trees are covered by the other reference tests.
MODELS = ("planar_2r", "mixed_tree")


def kinetic_energy(model, q, qd):
    V = jaxdyn.body_velocities(model, q, qd)
    K = 0.5 * jnp.sum(model.armature * qd**2)
    for i in range(model.nbodies):
        I = spatial.spatial_inertia(model.mass[i], model.com[i], model.inertia[i])
        K = K + 0.5 * V[i] @ I @ V[i]
    return K


def potential_energy(model, q):
    R, p = jaxdyn.forward_kinematics(model, q)
    c_world = jnp.einsum("bij,bj->bi", R, model.com) + p
    return -jnp.sum(model.mass * (c_world @ model.gravity))


def velocity_from_qdot(model, q, qdot):
    """Map d/dt q (nq,) to the velocity qd (nv,) (body angular velocity for quaternions)."""
    parts = []
    for i, jt in enumerate(model.joint_types):
        qi, dqi = q[model.q_slice(i)], qdot[model.q_slice(i)]
        if jt == "ball":
            conj = qi * jnp.array([1.0, -1.0, -1.0, -1.0], qi.dtype)
            parts.append(2.0 * spatial.quat_multiply(conj, dqi)[1:] / jnp.dot(qi, qi))
        elif jt == "free":
            quat, dquat = qi[3:7], dqi[3:7]
            conj = quat * jnp.array([1.0, -1.0, -1.0, -1.0], qi.dtype)
            w = 2.0 * spatial.quat_multiply(conj, dquat)[1:] / jnp.dot(quat, quat)
            v = spatial.quat_to_matrix(quat).T @ dqi[0:3]
            parts.append(jnp.concatenate([w, v]))
        else:
            parts.append(dqi)
    return jnp.concatenate(parts)


def euler_lagrange_torques(model, q0, qd, qdd):
    """tau = d/dt dL/d(delta_dot) - dL/d(delta) at delta = 0, for the chart state matching
    (q0, qd, qdd)."""

    def chart(delta):
        return jaxdyn.integrate_configuration(model, q0, delta, 1.0)

    def velocity(delta, delta_dot):
        q, qdot = jax.jvp(chart, (delta,), (delta_dot,))
        return velocity_from_qdot(model, q, qdot)

    def lagrangian(delta, delta_dot):
        q = chart(delta)
        return kinetic_energy(model, q, velocity(delta, delta_dot)) - potential_energy(model, q)

    zero = jnp.zeros(model.nv, qd.dtype)
    # At delta = 0 the chart velocity equals qd (d chart/d delta = identity in body terms).
    delta_dot = qd
    # qdd = d/dt velocity(delta, delta_dot): solve for delta_ddot.
    _, vel_dot_from_delta = jax.jvp(lambda d: velocity(d, delta_dot), (zero,), (delta_dot,))
    delta_ddot = qdd - vel_dot_from_delta  # d velocity / d delta_dot = identity at 0
    dL_ddot = jax.grad(lagrangian, argnums=1)
    _, ddt = jax.jvp(dL_ddot, (zero, delta_dot), (delta_dot, delta_ddot))
    return ddt - jax.grad(lagrangian, argnums=0)(zero, delta_dot)


def _both_sides(model, q, qd, qdd):
    return {
        "tau_el": euler_lagrange_torques(model, q, qd, qdd),
        "tau_rnea": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "hessian_K": jax.hessian(kinetic_energy, argnums=2)(model, q, qd),
        "M": jaxdyn.mass_matrix(model, q),
    }


@pytest.mark.parametrize("name", MODELS)
def test_newton_euler_equals_lagrangian(name, dtype):
    """RNEA == Euler-Lagrange torques, and CRBA's M == the Hessian of K in qd, on a batch of
    random states (one compile per model and dtype)."""
    model = get(name, dtype)
    states = [random_state(model, seed) for seed in range(3)]
    q, qd, qdd = (jnp.asarray(np.stack([s[k] for s in states]), dtype) for k in range(3))
    out = jax.jit(jax.vmap(_both_sides, in_axes=(None, 0, 0, 0)))(model, q, qd, qdd)
    rtol = 1e-4 if dtype == np.float32 else 1e-10
    for b in range(len(states)):
        assert_close(out["tau_rnea"][b], out["tau_el"][b], dtype, rtol=rtol,
                     what=f"{name} RNEA vs Euler-Lagrange")
        assert_close(out["M"][b], out["hessian_K"][b], dtype, rtol=rtol,
                     what=f"{name} M vs d2K/dqd2")


@pytest.mark.parametrize("name", ["planar_2r", "double_pendulum"])
def test_gravity_is_gradient_of_potential_energy(name, dtype):
    """g = dP/dq directly (no chart needed without quaternions)."""
    model = get(name, dtype)
    q = jnp.asarray(random_state(model, 4)[0], dtype)
    assert_close(jaxdyn.gravity_forces(model, q), jax.grad(potential_energy, argnums=1)(model, q),
                 dtype, what=f"{name} g vs dP/dq")
