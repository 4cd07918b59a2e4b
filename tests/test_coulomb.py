"""jaxdyn.contacts.coulomb (rigid Coulomb friction, the NCP on the Delassus matrix) against
Pinocchio 4's ``PGSConstraintSolver`` and ``ADMMConstraintSolver`` with
``CoulombFrictionCone`` sets, on velocity-level problems of Solo12 (four feet as 3-D points)
and Talos (two soles, four corner points each), and its implicit derivatives against central
differences and against JAX's derivatives through the iterations.

The problems are built by Pinocchio (``PointContactConstraintModel`` with the world as
``joint1`` and world-aligned axes at each point: rows ``[x, y, z]``, the normal last, as
jaxdyn's ``"local_world_aligned"`` 3-D contacts; Delassus matrix of its
``ConstraintCholeskyDecomposition``, ``g = Jc (v + dt aba)`` as its solver tests), so that
the solver tests compile no dynamics; ``coulomb_forward_dynamics`` and ``coulomb_problem``
are compared with the same problems. The states were chosen (seeds) so that every kind of
contact state is present (separating, sticking, sliding) and both of Pinocchio's solvers
converge: PGS does not converge on every random Solo12 state (it cycles on about half of
them), and Talos's eight corner points make ``Jc M^-1 Jc^T`` singular (rank 12 of 24: the
NCP's impulses are not unique), so the Talos problems carry a compliance ``R = 1e-3``
(Pinocchio's ``updateCompliance``).
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdyn
from jaxdyn import contacts as C
from jaxdyn.contacts import coulomb as Co

pin = pytest.importorskip("pinocchio")

from helpers import check_derivatives  # noqa: E402
from models import get, pinocchio_model  # noqa: E402
from reference import PinocchioMap  # noqa: E402

FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
SOLES = ("left_sole_link",) * 4 + ("right_sole_link",) * 4
#: a sole's corners in its frame: a 20 x 13 cm rectangle around the sole frame's origin
CORNERS = [(sx * 0.1, sy * 0.065, 0.0) for sx in (1, -1) for sy in (1, -1)]
#: robot: (targets, offsets, seed of the state, compliance R); the states of these seeds hold
#: separating, sticking and sliding contacts (asserted below)
CASES = {"solo12": (FEET, [(0.0, 0.0, 0.0)] * 4, 11, 0.0),
         "talos_reduced": (SOLES, CORNERS * 2, 1, 1e-3)}
DT = 0.01
#: converged solves: Pinocchio's and ours, stopping tolerance and iteration caps
TOL = 1e-13
PIN_ITERATIONS = {"pgs": 200_000, "admm": 50_000}
OURS = {"pgs": 30_000, "admm": 20_000}
#: float64 agreement of converged impulses, relative to the largest (seen: 2e-16 to 7e-11)
RTOL_F64 = 1e-6
#: float32 against Pinocchio's float64 impulses, relative to the largest: the float32
#: solvers' floor, about eps32 cond(G) (seen: 5e-7 / 2e-6 Solo12, 1e-5 / 3e-5 Talos, PGS / ADMM)
RTOL_F32 = 1e-4


class Problem(NamedTuple):
    model: object
    pm: object
    pmap: object
    cs: object
    q: jax.Array
    qd: jax.Array
    tau: jax.Array
    mu: np.ndarray
    R: float
    G: np.ndarray   # Pinocchio's Delassus matrix, without R
    g: np.ndarray
    Minv_Jt: np.ndarray  # M^-1 Jc^T (Pinocchio's velocity order)
    v_free: np.ndarray


def _pin_sets(mus):
    """Constraint models that carry one CoulombFrictionCone each (all the solvers read)."""
    dummy = pin.Model()
    j = dummy.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "ff")
    dummy.appendBodyToJoint(j, pin.Inertia.FromBox(1.0, 1.0, 1.0, 1.0), pin.SE3.Identity())
    cms = pin.StdVec_ConstraintModel()
    for m in mus:
        pc = pin.PointContactConstraintModel(dummy, 0, pin.SE3.Identity(), 1, pin.SE3.Identity())
        pc.setFriction(float(m))
        cms.append(pin.ConstraintModel(pc))
    cds = pin.StdVec_ConstraintData()
    for cm in cms:
        cds.append(cm.createData())
    return cms, cds


def pin_solve(solver, G, g, mus, max_iterations, tol, R=0.0, **settings):
    """Pinocchio's solver on (G, g): ``(impulses, result)``."""
    cls, settings_cls, result_cls = {
        "pgs": (pin.PGSConstraintSolver, pin.PGSSolverSettings, pin.PGSSolverResult),
        "admm": (pin.ADMMConstraintSolver, pin.ADMMSolverSettings, pin.ADMMSolverResult)}[solver]
    s, st, res = cls(), settings_cls(), result_cls()
    st.max_iterations = max_iterations
    for name in ("absolute_feasibility_tol", "relative_feasibility_tol",
                 "absolute_complementarity_tol", "relative_complementarity_tol"):
        setattr(st, name, tol)
    for name, value in settings.items():
        setattr(st, name, value)
    D = pin.DelassusOperatorDense(np.asarray(G, float))
    if R:
        D.updateCompliance(float(R))
    cms, cds = _pin_sets(mus)
    s.solve(D, np.asarray(g, float), cms, cds, st, res)
    return res.retrieveConstraintImpulses(), res


