"""jaxdyn against MuJoCo C, through ``jaxdyn.io.mujoco`` (float64 to 1e-9 relative, float32
to 1e-4), and the MJCF bridge itself.

Both sides always use the SAME MuJoCo model:

(a) ``to_mjcf(model)`` compiled by MuJoCo, against the jaxdyn ``model`` it came from;
(b) ``from_mujoco`` of that MjModel (a round trip), against the same MjModel;
(c) ``from_mujoco`` of a hand-written MJCF (multi-joint bodies, joint anchors, ``ref``, a
    free joint, folded bodies, sites), against MuJoCo directly;
(d) the UR5 of example-robot-data through jaxdyn's URDF loader, against MuJoCo's own URDF
    importer (geometry stripped: MuJoCo needs no mesh then).

Compared at random states (``models.random_batch``: ``q`` from ``jaxdyn.random_configuration``,
``qd``, ``qdd``, ``tau`` ~ N(0, 1)): inverse dynamics, mass matrix, bias forces, forward
dynamics, the same two with external wrenches (jaxdyn ``f_ext`` against MuJoCo's
``xfrc_applied``), body and site poses. MuJoCo's conventions are converted by
``tests/reference.py``. jaxdyn's kernels run once per model and dtype: one jitted function
returns everything for a vmapped batch.
"""

from __future__ import annotations

import functools
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from models import UR5, get, random_batch, robots
from reference import (
    MujocoMap,
    disable_constraints_and_passive,
    erd_path,
    jaxdyn_quantities,
    mujoco_reference,
)

import jaxdyn
from jaxdyn.io.mujoco import MIN_INERTIA, from_mujoco, load_mjcf, to_mjcf
from jaxdyn.robots.random_tree import random_tree

mujoco = pytest.importorskip("mujoco")

RTOL = {np.float64: 1e-9, np.float32: 1e-4}
NSTATES = 3
QUANTITIES = ("inverse_dynamics", "mass_matrix", "bias_forces", "forward_dynamics")
ALL_1DOF_AND_BALL = ("revolute", "continuous", "prismatic", "ball")

