"""States and results of a jaxdyn ``Model`` in MuJoCo's coordinates, and back.

    from jaxdyn.io.mujoco_state import MujocoMap, mujoco_dynamics, rigid_body_mj_model

    mj_model = rigid_body_mj_model(model)          # to_mjcf, compiled, rigid-body terms only
    mm = MujocoMap(model, mj_model)                 # index maps, matched by joint name
    qpos, qvel, qacc, qfrc = mm.state(q, qd, qdd, tau)     # MuJoCo's coordinates
    ref = mujoco_dynamics(mm, q, qd, qdd, tau)      # MuJoCo C's ID, M, bias, FD, as jaxdyn's

The same robot in jaxdyn and MuJoCo (``to_mjcf`` / ``from_mujoco``) has the same joints under
the same names, but the dofs may be in another order and two joint types use other
coordinates. Per joint, matched by NAME:

* hinge / slide (jaxdyn revolute, continuous, prismatic): the same scalar ``q``, ``qd``, ``qdd``
  and force; only the position in the vectors differs.
* ball: the same quaternion (wxyz) and the same angular velocity in the child body frame.
* free: ``qpos`` = [position in the world (3), quaternion wxyz (4)], as jaxdyn's ``q``. jaxdyn's
  velocity is the body twist ``[w; v]`` (angular, then linear velocity of the body origin,
  both in the BODY frame); MuJoCo's ``qvel`` is ``[R v; w]`` (linear velocity of the origin in
  the WORLD frame, then the angular velocity in the body frame), ``R`` the body's rotation
  (from the quaternion). So ``qvel = T(q) qd`` with ``T = [[0, R], [I, 0]]`` on that joint's
  dofs, and ``qacc = T qdd + [R (w x v); 0]`` (the time derivative of ``R v``). Generalised
  forces map so that power is the same, ``tau = T^T qfrc``, and the mass matrix
  ``M = T^T M_mj T``.

``T`` is a permutation matrix with the free joints' ``R`` blocks in it; every method here applies
it directly (no linear solve), so for robots without free joints the conversions are exact
reorderings.

Shapes: every method takes NumPy-convertible arrays with any leading batch axes, e.g. ``q``
(nq,) for one state or (B, nq) for B states, and returns float64 NumPy arrays of the same
leading shape: q (..., nq), qd/qdd/tau/qvel/qacc/qfrc (..., nv), M (..., nv, nv). ``q`` is
always jaxdyn's (the quaternions in it are the same as in ``qpos``: ``mm.q(qpos)`` gives it).

Also here: ``disable_constraints_and_passive`` (an MjModel with rigid-body terms only, so that
its ``qfrc_inverse``, ``qM``, ``qfrc_bias`` and ``qacc`` compare directly with jaxdyn's),
``rigid_body_mj_model`` (``to_mjcf`` + that), ``full_mass_matrix`` (dense ``M`` of an MjData,
for old and new MuJoCo) and ``mujoco_dynamics`` (MuJoCo C on a batch of jaxdyn states).

``mujoco`` is imported only inside the functions that need it: ``import jaxdyn`` and this
module work without it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..model import FREE, Model, ModelError
from .mujoco import quat_to_rotation, to_mjcf

__all__ = ["MujocoMap", "disable_constraints_and_passive", "full_mass_matrix",
           "mujoco_dynamics", "rigid_body_mj_model"]


def _rotate(R, x):
    """R @ x over leading axes: R (..., 3, 3), x (..., 3)."""
    return np.einsum("...ij,...j->...i", R, x)


def _rotate_back(R, x):
    """R^T @ x over leading axes."""
    return np.einsum("...ji,...j->...i", R, x)


class _Free(NamedTuple):
    """Where a free joint's pieces are: its quaternion in jaxdyn's q, MuJoCo's linear dofs,
    jaxdyn's angular and linear dofs."""

    quat: slice
    lin: slice
    w: slice
    v: slice


