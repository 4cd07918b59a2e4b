"""Fused kernels: the whole tree unrolled at trace time into ONE program per block of states.

For a GPU (issue 26). The chain kernels (``kernels.chain``) walk the bodies in a ``lax.scan``;
on a GPU each step is a few XLA kernels that write the carried state to device memory and read
it back. Here the algorithm is written out body by body from the model's static topology
(``Topology``), every scalar of a body's state one vector of a block of states, so a state's
whole computation stays in registers and device memory sees only the inputs and the outputs.

Two programs run the same generated code (``impl``):

* ``"pallas"``: a Pallas kernel (Triton on NVIDIA GPUs), one program per ``block`` states:
  it loads its block's columns of ``q``, ``qd``, ... and the model's numbers, and stores the
  columns of the result. ``interpret=True`` runs it on any backend (the tests, on the CPU).
* ``"xla"``: the same scalar code on whole columns, left to XLA to fuse.

The model's numbers enter as a kernel input (``parameters``: joint placements and axes,
inertias, armature, gravity; computed from the model in XLA), so one compiled kernel serves
changed masses, and derivatives with respect to the model flow through ``parameters``.
Functions here are BATCHED: states are (B, nq) / (B, nv) arrays; results (B, nv).

Local names follow ``kernels.chain``: ``X = (R, p)`` a body's pose in its parent, ``v``/``a``
body twist / acceleration, ``f`` wrench, all in the body's frame (``jaxdyn.soa`` algebra).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from .. import linalg, soa, spatial
from ..cores import dense_tangent
from ..model import FREE, PRISMATIC, Model
from . import chain

IMPLS = ("pallas", "xla")

#: Per-body fields of ``parameters`` and their sizes (R0: the joint's fixed rotation, K1, K2:
#: Rodrigues' ``R0 [a]x`` and ``R0 [a]x^2``, p0: its translation, R0a: ``R0 a``, S: the axis
#: ``a``, then the inertia ``(m, h = m c, I about the origin)``).
FIELDS = (("R0", 9), ("K1", 9), ("K2", 9), ("p0", 3), ("R0a", 3), ("S", 3), ("m", 1), ("h", 3),
          ("I", 6))
OFFSET = {}
_o = 0
for _name, _n in FIELDS:
    OFFSET[_name] = (_o, _n)
    _o += _n
WIDTH = _o
del _o, _name, _n


@dataclasses.dataclass(frozen=True)
class Topology:
    """What the generated code depends on (static): parents, joint types, offsets."""

    parents: tuple[int, ...]
    joint_types: tuple[str, ...]
    q_offsets: tuple[int, ...]
    v_offsets: tuple[int, ...]
    nq: int
    nv: int

    @classmethod
    def of(cls, model: Model) -> Topology:
        if not chain.supports(model):
            raise ValueError("the fused kernels take 1-dof joints and free-joint roots only "
                             f"(joint types {sorted(set(model.joint_types))}); use the "
                             "general kernels")
        assert all(p < i for i, p in enumerate(model.parents)), "bodies not in topological order"
        return cls(tuple(model.parents), tuple(model.joint_types), tuple(model.q_offsets),
                   tuple(model.v_offsets), model.nq, model.nv)

    @property
    def nbodies(self) -> int:
        return len(self.parents)

    @property
    def size(self) -> int:
        """Length of ``parameters``: the bodies' fields, the armature (nv), gravity (3)."""
        return WIDTH * self.nbodies + self.nv + 3


def parameters(model: Model, dtype) -> jax.Array:
    """The model's numbers the kernels read, flat (``Topology.size``,): per body the
    ``FIELDS``, then the armature and gravity. Differentiable in the model's arrays."""
    R0 = model.joint_rotation.astype(dtype)
    a = model.joint_axis.astype(dtype)
    skew = jax.vmap(lambda x: jnp.array([[0, -x[2], x[1]], [x[2], 0, -x[0]],
                                         [-x[1], x[0], 0]], dtype))(a)
    K1 = R0 @ skew
    K2 = K1 @ skew
    m, h, I = soa.body_inertia(model.mass.astype(dtype), soa.from_array(model.com.astype(dtype)),
                               soa.from_matrix(model.inertia.astype(dtype)))
    n = model.nbodies
    per_body = jnp.concatenate([
        R0.reshape(n, 9), K1.reshape(n, 9), K2.reshape(n, 9),
        model.joint_translation.astype(dtype), jnp.einsum("bij,bj->bi", R0, a), a,
        m[:, None], jnp.stack(h, -1), jnp.stack(I, -1)], axis=1)
    return jnp.concatenate([per_body.reshape(-1), model.armature.astype(dtype),
                            model.gravity.astype(dtype)])


