"""URDF robots in a world (``jaxdyn.load_scene`` of a ``.urdf``, ``world_from_urdf``), a ground
plane, and the world written back to MJCF (``to_mjcf(model, world=world)``), against MuJoCo C
compiling that MJCF: candidate pairs, contacts one by one, ``mj_forward``'s ``qacc`` and
``efc_force``, ``mj_step``, ``body_invweight0``/``dof_invweight0``/``stat.meaninertia``; and
bad input.

One compiled program per scene and function, called state by state (vmapping the solver's
loops compiles more slowly than the calls run). Go1 (boxes, cylinders, spheres): its contacts
with self-collisions on, at states that keep apart the cylinder-box and cylinder-cylinder
pairs MuJoCo tests and jaxdyn has no function for; its forward dynamics and steps on the
world where it collides only with the ground (fewer contact rows to compile)."""

import os
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from reference import erd_path

import jaxdyn
from jaxdyn.collision.driver import geom_poses
from jaxdyn.io.invweight import invweights
from jaxdyn.io.mujoco_state import MujocoMap
from jaxdyn.io.scene import tree_pairs, world_from_mujoco, world_from_urdf
from jaxdyn.model import ModelError

GO1 = erd_path("go1_description/urdf/go1.urdf")
SOLO = erd_path("solo_description/robots/solo12.urdf")
LEGS = ("FR", "FL", "RR", "RL")