HAND_WRITTEN = """
<mujoco model="hand_written">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option gravity="0.3 -0.5 -9.81"/>
  <worldbody>
    <site name="world_site" pos="0.1 0.2 0.3" quat="0.9 0.1 -0.2 0.3"/>
    <body name="pedestal" pos="0 0 0.5" euler="0.1 0.2 0.3">
      <site name="pedestal_site" pos="0 0.1 0"/>
      <body name="arm" pos="0.1 -0.2 0.3" quat="0.8 0.2 0.3 -0.1">
        <joint name="arm_yaw" type="hinge" axis="0 0.3 1" pos="0.05 0.02 -0.1" ref="0.4"
               range="-2 2" armature="0.03" damping="0.2"/>
        <joint name="arm_slide" type="slide" axis="1 0.2 0" pos="0.3 0 0" ref="-0.15"
               range="-0.3 0.4" armature="0.02"/>
        <joint name="arm_pitch" type="hinge" axis="0 1 0" pos="-0.1 0.05 0.2" ref="-0.7"/>
        <inertial pos="0.1 0.02 -0.05" quat="0.7 0.1 0.6 0.2" mass="1.3"
                  diaginertia="0.02 0.03 0.04"/>
        <site name="arm_site" pos="0.2 0 0" quat="0 1 0 0"/>
        <body name="forearm" pos="0.4 0 0">
          <joint name="fore_hinge" type="hinge" axis="1 0 0" pos="0.02 0 0" ref="1.1"/>
          <joint name="fore_ball" type="ball" pos="0.05 0.1 0" armature="0.01"/>
          <inertial pos="0.2 0 0" mass="0.7"
                    fullinertia="0.01 0.012 0.008 0.001 -0.002 0.0005"/>
          <body name="hand" pos="0.3 0 0.05" quat="0.6 0 0.8 0">
            <inertial pos="0.03 0.01 0" mass="0.4" diaginertia="0.002 0.003 0.004"/>
            <site name="hand_site" pos="0.05 0 0"/>
          </body>
        </body>
      </body>
    </body>
    <body name="floater" pos="1 2 3" quat="0 0 0 1">
      <freejoint name="float"/>
      <inertial pos="0.05 -0.03 0.02" quat="0.3 0.4 0.5 0.6" mass="2.5"
                diaginertia="0.1 0.12 0.15"/>
      <body name="flap" pos="0.2 0.1 0">
        <joint name="flap_hinge" type="hinge" axis="0 0 1" pos="0 0.1 0" ref="0.3"/>
        <inertial pos="0.1 0 0" mass="0.3" diaginertia="0.001 0.002 0.0025"/>
        <body name="tail" pos="0.1 0 0">
          <joint name="tail_ball" type="ball" pos="0.02 0 0.01"/>
          <joint name="tail_slide" type="slide" axis="0 0 1" ref="0.05"/>
          <inertial pos="0.05 0 0" mass="0.2" diaginertia="0.001 0.001 0.001"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


# --------------------------------------------------------------------------------------------
# jaxdyn side: one jitted function per model structure and dtype


def _all_quantities(model, q, qd, qdd, tau, f_ext):
    R, p = jaxdyn.forward_kinematics(model, q)
    Rf, pf = jaxdyn.frame_poses(model, q)
    return {
        **jaxdyn_quantities(model, q, qd, qdd, tau),
        "inverse_dynamics_ext": jaxdyn.inverse_dynamics(model, q, qd, qdd, f_ext),
        "forward_dynamics_ext": jaxdyn.forward_dynamics(model, q, qd, tau, f_ext),
        "body_rotation": R, "body_translation": p, "frame_rotation": Rf, "frame_translation": pf,
    }


_batched = jax.jit(jax.vmap(_all_quantities, in_axes=(None, 0, 0, 0, 0, 0)))


def _run(model, states, dtype):
    """jaxdyn's results in ``dtype`` and the states rounded to ``dtype`` (as float64), which
    is what the reference must see."""
    states = tuple(np.asarray(s, dtype=dtype) for s in states)
    out = _batched(model.astype(dtype), *(jnp.asarray(s) for s in states))
    out = jax.tree_util.tree_map(lambda x: np.asarray(x, dtype=np.float64), out)
    assert out["mass_matrix"].dtype == np.float64  # cast back, for the comparisons
    return out, tuple(np.asarray(s, dtype=np.float64) for s in states)


# --------------------------------------------------------------------------------------------
# MuJoCo side


def _mj_data(mj_model, model, q, qd):
    mm = MujocoMap(model, mj_model)
    d = mujoco.MjData(mj_model)
    d.qpos[:] = mm.qpos(q)
    d.qvel[:] = mm.qvel(q, qd)
    mujoco.mj_forward(mj_model, d)
    return mm, d


def _mj_name(mj_model, objtype, i):
    return mujoco.mj_id2name(mj_model, objtype, i)


def _mujoco_with_wrenches(mj_model, model, q, qd, qdd, tau, f_ext):
    """MuJoCo's inverse and forward dynamics with jaxdyn's ``f_ext`` (body frame, about the
    body origin, [torque; force]) applied as ``xfrc_applied`` (world frame, [force; torque],
    the force acting at the body's centre of mass ``xipos``). The jaxdyn body frame of every
    body must be the MuJoCo body frame of the same name (true for to_mjcf models)."""
    disable_constraints_and_passive(mj_model)
    mm, d = _mj_data(mj_model, model, q, qd)
    xfrc = np.zeros((mj_model.nbody, 6))
    for i, name in enumerate(model.body_names):
        b = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, name)
        assert b > 0, f"MuJoCo model has no body {name!r}"
        R = d.xmat[b].reshape(3, 3)
        torque_w, force_w = R @ f_ext[i, :3], R @ f_ext[i, 3:]
        # Same wrench about the centre of mass: n_com = n_origin - (com - origin) x f.
        xfrc[b, :3] = force_w
        xfrc[b, 3:] = torque_w - np.cross(d.xipos[b] - d.xpos[b], force_w)
    # mj_inverse ignores xfrc_applied: its qfrc_inverse is the total generalised force, so
    # jaxdyn's tau = qfrc_inverse - J^T f_ext, J^T f_ext from mj_applyFT.
    qfrc_ext = np.zeros(mj_model.nv)
    for b in range(1, mj_model.nbody):
        if np.any(xfrc[b]):
            mujoco.mj_applyFT(mj_model, d, xfrc[b, :3].copy(), xfrc[b, 3:].copy(),
                              d.xipos[b].copy(), b, qfrc_ext)
    d.qacc[:] = mm.qacc(q, qd, qdd)
    mujoco.mj_inverse(mj_model, d)
    tau_id = mm.force(q, d.qfrc_inverse - qfrc_ext)
    d.xfrc_applied[:] = xfrc
    d.qfrc_applied[:] = np.linalg.solve(mm.T(q).T, tau)
    mujoco.mj_forward(mj_model, d)
    return {"inverse_dynamics_ext": tau_id,
            "forward_dynamics_ext": mm.qdd(q, qd, d.qacc)}


def _compare_dynamics(mj_model, model, out, states, dtype, label, f_ext=True):
    """Assert jaxdyn's batch ``out`` equals MuJoCo at every state; return the worst errors."""
    q, qd, qdd, tau, fx = states
    rtol = RTOL[np.dtype(dtype).type]
    worst = {}
    for k in range(len(q)):
        ref = mujoco_reference(mj_model, model, q[k], qd[k], qdd[k], tau[k])
        if f_ext:
            ref.update(_mujoco_with_wrenches(mj_model, model, q[k], qd[k], qdd[k], tau[k],
                                             fx[k]))
        for what, expected in ref.items():
            err = assert_close(out[what][k], expected, dtype, rtol=rtol,
                               what=f"{label} {what} state {k}")
            worst[what] = max(worst.get(what, 0.0), err)
    print(f"\n[mujoco] {label:34s} {np.dtype(dtype).name} nv={model.nv:3d} "
          + " ".join(f"{w}={e:.1e}" for w, e in worst.items()))
    return worst


def _compare_poses(mj_model, model, out, states, dtype, label):
    """Body frames (by body name) and sites (by frame name) against MuJoCo's kinematics."""
    q, qd = states[0], states[1]
    rtol = RTOL[np.dtype(dtype).type]
    checked = 0
    for k in range(len(q)):
        _, d = _mj_data(mj_model, model, q[k], qd[k])
        for b in range(1, mj_model.nbody):
            name = _mj_name(mj_model, mujoco.mjtObj.mjOBJ_BODY, b)
            frame = f"{name}:body" if f"{name}:body" in model.frame_names else name
            f = model.frame_index(frame)
            assert_close(out["frame_rotation"][k, f], d.xmat[b].reshape(3, 3), dtype, rtol,
                         what=f"{label} body {name} rotation")
            assert_close(out["frame_translation"][k, f], d.xpos[b], dtype, rtol,
                         what=f"{label} body {name} position")
            checked += 1
        for s in range(mj_model.nsite):
            f = model.frame_index(_mj_name(mj_model, mujoco.mjtObj.mjOBJ_SITE, s))
            assert_close(out["frame_rotation"][k, f], d.site_xmat[s].reshape(3, 3), dtype,
                         rtol, what=f"{label} site {s} rotation")
            assert_close(out["frame_translation"][k, f], d.site_xpos[s], dtype, rtol,
                         what=f"{label} site {s} position")
            checked += 1
    assert checked > 0


# --------------------------------------------------------------------------------------------
# (a), (b): to_mjcf and the round trip, on every model


@functools.cache
def _case(name):
    model = get(name)
    xml = to_mjcf(model)
    mj_model = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(xml))
    roundtrip = from_mujoco(mj_model, dtype=np.float64)
    return model, xml, mj_model, roundtrip


