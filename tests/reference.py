"""Bridges to the reference libraries (MuJoCo C, MJX, Pinocchio): state and result
conversions between their conventions and jaxdyn's.

Conventions that differ, per joint, matched by joint NAME (dof orders may differ):

* MuJoCo free joint: qpos = [pos world, quat wxyz] (same as jaxdyn); qvel = [linear velocity of
  the body origin in WORLD, angular velocity in BODY]; jaxdyn: [angular; linear] both in body.
  So qvel = T qd with T = [[0, R], [I, 0]], and qacc = T qdd + [R (w x v); 0].
  Generalised forces and M transform with T^T (power is invariant).
* MuJoCo ball: same as jaxdyn (quat wxyz; angular velocity in the child frame).
  (These MuJoCo conversions live in ``jaxdyn.io.mujoco_state``.)
* Pinocchio free flyer: q = [pos, quat xyzw], v = [linear; angular], both in the body frame,
  spatial-acceleration convention (as jaxdyn). Ball: quat xyzw.
"""

from __future__ import annotations

import os
import sysconfig

import numpy as np

import jaxdyn
from jaxdyn.io.mujoco_state import (
    MujocoMap,
    disable_constraints_and_passive,
    mujoco_dynamics,
)


def erd_path(relative: str) -> str:
    """Absolute path of a file shipped by the example-robot-data wheel (robots/...)."""
    root = os.path.join(sysconfig.get_paths()["purelib"], "cmeel.prefix", "share",
                        "example-robot-data", "robots")
    return os.path.join(root, relative)


def with_random_armature(model, pin_model, rng, low: float, high: float):
    """(model, pin_model) with one random armature in [low, high) per 1-dof joint (none on
    free joints), the same on both sides (PinocchioMap also checks the joints match)."""
    import jax.numpy as jnp

    armature = np.zeros(model.nv)
    for i, jt in enumerate(model.joint_types):
        if jt != "free":
            armature[model.v_slice(i)] = rng.uniform(low, high)
    model = model.replace(armature=jnp.asarray(armature))
    pin_model.armature = PinocchioMap(model, pin_model).v(armature)  # [linear; angular]
    return model, pin_model


def jaxdyn_quantities(model, q, qd, qdd, tau):
    """jaxdyn's side of every reference comparison, keyed like ``mujoco_reference``."""
    return {
        "inverse_dynamics": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "mass_matrix": jaxdyn.mass_matrix(model, q),
        "bias_forces": jaxdyn.bias_forces(model, q, qd),
        "forward_dynamics": jaxdyn.forward_dynamics(model, q, qd, tau),
    }


# --------------------------------------------------------------------------------------------
# MuJoCo: the conversions are the package's (jaxdyn.io.mujoco_state), named here as before.


def mujoco_reference(mj_model, model: jaxdyn.Model, q, qd, qdd, tau):
    """MuJoCo C's ID, M, bias and FD at one jaxdyn state, converted to jaxdyn's conventions.

    Constraints and passive forces are disabled in ``mj_model`` (in place) so that the
    rigid-body terms compare directly.
    """
    disable_constraints_and_passive(mj_model)
    return mujoco_dynamics(MujocoMap(model, mj_model), q, qd, qdd, tau)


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