def _quiet_load(path, **kwargs):
    """``load_scene`` without the warning naming the pairs jaxdyn cannot test."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*no collision function")
        return jaxdyn.load_scene(path, **kwargs)


def _compile(model, world):
    """(MjModel of ``to_mjcf(model, world=world)``, solving to convergence; MujocoMap)."""
    m = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model, world=world))
    m.opt.tolerance, m.opt.iterations = 0.0, 200
    return m, MujocoMap(model, m)


def _per_state(fn, *batches):
    """``fn`` (jitted) at each state of ``batches``, results stacked."""
    outs = [fn(*(np.asarray(b[s]) for b in batches)) for s in range(len(batches[0]))]
    return jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *outs)


def _pair_names(world):
    g = world.geoms.names
    return {frozenset((g[a], g[b])) for a, b in zip(world.pairs.geom1, world.pairs.geom2)}


def _quat(rotvec):
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_rotvec(rotvec).as_quat()
    return [w, x, y, z]


def _geom_poses(model, world, q):
    """World poses of the geoms at ``q``: pos (ngeom, 3), mat (ngeom, 3, 3)."""
    poses = geom_poses(world.geoms, *jaxdyn.forward_kinematics(model, q))
    return tuple(np.asarray(x) for x in poses)


def _lowest(model, world, q) -> float:
    """The lowest point (world z) of the robot's geoms at ``q`` (exact for spheres, boxes,
    cylinders and meshes)."""
    pos, mat = _geom_poses(model, world, q)
    size = np.asarray(world.geoms.size)
    low = np.inf
    for g, kind in enumerate(world.geoms.types):
        if world.geoms.bodies[g] < 0:
            continue
        z, Rz = pos[g, 2], mat[g, 2]  # the geom's axes' z components
        if kind == "sphere":
            low = min(low, z - size[g, 0])
        elif kind == "box":
            low = min(low, z - np.abs(Rz) @ size[g])
        elif kind == "cylinder":
            low = min(low, z - abs(Rz[2]) * size[g, 1]
                      - size[g, 0] * np.sqrt(max(0.0, 1 - Rz[2] ** 2)))
        elif kind == "mesh":
            m = world.geoms.meshes
            k = world.geoms.meshes_of[g]
            vert = np.asarray(m.vert[k])[np.asarray(m.valid[k])]
            low = min(low, (vert @ mat[g].T + pos[g])[:, 2].min())
    return low


def _on_ground(model, world, q, depth):
    """``q`` with the free joint's height set so that the lowest geom point is ``depth``
    below the ground."""
    q = np.array(q, float)
    q[2] = 0.0
    q[2] = -_lowest(model, world, q) - depth
    return q


def _go1_pose(model, hip, thigh, calf, tilt):
    q = np.asarray(jaxdyn.neutral_configuration(model), float).copy()
    for leg, h, t, c in zip(LEGS, hip, thigh, calf):
        for joint, value in (("hip", h), ("thigh", t), ("calf", c)):
            q[model.q_offsets[model.joint_index(f"{leg}_{joint}_joint")]] = value
    q[3:7] = _quat(tilt)
    return q


@pytest.fixture(scope="module")
def go1():
    """Go1 floating on the ground, self-collisions on and off; four states touching the
    ground (on its feet, on its side, on its trunk, legs crossed), with velocities."""
    model, world = _quiet_load(GO1, floating_base=True, ground=True)
    _, ground_only = _quiet_load(GO1, floating_base=True, ground=True, self_collisions=False)
    world = world.with_options(tolerance=0.0, iterations=200)
    ground_only = ground_only.with_options(tolerance=0.0, iterations=200)
    rng = np.random.default_rng(0)
    poses = [  # (joint angles, base rotation vector, depth below the ground)
        (([0.05, -0.04, 0.03, -0.02], [0.8, 0.82, 0.78, 0.81], [-1.5, -1.52, -1.49, -1.51],
          [0.01, -0.008, 0.3]), 0.004),  # on its feet
        (([0.0] * 4, [-0.6] * 4, [-2.7] * 4, [1.4, 0.05, 0.1]), 0.004),  # on its side: thighs
        (([0.0] * 4, [3.5] * 4, [-2.7] * 4, [0.05, 0.03, 0.3]), 0.006),  # on its trunk, a hip
        (([0.4, -0.8, 0.0, 0.0], [1.5, 1.5, 0.8, 0.8], [-1.0, -1.0, -1.5, -1.5],
          [0.01, 0.02, 0.1]), 0.002),  # front legs crossed: boxes and feet in each other
    ]
    q = np.stack([_on_ground(model, world, _go1_pose(model, *args), depth)
                  for args, depth in poses])
    qd = rng.normal(0.0, 0.3, (len(q), model.nv))
    return model, world, ground_only, q, qd


def test_go1_candidate_pairs_and_invweights_are_mujocos(go1):
    """The pairs MuJoCo derives from the written bodies and bitmasks (read back with
    ``world_from_mujoco``) are the world's, with and without self-collisions; MuJoCo's
    ``body_invweight0``, ``dof_invweight0`` and ``stat.meaninertia`` are ``invweights``'."""
    model, world, ground_only, _, _ = go1
    for w in (world, ground_only):
        m, mm = _compile(model, w)
        with warnings.catch_warnings():  # what the Model and World leave out, named
            warnings.simplefilter("ignore")
            theirs = world_from_mujoco(jaxdyn.from_mujoco(m), m)
        assert _pair_names(w) == _pair_names(theirs)
        assert m.npair == 0 and m.nexclude == 0  # MuJoCo derives them all itself
    assert len(_pair_names(ground_only)) == 38
    # MuJoCo with every margin 1 m: each pair it reports is one jaxdyn derives (tested, or
    # left out for want of a pair function)
    wide = world.replace(geoms=world.geoms.replace(margin=jnp.ones(world.geoms.count)))
    m_wide, mm_wide = _compile(model, wide)
    d = mujoco.MjData(m_wide)
    d.qpos[:] = mm_wide.qpos(np.asarray(jaxdyn.neutral_configuration(model)))
    mujoco.mj_forward(m_wide, d)
    derived = {frozenset((world.geoms.names[a], world.geoms.names[b]))
               for a, b in tree_pairs(model.parents, world.geoms)}
    reported = {x["geoms"] for x in _mj_contacts(m_wide, d)}
    assert len(reported) > 300 and reported <= derived
    assert _pair_names(world) <= derived
    # ground-robot pairs only when self-collisions are off
    assert all("ground" in p for p in _pair_names(ground_only))

    inv = invweights(model)  # m: the ground-only world's MjModel (the same bodies)
    np.testing.assert_allclose(inv.body, np.asarray(m.body_invweight0)[1:], rtol=1e-12)
    np.testing.assert_allclose(inv.dof, np.asarray(m.dof_invweight0)[mm.v_index], rtol=1e-12)
    np.testing.assert_allclose(inv.meaninertia, m.stat.meaninertia, rtol=1e-13)
    np.testing.assert_allclose(world.geom_invweight, inv.of_geoms(world.geoms.bodies))