def _pin_problem(pm, pmap, q, qd, tau, targets, offsets):
    """Pinocchio's velocity-level problem: (G, g, M^-1 Jc^T, v_free), its velocity order."""
    data = pm.createData()
    qp, v, t = pmap.q(q), pmap.P @ np.asarray(qd), pmap.P @ np.asarray(tau)
    pin.framesForwardKinematics(pm, data, qp)
    cms = pin.StdVec_ConstraintModel()
    for name, offset in zip(targets, offsets):
        f = pm.frames[pm.getFrameId(name)]
        oMi = data.oMi[f.parentJoint]
        point = (f.placement * pin.SE3(np.eye(3), np.asarray(offset))).translation
        on_joint = pin.SE3(oMi.rotation.T, point)     # world-aligned axes at the point
        cms.append(pin.ConstraintModel(pin.PointContactConstraintModel(
            pm, 0, oMi * on_joint, f.parentJoint, on_joint)))
    cds = pin.StdVec_ConstraintData()
    for cm in cms:
        cds.append(cm.createData())
    v_free = v + DT * pin.aba(pm, data, qp, v, t)
    pin.crba(pm, data, qp, pin.Convention.WORLD)
    for cm, cd in zip(cms, cds):
        cm.calc(pm, data, cd)
    chol = pin.ConstraintCholeskyDecomposition(pm, data, cms, cds)
    chol.compute(pm, data, cms, cds, 1e-12)
    G = chol.getDelassusOperatorCholeskyExpression().matrix(True, False)
    J = pin.getConstraintsJacobian(pm, data, cms, cds)
    M = data.M.copy()
    M = np.triu(M) + np.triu(M, 1).T
    return np.asarray(G), J @ v_free, np.linalg.solve(M, J.T), v_free


@functools.cache
def problem(robot) -> Problem:
    targets, offsets, seed, R = CASES[robot]
    model, pm = get(robot, np.float64), pinocchio_model(robot)
    pmap = PinocchioMap(model, pm)
    q = jaxdyn.random_configuration(model, jax.random.PRNGKey(seed))
    rng = np.random.default_rng(seed)
    qd, tau = 0.3 * rng.standard_normal(model.nv), rng.standard_normal(model.nv)
    mu = rng.uniform(0.2, 1.5, len(targets))
    cs = C.contacts(model, targets, 3, "local_world_aligned", offsets=np.asarray(offsets))
    G, g, Minv_Jt, v_free = _pin_problem(pm, pmap, q, qd, tau, targets, offsets)
    return Problem(model, pm, pmap, cs, q, jnp.asarray(qd), jnp.asarray(tau), mu, R, G, g,
                   Minv_Jt, v_free)


@pytest.fixture(scope="module")
def converged():
    """robot -> Pinocchio's converged impulses {"pgs": ..., "admm": ...} (its float64)."""
    out = {}
    for robot in CASES:
        p = problem(robot)
        out[robot] = {}
        for solver in ("pgs", "admm"):
            lam, res = pin_solve(solver, p.G, p.g, p.mu, PIN_ITERATIONS[solver], TOL, p.R)
            assert res.converged, (robot, solver, res.iterations)
            out[robot][solver] = lam
    return out


def _rel(a, b):
    b = np.asarray(b, float)
    return float(np.max(np.abs(np.asarray(a, float) - b)) / np.max(np.abs(b)))


def _solve(solver, G, g, mu, R, iterations, tol=TOL, **kw):
    f = Co.pgs if solver == "pgs" else Co.admm
    return f(G, g, mu, iterations, absolute_tol=tol, relative_tol=tol, compliance=R, **kw)


ROBOTS = [pytest.param("solo12"), pytest.param("talos_reduced", marks=pytest.mark.slow)]


