"""Rigid Coulomb friction: the nonlinear complementarity problem (NCP) of frictional hard
contact on the Delassus matrix, solved by Pinocchio 4's projected Gauss-Seidel
(``PGSConstraintSolver``) and ADMM (``ADMMConstraintSolver``) with ``CoulombFrictionCone``
sets, with derivatives from the solution (the implicit function theorem on the active
conditions), not from the iterations.

The problem (Pinocchio's ``solve(delassus, g, constraint_models, ...)`` with ``solve_ncp``):
``nc`` 3-D point contacts, ``m = 3 nc`` rows, ``G`` (m, m) the Delassus matrix
``Jc M^-1 Jc^T`` (plus a compliance ``R`` on its diagonal, Pinocchio's
``updateCompliance``), ``g`` (m,) the contact velocities without contact forces; find
``lam`` with

    lam in K,   sigma = G lam + g,   sigma + Phi(sigma) in K*,   <lam, sigma + Phi(sigma)> = 0,

``K`` the product of the Coulomb cones ``|lam_t| <= mu lam_n``, ``K*`` its dual
(``mu |s_t| <= s_n``) and ``Phi`` De Saxce's correction (``mu |sigma_t|`` on the normal
component). Per contact the solution is one of: separating (``lam = 0``, ``sigma_n >= 0``),
sticking (``sigma = 0``, ``lam`` inside the cone) or sliding (``lam`` on the cone's boundary,
``sigma_n = 0``, ``lam_t = -mu lam_n sigma_t / |sigma_t|``: maximal dissipation).

Conventions: each contact's three rows are ``[t1, t2, n]``, **the normal last**, as
Pinocchio's ``CoulombFrictionCone`` (z). A jaxdyn 3-D contact in ``"local_world_aligned"``
coordinates has world-axis rows ``[x, y, z]``, so on a floor with normal +z its rows are
already in this order; in ``"local"`` coordinates the normal is the target frame's z axis.
``lam`` is an impulse when ``g`` is a velocity (``coulomb_forward_dynamics``: Pinocchio's
time-stepping, ``g = Jc (qd + dt a0)``), a force when ``g`` is an acceleration.

* ``pgs(G, g, mu, iterations, ...)``: Pinocchio's PGS sweep, contact by contact: the normal
  impulse by its diagonal entry, clamped at 0, then the tangential one by the smaller
  tangential diagonal entry, projected on the disc ``mu lam_n``; ``over_relaxation``.
* ``admm(G, g, mu, iterations, rho, ...)``: Pinocchio's ADMM: ``y = P_K(x - z / (tau rho))``,
  ``(G + tau_prox mu_prox + tau rho) x = -(g + Phi(z) - tau rho y - tau_prox mu_prox x - z)``,
  ``z -= tau rho (x - y)``; ``rho`` from the spectral rule (``sqrt(L m) (L / m)^0.2``, ``L``
  the largest eigenvalue of ``G + mu_prox``, ``m = min(R) + mu_prox``: a Lanczos
  decomposition and a bisection of its tridiagonal matrix, as Pinocchio) unless given, and
  updated by Pinocchio's rules (``"osqp"``, its default; ``"spectral"``, ``"linear"``,
  ``"constant"``). The impulses returned are ``y`` (in K), as ``retrieveConstraintImpulses``.

``G`` is taken symmetric (its symmetric part is used, as Pinocchio's PGS does).

Both run a fixed number of iterations (``lax.fori_loop``: one program for every state, under
``jit`` and ``vmap``) with Pinocchio's stopping tests (``absolute_tol``, ``relative_tol``,
its defaults 1e-6): once they pass, the iterates stop changing, so the result is the
iterate Pinocchio's loop returns when it breaks there. Pinocchio's PGS with
``max_iterations = k`` runs ``k + 1`` sweeps (``iterations = k + 1`` here); its ADMM runs
``k + 1`` iterations of which the first two are the same (its Anderson bookkeeping keeps the
initial iterate through both), so ``iterations = k`` matches it step for step. Check
``ncp_residual``: a solve that has not converged is returned as it is (PGS does not converge
on every problem; ADMM does).
Their derivatives (``jax.jvp``, ``jax.grad``) are the implicit
function's at the solution returned, whatever solver found it (``contact_states``): each
contact's active conditions (``dlam = 0``; ``dsigma = 0``; ``dsigma_n = 0``,
``d(lam_t + mu lam_n u) = 0`` with ``u = sigma_t / |sigma_t|``) linearised in ``(G, g, mu)``
and one linear solve (LU with partial pivoting, plain JAX; proximal, so a singular ``G``
gives finite tangents), linear in the tangents so reverse mode transposes it. They hold
where the contact states do not change (away from transitions); at zero normal force or zero
slip they are finite (a one-sided choice), never NaN. A singular ``G`` (several points on one
rigid body, no compliance) leaves the impulses and their tangents not unique: the tangents
are then finite but approximate (docs/contacts.md); a small compliance makes them exact.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from .. import compute, linalg
from ..checks import check_state
from ..dynamics import bias_forces, mass_matrix
from ..model import Model
from .rigid import Contacts, _factor, _masked, _stacked

__all__ = ["pgs", "admm", "ncp_residual", "contact_states", "project_cone",
           "desaxce_correction", "coulomb_problem", "coulomb_forward_dynamics"]

SOLVERS = ("admm", "pgs")
RHO_UPDATES = ("osqp", "spectral", "linear", "constant")
SEPARATING, STICKING, SLIDING = 0, 1, 2

#: Default iteration counts (``coulomb_forward_dynamics``, ``pgs``, ``admm``).
ITERATIONS = {"pgs": 1000, "admm": 1000}

#: Relative thresholds of ``contact_states`` by dtype: a normal impulse below ``tol`` of the
#: largest is zero (separating), a slip below ``tol`` of the velocities' scale is zero.
STATE_TOL = {np.dtype(np.float32): 1e-3, np.dtype(np.float64): 1e-7}

#: The proximal iterations of the tangent solve (as ``rigid.PROXIMAL``): relative
#: regularisation of the contact rows and iteration count.
TANGENT_PROXIMAL = {np.dtype(np.float32): (1e-5, 6), np.dtype(np.float64): (1e-10, 3)}


def _eps(dtype):
    """Eigen's ``dummy_precision`` (PGS's guard on the diagonal entries)."""
    return 1e-12 if np.dtype(dtype) == np.dtype(np.float64) else 1e-5


# --------------------------------------------------------------------------------------------
# Cones


def _norm(x):
    """``|x|`` over the last axis with a finite derivative (zero) at 0 (double where)."""
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def project_cone(x, mu):
    """Euclidean projection of ``x`` (nc, 3) (rows ``[t1, t2, n]``) on the Coulomb cones
    ``|x_t| <= mu x_n`` (mu (nc,)): Pinocchio's ``CoulombFrictionCone.project``."""
    t, z = x[:, :2], x[:, 2]
    t_norm = _norm(t)
    to_apex = mu * t_norm <= -z
    inside = t_norm <= mu * z
    # on the boundary: the component along the cone's generator (mu t / |t|, 1) / sqrt(1 + mu^2)
    safe = jnp.where(to_apex | inside, 1.0, t_norm)
    generator = jnp.concatenate([(mu / safe)[:, None] * t, jnp.ones_like(z)[:, None]], axis=1)
    generator = generator / jnp.sqrt(1.0 + mu * mu)[:, None]
    boundary = jnp.sum(x * generator, axis=1)[:, None] * generator
    return jnp.where(to_apex[:, None], 0.0, jnp.where(inside[:, None], x, boundary))