#: The robots compared (the registry's ``mujoco`` robots, tests/models.py): embedded ones,
#: random trees with revolute, prismatic and ball joints throughout (the round trip then keeps
#: every body's type and order, so jaxdyn compiles once per tree; continuous joints come back
#: as unlimited revolutes, see test_to_mjcf_limits_armature_damping), the UR5 and Solo12
#: (floating base) of example-robot-data.
#: Beyond models.fast_sample, make test only.
@pytest.fixture(scope="module", params=robots("mujoco"))
def case(request):
    model, xml, mj_model, roundtrip = _case(request.param)
    return {"name": request.param, "model": model, "xml": xml, "mj": mj_model,
            "roundtrip": roundtrip}


def test_to_mjcf_matches_mujoco(case, dtype):
    """(a): the jaxdyn model against MuJoCo running its to_mjcf translation."""
    model, mj_model = case["model"], case["mj"]
    out, states = _run(model, random_batch(model, 0, NSTATES), dtype)
    _compare_dynamics(mj_model, model, out, states, dtype, f"{case['name']} to_mjcf")
    _compare_poses(mj_model, model, out, states, dtype, f"{case['name']} to_mjcf")


def test_from_mujoco_roundtrip_matches_mujoco(case, dtype):
    """(b): from_mujoco(MjModel) reproduces MuJoCo's dynamics (its own body order)."""
    model, mj_model = case["roundtrip"], case["mj"]
    out, states = _run(model, random_batch(model, 1, NSTATES), dtype)
    _compare_dynamics(mj_model, model, out, states, dtype, f"{case['name']} roundtrip")
    _compare_poses(mj_model, model, out, states, dtype, f"{case['name']} roundtrip")


