"""Argument checks. At trace time (always): shapes and dtypes, with clear errors instead of XLA
shape errors three calls deep. At run time (opt-in, ``checked``): values.
"""

from __future__ import annotations

import functools
import inspect
import warnings

import jax
import jax.numpy as jnp
from jax.experimental import checkify

from .model import BALL, FREE, Model


def check_vector(model: Model, name: str, x, size: int, what: str, warn: bool = True):
    """``x`` checked to be a real (size,) vector and cast to the model's dtype; a
    ``DtypeMismatchWarning`` (if ``warn``) when it is a wider float than the model."""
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
    if x.dtype == bool or not (jnp.issubdtype(x.dtype, jnp.floating)
                               or jnp.issubdtype(x.dtype, jnp.integer)):
        raise TypeError(f"`{name}` must be a real floating-point array, got dtype {x.dtype}")
    # The model's dtype decides the computation's (integers and other float widths are cast).
    if warn and _wider(model, x):
        _warn_dtype(model, [name], x.dtype)
    return x.astype(model.dtype)


def _wider(model: Model, x) -> bool:
    return jnp.issubdtype(x.dtype, jnp.floating) and x.dtype.itemsize > model.dtype.itemsize


def _warn_dtype(model: Model, names, dtype):
    args = ", ".join(f"`{n}`" for n in names)
    warnings.warn(
        f"{args} {'is' if len(names) == 1 else 'are'} {dtype} but the model is {model.dtype}: "
        f"computing in {model.dtype}. Convert the model (model.astype(jnp.{dtype})) to "
        f"compute in {dtype}, or pass {model.dtype} inputs.", DtypeMismatchWarning, stacklevel=3)


class DtypeMismatchWarning(UserWarning):
    """Inputs wider than the model's dtype (e.g. float64 states for a float32 model): the
    kernel computes in the model's dtype."""


def check_state(model: Model, **arrays):
    """Check and return the given state arrays: ``q`` has nq entries, ``qd``/``qdd``/``tau``
    nv; real numbers (bool and complex raise ``TypeError``), cast to the model's dtype.
    Returns them in the order given."""
    sizes = {"q": (model.nq, "nq"), "qd": (model.nv, "nv"), "qdd": (model.nv, "nv"),
             "tau": (model.nv, "nv")}
    out, wide = [], []
    for name, x in arrays.items():
        size, what = sizes[name]
        if _wider(model, jnp.asarray(x)):
            wide.append((name, jnp.asarray(x).dtype))
        out.append(check_vector(model, name, x, size, what, warn=False))
    if wide:
        _warn_dtype(model, [n for n, _ in wide], wide[0][1])
    return tuple(out) if len(out) > 1 else out[0]


def check_external_forces(model: Model, f_ext):
    """``f_ext`` must be ``None`` or a real (nbodies, 6) array; cast to the model's dtype
    (a ``DtypeMismatchWarning`` when it is a wider float)."""
    if f_ext is None:
        return None
    f_ext = jnp.asarray(f_ext)
    if f_ext.shape != (model.nbodies, 6):
        raise ValueError(
            f"`f_ext` must have shape ({model.nbodies}, 6) (one [torque; force] wrench per body, "
            f"in the body frame), got shape {tuple(f_ext.shape)}"
        )
    if f_ext.dtype == bool or not (jnp.issubdtype(f_ext.dtype, jnp.floating)
                                   or jnp.issubdtype(f_ext.dtype, jnp.integer)):
        raise TypeError(f"`f_ext` must be a real floating-point array, got dtype {f_ext.dtype}")
    if _wider(model, f_ext):
        _warn_dtype(model, ["f_ext"], f_ext.dtype)
    return f_ext.astype(model.dtype)


# --------------------------------------------------------------------------------------------
# Run-time value checks (opt-in)


