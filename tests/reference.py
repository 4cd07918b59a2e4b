"""Bridges to the reference libraries (MuJoCo C, MJX, Pinocchio): state and result
conversions between their conventions and jaxdyn's.

Conventions that differ, per joint, matched by joint NAME (dof orders may differ):

* MuJoCo free joint: qpos = [pos world, quat wxyz] (same as jaxdyn); qvel = [linear velocity of
  the body origin in WORLD, angular velocity in BODY]; jaxdyn: [angular; linear] both in body.
  So qvel = T qd with T = [[0, R], [I, 0]], and qacc = T qdd + [R (w x v); 0].
  Generalised forces and M transform with T^T (power is invariant).
* MuJoCo ball: same as jaxdyn (quat wxyz; angular velocity in the child frame).
* Pinocchio free flyer: q = [pos, quat xyzw], v = [linear; angular], both in the body frame,
  spatial-acceleration convention (as jaxdyn). Ball: quat xyzw.
"""

from __future__ import annotations

import os
import sysconfig

import numpy as np

import jaxdyn


def erd_path(relative: str) -> str:
    """Absolute path of a file shipped by the example-robot-data wheel (robots/...)."""
    root = os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix", "share",
                        "example-robot-data", "robots")
    return os.path.join(root, relative)


def jaxdyn_quantities(model, q, qd, qdd, tau):
    """jaxdyn's side of every reference comparison, keyed like ``mujoco_reference``."""
    return {
        "inverse_dynamics": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "mass_matrix": jaxdyn.mass_matrix(model, q),
        "bias_forces": jaxdyn.bias_forces(model, q, qd),
        "forward_dynamics": jaxdyn.forward_dynamics(model, q, qd, tau),
    }


def quat_to_matrix(quat):
    w, x, y, z = np.asarray(quat, float) / np.linalg.norm(quat)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


# --------------------------------------------------------------------------------------------
# MuJoCo


class MujocoMap:
    """Index maps between a jaxdyn model and an MjModel of the same robot (joint names)."""

    def __init__(self, model: jaxdyn.Model, mj_model):
        import mujoco

        self.model = model
        self.nq, self.nv = mj_model.nq, mj_model.nv
        assert (self.nq, self.nv) == (model.nq, model.nv), (
            f"nq/nv differ: jaxdyn {model.nq}/{model.nv}, MuJoCo {mj_model.nq}/{mj_model.nv}")
        self.joints = []
        for i, name in enumerate(model.joint_names):
            jid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
            assert jid >= 0, f"MuJoCo model has no joint {name!r}"
            self.joints.append((i, int(mj_model.jnt_qposadr[jid]), int(mj_model.jnt_dofadr[jid])))

    def T(self, q):
        """(nv, nv) with qvel_mj = T @ qd_jaxdyn."""
        q = np.asarray(q, float)
        T = np.zeros((self.nv, self.nv))
        for i, _, va in self.joints:
            sv = self.model.v_slice(i)
            n = sv.stop - sv.start
            if self.model.joint_types[i] == "free":
                R = quat_to_matrix(q[self.model.q_slice(i)][3:7])
                T[va:va + 3, sv.start + 3:sv.stop] = R
                T[va + 3:va + 6, sv.start:sv.start + 3] = np.eye(3)
            else:
                T[va:va + n, sv] = np.eye(n)
        return T

    def qpos(self, q):
        q = np.asarray(q, float)
        out = np.zeros(self.nq)
        for i, qa, _ in self.joints:
            sq = self.model.q_slice(i)
            out[qa:qa + sq.stop - sq.start] = q[sq]
        return out

    def qvel(self, q, qd):
        return self.T(q) @ np.asarray(qd, float)

    def qacc(self, q, qd, qdd):
        """MuJoCo qacc of a jaxdyn (q, qd, qdd)."""
        q, qd = np.asarray(q, float), np.asarray(qd, float)
        out = self.T(q) @ np.asarray(qdd, float)
        for i, _, va in self.joints:
            if self.model.joint_types[i] == "free":
                sv = self.model.v_slice(i)
                w, v = qd[sv][:3], qd[sv][3:]
                R = quat_to_matrix(q[self.model.q_slice(i)][3:7])
                out[va:va + 3] += R @ np.cross(w, v)
        return out

    def qdd_from_qacc(self, q, qd, qacc):
        """jaxdyn qdd of a MuJoCo qacc (inverse of ``qacc``)."""
        zero = self.qacc(q, qd, np.zeros(self.nv))
        return np.linalg.solve(self.T(q), np.asarray(qacc, float) - zero)

    def force(self, q, qfrc):
        """jaxdyn generalised force (nv,) of a MuJoCo one."""
        return self.T(q).T @ np.asarray(qfrc, float)

    def matrix(self, q, M_mj):
        T = self.T(q)
        return T.T @ np.asarray(M_mj, float) @ T


