"""Mimic joints in reduced coordinates (jaxdyn.coupling, issue 16) against Pinocchio's
``mimic=True`` models (rnea, crba; FD as M^-1 (tau - h) from them) and against an independent
reduction: the Euler-Lagrange equations of the full model's Lagrangian in the independent
coordinates, by autodiff."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from reference import erd_path

import jaxdyn
from jaxdyn import coupling

pin = pytest.importorskip("pinocchio")

INERTIAL = ('<inertial><origin xyz="{c}"/><mass value="{m}"/><inertia ixx="{i}" iyy="{i2}" '
            'izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>')


def _urdf(chain_of_mimics: bool) -> str:
    links = "".join(f'<link name="{n}">{INERTIAL.format(c=c, m=m, i=i, i2=2 * i)}</link>'
                    for n, c, m, i in [("a", "0 0 0", 1, 1), ("b", "0.1 0 0", 1.2, 0.1),
                                       ("c", "0.1 0.02 0", 0.8, 0.05), ("d", "0.1 0.05 0", 0.5,
                                                                        0.01),
                                       ("e", "0 0 0.1", 0.3, 0.02)])
    lim = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'
    joints = [
        ('j1', 'revolute', 'a', 'b', '0 0 0.1', '0 0 1', ''),
        ('j2', 'revolute', 'b', 'c', '0.3 0 0', '0 1 0',
         '<mimic joint="j1" multiplier="-2" offset="0.3"/>'),
        ('j3', 'prismatic', 'b', 'd', '0 0.2 0', '1 0 0', ''),
        ('j4', 'prismatic', 'b', 'e', '0 -0.2 0', '1 0 0',
         '<mimic joint="j2" multiplier="0.5" offset="-0.1"/>' if chain_of_mimics
         else '<mimic joint="j3" multiplier="-1"/>'),
    ]
    js = "".join(f'<joint name="{n}" type="{t}"><parent link="{p}"/><child link="{c}"/>'
                 f'<origin xyz="{o}"/><axis xyz="{ax}"/>{lim}{extra}</joint>'
                 for n, t, p, c, o, ax, extra in joints)
    return f'<robot name="gripper">{links}{js}</robot>'


def _states(cm, n, seed=0):
    rng = np.random.default_rng(seed)
    return [tuple(rng.uniform(-1, 1, k) for k in (cm.nq, cm.nv, cm.nv, cm.nv)) for _ in range(n)]


def _pinocchio(pm, q, v, a, tau):
    d = pm.createData()
    M = pin.crba(pm, d, q)
    M = np.triu(M) + np.triu(M, 1).T
    h = pin.rnea(pm, d, q, v, np.zeros(pm.nv))
    return {"inverse_dynamics": pin.rnea(pm, d, q, v, a), "mass_matrix": M,
            "forward_dynamics": np.linalg.solve(M, tau - h)}


def _coupled(cm, q, v, a, tau):
    return {"inverse_dynamics": coupling.inverse_dynamics(cm, q, v, a),
            "mass_matrix": coupling.mass_matrix(cm, q),
            "forward_dynamics": coupling.forward_dynamics(cm, q, v, tau)}


@pytest.mark.parametrize("source", ["gripper", "panda"])
def test_coupled_matches_pinocchio_mimic(source, dtype):
    if source == "gripper":
        xml = _urdf(chain_of_mimics=False)
        cm = jaxdyn.load_urdf_string(xml, couple_mimic=True, dtype=dtype)
        pm = pin.buildModelFromXML(xml, mimic=True)
    else:  # the Panda's second finger mimics the first
        path = erd_path("panda_description/urdf/panda.urdf")
        cm = jaxdyn.load_urdf(path, couple_mimic=True, dtype=dtype)
        pm = pin.buildModelFromUrdf(path, mimic=True)
    assert (cm.nq, cm.nv) == (pm.nq, pm.nv) and cm.nv == cm.model.nv - len(cm.followers)
    # Same independent joints in the same order (Pinocchio's mimic joints hold no q).
    order = [pm.names[j] for j in range(1, pm.njoints) if pm.joints[j].nq > 0]
    assert list(cm.joint_names) == order
    for q, v, a, tau in _states(cm, 3):
        ref = _pinocchio(pm, q, v, a, tau)
        cast = [jnp.asarray(x, dtype) for x in (q, v, a, tau)]
        got = _coupled(cm, *cast)
        for what in ref:
            assert_close(got[what], ref[what], dtype, what=f"{source} {what}")


def test_coupled_is_the_reduced_lagrangian():
    """ID in the independent coordinates == Euler-Lagrange of L(q) = L_full(q_full(q),
    G qd) (a chain of mimics: j4 follows j2, which follows j1)."""
    cm = jaxdyn.load_urdf_string(_urdf(chain_of_mimics=True), couple_mimic=True,
                                 dtype=np.float64)
    assert cm.leader[cm.model.joint_names.index("j4")] == cm.model.joint_names.index("j1")
    G = coupling.coupling_matrix(cm)

    def L(q, qd):
        return jaxdyn.lagrangian(cm.model, coupling.expand_configuration(cm, q), G @ qd)

    for q, v, a, tau in _states(cm, 2, seed=1):
        q, v, a, tau = (jnp.asarray(x) for x in (q, v, a, tau))
        dL_dqd = jax.grad(L, 1)
        Mq = jax.jacfwd(dL_dqd, 1)(q, v)
        el = Mq @ a + jax.jacfwd(dL_dqd, 0)(q, v) @ v - jax.grad(L, 0)(q, v)
        assert_close(coupling.inverse_dynamics(cm, q, v, a), el, np.float64, 1e-10)
        assert_close(coupling.mass_matrix(cm, q), Mq, np.float64, 1e-10)
        qdd = coupling.forward_dynamics(cm, q, v, tau)
        assert_close(coupling.inverse_dynamics(cm, q, v, qdd), tau, np.float64, 1e-10)
        # The Jacobian's linear rows (world-aligned) are d(position)/dq through the coupling.
        pos = lambda q: jaxdyn.frame_poses(cm.model, coupling.expand_configuration(cm, q))[1][
            cm.model.frame_names.index("e")]
        J = coupling.frame_jacobian(cm, q, "e")
        assert_close(J[3:], jax.jacfwd(pos)(q), np.float64, 1e-10)


def test_coupled_batches_and_differentiates():
    cm = jaxdyn.load_urdf_string(_urdf(False), couple_mimic=True, dtype=np.float64)
    q, v, a, _ = (np.stack(x) for x in zip(*_states(cm, 4)))
    tau = jax.jit(jax.vmap(coupling.inverse_dynamics, in_axes=(None, 0, 0, 0)))(cm, q, v, a)
    assert_close(tau[2], coupling.inverse_dynamics(cm, q[2], v[2], a[2]), np.float64, 1e-14)
    g = jax.grad(lambda c: jnp.sum(coupling.inverse_dynamics(c, q[0], v[0], a[0]) ** 2))(cm)
    assert np.all(np.isfinite(np.asarray(g.multiplier)))
    assert np.any(np.asarray(g.multiplier) != 0)


def test_coupling_errors(tmp_path):
    good = _urdf(False)
    with pytest.raises(ValueError, match=r"`qd` must have shape \(2,\).*\['j1', 'j3'\]"):
        cm = jaxdyn.load_urdf_string(good, couple_mimic=True)
        coupling.inverse_dynamics(cm, np.zeros(2), np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="not both"):
        jaxdyn.load_urdf_string(good, couple_mimic=True, ignore_mimic=True)
    unknown = good.replace('mimic joint="j1"', 'mimic joint="nope"')
    with pytest.raises(jaxdyn.ModelError, match="leader joint 'nope' \\(of mimic joint 'j2'\\)"
                                                " is not a moving joint"):
        jaxdyn.load_urdf_string(unknown, couple_mimic=True, source="g.urdf")
    loop = good.replace('<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>',
                        '<origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>'
                        '<mimic joint="j2"/>', 1)
    with pytest.raises(jaxdyn.ModelError, match="follow each other in a loop"):
        jaxdyn.load_urdf_string(loop, couple_mimic=True)
