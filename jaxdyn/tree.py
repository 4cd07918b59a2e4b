"""How the general kernels walk the kinematic tree.

The dynamics kernels of models with 1-dof joints and free roots walk it as chains
(``jaxdyn.chains``); this module serves the general kernels (ball joints), kinematics and the
other modules that work on 6x6 matrices per body.

Kernels express per-body math as small functions of ONE body's data; the passes here apply
them root-to-leaves or leaves-to-root over arrays with a leading body axis. Everything that
does not depend on the parent (joint transforms, motion subspaces, inertias) is computed for
all bodies at once outside the passes, so the serial part stays small.

Strategies:

* ``"scan"`` (default on the CPU): ``lax.scan`` over bodies in topological order, parents
  read from a buffer by index. Compile time is independent of the number of bodies.
* ``"unrolled"``: a Python loop unrolled at trace time. Compile time grows with bodies.
* ``"levels"``: bodies grouped by depth (MJX's ``scan.body_tree`` idea); a Python loop over
  the levels, each level's bodies vmapped together, parents gathered and children scattered
  with static indices. Sequential steps = tree depth instead of bodies. Default on GPUs.

The choice is made here only (``default_strategy``), from the measurements in
``docs/design.md`` ("Tree traversal of the general kernels").
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from . import compute
from .joints import joint_layout
from .model import Model

STRATEGIES = ("scan", "unrolled", "levels")


def default_strategy() -> str:
    """The strategy in force: the traced kernel's model's ``compute`` option
    (``jaxdyn.compute``: scan on the CPU, levels on GPUs by default)."""
    return compute.strategy()

tree_map = jax.tree_util.tree_map


def _parent_slots(model: Model) -> np.ndarray:
    """Parent index per body, with the world mapped to the extra slot ``nbodies``."""
    nb = model.nbodies
    return np.array([p if p >= 0 else nb for p in model.parents], dtype=np.int32)


def depth_levels(model: Model) -> list[np.ndarray]:
    """Body indices grouped by depth (roots first), each group sorted."""
    depth = []
    for p in model.parents:
        depth.append(0 if p < 0 else depth[p] + 1)
    depth = np.asarray(depth)
    return [np.flatnonzero(depth == d) for d in range(int(depth.max()) + 1)] if len(depth) else []


def _take(tree, i):
    return tree_map(lambda a: a[i], tree)


def _read(tree, i):
    """Entry ``i`` (a traced, non-negative index) of every leaf: a plain dynamic slice."""
    return tree_map(lambda a: lax.dynamic_index_in_dim(a, i, 0, keepdims=False), tree)


def forward_pass(model: Model, step: Callable[[Any, Any], Any], inputs: Any, root: Any,
                 strategy: str | None = None) -> Any:
    """Root-to-leaves: ``out[i] = step(inputs[i], out[parent(i)])``, the world's value being
    ``root``.

    Args:
        inputs: pytree of arrays with a leading body axis (nbodies, ...).
        root: pytree with the structure of one body's output.
    Returns:
        pytree of outputs with a leading body axis.
    """
    strategy = strategy or default_strategy()
    nb = model.nbodies
    parents = _parent_slots(model)
    if strategy == "unrolled":
        outs = []
        for i in range(nb):
            parent_value = root if parents[i] == nb else outs[parents[i]]
            outs.append(step(_take(inputs, i), parent_value))
        return tree_map(lambda *xs: jnp.stack(xs), *outs)
    if strategy == "levels":
        buffer = tree_map(lambda r: jnp.broadcast_to(r, (nb + 1,) + jnp.shape(r)), root)
        for idx in depth_levels(model):
            value = jax.vmap(step)(_take(inputs, idx), _take(buffer, parents[idx]))
            buffer = tree_map(lambda b, v, idx=idx: b.at[idx].set(v.astype(b.dtype)), buffer,
                              value)
        return tree_map(lambda b: b[:nb], buffer)
    if strategy != "scan":
        raise ValueError(f"unknown tree strategy {strategy!r}; choose from {STRATEGIES}")

    buffer = tree_map(lambda r: jnp.broadcast_to(r, (nb + 1,) + jnp.shape(r)), root)

    def body(buf, xs):
        i, parent, x = xs
        value = step(x, _read(buf, parent))
        buf = tree_map(lambda b, v: lax.dynamic_update_index_in_dim(b, v.astype(b.dtype), i, 0),
                       buf, value)
        return buf, None

    buffer, _ = lax.scan(body, buffer, (jnp.arange(nb), jnp.asarray(parents), inputs))
    return tree_map(lambda b: b[:nb], buffer)


def backward_pass(model: Model, to_parent: Callable[[Any, Any], Any], inputs: Any,
                  values: Any, strategy: str | None = None) -> Any:
    """Leaves-to-root accumulation: for ``i`` from the last body to the first,
    ``values[parent(i)] += to_parent(inputs[i], values[i])`` (world contributions dropped).

    ``values[i]`` is final (every child added) when ``to_parent`` sees it.
    Returns the accumulated values (leading body axis).
    """
    strategy = strategy or default_strategy()
    nb = model.nbodies
    parents = _parent_slots(model)
    if strategy == "unrolled":
        vals = [_take(values, i) for i in range(nb)]
        for i in reversed(range(nb)):
            if parents[i] < nb:
                c = to_parent(_take(inputs, i), vals[i])
                vals[parents[i]] = tree_map(jnp.add, vals[parents[i]], c)
        return tree_map(lambda *xs: jnp.stack(xs), *vals)
    if strategy == "levels":
        buffer = tree_map(lambda v: jnp.concatenate([v, jnp.zeros_like(v[:1])]), values)
        for idx in reversed(depth_levels(model)):
            c = jax.vmap(to_parent)(_take(inputs, idx), _take(buffer, idx))
            buffer = tree_map(
                lambda b, ci, idx=idx: b.at[parents[idx]].add(ci.astype(b.dtype)), buffer, c)
        return tree_map(lambda b: b[:nb], buffer)
    if strategy != "scan":
        raise ValueError(f"unknown tree strategy {strategy!r}; choose from {STRATEGIES}")

    buffer = tree_map(lambda v: jnp.concatenate([v, jnp.zeros_like(v[:1])]), values)

    def body(buf, xs):
        i, parent, x = xs
        c = to_parent(x, _read(buf, i))
        buf = tree_map(
            lambda b, ci: lax.dynamic_update_index_in_dim(
                b, lax.dynamic_index_in_dim(b, parent, 0, keepdims=False) + ci.astype(b.dtype),
                parent, 0),
            buf, c)
        return buf, None

    order = np.arange(nb)[::-1]
    buffer, _ = lax.scan(body, buffer, (jnp.asarray(order), jnp.asarray(parents[order]),
                                        _take(inputs, order)))
    return tree_map(lambda b: b[:nb], buffer)


def ancestor_mask(model: Model) -> np.ndarray:
    """(nbodies, nbodies) boolean ``A[i, j]``: body ``i`` is ``j`` or an ancestor of ``j``
    (read-only; cached per topology)."""
    return _ancestor_mask(model.parents)


@functools.lru_cache(maxsize=256)
def _ancestor_mask(parents: tuple[int, ...]) -> np.ndarray:
    nb = len(parents)
    A = np.eye(nb, dtype=bool)
    for j in range(nb):
        k = parents[j]
        while k >= 0:
            A[k, j] = True
            k = parents[k]
    A.flags.writeable = False
    return A


def subtree_sums(model: Model, values):
    """``out[i] = sum of values[j]`` over body ``i``'s subtree (``i`` and its descendants):
    one product with the static ancestor mask; ``values`` has a leading body axis."""
    mask = jnp.asarray(ancestor_mask(model), values.dtype)
    return jnp.einsum("ij,j...->i...", mask, values)


def dof_support(model: Model) -> np.ndarray:
    """(nv, nbodies) boolean ``A[k, i]``: dof ``k`` moves body ``i`` (its body is ``i`` or an
    ancestor of ``i``)."""
    return ancestor_mask(model)[joint_layout(model).dof_body]


def dof_ancestry(model: Model) -> np.ndarray:
    """(nv, nv) boolean ``A[k, l]``: dof ``k``'s body is dof ``l``'s body or an ancestor of
    it (dof ``k`` moves what dof ``l`` moves)."""
    return dof_support(model)[:, joint_layout(model).dof_body]


def dof_parents(model: Model) -> tuple[int, ...]:
    """The dof tree: each dof's parent dof, the previous dof of its joint or else the last
    dof of its body's parent (-1 at a root); in dof order ancestors come first, so this is the
    sparsity of ``M`` for ``jaxdyn.linalg.ltl_factor``."""
    parents, last = [], {}
    for b in range(model.nbodies):
        sl = model.v_slice(b)
        p = model.parents[b]
        prev = last.get(p, -1) if p >= 0 else -1
        for k in range(sl.start, sl.stop):
            parents.append(prev)
            prev = k
        last[b] = prev
    return tuple(parents)