def test_invweights_of_every_joint_kind_and_simple_bodies():
    """Free, ball, revolute and prismatic joints with armature, and MuJoCo's "simple" body
    (an axis-aligned slider hanging from the world, its inverse weight ``1 / mass``)."""
    b = jaxdyn.ModelBuilder()
    b.add_body("slider", joint="prismatic", axis=(1, 0, 0), mass=2.0,
               inertia=np.diag([0.1, 0.2, 0.3]))
    b.add_body("cart", joint="prismatic", axis=(0, 1, 0), xyz=(1, 0, 0), mass=1.0,
               inertia=np.eye(3) * 0.1)
    b.add_body("pole", parent="cart", joint="ball", mass=0.5, com=(0, 0, 0.3),
               inertia=np.diag([0.01, 0.02, 0.015]))
    b.add_body("base", joint="free", mass=3.0, com=(0.05, -0.02, 0.01),
               inertia=np.diag([0.2, 0.3, 0.25]))
    b.add_body("arm", parent="base", joint="revolute", axis=(0, 0.6, 0.8), xyz=(0.1, 0.2, 0),
               mass=0.7, com=(0.2, 0, 0), inertia=np.diag([0.01, 0.03, 0.02]))
    model = b.build(np.float64)
    model = model.replace(armature=model.armature + 0.01)
    m = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model))
    assert list(m.body_simple[1:]) == [2, 0, 0, 0, 0]
    inv = invweights(model)
    np.testing.assert_allclose(inv.body, m.body_invweight0[1:], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(inv.dof, m.dof_invweight0[MujocoMap(model, m).v_index],
                               rtol=1e-13)
    np.testing.assert_allclose(inv.meaninertia, m.stat.meaninertia, rtol=1e-14)
    assert inv.body[0, 0] == 0.5 and inv.dof[0] == 0.5  # 1 / mass, armature ignored


def _mj_contacts(m, d):
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g))
    return [dict(geoms=frozenset((name(c.geom1), name(c.geom2))), pos=c.pos.copy(),
                 dist=float(c.dist), frame=c.frame.reshape(3, 3).copy(), index=i)
            for i, c in enumerate(d.contact) if not c.exclude]


def _match_contacts(world, contact, mj_contacts, atol=1e-12):
    """Every MuJoCo contact matched to jaxdyn's active slot of the same geom pair nearest
    to it, compared; returns {MuJoCo contact index: slot}."""
    names = world.geoms.names
    active = [k for k in np.flatnonzero(np.asarray(contact.active))]
    assert len(active) == len(mj_contacts), (
        sorted(tuple(sorted(c["geoms"])) for c in mj_contacts),
        sorted((names[contact.geom1[k]], names[contact.geom2[k]]) for k in active))
    out = {}
    for c in mj_contacts:
        mine = [k for k in active
                if frozenset((names[contact.geom1[k]], names[contact.geom2[k]])) == c["geoms"]]
        assert mine, f"no contact of {sorted(c['geoms'])}"
        k = min(mine, key=lambda k: np.abs(np.asarray(contact.pos[k]) - c["pos"]).max())
        np.testing.assert_allclose(contact.pos[k], c["pos"], atol=atol)
        np.testing.assert_allclose(contact.dist[k], c["dist"], atol=atol)
        np.testing.assert_allclose(contact.frame[k], c["frame"], atol=1e3 * atol)
        out[c["index"]] = int(k)
    assert len(set(out.values())) == len(out)
    return out


def test_go1_contacts_one_by_one_with_self_collisions(go1):
    """``collide`` against ``mj_collision`` at the four states: every contact (ground and
    self-collisions: plane with sphere, box, cylinder; box-box, sphere-box, sphere-sphere)
    by geom pair and position, its distance and frame."""
    model, world, _, q, _ = go1
    m, mm = _compile(model, world)
    contact = _per_state(jax.jit(
        lambda q: jaxdyn.collision.collide(world, *jaxdyn.forward_kinematics(model, q))), q)
    kinds = set()
    d = mujoco.MjData(m)
    for s in range(len(q)):
        d.qpos[:] = mm.qpos(q[s])
        mujoco.mj_forward(m, d)
        c = jax.tree_util.tree_map(lambda x, s=s: x[s], contact)
        theirs = _mj_contacts(m, d)
        _match_contacts(world, c, theirs)
        kinds |= {tuple(sorted(world.geoms.types[world.geoms.index(n)] for n in x["geoms"]))
                  for x in theirs}
    assert {("plane", "sphere"), ("box", "plane"), ("cylinder", "plane"), ("box", "box"),
            ("box", "sphere"), ("sphere", "sphere")} <= kinds, kinds


