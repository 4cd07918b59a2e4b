"""Integration (jaxdyn.integrators): MuJoCo's own integrators, energy conservation, order of
accuracy, gradients of rollouts against finite differences, vmap, and the discrete inverse
dynamics that trajectory optimisation uses."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, check_derivatives, initial_state, undamped
from models import robots, stacked_states

import jaxdyn
from jaxdyn.integrators import METHODS

#: Rollout length shared by the tests (one compilation per robot, dtype and method).
STEPS = 250


def _energy(model, q, qd):
    return jaxdyn.kinetic_energy(model, q, qd) + jaxdyn.potential_energy(model, q)


# --------------------------------------------------------------------------------------------
# MuJoCo's integrators on a passive swing


@pytest.mark.parametrize("name", robots("swing"))
def test_passive_swing_matches_mujoco(name, dtype):
    """250 steps of 2 ms from a random state without torques (the Panda swings ~2.9 rad):
    ``semi_implicit_euler`` against MuJoCo's Euler and ``rk4`` against MuJoCo's RK4, the same
    robot (to_mjcf), constraints off. Measured in float64: 3e-14 (Euler) and 3e-14 (RK4)."""
    mujoco = pytest.importorskip("mujoco")
    from reference import MujocoMap, disable_constraints_and_passive

    model = undamped(name, dtype)
    mj = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model.astype(np.float64)))
    disable_constraints_and_passive(mj)
    mm = MujocoMap(model, mj)
    q0, qd0 = initial_state(model, seed=3)
    steps, dt = STEPS, 2e-3
    integrators = {"semi_implicit_euler": mujoco.mjtIntegrator.mjINT_EULER,
                   "rk4": mujoco.mjtIntegrator.mjINT_RK4}
    for method, integrator in integrators.items():
        mj.opt.integrator, mj.opt.timestep = integrator, dt
        d = mujoco.MjData(mj)
        d.qpos[:], d.qvel[:] = mm.qpos(q0), mm.qvel(q0, qd0)
        qpos = [d.qpos.copy()]
        for _ in range(steps):
            mujoco.mj_step(mj, d)
            qpos.append(d.qpos.copy())
        q, qd = jax.device_get(jaxdyn.rollout(model, q0, qd0, jnp.zeros((steps, model.nv)), dt,
                                              method=method))
        ours = np.array([mm.qpos(x) for x in q])
        # float32 rounding grows along the chaotic swing; 250 steps keep it below 1e-3
        rtol = 1e-10 if dtype == np.float64 else 2e-3
        assert_close(ours, np.array(qpos), dtype, rtol, what=f"{name} {method} qpos")
        assert_close(mm.qvel(q[-1], qd[-1]), d.qvel, dtype, rtol, what=f"{name} {method} qvel")
        assert np.max(np.abs(ours[-1] - ours[0])) > 0.5, "the robot did not swing"


# --------------------------------------------------------------------------------------------
# Stiff damping: implicit in semi-implicit Euler, as MuJoCo's Euler


def _stiff_arm(floating: bool, dtype=np.float64):
    """A light arm with the damping of real URDFs (the Unitree Z1's: 1-2 N m s/rad against a
    smallest inertia of ~3e-4 kg m^2, time constant ~0.2 ms against dt = 2 ms)."""
    b = jaxdyn.ModelBuilder(gravity=(0, 0, -9.81), source="stiff_arm")
    if floating:
        b.add_body("base", joint="free", mass=2.0, inertia=np.diag([0.02, 0.03, 0.04]),
                   armature=0.05, damping=0.5)
    else:
        b.add_body("base", joint="fixed", mass=2.0, inertia=np.diag([0.02, 0.03, 0.04]))
    axes = [(0, 0, 1), (0, 1, 0), (0, 1, 0), (1, 0, 0)]
    parent = "base"
    for i, axis in enumerate(axes):
        b.add_body(f"l{i}", parent=parent, joint="revolute", axis=axis, xyz=(0, 0, 0.08),
                   mass=0.3, com=(0.02, 0.0, 0.04), inertia=np.diag([3e-4, 3e-4, 2e-4]),
                   damping=(1.0, 2.0, 1.5, 1.0)[i], armature=1e-5)
        parent = f"l{i}"
    return b.build(dtype)


@pytest.mark.parametrize("floating", [False, True])
def test_damped_euler_matches_mujoco(floating):
    """300 steps of 2 ms, random start and torques: semi_implicit_euler equals MuJoCo's Euler
    (implicit damping, default flags, constraints off) to 1e-10, and stays finite, where
    explicit damping (MuJoCo's mjDSBL_EULERDAMP) and RK4 blow up."""
    mujoco = pytest.importorskip("mujoco")
    from reference import MujocoMap

    model = _stiff_arm(floating)
    mj = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model))
    mj.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
    mj.opt.timestep, steps, dt = 2e-3, 300, 2e-3
    mm = MujocoMap(model, mj)
    q0, qd0 = initial_state(model, seed=4, scale=1.0)
    taus = jnp.asarray(np.random.default_rng(4).normal(size=(steps, model.nv)))
    q, qd = jax.device_get(jaxdyn.rollout(model, q0, qd0, taus, dt))
    d = mujoco.MjData(mj)
    d.qpos[:], d.qvel[:] = mm.qpos(q0), mm.qvel(q0, qd0)
    for k in range(steps):
        d.qfrc_applied[:] = np.linalg.solve(mm.T(q[k]).T, np.asarray(taus[k]))
        mujoco.mj_step(mj, d)
        assert_close(mm.qpos(q[k + 1]), d.qpos, np.float64, 1e-10, what=f"qpos step {k}")
        assert_close(mm.qvel(q[k + 1], qd[k + 1]), d.qvel, np.float64, 1e-10,
                     what=f"qvel step {k}")
    assert np.all(np.isfinite(q)) and np.abs(qd).max() < 1e3
    for method in ("semi_implicit_euler_explicit_damping", "rk4"):
        _, qd_x = jaxdyn.rollout(model, q0, qd0, taus, dt, method=method)
        assert not np.all(np.abs(np.asarray(qd_x)) < 1e6), f"{method} did not blow up"


