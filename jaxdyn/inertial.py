"""Inertial parameters: the 10 standard parameters of each body, the log-Cholesky
parameterisation of the pseudo-inertia (Rucker & Wensing, "Smooth parameterization of rigid
body inertia", RA-L 2022), and a physical-consistency check.

Per body, about its frame's origin, in its frame:
``pi = (m, m c_x, m c_y, m c_z, Ixx, Iyy, Izz, Ixy, Ixz, Iyz)`` with ``I`` the rotational
inertia about the origin, ``I = I_c + m ([c]x [c]x^T)``. Inverse dynamics is linear in ``pi``
(``jaxdyn.regressor``).

The pseudo-inertia ``J = [[Sigma, h], [h^T, m]]`` (4, 4), ``Sigma = 1/2 tr(I) 1 - I``,
``h = m c``, is positive definite exactly when the body is physically consistent (positive
mass, a positive-definite ``I_c`` that satisfies the triangle inequalities). Log-Cholesky:
``J = U U^T`` with ``U = e^alpha [[e^d1, s12, s13, t1], [0, e^d2, s23, t2], [0, 0, e^d3, t3],
[0, 0, 0, 1]]``, ``theta = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3)``: every real
``theta`` gives a consistent body, and every consistent body has exactly one ``theta``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, linalg
from .model import Model

PARAMETER_NAMES = ("m", "mcx", "mcy", "mcz", "Ixx", "Iyy", "Izz", "Ixy", "Ixz", "Iyz")


def symmetric3(Ixx, Iyy, Izz, Ixy, Ixz, Iyz):
    return jnp.stack([jnp.stack([Ixx, Ixy, Ixz]), jnp.stack([Ixy, Iyy, Iyz]),
                      jnp.stack([Ixz, Iyz, Izz])])


def _unsym(I):
    return jnp.stack([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def _shift(m, c):
    """``m ([c]x [c]x^T) = m (|c|^2 1 - c c^T)``: the parallel-axis term (3, 3)."""
    return m * (jnp.dot(c, c) * jnp.eye(3, dtype=c.dtype) - jnp.outer(c, c))


def body_parameters(mass, com, inertia_com):
    """``pi`` (10,) of one body from its mass, centre of mass (3,) and inertia about it (3, 3)."""
    I = inertia_com + _shift(mass, com)
    return jnp.concatenate([mass[None], mass * com, _unsym(I)])


def body_from_parameters(pi):
    """(mass, com (3,), inertia about the com (3, 3)) of one ``pi`` (10,). A massless body
    gets ``com = 0`` (its first moment must then be 0 too)."""
    m, h = pi[0], pi[1:4]
    safe = jnp.where(m > 0, m, 1.0)
    com = jnp.where(m > 0, h / safe, 0.0)
    I = symmetric3(*pi[4:10])
    return m, com, I - _shift(m, com)


@jax.jit
@compute.scoped
def inertial_parameters(model: Model):
    """``pi`` of every body (nbodies, 10) (module notes)."""
    return jax.vmap(body_parameters)(model.mass, model.com, model.inertia)


def with_inertial_parameters(model: Model, pi):
    """``model`` with its bodies' mass, com and inertia set from ``pi`` (nbodies, 10); works
    under ``jit``/``grad`` (concrete values are checked by ``Model.replace``)."""
    pi = jnp.asarray(pi, model.mass.dtype)
    if pi.shape != (model.nbodies, 10):
        raise ValueError(f"pi must have shape ({model.nbodies}, 10) (nbodies, 10), got "
                         f"{pi.shape}")
    m, com, I = jax.vmap(body_from_parameters)(pi)
    return model.replace(mass=m, com=com, inertia=I)


# --------------------------------------------------------------------------------------------
# Pseudo-inertia and log-Cholesky


def pseudo_inertia(pi):
    """The pseudo-inertia ``J`` (4, 4) of one body's ``pi`` (10,)."""
    m, h, I = pi[0], pi[1:4], symmetric3(*pi[4:10])
    Sigma = 0.5 * jnp.trace(I) * jnp.eye(3, dtype=I.dtype) - I
    return jnp.block([[Sigma, h[:, None]], [h[None, :], m[None, None]]])