@pytest.mark.parametrize("robot", ROBOTS)
def test_solvers_match_pinocchio(robot, converged):
    """float64: converged PGS and ADMM impulses against both of Pinocchio's converged
    solutions (one NCP solution: they agree with each other), and the unconverged iterates
    step for step (tolerance 0: PGS's first 7 sweeps, ADMM's first 7 iterations, its default
    OSQP rho rule and spectral initial rho)."""
    p = problem(robot)
    G, g, mu = jnp.asarray(p.G), jnp.asarray(p.g), jnp.asarray(p.mu)
    states = Co.contact_states(p.G + p.R * np.eye(len(p.g)), g, mu, converged[robot]["admm"])
    assert set(np.asarray(states).tolist()) == {Co.SEPARATING, Co.STICKING, Co.SLIDING}
    assert _rel(converged[robot]["pgs"], converged[robot]["admm"]) <= RTOL_F64
    for solver in ("pgs", "admm"):
        lam = _solve(solver, G, g, mu, p.R, OURS[solver])
        assert float(Co.ncp_residual(G + p.R * jnp.eye(len(g)), g, mu, lam)) < 1e-9
        for reference in ("pgs", "admm"):
            err = _rel(lam, converged[robot][reference])
            assert err <= RTOL_F64, (solver, reference, err)
        # step for step: Pinocchio's max_iterations = k runs k + 1 PGS sweeps; its ADMM
        # computes its first iteration twice (k distinct ones)
        k = 7
        theirs, _ = pin_solve(solver, p.G, p.g, p.mu, k - 1 if solver == "pgs" else k, 0.0, p.R)
        ours = _solve(solver, G, g, mu, p.R, k, tol=0.0)
        assert _rel(ours, theirs) <= 1e-9, (solver, _rel(ours, theirs))


@pytest.mark.parametrize("robot", ROBOTS)
def test_float32(robot, converged):
    """float32 solvers on the float32 problem, against Pinocchio's float64 impulses, to
    ``RTOL_F32`` of the largest impulse. Every iteration runs (tolerance 0): on Talos
    (cond(G + R) ~ 7e3) float32 stops at a 1e-7 tolerance 1e-4 away, at 1e-6 7e-4 away."""
    p = problem(robot)
    args = [jnp.asarray(x, jnp.float32) for x in (p.G, p.g, p.mu)]
    for solver in ("pgs", "admm"):
        lam = _solve(solver, *args, np.float32(p.R), OURS[solver], tol=0.0)
        assert lam.dtype == jnp.float32
        err = _rel(lam, converged[robot]["admm"])
        assert err <= RTOL_F32, (solver, err)


def _pin_step(p, lam):
    """Pinocchio's (qdd, forces) from its impulses, in jaxdyn's velocity order."""
    qd_plus = p.v_free + p.Minv_Jt @ lam
    return p.pmap.P.T @ (qd_plus - p.pmap.P @ np.asarray(p.qd)) / DT, lam / DT


def test_coulomb_forward_dynamics_matches_pinocchio(converged):
    """Solo12, float64: the step's accelerations and forces from jaxdyn's own assembly (CRBA,
    sparse factor, contact Jacobian) and ADMM against Pinocchio's (aba, its Delassus
    matrix and ADMM), to 1e-8 (relative to the largest)."""
    p = problem("solo12")
    qdd, forces = C.coulomb_forward_dynamics(p.model, p.q, p.qd, p.tau, p.cs, p.mu, DT,
                                             iterations=OURS["admm"], absolute_tol=TOL,
                                             relative_tol=TOL)
    qdd_pin, forces_pin = _pin_step(p, converged["solo12"]["admm"])
    assert _rel(forces, forces_pin) <= 1e-8
    assert _rel(qdd, qdd_pin) <= 1e-8


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["solo12", "talos_reduced"])
def test_coulomb_problem_matches_pinocchio(robot, converged):
    """``coulomb_problem``'s G and g (jaxdyn's assembly; Talos: the soles' corners as
    offsets) against Pinocchio's, to 1e-10, and PGS on them against Pinocchio's PGS on its
    own."""
    p = problem(robot)
    G, g = Co.coulomb_problem(p.model, p.q, p.qd, p.tau, p.cs, DT)
    assert _rel(G, p.G) <= 1e-10 and _rel(g, p.g) <= 1e-10
    lam = _solve("pgs", G, g, jnp.asarray(p.mu), p.R, OURS["pgs"])
    assert _rel(lam, converged[robot]["pgs"]) <= RTOL_F64