def test_blown_up_rollout_is_reported():
    """Under jaxdyn.checked, a rollout that becomes non-finite raises, naming the output and
    the first bad step; the stable method passes."""
    model = _stiff_arm(False)
    q0, qd0 = initial_state(model, seed=4, scale=1.0)
    taus = jnp.zeros((400, model.nv))
    rollout = jaxdyn.checked(jaxdyn.rollout)
    with pytest.raises(ValueError, match=r"output \d \(q+d?\) of rollout is non-finite: first "
                                         r"at step \d+, coordinate \d"):
        rollout(model, q0, qd0, taus, 2e-3, method="semi_implicit_euler_explicit_damping")
    q, _ = rollout(model, q0, qd0, taus, 2e-3)
    assert np.all(np.isfinite(np.asarray(q)))


def test_implicit_euler_step_gradients():
    """Derivatives of the implicit-damping step with respect to the state, the torques, dt
    and the damping, forward and reverse mode, against central differences (floating)."""
    model = _stiff_arm(True)
    q0, qd0 = initial_state(model, seed=2, scale=0.5)
    tau = jnp.asarray(np.random.default_rng(2).normal(size=model.nv))

    def f(qd, tau, dt, damping):
        m = model.replace(damping=damping)
        q1, qd1 = jaxdyn.step(m, q0, qd, tau, dt)
        return jnp.concatenate([q1, qd1])

    check_derivatives(f, (qd0, tau, jnp.asarray(2e-3), model.damping), rtol=1e-6)


# --------------------------------------------------------------------------------------------
# Energy and order of accuracy


@pytest.mark.parametrize("name", robots("integrators"))
def test_rk4_conserves_energy(name, dtype):
    """No torques, no damping: RK4 with dt = 4 ms over 1 s. The drift of the total energy,
    relative to |K| + |P|, stays below 1e-6 in float64 (measured 2.1e-7 on the Panda, whose
    light wrist is the fast part, and 3e-12 on the mixed tree; 16x less at dt = 2 ms on the
    Panda, fourth order). In float32 it stays below 1e-3 (measured 1.2e-6 and 1.0e-4): on the
    mixed tree that is float32 rounding of q accumulating (it doubles with twice the steps
    over the same time), not the method."""
    model = undamped(name, dtype)
    q0, qd0 = initial_state(model)
    q, qd = jaxdyn.rollout(model, q0, qd0, jnp.zeros((STEPS, model.nv), dtype), 4e-3,
                           method="rk4")
    energy = jax.vmap(lambda q, qd: _energy(model, q, qd))(q, qd)
    scale = float(jnp.abs(jaxdyn.kinetic_energy(model, q0, qd0))
                  + jnp.abs(jaxdyn.potential_energy(model, q0)))
    drift = float(jnp.max(jnp.abs(energy - energy[0]))) / scale
    assert drift < (1e-6 if dtype == np.float64 else 1e-3), f"energy drift {drift:.2e}"
    assert float(jnp.max(jnp.abs(q[-1] - q[0]))) > 0.05, "the robot did not move"