def _project_dual(x, mu):
    """Projection on the dual cones ``mu |x_t| <= x_n`` (Pinocchio's
    ``DualCoulombFrictionCone.project``)."""
    t, z = x[:, :2], x[:, 2]
    t_norm = _norm(t)
    to_apex = t_norm <= -mu * z
    inside = mu * t_norm <= z
    direction = jnp.concatenate([t, (mu * t_norm)[:, None]], axis=1)
    d_norm = _norm(direction)
    direction = direction / jnp.where(to_apex | inside | (d_norm == 0), 1.0, d_norm)[:, None]
    boundary = jnp.sum(x * direction, axis=1)[:, None] * direction
    return jnp.where(to_apex[:, None], 0.0, jnp.where(inside[:, None], x, boundary))


def desaxce_correction(sigma, mu):
    """De Saxce's correction ``Phi(sigma)`` (m,): ``mu |sigma_t|`` on each normal row, zero on
    the tangential ones (Pinocchio's ``computeNormalCorrection``); sigma (m,), mu (nc,)."""
    s = sigma.reshape(-1, 3)
    zero = jnp.zeros_like(s[:, 0])
    return jnp.stack([zero, zero, mu * _norm(s[:, :2])], axis=1).reshape(-1)


def ncp_residual(G, g, mu, lam):
    """How far ``lam`` is from solving the NCP (module notes), as Pinocchio measures it:
    the largest over the contacts of the distance of ``lam`` from K, the distance of
    ``sigma + Phi(sigma)`` from K* (``sigma = G lam + g``) and ``|<lam, sigma + Phi(sigma)>|``
    (per contact). A scalar; 0 at a solution."""
    G, g, mu, _ = _check_problem(G, g, mu, "ncp_residual")
    lam = jnp.asarray(lam, G.dtype)
    s_hat = G @ lam + g
    s_hat = (s_hat + desaxce_correction(s_hat, mu)).reshape(-1, 3)
    L = lam.reshape(-1, 3)
    primal = _norm(L - project_cone(L, mu))
    dual = _norm(s_hat - _project_dual(s_hat, mu))
    complementarity = jnp.abs(jnp.sum(L * s_hat, axis=1))
    return jnp.max(jnp.stack([primal, dual, complementarity]))


def _check_problem(G, g, mu, name):
    """``(G, g, mu (nc,), nc)`` checked: G (m, m), g (m,), m a multiple of 3, mu a scalar or
    (nc,) and not negative (checked where it is a concrete value; a traced negative ``mu``
    gives NaN impulses)."""
    G, g = jnp.asarray(G), jnp.asarray(g)
    dtype = jnp.result_type(G, g, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"{name}: G and g must be real floating-point arrays, got {dtype}")
    G, g = G.astype(dtype), g.astype(dtype)
    if G.ndim != 2 or G.shape[0] != G.shape[1]:
        raise ValueError(f"{name}: G must be a square (m, m) matrix, got shape {G.shape}"
                         + (" (it looks batched: use jax.vmap)" if G.ndim == 3 else ""))
    m = G.shape[0]
    if m == 0 or m % 3:
        raise ValueError(f"{name}: G has {m} rows; 3-D point contacts need 3 rows each "
                         "(a multiple of 3, each contact's normal last)")
    if g.shape != (m,):
        raise ValueError(f"{name}: g must have shape ({m},) to match G, got {g.shape}")
    nc = m // 3
    mu = jnp.asarray(mu)
    if mu.shape not in ((), (nc,)):
        raise ValueError(f"{name}: mu must be a scalar or have shape ({nc},) (one per contact), "
                         f"got {mu.shape}")
    if not isinstance(mu, jax.core.Tracer) and bool(np.any(np.asarray(mu) < 0)):
        raise ValueError(f"{name}: friction coefficients must be >= 0, got mu = "
                         f"{np.asarray(mu).tolist()}")
    return G, g, jnp.broadcast_to(mu.astype(dtype), (nc,)), nc


