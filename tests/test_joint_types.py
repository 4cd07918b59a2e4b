"""The joint-type table (jaxdyn.joint_types) is self-consistent, type by type: the motion
subspace is the body twist of the transform moving along the chart, the chart's velocity map
inverts it, integrate and difference are inverses, the neutral configuration is the
identity. A new joint type is checked by adding it to the table."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdyn import joint_types
from jaxdyn.joint_types import JOINT_TYPES

TYPES = sorted(JOINT_TYPES)


def _state(jt, seed=0):
    """A random configuration (nq,), velocity (nv,) and unit axis (3,) in float64."""
    key = jax.random.PRNGKey(seed)
    k_q, k_v, k_a = jax.random.split(key, 3)
    with jax.enable_x64():
        q = jt.random(k_q, jnp.float64(-1.0), jnp.float64(1.5), 0.7, jnp.float64)
        v = jax.random.normal(k_v, (jt.nv,), jnp.float64)
        axis = jax.random.normal(k_a, (3,), jnp.float64)
        return q, v, axis / jnp.linalg.norm(axis)


@pytest.mark.parametrize("name", TYPES)
def test_sizes_and_neutral(name):
    jt = JOINT_TYPES[name]
    q, v, axis = _state(jt)
    assert q.shape == (jt.nq,) and jt.subspace(axis).shape == (6, jt.nv)
    assert joint_types.JOINT_DIMS[name] == (jt.nq, jt.nv)
    R, p = jt.transform(axis, jt.neutral(jnp.float64))
    np.testing.assert_allclose(R, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(p, np.zeros(3), atol=1e-15)


@pytest.mark.parametrize("name", TYPES)
def test_subspace_is_the_twist_of_the_transform(name):
    """Moving along the chart at rate v, the child's body twist (R^T Rdot, R^T pdot) is
    S v, and velocity_from_qdot recovers v from dq/dt."""
    jt = JOINT_TYPES[name]
    q, v, axis = _state(jt, seed=1)
    with jax.enable_x64():
        (R, p), (Rdot, pdot) = jax.jvp(lambda t: jt.transform(axis, jt.chart(q, t * v)),
                                       (0.0,), (1.0,))
        _, qdot = jax.jvp(lambda t: jt.chart(q, t * v), (0.0,), (1.0,))
        W = R.T @ Rdot
        twist = np.concatenate([[W[2, 1], W[0, 2], W[1, 0]], R.T @ pdot])
        np.testing.assert_allclose(twist, jt.subspace(axis) @ v, atol=1e-12)
        np.testing.assert_allclose(jt.velocity_from_qdot(q, qdot), v, atol=1e-12)
        np.testing.assert_allclose(jt.chart(q, jnp.zeros(jt.nv)), q, atol=1e-15)


@pytest.mark.parametrize("name", TYPES)
def test_difference_inverts_integrate(name):
    jt = JOINT_TYPES[name]
    q, v, _ = _state(jt, seed=2)
    with jax.enable_x64():
        q1 = jt.integrate(q, v, 0.1)
        np.testing.assert_allclose(jt.difference(q, q1, 0.1), v, atol=1e-12)
        if jt.rotation:
            quat = q1[jt.rotation[0]]
            np.testing.assert_allclose(jnp.linalg.norm(quat), 1.0, atol=1e-14)


def test_loader_names_and_unknown_type():
    assert joint_types.FROM_URDF == {"revolute": "revolute", "continuous": "continuous",
                                     "prismatic": "prismatic"}
    assert joint_types.FROM_MJCF == {"hinge": "revolute", "slide": "prismatic",
                                     "ball": "ball", "free": "free"}
    with pytest.raises(ValueError, match="unknown joint type 'planar'; known: "):
        joint_types.joint_type("planar")