class MujocoMap:
    """The index map between a jaxdyn ``Model`` and an ``MjModel`` of the same robot (joints
    matched by name), and the conversions of states, forces and mass matrices (see the module
    notes for the conventions and shapes).

    Args:
        model: the jaxdyn model.
        mj_model: a compiled ``mujoco.MjModel`` with a joint of the same name, number of
            coordinates and of dofs for every jaxdyn joint, and no other joint.
    Raises:
        ModelError: nq or nv differ, MuJoCo has no joint of a jaxdyn joint's name, a joint has
            other dimensions in MuJoCo, or two jaxdyn joints share a name.

    Attributes:
        model, mj_model: the two models; ``nq``, ``nv``: their sizes.
        joints: per jaxdyn joint, ``(jaxdyn joint index, MuJoCo qpos address, MuJoCo dof
            address)``.
        q_index: (nq,) ints, ``qpos[..., q_index] == q``.
        v_index: (nv,) ints, the MuJoCo dof of each jaxdyn dof (a free joint's ``[w; v]`` go
            to MuJoCo's ``[angular; linear]`` slots); ``qvel[..., v_index] == qd`` but for the
            free joints' rotation.
    """

    def __init__(self, model: Model, mj_model):
        if (mj_model.nq, mj_model.nv) != (model.nq, model.nv):
            raise ModelError(f"nq/nv differ: jaxdyn {model.nq}/{model.nv}, MuJoCo "
                             f"{mj_model.nq}/{mj_model.nv}")
        self.model, self.mj_model = model, mj_model
        self.nq, self.nv = model.nq, model.nv
        self.joints = [(i, *self._mujoco_joint(i)) for i in range(model.nbodies)]
        self.q_index = np.zeros(self.nq, dtype=int)
        self.v_index = np.zeros(self.nv, dtype=int)
        self._free: list[_Free] = []
        for i, qa, va in self.joints:
            sq, sv = model.q_slice(i), model.v_slice(i)
            self.q_index[sq] = np.arange(qa, qa + sq.stop - sq.start)
            if model.joint_types[i] == FREE:
                self.v_index[sv] = [va + 3, va + 4, va + 5, va, va + 1, va + 2]
                self._free.append(_Free(slice(sq.start + 3, sq.start + 7), slice(va, va + 3),
                                        slice(sv.start, sv.start + 3),
                                        slice(sv.start + 3, sv.start + 6)))
            else:
                self.v_index[sv] = np.arange(va, va + sv.stop - sv.start)

    def _mujoco_joint(self, i: int) -> tuple[int, int]:
        """(qpos address, dof address) of the MuJoCo joint named as jaxdyn's joint ``i``,
        checked to have the same dimensions."""
        import mujoco

        m, model = self.mj_model, self.model
        name = model.joint_names[i]
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)
        if jid < 0:  # an unnamed MuJoCo joint: from_mujoco calls it f"{body}_joint{k}"
            from .mujoco import joint_name

            jid = next((j for j in range(m.njnt) if not mujoco.mj_id2name(
                m, mujoco.mjtObj.mjOBJ_JOINT, j) and joint_name(m, j) == name), -1)
        if jid < 0:
            raise ModelError(f"MuJoCo model has no joint {name!r} (jaxdyn joint {i}, body "
                             f"{model.body_names[i]!r}); joints are matched by name")
        if name in model.joint_names[:i]:
            raise ModelError(f"jaxdyn joint name {name!r} appears twice; joints are matched "
                             "by name")
        qa, va = int(m.jnt_qposadr[jid]), int(m.jnt_dofadr[jid])
        # MuJoCo's addresses grow with the joint id: a joint ends where the next one starts.
        last = jid + 1 == m.njnt
        nq_mj = (m.nq if last else int(m.jnt_qposadr[jid + 1])) - qa
        nv_mj = (m.nv if last else int(m.jnt_dofadr[jid + 1])) - va
        sq, sv = model.q_slice(i), model.v_slice(i)
        if (nq_mj, nv_mj) != (sq.stop - sq.start, sv.stop - sv.start):
            raise ModelError(f"joint {name!r}: jaxdyn's {model.joint_types[i]} joint has nq/nv "
                             f"{sq.stop - sq.start}/{sv.stop - sv.start}, MuJoCo's "
                             f"{nq_mj}/{nv_mj}")
        return qa, va

    # ---- helpers ------------------------------------------------------------------------

    def _rotations(self, q):
        """Per free joint, its rotation R (..., 3, 3) at ``q``."""
        q = np.asarray(q, float)
        return [quat_to_rotation(q[..., f.quat]) for f in self._free]

    def _to_mujoco(self, x):
        """A jaxdyn dof vector (..., nv) reordered into MuJoCo's dofs (no rotation)."""
        x = np.asarray(x, float)
        out = np.empty(x.shape, float)
        out[..., self.v_index] = x
        return out

    def _twists(self, qd):
        """Per free joint, (w, v) of jaxdyn's ``qd`` (..., 3) each."""
        qd = np.asarray(qd, float)
        return [(qd[..., f.w], qd[..., f.v]) for f in self._free]

    # ---- jaxdyn -> MuJoCo ---------------------------------------------------------------

    def qpos(self, q):
        """MuJoCo ``qpos`` (..., nq) of jaxdyn's ``q`` (..., nq)."""
        q = np.asarray(q, float)
        out = np.empty(q.shape, float)
        out[..., self.q_index] = q
        return out

    def qvel(self, q, qd):
        """MuJoCo ``qvel`` (..., nv) = T(q) qd."""
        out = self._to_mujoco(qd)
        for R, f in zip(self._rotations(q), self._free):
            out[..., f.lin] = _rotate(R, out[..., f.lin])
        return out

    def qacc(self, q, qd, qdd):
        """MuJoCo ``qacc`` (..., nv) = T(q) qdd + [R (w x v); 0] per free joint."""
        out = self._to_mujoco(qdd)
        for R, (w, v), f in zip(self._rotations(q), self._twists(qd), self._free):
            out[..., f.lin] = _rotate(R, out[..., f.lin] + np.cross(w, v))
        return out

    def qfrc(self, q, tau):
        """MuJoCo generalised force (..., nv) (``qfrc_applied``) doing jaxdyn's ``tau``'s work:
        T(q)^-T tau."""
        return self.qvel(q, tau)  # T^-T = T: T is orthogonal

    def mj_matrix(self, q, M):
        """MuJoCo's mass matrix (..., nv, nv) of jaxdyn's ``M``: T^-T M T^-1 = T M T^T."""
        T = self.T(q)
        return np.einsum("...ik,...kl,...jl->...ij", T, np.asarray(M, float), T)

    def state(self, q, qd, qdd, tau):
        """(qpos, qvel, qacc, qfrc_applied) of a jaxdyn state, for MjData / MJX."""
        return self.qpos(q), self.qvel(q, qd), self.qacc(q, qd, qdd), self.qfrc(q, tau)

    def T(self, q):
        """(..., nv, nv) with ``qvel = T @ qd``; orthogonal (a permutation with the free
        joints' rotations in it), so also ``qfrc = T @ tau``."""
        q = np.asarray(q, float)[..., None, :]  # one state per column of the identity
        eye = np.broadcast_to(np.eye(self.nv), q.shape[:-2] + (self.nv, self.nv))
        return np.swapaxes(self.qvel(q, eye), -1, -2)

    # ---- MuJoCo -> jaxdyn ---------------------------------------------------------------

    def q(self, qpos):
        """jaxdyn's ``q`` (..., nq) of MuJoCo's ``qpos``."""
        return np.asarray(qpos, float)[..., self.q_index]

    def qd(self, q, qvel):
        """jaxdyn's ``qd`` (..., nv) = T(q)^-1 qvel."""
        x = np.array(qvel, float)
        for R, f in zip(self._rotations(q), self._free):
            x[..., f.lin] = _rotate_back(R, x[..., f.lin])
        return x[..., self.v_index]

    def qdd(self, q, qd, qacc):
        """jaxdyn's ``qdd`` (..., nv) of MuJoCo's ``qacc`` (the inverse of ``qacc``)."""
        x = np.array(qacc, float)
        for R, (w, v), f in zip(self._rotations(q), self._twists(qd), self._free):
            x[..., f.lin] = _rotate_back(R, x[..., f.lin]) - np.cross(w, v)
        return x[..., self.v_index]

    def force(self, q, qfrc):
        """jaxdyn's generalised force (..., nv) of a MuJoCo one: T(q)^T qfrc."""
        return self.qd(q, qfrc)  # T^T = T^-1: T is orthogonal

    def matrix(self, q, M_mj):
        """jaxdyn's mass matrix (..., nv, nv) of MuJoCo's: T^T M_mj T."""
        T = self.T(q)
        return np.einsum("...ki,...kl,...lj->...ij", T, np.asarray(M_mj, float), T)

    def dynamics(self, q, qd, *, qfrc_inverse=None, M=None, qfrc_bias=None, qacc=None):
        """MuJoCo's (or MJX's) results at jaxdyn states ``q, qd``, as jaxdyn's.

        Args:
            q, qd: the jaxdyn states they were computed at, (..., nq) and (..., nv).
            qfrc_inverse: ``mj_inverse``'s (..., nv); M: the dense mass matrix (..., nv, nv);
            qfrc_bias: (..., nv), needs ``M``; qacc: ``mj_forward``'s (..., nv). Any can be
                left out.
        Returns:
            A dict with ``inverse_dynamics``, ``mass_matrix``, ``bias_forces`` and
            ``forward_dynamics`` for those given. ``bias_forces`` is jaxdyn's ``h`` at
            ``qdd = 0``, which for a free joint is not MuJoCo's ``qacc = 0``:
            ``force(qfrc_bias + M qacc(q, qd, 0))``.
        """
        out = {}
        if qfrc_inverse is not None:
            out["inverse_dynamics"] = self.force(q, qfrc_inverse)
        if M is not None:
            out["mass_matrix"] = self.matrix(q, M)
        if qfrc_bias is not None:
            if M is None:
                raise ValueError("bias_forces need the mass matrix M too")
            acc0 = self.qacc(q, qd, np.zeros(np.shape(qd)))
            M = np.asarray(M, float)
            out["bias_forces"] = self.force(
                q, np.asarray(qfrc_bias, float) + np.einsum("...ij,...j->...i", M, acc0))
        if qacc is not None:
            out["forward_dynamics"] = self.qdd(q, qd, qacc)
        return out