def test_roundtrip_parameters(case):
    """from_mujoco(to_mjcf(model)) holds the same numbers, body by body (MuJoCo may order
    bodies depth-first; names match)."""
    model, rt = case["model"], case["roundtrip"]
    assert sorted(rt.body_names) == sorted(model.body_names)
    assert (rt.nq, rt.nv, rt.nbodies) == (model.nq, model.nv, model.nbodies)
    arr = functools.partial(np.asarray, dtype=np.float64)
    for i, name in enumerate(model.body_names):
        j = rt.body_index(name)
        pi, pj = model.parents[i], rt.parents[j]
        assert (pi < 0 and pj < 0) or model.body_names[pi] == rt.body_names[pj], name
        assert rt.joint_names[j] == model.joint_names[i]
        jt = model.joint_types[i]
        assert rt.joint_types[j] == ("revolute" if jt == "continuous" else jt), name
        np.testing.assert_allclose(arr(rt.joint_rotation[j]), arr(model.joint_rotation[i]),
                                   atol=1e-14)
        np.testing.assert_allclose(arr(rt.joint_translation[j]),
                                   arr(model.joint_translation[i]), atol=1e-14)
        if jt in ("revolute", "continuous", "prismatic"):
            np.testing.assert_allclose(arr(rt.joint_axis[j]), arr(model.joint_axis[i]),
                                       atol=1e-14)
            np.testing.assert_array_equal(arr(rt.q_lower[j]), arr(model.q_lower[i]))
            np.testing.assert_array_equal(arr(rt.q_upper[j]), arr(model.q_upper[i]))
        # Masses and inertias may have been raised to MIN_INERTIA (to_mjcf's bound).
        np.testing.assert_allclose(arr(rt.mass[j]), arr(model.mass[i]), rtol=1e-15,
                                   atol=MIN_INERTIA)
        np.testing.assert_allclose(arr(rt.com[j]), arr(model.com[i]), atol=1e-14)
        np.testing.assert_allclose(arr(rt.inertia[j]), arr(model.inertia[i]),
                                   atol=2 * MIN_INERTIA)
        sv_i, sv_j = model.v_slice(i), rt.v_slice(j)
        for field in ("armature", "damping"):
            np.testing.assert_array_equal(arr(getattr(rt, field))[sv_j],
                                          arr(getattr(model, field))[sv_i])
    np.testing.assert_array_equal(arr(rt.gravity), arr(model.gravity))
    # Every named frame that is not a body's own frame came back as a site.
    for k, fname in enumerate(model.frame_names):
        if fname in model.body_names:
            continue
        f = rt.frame_index(fname)
        assert _body_name(model, model.frame_bodies[k]) == _body_name(rt, rt.frame_bodies[f])
        np.testing.assert_allclose(arr(rt.frame_translation[f]),
                                   arr(model.frame_translation[k]), atol=1e-14)
        np.testing.assert_allclose(arr(rt.frame_rotation[f]), arr(model.frame_rotation[k]),
                                   atol=1e-14)


def _body_name(model, i):
    return None if i < 0 else model.body_names[i]


# --------------------------------------------------------------------------------------------
# (c): a hand-written MJCF with what jaxdyn has no single body for


@pytest.fixture(scope="module")
def hand_written():
    mj_model = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(HAND_WRITTEN))
    model = from_mujoco(mj_model, dtype=np.float64)
    return mj_model, model


