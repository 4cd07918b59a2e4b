"""jaxdyn against MJX (MuJoCo's JAX port) on the same to_mjcf models, float32 and float64.

MJX's references: ``mjx.inverse`` (``qfrc_inverse`` and ``qfrc_bias``), ``mjx.full_m`` of the
mass matrix, and ``qacc`` of ``mjx.forward`` with constraints and passive forces disabled.
MJX's conventions (free-joint velocities, dof order) are converted with
``tests/reference.py``'s ``MujocoMap``, in NumPy, outside jit.

MJX compiles slowly on the CPU (about 30 s for the 20-body tree), so each model gets ONE
jitted MJX function returning all four quantities for a vmapped batch of states, compiled
once per dtype with XLA's backend optimisation level 0 (a third faster to compile, same
arithmetic up to round-off), and few models: the 2R arm (float64), the UR5 (float32), Solo12
(floating base, example-robot-data; both dtypes) and one random tree that is both
floating-base and 20 bodies deep (float32). jaxdyn's side is one jitted
function of its four kernels per model and dtype.

float64: MJX runs in float64 when ``jax_enable_x64`` is on (as in these tests) and the
MjModel is put with ``mjx.put_model``. float32: the MJX model is put and the function traced
under ``jax.enable_x64(False)``, so MJX computes in genuine float32 (casting an x64 model's
arrays is not enough: MJX makes float64 constants internally under x64).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, mujoco_model, random_batch, robots
from reference import MujocoMap, jaxdyn_quantities, mjx_quantities

mujoco = pytest.importorskip("mujoco")
mjx = pytest.importorskip("mujoco.mjx")

NSTATES = 4
# (The Panda is compared with MuJoCo C in test_mujoco.py; MJX took 70 s per dtype to compile
# it, the largest single cost of the suite.)
RTOL = {np.float64: 1e-9, np.float32: 1e-4}
#: (model, dtype) pairs: the registry's ``mjx`` robots in their ``mjx`` dtypes, one dtype for
#: all but Solo12 (floating base, both). MJX's compile is the cost, and every model is
#: compared with MuJoCo C in both dtypes (test_mujoco.py).
CASES = robots("mjx", dtypes="mjx")


_jaxdyn_batched = jax.jit(jax.vmap(jaxdyn_quantities, in_axes=(None, 0, 0, 0, 0)))


_mjx_batched = jax.jit(jax.vmap(mjx_quantities, in_axes=(None, 0, 0, 0, 0)))


def _x64(dtype):
    return jax.enable_x64(np.dtype(dtype) == np.float64)


@pytest.fixture(scope="module")
def case(request):
    model = get(request.param)
    mj_model = mujoco_model(request.param)  # to_mjcf, constraints and passive disabled
    states = random_batch(model, 10, NSTATES)
    return {"name": request.param, "model": model, "mj": mj_model, "states": states,
            "map": MujocoMap(model, mj_model)}


@pytest.mark.parametrize("case, dtype", CASES, indirect=["case"])
def test_jaxdyn_matches_mjx(case, dtype):
    model, mj_model, mm = case["model"], case["mj"], case["map"]
    states = tuple(np.asarray(x, dtype=dtype) for x in case["states"][:4])
    ours = _jaxdyn_batched(model.astype(dtype), *states)
    ours = {k: np.asarray(v, dtype=np.float64) for k, v in ours.items()}
    q, qd, qdd, tau = (np.asarray(x, dtype=np.float64) for x in states)
    n = len(q)
    qpos = np.stack([mm.qpos(q[k]) for k in range(n)])
    qvel = np.stack([mm.qvel(q[k], qd[k]) for k in range(n)])
    qacc = np.stack([mm.qacc(q[k], qd[k], qdd[k]) for k in range(n)])
    qfrc = np.stack([np.linalg.solve(mm.T(q[k]).T, tau[k]) for k in range(n)])
    with _x64(dtype):
        mx = mjx.put_model(mj_model)
        args = (jnp.asarray(x, dtype=dtype) for x in (qpos, qvel, qacc, qfrc))
        out = _mjx_batched(mx, *args)
        assert all(o.dtype == np.dtype(dtype) for o in out), [o.dtype for o in out]
    tau_id, M, bias, acc = (np.asarray(o, dtype=np.float64) for o in out)
    worst = {}
    for k in range(n):
        ref = {
            "inverse_dynamics": mm.force(q[k], tau_id[k]),
            "mass_matrix": mm.matrix(q[k], M[k]),
            # qfrc_bias is h at qacc = 0; jaxdyn's h is at qdd = 0 (qacc != 0 for free joints).
            "bias_forces": mm.force(q[k], bias[k] + M[k] @ mm.qacc(q[k], qd[k],
                                                                  np.zeros(model.nv))),
            "forward_dynamics": mm.qdd(q[k], qd[k], acc[k]),
        }
        for what, expected in ref.items():
            err = assert_close(ours[what][k], expected, dtype, rtol=RTOL[np.dtype(dtype).type],
                               what=f"{case['name']} {what} state {k}")
            worst[what] = max(worst.get(what, 0.0), err)
    print(f"\n[mjx] {case['name']:20s} {np.dtype(dtype).name} nv={model.nv:3d} "
          + " ".join(f"{w}={e:.1e}" for w, e in worst.items()))
