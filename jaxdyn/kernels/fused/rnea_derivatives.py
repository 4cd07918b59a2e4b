"""The analytical derivatives of inverse dynamics (Pinocchio's ``computeRNEADerivatives``) as
one fused program: the generator and the batched kernel."""

from __future__ import annotations

import jax

from ... import soa
from ...model import FREE, Model
from .. import chain
from .programs import once_on, run, states, wrenches
from .topology import (
    OFFSET,
    WIDTH,
    Topology,
    field,
    free_axes,
    free_motion,
    free_pose,
    joint_motion,
    joint_pose,
)


def rnea_derivative_columns(top: Topology, param, q, qd, qdd, f_ext=None,
                            once=lambda t: t):
    """The partial derivatives of ``rnea_columns`` (Pinocchio's ``computeRNEADerivatives``):
    ``d tau / d q`` in q's tangent space (``jaxdyn.derivatives``), ``d tau / d qd`` and
    ``M``, each nv x nv, by the recursions of Carpentier & Mansard (RSS 2018) that
    ``kernels.chain.rnea_derivatives`` runs, unrolled:

    pass 1 (root to tips) every body's pose, twist ``v`` and acceleration ``a`` in one
    world-aligned frame at body 0's origin; pass 2 (tips to root) the subtree sums of the
    inertia ``Y``, its rate and the net wrenches; per dof the eight 6-vectors of
    ``chain.rnea_derivatives``' notes; then one dot product per pair of dofs on a common path
    to the root.

    Args: as ``rnea_columns``; ``once`` as ``aba_columns``' (each body's pass-1 values, its
        subtree sums and each dof's terms pass through it).
    Returns: the ``3 nv^2`` entries, row-major, in that order."""
    g = tuple(param(top.size - 3 + k) for k in range(3))
    z = 0.0 * q(0)
    zero3 = (z, z, z)
    a0 = (zero3, (-g[0], -g[1], -g[2]))
    armature = lambda i: param(WIDTH * top.nbodies + i)
    local = [free_pose(top, param, q, b) if top.joint_types[b] == FREE
             else joint_pose(top, param, q, b) for b in range(top.nbodies)]
    world = (tuple(z + float(i == j) for i in range(3) for j in range(3)),
             soa.scale(-1.0, local[0][1]))
    X, v, a, moving, dofs, sums = {}, {}, {}, {}, {}, {}
    for b in range(top.nbodies):
        parent, o = top.parents[b], top.v_offsets[b]
        Rp, pp = world if parent < 0 else X[parent]
        v_p, a_p = ((zero3, zero3), a0) if parent < 0 else (v[parent], a[parent])
        X[b] = soa.mm(Rp, local[b][0]), soa.add(pp, soa.mv(Rp, local[b][1]))
        if top.joint_types[b] == FREE:  # a root: S = 1, and v x vJ = v x v = 0
            v[b] = soa.motion_to_parent(X[b], free_motion(top, qd, b))
            a[b] = soa.motion_to_parent(X[b], soa.spatial_add(
                soa.motion_to_child(X[b], a0), free_motion(top, qdd, b)))
            dofs[b] = list(enumerate(free_axes(X[b]), o))
        else:
            J = soa.motion_to_parent(X[b], joint_motion(top, param, b, 1.0))
            vJ = soa.scale(qd(o), J[0]), soa.scale(qd(o), J[1])
            v[b] = soa.spatial_add(v_p, vJ)
            a[b] = soa.spatial_add(soa.spatial_add(a_p, (soa.scale(qdd(o), J[0]),
                                                         soa.scale(qdd(o), J[1]))),
                                   soa.cross_motion(v[b], vJ))
            dofs[b] = [(o, J)]
        X[b], v[b], a[b] = once((X[b], v[b], a[b]))
        moving[b] = v_p, a_p
        inertia = (param(WIDTH * b + OFFSET["m"][0]), field(param, b, "h"), field(param, b, "I"))
        Y = soa.inertia_to_parent(X[b], inertia)
        fe = None if f_ext is None else (tuple(f_ext(b, k) for k in range(3)),
                                         tuple(f_ext(b, 3 + k) for k in range(3)))
        f, h = chain._net_wrench(Y, v[b], a[b], X[b], fe)
        sums[b] = (Y, chain._inertia_rate(Y, v[b]), h, f)
    for b in reversed(range(top.nbodies)):
        sums[b] = once(sums[b])  # final: its subtree is done
        if top.parents[b] >= 0:
            p = top.parents[b]
            sums[p] = jax.tree_util.tree_map(lambda x, y: x + y, sums[p], sums[b])

    terms = {}  # dof -> (J, G, P, Q, dF_v, dA_q, dV, dA_v)
    for b in range(top.nbodies):
        Y, rate, H, f = sums[b]
        v_p, a_p = moving[b]
        for d, J in dofs[b]:
            dV = soa.cross_motion(v_p, J)
            dAq = soa.spatial_add(soa.cross_motion(a_p, J), soa.cross_motion(v_p, dV))
            dAv = soa.spatial_add(soa.cross_motion(v[b], J), dV)
            G = soa.spatial_add(soa.spatial_add(chain._rate_times(rate, H, dV),
                                                soa.inertia_times(Y, dAq)),
                                soa.cross_force(J, f))
            terms[d] = once((J, G, soa.inertia_times(Y, J), chain._rate_times(rate, H, J, -1.0),
                             soa.spatial_add(chain._rate_times(rate, H, J),
                                             soa.inertia_times(Y, dAv)),
                             dAq, dV, dAv))

    dot = soa.spatial_dot
    dq, dv, M = ([[0.0] * top.nv for _ in range(top.nv)]  # structural zeros
                 for _ in range(3))
    for bl in range(top.nbodies):
        for l, _ in dofs[bl]:
            Jl, Gl, Pl, Ql, dFvl = terms[l][:5]
            j = bl
            while j >= 0:  # dof l's body and its ancestors
                for k, _ in dofs[j]:
                    Jk, dAqk, dVk, dAvk = terms[k][0], *terms[k][5:]
                    dq[k][l] = dot(Jk, Gl)
                    dv[k][l] = dot(Jk, dFvl)
                    if j != bl:  # l below k
                        dq[l][k] = dot(Pl, dAqk) + dot(Ql, dVk)
                        dv[l][k] = dot(Pl, dAvk) + dot(Ql, Jk)
                    if k <= l:
                        M[k][l] = M[l][k] = dot(Jk, Pl)
                j = top.parents[j]
    for b in range(top.nbodies):
        o = top.v_offsets[b]
        if top.joint_types[b] == FREE:
            # Within the joint's own 6x6 block the J x* f term is left out; the armature's
            # velocity term arm (w x u) on the linear dofs: d/dw = -arm [u]x, d/du = arm [w]x.
            f = sums[b][3]
            for m, Jm in dofs[b]:
                for n, Jn in dofs[b]:
                    dq[m][n] = dq[m][n] - dot(Jm, soa.cross_force(Jn, f))
            w, u = free_motion(top, qd, b)
            Su, Sw = soa.skew(u), soa.skew(w)
            for r in range(3):
                arm, row = armature(o + 3 + r), dv[o + 3 + r]
                for c in range(3):
                    row[o + c] = row[o + c] - arm * Su[3 * r + c]
                    row[o + 3 + c] = row[o + 3 + c] + arm * Sw[3 * r + c]
        for d, _ in dofs[b]:
            M[d][d] = M[d][d] + armature(d)
    return [x for rows in (dq, dv, M) for row in rows for x in row]


def inverse_dynamics_derivatives(model: Model, q, qd, qdd, f_ext=None, *,
                                 impl: str = "pallas", block: int = 128,
                                 interpret: bool = False):
    """Batched ``derivatives.inverse_dynamics_derivatives`` (Pinocchio's
    ``computeRNEADerivatives``): (B, nq), (B, nv), (B, nv) [, (B, nbodies, 6), held fixed] ->
    (d tau / d q (B, nv, nv) in q's tangent space, d tau / d qd (B, nv, nv),
    d tau / d qdd = M (B, nv, nv)), armature included, in one kernel
    (``rnea_derivative_columns``)."""
    top = Topology.of(model)
    inputs = states(top, q=q, qd=qd, qdd=qdd, f_ext=f_ext)
    nv = top.nv
    generate = lambda param, cols: rnea_derivative_columns(
        top, param, cols["q"], cols["qd"], cols["qdd"], wrenches(cols),
        once_on(top, param, impl == "xla" or interpret))
    out = run(generate, model, inputs, 3 * nv * nv, impl, block, interpret,
               f"jaxdyn_rnea_derivatives_{top.nbodies}b")
    return tuple(out.reshape(out.shape[0], 3, nv, nv).swapaxes(0, 1))
