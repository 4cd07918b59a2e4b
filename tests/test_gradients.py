"""Derivatives: forward and reverse mode against central differences
(``helpers.check_derivatives``) with respect to the state AND the model parameters; finite
derivatives at singular-looking configurations (q = 0, identity quaternions, zero velocity)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import check_derivatives
from kernel_registry import call
from kernel_registry import names as kernel_names
from models import get, random_state, robots

import jaxdyn

MODELS = robots("all_joints")  # every joint type, free base included


def _state(name, seed=0):
    model = get(name, np.float64)
    return model, [jnp.asarray(x) for x in random_state(model, seed, scale=0.5)]


@pytest.mark.parametrize("name", MODELS)
def test_grads_wrt_state(name):
    model, (q, qd, qdd, tau) = _state(name)
    check_derivatives(lambda q, qd, qdd: jaxdyn.inverse_dynamics(model, q, qd, qdd),
                      (q, qd, qdd))
    check_derivatives(lambda q, qd, tau: jaxdyn.forward_dynamics(model, q, qd, tau),
                      (q, qd, tau))
    check_derivatives(lambda q: jaxdyn.mass_matrix(model, q), (q,))


@pytest.mark.parametrize("name", MODELS)
def test_grads_wrt_model_parameters(name):
    """d/d(mass, com, inertia): what system identification differentiates."""
    model, (q, qd, qdd, tau) = _state(name, 1)

    def with_params(mass, com, inertia):
        return model.replace(mass=mass, com=com, inertia=0.5 * (inertia + inertia.swapaxes(1, 2)))

    params = (model.mass, model.com, model.inertia)
    check_derivatives(lambda *p: jaxdyn.inverse_dynamics(with_params(*p), q, qd, qdd), params)
    check_derivatives(lambda *p: jaxdyn.forward_dynamics(with_params(*p), q, qd, tau), params)
    check_derivatives(lambda *p: jaxdyn.mass_matrix(with_params(*p), q), params)


def test_inverse_dynamics_is_linear_in_inertial_parameters():
    """tau is linear in (mass, mass*com, inertia about the origin): a second-order directional
    derivative along a scaling of all inertial parameters vanishes."""
    model, (q, qd, qdd, _) = _state("mixed_tree", 2)

    def tau_of(s):
        return jaxdyn.inverse_dynamics(
            model.replace(mass=s * model.mass, inertia=s * model.inertia), q, qd, qdd)

    d2 = jax.jacfwd(jax.jacfwd(tau_of))(1.0)
    np.testing.assert_allclose(d2, 0.0, atol=1e-9)


def _all_kernels(model, q, qd, a, f_ext, dt):
    """Every output of the registry's ``singular`` kernels (with ``f_ext`` where they take
    it), flattened into one vector (``a``: qdd for ID, tau for FD)."""
    state = {"q": q, "qd": qd, "qdd": a, "tau": a, "f_ext": f_ext, "dt": dt}
    outs = [call(k, model, state, f_ext=True) for k in kernel_names("singular")]
    return jnp.concatenate([jnp.ravel(x) for x in jax.tree_util.tree_leaves(outs)])


def _singular_states(model, rng):
    """(name, q, qd) at the configurations where sqrt, norm, atan2 and divisions hide NaNs."""
    def q_with(one_dof, quat):
        parts = []
        for jt in model.joint_types:
            if jt == "free":
                parts.append(np.concatenate([[0.1, -0.2, 0.3], quat]))
            elif jt == "ball":
                parts.append(np.asarray(quat))
            else:
                parts.append([one_dof])
        return np.concatenate(parts)

    eps = 1e-7
    near_minus_one = np.array([-1.0, eps, -eps, eps]) / np.linalg.norm([1, eps, eps, eps])
    near_identity = np.array([1.0, 1e-9, 0.0, 0.0])
    random_quat = rng.standard_normal(4)
    random_quat /= np.linalg.norm(random_quat)
    zero, moving = np.zeros(model.nv), rng.standard_normal(model.nv)
    return [
        ("zero_q_zero_velocity", q_with(0.0, [1, 0, 0, 0]), zero),
        ("zero_q_moving", q_with(0.0, [1, 0, 0, 0]), moving),
        ("angles_pi", q_with(np.pi, random_quat), moving),
        ("quaternion_minus_one", q_with(0.0, [-1, 0, 0, 0]), zero),
        ("quaternion_near_minus_one", q_with(0.3, near_minus_one), 1e-9 * moving),
        ("quaternion_near_identity", q_with(-0.2, near_identity), zero),
        ("tiny_velocity", q_with(0.5, random_quat), 1e-12 * moving),
    ]


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [np.float32, np.float64], ids=["float32", "float64"])
def test_derivatives_finite_at_singular_configurations(dtype):
    """d(every public kernel)/d(model, q, qd, qdd or tau, f_ext, dt) is finite, in forward and
    reverse mode, at q = 0, joint angles of pi, quaternions -1, near -1 and near the
    identity, and zero or tiny velocities.

    Forward mode: a JVP along a dense random tangent of every input; reverse mode: a VJP of
    a dense random cotangent. A NaN anywhere in the Jacobian reaches both (NaN times a nonzero
    entry), and the two agree: <u, J t> == <J^T u, t> (float64; float32 reverse mode only).
    """
    model = get("mixed_tree", dtype)
    rng = np.random.default_rng(0)
    cases = _singular_states(model, rng)
    zero_a = np.zeros(model.nv)
    f_ext = 0.1 * rng.standard_normal((model.nbodies, 6))

    def tangent_like(x):
        return jnp.asarray(rng.standard_normal(np.shape(x)), dtype)

    # float32 runs reverse mode only (its forward-mode compile is the suite's costliest); the
    # guarded branches are the same code in both dtypes, and float64 checks both modes.
    both_modes = dtype == np.float64

    def check(q, qd):
        args = (model, jnp.asarray(q, dtype), jnp.asarray(qd, dtype), jnp.asarray(zero_a, dtype),
                jnp.asarray(f_ext, dtype), jnp.asarray(0.01, dtype))
        t = jax.tree_util.tree_map(tangent_like, args)
        u = tangent_like(np.zeros(jax.eval_shape(_all_kernels, *args).shape))
        jt = _jvp(args, t)[1] if both_modes else None
        return jt, u, _vjp(args, u), t

    for name, q, qd in cases:
        jt, u, jtu, t = check(q, qd)
        for path, leaf in jax.tree_util.tree_leaves_with_path(jtu):
            assert np.all(np.isfinite(leaf)), (
                f"{name}: reverse-mode derivative w.r.t. argument{jax.tree_util.keystr(path)} "
                "not finite")
        if not both_modes:
            continue
        assert np.all(np.isfinite(jt)), f"{name}: forward-mode derivative not finite"
        lhs = float(jnp.vdot(u, jt))
        rhs = float(sum(jnp.vdot(a, b) for a, b in zip(jax.tree_util.tree_leaves(jtu),
                                                         jax.tree_util.tree_leaves(t))))
        tol = 1e-9 if dtype == np.float64 else 1e-3
        assert abs(lhs - rhs) <= tol * max(1.0, abs(lhs)), f"{name}: <u, J t> {lhs} != {rhs}"


@jax.jit
def _jvp(args, tangents):
    return jax.jvp(_all_kernels, args, tangents)


@jax.jit
def _vjp(args, cotangent):
    _, pullback = jax.vjp(_all_kernels, *args)
    return pullback(cotangent)
