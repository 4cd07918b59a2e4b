"""The world-frame kinematics pass and its analytical derivatives
(``jaxdyn.kinematics_derivatives``) against Pinocchio's ``computeForwardKinematicsDerivatives``
and JAX's forward mode, and the tree-sparse ``L^T L`` factor (``jaxdyn.linalg.TreeFactor``)
against a dense solve, float64 and float32."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import get, pinocchio_model  # noqa: E402

import jaxdyn
from jaxdyn import kinematics_derivatives as KD
from jaxdyn import linalg, tree
from jaxdyn.joints import integrate_configuration


def _state(model, seed=0):
    q = jaxdyn.random_configuration(model, jax.random.PRNGKey(seed))
    qd, qdd = (jnp.asarray(x, model.dtype)
               for x in np.random.default_rng(seed).standard_normal((2, model.nv)))
    return q, qd, qdd


def test_joint_derivatives_match_pinocchio():
    pin = pytest.importorskip("pinocchio")
    from reference import PinocchioMap

    model = get("solo12", np.float64)
    pm = pinocchio_model("solo12")
    pmap = PinocchioMap(model, pm)
    data = pm.createData()
    q, qd, qdd = _state(model)
    pin.computeForwardKinematicsDerivatives(pm, data, pmap.q(q), pmap.P @ np.asarray(qd),
                                            pmap.P @ np.asarray(qdd))
    ours = KD.forward_kinematics_derivatives(model, q, qd, qdd)
    kin = KD.world_kinematics(model, q, qd, qdd)
    ours_rows = lambda D: np.concatenate([D[3:], D[:3]]) @ pmap.P
    world = pin.ReferenceFrame.WORLD
    for i, name in enumerate(model.joint_names):
        jid = pm.getJointId(name)
        dv_dq, dv_dv = pin.getJointVelocityDerivatives(pm, data, jid, world)
        _, da_dq, da_dv, _ = pin.getJointAccelerationDerivatives(pm, data, jid, world)
        for mine, theirs in zip(ours, (dv_dq, dv_dv, da_dq, da_dv)):
            np.testing.assert_allclose(mine[i], ours_rows(np.asarray(theirs)), atol=1e-12)
        ov = np.concatenate([data.ov[jid].angular, data.ov[jid].linear])
        np.testing.assert_allclose(kin.v[i], ov, atol=1e-12)


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-12), (np.float32, 2e-4)])
def test_derivatives_equal_forward_mode(dtype, tol):
    """Ball and free joints included (mixed_tree), in the tangent space of ``q``."""
    model = get("mixed_tree", dtype)
    q, qd, qdd = _state(model, 1)

    def motion(dq, qd, qdd):
        kin = KD.world_kinematics(model, integrate_configuration(model, q, dq, 1.0), qd, qdd)
        return kin.v, kin.a

    (v_q, v_qd, _), (a_q, a_qd, _) = jax.jacfwd(motion, argnums=(0, 1, 2))(
        jnp.zeros(model.nv, dtype), qd, qdd)
    ours = KD.forward_kinematics_derivatives(model, q, qd, qdd)
    for mine, theirs in zip(ours, (v_q, v_qd, a_q, a_qd)):
        scale = 1.0 + float(jnp.abs(theirs).max())
        np.testing.assert_allclose(mine, theirs, atol=tol * scale)


@pytest.mark.parametrize("dtype,tol", [(np.float64, 1e-10), (np.float32, 1e-3)])
def test_tree_factor_solves_a_mass_matrix(dtype, tol):
    """``M^-1 B`` by the sparse factor of a floating tree's M (and of a dense matrix, a
    chain) equals a dense solve; ``half`` gives ``B^T M^-1 B``; the factor keeps M's zeros."""
    model = get("mixed_tree", dtype)
    q, _, _ = _state(model, 2)
    M = np.asarray(jaxdyn.mass_matrix(model, q), np.float64)
    B = np.random.default_rng(0).standard_normal((model.nv, 4))
    for A, parents in ((M, tree.dof_parents(model)),
                       (M + 1e-3 * np.ones_like(M), linalg.chain(model.nv))):
        F = linalg.TreeFactor(jnp.asarray(A, dtype), parents)
        x = np.asarray(F.solve(jnp.asarray(B, dtype)))
        exact = np.linalg.solve(A, B)
        np.testing.assert_allclose(x, exact, atol=tol * np.abs(exact).max())
        Y = np.asarray(F.half(jnp.asarray(B, dtype)), np.float64)
        np.testing.assert_allclose(Y.T @ Y, B.T @ exact, atol=tol * np.abs(B.T @ exact).max())
    zeros = ~tree.dof_ancestry(model) & ~tree.dof_ancestry(model).T
    assert zeros.any() and np.all(M[zeros] == 0.0)
    L = linalg.TreeFactor(jnp.asarray(M, dtype), tree.dof_parents(model)).L
    assert all(zeros[k, i] == False for (k, i) in L)  # noqa: E712
