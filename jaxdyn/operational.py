"""Operational space: the end-effector mass matrix and the mass and acceleration ellipsoids
of Lynch & Park, *Modern Robotics* (Cambridge University Press, 2017), section 8.1.3
(figures 8.3 and 8.4)."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import compute, linalg
from .dynamics import mass_matrix
from .jacobians import frame_jacobian
from .model import Model


@functools.partial(jax.jit, static_argnames=("target", "reference", "rows"))
@compute.scoped
def end_effector_mass_matrix(model: Model, q, target: str, offset=None,
                             reference: str = "local_world_aligned", rows=None,
                             damping=0.0):
    """``Lambda = (J M^-1 J^T + damping^2 1)^-1`` (m, m): the mass the target feels, with
    ``J`` the rows ``rows`` (a tuple of indices into ``[angular; linear]``, default all 6) of
    ``frame_jacobian(model, q, target, offset, reference)``.

    ``1/2 V^T Lambda V`` is the kinetic energy for the task velocity ``V = J qd``; for a square
    invertible ``J`` this is ``J^-T M J^-1`` (Modern Robotics, section 8.1.3). Redundant robots
    (nv > m) need ``J`` of full row rank, and so does every robot: at a singular configuration
    ``J M^-1 J^T`` is singular and, with ``damping = 0``, the result is not finite (NaN/inf).
    A small ``damping`` (e.g. 1e-3 in the task's units) bounds it there, as damped least
    squares does, at the price of an error of order ``damping^2`` elsewhere.
    """
    J = frame_jacobian(model, q, target, offset, reference)
    if rows is not None:
        J = J[jnp.asarray(rows)]
    M = mass_matrix(model, q)
    Minv_Jt = linalg.spd_solve(M, J.T)
    inv = J @ Minv_Jt
    inv = inv + damping**2 * jnp.eye(inv.shape[0], dtype=inv.dtype)
    return linalg.spd_solve(inv, jnp.eye(inv.shape[0], dtype=inv.dtype))


def mass_ellipsoid(M):
    """The image of the unit ball of accelerations under a mass matrix ``M`` (n, n) (joint
    space ``M`` or task space ``Lambda``): the torque (force) ellipsoid.

    Returns:
        (axes (n, n), semi_axes (n,)): column ``i`` of ``axes`` is a unit principal direction,
        ``semi_axes[i]`` its length, the eigenvalue of ``M`` (ascending).
    """
    lengths, axes = jnp.linalg.eigh(M)
    return axes, lengths


def acceleration_ellipsoid(M):
    """The image of the unit ball of forces under ``M^-1``: the same principal directions as
    ``mass_ellipsoid(M)``, semi-axes ``1 / eigenvalue`` (returned in the same order)."""
    axes, lengths = mass_ellipsoid(M)
    return axes, 1.0 / lengths
