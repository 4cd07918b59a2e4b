"""The batched kernels of the models with 1-dof joints and free roots (``supports``).

* ``chain``: RNEA, CRBA, ABA and the analytical RNEA derivatives on scalars, the tree walked as
  chains in one ``lax.scan`` per pass (``jaxdyn.chains``): ONE state, batched by ``vmap``;
  compile time independent of the body count. The CPU's kernels.
* ``fused``: the same algorithms unrolled over the bodies at trace time into one program per
  block of states (a Pallas kernel on a GPU, one XLA fusion elsewhere), so that a state's whole
  computation stays in registers: BATCHED states in, results out.
"""

from . import fused
from .chain import aba, crba, rnea, rnea_derivatives, supports

__all__ = ["aba", "crba", "fused", "rnea", "rnea_derivatives", "supports"]
