"""``jaxdyn.chunked`` and ``jaxdyn.map_batched``: batches evaluated chunk by chunk equal the
plain ``vmap`` and compile once, whatever the batch size."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from models import get, stacked_states

import jaxdyn


def test_chunked_equals_vmap_and_compiles_once():
    model = get("mixed_tree", np.float64)
    traces = []

    def tau(q, qd, qdd):
        traces.append(q.shape)  # runs once per trace
        return {"tau": jaxdyn.inverse_dynamics(model, q, qd, qdd),
                "M": jaxdyn.mass_matrix(model, q)}

    run = jaxdyn.chunked(tau, chunk_size=8)
    q, qd, qdd, _ = stacked_states(model, range(29))  # 3 full chunks and a partial one
    ref = jax.vmap(tau)(q, qd, qdd)
    traces.clear()
    out = run(q, qd, qdd)
    assert isinstance(out["tau"], np.ndarray) and out["tau"].shape == (29, model.nv)
    np.testing.assert_allclose(out["tau"], ref["tau"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(out["M"], ref["M"], rtol=1e-12, atol=1e-12)
    assert len(traces) == 1, f"traced {len(traces)} times"
    run(q[:5], qd[:5], qdd[:5])  # another batch size: no new compile
    run(q[:16], qd[:16], qdd[:16])
    assert len(traces) == 1, f"traced {len(traces)} times"


def test_chunked_errors():
    with pytest.raises(ValueError, match="chunk_size must be >= 1"):
        jaxdyn.chunked(jnp.sin, 0)
    run = jaxdyn.chunked(lambda a, b: a + b, 4)
    with pytest.raises(ValueError, match="same leading"):
        run(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="empty"):
        run(np.zeros((0, 2)), np.zeros((0, 2)))


def test_map_batched_equals_vmap_under_jit_and_grad():
    model = get("double_pendulum", np.float64)
    q, qd, _, tau = (jnp.asarray(x) for x in stacked_states(model, range(3, 13)))

    def fd(q, qd, tau):
        return jaxdyn.forward_dynamics(model, q, qd, tau)

    ref = jax.vmap(fd)(q, qd, tau)
    out = jax.jit(lambda *a: jaxdyn.map_batched(fd, *a, batch_size=4))(q, qd, tau)
    np.testing.assert_allclose(out, ref, rtol=1e-12, atol=1e-12)
    g = jax.grad(lambda t: jnp.sum(jaxdyn.map_batched(fd, q, qd, t, batch_size=4) ** 2))(tau)
    g_ref = jax.grad(lambda t: jnp.sum(jax.vmap(fd)(q, qd, t) ** 2))(tau)
    np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-10)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        jaxdyn.map_batched(fd, q, qd, tau, batch_size=0)