# --------------------------------------------------------------------------------------------
# MuJoCo C


def disable_constraints_and_passive(mj_model):
    """Turn off contacts, limits, friction loss (constraints) and joint springs and dampers
    (passive forces) of ``mj_model``, in place, leaving the rigid-body terms; return it."""
    import mujoco

    bits = mujoco.mjtDisableBit
    for bit in (bits.mjDSBL_CONSTRAINT, bits.mjDSBL_SPRING, bits.mjDSBL_DAMPER):
        mj_model.opt.disableflags |= int(bit)
    return mj_model


def rigid_body_mj_model(model: Model, **to_mjcf_options):
    """The compiled ``MjModel`` of ``to_mjcf(model, **to_mjcf_options)`` with constraints and
    passive forces disabled (``disable_constraints_and_passive``)."""
    import mujoco

    return disable_constraints_and_passive(
        mujoco.MjModel.from_xml_string(to_mjcf(model, **to_mjcf_options)))


def full_mass_matrix(mj_model, mj_data) -> np.ndarray:
    """MuJoCo's dense mass matrix (nv, nv) of ``mj_data`` (its ``qM`` after ``mj_forward`` or
    ``mj_inverse``), for MuJoCo's old and new ``mj_fullM`` signatures."""
    import mujoco

    M = np.zeros((mj_model.nv, mj_model.nv))
    try:
        mujoco.mj_fullM(mj_model, mj_data, M)  # MuJoCo >= 3.5 / 4: (m, d, dst)
    except TypeError:
        mujoco.mj_fullM(mj_model, M, mj_data.qM)  # older: (m, dst, qM)
    return M