def test_hand_written_mjcf_structure(hand_written):
    mj_model, model = hand_written
    # One jaxdyn body per MuJoCo joint; extra joints of a body are massless links.
    assert model.nbodies == mj_model.njnt == 9
    assert model.joint_types == ("revolute", "prismatic", "revolute", "revolute", "ball",
                                 "free", "revolute", "ball", "prismatic")
    assert model.body_names[:3] == ("arm/arm_yaw", "arm/arm_slide", "arm")
    assert float(model.mass[0]) == float(model.mass[1]) == 0.0
    # pedestal (welded to the world) and hand (no joint) are folded: frames only.
    assert "pedestal" in model.frame_names and "hand" in model.frame_names
    assert "hand" not in model.body_names
    assert model.frame_bodies[model.frame_index("hand")] == model.body_index("forearm")
    # Limits of the slide and the hinge; MuJoCo's unlimited hinges are unlimited revolutes.
    i = model.body_index("arm/arm_slide")
    assert (float(model.q_lower[i]), float(model.q_upper[i])) == (-0.3, 0.4)
    assert np.isinf(float(model.q_upper[model.body_index("arm")]))
    # Per-dof armature in jaxdyn's dof order.
    v = model.v_slice(model.body_index("forearm"))
    np.testing.assert_array_equal(np.asarray(model.armature)[v], [0.01] * 3)
    assert float(model.damping[model.v_slice(0)][0]) == 0.2
    np.testing.assert_allclose(np.asarray(model.gravity), [0.3, -0.5, -9.81])


def test_hand_written_mjcf_matches_mujoco(hand_written, dtype):
    """(c): multi-joint bodies, anchors, ref, free joint: from_mujoco against MuJoCo C."""
    mj_model, model = hand_written
    out, states = _run(model, random_batch(model, 2, NSTATES), dtype)
    _compare_dynamics(mj_model, model, out, states, dtype, "hand_written", f_ext=False)
    _compare_poses(mj_model, model, out, states, dtype, "hand_written")


def test_hand_written_back_to_mjcf(hand_written):
    """to_mjcf of that model (massless links bounded, anchors as body offsets) runs the same
    dynamics in MuJoCo as the hand-written file."""
    mj_model, model = hand_written
    xml = to_mjcf(model)
    assert "boundmass" in xml and "arm/arm_yaw" in xml  # the massless links needed the bound
    mj2 = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(xml))
    q, qd, qdd, tau, _ = random_batch(model, 3, NSTATES)
    for k in range(NSTATES):
        a = mujoco_reference(mj_model, model, q[k], qd[k], qdd[k], tau[k])
        b = mujoco_reference(mj2, model, q[k], qd[k], qdd[k], tau[k])
        for what in QUANTITIES:
            assert_close(b[what], a[what], np.float64, rtol=1e-9, what=what)


def test_load_mjcf_file(tmp_path, hand_written):
    path = tmp_path / "hand.xml"
    path.write_text(HAND_WRITTEN)
    model = load_mjcf(path, dtype=np.float32)
    assert model.dtype == np.float32
    assert model.joint_names == hand_written[1].joint_names


# --------------------------------------------------------------------------------------------
# (d): MuJoCo's own URDF importer on the UR5


def test_ur5_against_mujoco_urdf_import():
    """jaxdyn's URDF loader and MuJoCo's URDF importer read the same file (visual and
    collision geometry stripped: MuJoCo would need the meshes, the dynamics do not)."""
    model = get("ur5")
    with open(erd_path(UR5)) as f:
        text = re.sub(r"<(visual|collision)>.*?</\1>", "", f.read(), flags=re.S)
    mj_model = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(text))
    out, states = _run(model, random_batch(model, 4, NSTATES), np.float64)
    _compare_dynamics(mj_model, model, out, states, np.float64, "ur5 MuJoCo URDF import")
    # And from_mujoco of MuJoCo's import: same dynamics again.
    rt = from_mujoco(mj_model, dtype=np.float64)
    out, states = _run(rt, random_batch(rt, 5, NSTATES), np.float64)
    _compare_dynamics(mj_model, rt, out, states, np.float64, "ur5 MuJoCo import from_mujoco")


# --------------------------------------------------------------------------------------------
# the bridge's own contract