# ---- the generated code: one state's RNEA, every scalar a vector of states -----------------


def _field(param, b: int, name: str):
    o, n = OFFSET[name]
    return tuple(param(WIDTH * b + o + k) for k in range(n))


def _free_pose(top: Topology, param, q, b: int):
    """``X_parent_body`` of free root ``b``: its placement composed with (position, unit
    quaternion (w, x, y, z), normalised here as ``spatial.quat_to_matrix`` does)."""
    o = top.q_offsets[b]
    pos = tuple(q(o + k) for k in range(3))
    w, x, y, z = (q(o + 3 + k) for k in range(4))
    n = jnp.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / n, x / n, y / n, z / n
    Rj = (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
          2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
          2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))
    R0 = _field(param, b, "R0")
    return soa.mm(R0, Rj), soa.add(soa.mv(R0, pos), _field(param, b, "p0"))


def _joint_pose(top: Topology, param, q, b: int):
    """``X_parent_body`` of 1-dof body ``b`` at its coordinate (``kernels.chain._pose``)."""
    x = q(top.q_offsets[b])
    R0, p0 = _field(param, b, "R0"), _field(param, b, "p0")
    if top.joint_types[b] == PRISMATIC:
        return R0, soa.add(p0, soa.scale(x, _field(param, b, "R0a")))
    c, s = jnp.cos(x), jnp.sin(x)
    R = tuple(r0 + s * k1 + (1 - c) * k2 for r0, k1, k2 in
              zip(R0, _field(param, b, "K1"), _field(param, b, "K2")))
    return R, p0


def _joint_motion(top: Topology, param, b: int, x):
    """``S x`` of 1-dof body ``b``: ``(x a, 0)`` (revolute) or ``(0, x a)`` (prismatic)."""
    a = soa.scale(x, _field(param, b, "S"))
    zero = (0.0 * x,) * 3
    return (zero, a) if top.joint_types[b] == PRISMATIC else (a, zero)


def _free_motion(top: Topology, x, b: int):
    o = top.v_offsets[b]
    return tuple(x(o + k) for k in range(3)), tuple(x(o + 3 + k) for k in range(3))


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
    g = tuple(param(top.size - 3 + k) for k in range(3))
    a0 = ((0.0, 0.0, 0.0), (-g[0], -g[1], -g[2]))
    X, v, a, f = {}, {}, {}, {}
    for b in range(top.nbodies):
        parent = top.parents[b]
        if top.joint_types[b] == FREE:
            X[b] = _free_pose(top, param, q, b)
            v[b] = _free_motion(top, qd, b)
            a[b] = soa.spatial_add(soa.motion_to_child(X[b], a0), _free_motion(top, qdd, b))
        else:
            X[b] = _joint_pose(top, param, q, b)
            x_dot, x_ddot = qd(top.v_offsets[b]), qdd(top.v_offsets[b])
            vJ, aJ = _joint_motion(top, param, b, x_dot), _joint_motion(top, param, b, x_ddot)
            if parent < 0:  # from rest: v = vJ and v x vJ = 0
                v[b] = vJ
                a[b] = soa.spatial_add(soa.motion_to_child(X[b], a0), aJ)
            else:
                v[b] = soa.spatial_add(soa.motion_to_child(X[b], v[parent]), vJ)
                a[b] = soa.spatial_add(soa.spatial_add(soa.motion_to_child(X[b], a[parent]), aJ),
                                       soa.cross_motion(v[b], vJ))
        inertia = (param(WIDTH * b + OFFSET["m"][0]), _field(param, b, "h"), _field(param, b, "I"))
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
            w, lin = _free_motion(top, qd, b)
            spin = soa.cross(w, lin)  # the free joint's armature velocity term (dynamics)
            for k in range(3):
                tau[o + k] = f[b][0][k] + armature(o + k) * qdd(o + k)
                tau[o + 3 + k] = f[b][1][k] + armature(o + 3 + k) * (qdd(o + 3 + k) + spin[k])
        else:
            axis = _field(param, b, "S")
            part = f[b][1] if top.joint_types[b] == PRISMATIC else f[b][0]
            tau[o] = soa.dot(axis, part) + armature(o) * qdd(o)
        if top.parents[b] >= 0:
            f[top.parents[b]] = soa.spatial_add(f[top.parents[b]], soa.force_to_parent(X[b], f[b]))
    return tau


