"""Frame Jacobians, velocities and accelerations against autodiff of the forward kinematics,
against Pinocchio (getFrameJacobian, getFrameVelocity, getFrameAcceleration,
getFrameClassicalAcceleration) and MuJoCo (mj_jac)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import cases, get, pinocchio_model, random_state, robot, robots, stacked_states
from reference import MujocoMap, PinocchioMap

import jaxdyn
from jaxdyn.jacobians import REFERENCES

OFFSET = np.array([0.1, -0.2, 0.05])


def _autodiff_checks(model, q, qd, qdd, target):
    """(J, J from autodiff, V, J qd, A, dV/dt by autodiff) for every reference."""
    k = model.frame_names.index(target)

    def pose(q):
        R, p = jaxdyn.frame_poses(model, q)
        return R[k], p[k] + R[k] @ OFFSET.astype(R.dtype)

    chart = lambda d: jaxdyn.local_chart(model, q, d)
    zero = jnp.zeros(model.nv, qd.dtype)
    R0, _ = pose(q)
    dp = jax.jacfwd(lambda d: pose(chart(d))[1])(zero)
    dR = jax.jacfwd(lambda d: pose(chart(d))[0])(zero)  # (3, 3, nv)
    W = jnp.einsum("ijk,lj->ilk", dR, R0)  # dR R^T: skew, world angular velocity per dof
    J_autodiff = jnp.concatenate([jnp.stack([W[2, 1], W[0, 2], W[1, 0]]), dp])
    out = {"J_lwa_autodiff": J_autodiff}
    for ref in REFERENCES:
        J = jaxdyn.frame_jacobian(model, q, target, OFFSET, ref)
        V = jaxdyn.frame_velocity(model, q, qd, target, OFFSET, ref)
        A = jaxdyn.frame_acceleration(model, q, qd, qdd, target, OFFSET, ref)
        moving = lambda e, ref=ref: jaxdyn.frame_velocity(
            model, jaxdyn.local_chart(model, q, e * qd), qd + e * qdd, target, OFFSET, ref)
        e0 = jnp.zeros((), qd.dtype)
        out[ref] = {"J": J, "V": V, "Jqd": J @ qd, "A": A,
                    "dVdt": jax.jvp(moving, (e0,), (jnp.ones_like(e0),))[1],
                    "Jdot_qd": jaxdyn.jacobian_dot_times_qd(model, q, qd, target, OFFSET, ref)}
    out["point"] = jaxdyn.point_jacobian(model, q, target, OFFSET)
    return out


@pytest.mark.parametrize("name, dtype", cases(
    ("mixed_tree", np.float32), ("mixed_tree", np.float64), ("planar_2r", np.float64),
    ("panda", np.float32)))
def test_against_autodiff_of_kinematics(name, dtype):
    """Every joint type is in the (floating) mixed tree, checked in both dtypes; the 2R and
    the Panda are chains, one dtype each (the same code; compile time is the cost)."""
    model = get(name, dtype)
    target = model.frame_names[-1]
    q, qd, qdd, _ = stacked_states(model, range(2), dtype)
    fn = jax.jit(jax.vmap(_autodiff_checks, in_axes=(None, 0, 0, 0, None)),
                 static_argnums=4)
    out = jax.tree_util.tree_map(np.asarray, fn(model, q, qd, qdd, target))
    for b in range(len(q)):
        lwa = out["local_world_aligned"]
        assert_close(lwa["J"][b], out["J_lwa_autodiff"][b], dtype, what=f"{name} J vs autodiff")
        assert_close(out["point"][b], lwa["J"][b][3:], dtype, what="point Jacobian")
        for ref in REFERENCES:
            r = out[ref]
            assert_close(r["V"][b], r["Jqd"][b], dtype, what=f"{name} {ref} V == J qd")
            assert_close(r["A"][b], r["dVdt"][b], dtype, what=f"{name} {ref} A == dV/dt")
        zero_qdd = {ref: out[ref]["A"][b] - out[ref]["J"][b] @ np.asarray(qdd[b], np.float64)
                    for ref in REFERENCES}
        for ref in REFERENCES:
            assert_close(out[ref]["Jdot_qd"][b], zero_qdd[ref], dtype,
                         what=f"{name} {ref} Jdot qd == A - J qdd")


@pytest.mark.parametrize("name", robots("pinocchio", "urdf", "sample"))
def test_against_pinocchio(name):
    pin = pytest.importorskip("pinocchio")
    model, pmodel, frame = get(name), pinocchio_model(name), robot(name).frame
    pm, data = PinocchioMap(model, pmodel), pmodel.createData()
    fid = pmodel.getFrameId(frame)
    swap = np.block([[np.zeros((3, 3)), np.eye(3)], [np.eye(3), np.zeros((3, 3))]])
    refs = {"local": pin.LOCAL, "world": pin.WORLD,
            "local_world_aligned": pin.LOCAL_WORLD_ALIGNED}
    for seed in range(2):
        q, qd, qdd, _ = random_state(model, seed)
        pin.forwardKinematics(pmodel, data, pm.q(q), pm.v(qd), pm.v(qdd))
        pin.computeJointJacobians(pmodel, data, pm.q(q))
        pin.updateFramePlacements(pmodel, data)
        for name, rf in refs.items():
            J_pin = swap @ pin.getFrameJacobian(pmodel, data, fid, rf) @ pm.P
            np.testing.assert_allclose(jaxdyn.frame_jacobian(model, q, frame, reference=name),
                                       J_pin, atol=1e-10, err_msg=name)
            V_pin = swap @ pin.getFrameVelocity(pmodel, data, fid, rf).vector
            np.testing.assert_allclose(jaxdyn.frame_velocity(model, q, qd, frame,
                                                             reference=name), V_pin, atol=1e-10)
            if name == "local_world_aligned":  # d/dt of the world-aligned velocity
                A_pin = pin.getFrameClassicalAcceleration(pmodel, data, fid, rf).vector
            else:
                A_pin = pin.getFrameAcceleration(pmodel, data, fid, rf).vector
            np.testing.assert_allclose(
                jaxdyn.frame_acceleration(model, q, qd, qdd, frame, reference=name),
                swap @ A_pin, atol=1e-9, err_msg=name)


def test_against_mujoco_mj_jac():
    mujoco = pytest.importorskip("mujoco")
    model = get("panda")
    mj = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model))
    data = mujoco.MjData(mj)
    mm = MujocoMap(model, mj)
    for seed in range(3):
        q = random_state(model, seed)[0]
        data.qpos[:] = mm.qpos(q)
        mujoco.mj_kinematics(mj, data)
        mujoco.mj_comPos(mj, data)
        for body in model.body_names[2::3]:
            bid = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, body)
            point = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ OFFSET
            jacp, jacr = np.zeros((3, mj.nv)), np.zeros((3, mj.nv))
            mujoco.mj_jac(mj, data, jacp, jacr, point, bid)
            T = mm.T(q)
            J = jaxdyn.frame_jacobian(model, q, body, OFFSET)
            np.testing.assert_allclose(J[3:], jacp @ T, atol=1e-10, err_msg=body)
            np.testing.assert_allclose(J[:3], jacr @ T, atol=1e-10, err_msg=body)


def test_unknown_target_names_the_choices():
    model = get("planar_2r")
    with pytest.raises(jaxdyn.ModelError, match="no body or frame named 'hand'.*end_effector"):
        jaxdyn.frame_jacobian(model, np.zeros(2), "hand")
    with pytest.raises(ValueError, match="reference must be one of"):
        jaxdyn.frame_jacobian(model, np.zeros(2), "link2", reference="body")
    with pytest.raises(ValueError, match=r"offset must have shape \(3,\)"):
        jaxdyn.frame_jacobian(model, np.zeros(2), "link2", np.zeros(2))
