"""``jaxdyn.io.mujoco_state``: jaxdyn <-> MuJoCo states, forces and mass matrices.

On one model with every joint type (free, ball, revolute, continuous, prismatic) whose dof
order differs between jaxdyn and MuJoCo: round trips both ways, batches equal to single
states, the free joint's convention checked against MuJoCo's own body velocities, MuJoCo C's
dynamics against jaxdyn's, and the errors of a map that cannot be made.
"""

from __future__ import annotations

import subprocess
import sys
from functools import partial

import jax
import numpy as np
import pytest

import jaxdyn
from jaxdyn.builder import ModelError
from jaxdyn.io.mujoco_state import (
    MujocoMap,
    disable_constraints_and_passive,
    full_mass_matrix,
    mujoco_dynamics,
    rigid_body_mj_model,
)

mujoco = pytest.importorskip("mujoco")

N = 5


def _every_joint_model():
    """free base; a ball, a continuous hinge and a revolute/prismatic chain on it. In jaxdyn's
    order the wheel comes before the arm; MuJoCo's depth-first order puts the arm first."""
    b = jaxdyn.ModelBuilder()
    b.add_body("base", joint="free", mass=2.0, com=(0.01, 0.0, -0.02),
               inertia=np.diag([0.1, 0.2, 0.3]))
    b.add_body("ball", parent="base", joint="ball", xyz=(0.1, 0.0, 0.2), mass=1.0,
               com=(0.0, 0.1, 0.0), inertia=np.diag([0.01, 0.02, 0.03]), damping=0.3)
    b.add_body("wheel", parent="base", joint="continuous", axis=(0, 0, 1), xyz=(0, 0.3, 0),
               mass=0.5, inertia=np.diag([0.01, 0.01, 0.02]))
    b.add_body("arm", parent="ball", joint="revolute", axis=(0, 1, 1), xyz=(0, 0, 0.3),
               rpy=(0.1, 0.2, 0.3), mass=1.0, com=(0.1, 0, 0),
               inertia=np.diag([0.01, 0.02, 0.03]), lower=-1.0, upper=1.0, armature=0.05)
    b.add_body("slider", parent="arm", joint="prismatic", axis=(1, 0, 0), xyz=(0.2, 0, 0),
               mass=0.5, com=(0, 0, 0.1), inertia=np.diag([0.01, 0.01, 0.01]), damping=0.2)
    return b.build(np.float64)


@pytest.fixture(scope="module")
def setup():
    model = _every_joint_model()
    mj = rigid_body_mj_model(model)
    mm = MujocoMap(model, mj)
    keys = jax.random.split(jax.random.PRNGKey(0), N)
    q = np.asarray(jax.vmap(lambda k: jaxdyn.random_configuration(model, k))(keys))
    rng = np.random.default_rng(0)
    qd, qdd, tau = (rng.standard_normal((N, model.nv)) for _ in range(3))
    M = rng.standard_normal((N, model.nv, model.nv))
    return model, mj, mm, (q, qd, qdd, tau, M + np.swapaxes(M, -1, -2))


def test_the_dof_orders_differ(setup):
    model, mj, mm, _ = setup
    assert not np.array_equal(mm.v_index, np.arange(model.nv))
    assert not np.array_equal(mm.q_index, np.arange(model.nq))
    assert sorted(mm.q_index) == list(range(model.nq))
    assert sorted(mm.v_index) == list(range(model.nv))


def test_round_trips(setup):
    """jaxdyn -> MuJoCo -> jaxdyn is the identity, and MuJoCo -> jaxdyn -> MuJoCo too."""
    _, _, mm, (q, qd, qdd, tau, M) = setup
    for k in range(N):
        qk, vk = q[k], qd[k]
        pairs = {  # name: (to MuJoCo, to jaxdyn, a value)
            "q": (mm.qpos, mm.q, qk),
            "qd": (partial(mm.qvel, qk), partial(mm.qd, qk), vk),
            "qdd": (partial(mm.qacc, qk, vk), partial(mm.qdd, qk, vk), qdd[k]),
            "tau": (partial(mm.qfrc, qk), partial(mm.force, qk), tau[k]),
            "M": (partial(mm.mj_matrix, qk), partial(mm.matrix, qk), M[k]),
        }
        for name, (to_mj, to_jaxdyn, x) in pairs.items():
            np.testing.assert_allclose(to_jaxdyn(to_mj(x)), x, rtol=0, atol=1e-14,
                                       err_msg=f"{name} state {k}")
            np.testing.assert_allclose(to_mj(to_jaxdyn(x)), x, rtol=0, atol=1e-14,
                                       err_msg=f"{name} state {k}, from MuJoCo")
        np.testing.assert_array_equal(mm.q(mm.qpos(qk)), qk)