def test_to_mjcf_text():
    model = jaxdyn.robots.planar_2r(dtype=np.float64)
    xml = to_mjcf(model)
    assert 'angle="radian"' in xml and 'inertiafromgeom="false"' in xml
    assert 'gravity="0.0 -9.81 0.0"' in xml
    assert '<site name="end_effector"' in xml
    # Point masses (zero rotational inertia) need MuJoCo's bound, said so in the file.
    assert f'boundinertia="{MIN_INERTIA!r}"' in xml and "link1, link2" in xml
    with pytest.raises(jaxdyn.ModelError, match="mjMINVAL"):
        to_mjcf(model, min_inertia=None)
    # A physical model needs no bound.
    assert "boundmass" not in to_mjcf(random_tree(0, 5, dtype=np.float64))
    # float64 numbers are written exactly.
    tree = random_tree(4, 3, dtype=np.float64)
    mj_model = mujoco.MjModel.from_xml_string(to_mjcf(tree))
    b = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, tree.body_names[1])
    np.testing.assert_array_equal(mj_model.body_pos[b], np.asarray(tree.joint_translation[1]))
    np.testing.assert_array_equal(mj_model.body_mass[b], np.asarray(tree.mass[1]))


def test_to_mjcf_limits_armature_damping():
    tree = random_tree(5, 12, joint_types=ALL_1DOF_AND_BALL, dtype=np.float64)
    mj_model = mujoco.MjModel.from_xml_string(to_mjcf(tree))
    for i, name in enumerate(tree.joint_names):
        j = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, name)
        jt, dof = tree.joint_types[i], mj_model.jnt_dofadr[j]
        limited = jt in ("revolute", "prismatic")
        assert bool(mj_model.jnt_limited[j]) == limited, name
        if limited:
            np.testing.assert_array_equal(mj_model.jnt_range[j],
                                          [float(tree.q_lower[i]), float(tree.q_upper[i])])
        sv = tree.v_slice(i)
        n = sv.stop - sv.start
        np.testing.assert_array_equal(mj_model.dof_armature[dof:dof + n],
                                      np.asarray(tree.armature)[sv])
        np.testing.assert_array_equal(mj_model.dof_damping[dof:dof + n],
                                      np.asarray(tree.damping)[sv])
    # MuJoCo has no continuous joint: an unlimited hinge, read back as an unlimited revolute.
    rt = from_mujoco(mj_model, dtype=np.float64)
    assert "continuous" in tree.joint_types
    for i, jt in enumerate(tree.joint_types):
        j = rt.body_index(tree.body_names[i])
        assert rt.joint_types[j] == ("revolute" if jt == "continuous" else jt)
        if jt == "continuous":
            assert np.isinf(float(rt.q_lower[j])) and np.isinf(float(rt.q_upper[j]))


def test_free_joint_armature_both_ways():
    """A free joint with armature is written as <joint type="free" armature=...>; MuJoCo's
    per-dof values come back in jaxdyn's [angular; linear] order."""
    b = jaxdyn.ModelBuilder()
    b.add_body("base", joint="free", joint_name="root", mass=2.0, com=(0.1, 0, 0),
               inertia=np.diag([0.1, 0.2, 0.25]), armature=0.3, damping=0.2)
    b.add_body("arm", parent="base", joint="revolute", axis=(0, 1, 0), xyz=(0, 0, 0.2),
               mass=1.0, com=(0, 0, 0.1), inertia=np.diag([0.01, 0.01, 0.005]))
    model = b.build(np.float64)
    xml = to_mjcf(model)
    assert '<joint name="root" type="free" armature="0.3" damping="0.2"' in xml
    mj_model = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(xml))
    np.testing.assert_array_equal(mj_model.dof_armature[:6], [0.3] * 6)
    q, qd, qdd, tau, _ = random_batch(model, 6, 1)
    ref = mujoco_reference(mj_model, model, q[0], qd[0], qdd[0], tau[0])
    assert_close(jaxdyn.mass_matrix(model, q[0]), ref["mass_matrix"], np.float64, 1e-9)
    # Angular and linear armature differ: fine (jaxdyn's dofs 0-2 are MuJoCo's 3-5).
    mj_model.dof_armature[:6] = [0.5, 0.5, 0.5, 0.1, 0.2, 0.3]
    rt = from_mujoco(mj_model, dtype=np.float64)
    np.testing.assert_array_equal(np.asarray(rt.armature), [0.1, 0.2, 0.3, 0.5, 0.5, 0.5, 0])
    ref = mujoco_reference(mj_model, rt, q[0], qd[0], qdd[0], tau[0])
    assert_close(jaxdyn.mass_matrix(rt, q[0]), ref["mass_matrix"], np.float64, 1e-9)
    # Different armature along the world axes has no body-frame equivalent.
    mj_model.dof_armature[:6] = [0.5, 0.6, 0.5, 0.1, 0.2, 0.3]
    with pytest.raises(jaxdyn.ModelError, match="translational dofs"):
        from_mujoco(mj_model)
    with pytest.raises(jaxdyn.ModelError, match="identity placement"):
        to_mjcf(model.replace(joint_translation=model.joint_translation.at[0, 2].set(1.0)))


