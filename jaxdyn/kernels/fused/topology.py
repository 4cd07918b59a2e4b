"""What the fused kernels' generated code is made of: the static ``Topology`` of a model, the
flat ``parameters`` vector its numbers enter by, and the joints' poses and motions written
on scalars (every scalar a vector of a block of states)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ... import soa
from ...model import FREE, PRISMATIC, Model
from .. import chain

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


# ---- a joint's pose and motion -------------------------------------------------------------


def field(param, b: int, name: str):
    o, n = OFFSET[name]
    return tuple(param(WIDTH * b + o + k) for k in range(n))


def free_pose(top: Topology, param, q, b: int):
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
    R0 = field(param, b, "R0")
    return soa.mm(R0, Rj), soa.add(soa.mv(R0, pos), field(param, b, "p0"))


def joint_pose(top: Topology, param, q, b: int):
    """``X_parent_body`` of 1-dof body ``b`` at its coordinate (``kernels.chain._pose``)."""
    x = q(top.q_offsets[b])
    R0, p0 = field(param, b, "R0"), field(param, b, "p0")
    if top.joint_types[b] == PRISMATIC:
        return R0, soa.add(p0, soa.scale(x, field(param, b, "R0a")))
    c, s = jnp.cos(x), jnp.sin(x)
    R = tuple(r0 + s * k1 + (1 - c) * k2 for r0, k1, k2 in
              zip(R0, field(param, b, "K1"), field(param, b, "K2")))
    return R, p0


def joint_motion(top: Topology, param, b: int, x):
    """``S x`` of 1-dof body ``b``: ``(x a, 0)`` (revolute) or ``(0, x a)`` (prismatic)."""
    a = soa.scale(x, field(param, b, "S"))
    zero = (0.0 * x,) * 3
    return (zero, a) if top.joint_types[b] == PRISMATIC else (a, zero)


def free_motion(top: Topology, x, b: int):
    o = top.v_offsets[b]
    return tuple(x(o + k) for k in range(3)), tuple(x(o + 3 + k) for k in range(3))


def free_axes(X):
    """A free root's six dof axes, unit twists of its body frame, moved by ``X = (R, p)``."""
    R, p = X
    z = 0.0 * R[0]
    w = [(R[k], R[3 + k], R[6 + k]) for k in range(3)]
    return [(w[k], soa.cross(p, w[k])) for k in range(3)] + [((z, z, z), w[k]) for k in range(3)]


def dof_motions(top: Topology, param, b: int):
    """``[(dof, S)]``: body ``b``'s dofs and their motion axes (body frame); a free root's are
    the six unit twists."""
    o = top.v_offsets[b]
    if top.joint_types[b] == FREE:
        unit = lambda k: tuple(tuple(1.0 if 3 * h + e == k else 0.0 for e in range(3))
                               for h in range(2))
        return [(o + k, unit(k)) for k in range(6)]
    axis, z = field(param, b, "S"), (0.0, 0.0, 0.0)
    return [(o, (z, axis) if top.joint_types[b] == PRISMATIC else (axis, z))]


def project(top: Topology, param, b: int, F):
    """``[(dof, S^T F)]`` for each dof of body ``b``, ``F`` a wrench in its frame."""
    if top.joint_types[b] == FREE:
        return [(top.v_offsets[b] + k, (F[0] + F[1])[k]) for k in range(6)]
    (d, S), = dof_motions(top, param, b)
    return [(d, soa.spatial_dot(S, F))]
