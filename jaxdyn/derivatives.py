"""First derivatives of inverse and forward dynamics (Pinocchio's ``computeRNEADerivatives``
and ``computeABADerivatives``).

Derivatives with respect to the configuration are taken in its tangent space: column ``k`` of
``d/dq`` is the derivative along ``q(e) = integrate_configuration(model, q, e * e_k, 1)`` at
``e = 0``. For free and ball joints that is a perturbation of the body twist in the body's own
frame, as in Pinocchio; for every other joint it is the plain partial derivative.

How they are computed (docs/design.md, "Derivatives", has the timings):

* ``d tau / d(q, qd)`` and ``d tau / d qdd = M(q)``: the analytical recursions of Carpentier
  & Mansard (RSS 2018), as Pinocchio's ``computeRNEADerivatives``, on the chain kernels
  (``jaxdyn.kernels.rnea_derivatives``: two passes and a few (nv, 6) x (6, nv) products).
  Models those kernels do not take (ball joints) use one forward-mode pass through RNEA with
  ``2 nv`` tangents and the CRBA.
* forward dynamics by the implicit function theorem on ``tau = ID(q, qd, qdd)`` at
  ``qdd = FD(q, qd, tau)`` (Carpentier & Mansard, RSS 2018, section IV):
  ``d qdd / dx = -M^-1 d ID / dx`` for ``x`` in ``(q, qd)`` and ``d qdd / d tau = M^-1``. This
  never differentiates through ABA's pivots.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from . import compute, cores, dynamics, kernels, linalg
from .checks import check_external_forces, check_state
from .dynamics import forward_dynamics, mass_matrix, rigid_body_forces
from .joints import integrate_configuration
from .model import Model


def _rnea_partials(model: Model, q, qd, qdd, f_ext):
    """(d ID / d q (tangent), d ID / d qd, M(q)), each (nv, nv): the analytical recursions
    where the chain kernels apply (on the fused kernel where the compute options pick it),
    else forward-mode autodiff and the CRBA."""
    path = compute.kernel_path()
    if kernels.supports(model) and path != "chain":
        return kernels.fused.inverse_dynamics_derivatives_one(
            model, q, qd, qdd, f_ext, impl="xla" if path == "fused-xla" else "pallas",
            interpret=compute.pallas_interpret(), reference=dynamics.chain_inverse_dynamics)
    if kernels.supports(model):
        return dynamics.chain_rnea_partials(model, q, qd, qdd, f_ext)
    return (*_rnea_partials_autodiff(model, q, qd, qdd, f_ext), mass_matrix(model, q))


def _rnea_partials_autodiff(model: Model, q, qd, qdd, f_ext):
    """(d ID / d q (tangent), d ID / d qd), each (nv, nv), by one jacfwd over both."""

    def tau(dq, qd):
        return rigid_body_forces(model, integrate_configuration(model, q, dq, 1.0), qd, qdd, f_ext)

    return jax.jacfwd(tau, argnums=(0, 1))(jnp.zeros_like(qd), qd)


@jax.jit
@cores.spread_batch
@compute.scoped
def inverse_dynamics_derivatives(model: Model, q, qd, qdd, f_ext=None):
    """Partial derivatives of ``tau = inverse_dynamics(model, q, qd, qdd, f_ext)``.

    Args:
        q: (nq,). qd, qdd: (nv,). f_ext: optional (nbodies, 6) body-frame wrenches, held fixed.
    Returns:
        (dtau_dq, dtau_dqd, dtau_dqdd), each (nv, nv); ``dtau_dq`` in the tangent space of
        ``q`` (module notes), ``dtau_dqdd`` is the mass matrix (armature included).
    """
    q, qd, qdd = check_state(model, q=q, qd=qd, qdd=qdd)
    f_ext = check_external_forces(model, f_ext)
    return _rnea_partials(model, q, qd, qdd, f_ext)


@jax.jit
@cores.spread_batch
@compute.scoped
def forward_dynamics_derivatives(model: Model, q, qd, tau, f_ext=None):
    """Partial derivatives of ``qdd = forward_dynamics(model, q, qd, tau, f_ext)``.

    Returns:
        (dqdd_dq, dqdd_dqd, dqdd_dtau), each (nv, nv); ``dqdd_dq`` in the tangent space of
        ``q``; ``dqdd_dtau`` is ``M(q)^-1``.
    """
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    f_ext = check_external_forces(model, f_ext)
    qdd = forward_dynamics(model, q, qd, tau, f_ext)
    dtau_dq, dtau_dqd, M = _rnea_partials(model, q, qd, qdd, f_ext)
    # One solve for all three right-hand sides (jaxdyn.linalg: no LAPACK call, which can
    # deadlock XLA's CPU thread pool; three separate LAPACK solves did, docs/design.md).
    nv = model.nv
    rhs = jnp.concatenate([-dtau_dq, -dtau_dqd, jnp.eye(nv, dtype=qdd.dtype)], axis=1)
    out = linalg.spd_solve(M, rhs)
    return out[:, :nv], out[:, nv:2 * nv], out[:, 2 * nv:]
