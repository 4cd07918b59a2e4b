"""World contact (``jaxdyn.load_scene``, ``collide``, ``world_forward``, ``step``/``rollout``
with ``world=``) against MuJoCo C on the same MJCF, float64, both solving to convergence:
contacts one by one for every pair kind, ``qacc`` and the contact forces of ``mj_forward``,
and whole trajectories of ``mj_step``; against MJX in float32; and bad input.

One compiled program per scene and function (states batched with ``vmap``)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import world_scenes as S

import jaxdyn
from jaxdyn.io.mujoco_state import MujocoMap


def _scene(xml_or_path, **options):
    """(model, world, mj_model, map): the scene in jaxdyn and MuJoCo C, both converged."""
    if xml_or_path.lstrip().startswith("<"):
        mj_model, path = S.compile_scene(xml_or_path)
    else:
        path = xml_or_path
        mj_model = mujoco.MjModel.from_xml_path(path)
    model, world = jaxdyn.load_scene(path)
    S.converged(mj_model)
    world = world.with_options(tolerance=0.0, iterations=200, **options)
    return model, world, mj_model, MujocoMap(model, mj_model)


def _forward(model, world):
    """``world_forward`` jitted and vmapped over states (q, qd, tau)."""
    return jax.jit(jax.vmap(lambda q, qd, tau: jaxdyn.world_forward(model, world, q, qd, tau)))


# --------------------------------------------------------------------------------------------
# mj_forward: contacts one by one, accelerations, contact forces


@pytest.fixture(scope="module")
def pile():
    """The pile of primitives (every pair kind), 400 MuJoCo steps, and jaxdyn's forward at
    seven of them."""
    model, world, m, mm = _scene(S.PILE)
    qpos, qvel = S.mj_trajectory(m, 400)
    picks = [0, 12, 36, 100, 200, 320, 390]
    q = mm.q(qpos[picks])
    qd = mm.qd(q, qvel[picks])
    out = _forward(model, world)(q, qd, np.zeros_like(qd))
    return model, world, m, mm, qpos[picks], qvel[picks], q, qd, out


def _mj_contact_force(m, d, i):
    f = np.zeros(6)
    mujoco.mj_contactForce(m, d, i, f)
    return f


def test_contacts_one_by_one_every_pair_kind(pile):
    model, world, m, mm, qpos, qvel, q, qd, out = pile
    kinds = set()
    for s in range(len(qpos)):
        _, mj_contacts, _, _ = S.mj_forward_at(m, qpos[s], qvel[s])
        c = jax.tree_util.tree_map(lambda x, s=s: x[s], out.contact)
        active = np.flatnonzero(np.asarray(c.active))
        g1, g2 = np.asarray(c.geom1), np.asarray(c.geom2)
        mine = [(int(g1[k]), int(g2[k]), k) for k in active]
        theirs = [x for x in mj_contacts if not x["excluded"]]
        assert len(mine) == len(theirs), f"state {s}: {len(mine)} contacts, MuJoCo {len(theirs)}"
        for x in theirs:
            cands = [k for g1, g2, k in mine if (g1, g2) == x["geom"]]
            assert cands, f"state {s}: no contact for geoms {x['geom']}"
            k = min(cands, key=lambda k: np.abs(np.asarray(c.pos[k]) - x["pos"]).max())
            np.testing.assert_allclose(c.pos[k], x["pos"], atol=1e-10)
            np.testing.assert_allclose(c.dist[k], x["dist"], atol=1e-10)
            np.testing.assert_allclose(c.frame[k], x["frame"], atol=1e-9)
            kinds.add(tuple(sorted(world.geoms.types[g] for g in x["geom"])))
    expected = {("box", "plane"), ("capsule", "plane"), ("cylinder", "plane"), ("mesh", "plane"),
                ("plane", "sphere"), ("sphere", "sphere"), ("capsule", "sphere"),
                ("box", "sphere"), ("cylinder", "sphere"), ("capsule", "capsule"),
                ("box", "capsule"), ("box", "box")}
    assert expected <= kinds, f"pair kinds not seen: {expected - kinds}"


def test_forward_accelerations_and_contact_forces(pile):
    model, world, m, mm, qpos, qvel, q, qd, out = pile
    forces = jax.vmap(type(out).contact_forces)(out)
    for s in range(len(qpos)):
        d = mujoco.MjData(m)
        d.qpos[:], d.qvel[:] = qpos[s], qvel[s]
        mujoco.mj_forward(m, d)
        qacc = mm.qacc(q[s], qd[s], np.asarray(out.qdd[s]))
        np.testing.assert_allclose(qacc, d.qacc, atol=1e-8 * max(1, np.abs(d.qacc).max()))
        c = jax.tree_util.tree_map(lambda x, s=s: x[s], out.contact)
        for i, con in enumerate(d.contact):
            if con.exclude:
                continue
            g1, g2 = np.asarray(c.geom1), np.asarray(c.geom2)
            cands = [k for k in np.flatnonzero(np.asarray(c.active))
                     if (g1[k], g2[k]) == tuple(con.geom)]
            k = min(cands, key=lambda k: np.abs(np.asarray(c.pos[k]) - con.pos).max())
            np.testing.assert_allclose(forces[s, k, :con.dim], _mj_contact_force(m, d, i)[:con.dim],
                                       atol=1e-8, rtol=1e-8)


def test_elliptic_cones_of_every_condim():
    """The pile with elliptic cones: condim 1, 3, 4 and 6 contacts, qacc and forces."""
    model, world, m, mm = _scene(S.PILE, cone="elliptic")
    m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    qpos, qvel = S.mj_trajectory(m, 60)
    q = mm.q(qpos[[20, 60]])
    qd = mm.qd(q, qvel[[20, 60]])
    out = _forward(model, world)(q, qd, np.zeros_like(qd))
    dims = set()
    for s, k in enumerate([20, 60]):
        qacc, contacts, _, _ = S.mj_forward_at(m, qpos[k], qvel[k])
        np.testing.assert_allclose(mm.qacc(q[s], qd[s], np.asarray(out.qdd[s])), qacc,
                                   atol=1e-8 * max(1, np.abs(qacc).max()))
        dims |= {c.dim[i] for c in [out.contact] for i in np.flatnonzero(out.contact.active[s])}
    assert dims == {1, 3, 4, 6}


# --------------------------------------------------------------------------------------------
# mj_step: trajectories


def _rollout_error(xml_or_path, steps, qfrc=None, qvel=None, method="semi_implicit_euler",
                   **options):
    """Max |qpos| and |qvel| differences (MuJoCo's coordinates) after 1 and after ``steps``
    steps of jaxdyn's rollout and MuJoCo's mj_step from the same state under the same
    constant force."""
    model, world, m, mm = _scene(xml_or_path, **options)
    qpos, qv = S.mj_trajectory(m, steps, qfrc=qfrc, qvel=qvel)
    q0 = mm.q(qpos[0])
    qd0 = mm.qd(q0, qv[0])
    tau = np.zeros(model.nv) if qfrc is None else mm.force(q0, qfrc)
    qs, qds = jax.jit(lambda q, qd: jaxdyn.rollout(model, q, qd, jnp.tile(tau, (steps, 1)),
                                                   m.opt.timestep, method, world=world))(q0, qd0)
    qs, qds = np.asarray(qs), np.asarray(qds)
    if qfrc is not None and model.has_floating_base:
        raise NotImplementedError  # a constant tau is a constant qfrc only without free joints
    pos_err = np.abs(mm.qpos(qs) - qpos).max(axis=1)
    vel_err = np.abs(mm.qvel(qs, qds) - qv).max(axis=1)
    return pos_err[1], vel_err[1], pos_err.max(), vel_err.max(), qpos


@pytest.mark.parametrize("scene", ["box", "sphere", "capsule", "ellipsoid"])
def test_resting_rolling_sliding_bodies_follow_mj_step(scene):
    xml = {"box": S.BOX, "sphere": S.SPHERE, "capsule": S.CAPSULE, "ellipsoid": S.ELLIPSOID}[scene]
    vel = {"box": None, "sphere": [0.3, 0.1, 0, 0, 0, 0], "capsule": [0.5, 0.1, 0, 0, 0, 0],
           "ellipsoid": [0.1, 0.0, 0, 0, 2.0, 0.5]}  # dropped tilted, spinning about y
    p1, v1, p, v, qpos = _rollout_error(xml, 200, qvel=vel[scene])
    assert p1 < 1e-8 and v1 < 1e-8
    assert p < 1e-6 and v < 1e-6, (p, v)
    if scene == "capsule":  # slid, then stopped
        assert abs(qpos[-1, 0] - qpos[0, 0]) > 0.01


def test_arm_at_its_joint_limits_with_friction_loss_and_springs():
    """Joint limits (one with a margin and its own solref/solimp), friction loss, a spring
    and damping, the arm pushed by a constant torque into its limits."""
    qfrc = np.array([3.0, -2.0, 1.5])
    p1, v1, p, v, qpos = _rollout_error(S.ARM, 200, qfrc=qfrc)
    assert p1 < 1e-8 and v1 < 1e-8
    assert p < 1e-6 and v < 1e-6, (p, v)
    assert qpos[-1, 0] > 0.49 and qpos[-1, 2] > 0.28  # at j1's limit, j3 within its margin


def test_panda_at_its_joint_limits():
    """The embedded Panda, written to MJCF with its joint ranges and given damping, armature
    and friction loss: torques drive joints 4 and 6 into their limits; 200 steps."""
    panda = jaxdyn.robots.panda(np.float64)
    panda = panda.replace(damping=jnp.full(7, 0.5), armature=jnp.full(7, 0.1))
    xml = jaxdyn.to_mjcf(panda).replace('damping="0.5"', 'damping="0.5" frictionloss="0.2"')
    qfrc = np.array([10.0, 0.0, 0.0, -20.0, 0.0, 15.0, 0.0])
    p1, v1, p, v, qpos = _rollout_error(xml, 200, qfrc=qfrc)
    assert p1 < 1e-8 and v1 < 1e-8
    assert p < 1e-6 and v < 1e-6, (p, v)
    lower, upper = np.asarray(panda.q_lower), np.asarray(panda.q_upper)
    at_limit = (qpos[-1] > upper - 0.05) | (qpos[-1] < lower + 0.05)
    assert at_limit[[3, 5]].all(), qpos[-1]


def test_equality_constraints_follow_mj_step():
    """A closed chain (connect by sites), welds (bodies with a torque scale, one inactive by
    sites, one to the world) and a polynomial joint coupling."""
    p1, v1, p, v, _ = _rollout_error(S.EQUALITY, 300)
    assert p1 < 1e-8 and v1 < 1e-8
    assert p < 1e-6 and v < 1e-6, (p, v)


def test_explicit_damping_and_rk4_follow_mujoco():
    """MuJoCo's Euler without implicit damping, and its RK4, on the arm."""
    qfrc = np.array([3.0, -2.0, 1.5])
    xml = S.ARM.replace('<option timestep="0.002"/>',
                        '<option timestep="0.002"><flag eulerdamp="disable"/></option>')
    assert max(_rollout_error(xml, 100, qfrc=qfrc,
                              method="semi_implicit_euler_explicit_damping")[2:4]) < 1e-7
    xml = S.ARM.replace('<option timestep="0.002"/>',
                        '<option timestep="0.002" integrator="RK4"/>')
    assert max(_rollout_error(xml, 100, qfrc=qfrc, method="rk4")[2:4]) < 1e-7


def test_hopper_falls_onto_the_floor_as_in_mujoco():
    """dm_control's hopper (issue 38's example): limits and plane-capsule contacts; it falls,
    lands on the floor and ends with the knee at its limit, as mj_step has it."""
    p1, v1, p, v, qpos = _rollout_error(S.suite("hopper"), 500)
    assert p1 < 1e-8 and v1 < 1e-8
    assert p < 1e-6 and v < 1e-6, (p, v)
    assert qpos[-1, 1] > -1.0 and abs(qpos[-1, 5] - 2.618) < 1e-2  # on the floor, knee at limit


# --------------------------------------------------------------------------------------------
# MJX (float32)


def test_float32_against_mjx():
    """The sliding capsule: jaxdyn's float32 rollout against ``mjx.step`` in float32 (MJX is
    the JAX peer; on this scene it equals MuJoCo C in float64), and against MuJoCo C."""
    from mujoco import mjx

    m, path = S.compile_scene(S.CAPSULE)
    model, world = jaxdyn.load_scene(path, dtype=np.float32)
    mm = MujocoMap(model, m)
    steps, vel = 150, np.array([0.5, 0.1, 0, 0, 0, 0])
    qpos, qvel = S.mj_trajectory(m, steps, qvel=vel)
    q0 = mm.q(qpos[0])
    qd0 = mm.qd(q0, vel)
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    qs, _ = jax.jit(lambda q, qd: jaxdyn.rollout(model, q, qd, jnp.zeros((steps, 6), jnp.float32),
                                                 m.opt.timestep, world=world))(f32(q0), f32(qd0))
    d = mujoco.MjData(m)
    d.qvel[:] = vel
    to32 = lambda tree: jax.tree_util.tree_map(
        lambda x: x.astype(jnp.float32) if getattr(x, "dtype", None) == jnp.float64 else x, tree)
    mx, dx = to32(mjx.put_model(m)), to32(mjx.put_data(m, d))
    step = jax.jit(lambda d: mjx.step(mx, d))
    mjx_qpos = []
    for _ in range(steps):
        dx = step(dx)
        mjx_qpos.append(np.asarray(dx.qpos, np.float64))
    mine = mm.qpos(np.asarray(qs[1:], np.float64))
    assert np.abs(mine - qpos[1:]).max() < 2e-5
    assert np.abs(mine - np.array(mjx_qpos)).max() < 2e-5


# --------------------------------------------------------------------------------------------
# bad input


def test_bad_input_is_a_clear_error():
    model, world = jaxdyn.load_scene(S.compile_scene(S.BOX)[1])
    other = jaxdyn.robots.panda()
    q, qd = jaxdyn.neutral_configuration(other), jnp.zeros(other.nv)
    with pytest.raises(ValueError, match="another model"):
        jaxdyn.world_forward(other, world, q, qd, qd)
    with pytest.raises(ValueError, match="not both"):
        jaxdyn.step(model, jaxdyn.neutral_configuration(model), jnp.zeros(6), jnp.zeros(6),
                    0.01, world=world,
                    contacts=jaxdyn.contacts.contacts(model, "box"))
    with pytest.raises(ValueError, match="cone must be one of"):
        world.with_options(cone="round")
    terrain = S.BOX.replace('<worldbody>', '<asset><hfield name="bumps" nrow="3" ncol="3" '
                            'size="1 1 0.1 0.1"/></asset><worldbody><geom name="terrain" '
                            'type="hfield" hfield="bumps"/>')
    with pytest.warns(UserWarning, match="no collision function for .*'terrain'-'box' "
                                         r"\(hfield-box\)"):
        jaxdyn.load_scene(S.compile_scene(terrain)[1])


def test_load_mjcf_names_what_the_tree_leaves_out():
    with pytest.warns(UserWarning, match=r"2 collision geom\(s\) \('floor', 'box'\).*"
                                         r"jaxdyn.load_scene keeps them"):
        jaxdyn.load_mjcf(S.compile_scene(S.BOX)[1])


def test_checked_reports_a_nan_state():
    model, world = jaxdyn.load_scene(S.compile_scene(S.BOX)[1])
    q = jaxdyn.neutral_configuration(model).at[2].set(jnp.nan)
    with pytest.raises(Exception, match="q"):
        jaxdyn.checked(jaxdyn.world_forward)(model, world, q, jnp.zeros(6), jnp.zeros(6))