def _with_compliance(G, compliance):
    R = jnp.broadcast_to(jnp.asarray(compliance, G.dtype), (G.shape[0],))
    return G + jnp.diag(R), R


# --------------------------------------------------------------------------------------------
# PGS


def _pgs_iterations(G, g, mu, lam0, omega, iterations, abs_tol=0.0, rel_tol=0.0):
    """``iterations`` sweeps of Pinocchio's PGS (``PGSConstraintProjectionStepOnSet`` of
    ``CoulombFrictionCone``) from ``lam0``, frozen once its stopping test passes (``abs_tol``:
    every contact's dual feasibility and complementarity at its own step; ``rel_tol``: the
    sweep's change against the impulses' size); differentiable JAX code (module notes)."""
    m = G.shape[0]
    nc = m // 3
    eps = _eps(G.dtype)

    def contact(k, carry):
        x, worst = carry
        i = 3 * k
        mu_k = jax.lax.dynamic_index_in_dim(mu, k, keepdims=False)
        Gk = jax.lax.dynamic_slice(G, (i, 0), (3, m))
        B = jax.lax.dynamic_slice(G, (i, i), (3, 3))
        xk = jax.lax.dynamic_slice(x, (i,), (3,))
        v = Gk @ x + jax.lax.dynamic_slice(g, (i,), (3,))
        # normal: one Jacobi step on its row, clamped at 0, and the velocity it changes
        fz = jnp.maximum(0.0, xk[2] - (omega / jnp.maximum(eps, B[2, 2])) * v[2])
        v = v + B[:, 2] * (fz - xk[2])
        # tangents: one step with the smaller tangential diagonal entry, on the disc mu fz
        d = jnp.maximum(eps, jnp.minimum(B[0, 0], B[1, 1]))
        ft = xk[:2] - (omega / d) * v[:2]
        n = _norm(ft)
        radius = mu_k * fz
        out = n > radius
        new_ft = ft * (radius / jnp.where(out, n, 1.0))
        v = v + B[:, :2] @ (jnp.where(out, new_ft, ft) - xk[:2])
        xk = jnp.concatenate([jnp.where(out, new_ft, ft), fz[None]])
        # this contact's feasibility (computeFeasibility): De Saxce-corrected velocity
        v_hat = v + desaxce_correction(v, mu_k[None])
        dual = _norm(_project_dual(v_hat[None], mu_k[None])[0] - v_hat)
        worst = jnp.maximum(worst, jnp.stack([dual, jnp.abs(xk @ v_hat)]))
        return jax.lax.dynamic_update_slice(x, xk, (i,)), worst

    def sweep(_, carry):
        x, done, x_prev_norm = carry
        new, (dual, complementarity) = jax.lax.fori_loop(
            0, nc, contact, (x, jnp.zeros(2, G.dtype)))
        new_norm = jnp.max(jnp.abs(new))
        converged = ((dual <= abs_tol) & (complementarity <= abs_tol)) | (
            jnp.max(jnp.abs(new - x)) <= rel_tol * jnp.maximum(new_norm, x_prev_norm))
        return (jnp.where(done, x, new), done | converged,
                jnp.where(done, x_prev_norm, new_norm))

    carry = (lam0, jnp.zeros((), bool), jnp.max(jnp.abs(lam0)))
    return jax.lax.fori_loop(0, iterations, sweep, carry)[0]


# --------------------------------------------------------------------------------------------
# ADMM


