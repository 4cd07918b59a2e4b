"""Gradients of rollouts (jaxdyn.rollout) against finite differences, in forward and reverse
mode, with remat, and in float32. (A module of its own: its compiles are the costliest of the
integration tests, and pytest-xdist places modules on workers.)"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, check_derivatives, initial_state, undamped

import jaxdyn


def _rollout_loss(model, method, remat=False):
    """A scalar of the whole trajectory: sum of squares of q and qd at every step."""
    def loss(q0, qd0, taus, mass):
        q, qd = jaxdyn.rollout(model.replace(mass=mass), q0, qd0, taus, 0.01,
                               method=method, remat=remat)
        return jnp.sum(q ** 2) + jnp.sum(jnp.sin(qd))
    return loss


def _gradient_case(dtype, seed=2):
    model = undamped("mixed_tree", dtype)
    q0, qd0 = initial_state(model, seed=seed)
    taus = jnp.asarray(np.random.default_rng(seed).normal(size=(20, model.nv)), dtype)
    return model, (q0, qd0, taus, model.mass)


@pytest.mark.slow
def test_rk4_rollout_gradient_matches_finite_differences():
    """A 20-step RK4 rollout of the floating mixed tree (float64), differentiated in reverse
    mode with respect to the initial state, every torque and the body masses, against central
    differences along random directions of all four at once. (Forward mode is checked on
    the Euler rollout below: RK4's jvp compile would add a third to this module's time.)"""
    model, args = _gradient_case(np.float64)
    check_derivatives(_rollout_loss(model, "rk4"), args, modes=("rev",), directions=3)


def test_euler_rollout_gradients_fwd_rev():
    """The semi-implicit Euler rollout: jvp and vjp against central differences and each
    other."""
    model, args = _gradient_case(np.float64)
    check_derivatives(_rollout_loss(model, "semi_implicit_euler"), args, directions=3)


@pytest.mark.slow
def test_euler_rollout_gradient_with_remat_and_in_float32():
    """remat=True gives the same gradient, and the float32 gradient agrees with float64."""
    grads = {}
    for dtype, remat in ((np.float64, False), (np.float64, True), (np.float32, False)):
        model, args = _gradient_case(dtype)
        loss = _rollout_loss(model, "semi_implicit_euler", remat=remat)
        grads[dtype, remat] = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(*args)
    for a, b, c in zip(grads[np.float64, False], grads[np.float64, True],
                       grads[np.float32, False]):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)
        assert_close(c, a, np.float32, 1e-3, what="float32 gradient")
