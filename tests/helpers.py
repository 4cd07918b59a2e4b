"""Helpers the test files share: comparisons with a dtype's tolerance, derivatives against
central differences, the process's memory mappings, the integration tests' robots and states.

(Fixtures and pytest hooks live in ``conftest.py``; the test robots in ``models.py``, the
kernels in ``kernel_registry.py``, the bridges to the reference libraries in ``reference.py``.)
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import get, random_state

#: Relative tolerances per dtype for comparisons with references.
RTOL = {np.float64: 1e-10, np.float32: 1e-4}


def assert_close(actual, expected, dtype, rtol=None, what=""):
    """Relative agreement measured against the reference's scale (max-abs norm)."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    rtol = RTOL[np.dtype(dtype).type] if rtol is None else rtol
    scale = max(1.0, float(np.max(np.abs(expected)))) if expected.size else 1.0
    err = float(np.max(np.abs(actual - expected))) / scale if expected.size else 0.0
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"
    return err


def check_derivatives(f, args, modes=("fwd", "rev"), directions=2, eps=1e-6, rtol=1e-6, seed=0):
    """``f``'s derivatives with respect to all of ``args`` (a tuple of float64 arrays or
    pytrees) against central differences along random directions ``t`` of all arguments at once.

    fwd: ``jvp(t)`` against ``(f(x + eps t) - f(x - eps t)) / (2 eps)``; rev: ``<u, J t>`` for
    a random cotangent ``u``, the same for ``vjp(u)``; both: ``<u, jvp(t)> == <vjp(u), t>``.
    Errors relative to ``max(1, |difference quotient|_inf)`` (times ``|u|_1`` in reverse
    mode). One compile each of f, its jvp and its vjp (``jax.test_util.check_grads`` compiles
    several times longer).
    """
    tree = jax.tree_util
    f = jax.jit(f)
    jvp = jax.jit(lambda x, t: jax.jvp(f, x, t)[1])
    vjp = jax.jit(lambda x, u: jax.vjp(f, *x)[1](u))
    rng = np.random.default_rng(seed)
    like = lambda x: tree.tree_map(lambda a: rng.standard_normal(np.shape(a)), x)
    dot = lambda a, b: sum(float(np.vdot(x, y)) for x, y in
                           zip(tree.tree_leaves(a), tree.tree_leaves(b)))
    args = tuple(args)
    u = like(jax.eval_shape(f, *args))
    u_l1 = sum(float(np.sum(np.abs(x))) for x in tree.tree_leaves(u))  # |<u, e>| <= |u|_1 |e|_inf
    for k in range(directions):
        t = like(args)
        plus = tree.tree_map(lambda x, d: x + eps * d, args, t)
        minus = tree.tree_map(lambda x, d: x - eps * d, args, t)
        fd = tree.tree_map(lambda a, b: (np.asarray(a) - np.asarray(b)) / (2 * eps),
                           f(*plus), f(*minus))
        scale = max([1.0] + [float(np.max(np.abs(x))) for x in tree.tree_leaves(fd)])
        u_fd = dot(u, fd)
        if "fwd" in modes:
            jt = jvp(args, t)
            err = max(float(np.max(np.abs(np.asarray(a) - b)))
                      for a, b in zip(tree.tree_leaves(jt), tree.tree_leaves(fd)))
            assert err <= rtol * scale, f"direction {k}: jvp differs from central differences " \
                                        f"by {err:.2e} (scale {scale:.2e})"
        if "rev" in modes:
            u_jt_rev = dot(vjp(args, u), t)
            assert abs(u_jt_rev - u_fd) <= rtol * scale * u_l1, (
                f"direction {k}: <vjp(u), t> = {u_jt_rev} but <u, central differences> = {u_fd}")
            if "fwd" in modes:
                u_jt = dot(u, jt)
                assert abs(u_jt - u_jt_rev) <= 1e-10 * max(1.0, abs(u_jt)), (
                    f"direction {k}: <u, jvp(t)> = {u_jt} != <vjp(u), t> = {u_jt_rev}")


def memory_mappings() -> int:
    """Memory mappings this process holds now (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/maps", "rb") as f:
            return f.read().count(b"\n")
    except OSError:
        return 0


# --------------------------------------------------------------------------------------------
# Integration (test_integrators.py, test_rollout_gradients.py)


@functools.cache
def undamped(name, dtype):
    """A test robot without damping (energy is then conserved)."""
    model = get(name, dtype)
    return model.replace(damping=jnp.zeros(model.nv, dtype))


def initial_state(model, seed=0, scale=0.5):
    """(q, qd) of ``random_state``, as jax arrays in the model's dtype."""
    q, qd, _, _ = random_state(model, seed, scale)
    return jnp.asarray(q, model.dtype), jnp.asarray(qd, model.dtype)


def fast_first(params, n: int = 1) -> list:
    """``params`` (pytest.param objects) with all but the first ``n`` marked slow: ``make
    test`` runs every case, ``make test-fast`` one (or ``n``) per kind."""
    return [p if k < n else pytest.param(*p.values, id=p.id, marks=(*p.marks, pytest.mark.slow))
            for k, p in enumerate(params)]