@pytest.mark.parametrize("method, order", [("semi_implicit_euler", 1), ("rk4", 4)])
def test_order_of_accuracy(method, order):
    """Local error of one step, on the floating mixed tree (every joint type): halving dt
    divides it by 2^(order + 1) (4 for Euler, 32 for RK4). The reference is 16 RK4 steps of
    dt / 16. RK4 stays fourth order with ball and free joints because of the dexp^-1 map."""
    model = undamped("mixed_tree", np.float64)
    q0, qd0 = initial_state(model, seed=1, scale=2.0)
    tau = jnp.asarray(np.random.default_rng(0).normal(size=model.nv))

    def local_error(dt):
        q1, qd1 = jaxdyn.step(model, q0, qd0, tau, dt, method=method)
        q_ref, qd_ref = jaxdyn.rollout(model, q0, qd0, jnp.tile(tau, (16, 1)), dt / 16,
                                       method="rk4")
        return float(jnp.linalg.norm(jnp.concatenate([q1 - q_ref[-1], qd1 - qd_ref[-1]])))

    dt = 0.02 if order == 4 else 0.005
    ratio = local_error(dt) / local_error(dt / 2)
    expected = 2.0 ** (order + 1)
    assert 0.7 * expected < ratio < 1.4 * expected, f"error ratio {ratio:.2f}, expected {expected}"


def test_lone_free_body_keeps_its_world_velocity(dtype):
    """A spinning free body in zero gravity: the world-frame linear velocity is constant, the
    position moves on a straight line, the quaternion stays unit, and RK4 keeps the
    rotational energy (Euler's equations) to 1e-9 relative over 1000 steps (float64)."""
    b = jaxdyn.ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_body("box", joint="free", mass=2.0, com=(0.0, 0.0, 0.0),
               inertia=np.diag([0.1, 0.2, 0.3]))
    model = b.build(dtype)
    q0 = jnp.asarray([0.1, 0.2, 0.3, 0.9, 0.1, -0.3, 0.2], dtype)
    q0 = q0.at[3:].set(q0[3:] / jnp.linalg.norm(q0[3:]))
    qd0 = jnp.asarray([1.0, -2.0, 3.0, 0.5, 0.1, -0.2], dtype)  # spinning about all axes
    dt, steps = 1e-3, 1000
    world_v0 = jaxdyn.spatial.quat_to_matrix(q0[3:]) @ qd0[3:]
    rtol = 1e-9 if dtype == np.float64 else 1e-4
    for method in METHODS:
        q, qd = jaxdyn.rollout(model, q0, qd0, jnp.zeros((steps, 6), dtype), dt, method=method)
        world_v = jax.vmap(lambda q, qd: jaxdyn.spatial.quat_to_matrix(q[3:]) @ qd[3:])(q, qd)
        assert_close(world_v, jnp.tile(world_v0, (steps + 1, 1)), dtype, rtol, what="velocity")
        t = dt * jnp.arange(steps + 1)[:, None]
        assert_close(q[:, :3], q0[:3] + t * world_v0, dtype, rtol, what="straight line")
        assert_close(jnp.linalg.norm(q[:, 3:], axis=1), np.ones(steps + 1), dtype, rtol)
        assert float(jnp.max(jnp.abs(qd[:, :3] - qd0[:3]))) > 0.1, "the body does not tumble"
    energy = jax.vmap(lambda q, qd: jaxdyn.kinetic_energy(model, q, qd))(q, qd)  # rk4
    assert_close(energy, jnp.full(steps + 1, energy[0]), dtype, rtol, what="rotational energy")


# --------------------------------------------------------------------------------------------
# vmap (gradients of rollouts: test_rollout_gradients.py)


