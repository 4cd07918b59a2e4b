"""Inertial parameters, the regressor, base parameters and the log-Cholesky
parameterisation (jaxdyn.inertial, jaxdyn.regression)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import get, robots, stacked_states

import jaxdyn
from jaxdyn import inertial

ROBOTS = robots("small") + robots("arm")


def _model(name, dtype):
    """The test robot; the Panda with armature and damping (their regressor columns)."""
    if name == "panda":
        return jaxdyn.robots.panda(dtype, armature=0.2, damping=0.5)
    return get(name, dtype)


def _checks(model, q, qd, qdd, coulomb):
    pi = jaxdyn.inertial_parameters(model)
    Y = jaxdyn.regressor(model, q, qd, qdd)
    p = jaxdyn.parameter_vector(model, coulomb)
    n_id = 10 * model.nbodies + model.nv
    dtau_dpi = jax.jacfwd(lambda pi: jaxdyn.inverse_dynamics(
        jaxdyn.with_inertial_parameters(model, pi), q, qd, qdd))(pi)
    return {"Y_id": Y[:, :n_id] @ p[:n_id], "id": jaxdyn.inverse_dynamics(model, q, qd, qdd),
            "Y_full": Y @ p, "Y_bodies": Y[:, :10 * model.nbodies],
            "full": jaxdyn.inverse_dynamics(model, q, qd, qdd) + model.damping * qd
            + coulomb * jnp.sign(qd),
            "dtau_dpi": dtau_dpi.reshape(model.nv, -1)}


_batched = jax.jit(jax.vmap(_checks, in_axes=(None, 0, 0, 0, None)))


@pytest.mark.parametrize("name", ROBOTS)
def test_regressor_reproduces_inverse_dynamics(name, dtype):
    """Y pi == inverse_dynamics (armature included), Y p == ID + viscous + Coulomb friction,
    and d tau / d pi by autodiff == Y's body columns."""
    model = _model(name, dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)
    coulomb = jnp.linspace(0.1, 0.5, model.nv).astype(dtype)
    out = _batched(model, q, qd, qdd, coulomb)
    rtol = 1e-10 if dtype == np.float64 else 2e-5
    for b in range(len(q)):
        assert_close(out["Y_id"][b], out["id"][b], dtype, rtol=rtol, what=f"{name} Y pi")
        assert_close(out["Y_full"][b], out["full"][b], dtype, rtol=rtol,
                     what=f"{name} Y p with friction")
        assert_close(out["Y_bodies"][b], out["dtau_dpi"][b], dtype, rtol=rtol,
                     what=f"{name} Y == d tau / d pi")


@pytest.mark.parametrize("name", ROBOTS)
def test_inertial_parameters_round_trip(name, dtype):
    model = _model(name, dtype)
    pi = jaxdyn.inertial_parameters(model)
    assert pi.shape == (model.nbodies, 10) and pi.dtype == dtype
    back = jaxdyn.with_inertial_parameters(model, pi)
    tol = 1e-14 if dtype == np.float64 else 1e-6
    for field in ("mass", "com", "inertia"):
        np.testing.assert_allclose(getattr(back, field), getattr(model, field), atol=tol,
                                   err_msg=field)
    np.testing.assert_allclose(jaxdyn.inertial_parameters(back), pi, atol=tol)


def test_with_inertial_parameters_checks_shape():
    model = get("planar_2r")
    with pytest.raises(ValueError, match=r"pi must have shape \(2, 10\)"):
        jaxdyn.with_inertial_parameters(model, np.zeros((3, 10)))


def test_base_parameters():
    """W @ p == W_b @ (B p) for any p, on states that did not choose the base."""
    model = _model("mixed_tree", np.float64)
    Yfn = jax.jit(jax.vmap(jaxdyn.regressor, in_axes=(None, 0, 0, 0)))

    def stacked(seeds):
        q, qd, qdd, _ = stacked_states(model, seeds)
        Y = np.asarray(Yfn(model, q, qd, qdd))
        return Y.reshape(-1, Y.shape[-1])

    base = jaxdyn.base_parameters(stacked(range(40)))
    W = stacked(range(100, 120))
    assert 0 < base.rank < W.shape[1]
    assert np.linalg.matrix_rank(base.columns(W)) == base.rank  # the base columns: independent
    for p in np.random.default_rng(0).normal(size=(5, W.shape[1])):
        np.testing.assert_allclose(W @ p, base.columns(W) @ base.base(p), atol=1e-9)
        back = base.full(base.base(p))  # the mapping back: same base parameters, same torques
        np.testing.assert_allclose(base.base(back), base.base(p), atol=1e-12)
        np.testing.assert_allclose(W @ back, W @ p, atol=1e-9)


