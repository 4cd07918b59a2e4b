"""Run by test_parallel.py in a subprocess with 4 forced CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=4): every quantity once sharded over the
devices and once on a single device; prints a JSON report of their largest differences."""

import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(__file__))

import jaxdyn  # noqa: E402
from jaxdyn import parallel  # noqa: E402


def _diff(a, b):
    """Largest difference of two results (copied to the host: they live on other devices)."""
    a, b = np.asarray(a), np.asarray(b)
    return {"max_abs_diff": float(np.max(np.abs(a - b))), "scale": float(np.max(np.abs(b))),
            "identical": bool(np.array_equal(a, b))}


def main():
    devices = jax.devices()
    report = {"devices": len(devices), "platform": devices[0].platform}
    single = parallel.batch_mesh(devices[:1])
    mesh = parallel.batch_mesh(devices)
    B = 64  # divisible by 4
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(0), 3)

    def compare(name, fn, *args, in_axes=0):
        a = parallel.shard_batch(fn, in_axes=in_axes, mesh=mesh)(*args)
        b = parallel.shard_batch(fn, in_axes=in_axes, mesh=single)(*args)
        report[name] = _diff(a, b) | {"sharded_over": len(a.sharding.device_set)}

    for dtype in (np.float32, np.float64):
        model = jaxdyn.robots.panda(dtype)
        Q = jax.vmap(jaxdyn.random_configuration, (None, 0))(model, jax.random.split(k1, B))
        QD, QDD = jax.random.normal(k2, (2, B, model.nv), dtype)
        TAU = jax.random.normal(k3, (B, model.nv), dtype)
        d = np.dtype(dtype).name
        # the model as an argument, replicated (in_axes None)
        compare(f"inverse_dynamics/{d}", jaxdyn.inverse_dynamics, model, Q, QD, QDD,
                in_axes=(None, 0, 0, 0))
        if dtype == np.float32:
            continue  # float32: ID only (each comparison is two compiles)
        compare(f"forward_dynamics/{d}", jaxdyn.forward_dynamics, model, Q, QD, TAU,
                in_axes=(None, 0, 0, 0))
        compare(f"mass_matrix/{d}", jaxdyn.mass_matrix, model, Q, in_axes=(None, 0))

    # one model per sample (identification over many robots): sharded like the states
    models = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), model)
    models = models.replace(mass=models.mass * jnp.linspace(0.5, 1.5, B)[:, None])
    compare("inverse_dynamics_batch_of_models", jaxdyn.inverse_dynamics, models, Q, QD, QDD)
    # a batch that does not divide: padded, then cut back
    odd = parallel.shard_batch(lambda q: jaxdyn.mass_matrix(model, q), mesh=mesh)(Q[:61])
    report["padded_batch_shape"] = list(odd.shape)
    report["padded_batch"] = _diff(odd, jax.vmap(lambda q: jaxdyn.mass_matrix(model, q))(Q[:61]))
    # a rollout per sample (20 semi-implicit Euler steps)
    taus = jax.random.normal(k3, (B, 20, model.nv))
    compare("rollout", lambda q, qd, t: jaxdyn.rollout(model, q, qd, t, 0.01)[0], Q, QD, taus)

    # gradient of a mean loss over the sharded batch w.r.t. replicated masses: XLA all-reduces
    def loss(mass, q, qd, qdd):
        m = model.replace(mass=mass)
        tau = jax.vmap(lambda *x: jaxdyn.inverse_dynamics(m, *x))(q, qd, qdd)
        return jnp.mean(tau ** 2)

    grad = jax.jit(jax.grad(loss))
    g_sharded = grad(parallel.replicate(model.mass, mesh), *parallel.shard((Q, QD, QDD), mesh))
    g_single = grad(parallel.replicate(model.mass, single),
                    *parallel.shard((Q, QD, QDD), single))
    report["gradient"] = _diff(g_sharded, g_single) | {
        "sharded_over": len(parallel.shard(Q, mesh).sharding.device_set)}
    print("REPORT " + json.dumps(report))


if __name__ == "__main__":
    main()