def test_vmap_over_states_torques_and_models():
    """vmap of rollout over initial states, torque sequences and models (masses scaled) gives
    the rollouts one by one."""
    model = undamped("mixed_tree", np.float64)
    rng = np.random.default_rng(4)
    states = [initial_state(model, seed=s) for s in range(3)]
    q0 = jnp.stack([s[0] for s in states])
    qd0 = jnp.stack([s[1] for s in states])
    taus = jnp.asarray(rng.normal(size=(3, 10, model.nv)))
    models = [model.replace(mass=model.mass * s) for s in (0.8, 1.0, 1.3)]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *models)
    run = lambda m, q, qd, tau: jaxdyn.rollout(m, q, qd, tau, 0.01, method="rk4")
    q, qd = jax.jit(jax.vmap(run))(stacked, q0, qd0, taus)
    for i in range(3):
        qi, qdi = run(models[i], q0[i], qd0[i], taus[i])
        np.testing.assert_allclose(q[i], qi, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(qd[i], qdi, rtol=1e-12, atol=1e-12)
    assert float(jnp.max(jnp.abs(q[0] - q[2]))) > 1e-3, "the models do not differ"


# --------------------------------------------------------------------------------------------
# Discrete inverse dynamics


@pytest.mark.parametrize("method", ["semi_implicit_euler", "semi_implicit_euler_explicit_damping"])
@pytest.mark.parametrize("name", robots("integrators"))
def test_euler_torques_invert_the_rollout(name, method, dtype):
    """euler_torques(rollout(taus)) == taus: the torques that make semi-implicit Euler pass
    through given configurations (damping included, implicit or explicit)."""
    model = undamped(name, dtype).replace(damping=jnp.full(undamped(name, dtype).nv, 0.2, dtype))
    q0, qd0 = initial_state(model, seed=5)
    taus = jnp.asarray(np.random.default_rng(5).normal(size=(STEPS, model.nv)), dtype)
    q, qd = jaxdyn.rollout(model, q0, qd0, taus, 0.01, method=method)
    taus_back, qd_back = jaxdyn.euler_torques(model, q, qd0, 0.01, method=method)
    # float32: velocities are differences of configurations over dt, accelerations over dt^2
    assert_close(taus_back, taus, dtype, 1e-8 if dtype == np.float64 else 0.1, what="tau")
    assert_close(qd_back, qd, dtype, 1e-10 if dtype == np.float64 else 1e-3, what="qd")


def test_trajectory_inverse_dynamics_is_inverse_dynamics_per_sample():
    model = undamped("mixed_tree", np.float64)
    q, qd, qdd, _ = stacked_states(model, range(4), np.float64)
    tau = jaxdyn.trajectory_inverse_dynamics(model, q, qd, qdd)
    for i in range(4):
        np.testing.assert_allclose(tau[i], jaxdyn.inverse_dynamics(model, q[i], qd[i], qdd[i]),
                                   rtol=1e-13, atol=1e-13)


def test_difference_configuration_inverts_integration(dtype):
    """integrate(q0, difference(q0, q1) ...) == q1, for rotations up to ~pi, and a quaternion
    and its negative give the same velocity."""
    model = undamped("mixed_tree", dtype)
    for seed in range(3):
        q0 = jaxdyn.random_configuration(model, jax.random.PRNGKey(seed))
        q1 = jaxdyn.random_configuration(model, jax.random.PRNGKey(seed + 10))
        v = jaxdyn.difference_configuration(model, q0, q1, 0.1)
        back = jaxdyn.integrate_configuration(model, q0, v, 0.1)
        # compare rotations (q and -q are the same): through the velocity between them
        assert_close(jaxdyn.difference_configuration(model, q1, back, 1.0), np.zeros(model.nv),
                     dtype, 1e-10 if dtype == np.float64 else 1e-4, what="round trip")
    flipped = q1
    for i, jt in enumerate(model.joint_types):
        if jt in ("ball", "free"):
            s = model.q_slice(i)
            quat = slice(s.start + 3, s.stop) if jt == "free" else s
            flipped = flipped.at[quat].set(-flipped[quat])
    assert_close(jaxdyn.difference_configuration(model, q0, flipped, 0.1), v, dtype,
                 1e-10 if dtype == np.float64 else 1e-4, what="q and -q")


def test_bad_input_is_named():
    model = undamped("double_pendulum", np.float64)
    q, qd = jnp.zeros(2), jnp.zeros(2)
    with pytest.raises(ValueError, match="unknown integration method 'rk45'"):
        jaxdyn.step(model, q, qd, qd, 0.01, method="rk45")
    with pytest.raises(ValueError, match=r"`taus` must have shape \(T, 2\)"):
        jaxdyn.rollout(model, q, qd, jnp.zeros(2), 0.01)
    with pytest.raises(ValueError, match=r"`f_ext` must have shape"):
        jaxdyn.rollout(model, q, qd, jnp.zeros((5, 2)), 0.01, f_ext=jnp.zeros((4, 2, 6)))
    with pytest.raises(ValueError, match=r"`q` must have shape \(T \+ 1, 2\)"):
        jaxdyn.euler_torques(model, jnp.zeros((1, 2)), qd, 0.01)
    with pytest.raises(ValueError, match=r"`q1` must have shape \(2,\)"):
        jaxdyn.difference_configuration(model, q, jnp.zeros(3), 0.01)
