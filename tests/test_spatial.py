"""The spatial algebra against its definitions (NumPy / SciPy references, dualities)."""

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial.transform import Rotation

from jaxdyn import spatial
from jaxdyn.builder import rpy_matrix

rng = np.random.default_rng(0)


def _transform():
    return Rotation.random(random_state=1).as_matrix(), rng.normal(size=3)


def test_cross_and_skew():
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(spatial.cross(a, b), np.cross(a, b), atol=1e-15)
    np.testing.assert_allclose(spatial.skew(a) @ b, np.cross(a, b), atol=1e-15)


def test_rotations_agree_with_scipy():
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    np.testing.assert_allclose(spatial.rotation_about_axis(axis, 0.7),
                               Rotation.from_rotvec(0.7 * axis).as_matrix(), atol=1e-14)
    quat = Rotation.random(random_state=2).as_quat(scalar_first=True)
    R = Rotation.from_quat(quat, scalar_first=True).as_matrix()
    np.testing.assert_allclose(spatial.quat_to_matrix(quat), R, atol=1e-14)
    q2 = spatial.matrix_to_quat(R)
    np.testing.assert_allclose(q2, quat * np.sign(quat[0]), atol=1e-14)
    np.testing.assert_allclose(rpy_matrix([0.1, -0.4, 1.2]),
                               Rotation.from_euler("xyz", [0.1, -0.4, 1.2]).as_matrix(),
                               atol=1e-14)


def test_quaternion_exp_and_product():
    w = rng.normal(size=3)
    np.testing.assert_allclose(spatial.quat_to_matrix(spatial.quat_exp(w)),
                               Rotation.from_rotvec(w).as_matrix(), atol=1e-14)
    a, b = (Rotation.random(random_state=s) for s in (3, 4))
    ab = spatial.quat_multiply(a.as_quat(scalar_first=True), b.as_quat(scalar_first=True))
    np.testing.assert_allclose(spatial.quat_to_matrix(ab), (a * b).as_matrix(), atol=1e-14)
    # Finite value and derivative at zero rotation.
    J = jax.jacfwd(spatial.quat_exp)(jnp.zeros(3))
    np.testing.assert_allclose(J, np.vstack([np.zeros(3), 0.5 * np.eye(3)]), atol=1e-15)


def test_motion_and_force_transforms_are_dual():
    X = _transform()
    m, f = rng.normal(size=6), rng.normal(size=6)
    X6 = spatial.motion_transform_matrix(X)
    np.testing.assert_allclose(X6 @ m, spatial.motion_to_child(X, m), atol=1e-14)
    np.testing.assert_allclose(spatial.motion_to_parent(X, spatial.motion_to_child(X, m)), m,
                               atol=1e-14)
    np.testing.assert_allclose(X6.T @ f, spatial.force_to_parent(X, f), atol=1e-14)
    # Power is frame-independent: (X m) . f_child == m . (X^T f_child).
    np.testing.assert_allclose(spatial.motion_to_child(X, m) @ f,
                               m @ spatial.force_to_parent(X, f), atol=1e-13)


def test_cross_products_and_inertia():
    v, m, f = rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
    # v x* is minus the transpose of v x: (v x m) . f == -m . (v x* f).
    np.testing.assert_allclose(spatial.cross_motion(v, m) @ f,
                               -(m @ spatial.cross_force(v, f)), atol=1e-13)
    mass, com = 2.0, rng.normal(size=3)
    I = spatial.spatial_inertia(mass, com, np.diag([0.1, 0.2, 0.25]))
    # Kinetic energy of a twist about the origin == that of the centre-of-mass motion.
    w, vo = v[:3], v[3:]
    vc = vo + np.cross(w, com)
    expected = 0.5 * mass * vc @ vc + 0.5 * w @ np.diag([0.1, 0.2, 0.25]) @ w
    np.testing.assert_allclose(0.5 * v @ I @ v, expected, rtol=1e-13)
    X = _transform()
    Ip = spatial.inertia_to_parent(X, I)
    vc_child = spatial.motion_to_child(X, v)
    np.testing.assert_allclose(v @ Ip @ v, vc_child @ I @ vc_child, rtol=1e-12)


def test_small_spd_solves_against_numpy():
    """``inverse3`` and ``spd_solve`` (ABA's pivots, no LAPACK): backward stable, i.e. the
    error relative to the condition number stays a few ulps, in float64 and float32, down to
    condition numbers of 1e6; batched over leading axes; other sizes are refused."""
    import pytest

    for n in (3, 6):
        B = rng.normal(size=(64, n, n))
        A = B @ B.swapaxes(1, 2) + np.logspace(-6, 0, 64)[:, None, None] * np.eye(n)
        b = rng.normal(size=(64, n))
        ref = np.linalg.solve(A, b[..., None])[..., 0]
        cond = np.linalg.cond(A)
        for dtype, ulps in ((np.float64, 1e-15), (np.float32, 1e-6)):
            x = np.asarray(spatial.spd_solve(jnp.asarray(A, dtype), jnp.asarray(b, dtype)))
            err = np.linalg.norm(x - ref, axis=1) / np.linalg.norm(ref, axis=1) / cond
            assert err.max() < 10 * ulps, (n, dtype, err.max())
    A3 = A[:, :3, :3]
    np.testing.assert_allclose(spatial.inverse3(A3) @ A3, np.broadcast_to(np.eye(3), A3.shape),
                               atol=1e-8)
    with pytest.raises(ValueError, match="expected A"):
        spatial.spd_solve(jnp.eye(4), jnp.ones(4))
