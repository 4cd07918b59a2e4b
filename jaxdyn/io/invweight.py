"""MuJoCo's inverse weights of a ``Model``: ``body_invweight0``, ``dof_invweight0`` and
``stat.meaninertia`` (``mj_setConst``), the constants of a ``World``'s constraint impedance
(``mj_diagApprox``) and of its solver's scaling.

    w = invweights(model)           # at the neutral configuration (MuJoCo's qpos0)
    w.body        # (nbodies, 2): (translation, rotation) per body
    w.dof         # (nv,), jaxdyn's dof order
    w.meaninertia # ()

Per body, ``A = J M^-1 J^T`` (6, 6) with ``J`` the Jacobian of the body's centre of mass
(translation) and of its rotation: ``body = (trace A_tt / 3, trace A_rr / 3)``. Per joint,
the block of ``M^-1`` on its dofs: a 1-dof joint's diagonal entry, the mean of a ball joint's
three diagonal entries, a free joint's translation mean on its three linear dofs and rotation
mean on its three angular dofs. ``meaninertia`` is the mean of ``diag(M)``. Traces are
invariant under a change of velocity coordinates that rotates blocks (MuJoCo's free joint
moves in the world frame, jaxdyn's in the body frame), so jaxdyn's coordinates give MuJoCo's
numbers.

MuJoCo's "simple" bodies (``body_simple == 2``): a body moved only by axis-aligned slide
joints, hanging from the world, with no child body, its centre of mass at its origin and its
principal axes its own (as ``to_mjcf`` writes it) gets ``(1 / mass, 0)`` and its dofs
``1 / mass``, as MuJoCo does (armature ignored). That is MuJoCo's rule for a model written
by ``to_mjcf`` (one MuJoCo body per jaxdyn body); a MuJoCo body with several slide joints,
which ``from_mujoco`` splits into a chain of jaxdyn bodies, is not recognised (its
``world_from_mujoco`` values come from MuJoCo itself).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..joint_types import BALL, FREE, PRISMATIC, joint_type
from ..model import Model, ModelError

#: MuJoCo's ``mjMINVAL``, ``mjEPS`` and the compiler's frame tolerance (``kFrameEps``).
_MINVAL, _EPS, _FRAME_EPS = 1e-15, 1e-10, 1e-6


class Invweights(NamedTuple):
    """``body`` (nbodies, 2) (translation, rotation) per body, ``dof`` (nv,) per dof (jaxdyn's
    order), ``meaninertia`` () (float64 NumPy)."""

    body: np.ndarray
    dof: np.ndarray
    meaninertia: np.ndarray

    def of_geoms(self, geom_bodies) -> np.ndarray:
        """(ngeom, 2): each geom's body's row, zero for world geoms (body -1)."""
        rows = [self.body[b] if b >= 0 else np.zeros(2) for b in geom_bodies]
        return np.asarray(rows, float).reshape(len(rows), 2)


def invweights(model: Model, q=None) -> Invweights:
    """MuJoCo's ``body_invweight0``, ``dof_invweight0`` and ``stat.meaninertia`` of ``model``
    at ``q`` (nq,) (default: the neutral configuration, MuJoCo's ``qpos0``; module notes)."""
    nb, nv = model.nbodies, model.nv
    R, p, axes = _kinematics(model, q)
    support = _dof_support(model)  # (nv, nb)
    com = np.einsum("bij,bj->bi", R, np.asarray(model.com, float)) + p
    # Per body, the Jacobians (3, nv) of its centre of mass and of its rotation.
    Jt = np.zeros((nb, 3, nv))
    Jr = np.zeros((nb, 3, nv))
    for b in range(nb):
        mask = support[:, b][:, None]
        Jr[b] = np.where(mask, axes[:, :3], 0.0).T
        Jt[b] = np.where(mask, axes[:, 3:] + np.cross(axes[:, :3], com[b]), 0.0).T
    # M = sum_b m_b Jt^T Jt + Jr^T (R I_b R^T) Jr, plus the armature (as jaxdyn's CRBA).
    mass = np.asarray(model.mass, float)
    I_world = R @ np.asarray(model.inertia, float) @ R.transpose(0, 2, 1)
    M = (np.einsum("b,bin,bim->nm", mass, Jt, Jt) + np.einsum("bin,bij,bjm->nm", Jr, I_world, Jr)
         + np.diag(np.asarray(model.armature, float)))
    M = 0.5 * (M + M.T)
    Minv = np.linalg.inv(M) if nv else np.zeros((0, 0))
    simple = _simple_bodies(model)

    body = np.zeros((nb, 2))
    for b in range(nb):
        if simple[b]:
            body[b] = 1.0 / max(_MINVAL, float(mass[b])), 0.0
        else:
            body[b] = (np.trace(Jt[b] @ Minv @ Jt[b].T) / 3,
                       np.trace(Jr[b] @ Minv @ Jr[b].T) / 3)

    dof = np.zeros(nv)
    for b, jt in enumerate(model.joint_types):
        sv = model.v_slice(b)
        block = np.diag(Minv)[sv]
        if simple[b]:
            dof[sv] = 1.0 / max(_MINVAL, float(mass[b]))
        elif jt == FREE:  # jaxdyn's free dofs: [angular; linear]
            dof[sv.start:sv.start + 3] = block[:3].mean()
            dof[sv.start + 3:sv.stop] = block[3:].mean()
        elif jt == BALL or joint_type(jt).nv > 1:
            dof[sv] = block.mean()
        else:
            dof[sv] = block
    meaninertia = np.asarray(np.trace(M) / nv if nv else 1.0)
    return Invweights(body, dof, meaninertia)


def _kinematics(model: Model, q):
    """World poses (R (nb, 3, 3), p (nb, 3)) of the bodies at ``q`` (default neutral) and
    every dof's axis (nv, 6) ``[angular; linear at the world origin]`` (float64 NumPy, as
    ``jaxdyn.kinematics``: placement, then joint motion)."""
    from .mujoco import _axis_angle, quat_to_rotation

    nb = model.nbodies
    q = None if q is None else np.asarray(q, float)
    R0 = np.asarray(model.joint_rotation, float)
    p0 = np.asarray(model.joint_translation, float)
    axis = np.asarray(model.joint_axis, float)
    R, p = np.zeros((nb, 3, 3)), np.zeros((nb, 3))
    cols = []
    for b, jt in enumerate(model.joint_types):
        qb = None if q is None else q[model.q_slice(b)]
        Rj, pj = np.eye(3), np.zeros(3)
        if jt == PRISMATIC:
            S = np.concatenate([np.zeros(3), axis[b]])[:, None]
            if qb is not None:
                pj = axis[b] * qb[0]
        elif jt == BALL:
            S = np.concatenate([np.eye(3), np.zeros((3, 3))])
            if qb is not None:
                Rj = quat_to_rotation(qb)
        elif jt == FREE:
            S = np.eye(6)
            if qb is not None:
                Rj, pj = quat_to_rotation(qb[3:7]), qb[:3]
        else:  # revolute, continuous
            S = np.concatenate([axis[b], np.zeros(3)])[:, None]
            if qb is not None and qb[0] != 0:
                Rj = _axis_angle(axis[b], qb[0])
        Rb, pb = R0[b] @ Rj, R0[b] @ pj + p0[b]
        parent = model.parents[b]
        if parent >= 0:
            Rb, pb = R[parent] @ Rb, R[parent] @ pb + p[parent]
        R[b], p[b] = Rb, pb
        w, v = Rb @ S[:3], Rb @ S[3:]
        cols.append(np.concatenate([w, v + np.cross(pb, w.T).T]).T)
    axes = np.concatenate(cols) if cols else np.zeros((0, 6))
    return R, p, axes


def _dof_support(model: Model) -> np.ndarray:
    """(nv, nbodies) bool: dof ``k`` moves body ``i`` (its body is ``i`` or an ancestor)."""
    nb = model.nbodies
    ancestor = np.eye(nb, dtype=bool)
    for b in range(nb):
        parent = model.parents[b]
        if parent >= 0:
            ancestor[:, b] |= ancestor[:, parent]
    dof_body = np.concatenate([[b] * joint_type(jt).nv for b, jt in enumerate(model.joint_types)]
                              ).astype(int) if model.nv else np.zeros(0, int)
    return ancestor[dof_body]


def _simple_bodies(model: Model) -> list[bool]:
    """Per body, MuJoCo's ``body_simple == 2`` for the body as ``to_mjcf`` writes it."""
    from .mujoco import _principal_inertia

    has_child = [False] * model.nbodies
    for parent in model.parents:
        if parent >= 0:
            has_child[parent] = True
    out = []
    for b in range(model.nbodies):
        if model.joint_types[b] != PRISMATIC or model.parents[b] >= 0 or has_child[b]:
            out.append(False)
            continue
        axis = np.asarray(model.joint_axis[b], float)
        aligned = int(np.sum(np.abs(axis / np.linalg.norm(axis)) > _EPS)) == 1
        com_null = bool(np.all(np.abs(np.asarray(model.com[b], float)) < _FRAME_EPS))
        try:
            _, quat = _principal_inertia(np.asarray(model.inertia[b], float), "")
        except ModelError:  # an inertia to_mjcf cannot write
            out.append(False)
            continue
        quat = np.asarray(quat, float) / np.linalg.norm(quat)
        unit = np.array([1.0, 0.0, 0.0, 0.0])
        quat_null = bool(np.all(np.abs(quat - unit) < _FRAME_EPS)
                         or np.all(np.abs(quat + unit) < _FRAME_EPS))
        out.append(aligned and com_null and quat_null)
    return out


__all__ = ["Invweights", "invweights"]
