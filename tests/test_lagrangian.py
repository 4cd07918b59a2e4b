"""Newton-Euler (RNEA/CRBA) against the Lagrangian computed by autodiff
(jaxdyn.lagrange: energies from body twists and centres of mass, Euler-Lagrange torques in a
local chart), and the energies against the seed's closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, random_state, robots, stacked_states

import jaxdyn
from jaxdyn.lagrange import velocity_from_qdot

# Every joint type (free, revolute, continuous, prismatic, ball, folded fixed) and the seed's
# arm; fixed-base trees are covered by the other reference tests.
MODELS = robots("small", "sample")


def _both_sides(model, q, qd, qdd):
    return {
        "tau_el": jaxdyn.euler_lagrange_torques(model, q, qd, qdd),
        "tau_rnea": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "hessian_K": jax.hessian(jaxdyn.kinetic_energy, argnums=2)(model, q, qd),
        "M": jaxdyn.mass_matrix(model, q),
    }


@pytest.mark.parametrize("name", MODELS)
def test_newton_euler_equals_lagrangian(name, dtype):
    """RNEA == Euler-Lagrange torques, and CRBA's M == the Hessian of K in qd, on a batch of
    random states (one compile per model and dtype)."""
    model = get(name, dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)
    out = jax.jit(jax.vmap(_both_sides, in_axes=(None, 0, 0, 0)))(model, q, qd, qdd)
    rtol = 1e-4 if dtype == np.float32 else 1e-10
    for b in range(len(q)):
        assert_close(out["tau_rnea"][b], out["tau_el"][b], dtype, rtol=rtol,
                     what=f"{name} RNEA vs Euler-Lagrange")
        assert_close(out["M"][b], out["hessian_K"][b], dtype, rtol=rtol,
                     what=f"{name} M vs d2K/dqd2")


@pytest.mark.parametrize("name", robots("small", "no_quaternions"))
def test_gravity_is_gradient_of_potential_energy(name, dtype):
    """g = dP/dq directly (no chart needed without quaternions)."""
    model = get(name, dtype)
    q = jnp.asarray(random_state(model, 4)[0], dtype)
    dP_dq = jax.grad(jaxdyn.potential_energy, argnums=1)(model, q)
    assert_close(jaxdyn.gravity_forces(model, q), dP_dq, dtype, what=f"{name} g vs dP/dq")


def test_energies_match_the_seed_closed_forms(dtype):
    """K = K1 + K2 and P = P1 + P2 of the seed's section 8.1.1 (point masses at link ends)."""
    m1, m2, L1, L2, g = 1.3, 0.8, 1.1, 0.7, 9.81
    model = jaxdyn.robots.planar_2r(m1, m2, L1, L2, g=g, dtype=dtype)
    for t1, t2, d1, d2 in np.random.default_rng(0).uniform(-2, 2, size=(4, 4)):
        K = (0.5 * m1 * L1**2 * d1**2 + 0.5 * m2 * ((L1**2 + L2**2 + 2 * L1 * L2 * np.cos(t2))
             * d1**2 + 2 * (L2**2 + L1 * L2 * np.cos(t2)) * d1 * d2 + L2**2 * d2**2))
        P = m1 * g * L1 * np.sin(t1) + m2 * g * (L1 * np.sin(t1) + L2 * np.sin(t1 + t2))
        q, qd = np.array([t1, t2], dtype), np.array([d1, d2], dtype)
        assert_close(jaxdyn.kinetic_energy(model, q, qd), K, dtype, what="K")
        assert_close(jaxdyn.potential_energy(model, q), P, dtype, what="P")
        assert_close(jaxdyn.lagrangian(model, q, qd), K - P, dtype, what="L")


def test_chart_has_no_velocity_product_term():
    """In jaxdyn.local_chart a trajectory through delta = 0 has velocity delta_dot and
    acceleration delta_ddot (no term quadratic in delta_dot), for every joint type: what makes
    the Christoffel symbols in the chart those of the model's velocities."""
    model = get("mixed_tree", np.float64)
    q, qd, _, _ = random_state(model, 1)

    def velocity(delta, delta_dot):
        qq, qdot = jax.jvp(lambda d: jaxdyn.local_chart(model, q, d), (delta,), (delta_dot,))
        return velocity_from_qdot(model, qq, qdot)

    zero = np.zeros(model.nv)
    np.testing.assert_allclose(velocity(zero, qd), qd, atol=1e-12)
    _, accel = jax.jvp(lambda d: velocity(d, qd), (zero,), (qd,))
    np.testing.assert_allclose(accel, 0.0, atol=1e-12)
