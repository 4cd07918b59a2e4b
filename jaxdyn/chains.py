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
        # Subtree mask over (free roots..., slots...): [i, j] when j is i or below it.
        rows = list(self.free) + order
        index = {b: i for i, b in enumerate(rows)}
        self.subtree_mask = np.zeros((len(rows), len(rows)), np.float32)
        for b in rows:
            k = b
            while k >= 0:
                self.subtree_mask[index[k], index[b]] = 1.0
                k = parents[k]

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


@jax.tree_util.register_pytree_node_class
class Stacked:
    """A pytree of equal-shaped per-step arrays kept as ONE array ``data`` of shape
    (steps, leaves, ...): what a pass returns. Passed on to another pass it is sliced as one
    array per step (and unstacked inside the step); ``tree()`` gives the pytree of (steps, ...)
    arrays, ``s[i]`` the ``i``-th element of a tuple-valued tree, still stacked.

    Keeping leaves together matters for XLA (CPU): every separate array a loop reads, writes
    or carries is its own fusion, and compile time grows with the number of fusions."""

    def __init__(self, data, treedef):
        self.data, self.treedef = data, treedef

    def tree_flatten(self):
        return (self.data,), self.treedef

    @classmethod
    def tree_unflatten(cls, treedef, children):
        return cls(children[0], treedef)

    def tree(self):
        """The pytree of (steps, ...) arrays."""
        return jax.tree_util.tree_unflatten(self.treedef, list(jnp.moveaxis(self.data, 1, 0)))

    def __getitem__(self, i):
        children = self.treedef.children()
        start = sum(c.num_leaves for c in children[:i])
        return Stacked(self.data[:, start:start + children[i].num_leaves], children[i])


def _is_stacked(a):
    return isinstance(a, Stacked)


def _unstack_step(x):
    """Inside a scan step: every ``Stacked`` of ``x`` (one step's (leaves, ...) slice) as its
    pytree."""
    return tree_map(lambda a: jax.tree_util.tree_unflatten(a.treedef, list(a.data))
                    if _is_stacked(a) else a, x, is_leaf=_is_stacked)


def _first(x):
    """Step 0 of per-step pytree ``x`` (which may hold ``Stacked`` parts)."""
    return _unstack_step(tree_map(lambda a: Stacked(a.data[0], a.treedef) if _is_stacked(a)
                                  else a[0], x, is_leaf=_is_stacked))


def _read_once(tree, one):
    """The floating-point arrays of ``tree`` divided by ``one``, a runtime 1 (exact): each
    becomes its own array, computed once, before the step's arithmetic reads it.

    A step's inputs are slices of (steps, leaves, batch...) arrays at the loop index. Left
    as they are, XLA's CPU backend fuses the dynamic slice and the leaf's strided slice into
    every fusion that reads them, and such fusions run 2-3x slower on AVX2 machines: the
    chain ABA's leaves-to-root scan took 2.3x the time of the same code unrolled (Panda,
    Talos; docs/notes/cpu-speed.md). A division counts as expensive in XLA's fusion
    heuristics, so it is computed once (``soa.computed_once``)."""
    return tree_map(lambda a: a / one.astype(a.dtype)
                    if jnp.issubdtype(a.dtype, jnp.floating) else a, tree)