def checked(fn):
    """``fn`` with run-time checks of the values it is given; raises where they are bad.

    Checks, with ``jax.experimental.checkify`` (so they work under ``jit`` and ``vmap``): every
    floating-point array argument is finite; every ``Model`` argument's data fields are finite
    (limits may be +-inf) and its masses are >= 0; the quaternions of ``q`` arguments are not
    zero. A violation raises ``checkify.JaxRuntimeError`` (a ``ValueError``) naming the
    argument (or model field) and the first bad index. Costs one pass over the inputs.

    The outputs are checked too: an output that is not finite although every input was (a
    simulation that blew up) raises, naming the output and its first bad entry by its index,
    e.g. for ``checked(jaxdyn.rollout)``: "output 1 (qd) of rollout is non-finite: first at
    step 6, coordinate 2" (the row of a (T + 1, n) trajectory is the step).

    Wrap the outermost function, e.g. ``checked(jax.vmap(jaxdyn.inverse_dynamics, ...))``:
    the error is raised on the host after the call. Without it, a NaN input gives NaN outputs
    (never a finite wrong answer).
    """
    signature = inspect.signature(fn)

    def body(static, *args, **kwargs):
        kwargs.update(static)
        bound = signature.bind(*args, **kwargs)
        model = next((v for v in bound.arguments.values() if isinstance(v, Model)), None)
        for name, value in bound.arguments.items():
            if isinstance(value, Model):
                _check_model_values(name, value)
            elif _is_float_array(value):
                _check_finite(f"`{name}`", jnp.asarray(value))
                if name == "q" and model is not None:
                    _check_quaternions(model, jnp.asarray(value))
        out = fn(*args, **kwargs)
        _check_outputs(getattr(fn, "__name__", "the function"), out)
        return out

    @functools.lru_cache(maxsize=32)
    def compiled(static_items):
        """One compiled check per set of static keyword values (strings, bools: a method
        name, a flag)."""
        return jax.jit(checkify.checkify(functools.partial(body, dict(static_items))))

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        static = tuple(sorted((k, v) for k, v in kwargs.items()
                              if isinstance(v, (str, bool)) or v is None))
        dynamic = {k: v for k, v in kwargs.items() if k not in dict(static)}
        error, out = compiled(static)(*args, **dynamic)
        error.throw()
        return out

    return wrapper


#: Names of the outputs of the functions whose outputs are tuples.
_OUTPUT_NAMES = {"rollout": ("q", "qd"), "step": ("q_next", "qd_next"),
                 "euler_torques": ("taus", "qd")}


def _check_outputs(name: str, out):
    """Every floating-point output is finite; the first bad entry of a 2-D one is reported as
    (step, coordinate): its rows are steps for trajectories."""
    leaves = jax.tree_util.tree_leaves(out)
    labels = _OUTPUT_NAMES.get(name, ())
    for k, x in enumerate(leaves):
        if not _is_float_array(x):
            continue
        label = f"output {k}" + (f" ({labels[k]})" if k < len(labels) else "")
        flat = ~jnp.isfinite(x.reshape(-1))
        i = jnp.argmax(flat)
        if x.ndim == 2:
            checkify.check(~jnp.any(flat), f"{label} of {name} is non-finite: first at step "
                           "{s}, coordinate {c}", s=i // x.shape[1], c=i % x.shape[1])
        else:
            checkify.check(~jnp.any(flat), f"{label} of {name} is non-finite: first at flat "
                           "index {i}", i=i)


def _is_float_array(x) -> bool:
    return hasattr(x, "dtype") and hasattr(x, "shape") and jnp.issubdtype(x.dtype, jnp.floating)


def _check_finite(what: str, x, allow_inf: bool = False):
    flat = x.reshape(-1)
    bad = jnp.isnan(flat) if allow_inf else ~jnp.isfinite(flat)
    kind = "NaN" if allow_inf else "non-finite value"
    checkify.check(~jnp.any(bad), f"{what} holds a {kind} (first at flat index {{i}})",
                   i=jnp.argmax(bad))


def _check_model_values(name: str, model: Model):
    for field, x in vars(model).items():
        if _is_float_array(x):
            _check_finite(f"`{name}.{field}`", x, allow_inf=field in ("q_lower", "q_upper"))
    checkify.check(jnp.all(model.mass >= 0), f"`{name}.mass` holds a negative mass "
                   "(first at body {i})", i=jnp.argmax(model.mass.reshape(-1) < 0))


def _check_quaternions(model: Model, q):
    for i, jt in enumerate(model.joint_types):
        if jt in (BALL, FREE):
            quat = q[..., model.q_slice(i)][..., -4:]
            checkify.check(jnp.all(jnp.sum(quat * quat, axis=-1) > 0),
                           f"`q` holds a zero quaternion for joint {model.joint_names[i]!r}")
