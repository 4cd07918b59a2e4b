"""jaxdyn against Pinocchio (float64, relative tolerance 1e-9) on example-robot-data URDFs.

Both sides read the same file: jaxdyn through ``jaxdyn.io.urdf.load_urdf`` (yourdfpy),
Pinocchio through its own URDF parser (``pin.buildModelFromUrdf``, no geometry). Compared at
random states: inverse dynamics (rnea), mass matrix (crba), bias forces (nonLinearEffects),
forward dynamics (aba) and the world poses of every link frame (framesForwardKinematics).
A random armature is set on both sides so that its handling is compared too.

Each robot's kernels are jitted once (one function returning everything, vmapped over the
batch of states), so the file stays fast.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest
from models import get, pinocchio_model, robots
from reference import (
    PinocchioMap,
    jaxdyn_quantities,
    pinocchio_reference,
    with_random_armature,
)

import jaxdyn

pin = pytest.importorskip("pinocchio")

RTOL = 1e-9
NSTATES = 4
QUANTITIES = ("inverse_dynamics", "mass_matrix", "bias_forces", "forward_dynamics")

# The registry's URDF robots compared with Pinocchio (tests/models.py): the Panda, Kinova
# (continuous joints), Solo12 and TALOS (floating base). Mimic joints: Pinocchio's parser
# treats them as independent joints by default, and so does the loader's ignore_mimic=True.
# (ID, M and FD of every example-robot-data URDF are in test_corpus.py; these add bias forces
# and frame poses.)


def _all_quantities(model, q, qd, qdd, tau):
    R, p = jaxdyn.frame_poses(model, q)
    return {
        **jaxdyn_quantities(model, q, qd, qdd, tau),
        "frame_rotation": R,
        "frame_translation": p,
    }


_batched = jax.jit(jax.vmap(_all_quantities, in_axes=(None, 0, 0, 0, 0)))


@pytest.fixture(scope="module", params=robots("pinocchio", "urdf"))
def robot(request):
    """Both models of one robot, a batch of random states and jaxdyn's results on it."""
    name = request.param
    model = get(name)
    pin_model = pinocchio_model(name)

    rng = np.random.default_rng(sum(map(ord, name)))
    # A random armature on every 1-dof joint (none on the free joint): both sides get it.
    model, pin_model = with_random_armature(model, pin_model, rng, 0.01, 0.1)
    pm = PinocchioMap(model, pin_model)

    keys = jax.random.split(jax.random.PRNGKey(rng.integers(2**31)), NSTATES)
    q = np.asarray(jax.vmap(lambda k: jaxdyn.random_configuration(model, k))(keys))
    qd, qdd, tau = (rng.standard_normal((NSTATES, model.nv)) for _ in range(3))
    ours = jax.tree_util.tree_map(np.asarray, _batched(model, q, qd, qdd, tau))
    return {"name": name, "model": model, "pin_model": pin_model, "map": pm,
            "states": (q, qd, qdd, tau), "ours": ours}


def _rel_err(actual, expected):
    scale = max(1.0, float(np.max(np.abs(expected))))
    return float(np.max(np.abs(np.asarray(actual) - np.asarray(expected)))) / scale


def test_dynamics_match_pinocchio(robot):
    model, pin_model = robot["model"], robot["pin_model"]
    q, qd, qdd, tau = robot["states"]
    worst = dict.fromkeys(QUANTITIES, 0.0)
    for k in range(NSTATES):
        ref = pinocchio_reference(pin_model, model, q[k], qd[k], qdd[k], tau[k])
        for what in QUANTITIES:
            err = _rel_err(robot["ours"][what][k], ref[what])
            worst[what] = max(worst[what], err)
            assert err <= RTOL, (f"{robot['name']} {what} state {k}: relative error "
                                 f"{err:.3e} > {RTOL:.0e}")
    print(f"\n[pinocchio] {robot['name']:16s} nq={model.nq:3d} nv={model.nv:3d} "
          + " ".join(f"{w}={e:.1e}" for w, e in worst.items()))


def test_frame_poses_match_pinocchio(robot):
    """oMf of every link frame (Pinocchio BODY frames) equals jaxdyn.frame_poses."""
    model, pin_model, pm = robot["model"], robot["pin_model"], robot["map"]
    q = robot["states"][0]
    data = pin_model.createData()
    names = [n for n in model.frame_names if pin_model.existFrame(n, pin.FrameType.BODY)]
    assert len(names) == len(model.frame_names), (
        f"frames missing in Pinocchio: {set(model.frame_names) - set(names)}")
    worst = 0.0
    for k in range(NSTATES):
        pin.framesForwardKinematics(pin_model, data, pm.q(q[k]))
        for name in names:
            f = model.frame_index(name)
            oMf = data.oMf[pin_model.getFrameId(name, pin.FrameType.BODY)]
            err = max(_rel_err(robot["ours"]["frame_rotation"][k, f], oMf.rotation),
                      _rel_err(robot["ours"]["frame_translation"][k, f], oMf.translation))
            worst = max(worst, err)
            assert err <= RTOL, f"{robot['name']} frame {name!r} state {k}: error {err:.3e}"
    print(f"\n[pinocchio] {robot['name']:16s} {len(names)} frames, max error {worst:.1e}")
