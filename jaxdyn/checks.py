"""Trace-time argument checks: clear errors instead of XLA shape errors three calls deep."""

from __future__ import annotations

import jax.numpy as jnp

from .model import Model


def _check_vector(model: Model, name: str, x, size: int, what: str):
    x = jnp.asarray(x)
    if x.ndim != 1 or x.shape[0] != size:
        batch_hint = ""
        if x.ndim == 2 and x.shape[-1] == size:
            batch_hint = (
                " It looks batched: kernels take one configuration; "
                "use jax.vmap over the leading axis."
            )
        raise ValueError(
            f"`{name}` must have shape ({size},) (the model's {what} = {size}), "
            f"got shape {tuple(x.shape)}.{batch_hint}"
        )
    if not jnp.issubdtype(x.dtype, jnp.floating):
        if jnp.issubdtype(x.dtype, jnp.integer) or x.dtype == bool:
            x = x.astype(model.dtype)
        else:
            raise TypeError(f"`{name}` must be a real floating-point array, got dtype {x.dtype}")
    return x


def check_state(model: Model, **arrays):
    """Check and return the given state arrays: ``q`` has nq entries, ``qd``/``qdd``/``tau``
    nv. Integer inputs are cast to the model's dtype. Returns them in the order given."""
    sizes = {"q": (model.nq, "nq"), "qd": (model.nv, "nv"), "qdd": (model.nv, "nv"),
             "tau": (model.nv, "nv")}
    out = []
    for name, x in arrays.items():
        size, what = sizes[name]
        out.append(_check_vector(model, name, x, size, what))
    return tuple(out) if len(out) > 1 else out[0]


def check_external_forces(model: Model, f_ext):
    """``f_ext`` must be ``None`` or (nbodies, 6)."""
    if f_ext is None:
        return None
    f_ext = jnp.asarray(f_ext)
    if f_ext.shape != (model.nbodies, 6):
        raise ValueError(
            f"`f_ext` must have shape ({model.nbodies}, 6) (one [torque; force] wrench per body, "
            f"in the body frame), got shape {tuple(f_ext.shape)}"
        )
    return f_ext