def disable_constraints_and_passive(mj_model):
    """Turn off contacts, limits, friction loss and passive forces (in place)."""
    import mujoco

    bits = mujoco.mjtDisableBit
    for bit in (bits.mjDSBL_CONSTRAINT, bits.mjDSBL_SPRING, bits.mjDSBL_DAMPER):
        mj_model.opt.disableflags |= int(bit)
    return mj_model


def mujoco_reference(mj_model, model: jaxdyn.Model, q, qd, qdd, tau):
    """MuJoCo C's ID, M, bias and FD at one jaxdyn state, converted to jaxdyn's conventions.

    Constraints and passive forces are disabled in ``mj_model`` (in place) so that the
    rigid-body terms compare directly.
    """
    import mujoco

    disable_constraints_and_passive(mj_model)
    mm = MujocoMap(model, mj_model)
    d = mujoco.MjData(mj_model)
    d.qpos[:] = mm.qpos(q)
    d.qvel[:] = mm.qvel(q, qd)
    d.qacc[:] = mm.qacc(q, qd, qdd)
    mujoco.mj_inverse(mj_model, d)
    tau_id = mm.force(q, d.qfrc_inverse)
    M = np.zeros((mm.nv, mm.nv))
    mujoco.mj_fullM(mj_model, d, M)
    # qfrc_bias is the bias at MuJoCo's qacc = 0; jaxdyn's h is at qdd = 0, which for a free
    # joint is qacc = [R (w x v); 0].
    bias = mm.force(q, d.qfrc_bias + M @ mm.qacc(q, qd, np.zeros(mm.nv)))
    d.qfrc_applied[:] = np.linalg.solve(mm.T(q).T, np.asarray(tau, float))
    mujoco.mj_forward(mj_model, d)
    fd = mm.qdd_from_qacc(q, qd, d.qacc)
    return {"inverse_dynamics": tau_id, "mass_matrix": mm.matrix(q, M), "bias_forces": bias,
            "forward_dynamics": fd}


# --------------------------------------------------------------------------------------------
# Pinocchio


class PinocchioMap:
    """Index maps between a jaxdyn model and a pinocchio.Model (joint names; the free
    flyer is Pinocchio's "root_joint")."""

    def __init__(self, model: jaxdyn.Model, pin_model):
        self.model = model
        # nq may differ: Pinocchio stores a continuous joint as (cos, sin).
        assert pin_model.nv == model.nv, (
            f"nv differs: jaxdyn {model.nv}, Pinocchio {pin_model.nv}")
        self.nq, self.nv = pin_model.nq, pin_model.nv
        self.joints = []
        for i, name in enumerate(model.joint_names):
            assert pin_model.existJointName(name), f"Pinocchio model has no joint {name!r}"
            jid = pin_model.getJointId(name)
            self.joints.append((i, pin_model.idx_qs[jid], pin_model.idx_vs[jid]))
        # P: v_pin = P @ v_jaxdyn (a reordering).
        P = np.zeros((self.nv, self.nv))
        for i, _, va in self.joints:
            sv = self.model.v_slice(i)
            if model.joint_types[i] == "free":
                P[va:va + 3, sv.start + 3:sv.stop] = np.eye(3)
                P[va + 3:va + 6, sv.start:sv.start + 3] = np.eye(3)
            else:
                n = sv.stop - sv.start
                P[va:va + n, sv] = np.eye(n)
        self.P = P

    def q(self, q):
        q = np.asarray(q, float)
        out = np.zeros(self.nq)
        for i, qa, _ in self.joints:
            qi = q[self.model.q_slice(i)]
            jt = self.model.joint_types[i]
            if jt == "free":
                qi = np.concatenate([qi[:3], qi[4:7], qi[3:4]])
            elif jt == "ball":
                qi = np.concatenate([qi[1:4], qi[0:1]])
            elif jt == "continuous":
                qi = np.array([np.cos(qi[0]), np.sin(qi[0])])
            out[qa:qa + len(qi)] = qi
        return out

    def v(self, v):
        return self.P @ np.asarray(v, float)

    def from_v(self, v_pin):
        return self.P.T @ np.asarray(v_pin, float)

    def matrix(self, M_pin):
        return self.P.T @ np.asarray(M_pin, float) @ self.P


