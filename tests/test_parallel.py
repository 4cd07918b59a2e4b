"""jaxdyn.parallel: batches sharded over devices give the single-device results.

The multi-device checks run tests/sharded_run.py in a subprocess with 4 CPU devices
(XLA_FLAGS=--xla_force_host_platform_device_count=4: the device count is fixed when JAX
starts, so this process, with one device, cannot host them)."""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdyn
from jaxdyn import parallel

HERE = os.path.dirname(os.path.abspath(__file__))


@functools.cache
def _report():
    env = dict(os.environ)
    env["XLA_FLAGS"] = (env.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=4")
    env["JAX_PLATFORMS"] = "cpu"
    out = subprocess.run([sys.executable, os.path.join(HERE, "sharded_run.py")], env=env,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("REPORT ")][-1]
    return json.loads(line[len("REPORT "):])


QUANTITIES = ["inverse_dynamics/float32", "inverse_dynamics/float64", "forward_dynamics/float64",
              "mass_matrix/float64", "inverse_dynamics_batch_of_models", "rollout", "gradient"]


@pytest.mark.parametrize("name", QUANTITIES)
def test_sharded_equals_single_device(name):
    """Over 4 devices (each holding 16 of 64 samples) against one device: the same numbers.
    Measured: ID, FD and M bitwise identical; the rollout within 1 ulp; the gradient of a
    mean loss (XLA all-reduces over the devices, in another order) within 7e-15."""
    r = _report()
    assert r["devices"] == 4
    q = r[name]
    assert q["sharded_over"] == 4, f"{name} ran on {q['sharded_over']} devices"
    rtol = 1e-5 if name.endswith("float32") else 1e-13
    assert q["max_abs_diff"] <= rtol * max(1.0, q["scale"]), q


def test_batch_that_does_not_divide_is_padded():
    r = _report()
    assert r["padded_batch_shape"] == [61, 7, 7]
    assert r["padded_batch"]["max_abs_diff"] <= 1e-13 * max(1.0, r["padded_batch"]["scale"])


def test_single_device_mesh_and_errors():
    model = jaxdyn.robots.double_pendulum(dtype=np.float64)
    Q = jnp.asarray(np.random.default_rng(0).normal(size=(5, 2)))
    fn = parallel.shard_batch(jaxdyn.mass_matrix, in_axes=(None, 0))
    np.testing.assert_array_equal(fn(model, Q), jax.vmap(jaxdyn.mass_matrix, (None, 0))(model, Q))
    with pytest.raises(ValueError, match="in_axes 0 or None"):
        parallel.shard_batch(jaxdyn.mass_matrix, in_axes=(None, 1))(model, Q)
    with pytest.raises(ValueError, match="one batch size"):
        parallel.shard_batch(lambda q, qd: q + qd)(Q, Q[:3])
    with pytest.raises(ValueError, match="2 entries for 1 arguments"):
        parallel.shard_batch(jaxdyn.mass_matrix, in_axes=(None, 0))(Q)
    with pytest.raises(ValueError, match="leading batch axis"):
        parallel.shard(jnp.float64(1.0))


@functools.cache
def _spread(n: int) -> dict:
    """``tests/spread_run.py`` with ``use_cpu_cores(n)``: name -> result."""
    import tempfile
    path = os.path.join(tempfile.mkdtemp(), f"spread_{n}.npz")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, os.path.join(HERE, "spread_run.py"), str(n), path],
                         env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    with np.load(path) as f:
        return dict(f)


#: Measured (2 devices against 1): the partitioned program is compiled apart, and XLA
#: contracts other products into FMAs, so values differ at the last bit: FD and M in 0.2-7 %
#: of their entries (a 2-core Xeon), ID, h and the batch of models too since the scans read
#: their step inputs once (jaxdyn.chains._read_once; at most 3e-14 absolute on a 2-core AMD
#: EPYC), at most 4e-16 (float64) and 1.5e-7 (float32) of the largest entry; the solves (dFD,
#: Cholesky FD) take jaxdyn.linalg on two devices and LAPACK on one: at most 3.5e-15.


@pytest.mark.xdist_group("spread")
def test_use_cpu_cores_spreads_batches():
    """``use_cpu_cores(2)``: a user's ``jit(vmap(kernel))`` runs on both devices, with the
    one-device results (ID, FD, M, h, dFD, a gradient through FD, the Cholesky FD, the
    constrained FD, a batch of models; float64 and float32; an odd batch, padded); a batch
    below the threshold stays on one device. And no hang (a LAPACK solve on both devices
    deadlocks here)."""
    one, two = _spread(1), _spread(2)
    names = [k for k in one if not k.endswith("devices")]
    assert len(names) == 12
    for name in names:
        assert int(one[f"{name}/devices"]) == 1, name
        assert int(two[f"{name}/devices"]) == 2, name
        rel = 1e-14 if "float32" not in name else 3e-7
        if name.startswith("constrained"):  # LAPACK's solves against the plain ones,
            rel = 1e-12                     # in near-singular states (lam ~ 1e5 N)
        scale = np.max(np.abs(one[name]))
        np.testing.assert_allclose(two[name], one[name], rtol=0, atol=rel * scale,
                                   err_msg=name)
    assert int(two["small_batch/devices"]) == 1


def test_use_cpu_cores_after_start_is_a_clear_error():
    jnp.ones(1).block_until_ready()  # JAX has started (one CPU device in the test process)
    assert jaxdyn.use_cpu_cores(len(jax.devices("cpu"))) == len(jax.devices("cpu"))
    with pytest.raises(RuntimeError, match="already started with 1 CPU device"):
        jaxdyn.use_cpu_cores(len(jax.devices("cpu")) + 1)
    with pytest.raises(ValueError, match="n >= 1"):
        jaxdyn.use_cpu_cores(0)