def test_T_is_the_velocity_map(setup):
    """qvel = T qd, T orthogonal, forces and mass matrices through T^T; power is the same."""
    model, _, mm, (q, qd, qdd, tau, M) = setup
    for k in range(N):
        T = mm.T(q[k])
        np.testing.assert_allclose(T.T @ T, np.eye(model.nv), atol=1e-14)
        np.testing.assert_allclose(mm.qvel(q[k], qd[k]), T @ qd[k], atol=1e-14)
        np.testing.assert_allclose(mm.force(q[k], tau[k]), T.T @ tau[k], atol=1e-14)
        np.testing.assert_allclose(mm.matrix(q[k], M[k]), T.T @ M[k] @ T, atol=1e-13)
        assert np.isclose(mm.qfrc(q[k], tau[k]) @ mm.qvel(q[k], qd[k]), tau[k] @ qd[k])


def test_free_joint_convention_against_mujoco(setup):
    """MuJoCo's own body velocities (mj_objectVelocity, body frame) at qvel(q, qd) are
    jaxdyn's body twists; qacc's w x v term is the derivative of the world velocity."""
    model, mj, mm, (q, qd, qdd, _, _) = setup
    d = mujoco.MjData(mj)
    for k in range(N):
        d.qpos[:], d.qvel[:] = mm.qpos(q[k]), mm.qvel(q[k], qd[k])
        mujoco.mj_forward(mj, d)
        ours = np.asarray(jaxdyn.body_velocities(model, q[k], qd[k]))
        for i, name in enumerate(model.body_names):
            b = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
            res = np.zeros(6)
            mujoco.mj_objectVelocity(mj, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 1)
            np.testing.assert_allclose(res, ours[i], atol=1e-12, err_msg=name)
    # qacc's linear part is d/dt of qvel's (R v): a central difference along (qd, qdd).
    lin = mm.v_index[model.v_slice(0)][3:]
    h = 1e-5
    for k in range(N):
        qm, qp = (np.asarray(jaxdyn.integrate_configuration(model, q[k], qd[k], s * h))
                  for s in (-1.0, 1.0))
        vp, vm = mm.qvel(qp, qd[k] + h * qdd[k]), mm.qvel(qm, qd[k] - h * qdd[k])
        dv = (vp[lin] - vm[lin]) / (2 * h)
        np.testing.assert_allclose(dv, mm.qacc(q[k], qd[k], qdd[k])[lin], rtol=1e-7, atol=1e-8)


def test_batches_equal_single_states(setup):
    """Leading batch axes give what each state gives (to round-off: a batch's quaternions
    are normalised along an axis, one state's as a vector)."""
    _, _, mm, (q, qd, qdd, tau, M) = setup
    one = [mm.state(q[k], qd[k], qdd[k], tau[k]) for k in range(N)]
    for got, want in zip(mm.state(q, qd, qdd, tau), zip(*one)):
        np.testing.assert_allclose(got, np.stack(want), rtol=1e-14, atol=1e-14)
    single = {
        "q": lambda k: mm.q(mm.qpos(q[k])),
        "qd": lambda k: mm.qd(q[k], qd[k]),
        "qdd": lambda k: mm.qdd(q[k], qd[k], qdd[k]),
        "force": lambda k: mm.force(q[k], tau[k]),
        "matrix": lambda k: mm.matrix(q[k], M[k]),
        "mj_matrix": lambda k: mm.mj_matrix(q[k], M[k]),
        "T": lambda k: mm.T(q[k]),
    }
    batched = {
        "q": mm.q(mm.qpos(q)), "qd": mm.qd(q, qd), "qdd": mm.qdd(q, qd, qdd),
        "force": mm.force(q, tau), "matrix": mm.matrix(q, M), "mj_matrix": mm.mj_matrix(q, M),
        "T": mm.T(q),
    }
    for name, f in single.items():
        np.testing.assert_allclose(batched[name], np.stack([f(k) for k in range(N)]),
                                   rtol=1e-14, atol=1e-14, err_msg=name)
    # Two leading axes, and float32 input (computed in float64).
    q2 = q[:4].reshape(2, 2, -1).astype(np.float32)
    qvel = mm.qvel(q2, qd[:4].reshape(2, 2, -1))
    assert qvel.shape == (2, 2, mm.nv) and qvel.dtype == np.float64
    np.testing.assert_allclose(qvel.reshape(4, -1), mm.qvel(q2.reshape(4, -1), qd[:4]))


