"""End-effector mass matrix and ellipsoids: the seed's 2R closed forms, J^-T M J^-1 for a
square Jacobian, a redundant arm (the Panda), damping at a singularity."""

import jax
import numpy as np
import pytest
from helpers import assert_close

import jaxdyn

XY = (3, 4)  # rows of [angular; linear]: the planar arm's end-effector (x, y)


def test_2r_at_0_90_feels_m2_along_x_and_both_masses_along_y(dtype):
    """The seed's figure 8.4 remark at (0, 90 deg): Lambda = diag(m2, m1 + m2)."""
    m1, m2 = 1.3, 0.8
    model = jaxdyn.robots.planar_2r(m1, m2, 1.1, 0.7, dtype=dtype)
    q = np.array([0.0, np.pi / 2], dtype)
    Lam = jaxdyn.end_effector_mass_matrix(model, q, "end_effector", rows=XY)
    assert_close(Lam, np.diag([m2, m1 + m2]), dtype, rtol=1e-5 if dtype == np.float32 else None,
                 what="Lambda")


@pytest.mark.parametrize("seed", range(3))
def test_square_jacobian_gives_the_seed_formula(seed, dtype):
    model = jaxdyn.robots.planar_2r(1.3, 0.8, 1.1, 0.7, dtype=dtype)
    q = np.random.default_rng(seed).uniform([-3, 0.3], [3, 2.8]).astype(dtype)
    J = np.asarray(jaxdyn.frame_jacobian(model, q, "end_effector")[np.array(XY)], np.float64)
    M = np.asarray(jaxdyn.mass_matrix(model, q), np.float64)
    Jinv = np.linalg.inv(J)
    Lam = jaxdyn.end_effector_mass_matrix(model, q, "end_effector", rows=XY)
    assert_close(Lam, Jinv.T @ M @ Jinv, dtype, rtol=1e-4 if dtype == np.float32 else None,
                 what="J^-T M J^-1")
    # Kinetic energy is the same in both coordinates: 1/2 V^T Lambda V == 1/2 qd^T M qd.
    qd = np.random.default_rng(seed + 10).normal(size=2)
    V = J @ qd
    assert_close(V @ np.asarray(Lam, np.float64) @ V, qd @ M @ qd, dtype,
                 rtol=1e-4 if dtype == np.float32 else None, what="energy")


def test_redundant_arm():
    """The 7-dof Panda, 6-dof task: Lambda^-1 == J M^-1 J^T, Lambda symmetric positive
    definite, and a 3-dof position task too."""
    model = jaxdyn.robots.panda(np.float64)
    q = np.asarray(jaxdyn.random_configuration(model, jax.random.PRNGKey(3)))
    J = np.asarray(jaxdyn.frame_jacobian(model, q, model.frame_names[-1]))
    M = np.asarray(jaxdyn.mass_matrix(model, q))
    Lam = np.asarray(jaxdyn.end_effector_mass_matrix(model, q, model.frame_names[-1]))
    np.testing.assert_allclose(np.linalg.inv(Lam), J @ np.linalg.solve(M, J.T), rtol=1e-8,
                               atol=1e-10)
    np.testing.assert_allclose(Lam, Lam.T, atol=1e-9)
    assert np.all(np.linalg.eigvalsh(Lam) > 0)
    Lp = jaxdyn.end_effector_mass_matrix(model, q, model.frame_names[-1], rows=(3, 4, 5))
    np.testing.assert_allclose(np.linalg.inv(Lp), J[3:] @ np.linalg.solve(M, J[3:].T),
                               rtol=1e-8, atol=1e-10)


def test_singular_configuration_needs_damping():
    """Stretched 2R (theta2 = 0): J is singular; without damping Lambda is not finite, with
    damping it is finite, and far from singularities damping changes it by O(damping^2)."""
    model = jaxdyn.robots.planar_2r(dtype=np.float64)
    stretched = np.array([0.4, 0.0])
    assert not np.all(np.isfinite(jaxdyn.end_effector_mass_matrix(
        model, stretched, "end_effector", rows=XY)))
    damped = jaxdyn.end_effector_mass_matrix(model, stretched, "end_effector", rows=XY,
                                             damping=1e-3)
    assert np.all(np.isfinite(damped))
    bent = np.array([0.4, 1.5])
    exact = jaxdyn.end_effector_mass_matrix(model, bent, "end_effector", rows=XY)
    near = jaxdyn.end_effector_mass_matrix(model, bent, "end_effector", rows=XY, damping=1e-3)
    np.testing.assert_allclose(near, exact, rtol=1e-4)


def test_ellipsoids(dtype):
    """Principal axes are orthonormal eigenvectors, semi-axes the eigenvalues (mass) and their
    inverses (acceleration): M maps the unit ball of accelerations onto the mass ellipsoid."""
    model = jaxdyn.robots.planar_2r(1.0, 1.0, 1.0, 1.0, dtype=dtype)
    for q2 in (np.pi / 2, 5 * np.pi / 6):
        M = jaxdyn.mass_matrix(model, np.array([0.0, q2], dtype))
        axes, lengths = jaxdyn.mass_ellipsoid(M)
        axes64, M64 = np.asarray(axes, np.float64), np.asarray(M, np.float64)
        assert_close(axes64.T @ axes64, np.eye(2), dtype, what="orthonormal")
        assert_close(M64 @ axes64, axes64 * np.asarray(lengths, np.float64), dtype,
                     what="M v = lambda v")
        acc_axes, acc_lengths = jaxdyn.acceleration_ellipsoid(M)
        assert_close(acc_lengths, 1.0 / np.asarray(lengths, np.float64), dtype, what="1/lambda")
        assert_close(acc_axes, axes, dtype, what="same axes")
        # Points of the unit circle map onto the ellipse with these semi-axes.
        t = np.linspace(0, 2 * np.pi, 50)
        image = np.linalg.solve(axes64, M64 @ np.stack([np.cos(t), np.sin(t)]))
        r = (image / np.asarray(lengths, np.float64)[:, None]) ** 2
        assert_close(r.sum(0), np.ones(50), dtype, what="on the ellipse")