def from_pseudo_inertia(J):
    """``pi`` (10,) of a pseudo-inertia (4, 4)."""
    Sigma, h, m = J[:3, :3], J[:3, 3], J[3, 3]
    I = jnp.trace(Sigma) * jnp.eye(3, dtype=J.dtype) - Sigma
    return jnp.concatenate([m[None], h, _unsym(I)])


def from_log_cholesky(theta):
    """``pi`` (..., 10) of log-Cholesky parameters ``theta`` (..., 10): always consistent."""
    theta = jnp.asarray(theta)
    if theta.ndim > 1:
        return jax.vmap(from_log_cholesky)(theta)
    alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3 = theta
    zero, one = jnp.zeros_like(alpha), jnp.ones_like(alpha)
    U = jnp.exp(alpha) * jnp.stack([
        jnp.stack([jnp.exp(d1), s12, s13, t1]),
        jnp.stack([zero, jnp.exp(d2), s23, t2]),
        jnp.stack([zero, zero, jnp.exp(d3), t3]),
        jnp.stack([zero, zero, zero, one])])
    return from_pseudo_inertia(U @ U.T)


def to_log_cholesky(pi):
    """``theta`` (..., 10) of consistent parameters ``pi`` (..., 10) (inverse of
    ``from_log_cholesky``; NaN where the body is not consistent)."""
    pi = jnp.asarray(pi)
    if pi.ndim > 1:
        return jax.vmap(to_log_cholesky)(pi)
    J = pseudo_inertia(pi)
    P = jnp.eye(4, dtype=J.dtype)[::-1]  # J = U U^T, U upper, from the Cholesky of P J P
    U = P @ linalg.cholesky(P @ J @ P) @ P
    e_alpha = U[3, 3]
    V = U / e_alpha
    return jnp.stack([jnp.log(e_alpha), jnp.log(V[0, 0]), jnp.log(V[1, 1]), jnp.log(V[2, 2]),
                      V[0, 1], V[1, 2], V[0, 2], V[0, 3], V[1, 3], V[2, 3]])


# --------------------------------------------------------------------------------------------
# Consistency


class Consistency(NamedTuple):
    """Which physical-consistency conditions one body's parameters meet (NumPy, host side).

    ``ok`` is all of them; ``failures`` names each one that fails, with numbers."""

    ok: bool
    positive_mass: bool
    inertia_positive_definite: bool
    triangle_inequalities: bool
    pseudo_inertia_positive_definite: bool
    failures: tuple[str, ...]


def is_physically_consistent(pi, tol: float = 0.0) -> Consistency:
    """Check one body's ``pi`` (10,): mass > 0, the inertia about the centre of mass positive
    definite, its principal moments satisfying ``I1 + I2 >= I3`` (each permutation), and the
    pseudo-inertia positive definite (equivalent to the three together). ``tol`` is a
    relative slack."""
    pi = np.asarray(pi, np.float64)
    if pi.shape != (10,):
        raise ValueError(f"pi must have shape (10,), got {pi.shape}")
    failures = []
    m = pi[0]
    positive_mass = bool(m > 0)
    if not positive_mass:
        failures.append(f"mass {m:.3g} is not positive")
    _, _, Ic = (np.asarray(x) for x in body_from_parameters(jnp.asarray(pi)))
    moments = np.linalg.eigvalsh(0.5 * (Ic + Ic.T))
    scale = max(1.0, float(np.max(np.abs(moments))))
    pd = bool(moments.min() > -tol * scale) and positive_mass
    if not pd:
        failures.append(f"inertia about the centre of mass has principal moments "
                        f"{np.array2string(moments, precision=3)}, not all positive")
    I1, I2, I3 = np.sort(moments)
    triangle = bool(I1 + I2 >= I3 * (1 - tol) - tol * scale)
    if not triangle:
        failures.append(f"triangle inequality fails: {I1:.3g} + {I2:.3g} < {I3:.3g}")
    J_eigs = np.linalg.eigvalsh(np.asarray(pseudo_inertia(jnp.asarray(pi))))
    pseudo = bool(J_eigs.min() > -tol * max(1.0, float(np.max(np.abs(J_eigs)))))
    if not pseudo:
        failures.append(f"pseudo-inertia has eigenvalues {np.array2string(J_eigs, precision=3)}")
    ok = positive_mass and pd and triangle and pseudo
    return Consistency(ok, positive_mass, pd, triangle, pseudo, tuple(failures))
