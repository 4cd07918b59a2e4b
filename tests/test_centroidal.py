"""Centroidal dynamics (jaxdyn.centroidal, issue 18) against Pinocchio (centerOfMass,
jacobianCenterOfMass, jacobianSubtreeCenterOfMass, computeCentroidalMap, ccrba, dccrba) on
floating-base robots, and identities: h_G from the bodies' momenta, d h_G / dt = the gravity
wrench for any joint torques, A_G qdd + dA_G qd = d h_G / dt by jvp, the mixed
representation's round trips and power."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, pinocchio_model, random_state, robots
from reference import PinocchioMap

import jaxdyn
from jaxdyn import centroidal

pin = pytest.importorskip("pinocchio")

#: The floating-base robots compared with Pinocchio: the mixed tree (every joint type, through
#: Pinocchio's API), Solo12 and TALOS (URDFs).
ROBOTS = robots("floating", "pinocchio")


@functools.cache
def _robot(name):
    """(jaxdyn model float64, Pinocchio model)."""
    return get(name), pinocchio_model(name)


LIN_ANG = np.array([3, 4, 5, 0, 1, 2])  # Pinocchio's [linear; angular] rows -> jaxdyn's


@pytest.mark.parametrize("name", ROBOTS)
def test_centroidal_quantities_match_pinocchio(name, dtype):
    model64, pm = _robot(name)
    model = model64.astype(dtype)
    pmap = PinocchioMap(model64, pm)
    rtol = 1e-10 if dtype == np.float64 else 2e-5
    for seed in range(2):
        q, qd, _, _ = random_state(model64, seed)
        d = pm.createData()
        qp, vp = pmap.q(q), pmap.v(qd)
        qj, vj = jnp.asarray(q, dtype), jnp.asarray(qd, dtype)
        pin.centerOfMass(pm, d, qp, vp, True)  # subtree centres of mass too
        assert_close(centroidal.center_of_mass(model, qj), d.com[0], dtype, rtol, what="com")
        assert_close(centroidal.center_of_mass_velocity(model, qj, vj), d.vcom[0], dtype, rtol,
                     what="com velocity")
        assert_close(centroidal.total_mass(model), pin.computeTotalMass(pm), dtype, rtol)
        Jc = pin.jacobianCenterOfMass(pm, d, qp)
        assert_close(centroidal.com_jacobian(model, qj), Jc @ pmap.P, dtype, rtol,
                     what="com jacobian")
        for b in (1, model.nbodies // 2, model.nbodies - 1):  # subtrees
            jid = pm.getJointId(model.joint_names[b])
            body = model.body_names[b]
            assert_close(centroidal.center_of_mass(model, qj, body), d.com[jid], dtype, rtol,
                         what=f"subtree com {body}")
            Js = pin.jacobianSubtreeCenterOfMass(pm, d, qp, jid)
            assert_close(centroidal.com_jacobian(model, qj, body), Js @ pmap.P, dtype, rtol,
                         what=f"subtree com jacobian {body}")
        Ag = pin.ccrba(pm, d, qp, vp)[LIN_ANG] @ pmap.P
        assert_close(centroidal.centroidal_momentum_matrix(model, qj), Ag, dtype, rtol,
                     what="A_G")
        assert_close(centroidal.centroidal_momentum(model, qj, vj),
                     np.asarray(d.hg.vector)[LIN_ANG], dtype, rtol, what="h_G")
        Ig = np.asarray(d.Ig.matrix())[np.ix_(LIN_ANG, LIN_ANG)]
        assert_close(centroidal.centroidal_inertia(model, qj), Ig, dtype, rtol, what="I_G")
        dAg = pin.dccrba(pm, d, qp, vp)[LIN_ANG]
        assert_close(centroidal.centroidal_momentum_rate_bias(model, qj, vj), dAg @ vp, dtype,
                     rtol, what="dA_G qd")


@pytest.mark.parametrize("name", ROBOTS)
def test_centroidal_identities(name):
    """h_G is the sum of the bodies' momenta about the centre of mass; A_G qdd + dA_G qd is
    d h_G / dt along the motion (jvp) and, whatever the joint torques, equals the gravity
    wrench about the centre of mass, (0, m g)."""
    model, _ = _robot(name)
    q, qd, _, tau = (jnp.asarray(x) for x in random_state(model, 3))
    c = centroidal.center_of_mass(model, q)
    R, p = jaxdyn.forward_kinematics(model, q)
    v = jaxdyn.body_velocities(model, q, qd)  # body frames
    h = jnp.zeros(6)
    for i in range(model.nbodies):
        w, v_o = R[i] @ v[i, :3], R[i] @ v[i, 3:]  # world axes, at the body origin
        ci = p[i] + R[i] @ model.com[i]
        vc = v_o + jnp.cross(w, ci - p[i])
        Ic = R[i] @ model.inertia[i] @ R[i].T
        h = h + jnp.concatenate([Ic @ w + model.mass[i] * jnp.cross(ci - c, vc),
                                 model.mass[i] * vc])
    assert_close(centroidal.centroidal_momentum(model, q, qd), h, np.float64, 1e-12, what="h_G")

    for i, jt in enumerate(model.joint_types):  # a free joint's forces act from outside
        if jt == "free":
            tau = tau.at[model.v_slice(i)].set(0.0)
    qdd = jaxdyn.forward_dynamics(model, q, qd, tau)
    rate = (centroidal.centroidal_momentum_matrix(model, q) @ qdd
            + centroidal.centroidal_momentum_rate_bias(model, q, qd))
    m = centroidal.total_mass(model)
    assert_close(rate, jnp.concatenate([jnp.zeros(3), m * model.gravity]), np.float64, 1e-9,
                 what="d h_G / dt == gravity wrench")

    def h_along(t):
        q_t = jaxdyn.integrate_configuration(model, q, qd, t)
        return centroidal.centroidal_momentum(model, q_t, qd + t * qdd)

    _, dh = jax.jvp(h_along, (0.0,), (1.0,))
    assert_close(rate, dh, np.float64, 1e-9, what="A_G qdd + dA_G qd == d h_G / dt")
    # A short passive fall: the linear momentum grows by m g t, the angular stays.
    qs, qds = jaxdyn.rollout(model, q, qd, jnp.zeros((50, model.nv)), 1e-3, method="rk4")
    h0, h1 = (centroidal.centroidal_momentum(model, qs[k], qds[k]) for k in (0, -1))
    assert_close(h1 - h0, jnp.concatenate([jnp.zeros(3), m * model.gravity * 0.05]),
                 np.float64, 1e-8, what="momentum over a fall")


def test_mixed_representation():
    model, _ = _robot("mixed_tree")
    q, qd, qdd, tau = (jnp.asarray(x) for x in random_state(model, 4))
    for angular in centroidal.ANGULAR:
        vm = centroidal.to_mixed_velocity(model, q, qd, angular)
        assert_close(centroidal.from_mixed_velocity(model, q, vm, angular), qd, np.float64,
                     1e-14)
        am = centroidal.to_mixed_acceleration(model, q, qd, qdd, angular)
        assert_close(centroidal.from_mixed_acceleration(model, q, qd, am, angular), qdd,
                     np.float64, 1e-14)
        fm = centroidal.to_mixed_force(model, q, tau, angular)
        assert_close(centroidal.from_mixed_force(model, q, fm, angular), tau, np.float64, 1e-14)
        assert abs(float(fm @ vm - tau @ qd)) < 1e-12  # the same power
        # The mixed linear velocity is the world velocity of the base origin; its rate by jvp.
        i = model.joint_types.index("free")
        o = model.v_offsets[i]

        def origin(t, i=i):
            return jaxdyn.forward_kinematics(
                model, jaxdyn.integrate_configuration(model, q, qd + 0.5 * t * qdd, t))[1][i]

        assert_close(vm[o + 3:o + 6], jax.jvp(origin, (0.0,), (1.0,))[1], np.float64, 1e-12)
    with pytest.raises(ValueError, match="angular must be one of"):
        centroidal.to_mixed_velocity(model, q, qd, "local")
    with pytest.raises(jaxdyn.ModelError, match="no body named 'nope'"):
        centroidal.center_of_mass(model, q, "nope")