def test_mujoco_dynamics_matches_jaxdyn(setup):
    """MuJoCo C through the map (constraints, springs and dampers off) is jaxdyn's ID, M,
    bias and FD; a batch gives what each state gives."""
    model, _, mm, (q, qd, qdd, tau, _) = setup
    batched = mujoco_dynamics(mm, q, qd, qdd, tau)
    for k in range(N):
        ref = mujoco_dynamics(mm, q[k], qd[k], qdd[k], tau[k])
        ours = {
            "inverse_dynamics": jaxdyn.inverse_dynamics(model, q[k], qd[k], qdd[k]),
            "mass_matrix": jaxdyn.mass_matrix(model, q[k]),
            "bias_forces": jaxdyn.bias_forces(model, q[k], qd[k]),
            "forward_dynamics": jaxdyn.forward_dynamics(model, q[k], qd[k], tau[k]),
        }
        assert set(ref) == set(ours)
        for name, want in ours.items():
            np.testing.assert_allclose(ref[name], np.asarray(want), rtol=1e-9, atol=1e-9,
                                       err_msg=f"{name} state {k}")
            np.testing.assert_allclose(batched[name][k], ref[name], rtol=0, atol=1e-13)


def test_dynamics_converts_what_it_is_given(setup):
    _, _, mm, (q, qd, _, tau, M) = setup
    out = mm.dynamics(q, qd, qfrc_inverse=tau)
    assert list(out) == ["inverse_dynamics"]
    with pytest.raises(ValueError, match="need the mass matrix"):
        mm.dynamics(q, qd, qfrc_bias=tau)
    out = mm.dynamics(q, qd, M=M, qfrc_bias=np.zeros_like(tau))
    acc0 = mm.qacc(q, qd, np.zeros_like(qd))
    np.testing.assert_allclose(out["bias_forces"], mm.force(q, np.einsum("bij,bj->bi", M, acc0)))


def test_rigid_body_model_and_mass_matrix(setup):
    model, mj, mm, (q, qd, _, _, _) = setup
    bits = mujoco.mjtDisableBit
    for bit in (bits.mjDSBL_CONSTRAINT, bits.mjDSBL_SPRING, bits.mjDSBL_DAMPER):
        assert mj.opt.disableflags & int(bit)
    assert mj.dof_damping.max() > 0  # the model has damping, switched off
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = mm.qpos(q[0]), mm.qvel(q[0], qd[0])
    mujoco.mj_forward(mj, d)
    np.testing.assert_array_equal(d.qfrc_passive, 0.0)
    M = full_mass_matrix(mj, d)
    np.testing.assert_allclose(mm.matrix(q[0], M), np.asarray(jaxdyn.mass_matrix(model, q[0])),
                               rtol=1e-10, atol=1e-12)
    fresh = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model))
    assert disable_constraints_and_passive(fresh) is fresh
    assert fresh.opt.disableflags == mj.opt.disableflags


# --------------------------------------------------------------------------------------------
# errors


def _two_joints(first: str, second: str, names=("a", "b")):
    b = jaxdyn.ModelBuilder()
    b.add_body("one", joint=first, joint_name=names[0], mass=1.0, inertia=np.eye(3) * 0.1)
    b.add_body("two", parent="one", joint=second, joint_name=names[1], xyz=(0, 0, 0.5),
               mass=1.0, com=(0.1, 0, 0), inertia=np.eye(3) * 0.1)
    return b.build(np.float64)


def test_error_nq_nv_differ(setup):
    model, _, _, _ = setup
    other = rigid_body_mj_model(_two_joints("revolute", "revolute"))
    with pytest.raises(ModelError, match=r"nq/nv differ: jaxdyn 14/12, MuJoCo 2/2"):
        MujocoMap(model, other)


def test_error_missing_joint():
    model = _two_joints("revolute", "prismatic")
    mj = rigid_body_mj_model(_two_joints("revolute", "prismatic", names=("a", "c")))
    with pytest.raises(ModelError, match=r"MuJoCo model has no joint 'b' \(jaxdyn joint 1, "
                                         r"body 'two'\); joints are matched by name"):
        MujocoMap(model, mj)


def test_error_joint_dimensions_differ():
    model = _two_joints("ball", "revolute")
    mj = rigid_body_mj_model(_two_joints("revolute", "ball"))  # same names and sizes
    with pytest.raises(ModelError, match=r"joint 'a': jaxdyn's ball joint has nq/nv 4/3, "
                                         r"MuJoCo's 1/1"):
        MujocoMap(model, mj)


def test_error_duplicate_joint_name():
    model = _two_joints("revolute", "revolute", names=("a", "a"))
    mj = rigid_body_mj_model(_two_joints("revolute", "revolute"))
    with pytest.raises(ModelError, match=r"jaxdyn joint name 'a' appears twice"):
        MujocoMap(model, mj)


def test_importable_without_mujoco():
    """The module imports no mujoco at import time (mujoco stays optional)."""
    code = ("import sys; sys.modules['mujoco'] = None\n"
            "import jaxdyn, jaxdyn.io.mujoco_state as ms\n"
            "print(ms.MujocoMap.__name__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "MujocoMap"