def _efc_forces(model, mm, out, s, d, slot_of):
    """(jaxdyn's, MuJoCo's) forces of every active constraint row at state ``s``, by key:
    friction loss by jaxdyn dof, limits by jaxdyn joint, contact rows by (slot, row)."""
    rows = out.constraints
    force = np.asarray(out.force[s])
    mine, first = {}, {}
    for r in np.flatnonzero(np.asarray(rows.active[s])):
        t, i = int(rows.type[r]), int(rows.id[r])
        if t >= 5:  # a contact slot's rows, consecutive
            first.setdefault(i, r)
            mine[("contact", i, r - first[i])] = force[r]
        else:
            mine[(t, i)] = force[r]
    dof_of = {int(v): k for k, v in enumerate(mm.v_index)}
    theirs = {}
    for r in range(d.nefc):
        t, i = int(d.efc_type[r]), int(d.efc_id[r])
        if t >= 5:
            theirs[("contact", slot_of[i], r - int(d.contact[i].efc_address))] = d.efc_force[r]
        elif t == 1:  # friction loss of MuJoCo dof i
            theirs[(t, dof_of[i])] = d.efc_force[r]
        else:  # limit of MuJoCo joint i
            name = mujoco.mj_id2name(mm.mj_model, mujoco.mjtObj.mjOBJ_JOINT, i)
            theirs[(t, model.joint_index(name))] = d.efc_force[r]
    return mine, theirs


def test_go1_forward_matches_mj_forward(go1):
    """qacc and every constraint force (friction loss, limits, contacts) of ``world_forward``
    against ``mj_forward`` on the written MJCF, at the three states."""
    model, _, world, q, qd = go1
    m, mm = _compile(model, world)
    tau = np.zeros((len(q), model.nv))
    out = _per_state(lambda q, qd, tau: jaxdyn.world_forward(model, world, q, qd, tau), q, qd,
                     tau)
    d = mujoco.MjData(m)
    for s in range(len(q)):
        d.qpos[:], d.qvel[:] = mm.qpos(q[s]), mm.qvel(q[s], qd[s])
        mujoco.mj_forward(m, d)
        qacc = mm.qacc(q[s], qd[s], np.asarray(out.qdd[s]))
        np.testing.assert_allclose(qacc, d.qacc, atol=1e-10 * max(1, np.abs(d.qacc).max()))
        c = jax.tree_util.tree_map(lambda x, s=s: x[s], out.contact)
        slot_of = _match_contacts(world, c, _mj_contacts(m, d))
        assert slot_of, f"state {s} touches nothing"
        mine, theirs = _efc_forces(model, mm, out, s, d, slot_of)
        assert mine.keys() == theirs.keys()
        for key in mine:
            np.testing.assert_allclose(mine[key], theirs[key], atol=1e-9, err_msg=str(key))


def test_go1_rollout_follows_mj_step(go1):
    """Five steps of ``jaxdyn.rollout`` with the world, from two of the states (on its feet,
    on its trunk), against ``mj_step``."""
    model, _, world, q, qd = go1
    m, mm = _compile(model, world)
    steps, picks = 5, [0, 2]
    taus = np.zeros((len(picks), steps, model.nv))
    qs, qds = _per_state(lambda q, qd, taus: jaxdyn.rollout(
        model, q, qd, taus, world.options.timestep, world=world), q[picks], qd[picks], taus)
    d = mujoco.MjData(m)
    for i, s in enumerate(picks):
        d.qpos[:], d.qvel[:] = mm.qpos(q[s]), mm.qvel(q[s], qd[s])
        for k in range(1, steps + 1):
            mujoco.mj_step(m, d)
            np.testing.assert_allclose(mm.qpos(qs[i, k]), d.qpos, atol=1e-10)
            np.testing.assert_allclose(mm.qvel(qs[i, k], qds[i, k]), d.qvel, atol=1e-10)


# --------------------------------------------------------------------------------------------
# Solo12: STL meshes, their convex hulls on the ground


@pytest.fixture(scope="module")
def solo():
    """Solo12 (every collision an STL mesh) on the ground, colliding only with it, compiled
    by MuJoCo; random poses at two depths and jaxdyn's contacts there."""
    model, world = jaxdyn.load_scene(SOLO, floating_base=True, ground=True,
                                     self_collisions=False)
    m, mm = _compile(model, world)
    rng = np.random.default_rng(1)
    poses = []
    for _ in range(3):
        q = np.asarray(jaxdyn.neutral_configuration(model), float).copy()
        q[7:] = rng.uniform(-0.6, 0.6, 12)
        q[3:7] = _quat(rng.uniform(-0.3, 0.3, 3))
        poses.append(q)
    # 10 um deep: one vertex below the ground per touching mesh; 2 mm: several
    q = np.stack([_on_ground(model, world, p, depth) for depth in (1e-5, 2e-3) for p in poses])
    collide = jax.jit(
        lambda q: jaxdyn.collision.collide(world, *jaxdyn.forward_kinematics(model, q)))
    return model, world, m, mm, q, _per_state(collide, q)


