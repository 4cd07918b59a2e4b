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
import numpy as np
from jax.custom_derivatives import SymbolicZero

from .. import soa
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


# ---- the two programs ---------------------------------------------------------------------


def _column(x, i):
    return x[:, i]


def _xla(top: Topology, params, states: dict, f_ext):
    cols = {k: functools.partial(_column, x) for k, x in states.items()}
    fe = None if f_ext is None else (lambda b, k: f_ext[:, b, k])
    tau = rnea_columns(top, lambda k: params[k], cols["q"], cols["qd"], cols["qdd"], fe)
    return jnp.stack(tau, axis=-1)


def _pallas(top: Topology, params, states: dict, f_ext, block: int, interpret: bool):
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as plt

    batch = states["q"].shape[0]
    dtype = states["q"].dtype
    names = list(states)
    inputs = [params] + [states[k] for k in names]
    if f_ext is not None:
        inputs.append(f_ext.reshape(batch, -1))

    def kernel(*refs):
        p_ref, *state_refs = refs[:1 + len(names)]
        rest = refs[1 + len(names):]
        fe_ref = rest[0] if f_ext is not None else None
        out_ref = rest[-1]
        start = pl.program_id(0) * block
        rows = pl.ds(start, block)
        valid = start + jnp.arange(block) < batch

        def column(ref):
            @functools.cache
            def load(i):
                return plt.load(ref.at[rows, jnp.int32(i)], mask=valid, other=0.0)
            return load

        cols = {k: column(r) for k, r in zip(names, state_refs)}
        param = functools.cache(lambda k: p_ref[k])
        fe = None
        if fe_ref is not None:
            fe_col = column(fe_ref)
            fe = lambda b, k: fe_col(6 * b + k)
        tau = rnea_columns(top, param, cols["q"], cols["qd"], cols["qdd"], fe)
        for i, t in enumerate(tau):
            plt.store(out_ref.at[rows, jnp.int32(i)], t.astype(dtype), mask=valid)

    call = pl.pallas_call(
        kernel, out_shape=jax.ShapeDtypeStruct((batch, top.nv), dtype),
        grid=(pl.cdiv(batch, block),), interpret=interpret,
        compiler_params=plt.CompilerParams(num_warps=max(1, block // 32), num_stages=1),
        name=f"jaxdyn_rnea_{top.nbodies}b")
    return call(*inputs)


def inverse_dynamics(model: Model, q, qd, qdd, f_ext=None, *, impl: str = "pallas",
                     block: int = 128, interpret: bool = False):
    """Batched ``dynamics.inverse_dynamics``: (B, nq), (B, nv), (B, nv) [, (B, nbodies, 6)]
    -> tau (B, nv), armature included. ``impl`` ``"pallas"`` or ``"xla"`` (module notes);
    ``interpret`` runs the Pallas kernel without a GPU."""
    if impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}; choose from {IMPLS}")
    top = Topology.of(model)
    q, qd, qdd = jnp.asarray(q), jnp.asarray(qd), jnp.asarray(qdd)
    dtype = jnp.result_type(q, qd, qdd)
    expected = {"q": top.nq, "qd": top.nv, "qdd": top.nv}
    states = {}
    for name, x in zip(expected, (q, qd, qdd)):
        if x.ndim != 2 or x.shape[1] != expected[name] or x.shape[0] != q.shape[0]:
            raise ValueError(f"{name}: expected shape (B, {expected[name]}) with B = "
                             f"{q.shape[0] if q.ndim == 2 else '?'}, got {x.shape}")
        states[name] = x.astype(dtype)
    if f_ext is not None:
        f_ext = jnp.asarray(f_ext, dtype)
        if f_ext.shape != (q.shape[0], top.nbodies, 6):
            raise ValueError(f"f_ext: expected shape ({q.shape[0]}, {top.nbodies}, 6), got "
                             f"{f_ext.shape}")
    params = parameters(model, dtype)
    if impl == "xla":
        return _xla(top, params, states, f_ext)
    return _pallas(top, params, states, f_ext, block, interpret)


# ---- one state, as the public functions take it ----------------------------------------------


def _batched_call(impl: str, interpret: bool, model, q, qd, qdd, f_ext):
    return inverse_dynamics(model, q, qd, qdd, f_ext, impl=impl, interpret=interpret)


def _xla_one(model, q, qd, qdd, f_ext):
    return inverse_dynamics(model, q[None], qd[None], qdd[None],
                            None if f_ext is None else f_ext[None], impl="xla")[0]


def _instantiate(primal, tangent):
    """A dense tangent for ``jax.jvp`` in place of a symbolic zero."""
    if not isinstance(tangent, SymbolicZero):
        return tangent
    if jnp.issubdtype(jnp.result_type(primal), jnp.inexact):
        return jnp.zeros_like(primal)
    return np.zeros(np.shape(primal), jax.dtypes.float0)


@functools.cache
def _one_state(impl: str, interpret: bool, reference):
    """``(model, q, qd, qdd, f_ext) -> tau`` of ONE state whose ``jax.vmap`` runs the batched
    kernel once (``custom_vmap``) and whose derivatives are exact: ``custom_jvp`` gives the
    forward-mode derivative of ``reference`` (the same function by the chain kernels), linear in
    the tangents, so reverse mode transposes it. (Autodiff of the unrolled code itself, measured
    on the CPU: 24-46 s to compile a 10-body tree's jacfwd and grad when the model is a jit
    argument, as every one of its numbers is sliced apart; fused derivative kernels are to come.)"""

    @jax.custom_batching.custom_vmap
    def one(model, q, qd, qdd, f_ext):
        return _batched_call(impl, interpret, model, q[None], qd[None], qdd[None],
                             None if f_ext is None else f_ext[None])[0]

    @one.def_vmap
    def one_vmap(axis_size, in_batched, model, q, qd, qdd, f_ext):
        model_b, *state_b = in_batched
        if any(jax.tree_util.tree_leaves(model_b)):
            # A vmap over the model's numbers: every state has its own parameters, which the
            # kernel does not take; the same code on XLA does.
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            return jax.vmap(_xla_one, in_axes=axes, axis_size=axis_size)(
                model, q, qd, qdd, f_ext), True
        full = lambda x, b: x if b or x is None else jnp.broadcast_to(x, (axis_size,) + x.shape)
        q, qd, qdd, f_ext = (full(x, b) for x, b in zip((q, qd, qdd, f_ext), state_b))
        return _batched_call(impl, interpret, model, q, qd, qdd, f_ext), True

    @jax.custom_jvp
    def differentiable(model, q, qd, qdd, f_ext):
        return one(model, q, qd, qdd, f_ext)

    @functools.partial(differentiable.defjvp, symbolic_zeros=True)
    def differentiable_jvp(primals, tangents):
        dense = jax.tree_util.tree_map(_instantiate, primals, tangents,
                                       is_leaf=lambda t: t is None)
        return one(*primals), jax.jvp(reference, primals, dense)[1]

    return differentiable


def inverse_dynamics_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.inverse_dynamics`` of ONE state (nq,), (nv,), (nv,) [, (nbodies, 6)] by the
    fused kernel: under ``jax.vmap`` the batch runs as one kernel call; ``jax.jvp``,
    ``jax.grad`` and ``jax.jacfwd`` are exact (``_one_state``). ``reference``: the same
    function of ``(model, q, qd, qdd, f_ext)`` by other kernels, for derivatives in the model's
    numbers."""
    return _one_state(impl, interpret, reference)(model, q, qd, qdd, f_ext)
