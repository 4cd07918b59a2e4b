"""Timing-free guards of the performance design (issues 4 and 15): kernels compile once per
model structure, and the traced program of inverse dynamics does not grow with the number of
bodies or branches."""

import jax
import jax.extend as jex
import jax.numpy as jnp
import numpy as np
import pytest
from kernel_registry import call, kernels
from models import get, stacked_states

import jaxdyn
from jaxdyn import compute, dynamics


def _n_eqns(jaxpr) -> int:
    """Equations of a jaxpr, counting those of every sub-jaxpr (scan bodies, pjit calls)."""
    return len(jaxpr.eqns) + sum(_n_eqns(sub) for sub in jex.core.subjaxprs(jaxpr))


def _tree(n_bodies: int, shape: str) -> jaxdyn.Model:
    """A chain (depth = bodies) or a star (every body on the root: depth 2) of revolute
    bodies with alternating axes."""
    b = jaxdyn.ModelBuilder(source=f"{shape}{n_bodies}")
    b.add_body("b0", mass=1.0, inertia=np.eye(3) * 0.01)
    for i in range(1, n_bodies):
        parent = f"b{i - 1}" if shape == "chain" else "b0"
        b.add_body(f"b{i}", parent=parent, axis=np.roll([0.0, 0.0, 1.0], i), xyz=(0.1, 0, 0),
                   mass=1.0, com=(0.05, 0, 0), inertia=np.eye(3) * 0.01)
    return b.build(np.float64)


def _id_size(model, fn=None) -> int:
    """Equations of the traced inverse dynamics (default: the public kernel)."""
    fn = fn or jaxdyn.inverse_dynamics.__wrapped__
    jax.clear_caches()  # traces are cached per argument structure, not per strategy
    try:
        z = jnp.zeros(model.nv)
        return _n_eqns(jax.make_jaxpr(fn)(model, jaxdyn.neutral_configuration(model), z, z).jaxpr)
    finally:
        jax.clear_caches()


def _general_unrolled(model, q, qd, qdd):
    """The general (ball-joint capable) RNEA walked by a Python loop over bodies."""
    return compute.scoped(dynamics.rnea_general)(model.with_compute(strategy="unrolled"), q,
                                                  qd, qdd)


@pytest.mark.parametrize("shape", ["chain", "star"])
def test_inverse_dynamics_jaxpr_is_independent_of_bodies(shape):
    """The chain kernels (jaxdyn.chains: one scan per pass with a stash for branches) trace to
    the same program for 4 or 64 bodies, in a chain or in a star of 63 branches. A Python loop
    over bodies fails this, as the last check shows."""
    small, large = (_id_size(_tree(n, shape)) for n in (4, 64))
    assert large <= 1.05 * small, (shape, small, large)
    unrolled_small, unrolled_large = (_id_size(_tree(n, shape), _general_unrolled)
                                      for n in (4, 64))
    assert unrolled_large > 5 * unrolled_small  # the guard can fail


@pytest.mark.parametrize("kernel", kernels("compile_once"))
def test_one_compilation_per_structure(kernel):
    """New state values, a batch of the same size and a model with other numbers reuse one
    compiled program; only a new batch size or dtype compiles again."""
    model = get("double_pendulum", np.float64)
    traces = []

    def one(m, q, qd, x):  # x: qdd or tau, whichever the kernel takes
        return call(kernel, m, {"q": q, "qd": qd, "qdd": x, "tau": x})

    def batched(m, q, qd, x):
        traces.append(1)
        return jax.vmap(one, in_axes=(None, 0, 0, 0))(m, q, qd, x)

    fn = jax.jit(batched)
    q, qd, _, x = stacked_states(model, range(6))
    fn(model, q, qd, x)
    fn(model, q[::-1], qd[::-1], x[::-1])
    fn(model.replace(mass=1.5 * model.mass, damping=model.damping + 0.1), q, qd, x)
    assert len(traces) == 1
    fn(model, q[:3], qd[:3], x[:3])
    assert len(traces) == 2