def test_noise_free_identification_recovers_base_parameters():
    """Least squares on noise-free torques of Fourier trajectories recovers the Panda's base
    parameters (inertial, armature, viscous and Coulomb friction) to 1e-6 relative."""
    import importlib.util
    import os

    spec = importlib.util.spec_from_file_location(
        "sysid", os.path.join(os.path.dirname(__file__), os.pardir, "examples", "sysid.py"))
    sysid = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sysid)
    model, coulomb = sysid.true_robot()
    traj = sysid.fourier_trajectories(jax.random.PRNGKey(1), 6, 60, model.nv,
                                      centre=jnp.asarray(jaxdyn.neutral_configuration(model)))
    tau_true, _ = sysid.measure(model, coulomb, *traj, jax.random.PRNGKey(2))
    W = sysid.stacked_regressor(model, *traj)
    base = jaxdyn.base_parameters(W)
    beta_true = base.base(np.asarray(jaxdyn.parameter_vector(model, coulomb)))
    beta = sysid.least_squares(W, tau_true, base)
    assert np.linalg.norm(beta - beta_true) / np.linalg.norm(beta_true) < 1e-6


def test_log_cholesky(dtype):
    """Every real theta gives a physically consistent body and comes back; every consistent
    body (the mixed tree's) round-trips."""
    thetas = np.random.default_rng(0).normal(size=(20, 10)).astype(dtype)
    pis = jaxdyn.from_log_cholesky(thetas)
    for pi in np.asarray(pis, np.float64):
        assert jaxdyn.is_physically_consistent(pi).ok
    tol = 1e-10 if dtype == np.float64 else 2e-3
    np.testing.assert_allclose(jaxdyn.to_log_cholesky(pis), thetas, atol=tol)
    pi = jaxdyn.inertial_parameters(get("mixed_tree", dtype))
    np.testing.assert_allclose(jaxdyn.from_log_cholesky(jaxdyn.to_log_cholesky(pi)), pi,
                               rtol=1e-10 if dtype == np.float64 else 1e-4, atol=1e-6)
    # The pseudo-inertia is positive definite exactly for these.
    assert np.all(np.linalg.eigvalsh(np.asarray(jax.vmap(inertial.pseudo_inertia)(pis),
                                                np.float64)) > 0)


def test_consistency_report_names_the_failure():
    good = np.asarray(jaxdyn.inertial_parameters(get("mixed_tree")))[0]
    report = jaxdyn.is_physically_consistent(good)
    assert report.ok and report.failures == ()
    negative = good.copy()
    negative[0] = -1.0
    r = jaxdyn.is_physically_consistent(negative)
    assert not r.ok and not r.positive_mass and "mass -1 is not positive" in r.failures[0]
    # A rod whose moments break I1 + I2 >= I3: I_c = diag(1, 1, 3) (positive definite).
    rod = np.asarray(inertial.body_parameters(jnp.float64(1.0), jnp.zeros(3),
                                              jnp.diag(jnp.array([1.0, 1.0, 3.0]))))
    r = jaxdyn.is_physically_consistent(rod)
    assert r.inertia_positive_definite and not r.triangle_inequalities and not r.ok
    assert any("triangle inequality fails" in f for f in r.failures)
    assert not r.pseudo_inertia_positive_definite
    with pytest.raises(ValueError, match=r"shape \(10,\)"):
        jaxdyn.is_physically_consistent(np.zeros(9))


@pytest.mark.slow
def test_contact_parameters_from_a_logged_trajectory(tmp_path):
    """examples/identify_contact.py --quick: a box's friction coefficient, mass and contact
    time constant from its noisy logged motion (0.2 mm), by Levenberg-Marquardt through two
    rollouts with contact: friction and mass to 1 %, the time constant to 3 %, the residuals
    at the noise level."""
    import importlib.util
    import os

    pytest.importorskip("matplotlib")
    path = os.path.join(os.path.dirname(__file__), "..", "examples", "identify_contact.py")
    spec = importlib.util.spec_from_file_location("identify_contact", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    r, paths = example.main(["--quick", "--out", str(tmp_path)])
    assert abs(r["relative_errors"]["friction"]) < 0.01
    assert abs(r["relative_errors"]["mass"]) < 0.01
    assert abs(r["relative_errors"]["timeconst"]) < 0.03
    assert r["residual_rms"] < 1.1 * r["noise"]
    assert r["costs"][-1] < 1e-3 * r["costs"][0]
    assert os.path.getsize(paths[0]) > 1000
