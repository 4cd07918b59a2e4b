"""jaxdyn.linalg: the plain-JAX Cholesky factor and solve against NumPy/LAPACK."""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

from jaxdyn import linalg


def _spd(rng, n, dtype):
    A = rng.standard_normal((n, n))
    return (A @ A.T + n * np.eye(n)).astype(dtype)


@pytest.mark.parametrize("dtype,rtol", [(np.float64, 1e-13), (np.float32, 2e-5)])
@pytest.mark.parametrize("n", [1, 2, 7, 20])
def test_cholesky_and_solve_match_numpy(n, dtype, rtol):
    rng = np.random.default_rng(n)
    A = _spd(rng, n, dtype)
    L = np.asarray(linalg.cholesky(jnp.asarray(A)))
    np.testing.assert_allclose(L, np.linalg.cholesky(A.astype(np.float64)), rtol=rtol,
                               atol=rtol * np.abs(L).max())
    assert np.all(np.triu(L, 1) == 0)
    for m in (None, 1, n + 3):  # a vector, fewer and more right-hand sides than rows
        b = rng.standard_normal(n if m is None else (n, m)).astype(dtype)
        x = np.asarray(linalg.cho_solve(jnp.asarray(L), jnp.asarray(b)))
        assert x.shape == b.shape and x.dtype == dtype
        ref = np.linalg.solve(A.astype(np.float64), b.astype(np.float64))
        np.testing.assert_allclose(x, ref, rtol=rtol * 10, atol=rtol * 10 * np.abs(ref).max())


def test_batched_gradient_and_spd_solve_match_lapack():
    rng = np.random.default_rng(0)
    A = jnp.asarray(np.stack([_spd(rng, 5, np.float64) for _ in range(8)]))
    b = jnp.asarray(rng.standard_normal((8, 5, 3)))
    lapack = lambda A, b: jsl.cho_solve(jsl.cho_factor(A), b)
    ours = lambda A, b: linalg.cho_solve(linalg.cholesky(A), b)
    np.testing.assert_allclose(jax.vmap(ours)(A, b), jax.vmap(lapack)(A, b), rtol=1e-12)
    np.testing.assert_allclose(jax.vmap(linalg.spd_solve)(A, b), jax.vmap(lapack)(A, b),
                               rtol=1e-12)
    # Gradients in the parameters of a symmetric A(S) = S S^T + 5 I (``cholesky`` reads only
    # the lower triangle, so its gradient in A itself is not symmetric: that in S matches).
    S = jnp.asarray(rng.standard_normal((8, 5, 5)))

    def loss(f):
        return lambda S, b: jnp.sum(jax.vmap(f)(S @ jnp.swapaxes(S, 1, 2) + 5 * jnp.eye(5),
                                                b) ** 2)
    for g, r in zip(jax.grad(loss(ours), (0, 1))(S, b), jax.grad(loss(lapack), (0, 1))(S, b)):
        np.testing.assert_allclose(g, r, rtol=1e-10, atol=1e-12)


def test_not_positive_definite_gives_nan():
    L = linalg.cholesky(jnp.asarray([[1.0, 2.0], [2.0, 1.0]]))
    assert np.isnan(np.asarray(L)[1, 1])