def pinocchio_reference(pin_model, model: jaxdyn.Model, q, qd, qdd, tau):
    """Pinocchio's ID (rnea), M (crba), bias (nle) and FD (aba) in jaxdyn's conventions.

    ``pin_model.armature`` must hold jaxdyn's armature in Pinocchio's dof order:
    ``pin_model.armature = PinocchioMap(model, pin_model).v(model.armature)``.
    """
    import pinocchio as pin

    pm = PinocchioMap(model, pin_model)
    data = pin_model.createData()
    qp, vp, ap = pm.q(q), pm.v(qd), pm.v(qdd)
    tau_id = pm.from_v(pin.rnea(pin_model, data, qp, vp, ap))
    M = pin.crba(pin_model, data, qp)
    M = np.triu(M) + np.triu(M, 1).T
    bias = pm.from_v(pin.nonLinearEffects(pin_model, data, qp, vp))
    fd = pm.from_v(pin.aba(pin_model, data, qp, vp, pm.v(tau)))
    return {"inverse_dynamics": tau_id, "mass_matrix": pm.matrix(M), "bias_forces": bias,
            "forward_dynamics": fd}


def pinocchio_model_from(model: jaxdyn.Model):
    """The same tree built through Pinocchio's own API (no file in between): one joint per
    body (RevoluteUnaligned, RUBX/Y/Z, PrismaticUnaligned, Spherical, FreeFlyer), placements,
    inertias, gravity and armature.

    Joints are added depth-first: Pinocchio's algorithms assume every subtree's joints are
    contiguous (jaxdyn takes any topological order; with another order Pinocchio's crba is
    silently wrong)."""
    import pinocchio as pin

    m = np.asarray
    pm = pin.Model()
    pm.gravity = pin.Motion(m(model.gravity, float), np.zeros(3))
    children = {i: [j for j, p in enumerate(model.parents) if p == i] for i in
                range(-1, model.nbodies)}
    order, stack = [], list(reversed(children[-1]))
    while stack:
        i = stack.pop()
        order.append(i)
        stack.extend(reversed(children[i]))
    joint_ids = {}
    for i in order:
        jt = model.joint_types[i]
        axis = m(model.joint_axis[i], float)
        if jt == "revolute":
            jmodel = pin.JointModelRevoluteUnaligned(axis)
        elif jt == "continuous":  # Pinocchio's unbounded revolute joints: about x, y, z only
            jmodel = _unbounded_revolute(pin, axis)
        elif jt == "prismatic":
            jmodel = pin.JointModelPrismaticUnaligned(axis)
        else:
            jmodel = {"ball": pin.JointModelSpherical, "free": pin.JointModelFreeFlyer}[jt]()
        parent = 0 if model.parents[i] < 0 else joint_ids[model.parents[i]]
        placement = pin.SE3(m(model.joint_rotation[i], float), m(model.joint_translation[i],
                                                                  float))
        jid = pm.addJoint(parent, jmodel, placement, model.joint_names[i])
        inertia = pin.Inertia(float(model.mass[i]), m(model.com[i], float),
                              m(model.inertia[i], float))
        pm.appendBodyToJoint(jid, inertia, pin.SE3.Identity())
        joint_ids[i] = jid
    pm.armature = PinocchioMap(model, pm).v(m(model.armature, float))
    return pm


def _unbounded_revolute(pin, axis):
    for k, cls in enumerate((pin.JointModelRUBX, pin.JointModelRUBY, pin.JointModelRUBZ)):
        if np.allclose(axis, np.eye(3)[k]):
            return cls()
    raise ValueError(f"Pinocchio has no unbounded revolute joint about {axis}: use x, y or z")


# --------------------------------------------------------------------------------------------
# MJX


def mjx_quantities(mx, qpos, qvel, qacc, qfrc_applied):
    """MJX's inverse dynamics, full mass matrix, bias forces and forward dynamics at one
    state (MuJoCo's coordinates; ``mx`` from ``mjx.put_model``)."""
    from mujoco import mjx

    d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel, qacc=qacc)
    di = mjx.inverse(mx, d)
    df = mjx.forward(mx, d.replace(qfrc_applied=qfrc_applied))
    return di.qfrc_inverse, mjx.full_m(mx, di), di.qfrc_bias, df.qacc