def _check_terms_hold_the_armature_term(m, q, qd, qdd):
    """C qd == c, Mdot - 2 C skew, Y pi == ID, analytical == autodiff derivatives."""
    from jaxdyn.derivatives import _rnea_partials_autodiff

    tau = jaxdyn.inverse_dynamics(m, q, qd, qdd)
    C = jaxdyn.coriolis_matrix(m, q, qd)
    assert_close(C @ qd, jaxdyn.coriolis_forces(m, q, qd), np.float64, 1e-12, what="C qd")
    Mdot = jax.jvp(lambda e: jaxdyn.mass_matrix(
        m, jaxdyn.integrate_configuration(m, q, e * qd, 1.0)), (0.0,), (1.0,))[1]
    assert_close(Mdot - 2 * C, -(Mdot - 2 * C).T, np.float64, 1e-12, what="Mdot - 2C")
    n = 10 * m.nbodies + m.nv  # inertial parameters and armature
    assert_close(jaxdyn.regressor(m, q, qd, qdd)[:, :n] @ jaxdyn.parameter_vector(m)[:n], tau,
                 np.float64, 1e-12, what="regressor")
    analytic = jaxdyn.inverse_dynamics_derivatives(m, q, qd, qdd)
    for got, ref in zip(analytic, _rnea_partials_autodiff(m, q, qd, qdd, None)):
        assert_close(got, ref, np.float64, 1e-12, what="derivatives")


def test_free_joint_armature_dynamics_match_mujoco():
    """Armature on every free-joint dof: MuJoCo's linear free dofs are the world-frame
    velocity of the body origin, so its armature force there is ``a R (vdot + w x v)``.
    ID, M, the bias forces and FD match MuJoCo C both ways (to_mjcf and from_mujoco, with
    angular and linear values that differ), and the velocity term is in every quantity that
    must hold it: Coriolis matrix, regressor, derivatives, the Lagrangian's torques."""
    b = jaxdyn.ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_body("base", joint="free", joint_name="root", mass=2.0, com=(0.1, 0.05, 0),
               inertia=np.diag([0.1, 0.2, 0.25]), armature=0.3)
    b.add_body("arm", parent="base", joint="revolute", axis=(0, 1, 0), xyz=(0, 0, 0.2),
               mass=1.0, com=(0, 0, 0.1), inertia=np.diag([0.01, 0.01, 0.005]), armature=0.02)
    model = b.build(np.float64)
    mj_model = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(to_mjcf(model)))
    q, qd, qdd, tau, _ = random_batch(model, 7, 3)
    for mj, m in ((mj_model, model), (mj_model, None)):
        if m is None:  # MuJoCo -> jaxdyn, angular and linear armature differing
            mj.dof_armature[:6] = [0.5, 0.5, 0.5, 0.1, 0.2, 0.3]
            m = from_mujoco(mj, dtype=np.float64)
        for k in range(len(q)):
            ref = mujoco_reference(mj, m, q[k], qd[k], qdd[k], tau[k])
            got = jaxdyn_quantities(m, q[k], qd[k], qdd[k], tau[k])
            for what in ("inverse_dynamics", "mass_matrix", "bias_forces", "forward_dynamics"):
                assert_close(got[what], ref[what], np.float64, 1e-9, what=f"{what} state {k}")
        # Without the term ID would be off by a (w x v) on the linear dofs: the test can fail.
        v = qd[k][:3], qd[k][3:6]
        assert np.linalg.norm(m.armature[3] * np.cross(*v)) > 1e-3
    qk, vk, ak = (jnp.asarray(x[0]) for x in (q, qd, qdd))
    for mod in (model, m):
        _check_terms_hold_the_armature_term(mod, qk, vk, ak)
    # The Lagrangian (kinetic energy 1/2 sum a qd^2) agrees where a free joint's three angular
    # values are equal (MuJoCo, like jaxdyn, adds no gyroscopic term for unequal ones).
    assert_close(jaxdyn.euler_lagrange_torques(model, qk, vk, ak),
                 jaxdyn.inverse_dynamics(model, qk, vk, ak), np.float64, 1e-9, what="Lagrangian")


