"""How the kinematic tree is walked: the one place that decides it.

Kernels describe per-body math as small functions; these passes apply them root-to-leaves
or leaves-to-root. The present strategy is a Python loop unrolled at trace time (simple and
fast for arm-sized models); the performance issue measures the alternatives (``lax.scan``
over bodies, depth levels with vmap) against it, and a change of strategy happens here only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .model import Model


def forward_pass(model: Model, step: Callable[[int, Any], Any], root: Any) -> list:
    """Root-to-leaves: ``out[i] = step(i, out[parent(i)])``, with ``root`` as the world's value.

    Returns the list of per-body outputs (any pytree per body).
    """
    out: list = [None] * model.nbodies
    for i, parent in enumerate(model.parents):
        out[i] = step(i, root if parent < 0 else out[parent])
    return out


def backward_pass(
    model: Model, values: list, to_parent: Callable[[int, Any], Any], add: Callable = None
) -> list:
    """Leaves-to-root accumulation: for ``i`` from the last body to the first,
    ``values[parent(i)] = add(values[parent(i)], to_parent(i, values[i]))``.

    ``values[i]`` is final (all children added) when ``to_parent(i, ...)`` is called, so
    ``to_parent`` may also record per-body results. Returns the accumulated list.
    """
    values = list(values)
    add = add or (lambda a, b: a + b)
    for i in reversed(range(model.nbodies)):
        parent = model.parents[i]
        contribution = to_parent(i, values[i])
        if parent >= 0:
            values[parent] = add(values[parent], contribution)
    return values


def ancestors(model: Model, i: int) -> tuple[int, ...]:
    """Body ``i``'s strict ancestors, nearest first (static, from the topology)."""
    chain = []
    j = model.parents[i]
    while j >= 0:
        chain.append(j)
        j = model.parents[j]
    return tuple(chain)
