"""inverse_dynamics_derivatives and forward_dynamics_derivatives against autodiff straight
through the kernels (RNEA and ABA), against Pinocchio's computeRNEADerivatives /
computeABADerivatives, and float32 against float64."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import get, pinocchio_model, random_state, robots
from reference import PinocchioMap

import jaxdyn


@jax.jit
def _autodiff(model, q, qd, qdd, tau, f_ext):
    """The reference: jacfwd straight through RNEA and ABA, in (tangent of q, qd, qdd/tau)."""

    def jac(f, x):
        g = lambda dq, qd, x: f(model, jaxdyn.integrate_configuration(model, q, dq, 1.0), qd, x,
                                f_ext)
        return jax.jacfwd(g, argnums=(0, 1, 2))(jnp.zeros_like(qd), qd, x)

    return jac(jaxdyn.inverse_dynamics, qdd), jac(jaxdyn.forward_dynamics, tau)


@pytest.mark.parametrize("name", robots("small", "sample"))
def test_match_autodiff_through_the_kernels(name):
    model = get(name, np.float64)
    for seed in range(2):
        q, qd, qdd, tau = random_state(model, seed)
        f_ext = np.random.default_rng(seed).normal(size=(model.nbodies, 6))
        ref_id, ref_fd = _autodiff(model, q, qd, qdd, tau, f_ext)
        ours = jaxdyn.inverse_dynamics_derivatives(model, q, qd, qdd, f_ext)
        for a, b, what in zip(ours, ref_id, ("dq", "dqd", "dqdd")):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9, err_msg=f"dtau/{what}")
        ours = jaxdyn.forward_dynamics_derivatives(model, q, qd, tau, f_ext)
        for a, b, what in zip(ours, ref_fd, ("dq", "dqd", "dtau")):
            np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8, err_msg=f"dqdd/{what}")


def test_float32_matches_float64():
    m64 = get("mixed_tree", np.float64)
    m32 = m64.astype(np.float32)
    q, qd, qdd, tau = random_state(m64, 4)
    for fn, x in ((jaxdyn.inverse_dynamics_derivatives, qdd),
                  (jaxdyn.forward_dynamics_derivatives, tau)):
        hi = fn(m64, q, qd, x)
        lo = fn(m32, *(np.float32(a) for a in (q, qd, x)))
        for a, b in zip(lo, hi):
            assert a.dtype == jnp.float32
            err = np.max(np.abs(np.asarray(a, float) - b)) / np.max(np.abs(b))
            assert err < 1e-4, err


@pytest.mark.parametrize("name", robots("pinocchio", "urdf", "sample"))
def test_match_pinocchio(name):
    pin = pytest.importorskip("pinocchio")
    model = get(name)
    pm_model = pinocchio_model(name)
    pm = PinocchioMap(model, pm_model)
    data = pm_model.createData()
    sym = lambda A: np.triu(A) + np.triu(A, 1).T
    rnea = lambda q, v, a: (pin.computeRNEADerivatives(pm_model, data, q, v, a),
                            (data.dtau_dq, data.dtau_dv, sym(data.M)))[1]
    aba = lambda q, v, tau: (pin.computeABADerivatives(pm_model, data, q, v, tau),
                             (data.ddq_dq, data.ddq_dv, sym(data.Minv)))[1]
    cases = ((jaxdyn.inverse_dynamics_derivatives, rnea, ("dq", "dqd", "dqdd"), "dtau", 1e-9),
             (jaxdyn.forward_dynamics_derivatives, aba, ("dq", "dqd", "dtau"), "dqdd", 1e-8))
    for seed in range(2):
        q, qd, qdd, tau = random_state(model, seed)
        for ours_fn, pin_fn, names, of, tol in cases:
            last = qdd if of == "dtau" else tau
            ours = ours_fn(model, q, qd, last)
            ref = pin_fn(pm.q(q), pm.v(qd), pm.v(last))
            for a, b, what in zip(ours, ref, names):
                np.testing.assert_allclose(a, pm.matrix(b), rtol=tol, atol=tol,
                                           err_msg=f"{of}/{what}")
