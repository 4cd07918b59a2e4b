"""How the general kernels write their small products and walk the tree: a model's static
compute options.

Two choices change the compiled program but not the numbers (docs/design.md has the
measurements):

* ``products``: ``"columns"`` writes each small (3x3, 6x6) product as k fused multiply-adds
  of columns, which XLA's CPU backend runs far faster than a batched dot of tiny matrices
  (a batch of 6x6 ``X^T I X``: 23x); ``"dot"`` uses ``jnp.matmul``/``einsum``, faster on GPUs
  (H100: Talos FD 0.090 against 0.119 µs/state) and quicker to compile.
* ``strategy``: how ``jaxdyn.tree`` walks bodies: ``"scan"`` (compile time independent of the
  body count; the CPU's choice), ``"levels"`` (one vmapped step per tree depth; 1.2-1.5x
  faster ID and FD on a GPU), ``"unrolled"``.

* ``kernels``: which batched kernels take the models of 1-dof joints and free roots
  (``jaxdyn.kernels``): ``"chain"`` (one ``lax.scan`` per pass; the default), ``"fused"``
  (the tree unrolled into one Pallas kernel per block of states, meant for GPUs; in interpret
  mode on a CPU, for tests), ``"fused-xla"`` (the same unrolled code left to XLA). The
  fused kernels serve ``inverse_dynamics`` (and the bias and gravity forces), ``mass_matrix``,
  ``forward_dynamics``, both derivative functions and ``regressor`` (and the derivative rules
  of the first three) under ``jax.vmap``; a single state outside it takes the chain kernels.
  They become the GPUs' default once measured there (``BACKEND_KERNELS``).

* ``forward``: how ``forward_dynamics`` solves ``M qdd = tau - h``: ``"aba"`` (the
  articulated-body algorithm, O(n); what ``"auto"`` takes) or ``"cholesky"``
  (``forward_dynamics_cholesky``: M and h by the CRBA and RNEA, then M's sparse ``L^T L``
  factor). On a 2-core AMD EPYC (AVX2) the Cholesky route is 1.1-1.2x faster than the chain
  ABA for the Panda and slower for Solo12 and Talos (docs/performance.md); the ABA compiles
  faster and in float32 keeps digits that forming M loses (the route's errors are 10-100x
  the ABA's, up to 5e-5 of the largest acceleration for the Panda).

They are a model's static field ``Model.compute = (products, strategy, kernels, forward)``, so
a model with other options is another jit cache entry (a change recompiles; nothing global is
mutated): ``model.with_compute(products="dot")``. ``"auto"`` (the default) takes the backend's
choice (``BACKEND_PRODUCTS``, ``BACKEND_STRATEGY``) from ``jax.default_backend()`` when the
kernel is traced; pass the options explicitly to compute on another backend than the default
one (e.g. CPU arrays on a GPU host).

The environment variable ``JAXDYN_PRODUCTS`` (``columns`` or ``dot``), read once when jaxdyn
is imported, replaces the backend's products for ``"auto"`` in the whole process (the test
suite uses it: dots compile faster).

Every public kernel is wrapped by ``scoped``, which makes its model's options the ones in
force while it is traced; ``products()`` and ``strategy()`` read them.
"""

from __future__ import annotations

import contextvars
import functools
import inspect
import os
import types

import jax

PRODUCT_CHOICES = ("auto", "columns", "dot")
STRATEGY_CHOICES = ("auto", "scan", "unrolled", "levels")
KERNEL_CHOICES = ("auto", "chain", "fused", "fused-xla")
#: The backends' choices for ``"auto"`` (read-only).
BACKEND_PRODUCTS = types.MappingProxyType({"cpu": "columns"})
BACKEND_STRATEGY = types.MappingProxyType({"cpu": "scan", "gpu": "levels", "cuda": "levels",
                                           "rocm": "levels"})
