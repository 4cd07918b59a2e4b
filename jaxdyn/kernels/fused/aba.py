"""Forward dynamics (Pinocchio's ``aba``) as one fused program: the generator and the batched
kernel."""

from __future__ import annotations

from ... import soa
from ...model import FREE, Model
from .programs import once_on, run, states, wrenches
from .topology import (
    OFFSET,
    WIDTH,
    Topology,
    field,
    free_motion,
    free_pose,
    joint_motion,
    joint_pose,
)


def aba_columns(top: Topology, param, q, qd, tau, f_ext=None, once=lambda t: t):
    """``qdd = M^-1 (tau + J^T f_ext - h)`` with armature (``dynamics.forward_dynamics``), by the
    articulated-body algorithm unrolled (``kernels.chain.aba``): pass 1 twists, velocity
    products ``c`` and bias forces ``pA``; pass 2 (tips to root) articulated inertias; a free
    root's 6x6 Cholesky solve; pass 3 accelerations.

    Args: as ``rnea_columns``, with ``tau`` the columns of the joint forces; ``once``: a
        function of a tuple tree that the values every later body reads pass through
        (``soa.computed_once`` on XLA, where it keeps XLA from copying each body's terms
        into every later fusion; the identity in the GPU kernel).
    Returns: the list of the nv columns of qdd."""
    g = tuple(param(top.size - 3 + k) for k in range(3))
    a0 = ((0.0, 0.0, 0.0), (-g[0], -g[1], -g[2]))
    armature = lambda i: param(WIDTH * top.nbodies + i)
    X, v, c, S, IA, pA = {}, {}, {}, {}, {}, {}
    for b in range(top.nbodies):
        parent = top.parents[b]
        if top.joint_types[b] == FREE:
            X[b] = free_pose(top, param, q, b)
            v[b] = free_motion(top, qd, b)
        else:
            X[b] = joint_pose(top, param, q, b)
            S[b] = joint_motion(top, param, b, 1.0)
            vJ = joint_motion(top, param, b, qd(top.v_offsets[b]))
            if parent < 0:  # from rest: v = vJ and c = v x vJ = 0
                v[b] = vJ
            else:
                v[b] = soa.spatial_add(soa.motion_to_child(X[b], v[parent]), vJ)
                c[b] = soa.cross_motion(v[b], vJ)
        X[b], v[b] = once((X[b], v[b]))
        inertia = (param(WIDTH * b + OFFSET["m"][0]), field(param, b, "h"), field(param, b, "I"))
        IA[b] = soa.articulated(inertia)
        pA[b] = soa.cross_force(v[b], soa.inertia_times(inertia, v[b]))
        if f_ext is not None:
            pA[b] = (soa.sub(pA[b][0], tuple(f_ext(b, k) for k in range(3))),
                     soa.sub(pA[b][1], tuple(f_ext(b, 3 + k) for k in range(3))))
    U, Dinv, u = {}, {}, {}
    for b in reversed(range(top.nbodies)):
        if top.joint_types[b] == FREE:
            continue
        o = top.v_offsets[b]
        U[b] = soa.articulated_times(IA[b], S[b])
        Dinv[b] = 1.0 / (soa.spatial_dot(S[b], U[b]) + armature(o))
        u[b] = tau(o) - soa.spatial_dot(S[b], pA[b])
        U[b], Dinv[b], u[b] = once((U[b], Dinv[b], u[b]))
        parent = top.parents[b]
        if parent < 0:
            continue
        Ia = soa.articulated_minus_outer(IA[b], U[b], Dinv[b])
        pa = soa.spatial_add(pA[b], (soa.scale(Dinv[b] * u[b], U[b][0]),
                                     soa.scale(Dinv[b] * u[b], U[b][1])))
        if b in c:
            pa = soa.spatial_add(pa, soa.articulated_times(Ia, c[b]))
        IA[parent] = soa.tree_add(IA[parent], soa.articulated_to_parent(X[b], Ia))
        pA[parent] = soa.spatial_add(pA[parent], soa.force_to_parent(X[b], pa))
        IA[parent], pA[parent] = once((IA[parent], pA[parent]))
    qdd, a = [None] * top.nv, {}
    for b in range(top.nbodies):
        o, parent = top.v_offsets[b], top.parents[b]
        if top.joint_types[b] == FREE:
            # (IA + armature) qdd = tau - pA - IA a', a' = X a0 the acceleration with the joint
            # locked (v x vJ = v x v = 0); the armature's velocity term on the linear dofs.
            a_locked = soa.motion_to_child(X[b], a0)
            w, lin = v[b]
            spin = soa.cross(w, lin)
            IA_a = soa.articulated_times(IA[b], a_locked)
            rhs = [tau(o + k) - f - h - (armature(o + k) * spin[k - 3] if k >= 3 else 0.0)
                   for k, (f, h) in enumerate(zip(pA[b][0] + pA[b][1], IA_a[0] + IA_a[1]))]
            D = soa.articulated_rows(IA[b])
            for i in range(6):
                D[i][i] = D[i][i] + armature(o + i)
            qf = soa.cholesky_solve(D, rhs)
            qdd[o:o + 6] = qf
            a[b] = soa.spatial_add(a_locked, (tuple(qf[:3]), tuple(qf[3:])))
            continue
        a_b = soa.motion_to_child(X[b], a0 if parent < 0 else a[parent])
        if b in c:
            a_b = soa.spatial_add(a_b, c[b])
        qdd[o] = Dinv[b] * (u[b] - soa.spatial_dot(U[b], a_b))
        a[b] = once(soa.spatial_add(a_b, (soa.scale(qdd[o], S[b][0]),
                                          soa.scale(qdd[o], S[b][1]))))
    return qdd


def forward_dynamics(model: Model, q, qd, tau, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.forward_dynamics`` (Pinocchio's ``aba``): (B, nq), (B, nv), (B, nv)
    [, (B, nbodies, 6)] -> qdd (B, nv), armature included."""
    top = Topology.of(model)
    inputs = states(top, q=q, qd=qd, tau=tau, f_ext=f_ext)
    generate = lambda param, cols: aba_columns(
        top, param, cols["q"], cols["qd"], cols["tau"], wrenches(cols),
        once_on(top, param, impl == "xla" or interpret))

    return run(generate, model, inputs, top.nv, impl, block, interpret,
                f"jaxdyn_aba_{top.nbodies}b")
