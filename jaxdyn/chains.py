"""The tree as chains in one scan: how the batched kernels (``jaxdyn.kernels``) walk it.

The tree's 1-dof bodies are split into chains (a body continues its parent's chain when it is
the parent's first child) and laid end to end, parents' chains first: the "slot order". One
``lax.scan`` over the slots walks the whole tree. Its carry is the previous body's state (a
twist, an articulated inertia) and a small stash holding the state of the few bodies where
other chains start (the world, free roots, branching bodies); a body that starts a chain reads
its parent there. No buffer of all bodies is read or written: per-body results leave the scan
as its stacked outputs. So every pass is ONE loop whatever the tree (compile time does not
grow with bodies or branches) and each step is elementwise over the batch.

The leaves-to-root pass walks the slots backwards: a body's total is its own value, its chain
child's contribution (the carry) and what the chains hanging from it added to its stash slot.

Free-joint roots (floating bases) are not in chains: the kernels handle them apart; chains
hanging from them start from their stash slot.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .model import CONTINUOUS, FREE, PRISMATIC, REVOLUTE

ONE_DOF = (REVOLUTE, CONTINUOUS, PRISMATIC)

tree_map = jax.tree_util.tree_map


class Plan:
    """Static chain layout of a model's topology (NumPy and Python ints only).

    Stash slots: 0 the world, 1..F the free roots, then one per branching 1-dof body, then a
    slot that stays zero and a write-only sink.

    Attributes:
        free: model indices of the free-joint root bodies.
        slot_body: (n,) model body index of each slot (the 1-dof bodies in slot order).
        slot_of: {model body index: slot}.
        src: (n,) stash slot of the slot's parent, ``-1`` where the parent is the previous slot.
        own: (n,) the slot's own stash slot, or the zero slot.
        sink: (n,) where the backward pass adds a chain root's contribution (``src``, or the
            sink for bodies that continue a chain).
        continues_next: (n,) whether the next slot is this one's chain child.
        stash_size: number of stash slots.
    """

    def __init__(self, parents: tuple[int, ...], joint_types: tuple[str, ...]):
        self.free = [i for i, jt in enumerate(joint_types) if jt == FREE]
        children = {i: [] for i in range(-1, len(parents))}
        for i, p in enumerate(parents):
            children[p].append(i)
        chains: list[list[int]] = []
        chain_of: dict[int, int] = {}
        for i, p in enumerate(parents):
            if joint_types[i] == FREE:
                continue
            if p >= 0 and joint_types[p] != FREE and children[p][0] == i:
                chains[chain_of[p]].append(i)
                chain_of[i] = chain_of[p]
            else:
                chain_of[i] = len(chains)
                chains.append([i])
        order = [b for ch in chains for b in ch]
        # Stash slots of the world, free roots and bodies with chains hanging from them.
        stash = {-1: 0}
        for k, b in enumerate(self.free):
            stash[b] = 1 + k
        for ch in chains[1:]:
            p = parents[ch[0]]
            if p not in stash:
                stash[p] = len(stash)
        zero, sink = len(stash), len(stash) + 1
        self.stash_size = len(stash) + 2
        self.slot_body = np.array(order, np.int32)
        self.slot_of = {int(b): s for s, b in enumerate(order)}
        n = len(order)
        self.src = np.full(n, -1, np.int32)
        self.own = np.full(n, zero, np.int32)
        self.sink = np.full(n, sink, np.int32)
        self.continues_next = np.zeros(n, bool)
        for s, b in enumerate(order):
            p = parents[b]
            if s == 0 or order[s - 1] != p:
                self.src[s] = self.sink[s] = stash[p]
            else:
                self.continues_next[s - 1] = True
            self.own[s] = stash.get(b, zero)
        self.size = n

    def take(self, x, index_per_body):
        """``x[index_per_body[b]]`` for each slot's body ``b``: (m, ...) -> (nslots, ...)."""
        return jnp.asarray(x)[np.array([index_per_body[b] for b in self.slot_body], np.int32)]

    def bodies(self, x):
        """A per-body array (nbodies, ...) in slot order: (nslots, ...)."""
        return jnp.asarray(x)[self.slot_body]


def supports(parents: tuple[int, ...], joint_types: tuple[str, ...]) -> bool:
    """Whether the chain kernels take this topology: 1-dof joints, and free joints only on
    bodies hanging from the world."""
    return all(jt in ONE_DOF or (jt == FREE and p < 0) for p, jt in zip(parents, joint_types))


@functools.lru_cache(maxsize=256)
def plan(parents: tuple[int, ...], joint_types: tuple[str, ...]) -> Plan:
    """The model topology's chain plan (cached)."""
    return Plan(parents, joint_types)


