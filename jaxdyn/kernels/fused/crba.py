"""The joint-space mass matrix (Pinocchio's ``crba``) as one fused program: the generator and
the batched kernel."""

from __future__ import annotations

from ... import soa
from ...model import FREE, Model
from .programs import run, states
from .topology import OFFSET, WIDTH, Topology, dof_motions, field, free_pose, joint_pose, project


def crba_columns(top: Topology, param, q):
    """``M(q)`` with armature (``dynamics.mass_matrix``), unrolled: composite inertias tips to
    root, then each dof's column ``F = Ic S`` carried up to its ancestors' dofs.

    Args: as ``rnea_columns``. Returns: the nv * nv entries of M, row-major."""
    X, Ic = {}, {}
    for b in range(top.nbodies):
        X[b] = (free_pose(top, param, q, b) if top.joint_types[b] == FREE
                else joint_pose(top, param, q, b))
        Ic[b] = (param(WIDTH * b + OFFSET["m"][0]), field(param, b, "h"), field(param, b, "I"))
    for b in reversed(range(top.nbodies)):
        p = top.parents[b]
        if p >= 0:
            Ic[p] = soa.tree_add(Ic[p], soa.inertia_to_parent(X[b], Ic[b]))
    M = [[0.0] * top.nv for _ in range(top.nv)]  # structural zeros off the supports

    armature = lambda i: param(WIDTH * top.nbodies + i)
    for b in range(top.nbodies):
        for d, S in dof_motions(top, param, b):
            F = soa.inertia_times(Ic[b], S)
            j = b
            while True:
                for d2, value in project(top, param, j, F):
                    if d2 <= d:  # the upper triangle (ancestors' dofs come first), mirrored
                        M[d2][d] = value
                        M[d][d2] = value
                if top.parents[j] < 0:
                    break
                F = soa.force_to_parent(X[j], F)
                j = top.parents[j]
        for d, _ in dof_motions(top, param, b):
            M[d][d] = M[d][d] + armature(d)
    return [M[i][k] for i in range(top.nv) for k in range(top.nv)]


def mass_matrix(model: Model, q, *, impl: str = "pallas", block: int = 128,
                interpret: bool = False):
    """Batched ``dynamics.mass_matrix`` (Pinocchio's ``crba``): (B, nq) -> M (B, nv, nv),
    armature on the diagonal, exactly symmetric."""
    top = Topology.of(model)
    inputs = states(top, q=q)
    out = run(lambda param, cols: crba_columns(top, param, cols["q"]), model, inputs,
               top.nv * top.nv, impl, block, interpret, f"jaxdyn_crba_{top.nbodies}b")
    return out.reshape(out.shape[0], top.nv, top.nv)
