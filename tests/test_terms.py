"""The terms of tau = M qdd + C qd + g on every test robot: the O(nv^2) Coriolis matrix
against coriolis_forces (RNEA), the passivity property of the seed's Proposition 8.1, the
Christoffel symbols (autodiff of the CRBA), Mdot against autodiff, and the 2R closed form."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, robot, robots, stacked_states

import jaxdyn

ROBOTS = robots("small") + robots("arm")


def _terms(model, q, qd):
    C = jaxdyn.coriolis_matrix(model, q, qd)
    Gamma = jaxdyn.christoffel_symbols(model, q)
    Mdot_autodiff = jax.jvp(lambda e: jaxdyn.mass_matrix(model, jaxdyn.local_chart(
        model, q, e * qd)), (jnp.zeros((), qd.dtype),), (jnp.ones((), qd.dtype),))[1]
    return {"C": C, "c": jaxdyn.coriolis_forces(model, q, qd), "Gamma": Gamma,
            "Mdot": jaxdyn.mass_matrix_time_derivative(model, q, qd),
            "Mdot_autodiff": Mdot_autodiff}


_batched_terms = jax.jit(jax.vmap(_terms, in_axes=(None, 0, 0)))


@pytest.mark.parametrize("name", ROBOTS)
def test_coriolis_matrix_properties(name, dtype):
    model = get(name, dtype)
    q, qd, _, _ = stacked_states(model, range(3), dtype)
    out = _batched_terms(model, q, qd)
    for b in range(len(q)):
        t = {k: np.asarray(v[b], np.float64) for k, v in out.items()}
        C, Gamma, w = t["C"], t["Gamma"], np.asarray(qd[b], np.float64)
        assert_close(C @ w, t["c"], dtype, what=f"{name}: C qd == coriolis_forces")
        skew = t["Mdot"] - 2 * C
        assert_close(skew + skew.T, np.zeros_like(skew), dtype,
                     what=f"{name}: Mdot - 2C skew-symmetric")
        assert_close(t["Mdot"], t["Mdot_autodiff"], dtype, what=f"{name}: Mdot vs autodiff")
        np.testing.assert_array_equal(Gamma, np.swapaxes(Gamma, 1, 2))  # Gamma_ijk == Gamma_ikj
        assert_close(np.einsum("ijk,j,k->i", Gamma, w, w), t["c"], dtype,
                     what=f"{name}: sum Gamma_ijk qd_j qd_k == c")
        if "one_dof" in robot(name).capabilities:  # then C = sum_k Gamma_ijk qd_k
            assert_close(C, np.einsum("ijk,k->ij", Gamma, w), dtype,
                         what=f"{name}: C == Christoffel C")


def test_coriolis_matrix_2r_closed_form(dtype):
    """The seed's 2R: C = m2 L1 L2 s2 [[-qd2, -(qd1 + qd2)], [qd1, 0]] (from its c and the
    Christoffel symbols), and Gamma's nonzero entries."""
    m1, m2, L1, L2 = 1.3, 0.8, 1.1, 0.7
    model = jaxdyn.robots.planar_2r(m1, m2, L1, L2, dtype=dtype)
    for t2, d1, d2 in np.random.default_rng(1).uniform(-2, 2, size=(4, 3)):
        h = m2 * L1 * L2 * np.sin(t2)
        C = h * np.array([[-d2, -(d1 + d2)], [d1, 0.0]])
        q, qd = np.array([0.3, t2], dtype), np.array([d1, d2], dtype)
        assert_close(jaxdyn.coriolis_matrix(model, q, qd), C, dtype, what="C")
        Gamma = np.zeros((2, 2, 2))
        Gamma[0, 0, 1] = Gamma[0, 1, 0] = Gamma[0, 1, 1] = -h
        Gamma[1, 0, 0] = h
        assert_close(jaxdyn.christoffel_symbols(model, q), Gamma, dtype, what="Gamma")
