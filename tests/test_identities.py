"""Identities that need no other library: FD(ID) round trips, M from RNEA, term sums,
external forces, symmetric positive-definite M, configuration integration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, random_state, robots, stacked_states

import jaxdyn


def _everything(model, q, qd, qdd, f_ext):
    tau = jaxdyn.inverse_dynamics(model, q, qd, qdd)
    tau_ext = jaxdyn.inverse_dynamics(model, q, qd, qdd, f_ext)
    M = jaxdyn.mass_matrix(model, q)
    zero = jnp.zeros_like(qd)
    return {
        "tau": tau,
        "M": M,
        "h": jaxdyn.bias_forces(model, q, qd),
        "h_ext": jaxdyn.bias_forces(model, q, qd, f_ext),
        "c": jaxdyn.coriolis_forces(model, q, qd),
        "g": jaxdyn.gravity_forces(model, q),
        "fd_aba": jaxdyn.forward_dynamics(model, q, qd, tau),
        "fd_chol": jaxdyn.forward_dynamics_cholesky(model, q, qd, tau),
        "fd_aba_ext": jaxdyn.forward_dynamics(model, q, qd, tau_ext, f_ext),
        "fd_chol_ext": jaxdyn.forward_dynamics_cholesky(model, q, qd, tau_ext, f_ext),
        # Columns of M from RNEA with zero velocity and gravity: ID(e_j) - ID(0).
        "M_from_rnea": jax.vmap(lambda e: jaxdyn.inverse_dynamics(model, q, zero, e))(
            jnp.eye(model.nv, dtype=qd.dtype)).T - jaxdyn.gravity_forces(model, q)[:, None],
    }


@pytest.fixture(scope="module")
def results():
    """One compile per (model, dtype): all quantities for a batch of random states."""
    cache = {}

    def get_results(name, dtype):
        if (name, dtype) not in cache:
            model = get(name, dtype)
            q, qd, qdd, _ = stacked_states(model, range(4), dtype)
            f_ext = jnp.asarray(np.random.default_rng(5).normal(size=(4, model.nbodies, 6)), dtype)
            out = jax.jit(jax.vmap(_everything, in_axes=(None, 0, 0, 0, 0)))(model, q, qd, qdd,
                                                                           f_ext)
            cache[name, dtype] = (model, (q, qd, qdd, f_ext), jax.device_get(out))
        return cache[name, dtype]

    return get_results


def _loose(dtype):
    """float32 solves amplify rounding by cond(M); compare accelerations at 1e-3."""
    return 1e-3 if dtype == np.float32 else 1e-9


@pytest.mark.parametrize("name", robots("small"))
def test_forward_inverse_round_trip(results, name, dtype):
    model, (q, qd, qdd, _), out = results(name, dtype)
    for b in range(q.shape[0]):
        assert_close(out["fd_aba"][b], qdd[b], dtype, rtol=_loose(dtype), what="ABA(ID(qdd))")
        assert_close(out["fd_chol"][b], qdd[b], dtype, rtol=_loose(dtype),
                     what="Cholesky FD(ID(qdd))")
        assert_close(out["fd_aba_ext"][b], qdd[b], dtype, rtol=_loose(dtype),
                     what="ABA(ID(qdd, f_ext), f_ext)")
        assert_close(out["fd_chol_ext"][b], qdd[b], dtype, rtol=_loose(dtype),
                     what="Cholesky FD with f_ext")


@pytest.mark.parametrize("name", robots("small"))
def test_terms_add_up(results, name, dtype):
    model, (q, qd, qdd, _), out = results(name, dtype)
    for b in range(q.shape[0]):
        assert_close(out["M_from_rnea"][b], out["M"][b], dtype, what="M columns from RNEA")
        assert_close(out["tau"][b], out["M"][b] @ np.asarray(qdd[b]) + out["h"][b], dtype,
                     what="tau = M qdd + h")
        assert_close(out["h"][b], out["c"][b] + out["g"][b], dtype, what="h = c + g")


@pytest.mark.parametrize("name", robots("small"))
def test_mass_matrix_symmetric_positive_definite(results, name, dtype):
    model, _, out = results(name, dtype)
    for M in out["M"]:
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M.astype(np.float64)).min() > 0


@pytest.mark.parametrize("name", robots("small", "sample"))
def test_external_force_is_jacobian_transpose(results, name):
    """h(f_ext) = h - J^T f_ext, with J^T f_ext from the virtual work of each body's twist:
    the generalised force of a body wrench F is d(V . F)/d qd (V linear in qd)."""
    model, (q, qd, _, f_ext), out = results(name, np.float64)
    for b in range(q.shape[0]):
        def power(qd_, b=b):
            return jnp.sum(jaxdyn.body_velocities(model, q[b], qd_) * f_ext[b])

        JtF = jax.grad(power)(qd[b])
        np.testing.assert_allclose(out["h_ext"][b], out["h"][b] - JtF, rtol=1e-10, atol=1e-10)


def test_coriolis_is_quadratic_in_velocity():
    model = get("mixed_tree", np.float64)
    q, qd, _, _ = random_state(model, 9)
    c1 = jaxdyn.coriolis_forces(model, q, qd)
    c3 = jaxdyn.coriolis_forces(model, q, 3.0 * qd)
    np.testing.assert_allclose(c3, 9.0 * c1, rtol=1e-10, atol=1e-10)


def test_damping_is_separate_passive_term():
    model = get("mixed_tree", np.float64)
    _, qd, _, _ = random_state(model, 1)
    np.testing.assert_allclose(jaxdyn.joint_damping_forces(model, qd), -model.damping * qd)
    assert float(jnp.max(model.damping)) > 0


def test_integrate_configuration_quaternions_and_consistency():
    """Quaternions stay unit; a small step matches the velocity's body twist; 1-dof joints
    move linearly."""
    model = get("mixed_tree", np.float64)
    q, qd, _, _ = random_state(model, 2)
    q_next = jaxdyn.integrate_configuration(model, q, qd, 0.1)
    for i, jt in enumerate(model.joint_types):
        qi = np.asarray(q_next[model.q_slice(i)])
        if jt == "ball":
            assert abs(np.linalg.norm(qi) - 1) < 1e-12
        elif jt == "free":
            assert abs(np.linalg.norm(qi[3:]) - 1) < 1e-12
        else:
            np.testing.assert_allclose(qi, q[model.q_slice(i)] + 0.1 * qd[model.v_slice(i)])
    # d/dt of the body poses along the integrated path equals the body twists (world-aligned).
    eps = 1e-6
    R0, p0 = jaxdyn.forward_kinematics(model, q)
    R1, p1 = jaxdyn.forward_kinematics(model, jaxdyn.integrate_configuration(model, q, qd, eps))
    V = np.asarray(jaxdyn.body_velocities(model, q, qd))
    for i in range(model.nbodies):
        w_body = np.asarray(R0[i]).T @ (np.asarray(R1[i]) - np.asarray(R0[i])) / eps
        np.testing.assert_allclose([w_body[2, 1], w_body[0, 2], w_body[1, 0]], V[i, :3],
                                   atol=1e-5)
        v_body = np.asarray(R0[i]).T @ (np.asarray(p1[i]) - np.asarray(p0[i])) / eps
        np.testing.assert_allclose(v_body, V[i, 3:], atol=1e-5)


def test_tree_strategies_agree():
    """Every way of walking the tree gives the same numbers. The strategy is a static option
    of the model (jaxdyn.compute), so each is its own compiled program, and the jaxpr shows
    that the strategy really changed (a scan or not)."""
    from jaxdyn import tree

    model = get("mixed_tree", np.float64)
    q, qd, qdd, tau = random_state(model, 3)
    results = {}
    for strategy in tree.STRATEGIES:
        m = model.with_compute(strategy=strategy)
        jaxpr = str(jax.make_jaxpr(jaxdyn.inverse_dynamics)(m, q, qd, qdd))
        assert ("scan[" in jaxpr) == (strategy == "scan"), strategy
        results[strategy] = [np.asarray(f) for f in (
            jaxdyn.inverse_dynamics(m, q, qd, qdd), jaxdyn.mass_matrix(m, q),
            jaxdyn.forward_dynamics(m, q, qd, tau))]
    with pytest.raises(ValueError, match="unknown tree strategy 'sideways'"):
        model.with_compute(strategy="sideways")
    for strategy in tree.STRATEGIES:
        for a, b in zip(results["scan"], results[strategy]):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, err_msg=strategy)


def test_forward_dynamics_routes():
    """``Model.compute``'s ``forward`` option: the ABA and the Cholesky route (M's sparse
    LTL factor) give the same accelerations (float64, a floating and a fixed chain-kernel
    tree, one with ball joints); ``"auto"`` is the ABA, and the jaxpr shows which ran (the
    factor's square roots)."""
    for name in ("chain_floating", "panda", "mixed_tree"):
        model = get(name, np.float64)
        q, qd, _, tau = random_state(model, 5)
        fd = {r: np.asarray(jaxdyn.forward_dynamics(model.with_compute(forward=r), q, qd, tau))
              for r in ("aba", "cholesky")}
        assert_close(fd["cholesky"], fd["aba"], np.float64, rtol=1e-10, what=name)
    model = get("panda", np.float64)
    q, qd, _, tau = random_state(model, 5)

    def sqrts(m):  # a new function each time: no trace cache
        fd = lambda *a: jaxdyn.forward_dynamics.__wrapped__(*a)
        return str(jax.make_jaxpr(fd)(m, q, qd, tau)).count("sqrt")

    assert sqrts(model) == sqrts(model.with_compute(forward="aba")) == 0
    assert sqrts(model.with_compute(forward="cholesky")) == model.nv
    with pytest.raises(ValueError, match="unknown forward-dynamics route 'lu'"):
        model.with_compute(forward="lu")