def test_solo_hulls_are_mujocos(solo):
    """Each mesh geom is its STL's convex hull about the hull's centroid: MuJoCo, given those
    vertices, keeps them all, finds the same centroid and the same bounding radius."""
    model, world, m, mm, _, _ = solo
    meshes = world.geoms.meshes
    assert world.geoms.types.count("mesh") == 17 and meshes.count == 17
    for g, name in enumerate(world.geoms.names):
        if world.geoms.types[g] != "mesh":
            continue
        k, gid = world.geoms.meshes_of[g], mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        mid = int(m.geom_dataid[gid])
        assert int(np.asarray(meshes.valid[k]).sum()) == int(m.mesh_vertnum[mid]), name
        np.testing.assert_allclose(m.mesh_pos[mid], 0.0, atol=1e-8)  # already centred
        np.testing.assert_allclose(meshes.rbound[k], m.geom_rbound[gid], rtol=1e-7)
        assert int(m.mesh_vertnum[mid]) >= 10  # neighbour lists (MuJoCo's hull graph)
        assert (np.asarray(meshes.neighbors[k]) >= 0).any()


def test_solo_meshes_touch_the_ground_as_in_mujoco(solo):
    """Plane-mesh contacts against ``mj_collision``: one by one where one vertex of each
    touching mesh is below the ground; deeper, the deepest contact of each mesh.

    Deeper, MuJoCo 4.2 reports more plane-mesh contacts than jaxdyn (here up to 4, its
    deepest vertices, some a fraction of a millimetre apart), while jaxdyn's
    ``plane_mesh`` (a port of ``mjc_PlaneConvex``: at most 3, further ones only among the
    deepest vertex's hull neighbours at least 0.3 rbound from it) finds fewer; the deepest
    contact, its distance and frame agree to MuJoCo's float32 vertices."""
    model, world, m, mm, q, contact = solo
    d = mujoco.MjData(m)
    meshes = world.geoms.meshes
    for s in range(len(q)):
        d.qpos[:] = mm.qpos(q[s])
        mujoco.mj_forward(m, d)
        c = jax.tree_util.tree_map(lambda x, s=s: x[s], contact)
        theirs = _mj_contacts(m, d)
        assert theirs
        if s < 3:  # shallow: the second-lowest vertex of every mesh is above the ground
            pos, mat = _geom_poses(model, world, q[s])
            for g in range(world.geoms.count):
                if world.geoms.types[g] == "mesh":
                    k = world.geoms.meshes_of[g]
                    z = np.sort((np.asarray(meshes.vert[k]) @ mat[g].T + pos[g])[:, 2])
                    assert z[1] > 0, world.geoms.names[g]
            _match_contacts(world, c, theirs, atol=1e-8)
            continue
        names = world.geoms.names
        active = np.flatnonzero(np.asarray(c.active))
        mine = {frozenset((names[c.geom1[k]], names[c.geom2[k]])) for k in active}
        assert mine == {x["geoms"] for x in theirs}
        for pair in mine:
            deepest = min((x for x in theirs if x["geoms"] == pair), key=lambda x: x["dist"])
            slots = [k for k in active
                     if frozenset((names[c.geom1[k]], names[c.geom2[k]])) == pair]
            k = min(slots, key=lambda k: float(c.dist[k]))
            np.testing.assert_allclose(c.pos[k], deepest["pos"], atol=1e-8)
            np.testing.assert_allclose(c.dist[k], deepest["dist"], atol=1e-8)
            np.testing.assert_allclose(c.frame[k], deepest["frame"], atol=1e-12)
            assert len(slots) <= sum(x["geoms"] == pair for x in theirs)


# --------------------------------------------------------------------------------------------
# A ground under an MJCF scene; hand-edited pairs written as MJCF


def _hopper():
    import importlib.util

    suite = os.path.dirname(importlib.util.find_spec("dm_control").origin)
    return os.path.join(suite, "suite", "hopper.xml")


