"""The seed's planar 2R arm (Modern Robotics section 8.1.1) against its closed forms.

The seed's gravity term has typos ("(m_2 + m_2)" and a missing g); derived here instead:
P = m1 g L1 s1 + m2 g (L1 s1 + L2 s12), so g(theta) = dP/dtheta =
[(m1 + m2) g L1 c1 + m2 g L2 c12, m2 g L2 c12].
"""

import jax
import numpy as np
import pytest
from helpers import assert_close

import jaxdyn

M1, M2, L1, L2, G = 1.3, 0.8, 1.1, 0.7, 9.81


def closed_form(theta, dtheta):
    t1, t2 = theta
    d1, d2 = dtheta
    c2, s2 = np.cos(t2), np.sin(t2)
    c1, c12 = np.cos(t1), np.cos(t1 + t2)
    M = np.array([
        [M1 * L1**2 + M2 * (L1**2 + 2 * L1 * L2 * c2 + L2**2), M2 * (L1 * L2 * c2 + L2**2)],
        [M2 * (L1 * L2 * c2 + L2**2), M2 * L2**2],
    ])
    c = np.array([-M2 * L1 * L2 * s2 * (2 * d1 * d2 + d2**2), M2 * L1 * L2 * d1**2 * s2])
    g = np.array([(M1 + M2) * G * L1 * c1 + M2 * G * L2 * c12, M2 * G * L2 * c12])
    return M, c, g


STATES = [np.random.default_rng(s).uniform(-3, 3, size=(3, 2)) for s in range(5)]
STATES.append(np.array([[0.0, np.pi / 2], [1.0, 1.0], [0.0, 0.0]]))  # the seed's figure 8.2


@pytest.mark.parametrize("state", STATES)
def test_planar_2r_matches_closed_form(state, dtype):
    model = jaxdyn.robots.planar_2r(M1, M2, L1, L2, g=G, dtype=dtype)
    theta, dtheta, ddtheta = state
    M, c, g = closed_form(theta, dtheta)
    q, qd, qdd = (np.asarray(x, dtype) for x in state)
    assert_close(jaxdyn.mass_matrix(model, q), M, dtype, what="M")
    assert_close(jaxdyn.coriolis_forces(model, q, qd), c, dtype, what="c")
    assert_close(jaxdyn.gravity_forces(model, q), g, dtype, what="g")
    assert_close(jaxdyn.bias_forces(model, q, qd), c + g, dtype, what="h")
    assert_close(jaxdyn.inverse_dynamics(model, q, qd, qdd), M @ ddtheta + c + g, dtype,
                 what="tau")
    tau = M @ ddtheta + c + g
    assert_close(jaxdyn.forward_dynamics(model, q, qd, np.asarray(tau, dtype)), ddtheta,
                 dtype, rtol=1e-3 if dtype == np.float32 else None, what="qdd")


def test_planar_2r_end_effector_position():
    model = jaxdyn.robots.planar_2r(M1, M2, L1, L2, dtype=np.float64)
    q = np.array([0.4, -1.2])
    R, p = jaxdyn.frame_poses(model, q)
    ee = p[model.frame_index("end_effector")]
    expected = [L1 * np.cos(q[0]) + L2 * np.cos(q.sum()), L1 * np.sin(q[0]) + L2 * np.sin(q.sum()),
                0.0]
    np.testing.assert_allclose(ee, expected, atol=1e-12)


def test_single_pendulum_period_free_swing():
    """A point-mass pendulum: qdd = -(g / L) sin(theta) (theta from the downward vertical)."""
    b = jaxdyn.ModelBuilder(gravity=(0, 0, -G))
    b.add_body("bob", joint="revolute", axis=(0, 1, 0), mass=2.0, com=(0, 0, -0.5))
    model = b.build(np.float64)
    for theta in (0.0, 0.3, 2.0, -1.0):
        qdd = jax.jit(jaxdyn.forward_dynamics)(model, np.array([theta]), np.zeros(1),
                                               np.zeros(1))
        np.testing.assert_allclose(qdd, [-(G / 0.5) * np.sin(theta)], rtol=1e-12, atol=1e-12)
