"""Gradients of rollouts (jaxdyn.rollout) against finite differences, in forward and reverse
mode, with remat, and in float32. (A module of its own: its compiles are the costliest of the
integration tests, and pytest-xdist places modules on workers.)"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from conftest import assert_close
from test_integrators import _robot, _state

import jaxdyn


def _rollout_loss(model, method, remat=False):
    """A scalar of the whole trajectory: sum of squares of q and qd at every step."""
    def loss(q0, qd0, taus, mass):
        q, qd = jaxdyn.rollout(model.replace(mass=mass), q0, qd0, taus, 0.01,
                               method=method, remat=remat)
        return jnp.sum(q ** 2) + jnp.sum(jnp.sin(qd))
    return loss


def _gradient_case(dtype, seed=2):
    model = _robot("mixed_tree", dtype)
    q0, qd0 = _state(model, seed=seed)
    taus = jnp.asarray(np.random.default_rng(seed).normal(size=(20, model.nv)), dtype)
    return model, (q0, qd0, taus, model.mass)


def _check_against_central_differences(loss, args, grad, jvp=None, directions=3):
    """<grad, t> (and jvp(t)) against central differences of ``loss`` along random ``t``."""
    f = jax.jit(loss)
    rng = np.random.default_rng(0)
    for _ in range(directions):
        t = tuple(jnp.asarray(rng.normal(size=np.shape(x))) for x in args)
        eps = 1e-6
        fd = (f(*(x + eps * d for x, d in zip(args, t)))
              - f(*(x - eps * d for x, d in zip(args, t)))) / (2 * eps)
        rev = sum(jnp.vdot(g, d) for g, d in zip(grad, t))
        scale = max(1.0, abs(float(fd)))
        assert abs(float(rev) - float(fd)) <= 1e-6 * scale, f"grad {rev} != FD {fd}"
        if jvp is not None:
            fwd = jvp(args, t)
            assert abs(float(fwd) - float(fd)) <= 1e-6 * scale, f"jvp {fwd} != FD {fd}"
            assert abs(float(fwd) - float(rev)) <= 1e-10 * scale, f"jvp {fwd} != grad {rev}"


def test_rk4_rollout_gradient_matches_finite_differences():
    """A 20-step RK4 rollout of the floating mixed tree (float64), differentiated in reverse
    mode with respect to the initial state, every torque and the body masses, against central
    differences along random directions of all four at once. (Forward mode is checked on
    the Euler rollout below: RK4's jvp compile would add a third to this module's time.)"""
    model, args = _gradient_case(np.float64)
    loss = _rollout_loss(model, "rk4")
    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(*args)
    _check_against_central_differences(loss, args, grad)


def test_euler_rollout_gradients_fwd_rev_remat_float32():
    """The semi-implicit Euler rollout: grad and jvp against central differences, remat=True
    gives the same gradient, and the float32 gradient agrees with the float64 one."""
    model, args = _gradient_case(np.float64)
    loss = _rollout_loss(model, "semi_implicit_euler")
    grad = jax.jit(jax.grad(loss, argnums=(0, 1, 2, 3)))(*args)
    jvp = jax.jit(lambda args, t: jax.jvp(loss, args, t)[1])
    _check_against_central_differences(loss, args, grad, jvp)
    remat = jax.jit(jax.grad(_rollout_loss(model, "semi_implicit_euler", remat=True),
                             argnums=(0, 1, 2, 3)))(*args)
    model32, args32 = _gradient_case(np.float32)
    grad32 = jax.jit(jax.grad(_rollout_loss(model32, "semi_implicit_euler"),
                              argnums=(0, 1, 2, 3)))(*args32)
    for a, b, c in zip(grad, remat, grad32):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12)
        assert_close(c, a, np.float32, 1e-3, what="float32 gradient")
