"""The chain kernels (jaxdyn.kernels, issue 15) against the general ones (jaxdyn.dynamics'
``_*_general``, checked against Pinocchio and MuJoCo elsewhere) on trees that exercise every
path of jaxdyn.chains: branches at the root, mid-chain and at a free base, chains of one body,
prismatic and revolute joints mixed in one chain, two free bodies, external wrenches and
armature. Plus the scalar algebra's transforms against the 6x6 matrices."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, random_inertia, random_state, robots, stacked_states

import jaxdyn
from jaxdyn import chains, dynamics, kernels, soa, spatial

#: Trees that exercise every path of jaxdyn.chains (models.chain_tree).
KINDS = robots("chain_paths")


@pytest.mark.parametrize("kind", KINDS)
def test_chain_kernels_match_general_kernels(kind, dtype):
    model = get(kind, dtype)
    assert kernels.supports(model)
    f_ext = np.random.default_rng(1).normal(size=(model.nbodies, 6))
    for seed in range(2):
        q, qd, qdd, tau = random_state(model, seed)
        args = [jnp.asarray(x, dtype) for x in (q, qd, qdd, tau)]
        q, qd, qdd, tau = args
        fe = jnp.asarray(f_ext, dtype)
        assert_close(jax.jit(kernels.rnea)(model, q, qd, qdd, fe),
                     jax.jit(dynamics.rnea_general)(model, q, qd, qdd, fe), dtype, what="rnea")
        assert_close(jax.jit(kernels.crba)(model, q) + jnp.diag(model.armature),
                     jax.jit(dynamics.mass_matrix_general)(model, q), dtype, what="crba")
        assert_close(jax.jit(kernels.aba)(model, q, qd, tau, fe),
                     jax.jit(dynamics.forward_dynamics_general)(model, q, qd, tau, fe), dtype,
                     rtol=50 * (1e-10 if dtype == np.float64 else 1e-4), what="aba")


@pytest.mark.parametrize("kind", KINDS)
def test_analytic_rnea_derivatives_match_autodiff(kind, dtype):
    """Carpentier & Mansard's recursions (kernels.rnea_derivatives) against forward-mode
    autodiff of the general RNEA in the tangent space of q, with and without external
    wrenches, and their mass matrix against the general CRBA."""
    model = get(kind, dtype)
    f_ext = jnp.asarray(np.random.default_rng(2).normal(size=(model.nbodies, 6)), dtype)
    general = lambda m, *a: dynamics.rnea_general(m, *a)

    @jax.jit
    def reference(q, qd, qdd, fe):
        def tau(dq, qd):
            q1 = jaxdyn.integrate_configuration(model, q, dq, 1.0)
            return general(model, q1, qd, qdd, fe)

        return jax.jacfwd(tau, argnums=(0, 1))(jnp.zeros_like(qd), qd)

    for seed in range(2):
        q, qd, qdd, _ = (jnp.asarray(x, dtype) for x in random_state(model, seed))
        for fe in (None, f_ext):
            dq, dv, M = jax.jit(kernels.rnea_derivatives)(model, q, qd, qdd, fe)
            ref_dq, ref_dv = reference(q, qd, qdd, jnp.zeros_like(f_ext) if fe is None else fe)
            assert_close(dq, ref_dq, dtype, what=f"dtau/dq ({kind}, f_ext={fe is not None})")
            assert_close(dv, ref_dv, dtype, what=f"dtau/dqd ({kind})")
            assert_close(M + jnp.diag(model.armature),
                         dynamics.mass_matrix_general(model, q), dtype, what="M")
    # The public function takes this path for these models.
    assert kernels.supports(model)
    out = jaxdyn.inverse_dynamics_derivatives(model, q, qd, qdd)
    assert_close(out[0], reference(q, qd, qdd, jnp.zeros_like(f_ext))[0], dtype)


def test_batched_and_differentiated_kernels_match(dtype=np.float64):
    """vmap and grad through the scans with a stash agree with the general kernels."""
    model = get("chain_two_free", dtype)
    q, qd, qdd, _ = stacked_states(model, range(4), np.float64)
    new = jax.jit(jax.vmap(lambda *a: kernels.rnea(model, *a)))(q, qd, qdd)
    old = jax.jit(jax.vmap(lambda *a: dynamics.rnea_general(model, *a)))(q, qd, qdd)
    assert_close(new, old, dtype)

    def loss(fn, m):
        return jnp.sum(jax.vmap(lambda *a: fn(m, *a))(q, qd, qdd) ** 2)

    g_new = jax.jit(jax.grad(lambda m: loss(kernels.rnea, m)))(model)
    g_old = jax.jit(jax.grad(lambda m: loss(dynamics.rnea_general, m)))(model)
    for name in ("mass", "com", "joint_translation", "joint_axis"):
        assert_close(getattr(g_new, name), getattr(g_old, name), dtype, what=name)
    # Only symmetric perturbations of an inertia are physical: compare the symmetric parts
    # (the chain kernels read the upper triangle averaged with the lower one).
    sym = lambda g: 0.5 * (g + jnp.swapaxes(g, -1, -2))
    assert_close(sym(g_new.inertia), sym(g_old.inertia), dtype, what="inertia")


def test_plan_layout():
    """Slots follow chains; roots read the stash, branches write it."""
    model = get("chain_branchy", np.float64)
    p = chains.plan(model.parents, model.joint_types)
    names = [model.body_names[b] for b in p.slot_body]
    assert sorted(names) == sorted(model.body_names)
    for s, b in enumerate(p.slot_body):
        parent = model.parents[b]
        continues = s > 0 and p.slot_body[s - 1] == parent
        assert (p.src[s] < 0) == continues, names[s]
    ball = jaxdyn.ModelBuilder()
    ball.add_body("a", joint="ball", mass=1.0, inertia=np.eye(3))
    ball = ball.build(np.float64)
    assert not kernels.supports(ball)  # ball joints take the general kernels


def test_scalar_transforms_match_matrices():
    rng = np.random.default_rng(0)
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    p = rng.normal(size=3)
    X6 = np.asarray(spatial.motion_transform_matrix((jnp.asarray(R), jnp.asarray(p))))
    X = (soa.from_matrix(jnp.asarray(R)), soa.from_array(jnp.asarray(p)))
    m = rng.normal(size=6)
    as6 = lambda t: np.concatenate([np.asarray(t[0]), np.asarray(t[1])])
    split = lambda v: (tuple(jnp.asarray(v[:3])), tuple(jnp.asarray(v[3:])))
    np.testing.assert_allclose(as6(soa.motion_to_child(X, split(m))), X6 @ m, atol=1e-12)
    np.testing.assert_allclose(as6(soa.force_to_parent(X, split(m))), X6.T @ m, atol=1e-12)
    mass, com, Ic = 1.3, rng.normal(size=3) * 0.2, random_inertia(rng)
    I6 = np.asarray(spatial.spatial_inertia(mass, jnp.asarray(com), jnp.asarray(Ic)))
    I = soa.body_inertia(jnp.asarray(mass), soa.from_array(jnp.asarray(com)),
                         soa.from_matrix(jnp.asarray(Ic)))
    np.testing.assert_allclose(np.asarray(soa.articulated_to_array(soa.articulated(I))), I6,
                               atol=1e-12)
    np.testing.assert_allclose(as6(soa.inertia_times(I, split(m))), I6 @ m, atol=1e-12)
    parent = X6.T @ I6 @ X6
    np.testing.assert_allclose(
        np.asarray(soa.articulated_to_array(soa.articulated(soa.inertia_to_parent(X, I)))),
        parent, atol=1e-12)
    A = rng.normal(size=(6, 6))
    IA6 = A @ A.T
    IA = (soa.sym_of(soa.from_matrix(jnp.asarray(IA6[:3, :3]))),
          soa.from_matrix(jnp.asarray(IA6[:3, 3:])),
          soa.sym_of(soa.from_matrix(jnp.asarray(IA6[3:, 3:]))))
    np.testing.assert_allclose(np.asarray(soa.articulated_to_array(
        soa.articulated_to_parent(X, IA))), X6.T @ IA6 @ X6, atol=1e-12)
