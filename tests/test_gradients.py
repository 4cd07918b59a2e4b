"""Derivatives: check_grads (forward and reverse mode against finite differences) with
respect to the state AND the model parameters; finite derivatives at singular-looking
configurations (q = 0, identity quaternions, zero velocity)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from models import get, random_state

import jaxdyn

MODELS = ["mixed_tree"]  # every joint type, free base included


def _state(name, seed=0):
    model = get(name, np.float64)
    return model, [jnp.asarray(x) for x in random_state(model, seed, scale=0.5)]


@pytest.mark.parametrize("name", MODELS)
def test_grads_wrt_state(name):
    model, (q, qd, qdd, tau) = _state(name)
    kw = dict(order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5, eps=1e-6)
    check_grads(jax.jit(lambda q, qd, qdd: jaxdyn.inverse_dynamics(model, q, qd, qdd)),
                (q, qd, qdd), **kw)
    check_grads(jax.jit(lambda q, qd, tau: jaxdyn.forward_dynamics(model, q, qd, tau)),
                (q, qd, tau), **kw)
    check_grads(jax.jit(lambda q: jaxdyn.mass_matrix(model, q)), (q,), **kw)


@pytest.mark.parametrize("name", MODELS)
def test_grads_wrt_model_parameters(name):
    """d/d(mass, com, inertia): what system identification differentiates."""
    model, (q, qd, qdd, tau) = _state(name, 1)

    def with_params(mass, com, inertia):
        return model.replace(mass=mass, com=com, inertia=0.5 * (inertia + inertia.swapaxes(1, 2)))

    params = (model.mass, model.com, model.inertia)
    kw = dict(order=1, modes=["fwd", "rev"], atol=1e-5, rtol=1e-5, eps=1e-6)
    check_grads(jax.jit(lambda *p: jaxdyn.inverse_dynamics(with_params(*p), q, qd, qdd)),
                params, **kw)
    check_grads(jax.jit(lambda *p: jaxdyn.forward_dynamics(with_params(*p), q, qd, tau)),
                params, **kw)
    check_grads(jax.jit(lambda *p: jaxdyn.mass_matrix(with_params(*p), q)), params, **kw)


def test_inverse_dynamics_is_linear_in_inertial_parameters():
    """tau is linear in (mass, mass*com, inertia about the origin): a second-order directional
    derivative along a scaling of all inertial parameters vanishes."""
    model, (q, qd, qdd, _) = _state("mixed_tree", 2)

    def tau_of(s):
        return jaxdyn.inverse_dynamics(
            model.replace(mass=s * model.mass, inertia=s * model.inertia), q, qd, qdd)

    d2 = jax.jacfwd(jax.jacfwd(tau_of))(1.0)
    np.testing.assert_allclose(d2, 0.0, atol=1e-9)


@pytest.mark.parametrize("name", MODELS)
def test_derivatives_finite_at_neutral_configuration(name):
    """q = 0 / identity quaternions / zero velocity: no NaN (sqrt and norm at 0 are classic
    traps), and forward mode equals reverse mode."""
    model = get(name, np.float64)
    q = jaxdyn.neutral_configuration(model)
    zero = jnp.zeros(model.nv)
    for f, args in [
        (lambda q, qd, qdd: jaxdyn.inverse_dynamics(model, q, qd, qdd), (q, zero, zero)),
        (lambda q, qd, tau: jaxdyn.forward_dynamics(model, q, qd, tau), (q, zero, zero)),
        (lambda q: jaxdyn.mass_matrix(model, q), (q,)),
        (lambda q, qd, dt: jaxdyn.integrate_configuration(model, q, qd, dt), (q, zero, 0.1)),
    ]:
        argnums = tuple(range(len(args)))
        fwd = jax.jit(jax.jacfwd(f, argnums=argnums))(*args)
        rev = jax.jit(jax.jacrev(f, argnums=argnums))(*args)
        for a, b in zip(fwd, rev):
            assert np.all(np.isfinite(a)), "NaN/inf derivative at the neutral configuration"
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