@pytest.mark.slow
def test_admm_rules_match_pinocchio_step_for_step():
    """Every rho rule and the automatic proximal rule, and a given initial rho, against
    Pinocchio's iterates (tolerance 0, 30 iterations) on the Solo12 problem."""
    p = problem("solo12")
    G, g, mu = jnp.asarray(p.G), jnp.asarray(p.g), jnp.asarray(p.mu)
    cases = [({"rho_update": r}, {"admm_update_rule": getattr(pin.ADMMUpdateRule, r.upper())})
             for r in Co.RHO_UPDATES] + [
        ({"proximal_rule": "automatic"}, {"admm_proximal_rule": pin.ADMMProximalRule.AUTOMATIC}),
        ({"rho": 0.3}, {"rho_init": 0.3})]
    for ours_kw, theirs_kw in cases:
        theirs, _ = pin_solve("admm", p.G, p.g, p.mu, 30, 0.0, **theirs_kw)
        ours = _solve("admm", G, g, mu, 0.0, 30, tol=0.0, **ours_kw)
        assert _rel(ours, theirs) <= 1e-8, (ours_kw, _rel(ours, theirs))


# --------------------------------------------------------------------------------------------
# Implicit derivatives


def _sym(f):
    return lambda G, g, mu: f(0.5 * (G + G.T), g, mu)


def test_implicit_derivatives_against_central_differences():
    """On the Solo12 problem (a separating, two sticking, a sliding contact; converged PGS,
    every state kept under the perturbations): jvp and vjp of the implicit rule in (G, g, mu)
    against central differences (h = 1e-6) to 1e-6, along three random directions; and the
    rule's jvp against JAX's jvp through 3000 unrolled PGS sweeps (no custom rule), to
    1e-9."""
    p = problem("solo12")
    args = (jnp.asarray(p.G), jnp.asarray(p.g), jnp.asarray(p.mu))
    solve = _sym(lambda G, g, mu: Co.pgs(G, g, mu, 2000, absolute_tol=TOL, relative_tol=TOL))
    check_derivatives(solve, args, directions=3, eps=1e-6, rtol=1e-6)
    unrolled = _sym(lambda G, g, mu: Co._pgs_iterations(G, g, mu, jnp.zeros_like(g), 1.0, 3000))
    rng = np.random.default_rng(3)
    t = tuple(jnp.asarray(rng.standard_normal(np.shape(a))) for a in args)
    ours = jax.jit(lambda x, t: jax.jvp(solve, x, t))(args, t)
    through = jax.jit(lambda x, t: jax.jvp(unrolled, x, t))(args, t)
    np.testing.assert_allclose(ours[0], through[0], rtol=0, atol=1e-12)
    assert _rel(ours[1], through[1]) <= 1e-9


@pytest.mark.slow
def test_admm_derivatives_and_the_full_step():
    """ADMM's implicit rule against central differences (as PGS's above), and the derivatives
    of ``coulomb_forward_dynamics`` (JAX's through the assembly, the rule through the solve)
    in qd, tau, mu and dt against central differences, both modes, to 1e-6."""
    p = problem("solo12")
    args = (jnp.asarray(p.G), jnp.asarray(p.g), jnp.asarray(p.mu))
    check_derivatives(_sym(lambda G, g, mu: Co.admm(G, g, mu, 3000, absolute_tol=TOL,
                                                      relative_tol=TOL)),
                      args, directions=2, eps=1e-6, rtol=1e-6)

    def step(qd, tau, mu, dt):
        return C.coulomb_forward_dynamics(p.model, p.q, qd, tau, p.cs, mu, dt, "pgs", 2000,
                                          absolute_tol=TOL, relative_tol=TOL)

    check_derivatives(step, (p.qd, p.tau, jnp.asarray(p.mu), jnp.asarray(DT)), directions=2,
                      eps=1e-6, rtol=1e-6)


def _degenerate_problem():
    """Four decoupled contacts (G: identity blocks, coupled weakly), each at a kink of the
    solution map: touching with zero normal velocity (lam = 0, sigma_n = 0), sticking exactly
    on the cone's boundary (zero slip, |lam_t| = mu lam_n), separated, and g = 0 (zero force
    and zero slip)."""
    mu = jnp.asarray([0.5, 0.5, 0.8, 0.3])
    g = jnp.asarray([0.3, 0.0, 0.0,  0.5, 0.0, -1.0,  0.1, 0.2, 0.5,  0.0, 0.0, 0.0])
    return jnp.eye(12), g, mu


