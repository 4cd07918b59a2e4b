"""jaxdyn.contacts against Pinocchio (constraintDynamics with RigidConstraintModels,
impulseDynamics, computeKKTContactDynamicMatrixInverse) and against its own identities."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxdyn
from jaxdyn import contacts as C

pin = pytest.importorskip("pinocchio")

from models import get, pinocchio_model  # noqa: E402
from reference import PinocchioMap  # noqa: E402

#: (robot, contact targets): a floating base on its feet, a fixed base holding its hand.
CASES = {"solo12": ("FL_FOOT", "HR_FOOT"), "panda_urdf": ("panda_hand",),
         "talos_reduced": ("left_sole_link", "right_sole_link"),
         "anymal": ("LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"), "ur5": ("tool0",)}
KINDS = [(3, "local_world_aligned"), (3, "local"), (6, "local"), (6, "local_world_aligned")]
#: every kind on Solo12 and the Panda; Talos (38 dof) standing on both soles, 6-D only;
#: ANYmal on its four feet and the UR5's tool, two kinds each
PAIRS = [(r, k) for r in ("solo12", "panda_urdf") for k in KINDS] + [
    ("talos_reduced", k) for k in KINDS if k[0] == 6] + [
    ("anymal", KINDS[0]), ("anymal", KINDS[1]), ("ur5", KINDS[2]), ("ur5", KINDS[3])]
RTOL = 1e-9


#: robots of these checks only (not in the test registry's sweeps): file, floating base
ERD_ONLY = {"anymal": ("anymal_b_simple_description/robots/anymal.urdf", True),
            "ur5": ("ur_description/urdf/ur5_robot.urdf", False)}


@functools.cache
def _setup(robot):
    if robot in ERD_ONLY:
        path, floating = ERD_ONLY[robot]
        path = jaxdyn.robots.example_robot_data_path(path)
        model = jaxdyn.load_urdf(path, floating_base=floating, dtype=np.float64)
        pm = (pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating
              else pin.buildModelFromUrdf(path))
    else:
        model, pm = get(robot, np.float64), pinocchio_model(robot)
    return model, pm, PinocchioMap(model, pm)


def _state(model, seed):
    key = jax.random.PRNGKey(seed)
    q = jaxdyn.random_configuration(model, key)
    rng = np.random.default_rng(seed)
    qd, tau = rng.standard_normal((2, model.nv))
    return q, jnp.asarray(qd), jnp.asarray(tau)


def _held_at(model, q, targets, seed):
    """Placements near the targets' at q (so the Baumgarte terms are not zero)."""
    rng = np.random.default_rng(seed + 100)
    dq = 0.05 * rng.standard_normal(model.nv)
    return jaxdyn.integrate_configuration(model, q, jnp.asarray(dq), 1.0)


def _rows_to_pin(types):
    """Permutation of our stacked rows into Pinocchio's ([linear; angular] per 6-D contact)."""
    order, start = [], 0
    for d in types:
        order += list(range(start, start + d)) if d == 3 else \
            list(range(start + 3, start + 6)) + list(range(start, start + 3))
        start += d
    return np.asarray(order)


