"""The embedded Panda against independent descriptions of the same robot: the
example-robot-data URDF (parsed here, and through Pinocchio) and MuJoCo (through to_mjcf)."""

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close
from reference import (
    disable_constraints_and_passive,
    erd_path,
    jaxdyn_quantities,
    pinocchio_reference,
)

import jaxdyn
from jaxdyn.robots.panda import panda

pin = pytest.importorskip("pinocchio")

URDF = erd_path("panda_description/urdf/panda.urdf")
ARM_LINKS = [f"panda_link{k}" for k in range(1, 8)]
HAND_LINKS = ["panda_hand", "panda_leftfinger", "panda_rightfinger"]
FINGER_JOINTS = ["panda_finger_joint1", "panda_finger_joint2"]


def _urdf_root():
    return ET.parse(URDF).getroot()


def _urdf_masses():
    return {link.get("name"): float(link.find("inertial/mass").get("value"))
            for link in _urdf_root().iter("link") if link.find("inertial") is not None}


def _pin_arm_model(with_hand):
    """Pinocchio model of the erd URDF: fingers locked closed (with hand), or the hand and
    fingers removed from the URDF text (arm only)."""
    if with_hand:
        full = pin.buildModelFromUrdf(URDF)
        lock = [full.getJointId(n) for n in FINGER_JOINTS]
        return pin.buildReducedModel(full, lock, pin.neutral(full))
    root = _urdf_root()
    for el in list(root):
        names = {el.get("name"), *(c.get("link") for c in el.findall("child"))}
        if names & set(HAND_LINKS + ["panda_hand_tcp"]):
            root.remove(el)
    return pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))


def _random_states(model, n, seed):
    rng = np.random.default_rng(seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    qs = np.asarray(jax.vmap(lambda k: jaxdyn.random_configuration(model, k))(keys), float)
    return [(qs[i], rng.normal(size=7), rng.normal(size=7), 10 * rng.normal(size=7))
            for i in range(n)]


def test_structure_and_names():
    model = panda(np.float64)
    assert (model.nq, model.nv, model.nbodies) == (7, 7, 7)
    assert model.joint_names == tuple(f"panda_joint{k}" for k in range(1, 8))
    assert model.body_names == tuple(ARM_LINKS)
    assert model.parents == (-1, 0, 1, 2, 3, 4, 5)
    assert {"panda_link0", "panda_link8"} <= set(model.frame_names)
    np.testing.assert_array_equal(np.asarray(model.gravity), [0.0, 0.0, -9.81])
    hand = panda(np.float64, with_hand=True)
    assert {"panda_hand", "panda_hand_tcp", "panda_leftfinger"} <= set(hand.frame_names)


def test_default_dtype_is_float32_without_x64():
    # conftest enables x64, so the default here is float64; float32 on request.
    assert panda(np.float32).dtype == jnp.float32
    assert panda().dtype == jax.dtypes.canonicalize_dtype(jnp.float64)


@pytest.mark.parametrize("q_kind", ["within_limits", "anywhere"])
@pytest.mark.parametrize("with_hand", [False, True], ids=["arm", "hand"])
def test_frame_poses_match_pinocchio(dtype, with_hand, q_kind):
    model = panda(dtype, with_hand=with_hand)
    pm = pin.buildModelFromUrdf(URDF)
    pd = pm.createData()
    names = ["panda_link0", *ARM_LINKS, "panda_link8"]
    if with_hand:
        names += ["panda_hand", "panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"]
    tol = 1e-9 if dtype == np.float64 else 2e-6
    rng = np.random.default_rng(0)
    poses = _frame_poses
    for trial in range(20):
        if q_kind == "within_limits":
            q = np.asarray(jaxdyn.random_configuration(model, jax.random.PRNGKey(trial)), float)
        else:
            q = rng.uniform(-np.pi, np.pi, 7)
        q_pin = np.concatenate([q, np.zeros(2)])  # fingers closed
        pin.framesForwardKinematics(pm, pd, q_pin)
        R, p = poses(model, jnp.asarray(q, dtype))
        R, p = np.asarray(R, float), np.asarray(p, float)
        for name in names:
            f = model.frame_index(name)
            ref = pd.oMf[pm.getFrameId(name)]
            np.testing.assert_allclose(p[f], ref.translation, rtol=0, atol=tol,
                                       err_msg=f"{name} position at q={q}")
            if name == "panda_rightfinger":
                continue  # frame orientation of a closed finger: the URDF's own choice
            np.testing.assert_allclose(R[f], ref.rotation, rtol=0, atol=tol,
                                       err_msg=f"{name} orientation at q={q}")


_frame_poses = jax.jit(jaxdyn.frame_poses)


def test_zero_pose_flange_from_dh():
    """At q = 0 the flange is at (a4 + a5 + a7, 0, d1 + d3 + d5 - d_flange) (Franka DH)."""
    model = panda(np.float64)
    _, p = _frame_poses(model, jnp.zeros(7))
    expected = [0.0825 - 0.0825 + 0.088, 0.0, 0.333 + 0.316 + 0.384 - 0.107]
    np.testing.assert_allclose(np.asarray(p[model.frame_index("panda_link8")]), expected,
                               atol=1e-12)


@pytest.mark.parametrize("with_hand", [False, True], ids=["arm", "hand"])
def test_total_mass_is_sum_of_source_masses(with_hand):
    masses = _urdf_masses()
    moving = ARM_LINKS + (HAND_LINKS if with_hand else [])
    expected = sum(masses[n] for n in moving)
    model = panda(np.float64, with_hand=with_hand)
    assert float(model.total_mass()) == pytest.approx(expected, rel=1e-12)
    np.testing.assert_allclose(np.asarray(model.mass[:6]),
                               [masses[n] for n in ARM_LINKS[:6]], rtol=1e-12)


def test_limits_match_urdf():
    model = panda(np.float64)
    limits = {j.get("name"): (float(j.find("limit").get("lower")),
                              float(j.find("limit").get("upper")))
              for j in _urdf_root().iter("joint") if j.get("type") == "revolute"}
    for i, name in enumerate(model.joint_names):
        assert (float(model.q_lower[i]), float(model.q_upper[i])) == limits[name]


@pytest.mark.parametrize("with_hand", [False, True], ids=["arm", "hand"])
def test_dynamics_match_pinocchio(with_hand):
    """ID, M, h and FD against Pinocchio on the URDF: this checks every inertial number."""
    model = panda(np.float64, with_hand=with_hand)
    pm = _pin_arm_model(with_hand)
    assert pm.nv == 7
    for q, qd, qdd, tau in _random_states(model, 10, seed=1):
        ref = pinocchio_reference(pm, model, q, qd, qdd, tau)
        for name, value in _dynamics(model, q, qd, qdd, tau).items():
            assert_close(value, ref[name], np.float64, rtol=1e-10, what=name)


@jax.jit
def _dynamics(model, q, qd, qdd, tau):
    # One compiled function for the four kernels (compiles much faster than four).
    return jaxdyn_quantities(model, q, qd, qdd, tau)


def test_mass_matrix_symmetric_positive_definite(dtype):
    model = panda(dtype)
    M = jax.jit(jax.vmap(lambda k: jaxdyn.mass_matrix(
        model, jaxdyn.random_configuration(model, k))))(jax.random.split(jax.random.PRNGKey(3), 64))
    M = np.asarray(M, float)
    scale = np.abs(M).max()
    assert np.abs(M - np.swapaxes(M, 1, 2)).max() <= 1e-6 * scale
    eig = np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, 1, 2)))
    assert eig.min() > 1e-4, f"smallest eigenvalue of M: {eig.min()}"