def _largest_eigenvalue(A):
    """The largest eigenvalue of a symmetric A (n, n), as Pinocchio's ADMM estimates it
    (``computeDelassusLargestEigenvalue``): a full Lanczos decomposition from the first unit
    vector with re-orthogonalisation (a new direction where it breaks down), then bisection on
    the tridiagonal matrix's Sturm counts. Plain JAX (no LAPACK: docs/notes/contacts.md)."""
    n = A.shape[0]
    dtype = A.dtype
    prec = 10 * jnp.finfo(dtype).eps
    eye = jnp.eye(n, dtype=dtype)

    def step(k, carry):
        Q, alphas, betas = carry
        q = Q[:, k]
        Aq = A @ q
        a = q @ Aq
        q_prev = jnp.where(k > 0, Q[:, jnp.maximum(k - 1, 0)], 0.0)
        b_prev = jnp.where(k > 0, betas[jnp.maximum(k - 1, 0)], 0.0)
        r = Aq - a * q - b_prev * q_prev
        for _ in range(2):  # Gram-Schmidt against the basis so far (columns > k are zero)
            r = r - Q @ (Q.T @ r)
        b = _norm(r)
        # breakdown (an invariant subspace): continue with the unit vector least in the basis
        rest = eye - Q @ Q.T
        j = jnp.argmax(jnp.sum(rest * rest, axis=0))
        fresh = rest[:, j] - Q @ (Q.T @ rest[:, j])
        broke = b <= prec
        r = jnp.where(broke, fresh, r)
        r = r / jnp.maximum(_norm(r), jnp.finfo(dtype).tiny)
        b = jnp.where(broke, 0.0, b)
        Q = jnp.where(k + 1 < n, Q.at[:, jnp.minimum(k + 1, n - 1)].set(r), Q)
        return Q, alphas.at[k].set(a), betas.at[k].set(jnp.where(k + 1 < n, b, 0.0))

    Q0 = jnp.zeros((n, n), dtype).at[0, 0].set(1.0)
    _, alphas, betas = jax.lax.fori_loop(
        0, n, step, (Q0, jnp.zeros(n, dtype), jnp.zeros(n, dtype)))
    off = jnp.abs(betas[:-1])
    radius = jnp.concatenate([off, jnp.zeros(1, dtype)]) + jnp.concatenate(
        [jnp.zeros(1, dtype), off])
    lo, hi = jnp.min(alphas - radius), jnp.max(alphas + radius)
    tiny = jnp.finfo(dtype).tiny

    def below(x):  # eigenvalues of the tridiagonal matrix below x (Sturm sequence)
        def row(j, carry):
            qv, count = carry
            dq = jnp.where(j > 0, betas[jnp.maximum(j - 1, 0)] ** 2 / qv, 0.0)
            qv = alphas[j] - x - dq
            qv = jnp.where(qv == 0, -tiny, qv)
            return qv, count + (qv < 0)
        return jax.lax.fori_loop(0, n, row, (jnp.ones((), dtype), 0))[1]

    def bisect(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        all_below = below(mid) >= n
        return jnp.where(all_below, lo, mid), jnp.where(all_below, mid, hi)

    iterations = 64 if np.dtype(dtype) == np.dtype(np.float64) else 32
    lo, hi = jax.lax.fori_loop(0, iterations, bisect, (lo, hi))
    return 0.5 * (lo + hi)


def _rho_update(rule, settings, primal, dual, rho, increment):
    """Pinocchio's ``ADMM*UpdateRule::eval``: the new rho before clamping."""
    ratio = settings["ratio_primal_dual"]
    grow, shrink = primal > ratio * dual, dual > ratio * primal
    if rule == "osqp":
        return jnp.where(grow | shrink, rho * jnp.sqrt(primal / (dual + 1e-8)), rho)
    if rule in ("spectral", "linear"):
        return jnp.where(grow, rho * increment, jnp.where(shrink, rho / increment, rho))
    return rho


def _admm_iterations(G, g, mu, lam0, settings, R, rule, proximal, iterations, abs_tol=0.0,
                     rel_tol=0.0):
    """``iterations`` ADMM iterations of Pinocchio's ``ADMMConstraintSolverTpl::solveImpl``
    (NCP, no Anderson acceleration, no momentum) from the impulse guess ``lam0``, frozen once
    its stopping tests pass (``abs_tol``: complementarity and the feasibilities; ``rel_tol``:
    the relative feasibility terms and the iterates' relative change; its initial test: the
    guess's dual feasibility); returns ``y``. ``G`` includes the compliance ``R``; rho is not
    differentiated.

    Pinocchio's loop computes its first iteration twice (its Anderson bookkeeping keeps the
    initial iterate through iterations 0 and 1; rho may change from the second on), so its
    ``max_iterations = k`` is ``k`` distinct iterations, rho updated after each: here
    ``iterations = k``."""
    m = G.shape[0]
    s = jax.lax.stop_gradient
    mu_prox = s(settings["mu_prox"])
    tau, tau_prox = settings["tau"], settings["tau_prox"]
    rho_min, rho_max = settings["rho_min"], settings["rho_max"]
    eye = jnp.eye(m, dtype=G.dtype)
    smallest = jnp.min(R) + mu_prox
    needs_L = settings["rho"] is None or rule == "spectral"
    L = s(_largest_eigenvalue(G + mu_prox * eye)) if needs_L else None
    if settings["rho"] is None:
        rho = jnp.sqrt(L * smallest) * (L / smallest) ** settings["spectral_rho_power"]
    else:
        rho = jnp.asarray(settings["rho"], G.dtype)
    rho = s(jnp.clip(rho, rho_min, rho_max))
    if rule == "spectral":
        increment = (L / smallest) ** settings["spectral_rho_power_factor"]
    elif rule == "linear":
        increment = jnp.asarray(settings["linear_factor"], G.dtype)
    else:
        increment = None
    if proximal == "automatic":
        mu_prox = rho
    factor = lambda rho, mu_prox: linalg.cholesky(G + (tau_prox * mu_prox + tau * rho) * eye)
    inf = lambda v: jnp.max(jnp.abs(v))
    cones = lambda v: v.reshape(-1, 3)
    complementarity = lambda z, y: jnp.max(jnp.abs(jnp.sum(cones(z) * cones(y), axis=1)))
    # the impulse guess: x = lam0, y = P_K(x), z = G y + g + Phi (zero guess: z = g + Phi(g))
    x = lam0
    y = project_cone(cones(x), mu).reshape(-1)
    z = G @ y + g
    z = z + desaxce_correction(z, mu)
    # Pinocchio's test before iterating: the guess is already a solution
    dual0 = inf(_project_dual(cones(z), mu).reshape(-1) - z)
    done = (dual0 <= abs_tol) & (complementarity(z, y) <= abs_tol)
    g_norm = inf(g)

    def body(_, carry):
        x_prev, y_prev, z_prev, rho, mu_prox, Lc, done, norms = carry
        y = project_cone(cones(x_prev - z_prev / (tau * rho)), mu).reshape(-1)
        rhs = -(g + desaxce_correction(z_prev, mu) - (rho * tau) * y
                - (mu_prox * tau_prox) * x_prev - z_prev)
        x = linalg.cho_solve(Lc, rhs)
        z = z_prev - (tau * rho) * (x - y)
        primal = inf(x - y)
        dual = jnp.maximum(mu_prox * tau_prox, rho * tau) * inf(x - x_prev)
        new_norms = jnp.stack([inf(x), inf(y), inf(z)])
        top = jnp.maximum(new_norms, norms)
        converged = ((complementarity(z, y) <= abs_tol)
                     & (dual <= abs_tol + rel_tol * jnp.maximum(g_norm, new_norms[2]))
                     & (primal <= abs_tol + rel_tol * jnp.maximum(new_norms[0], new_norms[1]))
                     ) | jnp.all(jnp.stack([inf(x - x_prev), inf(y - y_prev), inf(z - z_prev)])
                                 <= rel_tol * top)
        new = _rho_update(rule, settings, primal, dual, rho, increment)
        new = s(jnp.clip(new, rho_min, rho_max))
        changed = ~(done | converged) & (new != rho)
        rho = jnp.where(changed, new, rho)
        if proximal == "automatic":
            mu_prox = rho
        Lc = jax.lax.cond(changed, lambda: factor(rho, mu_prox), lambda: Lc)
        keep = lambda old, new: jnp.where(done, old, new)
        return (keep(x_prev, x), keep(y_prev, y), keep(z_prev, z), rho, mu_prox, Lc,
                done | converged, keep(norms, new_norms))

    norms = jnp.stack([inf(x), inf(y), inf(z)])
    carry = (x, y, z, rho, mu_prox, factor(rho, mu_prox), done, norms)
    return jax.lax.fori_loop(0, iterations, body, carry)[1]


# --------------------------------------------------------------------------------------------
# The solution and its implicit derivatives


def _iterate(G, g, mu, params, method):
    name, iterations, rule, proximal = method
    tols = params["absolute_tol"], params["relative_tol"]
    if name == "pgs":
        return _pgs_iterations(G, g, mu, params["lam0"], params["over_relaxation"], iterations,
                               *tols)
    return _admm_iterations(G, g, mu, params["lam0"], params, params["R"], rule, proximal,
                            iterations, *tols)


@functools.partial(jax.custom_jvp, nondiff_argnums=(4,))
def _solution(G, g, mu, params, method):
    return _iterate(G, g, mu, params, method)


@_solution.defjvp
def _solution_jvp(method, primals, tangents):
    G, g, mu, params = primals
    dG, dg, dmu, _ = tangents
    lam = _iterate(G, g, mu, params, method)
    return lam, _implicit_tangent(G, g, mu, lam, dG, dg, dmu)


def contact_states(G, g, mu, lam, tol=None):
    """(nc,) int: each contact's state at ``lam``: ``SEPARATING`` (0: normal impulse zero),
    ``STICKING`` (1) or ``SLIDING`` (2: on the cone's boundary with a nonzero slip
    ``|sigma_t|``). ``tol``: relative thresholds (default ``STATE_TOL`` by dtype) against the
    largest impulse and the largest of ``|g|`` and ``|sigma|``."""
    G, g, mu, _ = _check_problem(G, g, mu, "contact_states")
    return _states(G, g, mu, jnp.asarray(lam, G.dtype), tol)[0]


def _states(G, g, mu, lam, tol=None):
    """``(states (nc,), sigma (nc, 3), lam (nc, 3))``."""
    tol = STATE_TOL.get(np.dtype(G.dtype), 1e-7) if tol is None else tol
    tiny = jnp.finfo(G.dtype).tiny
    sigma = (G @ lam + g).reshape(-1, 3)
    L = lam.reshape(-1, 3)
    lam_scale = jnp.maximum(jnp.max(jnp.abs(lam)), tiny)
    vel_scale = jnp.maximum(jnp.maximum(jnp.max(jnp.abs(g)), jnp.max(jnp.abs(sigma))), tiny)
    separating = L[:, 2] <= tol * lam_scale
    on_boundary = _norm(L[:, :2]) >= (1.0 - np.sqrt(tol)) * mu * L[:, 2]
    sliding = ~separating & on_boundary & (_norm(sigma[:, :2]) > tol * vel_scale)
    states = jnp.where(separating, SEPARATING, jnp.where(sliding, SLIDING, STICKING))
    return states, sigma, L


def _tangent_blocks(G, g, mu, lam):
    """Per contact (nc, 3, 3) ``S`` and ``T``, and the sliding mask: the active conditions'
    tangents read ``S_k dsigma_k + T_k dlam_k + b_k = 0`` with ``dsigma = dG lam + G dlam + dg``
    (separating: ``T = 1``; sticking: ``S = 1``; sliding: rows ``u . dlam_t + mu dlam_n +
    dmu lam_n``, ``(w . dlam_t + c w . dsigma_t) / (1 + c)`` (``w`` perpendicular to ``u``,
    ``c = mu lam_n / |sigma_t|``) and ``dsigma_n``)."""
    states, sigma, L = _states(G, g, mu, lam)
    slip = _norm(sigma[:, :2])
    sliding = states == SLIDING
    safe = jnp.where(sliding, slip, 1.0)
    u = sigma[:, :2] / safe[:, None]
    w = jnp.stack([-u[:, 1], u[:, 0]], axis=1)
    c = jnp.where(sliding, mu * L[:, 2] / safe, 0.0)
    k = 1.0 / (1.0 + c)
    zero = jnp.zeros_like(c)
    one = jnp.ones_like(c)
    S_slide = jnp.stack([jnp.stack([zero, zero, zero], 1),
                         jnp.stack([c * k * w[:, 0], c * k * w[:, 1], zero], 1),
                         jnp.stack([zero, zero, one], 1)], 1)
    T_slide = jnp.stack([jnp.stack([u[:, 0], u[:, 1], mu], 1),
                         jnp.stack([k * w[:, 0], k * w[:, 1], zero], 1),
                         jnp.stack([zero, zero, zero], 1)], 1)
    eye = jnp.broadcast_to(jnp.eye(3, dtype=G.dtype), S_slide.shape)
    pick = lambda a, b, cond: jnp.where(cond[:, None, None], a, b)
    S = pick(S_slide, pick(jnp.zeros_like(eye), eye, states == SEPARATING), sliding)
    T = pick(T_slide, pick(eye, jnp.zeros_like(eye), states == SEPARATING), sliding)
    return S, T, sliding, L[:, 2]


def _block_diagonal(B):
    """(nc, 3, 3) blocks -> the (3 nc, 3 nc) block-diagonal matrix."""
    nc = B.shape[0]
    eye = jnp.eye(nc, dtype=B.dtype)
    return (eye[:, None, :, None] * B[:, :, None, :]).reshape(3 * nc, 3 * nc)


def _lu(A):
    """``(LU, perm)`` with ``A[perm] = L U`` (L unit lower, stored below the diagonal): LU
    with partial pivoting, one column per loop step (plain JAX)."""
    n = A.shape[0]
    idx = jnp.arange(n)

    def column(k, carry):
        LU, perm = carry
        p = jnp.argmax(jnp.where(idx >= k, jnp.abs(LU[:, k]), -1.0))
        rk, rp = LU[k], LU[p]
        LU = LU.at[k].set(rp).at[p].set(rk)
        pk, pp = perm[k], perm[p]
        perm = perm.at[k].set(pp).at[p].set(pk)
        pivot = LU[k, k]
        below = idx > k
        l = jnp.where(below, LU[:, k] / jnp.where(pivot == 0, 1.0, pivot), 0.0)
        LU = LU - l[:, None] * jnp.where(idx[None, :] > k, LU[k][None, :], 0.0)
        return LU.at[:, k].set(jnp.where(below, l, LU[:, k])), perm

    return jax.lax.fori_loop(0, n, column, (A, idx))


def _lu_solve(LU, perm, b, transpose=False):
    """``A^-1 b`` (or ``A^-T b``) from ``_lu``."""
    n = LU.shape[0]
    idx = jnp.arange(n)
    U = jnp.triu(LU)
    Lo = jnp.tril(LU, -1) + jnp.eye(n, dtype=LU.dtype)

    def lower(M, rhs, unit):  # M x = rhs, M lower triangular
        def row(k, x):
            s = rhs[k] - jnp.sum(jnp.where(idx < k, M[k] * x, 0.0))
            return x.at[k].set(s if unit else s / M[k, k])
        return jax.lax.fori_loop(0, n, row, jnp.zeros_like(rhs))

    def upper(M, rhs, unit):  # M x = rhs, M upper triangular
        def row(i, x):
            k = n - 1 - i
            s = rhs[k] - jnp.sum(jnp.where(idx > k, M[k] * x, 0.0))
            return x.at[k].set(s if unit else s / M[k, k])
        return jax.lax.fori_loop(0, n, row, jnp.zeros_like(rhs))

    if not transpose:
        return upper(U, lower(Lo, b[perm], True), False)
    z = upper(Lo.T, lower(U.T, b, False), True)
    return jnp.zeros_like(z).at[perm].set(z)


def _implicit_tangent(G, g, mu, lam, dG, dg, dmu):
    """``dlam``: the active conditions' tangents (``_tangent_blocks``) solved for ``dlam``,
    ``(S G + T) dlam = -S (dG lam + dg) - b_mu``: proximal iterations ``(A + eps S) x' = rhs +
    eps S x`` (one LU of ``A + eps S``: finite where A is singular, A^-1 rhs otherwise) in a
    ``custom_linear_solve``, so it is linear in the tangents and reverse mode transposes it."""
    S, T, sliding, lam_n = _tangent_blocks(G, g, mu, lam)
    S, T = _block_diagonal(S), _block_diagonal(T)
    A = S @ G + T
    rel, iterations = TANGENT_PROXIMAL.get(np.dtype(G.dtype), (1e-10, 3))
    eps = rel * jnp.maximum(jnp.trace(G) / G.shape[0], jnp.finfo(G.dtype).tiny)
    LU, perm = _lu(A + eps * S)
    zero = jnp.zeros_like(lam_n)
    b_mu = jnp.stack([jnp.where(sliding, dmu * lam_n, 0.0), zero, zero], axis=1).reshape(-1)
    rhs = -(S @ (dG @ lam + dg)) - b_mu

    def solve(_, b):
        x = _lu_solve(LU, perm, b)
        for _ in range(iterations - 1):
            x = _lu_solve(LU, perm, b + eps * (S @ x))
        return x

    def transpose_solve(_, b):
        x = _lu_solve(LU, perm, b, transpose=True)
        for _ in range(iterations - 1):
            x = _lu_solve(LU, perm, b + eps * (S.T @ x), transpose=True)
        return x

    return jax.lax.custom_linear_solve(lambda x: A @ x, rhs, solve, transpose_solve)


def _finish(lam, mu, nc):
    """NaN impulses for contacts with a (traced) negative friction coefficient."""
    return jnp.where(jnp.repeat(mu < 0, 3, total_repeat_length=3 * nc), jnp.nan, lam)


def _guess(lam0, m, dtype, name):
    if lam0 is None:
        return jnp.zeros(m, dtype)
    lam0 = jnp.asarray(lam0, dtype)
    if lam0.shape != (m,):
        raise ValueError(f"{name}: lam0 must have shape ({m},), got {lam0.shape}")
    return lam0


def pgs(G, g, mu, iterations: int = ITERATIONS["pgs"], over_relaxation=1.0,
        absolute_tol=1e-6, relative_tol=1e-6, compliance=0.0, lam0=None):
    """The NCP's impulses (m,) by projected Gauss-Seidel, Pinocchio's ``PGSConstraintSolver``
    with ``CoulombFrictionCone`` sets (module notes): ``iterations`` sweeps, the impulses
    kept from the sweep where Pinocchio's stopping test passes.

    Args:
        G: (m, m) the Delassus matrix (symmetric; its symmetric part is used), ``m = 3 nc``,
            each contact's rows ``[t1, t2, n]``.
        g: (m,) the contact velocities (or accelerations) without contact forces.
        mu: friction coefficients, a scalar or (nc,), >= 0.
        iterations: sweeps (static; Pinocchio's ``max_iterations + 1``).
        over_relaxation: Pinocchio's ``over_relaxation`` (in ]0, 2[).
        absolute_tol, relative_tol: Pinocchio's ``absolute_feasibility_tol`` (also its
            ``absolute_complementarity_tol``) and ``relative_feasibility_tol``; 0: every
            sweep runs.
        compliance: ``R``, a scalar or (m,), added to G's diagonal.
        lam0: (m,) a warm start (Pinocchio's impulse guess); default zero.
    Returns:
        lam (m,). Derivatives in ``G``, ``g``, ``mu``, ``compliance``: the implicit function's
        (module notes), not the sweeps'.
    Raises:
        ValueError: bad shapes, negative ``mu``, ``iterations`` not a positive int.
    """
    G, g, mu, nc = _check_problem(G, g, mu, "pgs")
    lam0 = _guess(lam0, G.shape[0], G.dtype, "pgs")
    settings = {"over_relaxation": over_relaxation, "absolute_tol": absolute_tol,
                "relative_tol": relative_tol}
    method = ("pgs", _iterations(iterations, "pgs"), None, None)
    return _solve(G, g, mu, method, settings, compliance, lam0)


def admm(G, g, mu, iterations: int = ITERATIONS["admm"], rho=None, mu_prox=1e-6, tau=0.5,
         tau_prox=1.0, rho_update="osqp", ratio_primal_dual=10.0, rho_min=1e-6, rho_max=1e6,
         spectral_rho_power=0.2, spectral_rho_power_factor=0.05, linear_factor=2.0,
         proximal_rule="manual", absolute_tol=1e-6, relative_tol=1e-6, compliance=0.0,
         lam0=None):
    """The NCP's impulses (m,) by ADMM, Pinocchio's ``ADMMConstraintSolver`` with
    ``CoulombFrictionCone`` sets and ``solve_ncp`` (module notes), its defaults
    (``ADMMSolverSettings()``) but for the iteration count: ``iterations`` iterations, the
    iterates kept from the one where Pinocchio's stopping tests pass.

    Args:
        G, g, mu, absolute_tol, relative_tol, compliance, lam0: as ``pgs`` (``compliance`` is
            Pinocchio's ``updateCompliance``: it enters the spectral rule's ``m``).
        iterations: ADMM iterations (static; Pinocchio's ``max_iterations``: its loop
            computes the first one twice, module notes).
        rho: the initial penalty (``rho_init``); None: the spectral rule,
            ``sqrt(L m) (L / m)^spectral_rho_power``.
        mu_prox, tau, tau_prox: the proximal parameter and the two scalings.
        rho_update: ``"osqp"`` (Pinocchio's default: ``rho *= sqrt(primal / (dual + 1e-8))``
            when one residual exceeds ``ratio_primal_dual`` times the other), ``"spectral"``
            (by ``(L / m)^spectral_rho_power_factor``), ``"linear"`` (by ``linear_factor``)
            or ``"constant"`` (static). rho stays in ``[rho_min, rho_max]``.
        proximal_rule: ``"manual"`` (``mu_prox`` fixed) or ``"automatic"`` (``mu_prox = rho``).
    Returns:
        lam (m,) (Pinocchio's ``y``, in the cones). Derivatives as ``pgs``.
    Raises:
        ValueError: bad shapes, negative ``mu``, ``iterations`` not a positive int, an unknown
            ``rho_update`` or ``proximal_rule``.
    """
    G, g, mu, nc = _check_problem(G, g, mu, "admm")
    if rho_update not in RHO_UPDATES:
        raise ValueError(f"admm: rho_update {rho_update!r} is not one of {RHO_UPDATES}")
    if proximal_rule not in ("manual", "automatic"):
        raise ValueError(f"admm: proximal_rule {proximal_rule!r} is not 'manual' or 'automatic'")
    lam0 = _guess(lam0, G.shape[0], G.dtype, "admm")
    settings = {"rho": rho, "mu_prox": mu_prox, "tau": tau, "tau_prox": tau_prox,
                "ratio_primal_dual": ratio_primal_dual, "rho_min": rho_min, "rho_max": rho_max,
                "spectral_rho_power": spectral_rho_power,
                "spectral_rho_power_factor": spectral_rho_power_factor,
                "linear_factor": linear_factor, "absolute_tol": absolute_tol,
                "relative_tol": relative_tol}
    method = ("admm", _iterations(iterations, "admm"), rho_update, proximal_rule)
    return _solve(G, g, mu, method, settings, compliance, lam0)


@functools.partial(jax.jit, static_argnames=("method",))
def _solve(G, g, mu, method, settings, compliance, lam0):
    G, R = _with_compliance(0.5 * (G + G.T), compliance)
    params = {k: None if v is None else jnp.asarray(v, G.dtype) for k, v in settings.items()}
    params.update(lam0=jax.lax.stop_gradient(lam0), R=jax.lax.stop_gradient(R))
    return _finish(_solution(G, g, mu, params, method), mu, G.shape[0] // 3)


def _iterations(iterations, name):
    if not isinstance(iterations, (int, np.integer)) or isinstance(iterations, bool) \
            or iterations < 1:
        raise ValueError(f"{name}: iterations must be a positive int (static), got "
                         f"{iterations!r}")
    return int(iterations)


# --------------------------------------------------------------------------------------------
# From jaxdyn's rigid contacts


def _points_only(contacts: Contacts, name):
    if not isinstance(contacts, Contacts):
        raise TypeError(f"{name}: contacts must be a jaxdyn.contacts.Contacts set, got "
                        f"{type(contacts).__name__}")
    for t, d, o in zip(contacts.targets, contacts.types, contacts.others):
        if d != 3:
            raise ValueError(f"{name}: contact {t!r} is {d}-D; Coulomb friction takes 3-D point "
                             "contacts only (a sole: 3-D points at its corners, offsets=...)")
        if o is not None:
            raise ValueError(f"{name}: contact {t!r} is held against {o!r}; Coulomb contacts "
                             "are against the world")


def _check_dt(dt, name):
    if not isinstance(dt, jax.core.Tracer) and float(np.min(np.asarray(dt))) <= 0:
        raise ValueError(f"{name}: dt must be > 0, got {dt}")


def _problem(model, q, qd, tau, contacts, dt, compliance):
    """``(G, g, finish, rows)``: the velocity-level problem and ``lam -> qd_plus``."""
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    M = mass_matrix(model, q)
    F = _factor(model, M)
    v_free = qd + dt * F.solve(tau - bias_forces(model, q, qd))
    J, _ = _stacked(model, q, qd, contacts)
    J, rows, delassus = _masked(contacts, J, 0.0)
    Y = F.half(J.T)
    R = jnp.where(rows, jnp.broadcast_to(jnp.asarray(compliance, M.dtype), rows.shape), 0.0)
    G = delassus(Y.T @ Y) + jnp.diag(R)
    g = jnp.where(rows, J @ v_free, 0.0)
    return G, g, lambda lam: v_free + F.finish(Y @ lam), rows


@jax.jit
@compute.scoped
def _coulomb_problem(model, q, qd, tau, contacts, dt, compliance):
    return _problem(model, q, qd, tau, contacts, dt, compliance)[:2]


def coulomb_problem(model: Model, q, qd, tau, contacts: Contacts, dt, compliance=0.0):
    """``(G (m, m), g (m,))``: the velocity-level Coulomb problem of one time step
    (Pinocchio's time-stepping, as its solver tests build it): ``G = Jc M^-1 Jc^T + R`` by
    M's sparse factor (``jaxdyn.linalg.TreeFactor``, as the rigid contacts), ``g = Jc (qd +
    dt M^-1 (tau - h))`` the contacts' velocities after a free step. Inactive contacts:
    identity rows and columns, ``g = 0`` (so zero impulses).

    Args:
        contacts: 3-D point contacts against the world (``jaxdyn.contacts.contacts``; their
            Baumgarte gains are not used); rows in their coordinates, normal last (z).
        dt: the time step (> 0).
        compliance: R, a scalar or (m,), on the active rows' diagonal.
    """
    _points_only(contacts, "coulomb_problem")
    _check_dt(dt, "coulomb_problem")
    return _coulomb_problem(model, q, qd, tau, contacts, dt, compliance)


@functools.partial(jax.jit, static_argnames=("solver", "iterations"))
@compute.scoped
def _coulomb_forward_dynamics(model, q, qd, tau, contacts, mu, dt, solver, iterations,
                              compliance, rho, over_relaxation, absolute_tol, relative_tol):
    G, g, finish, _ = _problem(model, q, qd, tau, contacts, dt, 0.0)
    tols = {"absolute_tol": absolute_tol, "relative_tol": relative_tol}
    if solver == "pgs":
        lam = pgs(G, g, mu, iterations, over_relaxation, compliance=compliance, **tols)
    else:
        lam = admm(G, g, mu, iterations, rho, compliance=compliance, **tols)
    qd = jnp.asarray(qd, G.dtype)
    return (finish(lam) - qd) / dt, lam / dt


def coulomb_forward_dynamics(model: Model, q, qd, tau, contacts: Contacts, mu, dt,
                             solver="admm", iterations=None, compliance=0.0, rho=None,
                             over_relaxation=1.0, absolute_tol=1e-6, relative_tol=1e-6):
    """``(qdd (nv,), forces (m,))``: one time step of frictional rigid contact at the
    velocity level, as Pinocchio's solvers are given it (``g`` the contacts' free
    velocities, ``lam`` impulses): the NCP on ``coulomb_problem``'s ``G``, ``g`` solved by
    ``solver`` (``"admm"`` or ``"pgs"``), then ``qd_plus = qd + dt a0 + M^-1 Jc^T lam``;
    returned as the step's accelerations ``qdd = (qd_plus - qd) / dt`` (``qd + dt qdd`` is
    the semi-implicit Euler step's velocity) and the mean contact forces ``lam / dt``, each
    contact's ``[t1, t2, n]`` in its coordinates (on the robot).

    Args:
        contacts: 3-D point contacts against the world (module notes: the normal is the
            contact's z, the world's in ``"local_world_aligned"``; Baumgarte gains unused).
        mu: friction coefficients, a scalar or (nc,), >= 0.
        dt: the time step (> 0).
        solver, iterations: the solver and its iteration count (both static; default
            ``ITERATIONS[solver]``).
        compliance: R on the Delassus matrix's diagonal (a scalar or (m,)).
        rho: ADMM's initial penalty (None: the spectral rule); over_relaxation: PGS's.
        absolute_tol, relative_tol: the solver's stopping tolerances (Pinocchio's).
    Derivatives (state, tau, model, contacts, mu, dt, compliance): JAX's through the
    assembly and the solvers' implicit rule (module notes).
    Raises:
        ValueError: a contact that is not a 3-D point against the world, an unknown solver,
            ``mu < 0`` or ``dt <= 0`` (checked where concrete), bad shapes.
    """
    name = "coulomb_forward_dynamics"
    _points_only(contacts, name)
    if solver not in SOLVERS:
        raise ValueError(f"{name}: solver {solver!r} is not one of {SOLVERS}")
    _check_dt(dt, name)
    nc = len(contacts.targets)
    mu_arr = jnp.asarray(mu) if not isinstance(mu, jax.core.Tracer) else mu
    if mu_arr.shape not in ((), (nc,)):
        raise ValueError(f"{name}: mu must be a scalar or have shape ({nc},), got "
                         f"{mu_arr.shape}")
    if not isinstance(mu, jax.core.Tracer) and bool(np.any(np.asarray(mu) < 0)):
        raise ValueError(f"{name}: friction coefficients must be >= 0, got mu = "
                         f"{np.asarray(mu).tolist()}")
    iterations = _iterations(ITERATIONS[solver] if iterations is None else iterations, name)
    return _coulomb_forward_dynamics(model, q, qd, tau, contacts, mu, dt, solver, iterations,
                                     compliance, rho, over_relaxation, absolute_tol,
                                     relative_tol)