def crba_columns(top: Topology, param, q):
    """``M(q)`` with armature (``dynamics.mass_matrix``), unrolled: composite inertias tips to
    root, then each dof's column ``F = Ic S`` carried up to its ancestors' dofs.

    Args: as ``rnea_columns``. Returns: the nv * nv entries of M, row-major."""
    X, Ic = {}, {}
    for b in range(top.nbodies):
        X[b] = (_free_pose(top, param, q, b) if top.joint_types[b] == FREE
                else _joint_pose(top, param, q, b))
        Ic[b] = (param(WIDTH * b + OFFSET["m"][0]), _field(param, b, "h"), _field(param, b, "I"))
    for b in reversed(range(top.nbodies)):
        p = top.parents[b]
        if p >= 0:
            Ic[p] = soa.tree_add(Ic[p], soa.inertia_to_parent(X[b], Ic[b]))
    zero = 0.0 * q(0)
    M = [[zero] * top.nv for _ in range(top.nv)]

    def motions(b):
        """(dof, S) of body b's dofs: unit motions for a free root."""
        o = top.v_offsets[b]
        if top.joint_types[b] == FREE:
            unit = lambda k: tuple(tuple(1.0 if 3 * h + e == k else 0.0 for e in range(3))
                                   for h in range(2))
            return [(o + k, unit(k)) for k in range(6)]
        axis, z = _field(param, b, "S"), (0.0, 0.0, 0.0)
        return [(o, (z, axis) if top.joint_types[b] == PRISMATIC else (axis, z))]

    def project(b, F):
        """``S_b^T F`` for each dof of body b."""
        if top.joint_types[b] == FREE:
            return [(top.v_offsets[b] + k, (F[0] + F[1])[k]) for k in range(6)]
        (d, S), = motions(b)
        return [(d, soa.spatial_dot(S, F))]

    armature = lambda i: param(WIDTH * top.nbodies + i)
    for b in range(top.nbodies):
        for d, S in motions(b):
            F = soa.inertia_times(Ic[b], S)
            j = b
            while True:
                for d2, value in project(j, F):
                    if d2 <= d:  # the upper triangle (ancestors' dofs come first), mirrored
                        M[d2][d] = value
                        M[d][d2] = value
                if top.parents[j] < 0:
                    break
                F = soa.force_to_parent(X[j], F)
                j = top.parents[j]
        for d, _ in motions(b):
            M[d][d] = M[d][d] + armature(d)
    return [M[i][k] for i in range(top.nv) for k in range(top.nv)]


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
            X[b] = _free_pose(top, param, q, b)
            v[b] = _free_motion(top, qd, b)
        else:
            X[b] = _joint_pose(top, param, q, b)
            S[b] = _joint_motion(top, param, b, 1.0)
            vJ = _joint_motion(top, param, b, qd(top.v_offsets[b]))
            if parent < 0:  # from rest: v = vJ and c = v x vJ = 0
                v[b] = vJ
            else:
                v[b] = soa.spatial_add(soa.motion_to_child(X[b], v[parent]), vJ)
                c[b] = soa.cross_motion(v[b], vJ)
        X[b], v[b] = once((X[b], v[b]))
        inertia = (param(WIDTH * b + OFFSET["m"][0]), _field(param, b, "h"), _field(param, b, "I"))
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