def mujoco_dynamics(mm: MujocoMap, q, qd, qdd, tau) -> dict:
    """MuJoCo C's inverse dynamics, mass matrix, bias forces and forward dynamics at jaxdyn
    states, in jaxdyn's conventions (``MujocoMap.dynamics``).

    Computed with ``mm.mj_model`` as it is: disable its constraints and passive forces first
    (``disable_constraints_and_passive``) to compare the rigid-body terms.

    Args:
        mm: the map of the jaxdyn model and the MjModel.
        q, qd, qdd, tau: jaxdyn states, (..., nq) and (..., nv) (any leading batch axes).
    Returns:
        ``{"inverse_dynamics", "mass_matrix", "bias_forces", "forward_dynamics"}``, float64,
        (..., nv) and (..., nv, nv).
    """
    import mujoco

    m, nv = mm.mj_model, mm.nv
    mj_in = mm.state(q, qd, qdd, tau)
    batch = mj_in[0].shape[:-1]
    qpos, qvel, qacc, qfrc = (x.reshape(-1, x.shape[-1]) for x in mj_in)
    n = qpos.shape[0]
    inv, bias, acc, M = np.zeros((n, nv)), np.zeros((n, nv)), np.zeros((n, nv)), np.zeros(
        (n, nv, nv))
    d = mujoco.MjData(m)
    for s in range(n):
        d.qpos[:], d.qvel[:], d.qacc[:], d.qfrc_applied[:] = qpos[s], qvel[s], qacc[s], 0.0
        mujoco.mj_inverse(m, d)
        inv[s], bias[s], M[s] = d.qfrc_inverse, d.qfrc_bias, full_mass_matrix(m, d)
        d.qfrc_applied[:] = qfrc[s]
        mujoco.mj_forward(m, d)
        acc[s] = d.qacc
    return mm.dynamics(q, qd, qfrc_inverse=inv.reshape(batch + (nv,)),
                       M=M.reshape(batch + (nv, nv)), qfrc_bias=bias.reshape(batch + (nv,)),
                       qacc=acc.reshape(batch + (nv,)))