def test_ground_under_an_mjcf_scene():
    path = _hopper()
    model, plain = jaxdyn.load_scene(path)
    _, world = jaxdyn.load_scene(path, ground=0.25)
    g = world.geoms.index("ground")
    assert world.geoms.types[g] == "plane" and world.geoms.bodies[g] == -1
    assert float(world.geoms.pos[g, 2]) == 0.25
    assert world.geoms.count == plain.geoms.count + 1
    on_bodies = [n for n, b in zip(plain.geoms.names, plain.geoms.bodies) if b >= 0]
    assert _pair_names(world) - _pair_names(plain) == {frozenset(("ground", n))
                                                       for n in on_bodies}
    np.testing.assert_array_equal(world.geom_invweight[g], 0.0)
    # MuJoCo, compiling the world written back, derives the same pairs
    m = mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model, world=world))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert _pair_names(world_from_mujoco(jaxdyn.from_mujoco(m), m)) == _pair_names(world)
    with pytest.raises(ModelError, match="already has a geom named 'ground'"):
        jaxdyn.io.scene.add_ground(model, world)


def _with_pairs(world, pairs):
    """``world`` with the candidate pairs (g1, g2) (lower type first), all mixed."""
    from jaxdyn.io.scene import _no_explicit_pairs

    return world.replace(pairs=_no_explicit_pairs([(a, b, -1) for a, b in pairs], world.dtype))


def test_hand_edited_pairs_written_as_exclude_and_pair(go1):
    """A body pair left out entirely is an ``<exclude>``, a pair MuJoCo would not derive (a
    parent and its child) an explicit ``<pair>`` with the parameters jaxdyn mixes; leaving
    out part of a body pair's pairs is an error."""
    model, world, _, _, _ = go1
    geoms = world.geoms
    pairs = list(zip(world.pairs.geom1, world.pairs.geom2))
    trunk_body = geoms.bodies[geoms.index("trunk")]
    ground_trunk = [p for p in pairs if geoms.bodies[p[1]] == trunk_body and p[0] == 0]
    assert len(ground_trunk) == 14  # the boxes of trunk, imu, cameras; the hip rotors
    thigh, calf = geoms.index("FR_thigh"), geoms.index("FR_calf")  # a parent and its child
    edited = _with_pairs(world, [p for p in pairs if p not in ground_trunk] + [(thigh, calf)])
    xml = jaxdyn.to_mjcf(model, world=edited)
    assert xml.count("<exclude") == 1 and xml.count("<pair") == 1
    m = mujoco.MjModel.from_xml_string(xml)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        theirs = world_from_mujoco(jaxdyn.from_mujoco(m), m)
    assert _pair_names(theirs) == _pair_names(edited)
    k = theirs.pairs.explicit[[theirs.geoms.names[g] for g in theirs.pairs.geom1].index(
        "FR_thigh")]
    np.testing.assert_allclose(theirs.pairs.friction[k], [1, 1, 0.005, 0.0001, 0.0001])
    np.testing.assert_allclose(theirs.pairs.solref[k], [0.02, 1])

    partial = _with_pairs(world, [p for p in pairs if p != ground_trunk[0]])
    with pytest.raises(ModelError, match="'ground'-'trunk'.*whole body pairs"):
        jaxdyn.to_mjcf(model, world=partial)


# --------------------------------------------------------------------------------------------
# bad input

_ARM = """<robot name="arm">
  <link name="base"><collision><geometry><box size="0.1 0.1 0.1"/></geometry></collision>
  </link>
  <link name="arm">
    <inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0"
      izz="0.01"/></inertial>
    <collision><geometry><mesh filename="package://nowhere/meshes/missing.stl"/></geometry>
    </collision>
  </link>
  <joint name="j" type="revolute"><parent link="base"/><child link="arm"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>"""


def test_missing_mesh_names_link_and_file(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(_ARM)
    with pytest.raises(ModelError, match=r"link 'arm'.*missing\.stl.*not found"):
        jaxdyn.load_scene(path)
    with pytest.warns(UserWarning, match=r"link 'arm'.*missing\.stl.*skipped"):
        model, world = jaxdyn.load_scene(path, missing_meshes="skip", ground=True)
    assert world.geoms.names == ("ground", "base")
    assert world.pairs.count == 0  # the base is on the world, as the ground
    assert world.limited == (True,)


def test_world_from_urdf_of_another_robot_and_misplaced_arguments(go1):
    model = go1[0]
    with pytest.raises(ModelError, match="not made from this URDF"):
        world_from_urdf(model, SOLO)
    with pytest.raises(TypeError, match="URDF files only"):
        jaxdyn.load_scene(_hopper(), floating_base=True)
    with pytest.raises(TypeError, match="unknown keyword"):
        jaxdyn.load_scene(GO1, colour="red")
