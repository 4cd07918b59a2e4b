"""Run by test_parallel.py in subprocesses: ``python spread_run.py N OUT.npz`` calls
``jaxdyn.use_cpu_cores(N)`` (N > 1), then evaluates the public kernels as a user writes them
(``jax.jit(jax.vmap(...))``, no sharding in sight) on one fixed batch, and saves every result
with the number of devices it was spread over. The test compares N = 2 with N = 1."""

import faulthandler
import sys

faulthandler.dump_traceback_later(400, exit=True)  # a hang fails the test instead of CI

import jaxdyn  # noqa: E402

N = int(sys.argv[1])
if N > 1:
    assert jaxdyn.use_cpu_cores(N) == N

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxdyn import contacts as C  # noqa: E402

jax.config.update("jax_enable_x64", True)


def kernels_of(model):
    """name -> a function of one state (q, qd, qdd-or-tau)."""
    return {
        "inverse_dynamics": lambda q, qd, a: jaxdyn.inverse_dynamics(model, q, qd, a),
        "forward_dynamics": lambda q, qd, a: jaxdyn.forward_dynamics(model, q, qd, a),
        "mass_matrix": lambda q, qd, a: jaxdyn.mass_matrix(model, q),
        "bias_forces": lambda q, qd, a: jaxdyn.bias_forces(model, q, qd),
        "forward_dynamics_derivatives":
            lambda q, qd, a: jaxdyn.forward_dynamics_derivatives(model, q, qd, a)[0],
        "grad_forward_dynamics": jax.grad(
            lambda q, qd, a: jnp.sum(jaxdyn.forward_dynamics(model, q, qd, a) ** 2), 1),
        "forward_dynamics_cholesky":
            lambda q, qd, a: jaxdyn.forward_dynamics_cholesky(model, q, qd, a),
        "constrained_forward_dynamics": lambda q, qd, a: jnp.concatenate(
            C.constrained_forward_dynamics(model, q, qd, a, C.contacts(model, "panda_link7"))),
    }


def main():
    out = {}
    B = 1023  # >= MIN_STATES_PER_DEVICE * 2 and odd: padded, then cut back
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    for dtype in (np.float64, np.float32):
        model = jaxdyn.robots.panda(dtype)
        Q = jax.vmap(jaxdyn.random_configuration, (None, 0))(model, jax.random.split(k1, B))
        QD, QDD = jax.random.normal(k2, (2, B, model.nv), dtype)
        d = np.dtype(dtype).name
        kernels = kernels_of(model)
        if dtype == np.float32:  # float32: the three main kernels (each is two compiles)
            kernels = {k: kernels[k] for k in ("inverse_dynamics", "forward_dynamics",
                                               "mass_matrix")}
        for name, fn in kernels.items():
            y = jax.jit(jax.vmap(fn))(Q, QD, QDD)
            out[f"{name}/{d}"] = np.asarray(y)
            out[f"{name}/{d}/devices"] = np.asarray(len(y.sharding.device_set))
    # a vmap over models too (identification over many robots)
    models = jax.tree_util.tree_map(lambda x: jnp.stack([x] * B), model)
    models = models.replace(mass=models.mass * jnp.linspace(0.5, 1.5, B)[:, None])
    y = jax.jit(jax.vmap(jaxdyn.inverse_dynamics))(models, Q, QD, QDD)
    out["batch_of_models"] = np.asarray(y)
    out["batch_of_models/devices"] = np.asarray(len(y.sharding.device_set))
    # below the threshold: one device
    y = jax.jit(jax.vmap(kernels["inverse_dynamics"]))(Q[:16], QD[:16], QDD[:16])
    out["small_batch/devices"] = np.asarray(len(y.sharding.device_set))
    np.savez(sys.argv[2], **out)


if __name__ == "__main__":
    main()
