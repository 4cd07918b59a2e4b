"""The two programs that run a generator of the fused kernels (``impl``): ``"xla"`` (whole
columns of the batch, for XLA to fuse) and ``"pallas"`` (one Pallas program per block of
states), and the checks of the batched inputs."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from ... import soa
from ...model import Model
from .topology import IMPLS, Topology, parameters


def column(x, i):
    return x[:, i]


def xla(generate, params, inputs: dict):
    """``generate(param, columns)`` on whole columns of the batch, for XLA to fuse."""
    cols = {k: functools.partial(column, x) for k, x in inputs.items()}
    batch = next(iter(inputs.values())).shape[:1]
    outs = generate(lambda k: params[k], cols)  # an entry may not depend on the state
    return jnp.stack([jnp.broadcast_to(x, batch) for x in outs], axis=-1)


def pallas(generate, params, inputs: dict, width: int, block: int, interpret: bool,
            name: str):
    """``generate(param, columns)`` as one Pallas program per ``block`` states: masked column
    loads of the inputs (B, k), scalar loads of ``params``, masked column stores of the
    ``width`` outputs; runs of outputs that are a Python 0.0 (structural zeros: the entries
    of M, its derivatives and the regressor off the tree's supports) as block stores of
    zeros, a power-of-two number of columns each (Triton's block shapes)."""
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
        generated = generate(functools.cache(lambda k: p_ref[k]), cols)
        outs = [jnp.broadcast_to(jnp.asarray(x, dtype), (block,)) for x in generated]
        if interpret:
            # One store of all the columns: on XLA a store per column becomes a fusion per
            # column that recomputes the whole tree (XLA duplicates elementwise producers into
            # each consumer; Panda's ABA: 11x the multiplications, 9 s to compile instead of 1).
            plt.store(out_ref.at[rows, pl.ds(jnp.int32(0), width)], jnp.stack(outs, axis=-1),
                      mask=valid[:, None])
            return
        for i, n in _zero_runs(generated):
            plt.store(out_ref.at[rows, pl.ds(jnp.int32(i), n)], jnp.zeros((block, n), dtype),
                      mask=valid[:, None])
        for i, x in enumerate(outs):
            if not _is_structural_zero(generated[i]):
                plt.store(out_ref.at[rows, jnp.int32(i)], x, mask=valid)

    call = pl.pallas_call(
        kernel, out_shape=jax.ShapeDtypeStruct((batch, width), dtype),
        grid=(pl.cdiv(batch, block),), interpret=interpret,
        compiler_params=plt.CompilerParams(num_warps=max(1, block // 32), num_stages=1),
        name=name)
    return call(params, *(inputs[k] for k in names))


def _is_structural_zero(x) -> bool:
    return isinstance(x, float) and x == 0.0


def _zero_runs(outputs):
    """``(first, count)`` of the runs of structural zeros in ``outputs``, each run split into
    power-of-two counts (largest first)."""
    runs, i = [], 0
    while i < len(outputs):
        if not _is_structural_zero(outputs[i]):
            i += 1
            continue
        j = i
        while j < len(outputs) and _is_structural_zero(outputs[j]):
            j += 1
        while i < j:
            n = 1 << ((j - i).bit_length() - 1)
            runs.append((i, n))
            i += n
    return runs


def states(top: Topology, **arrays) -> dict:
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


def run(generate, model: Model, inputs: dict, width: int, impl: str, block: int,
         interpret: bool, name: str):
    if impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}; choose from {IMPLS}")
    params = parameters(model, inputs["q"].dtype)
    if impl == "xla":
        return xla(generate, params, inputs)
    return pallas(generate, params, inputs, width, block, interpret, name)


def once_on(top: Topology, param, on_xla: bool):
    """``soa.computed_once`` on XLA (a Pallas kernel interpreted runs there too), where it keeps
    XLA from copying a shared value into every consumer; the identity in the GPU kernel."""
    if not on_xla:
        return lambda t: t
    one = param(top.size - 1) * 0.0 + 1.0  # gravity's z: an input, not a constant
    return lambda t: soa.computed_once(t, one)


def wrenches(cols):
    """``(body, k) -> column`` of the flattened ``f_ext`` input, or None without one."""
    if "f_ext" not in cols:
        return None
    return lambda b, k: cols["f_ext"](6 * b + k)