#: The batched kernels' choice for ``"auto"``: the chain kernels everywhere until the fused
#: kernels' Triton lowering has been run and timed on a GPU (issue 26; not yet: they are
#: checked on the CPU in interpret mode only), then "fused" on GPUs.
BACKEND_KERNELS = types.MappingProxyType({"cpu": "chain", "gpu": "chain", "cuda": "chain",
                                          "rocm": "chain"})
FORWARD_CHOICES = ("auto", "aba", "cholesky")
DEFAULT = ("auto", "auto", "auto", "auto")

#: ``JAXDYN_PRODUCTS`` at import (``"auto"``: the backend's).
ENV_PRODUCTS = os.environ.get("JAXDYN_PRODUCTS", "auto")
if ENV_PRODUCTS not in PRODUCT_CHOICES:
    raise ValueError(f"JAXDYN_PRODUCTS={ENV_PRODUCTS!r}; choose from {PRODUCT_CHOICES}")

_IN_FORCE: contextvars.ContextVar[tuple[str, ...]] = contextvars.ContextVar(
    "jaxdyn_compute", default=DEFAULT)


def check(products: str, strategy: str, kernels: str = "auto",
          forward: str = "auto") -> tuple[str, str, str, str]:
    """The validated ``(products, strategy, kernels, forward)`` options."""
    if products not in PRODUCT_CHOICES:
        raise ValueError(f"unknown products {products!r}; choose from {PRODUCT_CHOICES}")
    if strategy not in STRATEGY_CHOICES:
        raise ValueError(f"unknown tree strategy {strategy!r}; choose from {STRATEGY_CHOICES}")
    if kernels not in KERNEL_CHOICES:
        raise ValueError(f"unknown kernels {kernels!r}; choose from {KERNEL_CHOICES}")
    if forward not in FORWARD_CHOICES:
        raise ValueError(f"unknown forward-dynamics route {forward!r}; choose from "
                         f"{FORWARD_CHOICES}")
    return products, strategy, kernels, forward


def products() -> str:
    """``"columns"`` or ``"dot"``: the products of the kernel being traced."""
    choice = _IN_FORCE.get()[0]
    if choice == "auto":
        choice = ENV_PRODUCTS
    return BACKEND_PRODUCTS.get(jax.default_backend(), "dot") if choice == "auto" else choice


def strategy() -> str:
    """``"scan"``, ``"levels"`` or ``"unrolled"``: the traversal of the kernel being traced."""
    choice = _IN_FORCE.get()[1]
    return BACKEND_STRATEGY.get(jax.default_backend(), "scan") if choice == "auto" else choice


def kernel_path() -> str:
    """``"chain"``, ``"fused"`` or ``"fused-xla"``: the batched kernels of the kernel being
    traced (for models that ``jaxdyn.kernels.supports``)."""
    choice = _IN_FORCE.get()[2]
    return BACKEND_KERNELS.get(jax.default_backend(), "chain") if choice == "auto" else choice


def forward_route() -> str:
    """``"aba"`` or ``"cholesky"``: how ``forward_dynamics`` solves, for the kernel being
    traced (module notes)."""
    choice = _IN_FORCE.get()[3]
    return "aba" if choice == "auto" else choice


def pallas_interpret() -> bool:
    """Whether a Pallas kernel runs in interpret mode: on backends without Triton (the CPU)."""
    return jax.default_backend() not in ("gpu", "cuda", "rocm")


def scoped(fn):
    """``fn`` (whose first argument is a ``Model``, or an object with a ``.model``) runs with
    that model's compute options in force. Put it under ``jax.jit``, so that tracing sees it
    and the options, static in the model, are part of the cache key."""
    first = next(iter(inspect.signature(fn).parameters))

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        model = args[0] if args else kwargs[first]
        options = tuple(getattr(getattr(model, "model", model), "compute", DEFAULT))
        options += DEFAULT[len(options):]
        token = _IN_FORCE.set(options)
        try:
            return fn(*args, **kwargs)
        finally:
            _IN_FORCE.reset(token)

    return wrapper
