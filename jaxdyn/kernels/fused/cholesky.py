"""Forward dynamics by the mass matrix and its sparse factorisation (Pinocchio's
``cholesky::decompose`` / ``solve`` after ``crba``), as one fused program: the Cholesky route
of issue 26, for small trees where it may beat the ABA.

``M qdd = tau - h`` with ``M`` from ``crba_columns`` and ``h = ID(q, qd, 0, f_ext)`` from
``rnea_columns``, solved by Featherstone's LTL^T factorisation (RBDA 6.5): with the dofs in
topological order and ``parent(k)`` dof ``k``'s parent dof, ``M = L^T L`` has ``L``'s row
``k`` nonzero only on ``k`` and its ancestors, so the factorisation and both triangular
solves walk the tree and the structural zeros of ``M`` stay zeros (no fill-in).
"""

from __future__ import annotations

from ...linalg import ltl_solve
from ...model import FREE, Model
from .crba import crba_columns
from .programs import run, states, wrenches
from .rnea import rnea_columns
from .topology import Topology


def dof_parents(top: Topology) -> tuple[int, ...]:
    """``parent(k)`` of each dof: the previous dof of a free joint, else the last dof of the
    parent body (-1 at a root)."""
    parents = [-1] * top.nv
    for b in range(top.nbodies):
        o, n = top.v_offsets[b], 6 if top.joint_types[b] == FREE else 1
        p = top.parents[b]
        last = -1 if p < 0 else top.v_offsets[p] + (5 if top.joint_types[p] == FREE else 0)
        parents[o] = last
        for k in range(1, n):
            parents[o + k] = o + k - 1
    return tuple(parents)


def cholesky_columns(top: Topology, param, q, qd, tau, f_ext=None):
    """``qdd = M^-1 (tau - ID(q, qd, 0, f_ext))`` unrolled (module notes).

    Args: as ``rnea_columns``, with ``tau`` the columns of the joint forces. Returns: the list
        of the nv columns of qdd."""
    nv = top.nv
    M = crba_columns(top, param, q)
    h = rnea_columns(top, param, q, qd, lambda i: 0.0, f_ext)
    return ltl_solve(dof_parents(top), lambda i, j: M[nv * i + j],
                     [tau(i) - h[i] for i in range(nv)])


def forward_dynamics_cholesky(model: Model, q, qd, tau, f_ext=None, *, impl: str = "pallas",
                              block: int = 128, interpret: bool = False):
    """Batched ``dynamics.forward_dynamics`` by the mass matrix and its sparse Cholesky
    factorisation in one kernel (Pinocchio's ``crba`` + ``cholesky::solve``): (B, nq), (B, nv),
    (B, nv) [, (B, nbodies, 6)] -> qdd (B, nv), as ``fused.forward_dynamics`` (the ABA)."""
    top = Topology.of(model)
    inputs = states(top, q=q, qd=qd, tau=tau, f_ext=f_ext)
    generate = lambda param, cols: cholesky_columns(top, param, cols["q"], cols["qd"],
                                                    cols["tau"], wrenches(cols))
    return run(generate, model, inputs, top.nv, impl, block, interpret,
               f"jaxdyn_crba_cholesky_{top.nbodies}b")