def test_armature_and_damping_options():
    q = jnp.asarray(np.random.default_rng(4).uniform(-1, 1, 7))
    base = panda(np.float64)
    menagerie = panda(np.float64, armature=0.1, damping=1.0)
    mass_matrix = jax.jit(jaxdyn.mass_matrix)
    dM = np.asarray(mass_matrix(menagerie, q) - mass_matrix(base, q))
    np.testing.assert_allclose(dM, 0.1 * np.eye(7), atol=1e-12)
    qd = jnp.arange(7.0)
    np.testing.assert_allclose(np.asarray(jaxdyn.joint_damping_forces(menagerie, qd)), -qd)
    per_joint = panda(np.float64, armature=np.arange(7) * 0.01)
    np.testing.assert_allclose(np.asarray(per_joint.armature), np.arange(7) * 0.01)
    with pytest.raises(ValueError, match="armature"):
        panda(armature=-1.0)
    with pytest.raises(ValueError, match="damping"):
        panda(damping=[1.0, 2.0])


def _mujoco_full_m(mujoco, mj, d):
    M = np.zeros((mj.nv, mj.nv))
    try:
        mujoco.mj_fullM(mj, d, M)  # MuJoCo >= 3.5: (m, d, dst)
    except TypeError:
        mujoco.mj_fullM(mj, M, d.qM)  # older: (m, dst, qM)
    return M


@pytest.mark.parametrize("with_hand", [False, True], ids=["arm", "hand"])
def test_loads_in_mujoco_and_agrees(with_hand):
    """to_mjcf's MuJoCo model: all hinges, so qpos/qvel/qacc are q/qd/qdd in name order."""
    mujoco = pytest.importorskip("mujoco")
    try:
        from jaxdyn.io.mujoco import to_mjcf
    except ImportError:
        pytest.skip("jaxdyn.io.mujoco.to_mjcf is not available yet")
    model = panda(np.float64, with_hand=with_hand)
    mj = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(to_mjcf(model)))
    assert (mj.nq, mj.nv) == (7, 7)
    assert float(np.sum(mj.body_mass)) == pytest.approx(float(model.total_mass()), rel=1e-9)
    dof = [int(mj.jnt_dofadr[mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, n)])
           for n in model.joint_names]
    d = mujoco.MjData(mj)
    for q, qd, qdd, tau in _random_states(model, 5, seed=2):
        got = _dynamics(model, q, qd, qdd, tau)
        d.qpos[dof], d.qvel[dof], d.qacc[dof] = q, qd, qdd
        mujoco.mj_inverse(mj, d)
        assert_close(got["inverse_dynamics"], d.qfrc_inverse[dof], np.float64, rtol=1e-9,
                     what="inverse_dynamics")
        assert_close(got["mass_matrix"], _mujoco_full_m(mujoco, mj, d)[np.ix_(dof, dof)],
                     np.float64, rtol=1e-9, what="mass_matrix")
        d.qfrc_applied[dof] = tau
        mujoco.mj_forward(mj, d)
        assert_close(got["forward_dynamics"], d.qacc[dof], np.float64, rtol=1e-9,
                     what="forward_dynamics")
