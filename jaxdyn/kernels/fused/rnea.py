"""Inverse dynamics (Pinocchio's ``rnea``) as one fused program: the generator and the
batched kernel."""

from __future__ import annotations

from ... import soa
from ...model import FREE, PRISMATIC, Model
from .programs import run, states, wrenches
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


def body_motions(top: Topology, param, q, qd, qdd):
    """RNEA's pass 1, unrolled: each body's pose in its parent ``X``, twist ``v`` and
    acceleration ``a`` (gravity as the base's upward acceleration), body frames.

    Args: as ``rnea_columns``. Returns: the dicts ``X``, ``v``, ``a`` by body."""
    g = tuple(param(top.size - 3 + k) for k in range(3))
    a0 = ((0.0, 0.0, 0.0), (-g[0], -g[1], -g[2]))
    X, v, a = {}, {}, {}
    for b in range(top.nbodies):
        parent = top.parents[b]
        if top.joint_types[b] == FREE:
            X[b] = free_pose(top, param, q, b)
            v[b] = free_motion(top, qd, b)
            a[b] = soa.spatial_add(soa.motion_to_child(X[b], a0), free_motion(top, qdd, b))
            continue
        X[b] = joint_pose(top, param, q, b)
        x_dot, x_ddot = qd(top.v_offsets[b]), qdd(top.v_offsets[b])
        vJ, aJ = joint_motion(top, param, b, x_dot), joint_motion(top, param, b, x_ddot)
        if parent < 0:  # from rest: v = vJ and v x vJ = 0
            v[b] = vJ
            a[b] = soa.spatial_add(soa.motion_to_child(X[b], a0), aJ)
        else:
            v[b] = soa.spatial_add(soa.motion_to_child(X[b], v[parent]), vJ)
            a[b] = soa.spatial_add(soa.spatial_add(soa.motion_to_child(X[b], a[parent]), aJ),
                                   soa.cross_motion(v[b], vJ))
    return X, v, a


def rnea_columns(top: Topology, param, q, qd, qdd, f_ext=None):
    """``tau = M qdd + h - J^T f_ext`` with armature (``dynamics.inverse_dynamics``), unrolled.

    Args:
        top: the static topology.
        param: ``k -> scalar``: entry ``k`` of ``parameters``.
        q, qd, qdd: ``i -> vector``: column ``i`` of the block's states.
        f_ext: ``(body, k) -> vector`` (component k of the body-frame wrench), or None.
    Returns:
        the list of the nv columns of tau.
    """
    X, v, a = body_motions(top, param, q, qd, qdd)
    f = {}
    for b in range(top.nbodies):
        inertia = (param(WIDTH * b + OFFSET["m"][0]), field(param, b, "h"), field(param, b, "I"))
        f[b] = soa.spatial_add(soa.inertia_times(inertia, a[b]),
                               soa.cross_force(v[b], soa.inertia_times(inertia, v[b])))
        if f_ext is not None:
            f[b] = (soa.sub(f[b][0], tuple(f_ext(b, k) for k in range(3))),
                    soa.sub(f[b][1], tuple(f_ext(b, 3 + k) for k in range(3))))
    tau = [None] * top.nv
    armature = lambda i: param(WIDTH * top.nbodies + i)
    for b in reversed(range(top.nbodies)):
        o = top.v_offsets[b]
        if top.joint_types[b] == FREE:
            w, lin = free_motion(top, qd, b)
            spin = soa.cross(w, lin)  # the free joint's armature velocity term (dynamics)
            for k in range(3):
                tau[o + k] = f[b][0][k] + armature(o + k) * qdd(o + k)
                tau[o + 3 + k] = f[b][1][k] + armature(o + 3 + k) * (qdd(o + 3 + k) + spin[k])
        else:
            axis = field(param, b, "S")
            part = f[b][1] if top.joint_types[b] == PRISMATIC else f[b][0]
            tau[o] = soa.dot(axis, part) + armature(o) * qdd(o)
        if top.parents[b] >= 0:
            f[top.parents[b]] = soa.spatial_add(f[top.parents[b]], soa.force_to_parent(X[b], f[b]))
    return tau


def inverse_dynamics(model: Model, q, qd, qdd, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.inverse_dynamics`` (Pinocchio's ``rnea``): (B, nq), (B, nv), (B, nv)
    [, (B, nbodies, 6)] -> tau (B, nv), armature included. ``impl`` ``"pallas"`` or ``"xla"``
    (module notes); ``interpret`` runs the Pallas kernel without a GPU."""
    top = Topology.of(model)
    inputs = states(top, q=q, qd=qd, qdd=qdd, f_ext=f_ext)
    generate = lambda param, cols: rnea_columns(top, param, cols["q"], cols["qd"], cols["qdd"],
                                                wrenches(cols))
    return run(generate, model, inputs, top.nv, impl, block, interpret,
                f"jaxdyn_rnea_{top.nbodies}b")
