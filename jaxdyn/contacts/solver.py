"""MuJoCo's constraint solve (``mj_fwdConstraint`` with ``mjSOL_NEWTON``): the accelerations
that minimise

    cost(a) = 1/2 (a - a_smooth)^T M (a - a_smooth) + s(J a - aref)

over MuJoCo's velocity coordinates (``jaxdyn.contacts.constraint``), where ``s`` is the sum of
the rows' convex penalties: quadratic ``1/2 D x^2`` for equalities, Huber for friction loss
(linear beyond ``|x| = R frictionloss``), one-sided for limits and pyramidal or frictionless
contacts (``x < 0`` only), and MuJoCo's elliptic-cone penalty (zero inside the dual cone,
quadratic beyond its apex, ``1/2 Dm (N - mu T)^2`` between) for elliptic contacts. The cost
is strictly convex, so its minimiser is unique: converged, this solve and MuJoCo's agree
whatever path either takes.

The method is MuJoCo's primal Newton (``mj_solPrimal``): the Hessian ``M + J^T D J`` (plus
the cones' blocks) of the rows in their quadratic state, a Cholesky factor and a search along
``-H^-1 grad``, with an exact line search (Newton steps on the slope, kept inside a bracket).
It stops when the scaled improvement, gradient or Newton decrement ``1/2 grad^T H^-1 grad``
(``scale = 1 / (meaninertia max(1, nv))``) falls below ``tolerance``, after at most
``iterations`` steps, or when a step no longer lowers the cost (with ``tolerance = 0``: at
convergence to rounding); under ``jax.vmap`` every state runs until the last one has
converged (``lax.while_loop``), each keeping its own result.

Derivatives are implicit (``implicit_tangents``): at the solution ``a*`` the cost's gradient
``M (a* - a_smooth) - J^T force(J a* - aref)`` is zero, so for tangents of the problem's data
(``M``, ``a_smooth``, the rows' ``J``, ``aref``, ``D``, ``R``, friction) ``H da* = -d(grad)``
with ``H`` the Hessian at ``a*``. The cost is smooth wherever every row stays in its zone,
and there this is the exact derivative; ``jax.grad`` and ``jax.jvp`` cost one Hessian factor
and one solve more than the solve, and store nothing of the iterations. At a zone boundary
(a contact exactly touching, a cone exactly at its edge) it is the derivative of the zone
the solver's rounding picked: finite, one-sided.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import linalg
from .constraint import (
    CONTACT_FRICTIONLESS,
    CONTACT_PYRAMIDAL,
    EQUALITY,
    FRICTION_DOF,
    LIMIT_JOINT,
    Constraints,
)

MINVAL = 1e-15


def _norm(x):
    """``|x|`` over the last axis, with a finite derivative (zero) at ``x = 0``."""
    sq = jnp.sum(x * x, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


class Solution(NamedTuple):
    """``qacc`` (nv,) in MuJoCo's velocity coordinates, ``force`` (nefc,) the rows' forces
    (MuJoCo's ``efc_force``), ``iterations`` () Newton steps taken, ``gradient`` () the final
    scaled gradient norm, ``cost`` () the final cost."""

    qacc: jax.Array
    force: jax.Array
    iterations: jax.Array
    gradient: jax.Array
    cost: jax.Array


def _kinds(c: Constraints):
    """Static row masks: equality, friction loss, one-sided (limits, frictionless and
    pyramidal contacts); elliptic rows are handled per cone."""
    t = np.asarray(c.type, int)
    return (t == EQUALITY, t == FRICTION_DOF,
            (t == LIMIT_JOINT) | (t == CONTACT_FRICTIONLESS) | (t == CONTACT_PYRAMIDAL))


def _cone_parts(c: Constraints, values):
    """Per cone group: (rows (n, d) static, values of those rows (n, d), mu (n,), friction
    (n, d - 1))."""
    out = []
    for dim, starts, slots in c.cones:
        idx = np.asarray(starts)[:, None] + np.arange(dim)
        out.append((idx, values[idx], c.mu[np.asarray(slots)],
                    c.friction[np.asarray(slots)][:, :dim - 1]))
    return out


def constraint_state(c: Constraints, jar, hessian: bool = True):
    """MuJoCo's ``mj_constraintUpdate`` at ``jar = J a - aref`` (nefc,): ``(force (nefc,),
    cost (), quadratic (nefc,) the D of rows in their quadratic state (0 elsewhere), cones)``,
    ``cones`` the elliptic middle-zone Hessian blocks per group ((n, d, d) each)."""
    eq, fric, ineq = _kinds(c)
    D, R, f = c.D, c.R, c.frictionloss
    x2 = 0.5 * D * jar * jar
    neg, pos = jar <= -R * f, jar >= R * f
    f_force = jnp.where(neg, f, jnp.where(pos, -f, -D * jar))
    f_cost = jnp.where(neg, -0.5 * R * f * f - f * jar,
                       jnp.where(pos, -0.5 * R * f * f + f * jar, x2))
    sat = jar >= 0
    force = jnp.where(eq, -D * jar, jnp.where(fric, f_force, jnp.where(sat, 0.0, -D * jar)))
    cost = jnp.sum(jnp.where(eq, x2, jnp.where(fric, f_cost, jnp.where(ineq & ~sat, x2, 0.0))))
    quad = jnp.where(eq, D, jnp.where(fric, jnp.where(neg | pos, 0.0, D),
                                      jnp.where(ineq & ~sat, D, 0.0)))
    cones = []
    for idx, jr, mu, fr in _cone_parts(c, jar):
        Dr = D[idx]
        s = jnp.concatenate([mu[:, None], fr], axis=1)  # (n, d): the cone's scaling
        U = jr * s
        N = U[:, 0]
        T = _norm(U[:, 1:])
        top = (N >= mu * T) | ((T <= 0) & (N >= 0))
        bottom = ((mu * N + T) <= 0) | ((T <= 0) & (N < 0))
        middle = ~top & ~bottom
        Dm = Dr[:, 0] / (mu * mu * (1 + mu * mu))
        NmT = N - mu * T
        Ts = jnp.where(T > 0, T, 1.0)
        f0 = -Dm * NmT * mu
        fj = -f0[:, None] / Ts[:, None] * U[:, 1:] * fr
        mid_force = jnp.concatenate([f0[:, None], fj], axis=1)
        cone_force = jnp.where(middle[:, None], mid_force,
                               jnp.where(bottom[:, None], -Dr * jr, 0.0))
        force = force.at[idx].set(cone_force)
        cost = cost + jnp.sum(jnp.where(bottom, jnp.sum(0.5 * Dr * jr * jr, 1),
                                        jnp.where(middle, 0.5 * Dm * NmT * NmT, 0.0)))
        quad = quad.at[idx].set(jnp.where(bottom[:, None], Dr, 0.0))
        if hessian:
            d = idx.shape[1]
            Ut = U[:, 1:]
            H = jnp.zeros((idx.shape[0], d, d), jar.dtype)
            H = H.at[:, 0, 0].set(1.0)
            H = H.at[:, 0, 1:].set(-(mu / Ts)[:, None] * Ut)
            H = H.at[:, 1:, 0].set(-(mu / Ts)[:, None] * Ut)
            block = ((mu * N / Ts ** 3)[:, None, None] * Ut[:, :, None] * Ut[:, None, :]
                     + ((mu * mu - mu * N / Ts)[:, None, None] * jnp.eye(d - 1, dtype=jar.dtype)))
            H = H.at[:, 1:, 1:].set(block)
            H = H * (Dm[:, None, None] * s[:, :, None] * s[:, None, :])
            cones.append(jnp.where(middle[:, None, None], H, 0.0))
    return force, cost, quad, cones


def _hessian(c: Constraints, M, quad, cones):
    """``M + J^T diag(quad) J`` plus the cones' blocks; unit-vector rows (limits of 1-dof
    joints, friction loss) add to the diagonal only."""
    dof = np.asarray(c.dof_of_row, int) if c.dof_of_row else -np.ones(c.count, int)
    dense, unit = np.flatnonzero(dof < 0), np.flatnonzero(dof >= 0)
    H = M
    if dense.size:
        Jd = c.J[dense]
        H = H + (Jd.T * quad[dense]) @ Jd
    if unit.size:
        diag = jnp.zeros(M.shape[0], M.dtype).at[dof[unit]].add(quad[unit])
        H = H + jnp.diag(diag)
    for (dim, starts, _), Hc in zip(c.cones, cones):
        idx = np.asarray(starts)[:, None] + np.arange(dim)
        Jc = c.J[idx]  # (n, d, nv)
        H = H + jnp.einsum("nia,nij,njb->ab", Jc, Hc, Jc)
    return H


def _line_derivatives(c: Constraints, jar, Jv, alpha, gauss1, gauss2):
    """(phi'(alpha), phi''(alpha)) of the cost along the search direction: ``jar``, ``Jv``
    the rows' residuals and their rates, ``gauss1 = v^T M (a - a_smooth)``, ``gauss2 =
    v^T M v``."""
    eq, fric, ineq = _kinds(c)
    D, R, f = c.D, c.R, c.frictionloss
    x = jar + alpha * Jv
    quadratic = eq | (fric & (-R * f < x) & (x < R * f)) | (ineq & (x < 0))
    d1 = gauss1 + alpha * gauss2 + jnp.sum(jnp.where(quadratic, D * x * Jv, 0.0))
    d1 = d1 + jnp.sum(jnp.where(fric & (x <= -R * f), -f * Jv,
                                jnp.where(fric & (x >= R * f), f * Jv, 0.0)))
    d2 = gauss2 + jnp.sum(jnp.where(quadratic, D * Jv * Jv, 0.0))
    for (idx, jr, mu, fr), (_, jv, _, _) in zip(_cone_parts(c, jar), _cone_parts(c, Jv)):
        Dr = D[idx]
        s = jnp.concatenate([mu[:, None], fr], axis=1)
        U, V = jr * s, jv * s
        N = U[:, 0] + alpha * V[:, 0]
        UU = jnp.sum(U[:, 1:] ** 2, 1)
        UV = jnp.sum(U[:, 1:] * V[:, 1:], 1)
        VV = jnp.sum(V[:, 1:] ** 2, 1)
        Tsq = UU + alpha * (2 * UV + alpha * VV)
        Tpos = Tsq > 0
        T = jnp.where(Tpos, jnp.sqrt(jnp.where(Tpos, Tsq, 1.0)), 0.0)
        Ts = jnp.where(T > 0, T, 1.0)
        top = (Tsq > 0) & (N >= mu * T) | (Tsq <= 0) & (N >= 0)
        bottom = (Tsq > 0) & (mu * N + T <= 0) | (Tsq <= 0) & (N < 0)
        middle = ~top & ~bottom
        xr = jr + alpha * jv
        q1 = jnp.sum(Dr * xr * jv, 1)
        q2 = jnp.sum(Dr * jv * jv, 1)
        Dm = Dr[:, 0] / (mu * mu * (1 + mu * mu))
        N1 = V[:, 0]
        T1 = (UV + alpha * VV) / Ts
        T2 = VV / Ts - (UV + alpha * VV) * T1 / (Ts * Ts)
        m1 = Dm * (N - mu * T) * (N1 - mu * T1)
        m2 = Dm * ((N1 - mu * T1) ** 2 + (N - mu * T) * (-mu * T2))
        d1 = d1 + jnp.sum(jnp.where(bottom, q1, jnp.where(middle, m1, 0.0)))
        d2 = d2 + jnp.sum(jnp.where(bottom, q2, jnp.where(middle, m2, 0.0)))
    return d1, jnp.maximum(d2, MINVAL)


def _line_search(c, jar, Jv, gauss1, gauss2, gtol, iterations):
    """The step ``alpha`` minimising the cost along the search direction: Newton steps on the
    slope inside a bracket ``[lo, hi]`` of opposite slopes (bisection when a Newton step
    leaves it), from ``alpha = 0`` (the first step is the Newton step, 1 for a search
    direction ``-H^-1 grad``), until ``|phi'| < gtol``, a step that no longer moves
    ``alpha`` (the exact minimiser of a piecewise quadratic, found), or ``iterations``
    evaluations."""
    dtype = jar.dtype
    eps = jnp.finfo(dtype).eps

    def cond(s):
        k, alpha, _, _, d, _, moved = s
        return (k < iterations) & (jnp.abs(d) >= gtol) & moved

    def body(s):
        k, alpha, lo, hi, d, dd, _ = s
        lo = jnp.where(d < 0, alpha, lo)
        hi = jnp.where(d > 0, alpha, hi)
        newton = alpha - d / dd
        inside = (newton > lo) & (newton < hi)
        new = jnp.where(inside, newton, jnp.where(jnp.isfinite(hi), 0.5 * (lo + hi),
                                                  2 * lo + 1))
        moved = jnp.abs(new - alpha) > 4 * eps * jnp.maximum(jnp.abs(new), 1.0)
        d, dd = _line_derivatives(c, jar, Jv, new, gauss1, gauss2)
        return k + 1, new, lo, hi, d, dd, moved

    zero = jnp.zeros((), dtype)
    d0, dd0 = _line_derivatives(c, jar, Jv, zero, gauss1, gauss2)
    start = (jnp.zeros((), jnp.int32), zero, zero, jnp.full((), jnp.inf, dtype), d0, dd0,
             jnp.ones((), bool))
    return jax.lax.while_loop(cond, body, start)[1]


def solve(c: Constraints, M, qacc_smooth, *, tolerance, ls_tolerance, meaninertia,
          iterations: int = 100, ls_iterations: int = 50, qacc_start=None,
          implicit: bool = True) -> Solution:
    """MuJoCo's Newton solve (module notes) of the rows ``c`` for the inertia ``M`` (nv, nv)
    and unconstrained accelerations ``qacc_smooth`` (nv,), both in MuJoCo's velocity
    coordinates, from ``qacc_smooth`` or, where given and of lower cost, ``qacc_start`` (MuJoCo's
    ``qacc_warmstart``: the previous step's solution).

    Derivatives (``implicit=True``, static): ``jax.jvp`` and ``jax.grad`` use the optimality
    condition at the solution, ``grad cost(a*) = 0``, not the iterations
    (``implicit_tangents``): one extra Hessian factor, whatever the iteration count, and no
    ``while_loop`` to differentiate. ``implicit=False`` differentiates the iterations
    themselves (forward mode only; the tests' reference)."""
    dtype = M.dtype
    if c.count == 0:
        zero = jnp.zeros((), dtype)
        return Solution(qacc_smooth, jnp.zeros((0,), dtype), jnp.zeros((), jnp.int32), zero,
                        zero)
    warm = qacc_start is not None
    start = qacc_start.astype(dtype) if warm else qacc_smooth
    args = (c, M, qacc_smooth, jnp.asarray(tolerance, dtype), jnp.asarray(ls_tolerance, dtype),
            jnp.asarray(meaninertia, dtype), start)
    if implicit:
        return _implicit_newton(iterations, ls_iterations, warm, *args)
    return _newton(iterations, ls_iterations, warm, *args)


def _newton(iterations, ls_iterations, warm, c, M, a_s, tol, ls_tol, meaninertia,
            qacc_start) -> Solution:
    """The Newton iterations of ``solve`` (its arguments, all given)."""
    nv = M.shape[0]
    a0 = a_s
    scale = 1 / (meaninertia * max(1, nv))

    def evaluate(a):
        jar = c.J @ a - c.aref
        force, s, quad, cones = constraint_state(c, jar)
        Ma = M @ (a - a_s)
        grad = Ma - c.J.T @ force
        cost = 0.5 * jnp.dot(a - a_s, Ma) + s
        return jar, force, quad, cones, grad, cost

    def cond(state):
        k, _, _, _, done = state
        return (k < iterations) & ~done

    def body(state):
        k, a, (jar, _, quad, cones, grad, cost), gradient, _ = state
        H = _hessian(c, M, quad, cones)
        search = -linalg.spd_solve(H, grad)
        # MuJoCo's Newton decrement 1/2 grad^T H^-1 grad: converged without a step (at the
        # start only together with the gradient criterion)
        decrement = jnp.maximum(0.0, -0.5 * scale * jnp.dot(grad, search))
        converged = (decrement < tol) & ((k > 0) | (gradient < tol))
        snorm = jnp.sqrt(jnp.dot(search, search))
        Mv = M @ search
        gtol = tol * ls_tol * snorm / scale
        alpha = _line_search(c, jar, c.J @ search, jnp.dot(search, M @ (a - a_s)),
                             jnp.dot(search, Mv), gtol, ls_iterations)
        alpha = jnp.where((snorm < MINVAL) | converged, 0.0, alpha)
        a_new = a + alpha * search
        new = evaluate(a_new)
        improvement = scale * (cost - new[-1])
        # a step that does not lower the cost: converged to rounding (kept out)
        lower = new[-1] < cost
        new = jax.tree_util.tree_map(lambda x, y: jnp.where(lower, x, y), new, state[2])
        a_new = jnp.where(lower, a_new, a)
        gradient = jnp.where(lower, scale * jnp.sqrt(jnp.dot(new[-2], new[-2])), gradient)
        done = (((improvement > 0) & (improvement < tol)) | (gradient < tol) | (alpha == 0)
                | ~lower)
        return k + jnp.where(converged | ~lower, 0, 1), a_new, new, gradient, done

    if not warm:
        first = evaluate(a0)
    else:  # the warm start where it is the better start (mj_fwdConstraint); one program
        both = jax.vmap(evaluate)(jnp.stack([a0, qacc_start]))
        better = both[-1][1] < both[-1][0]
        first = jax.tree_util.tree_map(lambda x: jnp.where(better, x[1], x[0]), both)
        a0 = jnp.where(better, qacc_start, a0)
    gradient = scale * jnp.sqrt(jnp.dot(first[-2], first[-2]))
    start = (jnp.zeros((), jnp.int32), a0, first, gradient, gradient < tol)
    k, a, (_, force, _, _, _, cost), gradient, _ = jax.lax.while_loop(cond, body, start)
    return Solution(a, force, k, gradient, cost)


def optimality_residual(c: Constraints, M, qacc_smooth, qacc):
    """``grad cost(qacc) = M (qacc - qacc_smooth) - J^T force(J qacc - aref)`` (nv,): zero at
    the solve's solution, and smooth in the rows' data and ``qacc`` wherever every row stays
    in its zone (quadratic, linear or zero; an elliptic cone's top, middle or bottom)."""
    force = constraint_state(c, c.J @ qacc - c.aref, hessian=False)[0]
    return M @ (qacc - qacc_smooth) - c.J.T @ force


def implicit_tangents(c: Constraints, M, qacc_smooth, qacc, dc, dM, da_s):
    """The tangents ``(dqacc, dforce, dcost)`` of the solution ``qacc`` (nv,) for the tangents
    ``dc`` (a ``Constraints`` of tangents), ``dM`` (nv, nv), ``da_s`` (nv,) of the problem's
    data, by the implicit function theorem on ``optimality_residual = 0``:
    ``H dqacc = -d(residual)/d(data) . d(data)``, ``H = M + J^T (-dforce/djar) J`` the
    Hessian at the solution (the Newton method's own, cones' blocks included)."""
    jar = c.J @ qacc - c.aref
    _, _, quad, cones = constraint_state(c, jar)
    H = _hessian(c, M, quad, cones)
    _, dr = jax.jvp(lambda c_, M_, a_: optimality_residual(c_, M_, a_, qacc),
                    (c, M, qacc_smooth), (dc, dM, da_s))
    dqacc = -linalg.spd_solve(H, dr)

    def force_cost(c_, M_, a_s_, a_):
        force, s, _, _ = constraint_state(c_, c_.J @ a_ - c_.aref, hessian=False)
        return force, 0.5 * jnp.dot(a_ - a_s_, M_ @ (a_ - a_s_)) + s

    _, (dforce, dcost) = jax.jvp(force_cost, (c, M, qacc_smooth, qacc),
                                 (dc, dM, da_s, dqacc))
    return dqacc, dforce, dcost


@partial(jax.custom_jvp, nondiff_argnums=(0, 1, 2))
def _implicit_newton(iterations, ls_iterations, warm, c, M, a_s, tol, ls_tol, meaninertia,
                     qacc_start) -> Solution:
    return _newton(iterations, ls_iterations, warm, c, M, a_s, tol, ls_tol, meaninertia,
                   qacc_start)


@_implicit_newton.defjvp
def _implicit_newton_jvp(iterations, ls_iterations, warm, primals, tangents):
    c, M, a_s = primals[:3]
    dc, dM, da_s = tangents[:3]
    sol = _newton(iterations, ls_iterations, warm, *primals)
    dqacc, dforce, dcost = implicit_tangents(c, M, a_s, sol.qacc, dc, dM, da_s)
    zero_int = np.zeros(np.shape(sol.iterations), jax.dtypes.float0)
    return sol, Solution(dqacc, dforce, zero_int, jnp.zeros_like(sol.gradient), dcost)