def _scan(body, init, xs, reverse=False):
    """``lax.scan`` whose groups of per-step outputs (a tuple of pytrees of scalars) leave as
    one ``Stacked`` each: separate arrays would each be their own fusion in XLA's while body.
    Steps see the ``Stacked`` parts of ``xs`` unstacked, each leaf read once
    (``_read_once``)."""
    treedefs = []
    length = jax.tree_util.tree_leaves(xs)[0].shape[0]

    def packed(state, x):
        x, step_index = x
        state, ys = body(state, _read_once(_unstack_step(x), step_index * 0.0 + 1.0))
        groups = []
        for y in ys:
            leaves, td = jax.tree_util.tree_flatten(y)
            treedefs.append(td)
            groups.append(jnp.stack(leaves) if leaves else None)
        return state, tuple(groups)

    state, ys = lax.scan(packed, init, (xs, jnp.arange(length, dtype=jnp.float32)),
                         reverse=reverse)
    tds = treedefs[-len(ys):]
    return state, tuple(None if y is None else Stacked(y, td) for y, td in zip(ys, tds))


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
        # are the same for the whole batch, so the other steps skip the copies. The carry and
        # the stash's rows are packed: one array each through the loop and the conditions.
        parent = lax.cond(src < 0, lambda: carry, lambda: lax.dynamic_index_in_dim(
            stash, jnp.maximum(src, 0), 0, keepdims=False))
        value, out = step(x, unpack(parent))
        value = pack(value)
        stash = lax.cond(own < p.stash_size - 2, lambda: lax.dynamic_update_index_in_dim(
            stash, value, own, 0), lambda: stash)
        return (value, stash), (unpack(value), out)

    # Bodies without a stash slot of their own write to the zero slot: the forward pass never
    # reads it, so it is a sink here.
    _, (values, outs) = _scan(body, (pack(world), stash), (inputs, jnp.asarray(p.src),
                                                           jnp.asarray(p.own)))
    return values, outs


def subtree_sums(p: Plan, values, free_values=()):
    """Sums over every body's subtree of per-body values that need no transform (all in
    one frame): ONE product with the static 0/1 subtree mask, which under ``vmap`` is a
    single matrix product over the batch (no loop).

    Args:
        values: pytree of scalars per slot (leading axis ``p.size``).
        free_values: the same pytree, of one body each, for every free root.
    Returns:
        ``(totals, free_totals)``: the slots' subtree sums (same structure as ``values``)
        and each free root's.
    """
    parts = [jax.tree_util.tree_map(lambda a: a[None], v) for v in free_values]
    if p.size:
        parts.append(values)
    treedef = jax.tree_util.tree_structure(parts[0])
    columns = [jnp.concatenate(leaves) for leaves in zip(
        *(jax.tree_util.tree_leaves(part) for part in parts))]
    stacked = jnp.stack(columns, -1)  # (free roots + slots, leaves)
    totals = jnp.asarray(p.subtree_mask, stacked.dtype) @ stacked
    nf = len(p.free)
    unflat = lambda t: jax.tree_util.tree_unflatten(treedef, list(t.T))
    return (unflat(totals[nf:]) if p.size else None), [unflat(totals[k]) for k in range(nf)]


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
    example = _first(values)
    pack, unpack = _packer(example)
    zero = jnp.zeros_like(pack(example))
    acc = jnp.zeros((p.stash_size,) + zero.shape, zero.dtype)

    def body(state, xs):
        carry, acc = state
        x, val, continues_next, own, sink = xs
        # The body's own value, its chain child's contribution (the carry) and, for a body
        # with chains hanging from it, what they added to its stash row. (The sums leave the
        # condition as separate arrays: materialised once, not recomputed by each user.)
        total = tree_map(lambda v, c: v + jnp.where(continues_next, c, 0.0), val,
                         unpack(carry))
        total = lax.cond(own < p.stash_size - 2, lambda: tree_map(jnp.add, total, unpack(
            lax.dynamic_index_in_dim(acc, own, 0, keepdims=False))), lambda: total)
        up, out = step(x, total)
        up = pack(up)
        acc = lax.cond(sink < p.stash_size - 1, lambda: lax.dynamic_update_index_in_dim(
            acc, lax.dynamic_index_in_dim(acc, sink, 0, keepdims=False) + up, sink, 0),
            lambda: acc)
        return (up, acc), (total, out)

    (_, acc), (totals, outs) = _scan(
        body, (zero, acc), (inputs, values, jnp.asarray(p.continues_next),
                                    jnp.asarray(p.own), jnp.asarray(p.sink)), reverse=True)
    free_up = [unpack(acc[1 + k]) for k in range(len(p.free))]
    return totals, outs, free_up