def _free_axes(X):
    """A free root's six dof axes, unit twists of its body frame, moved by ``X = (R, p)``."""
    R, p = X
    z = 0.0 * R[0]
    w = [(R[k], R[3 + k], R[6 + k]) for k in range(3)]
    return [(w[k], soa.cross(p, w[k])) for k in range(3)] + [((z, z, z), w[k]) for k in range(3)]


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
    local = [_free_pose(top, param, q, b) if top.joint_types[b] == FREE
             else _joint_pose(top, param, q, b) for b in range(top.nbodies)]
    world = (tuple(z + float(i == j) for i in range(3) for j in range(3)),
             soa.scale(-1.0, local[0][1]))
    X, v, a, moving, dofs, sums = {}, {}, {}, {}, {}, {}
    for b in range(top.nbodies):
        parent, o = top.parents[b], top.v_offsets[b]
        Rp, pp = world if parent < 0 else X[parent]
        v_p, a_p = ((zero3, zero3), a0) if parent < 0 else (v[parent], a[parent])
        X[b] = soa.mm(Rp, local[b][0]), soa.add(pp, soa.mv(Rp, local[b][1]))
        if top.joint_types[b] == FREE:  # a root: S = 1, and v x vJ = v x v = 0
            v[b] = soa.motion_to_parent(X[b], _free_motion(top, qd, b))
            a[b] = soa.motion_to_parent(X[b], soa.spatial_add(
                soa.motion_to_child(X[b], a0), _free_motion(top, qdd, b)))
            dofs[b] = list(enumerate(_free_axes(X[b]), o))
        else:
            J = soa.motion_to_parent(X[b], _joint_motion(top, param, b, 1.0))
            vJ = soa.scale(qd(o), J[0]), soa.scale(qd(o), J[1])
            v[b] = soa.spatial_add(v_p, vJ)
            a[b] = soa.spatial_add(soa.spatial_add(a_p, (soa.scale(qdd(o), J[0]),
                                                         soa.scale(qdd(o), J[1]))),
                                   soa.cross_motion(v[b], vJ))
            dofs[b] = [(o, J)]
        X[b], v[b], a[b] = once((X[b], v[b], a[b]))
        moving[b] = v_p, a_p
        inertia = (param(WIDTH * b + OFFSET["m"][0]), _field(param, b, "h"), _field(param, b, "I"))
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
    dq, dv, M = ([[z] * top.nv for _ in range(top.nv)] for _ in range(3))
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
            w, u = _free_motion(top, qd, b)
            Su, Sw = soa.skew(u), soa.skew(w)
            for r in range(3):
                arm, row = armature(o + 3 + r), dv[o + 3 + r]
                for c in range(3):
                    row[o + c] = row[o + c] - arm * Su[3 * r + c]
                    row[o + 3 + c] = row[o + 3 + c] + arm * Sw[3 * r + c]
        for d, _ in dofs[b]:
            M[d][d] = M[d][d] + armature(d)
    return [x for rows in (dq, dv, M) for row in rows for x in row]


# ---- the two programs ---------------------------------------------------------------------


def _column(x, i):
    return x[:, i]


def _xla(generate, params, inputs: dict):
    """``generate(param, columns)`` on whole columns of the batch, for XLA to fuse."""
    cols = {k: functools.partial(_column, x) for k, x in inputs.items()}
    batch = next(iter(inputs.values())).shape[:1]
    outs = generate(lambda k: params[k], cols)  # an entry may not depend on the state
    return jnp.stack([jnp.broadcast_to(x, batch) for x in outs], axis=-1)


