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

from .. import soa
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


def inverse_dynamics(model: Model, q, qd, qdd, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.inverse_dynamics`` (Pinocchio's ``rnea``): (B, nq), (B, nv), (B, nv)
    [, (B, nbodies, 6)] -> tau (B, nv), armature included. ``impl`` ``"pallas"`` or ``"xla"``
    (module notes); ``interpret`` runs the Pallas kernel without a GPU."""
    top = Topology.of(model)
    inputs = _states(top, q=q, qd=qd, qdd=qdd, f_ext=f_ext)

    def generate(param, cols):
        fe = None
        if "f_ext" in cols:
            fe = lambda b, k: cols["f_ext"](6 * b + k)
        return rnea_columns(top, param, cols["q"], cols["qd"], cols["qdd"], fe)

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
    on_xla = impl == "xla" or interpret

    def generate(param, cols):
        fe = None
        if "f_ext" in cols:
            fe = lambda b, k: cols["f_ext"](6 * b + k)
        one = param(top.size - 1) * 0.0 + 1.0  # gravity's z: an input, not a constant
        once = (lambda t: soa.computed_once(t, one)) if on_xla else (lambda t: t)
        return aba_columns(top, param, cols["q"], cols["qd"], cols["tau"], fe, once)

    return _run(generate, model, inputs, top.nv, impl, block, interpret,
                f"jaxdyn_aba_{top.nbodies}b")


#: The batched kernels by name: ``(model, *states, impl=, interpret=)``.
BATCHED = {"inverse_dynamics": inverse_dynamics, "mass_matrix": mass_matrix,
           "forward_dynamics": forward_dynamics}


# ---- one state, as the public functions take it ----------------------------------------------


def _batched(name: str, impl: str, interpret: bool, model, *states):
    return BATCHED[name](model, *states, impl=impl, interpret=interpret)


def _xla_one(name: str, model, *states):
    add = lambda x: None if x is None else x[None]
    return _batched(name, "xla", False, model, *map(add, states))[0]


@functools.cache
def _one_state(name: str, impl: str, interpret: bool, reference):
    """``(model, *state) -> result`` of ONE state (``BATCHED[name]``'s) whose ``jax.vmap`` runs
    the batched kernel once (``custom_vmap``) and whose derivatives are exact: ``custom_jvp``
    gives the forward-mode derivative of ``reference`` (the same function by the chain
    kernels), linear in the tangents, so reverse mode transposes it. (Autodiff of the unrolled
    code itself, measured on the CPU: 24-46 s to compile a 10-body tree's jacfwd and grad when
    the model is a jit argument, as every one of its numbers is sliced apart; fused derivative
    kernels are to come.)"""

    @jax.custom_batching.custom_vmap
    def one(model, *states):
        add = lambda x: None if x is None else x[None]
        return _batched(name, impl, interpret, model, *map(add, states))[0]

    @one.def_vmap
    def one_vmap(axis_size, in_batched, model, *states):
        model_b, *state_b = in_batched
        if any(jax.tree_util.tree_leaves(model_b)):
            # A vmap over the model's numbers: every state has its own parameters, which the
            # kernel does not take; the same code on XLA does.
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            return jax.vmap(functools.partial(_xla_one, name), in_axes=axes,
                            axis_size=axis_size)(model, *states), True
        full = lambda x, b: x if b or x is None else jnp.broadcast_to(x, (axis_size,) + x.shape)
        states = [full(x, b) for x, b in zip(states, state_b)]
        return _batched(name, impl, interpret, model, *states), True

    @jax.custom_jvp
    def differentiable(model, *states):
        return one(model, *states)

    @functools.partial(differentiable.defjvp, symbolic_zeros=True)
    def differentiable_jvp(primals, tangents):
        dense = jax.tree_util.tree_map(dense_tangent, primals, tangents,
                                       is_leaf=lambda t: t is None)
        return one(*primals), jax.jvp(reference, primals, dense)[1]

    return differentiable


def inverse_dynamics_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.inverse_dynamics`` of ONE state (nq,), (nv,), (nv,) [, (nbodies, 6)] by the
    fused kernel: under ``jax.vmap`` the batch runs as one kernel call; ``jax.jvp``,
    ``jax.grad`` and ``jax.jacfwd`` are exact (``_one_state``). ``reference``: the same
    function of ``(model, q, qd, qdd, f_ext)`` by other kernels, for the derivatives."""
    return _one_state("inverse_dynamics", impl, interpret, reference)(model, q, qd, qdd, f_ext)


def mass_matrix_one(model: Model, q, *, reference, impl: str = "pallas",
                    interpret: bool = False):
    """``dynamics.mass_matrix`` of ONE configuration (nq,) by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q)`` gives its derivatives."""
    return _one_state("mass_matrix", impl, interpret, reference)(model, q)


def forward_dynamics_one(model: Model, q, qd, tau, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.forward_dynamics`` of ONE state by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q, qd, tau, f_ext)`` gives its derivatives."""
    return _one_state("forward_dynamics", impl, interpret, reference)(model, q, qd, tau, f_ext)