def _pin_contacts(pm, targets, types, refs, kp, kd, held):
    """RigidConstraintModels on the targets' BODY frames, held at ``held`` (R, p) pairs."""
    models = pin.StdVec_RigidConstraintModel()
    for t, d, ref, (R, p) in zip(targets, types, refs, held):
        f = pm.frames[pm.getFrameId(t)]
        kind = pin.ContactType.CONTACT_3D if d == 3 else pin.ContactType.CONTACT_6D
        frame = (pin.ReferenceFrame.LOCAL if ref == "local"
                 else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        cm = pin.RigidConstraintModel(kind, pm, f.parentJoint, f.placement, 0,
                                      pin.SE3(np.asarray(R), np.asarray(p)), frame)
        gains = cm.m_baumgarte_parameters  # Pinocchio 4: scalar gains
        gains.Kp, gains.Kd = kp, kd
        cm.setBaumgarteCorrectorParameters(gains)
        models.append(cm)
    return models


def _params(cases, ids, fast=1):
    """pytest parameters; all but the first ``fast`` are marked slow (``make test`` runs
    them, ``make test-fast`` does not)."""
    return [pytest.param(*c, id=i, marks=() if n < fast else (pytest.mark.slow,))
            for n, (c, i) in enumerate(zip(cases, ids))]


@pytest.mark.parametrize("robot,kind", _params(
    PAIRS, [f"{r}-{d}d-{f}" for r, (d, f) in PAIRS], fast=10))
def test_constrained_forward_dynamics_matches_pinocchio(robot, kind):
    model, pm, pmap = _setup(robot)
    d, ref = kind
    targets = CASES[robot]
    kp, kd = 7.0, 3.0
    for seed in range(3):
        q, qd, tau = _state(model, seed)
        cs = C.contacts(model, targets, d, ref, kp=kp, kd=kd,
                        q=_held_at(model, q, targets, seed))
        qdd, lam = C.constrained_forward_dynamics(model, q, qd, tau, cs)
        held = [(np.asarray(cs.rotation[k]), np.asarray(cs.translation[k]))
                for k in range(len(targets))]
        cms = _pin_contacts(pm, targets, cs.types, cs.references, kp, kd, held)
        cds = pin.StdVec_RigidConstraintData()
        for cm in cms:
            cds.append(cm.createData())
        data = pm.createData()
        pin.initConstraintDynamics(pm, data, cms, cds)
        settings = pin.ProximalSettings(1e-14, 0.0, 1)
        a = pin.constraintDynamics(pm, data, pmap.q(q), pmap.P @ np.asarray(qd),
                                   pmap.P @ np.asarray(tau), cms, cds, settings)
        err_a = np.max(np.abs(pmap.P @ np.asarray(qdd) - a)) / max(1.0, np.max(np.abs(a)))
        lam_pin = np.asarray(data.lambda_c)
        ours = np.asarray(lam)[_rows_to_pin(cs.types)]
        # Pinocchio's lambda_c of a LOCAL_WORLD_ALIGNED / LOCAL contact is in that frame too
        err_l = np.max(np.abs(ours - lam_pin)) / max(1.0, np.max(np.abs(lam_pin)))
        assert err_a <= RTOL and err_l <= RTOL, (robot, kind, seed, err_a, err_l)


def _pin_solver(pm, cms):
    cds = pin.StdVec_RigidConstraintData()
    for cm in cms:
        cds.append(cm.createData())
    data = pm.createData()
    pin.initConstraintDynamics(pm, data, cms, cds)
    return data, cds, pin.ProximalSettings(1e-14, 0.0, 1)


def _central_dq(pm, qp, f, h=1e-6):
    """Central differences of ``f(q)`` (a tuple of arrays) along Pinocchio's tangent space."""
    cols = []
    for k in range(pm.nv):
        e = np.zeros(pm.nv)
        e[k] = h
        plus, minus = f(pin.integrate(pm, qp, e)), f(pin.integrate(pm, qp, -e))
        cols.append([(a - b) / (2 * h) for a, b in zip(plus, minus)])
    return [np.stack(c, axis=1) for c in zip(*cols)]


def _rel(ours, ref):
    return np.max(np.abs(np.asarray(ours) - ref)) / max(1.0, np.max(np.abs(ref)))


#: each kind once, on both bases (every pair compiles two derivative programs)
DERIVATIVE_PAIRS = [("solo12", KINDS[0]), ("solo12", KINDS[2]), ("panda_urdf", KINDS[1]),
                    ("panda_urdf", KINDS[3])]


@pytest.mark.parametrize("robot,kind", _params(
    DERIVATIVE_PAIRS, [f"{r}-{d}d-{f}" for r, (d, f) in DERIVATIVE_PAIRS], fast=2))
def test_derivatives_match_pinocchio(robot, kind):
    """constrained_forward_dynamics_derivatives against computeConstraintDynamicsDerivatives
    and impulse_dynamics_derivatives against computeImpulseDynamicsDerivatives (whose
    ``ddq_dv`` is the velocity jump's, d qd_plus / d qd_minus - 1), to 1e-9. One exception,
    Pinocchio's: with a 6-D LOCAL_WORLD_ALIGNED contact and Kp != 0 its d/dq differs from the
    central differences of its own constraintDynamics (by 0.4-9 %, 4.1.0; exact with Kp = 0),
    so there d/dq is checked against those differences (to 1e-6)."""
    model, pm, pmap = _setup(robot)
    d, ref = kind
    targets = CASES[robot]
    kp, kd = 7.0, 3.0
    q, qd, tau = _state(model, 4)
    cs = C.contacts(model, targets, d, ref, kp=kp, kd=kd, q=_held_at(model, q, targets, 4))
    held = [(np.asarray(cs.rotation[k]), np.asarray(cs.translation[k]))
            for k in range(len(targets))]
    P, rows = pmap.P, _rows_to_pin(cs.types)
    to_pin = lambda i, x: P @ np.asarray(x) @ P.T if i < 3 else np.asarray(x)[rows] @ P.T
    qp, v, t = pmap.q(q), P @ np.asarray(qd), P @ np.asarray(tau)

    cms = _pin_contacts(pm, targets, cs.types, cs.references, kp, kd, held)
    data, cds, settings = _pin_solver(pm, cms)
    pin.constraintDynamics(pm, data, qp, v, t, cms, cds, settings)
    expected = [np.array(x) for x in pin.computeConstraintDynamicsDerivatives(
        pm, data, cms, cds, settings)]
    if (d, ref) == (6, "local_world_aligned"):
        def f(qp):
            a = pin.constraintDynamics(pm, data, qp, v, t, cms, cds, settings).copy()
            return a, np.array(data.lambda_c)
        expected[0], expected[3] = _central_dq(pm, qp, f)
    ours = C.constrained_forward_dynamics_derivatives(model, q, qd, tau, cs)
    tol = [1e-6 if (d, ref) == (6, "local_world_aligned") and i in (0, 3) else RTOL
           for i in range(6)]
    errors = [_rel(to_pin(i, x), e) for i, (x, e) in enumerate(zip(ours, expected))]
    assert all(err <= tol_i for err, tol_i in zip(errors, tol)), (robot, kind, errors)

    restitution = 0.5
    cms = _pin_contacts(pm, targets, cs.types, cs.references, 0.0, 0.0, held)
    data, cds, settings = _pin_solver(pm, cms)
    pin.impulseDynamics(pm, data, qp, v, cms, cds, restitution, settings)
    pin.computeImpulseDynamicsDerivatives(pm, data, cms, cds, restitution, settings)
    expected = [data.ddq_dq, data.ddq_dv + np.eye(pm.nv), data.dlambda_dq, data.dlambda_dv]
    ours = C.impulse_dynamics_derivatives(model, q, qd, cs, restitution)
    errors = [_rel(to_pin(i if i < 2 else i + 1, x), np.asarray(e))
              for i, (x, e) in enumerate(zip(ours, expected))]
    assert max(errors) <= RTOL, (robot, kind, errors)


@pytest.mark.parametrize("robot", ["solo12", "panda_urdf"])
def test_identities_and_inactive_contacts(robot):
    model, _, _ = _setup(robot)
    targets = CASES[robot]
    q, qd, tau = _state(model, 5)
    cs = C.contacts(model, targets, (6,) + (3,) * (len(targets) - 1), "local", kp=2.0, kd=1.0,
                    q=_held_at(model, q, targets, 5))
    qdd, lam = C.constrained_forward_dynamics(model, q, qd, tau, cs)
    J = C.contact_jacobian(model, q, cs)
    gamma = C.contact_drift(model, q, qd, cs)
    assert J.shape == (cs.size, model.nv) and gamma.shape == (cs.size,)
    np.testing.assert_allclose(J @ qdd + gamma, 0.0, atol=1e-9)
    lhs = jaxdyn.mass_matrix(model, q) @ qdd + jaxdyn.bias_forces(model, q, qd)
    np.testing.assert_allclose(lhs, tau + J.T @ lam, atol=1e-9)
    # no active contact: forward_dynamics (by M's sparse factor where forward_dynamics is
    # the ABA: measured within 1.4e-14 relative) and zero forces, exactly
    off = cs.replace(active=jnp.zeros(len(targets), bool))
    qdd0, lam0 = C.constrained_forward_dynamics(model, q, qd, tau, off)
    fd = jaxdyn.forward_dynamics(model, q, qd, tau)
    np.testing.assert_allclose(qdd0, fd, rtol=0, atol=1e-13 * float(jnp.max(jnp.abs(fd))))
    np.testing.assert_array_equal(lam0, 0.0)
    # a batch mixing schedules equals the states one by one
    schedules = jnp.asarray([[True] * len(targets), [False] * len(targets),
                             [True] + [False] * (len(targets) - 1)])
    batched = jax.vmap(lambda a: C.constrained_forward_dynamics(
        model, q, qd, tau, cs.replace(active=a)))(schedules)
    for i, a in enumerate(schedules):  # the same solves, compiled batched: last bits
        one = C.constrained_forward_dynamics(model, q, qd, tau, cs.replace(active=a))
        np.testing.assert_allclose(batched[0][i], one[0], rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(batched[1][i], one[1], rtol=1e-11, atol=1e-11)


def _pin_jacobian(pm, pmap, q, targets, types, refs):
    """Pinocchio's stacked contact Jacobian, in jaxdyn's rows and velocity order."""
    data = pm.createData()
    pin.computeJointJacobians(pm, data, pmap.q(q))
    pin.updateFramePlacements(pm, data)
    rows = []
    for t, d, ref in zip(targets, types, refs):
        frame = (pin.ReferenceFrame.LOCAL if ref == "local"
                 else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        Jf = pin.getFrameJacobian(pm, data, pm.getFrameId(t), frame) @ pmap.P  # ours: v
        rows.append(Jf[:3] if d == 3 else np.concatenate([Jf[3:], Jf[:3]]))
    return np.concatenate(rows)


@pytest.mark.parametrize("robot", ["solo12", "panda_urdf"])
def test_jacobian_impulse_and_kkt_inverse_match_pinocchio(robot):
    model, pm, pmap = _setup(robot)
    targets = CASES[robot]
    types = (3,) * len(targets) if robot == "solo12" else (6,)
    q, qd, _ = _state(model, 7)
    cs = C.contacts(model, targets, types, "local_world_aligned")
    J = np.asarray(C.contact_jacobian(model, q, cs))
    np.testing.assert_allclose(J, _pin_jacobian(pm, pmap, q, targets, types, cs.references),
                               atol=1e-12)
    J_pin = J[_rows_to_pin(types)] @ pmap.P.T   # Pinocchio's rows and velocity order
    data = pm.createData()
    for r in (0.0, 0.5):
        qd_plus, impulse = C.impulse_dynamics(model, q, qd, cs, restitution=r)
        v = pin.impulseDynamics(pm, data, pmap.q(q), pmap.P @ np.asarray(qd), J_pin, r, 0.0)
        np.testing.assert_allclose(pmap.P @ np.asarray(qd_plus), v, rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(np.asarray(impulse)[_rows_to_pin(types)], data.impulse_c,
                                   rtol=RTOL, atol=RTOL)
        np.testing.assert_allclose(J @ qd_plus, -r * (J @ qd), atol=1e-9)
    K = np.asarray(C.kkt_inverse(model, q, cs))
    K_pin = pin.computeKKTContactDynamicMatrixInverse(pm, data, pmap.q(q), J_pin)
    # ours: [[M, J^T], [J, 0]] in (v, rows); map into Pinocchio's (v, rows) order
    n, m = model.nv, cs.size
    perm = np.zeros((n + m, n + m))
    perm[:n, :n] = pmap.P
    perm[n:, n:] = np.eye(m)[_rows_to_pin(types)]
    np.testing.assert_allclose(perm @ K @ perm.T, K_pin, rtol=1e-8, atol=1e-8)


def test_derivatives_against_central_differences_and_float32():
    model, _, _ = _setup("solo12")
    targets = CASES["solo12"]
    q, qd, tau = _state(model, 9)
    cs = C.contacts(model, targets, 3, "local_world_aligned", kp=5.0, kd=2.0,
                    q=_held_at(model, q, targets, 9))
    f = lambda qd, tau: jnp.concatenate(C.constrained_forward_dynamics(model, q, qd, tau, cs))
    Jqd, Jtau = jax.jacfwd(f, argnums=(0, 1))(qd, tau)
    eps = 1e-6
    for k in range(0, model.nv, 5):
        e = jnp.zeros(model.nv).at[k].set(eps)
        np.testing.assert_allclose((f(qd + e, tau) - f(qd - e, tau)) / (2 * eps), Jqd[:, k],
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose((f(qd, tau + e) - f(qd, tau - e)) / (2 * eps), Jtau[:, k],
                                   rtol=1e-6, atol=1e-6)
    g = jax.grad(lambda tau: jnp.sum(f(qd, tau) ** 2))(tau)
    np.testing.assert_allclose(g, 2 * Jtau.T @ f(qd, tau), rtol=1e-9)
    # float32 within the envelope of the other float32 tests
    m32 = model.astype(np.float32)
    cs32 = jax.tree_util.tree_map(lambda x: x.astype(np.float32) if x.dtype == np.float64
                                  else x, cs)
    out32 = C.constrained_forward_dynamics(m32, q.astype(np.float32), qd.astype(np.float32),
                                           tau.astype(np.float32), cs32)
    out64 = C.constrained_forward_dynamics(model, q, qd, tau, cs)
    d32 = C.constrained_forward_dynamics_derivatives(
        m32, q.astype(np.float32), qd.astype(np.float32), tau.astype(np.float32), cs32)
    d64 = C.constrained_forward_dynamics_derivatives(model, q, qd, tau, cs)
    for a, b in zip(out32 + d32, out64 + d64):
        assert a.dtype == np.float32
        np.testing.assert_allclose(a, b, rtol=2e-3, atol=2e-3 * float(jnp.max(jnp.abs(b))))


LOOPS = [("solo12", "FL_FOOT", "HR_FOOT", k) for k in KINDS] + [
    ("panda_urdf", "panda_hand", "panda_link1", KINDS[0]),
    ("panda_urdf", "panda_hand", "panda_link1", KINDS[2])]


@pytest.mark.parametrize("robot,target,other,kind", _params(
    LOOPS, [f"{r}-{d}d-{f}" for r, _, _, (d, f) in LOOPS], fast=2))
def test_loop_closures_match_pinocchio(robot, target, other, kind):
    """A contact between two moving frames (Pinocchio's RigidConstraintModel with joint2 != 0:
    a loop through the base, or along one chain), with an offset and Baumgarte gains:
    the Jacobian, qdd and lam to 1e-9; on Solo12 with 3-D LOCAL also the derivatives."""
    model, pm, pmap = _setup(robot)
    d, ref = kind
    q, qd, tau = _state(model, 1)
    offset = np.array([0.01, -0.02, 0.03])
    cs = C.contacts(model, target, d, ref, kp=7.0, kd=3.0, q=_held_at(model, q, [target], 1),
                    others=other, offsets=offset)
    f1, f2 = pm.frames[pm.getFrameId(target)], pm.frames[pm.getFrameId(other)]
    kind_pin = pin.ContactType.CONTACT_3D if d == 3 else pin.ContactType.CONTACT_6D
    frame = (pin.ReferenceFrame.LOCAL if ref == "local"
             else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    cm = pin.RigidConstraintModel(
        kind_pin, pm, f1.parentJoint, f1.placement * pin.SE3(np.eye(3), offset), f2.parentJoint,
        f2.placement * pin.SE3(np.asarray(cs.rotation[0]), np.asarray(cs.translation[0])), frame)
    gains = cm.m_baumgarte_parameters
    gains.Kp, gains.Kd = 7.0, 3.0
    cm.setBaumgarteCorrectorParameters(gains)
    cms = pin.StdVec_RigidConstraintModel()
    cms.append(cm)
    data, cds, settings = _pin_solver(pm, cms)
    P, rows = pmap.P, _rows_to_pin(cs.types)
    a = pin.constraintDynamics(pm, data, pmap.q(q), P @ np.asarray(qd), P @ np.asarray(tau), cms,
                               cds, settings)
    qdd, lam = C.constrained_forward_dynamics(model, q, qd, tau, cs)
    assert _rel(P @ np.asarray(qdd), a) <= RTOL
    assert _rel(np.asarray(lam)[rows], np.asarray(data.lambda_c)) <= RTOL
    J = np.asarray(C.contact_jacobian(model, q, cs))[rows] @ P.T
    assert _rel(J, pin.getConstraintJacobian(pm, data, cm, cds[0])) <= RTOL
    if (robot, kind) == ("solo12", KINDS[1]):
        expected = pin.computeConstraintDynamicsDerivatives(pm, data, cms, cds, settings)
        ours = C.constrained_forward_dynamics_derivatives(model, q, qd, tau, cs)
        for i, (x, e) in enumerate(zip(ours, expected)):
            x = P @ np.asarray(x) @ P.T if i < 3 else np.asarray(x)[rows] @ P.T
            assert _rel(x, np.asarray(e)) <= RTOL, i


FOUR_BAR = """<mujoco model="four_bar">
  <option timestep="0.001" integrator="RK4"/>
  <worldbody>
    <body name="crank">
      <joint name="j1" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.01" mass="0.2"/>
      <body name="coupler" pos="0.2 0 0" quat="0.9659258 0 0.2588190 0">
        <joint name="j2" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0.4" size="0.01" mass="0.4"/>
        <body name="rocker" pos="0.1 0 0.4">
          <joint name="j3" axis="0 1 0"/>
          <geom type="capsule" fromto="0 0 0 0.3 0 -0.4" size="0.01" mass="0.3"/>
        </body>
      </body>
    </body>
  </worldbody>
  <equality>
    <connect name="ground_pin" body1="rocker" body2="world" anchor="0.3 0 -0.4"
             solref="0.005 1"/>
    <weld name="lock" body1="coupler" body2="crank" active="false"/>
  </equality>
</mujoco>"""


@pytest.mark.slow  # make test-fast: its kind is checked by the tests above
def test_mujoco_loop_closures(tmp_path):
    """A four-bar linkage from MJCF: its connect constraint keeps the loop closed (to 1e-6 m
    over 1 s of RK4 while the crank turns twice; 1 m apart without it) and follows MuJoCo's
    own soft-constraint simulation within 0.02 rad; its weld, when active, locks the
    coupler to the crank (a redundant set: 9 rows for 3 dof)."""
    mujoco = pytest.importorskip("mujoco")
    path = tmp_path / "four_bar.xml"
    path.write_text(FOUR_BAR)
    with pytest.warns(UserWarning, match="2 equality constraint"):
        model = jaxdyn.load_mjcf(str(path), dtype=np.float64)
    cs = C.mujoco_equalities(model, str(path))
    assert (cs.targets, cs.others, cs.types) == (("rocker", "coupler"), (None, "crank"), (3, 6))
    assert cs.active.tolist() == [True, False]
    mj = mujoco.MjModel.from_xml_path(str(path))
    q0, qd0 = jnp.asarray(mj.qpos0), jnp.zeros(3)
    # both hold at qpos0 (the weld's relpose has a 30 degree rotation): no Baumgarte pull
    np.testing.assert_allclose(C.contact_drift(model, q0, qd0, cs), 0.0, atol=1e-12)
    T, tau = 1000, np.array([0.3, 0.0, 0.0])
    R_tip = lambda q: C.target_placement(model, q, "rocker")
    tip = jax.vmap(lambda q: R_tip(q)[1] + R_tip(q)[0] @ jnp.array([0.3, 0.0, -0.4]))
    closure = {}
    for name, c in (("held", cs), ("free", None)):
        qs, _ = jaxdyn.rollout(model, q0, qd0, jnp.tile(tau, (T, 1)), 1e-3, "rk4", contacts=c)
        closure[name] = float(jnp.abs(tip(qs) - cs.translation[0]).max())  # MuJoCo's anchor2
        if c is not None:
            held = np.asarray(qs[1:])
    assert closure["held"] < 1e-6 and closure["free"] > 0.5, closure
    data = mujoco.MjData(mj)
    data.qfrc_applied[:] = tau
    steps = []
    for _ in range(T):
        mujoco.mj_step(mj, data)
        steps.append(data.qpos.copy())
    steps = np.asarray(steps)
    assert np.ptp(steps[:, 0]) > 10.0  # the crank turns about twice
    assert np.abs(held - steps).max() < 0.02
    locked = cs.replace(active=jnp.asarray([True, True]))
    qs, _ = jaxdyn.rollout(model, q0, qd0, jnp.tile(tau, (200, 1)), 1e-3, "rk4",
                           contacts=locked)
    assert bool(jnp.all(jnp.isfinite(qs)))
    assert float(jnp.abs(qs[:, 1] - q0[1]).max()) < 1e-6
    mj.eq_type[1] = mujoco.mjtEq.mjEQ_JOINT
    with pytest.raises(ValueError, match="'lock' is a mjEQ_JOINT constraint"):
        C.mujoco_equalities(model, mj)


def test_redundant_contacts_give_least_norm_forces():
    """Two 6-D contacts on rigidly joined frames (the Panda's hand and flange: 12 rows of rank
    6, a singular Delassus matrix) without damping: qdd equals Pinocchio's proximal
    constraintDynamics, lam is the least-norm solution, float32 and the derivatives are
    finite (no NaN)."""
    model, pm, pmap = _setup("panda_urdf")
    targets = ("panda_hand", "panda_link8")
    q, qd, tau = _state(model, 3)
    cs = C.contacts(model, targets, 6, "local")
    qdd, lam = C.constrained_forward_dynamics(model, q, qd, tau, cs)
    held = [(np.asarray(cs.rotation[k]), np.asarray(cs.translation[k])) for k in range(2)]
    cms = _pin_contacts(pm, targets, cs.types, cs.references, 0.0, 0.0, held)
    data, cds, _ = _pin_solver(pm, cms)
    a = pin.constraintDynamics(pm, data, pmap.q(q), pmap.P @ np.asarray(qd),
                               pmap.P @ np.asarray(tau), cms, cds,
                               pin.ProximalSettings(1e-12, 1e-6, 1000))
    assert _rel(pmap.P @ np.asarray(qdd), a) <= RTOL
    J = np.asarray(C.contact_jacobian(model, q, cs))
    M = np.asarray(jaxdyn.mass_matrix(model, q))
    a0 = np.asarray(jaxdyn.forward_dynamics(model, q, qd, tau))
    gamma = np.asarray(C.contact_drift(model, q, qd, cs))
    assert np.linalg.matrix_rank(J) == 6
    least_norm = np.linalg.pinv(J @ np.linalg.solve(M, J.T), rcond=1e-10) @ -(gamma + J @ a0)
    np.testing.assert_allclose(lam, least_norm, rtol=1e-6, atol=1e-6 * np.abs(least_norm).max())
    m32 = model.astype(np.float32)
    cs32 = jax.tree_util.tree_map(lambda x: x.astype(np.float32) if x.dtype == np.float64
                                  else x, cs)
    qdd32, _ = C.constrained_forward_dynamics(m32, *(x.astype(np.float32) for x in (q, qd, tau)),
                                              cs32)
    np.testing.assert_allclose(qdd32, qdd, rtol=1e-4, atol=1e-4 * float(jnp.abs(qdd).max()))
    for d in C.constrained_forward_dynamics_derivatives(model, q, qd, tau, cs):
        assert bool(jnp.all(jnp.isfinite(d)))


def test_bad_input_is_a_clear_error():
    model, _, _ = _setup("panda_urdf")
    with pytest.raises(jaxdyn.UnknownNameError, match="panda_hnd"):
        C.contacts(model, "panda_hnd")
    with pytest.raises(ValueError, match="type 4 is not one of"):
        C.contacts(model, "panda_hand", 4)
    with pytest.raises(ValueError, match="reference 'world' is not one of"):
        C.contacts(model, "panda_hand", 3, "world")
    with pytest.raises(ValueError, match="2 types for 1 targets"):
        C.contacts(model, "panda_hand", (3, 6))


def test_impact_derivative_rule_equals_the_matrices():
    """``jax.jacfwd`` of ``impulse_dynamics`` (its implicit-function rule) equals
    ``impulse_dynamics_derivatives`` (checked against Pinocchio above), and ``jax.grad``
    transposes it; a 3-D and a 6-D contact, restitution 0.5."""
    model, _, _ = _setup("solo12")
    q, qd, _ = _state(model, 2)
    cs = C.contacts(model, CASES["solo12"], (3, 6), ("local_world_aligned", "local"))
    matrices = C.impulse_dynamics_derivatives(model, q, qd, cs, 0.5)
    f = lambda dq, qd: C.impulse_dynamics(
        model, jaxdyn.integrate_configuration(model, q, dq, 1.0), qd, cs, 0.5)
    (dv_dq, dv_dqd), (di_dq, di_dqd) = jax.jacfwd(f, argnums=(0, 1))(jnp.zeros(model.nv), qd)
    for ours, ref in zip((dv_dq, dv_dqd, di_dq, di_dqd), matrices):
        np.testing.assert_allclose(ours, ref, rtol=1e-10, atol=1e-10 * float(jnp.abs(ref).max()))
    impulse = C.impulse_dynamics(model, q, qd, cs, 0.5)[1]
    g = jax.grad(lambda qd: jnp.sum(C.impulse_dynamics(model, q, qd, cs, 0.5)[1] ** 2))(qd)
    np.testing.assert_allclose(g, 2 * di_dqd.T @ impulse, rtol=1e-10, atol=1e-10)


def test_checked_names_a_nan_in_contact_dynamics():
    """NaN inputs give NaN (never finite wrong values), and ``jaxdyn.checked`` names them, in
    the constrained dynamics and in a contact rollout."""
    model = jaxdyn.robots.panda(np.float64)
    q = jaxdyn.neutral_configuration(model)
    cs = C.contacts(model, "panda_link7", 3, q=q)
    zero = jnp.zeros(model.nv)
    qdd, lam = C.constrained_forward_dynamics(model, q.at[0].set(jnp.nan), zero, zero, cs)
    assert bool(jnp.all(jnp.isnan(qdd))) and bool(jnp.all(jnp.isnan(lam)))
    with pytest.raises(ValueError, match="`q` holds a non-finite value"):
        jaxdyn.checked(C.constrained_forward_dynamics)(model, q.at[0].set(jnp.nan), zero, zero,
                                                       cs)
    taus = jnp.zeros((20, model.nv)).at[5, 2].set(jnp.nan)
    with pytest.raises(ValueError, match="`taus` holds a non-finite value"):
        jaxdyn.checked(jaxdyn.rollout)(model, q, zero, taus, 1e-3, contacts=cs)


@pytest.mark.slow
def test_batched_jacobian_of_impacts_does_not_hang(tmp_path):
    """``jax.jit(jax.vmap(jax.jacfwd(impulse_dynamics)))`` in q and qd on Solo12's four feet:
    through LAPACK's Cholesky its second call hung (jaxlib 0.10.2); run in a subprocess with a
    time limit, so a hang fails the test instead of the suite."""
    import subprocess
    import sys
    import textwrap

    script = tmp_path / "impacts.py"
    script.write_text(textwrap.dedent("""
        import jax, jax.numpy as jnp
        import jaxdyn
        from jaxdyn import contacts as C
        path = jaxdyn.robots.example_robot_data_path("solo_description/robots/solo12.urdf")
        model = jaxdyn.load_urdf(path, floating_base=True)
        cs = C.contacts(model, ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"), 3)
        keys = jax.random.split(jax.random.PRNGKey(0), 120)
        Q = jax.vmap(lambda k: jaxdyn.random_configuration(model, k))(keys)
        QD = jax.random.normal(jax.random.PRNGKey(1), (120, model.nv))
        def f(q, dq, qd):
            q = jaxdyn.integrate_configuration(model, q, dq, 1.0)
            return C.impulse_dynamics(model, q, qd, cs)[0]
        jac = jax.jit(jax.vmap(lambda q, qd: jax.jacfwd(
            lambda dq, qd: f(q, dq, qd), argnums=(0, 1))(jnp.zeros(model.nv), qd)))
        for _ in range(3):
            jax.block_until_ready(jac(Q, QD))
        print("ok")
    """))
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True,
                         timeout=240)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-2000:]


@pytest.mark.slow  # make test-fast: its kind is checked by the tests above
def test_implicit_derivatives_equal_autodiff_through_the_solve():
    """The custom JVP (implicit function theorem on the two residuals) against JAX's forward
    and reverse mode through the plain computation, in q, qd, tau, the masses, kp, damping;
    one contact active, one not (the other test has both active)."""
    model, _, _ = _setup("solo12")
    targets = CASES["solo12"]
    q, qd, tau = _state(model, 11)
    cs = C.contacts(model, targets, (6, 3), ("local", "local_world_aligned"), kp=4.0, kd=1.5,
                    q=_held_at(model, q, targets, 11))
    c = cs.replace(active=jnp.asarray([True, False]))

    def both(f):
        return lambda q, qd, tau, mass, kp, damping: jnp.concatenate(f(
            model.replace(mass=mass), q, qd, tau, c.replace(kp=kp), damping))

    args = (q, qd, tau, model.mass, c.kp, 0.01)
    ours = jax.jit(jax.jacfwd(both(C.constrained_forward_dynamics), argnums=range(6)))(*args)
    ref = jax.jit(jax.jacfwd(both(C._constrained), argnums=range(6)))(*args)
    for a, b in zip(ours, ref):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * float(jnp.max(jnp.abs(b))))
    loss = lambda f: lambda *x: jnp.sum(both(f)(*x) ** 2)
    g_ours = jax.jit(jax.grad(loss(C.constrained_forward_dynamics), argnums=range(6)))(*args)
    g_ref = jax.jit(jax.grad(loss(C._constrained), argnums=range(6)))(*args)
    for a, b in zip(g_ours, g_ref):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8 * float(jnp.max(jnp.abs(b))))


@pytest.mark.slow  # make test-fast: its kind is checked by the tests above
def test_rollout_holds_contacts_and_impacts_at_activation():
    """Solo12 with all four feet held (Baumgarte), feet at rest at the start: a rollout keeps
    them where they were held; with a schedule, a foot that becomes active stops
    (its velocity is zero after the impact) and the step equals ``step`` by hand."""
    model, _, _ = _setup("solo12")
    feet = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
    q0, qd0, _ = _state(model, 13)
    qd0 = 0.3 * qd0
    cs = C.contacts(model, feet, 3, kp=100.0, kd=20.0, q=q0)
    T, dt = 50, 1e-3
    taus = jnp.zeros((T, model.nv))
    method = "semi_implicit_euler_explicit_damping"
    held0 = C.impulse_dynamics(model, q0, qd0, cs)[0]  # feet at rest to start
    qs, qds = jaxdyn.rollout(model, q0, held0, taus, dt, method, contacts=cs)
    drift = max(float(jnp.linalg.norm(C.target_placement(model, qs[-1], f)[1]
                                      - C.target_placement(model, q0, f)[1])) for f in feet)
    assert drift < 1e-3, drift
    # schedule: FL held from step 10 on; the others never
    schedule = jnp.zeros((T, 4), bool).at[10:, 0].set(True)
    off = cs.replace(active=jnp.zeros(4, bool))
    qs, qds = jaxdyn.rollout(model, q0, qd0, taus, dt, method, contacts=off,
                             schedule=schedule)
    q10, qd10 = qs[10], qds[10]
    qd_hit = C.impulse_dynamics(model, q10, qd10, cs.replace(active=schedule[10]))[0]
    v_foot = jaxdyn.frame_velocity(model, q10, qd_hit, "FL_FOOT")[3:]
    np.testing.assert_allclose(v_foot, 0.0, atol=1e-10)
    q11, qd11 = jaxdyn.step(model, q10, qd_hit, taus[10], dt, method,
                            contacts=cs.replace(active=schedule[10]))
    np.testing.assert_allclose(qs[11], q11, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(qds[11], qd11, rtol=1e-12, atol=1e-12)
    # before step 10 it is the free rollout
    free, _ = jaxdyn.rollout(model, q0, qd0, taus[:10], dt, method)
    np.testing.assert_allclose(qs[:11], free, rtol=1e-12, atol=1e-12)
    # gradients flow through the contact rollout
    g = jax.grad(lambda tau: jnp.sum(jaxdyn.rollout(model, q0, qd0, tau, dt, method,
                                                    contacts=off, schedule=schedule)[0][-1]))(
        taus)
    assert np.all(np.isfinite(g)) and float(jnp.abs(g).max()) > 0


def test_implicit_damping_step_with_contacts():
    """The default method (MuJoCo's Euler: damping implicit in M + dt D) with contacts: its
    accelerations obey (M + dt D) qdd = tau - D qd - h + Jc^T lam and Jc qdd + gamma = 0; with
    no damping it is the explicit-damping step; a stiffly damped Solo12 stays standing."""
    model, _, _ = _setup("solo12")
    feet = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
    q, qd, tau = _state(model, 5)
    cs = C.contacts(model, feet, 3, q=q)
    dt = 1e-3
    explicit = "semi_implicit_euler_explicit_damping"
    undamped = model.replace(damping=jnp.zeros_like(model.damping))
    for a, b in zip(jaxdyn.step(undamped, q, qd, tau, dt, contacts=cs),
                    jaxdyn.step(undamped, q, qd, tau, dt, explicit, contacts=cs)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)
    damped = model.replace(damping=jnp.full_like(model.damping, 50.0))
    M = jaxdyn.mass_matrix(damped, q) + dt * jnp.diag(damped.damping)
    free = jnp.linalg.solve(M, tau - damped.damping * qd - jaxdyn.bias_forces(damped, q, qd))
    qdd, lam = C.constrain(damped, q, qd, free, M, cs)
    J = C.contact_jacobian(damped, q, cs)
    np.testing.assert_allclose(J @ qdd + C.contact_drift(damped, q, qd, cs), 0.0, atol=1e-9)
    np.testing.assert_allclose(M @ qdd, M @ free + J.T @ lam, rtol=1e-10, atol=1e-9)
    # fixed-base arm: the step's velocity update is qd + dt qdd
    panda, _, _ = _setup("panda_urdf")
    qp, qdp, taup = _state(panda, 6)
    panda = panda.replace(damping=jnp.full_like(panda.damping, 30.0))
    hand = C.contacts(panda, "panda_hand", 6, q=qp)
    Mp = jaxdyn.mass_matrix(panda, qp) + dt * jnp.diag(panda.damping)
    free = jnp.linalg.solve(Mp, taup - panda.damping * qdp - jaxdyn.bias_forces(panda, qp, qdp))
    _, qd_next = jaxdyn.step(panda, qp, qdp, taup, dt, contacts=hand)
    np.testing.assert_allclose(qd_next, qdp + dt * C.constrain(panda, qp, qdp, free, Mp, hand)[0],
                               rtol=1e-10, atol=1e-10)
    # stiff damping (d dt / m far above the explicit limit): standing still, feet held
    stand = jaxdyn.neutral_configuration(model)
    held = C.contacts(model, feet, 3, kp=100.0, kd=20.0, q=stand)
    stiff = model.replace(damping=jnp.full_like(model.damping, 1e4))
    qs, _ = jaxdyn.rollout(stiff, stand, jnp.zeros(model.nv), jnp.zeros((100, model.nv)), dt,
                           contacts=held)
    assert bool(jnp.all(jnp.isfinite(qs)))
    assert float(jnp.abs(qs[-1] - stand).max()) < 1e-2
