"""Fused kernels: the whole tree unrolled at trace time into ONE program per block of states.

For a GPU (issue 26). The chain kernels (``kernels.chain``) walk the bodies in a ``lax.scan``;
on a GPU each step is a few XLA kernels that write the carried state to device memory and read
it back. Here the algorithm is written out body by body from the model's static topology
(``Topology``), every scalar of a body's state one vector of a block of states, so a state's
whole computation stays in registers and device memory sees only the inputs and the outputs.

Two programs run the same generated code (``impl``):

* ``"pallas"``: a Pallas kernel (Triton on NVIDIA GPUs), one program per ``block`` states:
  it loads its block's columns of ``q``, ``qd``, ... and the model's numbers, and stores the
  columns of the result. ``interpret=True`` runs it on any backend (the tests, on the CPU).
* ``"xla"``: the same scalar code on whole columns, left to XLA to fuse.

The model's numbers enter as a kernel input (``parameters``: joint placements and axes,
inertias, armature, gravity; computed from the model in XLA), so one compiled kernel serves
changed masses, and derivatives with respect to the model flow through ``parameters``.
Functions here are BATCHED: states are (B, nq) / (B, nv) arrays; results (B, nv).

Local names follow ``kernels.chain``: ``X = (R, p)`` a body's pose in its parent, ``v``/``a``
body twist / acceleration, ``f`` wrench, all in the body's frame (``jaxdyn.soa`` algebra).

One file per algorithm (``rnea``, ``crba``, ``aba``, ``cholesky`` (FD by M's sparse
factorisation), ``rnea_derivatives``, ``torque_regressor``), each with its generator
(``*_columns``) and its batched kernel; ``topology`` the static model and the joints' code;
``programs`` the Pallas and XLA programs; ``one_state`` the public functions' one-state form
and its derivative rules.
"""

from .aba import aba_columns, forward_dynamics
from .cholesky import cholesky_columns, forward_dynamics_cholesky
from .crba import crba_columns, mass_matrix
from .one_state import (
                        BATCHED,
                        TANGENT_RULES,
                        coordinates_to_tangent,
                        forward_dynamics_one,
                        inverse_dynamics_derivatives_one,
                        inverse_dynamics_one,
                        mass_matrix_one,
                        regressor_one,
                        tangent_to_coordinates,
)
from .rnea import inverse_dynamics, rnea_columns
from .rnea_derivatives import inverse_dynamics_derivatives, rnea_derivative_columns
from .topology import FIELDS, IMPLS, OFFSET, WIDTH, Topology, parameters
from .torque_regressor import regressor, regressor_columns

__all__ = ["BATCHED", "FIELDS", "IMPLS", "OFFSET", "TANGENT_RULES", "WIDTH", "Topology",
           "aba_columns", "cholesky_columns", "coordinates_to_tangent", "crba_columns",
           "forward_dynamics", "forward_dynamics_cholesky",
           "forward_dynamics_one", "inverse_dynamics", "inverse_dynamics_derivatives",
           "inverse_dynamics_derivatives_one", "inverse_dynamics_one", "mass_matrix",
           "mass_matrix_one", "parameters", "regressor", "regressor_columns", "regressor_one",
           "rnea_columns", "rnea_derivative_columns", "tangent_to_coordinates"]