def _pallas(generate, params, inputs: dict, width: int, block: int, interpret: bool,
            name: str):
    """``generate(param, columns)`` as one Pallas program per ``block`` states: masked column
    loads of the inputs (B, k), scalar loads of ``params``, masked column stores of the
    ``width`` outputs."""
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plt

    names = list(inputs)
    batch, dtype = inputs[names[0]].shape[0], inputs[names[0]].dtype

    def kernel(p_ref, *refs):
        out_ref = refs[-1]
        start = pl.program_id(0) * block
        rows = pl.ds(start, block)
        valid = start + jnp.arange(block) < batch

        def column(ref):
            @functools.cache
            def load(i):
                return plt.load(ref.at[rows, jnp.int32(i)], mask=valid, other=0.0)
            return load

        cols = {k: column(r) for k, r in zip(names, refs[:-1])}
        outs = [jnp.broadcast_to(jnp.asarray(x, dtype), (block,))
                for x in generate(functools.cache(lambda k: p_ref[k]), cols)]
        if interpret:
            # One store of all the columns: on XLA a store per column becomes a fusion per
            # column that recomputes the whole tree (XLA duplicates elementwise producers into
            # each consumer; Panda's ABA: 11x the multiplications, 9 s to compile instead of 1).
            plt.store(out_ref.at[rows, pl.ds(jnp.int32(0), width)], jnp.stack(outs, axis=-1),
                      mask=valid[:, None])
            return
        for i, x in enumerate(outs):
            plt.store(out_ref.at[rows, jnp.int32(i)], x, mask=valid)

    call = pl.pallas_call(
        kernel, out_shape=jax.ShapeDtypeStruct((batch, width), dtype),
        grid=(pl.cdiv(batch, block),), interpret=interpret,
        compiler_params=plt.CompilerParams(num_warps=max(1, block // 32), num_stages=1),
        name=name)
    return call(params, *(inputs[k] for k in names))


def _states(top: Topology, **arrays) -> dict:
    """The batched state arrays, checked ((B, nq) / (B, nv) / (B, nbodies, 6)) and cast to
    their common dtype; ``f_ext`` flattened to (B, 6 nbodies)."""
    given = {k: jnp.asarray(v) for k, v in arrays.items() if v is not None}
    dtype = jnp.result_type(*given.values())
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    batch = given["q"].shape[0] if given["q"].ndim == 2 else "?"
    width = {"q": (top.nq,), "qd": (top.nv,), "qdd": (top.nv,), "tau": (top.nv,),
             "f_ext": (top.nbodies, 6)}
    out = {}
    for name, x in given.items():
        if x.shape != (batch, *width[name]):
            shape = ", ".join(map(str, (batch, *width[name]) if name == "f_ext"
                                  else ("B", *width[name])))
            raise ValueError(f"{name}: expected shape ({shape}) with B = {batch}, got {x.shape}")
        out[name] = x.astype(dtype).reshape(x.shape[0], -1)
    return out


def _run(generate, model: Model, inputs: dict, width: int, impl: str, block: int,
         interpret: bool, name: str):
    if impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}; choose from {IMPLS}")
    params = parameters(model, inputs["q"].dtype)
    if impl == "xla":
        return _xla(generate, params, inputs)
    return _pallas(generate, params, inputs, width, block, interpret, name)


def _once(top: Topology, param, on_xla: bool):
    """``soa.computed_once`` on XLA (a Pallas kernel interpreted runs there too), where it keeps
    XLA from copying a shared value into every consumer; the identity in the GPU kernel."""
    if not on_xla:
        return lambda t: t
    one = param(top.size - 1) * 0.0 + 1.0  # gravity's z: an input, not a constant
    return lambda t: soa.computed_once(t, one)


def _wrenches(cols):
    """``(body, k) -> column`` of the flattened ``f_ext`` input, or None without one."""
    if "f_ext" not in cols:
        return None
    return lambda b, k: cols["f_ext"](6 * b + k)


def inverse_dynamics(model: Model, q, qd, qdd, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.inverse_dynamics`` (Pinocchio's ``rnea``): (B, nq), (B, nv), (B, nv)
    [, (B, nbodies, 6)] -> tau (B, nv), armature included. ``impl`` ``"pallas"`` or ``"xla"``
    (module notes); ``interpret`` runs the Pallas kernel without a GPU."""
    top = Topology.of(model)
    inputs = _states(top, q=q, qd=qd, qdd=qdd, f_ext=f_ext)
    generate = lambda param, cols: rnea_columns(top, param, cols["q"], cols["qd"], cols["qdd"],
                                                _wrenches(cols))
    return _run(generate, model, inputs, top.nv, impl, block, interpret,
                f"jaxdyn_rnea_{top.nbodies}b")


def mass_matrix(model: Model, q, *, impl: str = "pallas", block: int = 128,
                interpret: bool = False):
    """Batched ``dynamics.mass_matrix`` (Pinocchio's ``crba``): (B, nq) -> M (B, nv, nv),
    armature on the diagonal, exactly symmetric."""
    top = Topology.of(model)
    inputs = _states(top, q=q)
    out = _run(lambda param, cols: crba_columns(top, param, cols["q"]), model, inputs,
               top.nv * top.nv, impl, block, interpret, f"jaxdyn_crba_{top.nbodies}b")
    return out.reshape(out.shape[0], top.nv, top.nv)


def forward_dynamics(model: Model, q, qd, tau, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.forward_dynamics`` (Pinocchio's ``aba``): (B, nq), (B, nv), (B, nv)
    [, (B, nbodies, 6)] -> qdd (B, nv), armature included."""
    top = Topology.of(model)
    inputs = _states(top, q=q, qd=qd, tau=tau, f_ext=f_ext)
    generate = lambda param, cols: aba_columns(
        top, param, cols["q"], cols["qd"], cols["tau"], _wrenches(cols),
        _once(top, param, impl == "xla" or interpret))

    return _run(generate, model, inputs, top.nv, impl, block, interpret,
                f"jaxdyn_aba_{top.nbodies}b")


def inverse_dynamics_derivatives(model: Model, q, qd, qdd, f_ext=None, *,
                                 impl: str = "pallas", block: int = 128,
                                 interpret: bool = False):
    """Batched ``derivatives.inverse_dynamics_derivatives`` (Pinocchio's
    ``computeRNEADerivatives``): (B, nq), (B, nv), (B, nv) [, (B, nbodies, 6), held fixed] ->
    (d tau / d q (B, nv, nv) in q's tangent space, d tau / d qd (B, nv, nv),
    d tau / d qdd = M (B, nv, nv)), armature included, in one kernel
    (``rnea_derivative_columns``)."""
    top = Topology.of(model)
    inputs = _states(top, q=q, qd=qd, qdd=qdd, f_ext=f_ext)
    nv = top.nv
    generate = lambda param, cols: rnea_derivative_columns(
        top, param, cols["q"], cols["qd"], cols["qdd"], _wrenches(cols),
        _once(top, param, impl == "xla" or interpret))
    out = _run(generate, model, inputs, 3 * nv * nv, impl, block, interpret,
               f"jaxdyn_rnea_derivatives_{top.nbodies}b")
    return tuple(out.reshape(out.shape[0], 3, nv, nv).swapaxes(0, 1))


#: The batched kernels by name: ``(model, *states, impl=, interpret=)``.
BATCHED = {"inverse_dynamics": inverse_dynamics, "mass_matrix": mass_matrix,
           "forward_dynamics": forward_dynamics,
           "inverse_dynamics_derivatives": inverse_dynamics_derivatives}


# ---- one state, as the public functions take it ----------------------------------------------
#
# Each public function of ONE state becomes ``_one_state(name, ...)``: a ``custom_vmap`` (its
# ``jax.vmap`` runs the batched kernel once) under a ``custom_jvp`` whose tangents are exact
# and linear in the input tangents, so reverse mode transposes them:
#
# * inverse dynamics: ``d tau = dID/dq dq + dID/dqd dqd + M dqdd``, the three matrices from the
#   fused derivative kernel (``inverse_dynamics_derivatives``);
# * forward dynamics: ``d qdd = M^-1 (d tau - dID/dq dq - dID/dqd dqd)``, the same kernel at
#   ``qdd = FD(q, qd, tau)`` (the implicit function theorem on ``ID(q, qd, FD) = tau``), M
#   factored in plain JAX (``linalg.cholesky``);
# * the rest (the mass matrix; tangents of the model's numbers and of ``f_ext``; the derivative
#   kernel's own, i.e. second derivatives): ``jax.jvp`` of ``reference``, the same function by
#   the chain kernels. (Autodiff of the unrolled code from outside, measured on the CPU: 24-46 s
#   to compile a 10-body tree's jacfwd and grad when the model is a jit argument, as every one
#   of its numbers is sliced apart.)


def _batched(name: str, impl: str, interpret: bool, model, *states):
    return BATCHED[name](model, *states, impl=impl, interpret=interpret)


def _first(tree):
    return jax.tree_util.tree_map(lambda x: x[0], tree)


def _xla_one(name: str, model, *states):
    add = lambda x: None if x is None else x[None]
    return _first(_batched(name, "xla", False, model, *map(add, states)))


@functools.cache
def _vmappable(name: str, impl: str, interpret: bool):
    """``BATCHED[name]`` of ONE state, whose ``jax.vmap`` is one call of the batched kernel (a
    ``vmap`` over the model's numbers takes the same code on XLA: the kernel reads one set)."""

    @jax.custom_batching.custom_vmap
    def one(model, *states):
        add = lambda x: None if x is None else x[None]
        return _first(_batched(name, impl, interpret, model, *map(add, states)))

    @one.def_vmap
    def one_vmap(axis_size, in_batched, model, *states):
        model_b, *state_b = in_batched
        if any(jax.tree_util.tree_leaves(model_b)):
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            out = jax.vmap(functools.partial(_xla_one, name), in_axes=axes,
                           axis_size=axis_size)(model, *states)
        else:
            full = lambda x, b: (x if b or x is None
                                 else jnp.broadcast_to(x, (axis_size,) + x.shape))
            out = _batched(name, impl, interpret, model,
                           *(full(x, b) for x, b in zip(states, state_b)))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return one


def _is_zero(tangent) -> bool:
    """Whether a (pytree) tangent is all symbolic zeros (None: an absent argument)."""
    return all(isinstance(t, SymbolicZero) for t in jax.tree_util.tree_leaves(
        tangent, is_leaf=lambda t: isinstance(t, SymbolicZero)))


def _reference_tangent(reference, primals, tangents, which):
    """``jax.jvp`` of ``reference(*primals)`` in the arguments ``which`` (the others held), or
    None where their tangents are all zero."""
    which = [i for i in which if not _is_zero(tangents[i])]
    if not which:
        return None

    def partial_reference(*xs):
        args = list(primals)
        for i, x in zip(which, xs):
            args[i] = x
        return reference(*args)

    dense = tuple(jax.tree_util.tree_map(dense_tangent, primals[i], tangents[i],
                                         is_leaf=lambda t: t is None) for i in which)
    return jax.jvp(partial_reference, tuple(primals[i] for i in which), dense)[1]


def _times(J, tangent):
    """``J @ tangent``, or None for a symbolic zero."""
    return None if isinstance(tangent, SymbolicZero) else J @ tangent.astype(J.dtype)


def _sum(like, *terms):
    terms = [t for t in terms if t is not None]
    return functools.reduce(jnp.add, terms) if terms else jnp.zeros_like(like)


def _quaternion_product_matrix(Q):
    """(4, 4) ``L`` with ``Q (x) P = L P``, quaternions (w, x, y, z)."""
    w, x, y, z = Q
    return jnp.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def tangent_to_coordinates(top: Topology, q):
    """(nq, nv) ``D``: the coordinate change ``dq = D de`` of a tangent step ``de`` of
    ``joints.integrate_configuration`` at ``e = 0`` (q (nq,), one state). 1-dof joints: 1;
    free joints: ``dp = R du`` and ``dQ = Q (x) (0, dw) / 2``."""
    D = jnp.zeros((top.nq, top.nv), q.dtype)
    for b in range(top.nbodies):
        o, oq = top.v_offsets[b], top.q_offsets[b]
        if top.joint_types[b] != FREE:
            D = D.at[oq, o].set(1.0)
            continue
        Q = q[oq + 3:oq + 7]
        D = D.at[oq:oq + 3, o + 3:o + 6].set(spatial.quat_to_matrix(Q))
        D = D.at[oq + 3:oq + 7, o:o + 3].set(_quaternion_product_matrix(Q)[:, 1:] / 2)
    return D


def coordinates_to_tangent(top: Topology, q):
    """(nv, nq) ``G``: the tangent ``de = G dq`` of a coordinate change (``G D = 1``; ``G``
    drops a quaternion's change of length, which no kernel sees): free joints
    ``du = R^T dp`` and ``dw = 2 vec(conj(Q) (x) dQ) / |Q|^2``."""
    G = jnp.zeros((top.nv, top.nq), q.dtype)
    for b in range(top.nbodies):
        o, oq = top.v_offsets[b], top.q_offsets[b]
        if top.joint_types[b] != FREE:
            G = G.at[o, oq].set(1.0)
            continue
        Q = q[oq + 3:oq + 7]
        conj = Q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)
        G = G.at[o + 3:o + 6, oq:oq + 3].set(spatial.quat_to_matrix(Q).T)
        G = G.at[o:o + 3, oq + 3:oq + 7].set(
            2 * _quaternion_product_matrix(conj)[1:] / jnp.sum(Q * Q))
    return G


@functools.cache
def _partials_of(reference):
    """The partials of ``reference`` (inverse dynamics) as the derivative kernel gives them
    (``d/dq`` in the tangent space), by ``jax.jacfwd``: that kernel's own derivatives."""
    def partials(model, q, qd, qdd, f_ext):
        jac = lambda k: jax.jacfwd(reference, argnums=k)(model, q, qd, qdd, f_ext)
        return jac(1) @ tangent_to_coordinates(Topology.of(model), q), jac(2), jac(3)
    return partials


def _state_tangents(model, q, tangents):
    """The tangents of (q, qd, qdd or tau), with q's moved into its tangent space."""
    dq, dv, da = tangents
    if not isinstance(dq, SymbolicZero):
        dq = coordinates_to_tangent(Topology.of(model), q) @ dq.astype(q.dtype)
    return dq, dv, da


def _inverse_dynamics_tangent(kernel, reference, primals, tangents, tau):
    model, q, qd, qdd, f_ext = primals
    terms = [_reference_tangent(reference, primals, tangents, (0, 4))]
    if not all(isinstance(t, SymbolicZero) for t in tangents[1:4]):
        partials = kernel("inverse_dynamics_derivatives")(model, q, qd, qdd, f_ext)
        terms += [_times(J, t) for J, t in
                  zip(partials, _state_tangents(model, q, tangents[1:4]))]
    return _sum(tau, *terms)


def _forward_dynamics_tangent(kernel, reference, primals, tangents, qdd):
    model, q, qd, tau, f_ext = primals
    dq, dqd, dtau = _state_tangents(model, q, tangents[1:4])
    d_dq, d_dqd, M = kernel("inverse_dynamics_derivatives")(model, q, qd, qdd, f_ext)
    # ID's tangent at qdd with qdd held: the model's numbers and f_ext (reference), q and qd.
    held = _reference_tangent(reference, (model, q, qd, qdd, f_ext), tangents, (0, 4))
    dID = _sum(qdd, held, _times(d_dq, dq), _times(d_dqd, dqd))
    rhs = -dID if isinstance(dtau, SymbolicZero) else dtau.astype(qdd.dtype) - dID
    return linalg.cho_solve(linalg.cholesky(M), rhs)


def _reference_rule(kernel, reference, primals, tangents, out):
    return _reference_tangent(reference, primals, tangents, range(len(primals)))


#: The tangent rule of each one-state function: ``(kernel, reference, primals, tangents, out)
#: -> tangent of out``, with ``kernel(name)`` the one-state function ``name`` on the same path.
TANGENT_RULES = {"inverse_dynamics": _inverse_dynamics_tangent,
                 "forward_dynamics": _forward_dynamics_tangent,
                 "mass_matrix": _reference_rule,
                 "inverse_dynamics_derivatives": _reference_rule}


@functools.cache
def _one_state(name: str, impl: str, interpret: bool, reference):
    """``(model, *state) -> result`` of ONE state by ``BATCHED[name]``: batched by
    ``_vmappable``, differentiated by ``TANGENT_RULES[name]`` (section notes). ``reference``:
    the same function by other kernels (inverse dynamics for ``"forward_dynamics"`` and
    ``"inverse_dynamics"``)."""
    one = _vmappable(name, impl, interpret)
    rule = TANGENT_RULES[name]

    def kernel(other):
        ref = _partials_of(reference) if other == "inverse_dynamics_derivatives" else reference
        return _one_state(other, impl, interpret, ref)

    @jax.custom_jvp
    def differentiable(model, *states):
        return one(model, *states)

    @functools.partial(differentiable.defjvp, symbolic_zeros=True)
    def differentiable_jvp(primals, tangents):
        out = differentiable(*primals)  # itself, so that higher orders take these rules too
        return out, rule(kernel, reference, primals, tangents, out)

    return differentiable


def inverse_dynamics_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.inverse_dynamics`` of ONE state (nq,), (nv,), (nv,) [, (nbodies, 6)] by the
    fused kernel: under ``jax.vmap`` the batch runs as one kernel call; ``jax.jvp``,
    ``jax.grad`` and ``jax.jacfwd`` are exact (``_one_state``). ``reference``: the same
    function of ``(model, q, qd, qdd, f_ext)`` by other kernels."""
    return _one_state("inverse_dynamics", impl, interpret, reference)(model, q, qd, qdd, f_ext)


def mass_matrix_one(model: Model, q, *, reference, impl: str = "pallas",
                    interpret: bool = False):
    """``dynamics.mass_matrix`` of ONE configuration (nq,) by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q)`` gives its derivatives."""
    return _one_state("mass_matrix", impl, interpret, reference)(model, q)


def forward_dynamics_one(model: Model, q, qd, tau, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.forward_dynamics`` of ONE state by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q, qd, qdd, f_ext)``: INVERSE dynamics by
    other kernels, for the tangents of the model's numbers and of ``f_ext``."""
    return _one_state("forward_dynamics", impl, interpret, reference)(model, q, qd, tau, f_ext)


def inverse_dynamics_derivatives_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                                     impl: str = "pallas", interpret: bool = False):
    """``derivatives.inverse_dynamics_derivatives`` (its three (nv, nv) matrices, ``d/dq`` in
    q's tangent space) of ONE state by the fused kernel (as ``inverse_dynamics_one``);
    ``reference``: inverse dynamics by other kernels (for second derivatives)."""
    return _one_state("inverse_dynamics_derivatives", impl, interpret,
                      _partials_of(reference))(model, q, qd, qdd, f_ext)