@pytest.mark.parametrize("solver", ["pgs", "admm"])
def test_gradients_are_finite_at_zero_force_and_zero_slip(solver):
    """No NaN or inf in jax.grad / jax.jacfwd at zero normal force, zero slip and separated
    contacts (``_degenerate_problem``); the impulses are the exact ones there."""
    G, g, mu = _degenerate_problem()
    f = lambda G, g, mu: _solve(solver, G, g, mu, 0.0, 500, tol=0.0)
    lam = f(G, g, mu)
    np.testing.assert_allclose(lam, [0, 0, 0, -0.5, 0, 1, 0, 0, 0, 0, 0, 0], atol=1e-9)
    weights = jnp.asarray(np.random.default_rng(0).standard_normal(12))
    grads = jax.grad(lambda *x: weights @ f(*x), argnums=(0, 1, 2))(G, g, mu)
    jac = jax.jacfwd(f, argnums=(0, 1, 2))(G, g, mu)
    for d in (*grads, *jac):
        assert bool(jnp.all(jnp.isfinite(d)))
    # sticking in the interior: d lam / d g = -1 on its rows (dsigma = 0); separated: 0
    np.testing.assert_allclose(jac[1][3:6, 3:6], -np.eye(3), atol=1e-12)
    np.testing.assert_allclose(jac[1][6:9], 0.0, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Batching, bad input


def test_batch_equals_one_by_one_and_compiles_once():
    """``jax.vmap`` of the solver over a batch of friction coefficients and free velocities
    equals the solves one by one; a second call of the jitted batch does not retrace."""
    p = problem("solo12")
    G = jnp.asarray(p.G)
    mus = jnp.asarray(p.mu)[None] * jnp.asarray([0.5, 1.0, 2.0])[:, None]
    gs = jnp.asarray(p.g)[None] * jnp.asarray([1.0, 0.8, 1.2])[:, None]
    traces = []

    def solve(g, mu):
        traces.append(1)
        return Co.pgs(G, g, mu, 300)

    batched = jax.jit(jax.vmap(solve))
    out = batched(gs, mus)
    out2 = batched(gs * 1.01, mus)
    assert len(traces) == 1 and out2.shape == out.shape
    for b in range(3):
        np.testing.assert_allclose(out[b], Co.pgs(G, gs[b], mus[b], 300), rtol=1e-12,
                                   atol=1e-12)


def test_bad_input_is_a_clear_error():
    G, g, mu = _degenerate_problem()
    with pytest.raises(ValueError, match="multiple of 3"):
        Co.pgs(jnp.eye(4), jnp.zeros(4), 0.5)
    with pytest.raises(ValueError, match="square"):
        Co.admm(jnp.ones((12, 9)), g, mu)
    with pytest.raises(ValueError, match=r"g must have shape \(12,\)"):
        Co.pgs(G, g[:9], mu)
    with pytest.raises(ValueError, match=r"mu must be a scalar or have shape \(4,\)"):
        Co.pgs(G, g, mu[:3])
    with pytest.raises(ValueError, match=">= 0"):
        Co.admm(G, g, mu.at[1].set(-0.1))
    with pytest.raises(ValueError, match="positive int"):
        Co.pgs(G, g, mu, 0)
    with pytest.raises(ValueError, match="rho_update 'fast'"):
        Co.admm(G, g, mu, rho_update="fast")
    # a traced negative mu gives NaN impulses for its contact, not a finite wrong value
    lam = jax.jit(lambda mu: Co.pgs(G, g, mu, 10))(mu.at[1].set(-0.1))
    assert bool(jnp.all(jnp.isnan(lam[3:6]))) and bool(jnp.all(jnp.isfinite(lam[:3])))
    model = jaxdyn.robots.panda(np.float64)
    q = jaxdyn.neutral_configuration(model)
    zero = jnp.zeros(model.nv)
    frame = C.contacts(model, "panda_link7", 6)
    with pytest.raises(ValueError, match="is 6-D; Coulomb friction takes 3-D point"):
        C.coulomb_forward_dynamics(model, q, zero, zero, frame, 0.5, DT)
    point = C.contacts(model, "panda_link7", 3)
    with pytest.raises(ValueError, match="held against 'panda_link1'"):
        C.coulomb_forward_dynamics(model, q, zero, zero, C.contacts(
            model, "panda_link7", 3, others="panda_link1"), 0.5, DT)
    with pytest.raises(ValueError, match="solver 'lcp'"):
        C.coulomb_forward_dynamics(model, q, zero, zero, point, 0.5, DT, solver="lcp")
    with pytest.raises(ValueError, match="dt must be > 0"):
        C.coulomb_forward_dynamics(model, q, zero, zero, point, 0.5, 0.0)
    with pytest.raises(ValueError, match=">= 0"):
        C.coulomb_forward_dynamics(model, q, zero, zero, point, -1.0, DT)