def test_to_mjcf_rejects_what_mujoco_cannot_hold():
    b = jaxdyn.ModelBuilder()
    b.add_body("plate", joint="ball", mass=1.0, inertia=np.diag([0.1, 0.1, 0.3]))
    with pytest.raises(jaxdyn.ModelError, match="triangle inequality"):
        to_mjcf(b.build(np.float64))
    model = random_tree(0, 3, joint_types=("ball",), dtype=np.float64)
    model = model.replace(armature=model.armature.at[1].set(0.5))
    with pytest.raises(jaxdyn.ModelError, match="one armature"):
        to_mjcf(model)


def test_load_mjcf_errors(tmp_path):
    missing = tmp_path / "nope.xml"
    with pytest.raises(jaxdyn.ModelError, match="nope.xml"):
        load_mjcf(missing)
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(jaxdyn.ModelError, match="bad.xml"):
        load_mjcf(bad)


def test_from_mujoco_unsupported():
    body = ('<body name="b"><joint name="j" axis="0 1 0"/>'
            '<inertial pos="0 0 -1" mass="1" diaginertia="0.1 0.1 0.1"/>'
            '<site name="s"/></body>')
    base = f'<mujoco><worldbody>{body}</worldbody>{{}}</mujoco>'
    tendon = '<tendon><fixed name="t" armature="0.1"><joint joint="j" coef="1"/></fixed></tendon>'
    with pytest.raises(jaxdyn.ModelError, match="tendon 't'"):
        from_mujoco(mujoco.MjModel.from_xml_string(base.format(tendon)))
    equality = '<equality><joint joint1="j" polycoef="0.1 0 0 0 0"/></equality>'
    with pytest.warns(UserWarning, match="equality"):
        model = from_mujoco(mujoco.MjModel.from_xml_string(base.format(equality)))
    assert model.joint_names == ("j",)
    fluid = '<option density="1.2" viscosity="1e-5"/>'
    with pytest.warns(UserWarning, match=r"fluid forces \(opt.density=1.2, opt.viscosity=1e-05\)"):
        from_mujoco(mujoco.MjModel.from_xml_string(base.format(fluid)))
    shaped = ('<mujoco><option density="1000"/><worldbody><body name="b"><freejoint/>'
              '<geom name="hull" size="0.1" fluidshape="ellipsoid"/></body></worldbody></mujoco>')
    with pytest.warns(UserWarning, match="fluid shapes on 'hull'"):
        from_mujoco(mujoco.MjModel.from_xml_string(shaped))
    no_gravity = '<option><flag gravity="disable"/></option>'
    model = from_mujoco(mujoco.MjModel.from_xml_string(base.format(no_gravity)))
    np.testing.assert_array_equal(np.asarray(model.gravity), np.zeros(3))


# --------------------------------------------------------------------------------------------
# random_tree


def test_random_tree_is_seeded_and_valid():
    a = random_tree(11, 25, floating_base=True, dtype=np.float64)
    b = random_tree(11, 25, floating_base=True, dtype=np.float64)
    c = random_tree(12, 25, floating_base=True, dtype=np.float64)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert a.parents == b.parents
    assert not np.allclose(np.asarray(a.mass), np.asarray(c.mass))
    assert a.nbodies == 25 and a.joint_types[0] == "free" and a.parents[0] == -1
    assert set(a.joint_types[1:]) == {"revolute", "prismatic", "ball"}
    assert any(a.parents.count(p) > 1 for p in range(a.nbodies))  # it branches
    assert max(_depth(a, i) for i in range(a.nbodies)) >= 5       # and has long chains
    assert np.all(np.asarray(a.mass) > 0)
    for I in np.asarray(a.inertia):
        w = np.linalg.eigvalsh(I)
        assert w[0] > 0 and w[0] + w[1] >= w[2]
    fixed = random_tree(11, 25, dtype=np.float64)
    assert not fixed.has_floating_base
    with pytest.raises(ValueError, match="joint_types"):
        random_tree(0, 3, joint_types=("free",))
    with pytest.raises(ValueError, match="nbodies"):
        random_tree(0, 0)


def _depth(model, i):
    d = 0
    while i >= 0:
        i, d = model.parents[i], d + 1
    return d