def _packer(example):
    """``(pack, unpack)`` between a pytree of equal-shaped scalars and one stacked array."""
    treedef = jax.tree_util.tree_structure(example)
    pack = lambda tree: jnp.stack(jax.tree_util.tree_leaves(tree))
    unpack = lambda a: jax.tree_util.tree_unflatten(treedef, list(a))
    return pack, unpack


def _scan(body, init, xs, reverse=False):
    """``lax.scan`` whose per-step outputs leave stacked in one array (each separate output
    would be its own in-place update, a fusion, in XLA's while body)."""
    treedef = []

    def packed(carry, x):
        carry, y = body(carry, x)
        leaves, td = jax.tree_util.tree_flatten(y)
        treedef.append(td)
        return carry, jnp.stack(leaves) if leaves else None

    carry, ys = lax.scan(packed, init, xs, reverse=reverse)
    leaves = [] if ys is None else list(jnp.moveaxis(ys, 1, 0))
    return carry, jax.tree_util.tree_unflatten(treedef[0], leaves)


def forward(p: Plan, step, inputs, world, free_values=()):
    """Root to tips: ``value_i, out_i = step(inputs_i, value_parent)``.

    Args:
        step: ``(x, parent_value) -> (value, out)`` for one body; values are pytrees of
            scalars of one shape and dtype.
        inputs: pytree with leading axis ``p.size`` (slot order).
        world: the value of the world (parent of root chains).
        free_values: the value of each free root (``p.free`` order).
    Returns:
        ``(values, outs)`` stacked in slot order (leading axis ``p.size``), or ``None`` for a
        model without 1-dof bodies.
    """
    if not p.size:
        return None, None
    pack, unpack = _packer(world)
    zero = jnp.zeros_like(pack(world))
    stash = jnp.stack([pack(world)] + [pack(v) for v in free_values]
                      + [zero] * (p.stash_size - 1 - len(free_values)))

    def body(state, xs):
        carry, stash = state
        x, src, own = xs
        # Only chain roots read the stash and only branching bodies write it: the conditions
        # are the same for the whole batch, so the other steps skip the copies.
        parent = lax.cond(src < 0, lambda: carry, lambda: unpack(
            lax.dynamic_index_in_dim(stash, jnp.maximum(src, 0), 0, keepdims=False)))
        value, out = step(x, parent)
        stash = lax.cond(own < p.stash_size - 2, lambda: lax.dynamic_update_index_in_dim(
            stash, pack(value), own, 0), lambda: stash)
        return (value, stash), (value, out)

    # Bodies without a stash slot of their own write to the zero slot: the forward pass never
    # reads it, so it is a sink here.
    _, (values, outs) = _scan(body, (world, stash), (inputs, jnp.asarray(p.src),
                                                     jnp.asarray(p.own)))
    return values, outs


def backward(p: Plan, step, inputs, values):
    """Tips to root: ``total_i = values_i + sum over children of up_child``, then
    ``up_i, out_i = step(inputs_i, total_i)``.

    Args:
        step: ``(x, total) -> (up, out)``; ``up`` is the body's contribution to its parent,
            already in the parent's frame.
        inputs, values: pytrees with leading axis ``p.size`` (slot order); ``values`` has the
            structure of ``up``.
    Returns:
        ``(totals, outs, free_up)``: stacked in slot order, and for each free root the sum of
        its children's ``up`` (zeros where it has none).
    """
    if not p.size:
        return None, None, [None] * len(p.free)
    example = tree_map(lambda a: a[0], values)
    pack, unpack = _packer(example)
    zero = jnp.zeros_like(pack(example))
    acc = jnp.zeros((p.stash_size,) + zero.shape, zero.dtype)

    def body(state, xs):
        carry, acc = state
        x, val, continues_next, own, sink = xs
        total = tree_map(lambda v, c: v + jnp.where(continues_next, c, 0.0), val, carry)
        total = lax.cond(own < p.stash_size - 2, lambda: tree_map(jnp.add, total, unpack(
            lax.dynamic_index_in_dim(acc, own, 0, keepdims=False))), lambda: total)
        up, out = step(x, total)
        acc = lax.cond(sink < p.stash_size - 1, lambda: lax.dynamic_update_index_in_dim(
            acc, lax.dynamic_index_in_dim(acc, sink, 0, keepdims=False) + pack(up), sink, 0),
            lambda: acc)
        return (up, acc), (total, out)

    (_, acc), (totals, outs) = _scan(
        body, (unpack(zero), acc), (inputs, values, jnp.asarray(p.continues_next),
                                    jnp.asarray(p.own), jnp.asarray(p.sink)), reverse=True)
    free_up = [unpack(acc[1 + k]) for k in range(len(p.free))]
    return totals, outs, free_up
