"""``jaxdyn.io.urdf``: what a URDF becomes, and a clear error for every input it cannot take.

Every bad-input test writes a tiny URDF into ``tmp_path`` and checks the exception type AND
that the message names the file and the offending joint or link.
"""

from __future__ import annotations

import re

import jax
import numpy as np
import pytest
from helpers import assert_close

import jaxdyn
from jaxdyn.io.urdf import load_urdf, load_urdf_string

INERTIAL = """<inertial><origin xyz="{com}" rpy="{rpy}"/><mass value="{mass}"/>
  <inertia ixx="{ixx}" ixy="{ixy}" ixz="{ixz}" iyy="{iyy}" iyz="{iyz}" izz="{izz}"/></inertial>"""


def link(name, mass=1.0, com="0 0 0.1", rpy="0 0 0", ixx=0.02, iyy=0.03, izz=0.04, ixy=0.0,
         ixz=0.0, iyz=0.0, extra=""):
    """A <link>; ``mass=None`` gives one without <inertial>."""
    if mass is None:
        return f'<link name="{name}">{extra}</link>'
    inertial = INERTIAL.format(com=com, rpy=rpy, mass=mass, ixx=ixx, iyy=iyy, izz=izz,
                               ixy=ixy, ixz=ixz, iyz=iyz)
    return f'<link name="{name}">{inertial}{extra}</link>'


def joint(name, parent, child, type="revolute", xyz="0 0 0.5", rpy="0 0 0", axis="0 0 1",
          limit='<limit lower="-1" upper="1" effort="1" velocity="1"/>', extra=""):
    axis_el = "" if axis is None else f'<axis xyz="{axis}"/>'
    return (f'<joint name="{name}" type="{type}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>{axis_el}{limit}{extra}'
            "</joint>")


def robot(*elements):
    return '<?xml version="1.0"?>\n<robot name="test">' + "".join(elements) + "</robot>"


def chain():
    """base -> j1 -> l1 -> j2 -> l2: a valid two-link arm."""
    return [link("base"), link("l1"), link("l2"),
            joint("j1", "base", "l1"), joint("j2", "l1", "l2", axis="0 1 0")]


@pytest.fixture
def write(tmp_path):
    def _write(text, name="robot.urdf"):
        path = tmp_path / name
        path.write_text(text)
        return path
    return _write


def assert_error(path, exc, *words, **kw):
    """load_urdf(path) raises ``exc`` whose message names the file and every word."""
    with pytest.raises(exc) as info:
        load_urdf(path, **kw)
    msg = str(info.value)
    assert str(path) in msg, f"message does not name the file: {msg}"
    for w in words:
        assert w in msg, f"message does not name {w!r}: {msg}"
    return msg


# ---- bad inputs ----------------------------------------------------------------------------


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.urdf"
    assert_error(path, FileNotFoundError)


def test_malformed_xml(write):
    # Truncated document: yourdfpy alone would "recover" a partial robot and only log.
    text = robot(*chain())[:-40]
    assert_error(write(text), jaxdyn.ModelError, "malformed XML")


def test_empty_file(write):
    assert_error(write(""), jaxdyn.ModelError, "malformed XML")


def test_not_a_robot(write):
    assert_error(write("<sdf><model/></sdf>"), jaxdyn.ModelError, "<sdf>")


def test_xacro_file(write):
    text = robot(*chain()).replace(
        '<robot name="test">',
        '<robot name="test" xmlns:xacro="http://www.ros.org/wiki/xacro">'
        '<xacro:property name="L" value="0.5"/>')
    assert_error(write(text, "arm.urdf.xacro"), jaxdyn.ModelError, "xacro")


def test_robot_without_name(write):
    text = robot(*chain()).replace('<robot name="test">', "<robot>")
    assert_error(write(text), jaxdyn.ModelError, "<robot>", "'name'")


def test_joint_without_type(write):
    text = robot(*chain()).replace('type="revolute"', "", 1)
    assert_error(write(text), jaxdyn.ModelError, "joint 'j1'", "'type'")


@pytest.mark.parametrize("jtype", ["planar", "floating"])
def test_unsupported_joint_types(write, jtype):
    text = robot(link("base"), link("l1"), joint("slider", "base", "l1", type=jtype))
    assert_error(write(text), jaxdyn.ModelError, f"unsupported joint type '{jtype}'",
                 "joint 'slider'")


def test_unknown_joint_type(write):
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1", type="hinge"))
    assert_error(write(text), jaxdyn.ModelError, "unknown joint type 'hinge'", "joint 'j1'")


def test_mimic_joint(write):
    text = robot(*chain(), link("l3"),
                 joint("j3", "l1", "l3", extra='<mimic joint="j2" multiplier="2"/>'))
    path = write(text)
    assert_error(path, jaxdyn.ModelError, "joint 'j3' mimics 'j2'", "couple_mimic=True")
    # Opt in: an independent joint, as Pinocchio's URDF parser does by default.
    model = load_urdf(path, ignore_mimic=True)
    assert model.joint_names == ("j1", "j2", "j3")


def test_mimic_on_fixed_joint_is_ignored(write):
    text = robot(*chain(), link("l3"),
                 joint("weld", "l2", "l3", type="fixed", extra='<mimic joint="j2"/>'))
    assert load_urdf(write(text)).nv == 2


def test_link_with_two_parents(write):
    text = robot(*chain(), joint("j3", "base", "l2"))
    assert_error(write(text), jaxdyn.ModelError, "link 'l2'", "'j2'", "'j3'", "closed")


def test_closed_loop_without_root(write):
    text = robot(link("a"), link("b"), joint("ab", "a", "b"), joint("ba", "b", "a"))
    assert_error(write(text), jaxdyn.ModelError, "no root link", "closed loop")


def test_closed_loop_apart_from_root(write):
    text = robot(*chain(), link("c"), link("d"), joint("cd", "c", "d"), joint("dc", "d", "c"))
    assert_error(write(text), jaxdyn.ModelError, "'c'", "'d'", "closed loop")


def test_joint_to_itself(write):
    text = robot(*chain(), joint("loop", "l2", "l2"))
    assert_error(write(text), jaxdyn.ModelError, "joint 'loop'", "'l2'")


def test_several_roots(write):
    text = robot(*chain(), link("stray"))
    assert_error(write(text), jaxdyn.ModelError, "several root links", "'base'", "'stray'")


@pytest.mark.parametrize("end", ["parent", "child"])
def test_joint_naming_unknown_link(write, end):
    links = {"parent": "ghost", "child": "l1"} if end == "parent" else {"parent": "base",
                                                                          "child": "ghost"}
    text = robot(link("base"), link("l1"), joint("j1", links["parent"], links["child"]))
    assert_error(write(text), jaxdyn.ModelError, "joint 'j1'", f"unknown {end} link 'ghost'")


def test_negative_mass(write):
    text = robot(link("base"), link("l1", mass=-2.0), joint("j1", "base", "l1"))
    assert_error(write(text), jaxdyn.ModelError, "'l1'", "negative mass")


@pytest.mark.parametrize("bad", [{"ixx": -0.5}, {"ixy": 0.5}], ids=["negative", "off_diag"])
def test_inertia_not_positive_semidefinite(write, bad):
    text = robot(link("base"), link("l1", **bad), joint("j1", "base", "l1"))
    assert_error(write(text), jaxdyn.ModelError, "'l1'", "positive semi-definite")


def test_invalid_inertia_warn_keeps_it(write):
    text = robot(link("base"), link("l1", ixx=-0.5), joint("j1", "base", "l1"))
    with pytest.warns(UserWarning, match=r"body 'l1' .*not positive semi-definite.*kept as given"):
        model = load_urdf(write(text), invalid_inertia="warn", dtype=np.float64)
    assert float(model.inertia[0, 0, 0]) == -0.5
    with pytest.raises(ValueError, match="invalid_inertia must be 'raise' or 'warn'"):
        load_urdf(write(text), invalid_inertia="clip")


def test_zero_mass_link_moving_massive_children_is_fine(write):
    """Massless links are legal URDF; only a joint that moves nothing with inertia is not."""
    text = robot(link("base"), link("l1", mass=0.0, ixx=0, iyy=0, izz=0), link("l2"),
                 joint("j1", "base", "l1"), joint("j2", "l1", "l2", axis="0 1 0"))
    model = load_urdf(write(text), dtype=np.float64)
    assert float(model.mass[0]) == 0.0
    assert np.all(np.linalg.eigvalsh(jaxdyn.mass_matrix(model, np.array([0.3, 0.4]))) > 0)


@pytest.mark.parametrize("where", ["ixx", "mass", "com"])
def test_nan_inertial(write, where):
    kw = {"ixx": "nan"} if where == "ixx" else {"mass": "nan"} if where == "mass" else {
        "com": "0 nan 0"}
    text = robot(link("base"), link("l1", **kw), joint("j1", "base", "l1"))
    msg = assert_error(write(text), jaxdyn.ModelError, "'l1'")
    assert re.search("finite|nan", msg, re.IGNORECASE), msg


def test_missing_inertia_attribute(write):
    # yourdfpy would silently use ixx = 1.0; urdfdom (and so Pinocchio) refuses the file.
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1")).replace(
        'ixx="0.02" ', "", 1)
    assert_error(write(text), jaxdyn.ModelError, "link 'base'", "'ixx'")


def test_inertial_without_mass(write):
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1")).replace(
        '<mass value="1.0"/>', "", 2)
    assert_error(write(text), jaxdyn.ModelError, "link 'base'", "<mass>")


def test_massless_moving_link(write):
    text = robot(link("base"), link("l1", mass=None), joint("j1", "base", "l1"))
    assert_error(write(text), jaxdyn.ModelError, "'j1'", "'l1'", "massless")


def test_revolute_without_limit(write):
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1", limit=""))
    assert_error(write(text), jaxdyn.ModelError, "joint 'j1'", "<limit>")


@pytest.mark.parametrize("bad", ['xyz="0 0"', 'xyz="0 zero 1"'])
def test_bad_numbers(write, bad):
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1")).replace(
        'xyz="0 0 0.5"', bad)
    assert_error(write(text), jaxdyn.ModelError, "joint 'j1'", "<origin")


def test_zero_axis(write):
    text = robot(link("base"), link("l1"), joint("j1", "base", "l1", axis="0 0 0"))
    assert_error(write(text), jaxdyn.ModelError, "'j1'", "axis is zero")


def test_duplicate_names(write):
    assert_error(write(robot(*chain(), link("l1"))), jaxdyn.ModelError, "link 'l1'",
                 "duplicate")
    text = robot(*chain(), link("l3"), joint("j2", "l2", "l3"))
    assert_error(write(text, "b.urdf"), jaxdyn.ModelError, "joint 'j2'", "duplicate")


def test_string_errors_name_the_source():
    with pytest.raises(jaxdyn.ModelError, match="my_robot_text"):
        load_urdf_string(robot(link("a"), link("b")), source="my_robot_text")


# ---- what a URDF becomes -----------------------------------------------------------------


def test_missing_meshes_are_fine(write):
    mesh = ('<visual><geometry><mesh filename="package://nowhere/meshes/{0}.stl"/></geometry>'
            '</visual><collision><geometry><mesh filename="does/not/exist/{0}.dae" '
            'scale="1 1 1"/></geometry></collision>')
    text = robot(link("base", extra=mesh.format("base")), link("l1", extra=mesh.format("l1")),
                 joint("j1", "base", "l1"))
    model = load_urdf(write(text), dtype=np.float64)
    assert model.nv == 1 and model.body_names == ("l1",)


def test_values_and_conventions(write):
    """Placement, axis default, limits, damping, continuous joints and the inertia rotation,
    checked against values computed here by hand."""
    roll = 0.3
    text = robot(
        link("base"),
        link("l1", com="0.1 0.2 0.3", rpy=f"{roll} 0 0", ixx=0.01, iyy=0.02, izz=0.03),
        link("l2"),
        joint("j1", "base", "l1", xyz="1 2 3", rpy="0 0 1.5707963267948966", axis=None,
              limit='<limit lower="-0.5" upper="0.7" effort="1" velocity="1"/>',
              extra='<dynamics damping="0.25" friction="3"/>'),
        joint("j2", "l1", "l2", type="continuous", limit=""),
    )
    model = load_urdf(write(text), dtype=np.float64)
    assert model.joint_types == ("revolute", "continuous")
    assert model.joint_names == ("j1", "j2")
    np.testing.assert_allclose(model.joint_axis[0], [1, 0, 0])  # URDF default axis
    np.testing.assert_allclose(model.joint_axis[1], [0, 0, 1])
    np.testing.assert_allclose(model.joint_translation[0], [1, 2, 3])
    np.testing.assert_allclose(model.joint_rotation[0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]],
                               atol=1e-15)  # yaw 90 degrees
    np.testing.assert_allclose(model.q_lower, [-0.5, -np.inf])
    np.testing.assert_allclose(model.q_upper, [0.7, np.inf])
    np.testing.assert_allclose(model.damping, [0.25, 0.0])
    np.testing.assert_allclose(model.armature, [0.0, 0.0])
    np.testing.assert_allclose(model.com[0], [0.1, 0.2, 0.3])
    c, s = np.cos(roll), np.sin(roll)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    np.testing.assert_allclose(model.inertia[0], Rx @ np.diag([0.01, 0.02, 0.03]) @ Rx.T,
                               atol=1e-15)
    # The root link is welded to the world and stays a frame there.
    assert model.frame_bodies[model.frame_index("base")] == -1


def test_depth_first_in_file_order(write):
    text = robot(link("base"), link("a"), link("a1"), link("b"), link("b1"), link("a2"),
                 joint("jb", "base", "b"), joint("ja", "base", "a"),
                 joint("ja2", "a", "a2"), joint("jb1", "b", "b1"), joint("ja1", "a", "a1"))
    model = load_urdf(write(text))
    assert model.body_names == ("b", "b1", "a", "a2", "a1")
    assert model.parents == (-1, 0, -1, 2, 2)


def test_string_and_file_agree(write):
    text = robot(*chain())
    a = load_urdf(write(text), dtype=np.float64)
    b = load_urdf_string(text, dtype=np.float64)
    assert a.body_names == b.body_names and a.parents == b.parents
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(x, y)


def test_dtype(write):
    assert load_urdf(write(robot(*chain())), dtype=np.float32).dtype == np.float32


def test_floating_base(write):
    model = load_urdf(write(robot(*chain())), floating_base=True, dtype=np.float64)
    assert model.nq == model.nv + 1 == 9
    assert model.joint_types[0] == "free" and model.joint_names[0] == "root_joint"
    assert model.body_names[0] == "base" and model.parents == (-1, 0, 1)
    assert model.has_floating_base


def _dynamics_and_tip_one(model, q, qd, qdd):
    R, p = jaxdyn.frame_poses(model, q)
    return jaxdyn.inverse_dynamics(model, q, qd, qdd), jaxdyn.mass_matrix(model, q), R, p


# One compile per model structure and dtype, vmapped over a batch of states.
_dynamics_and_tip = jax.jit(jax.vmap(_dynamics_and_tip_one, in_axes=(None, 0, 0, 0)))


def _shift_inertia(m, c, I_c, R, p):
    """Inertia of a body given in frame B (mass m, com c, I about c), in frame A where
    X_A_B = (R, p): returns (com in A, inertia about that com in A axes)."""
    return R @ c + p, R @ I_c @ R.T


def test_fixed_joint_folding(write, dtype):
    """A link welded by a fixed joint: mass kept, frames kept, dynamics equal to one body
    whose inertia is merged here by hand (parallel-axis theorem)."""
    rpy_fix = (0.2, -0.4, 0.9)
    xyz_fix = np.array([0.1, -0.05, 0.3])
    text = robot(
        link("base"),
        link("l1", mass=1.5, com="0 0.05 0.2", ixx=0.02, iyy=0.03, izz=0.015, ixy=0.001),
        link("tool", mass=0.7, com="0.02 0 0.04", rpy="0.1 0.2 0.3", ixx=0.004, iyy=0.005,
             izz=0.006),
        link("tip", mass=None),
        link("l2", mass=0.9, com="0 0 0.25", ixx=0.01, iyy=0.01, izz=0.002),
        joint("j1", "base", "l1", axis="0 1 0"),
        joint("weld", "l1", "tool", type="fixed", xyz=" ".join(map(str, xyz_fix)),
              rpy=" ".join(map(str, rpy_fix)), limit=""),
        joint("weld_tip", "tool", "tip", type="fixed", xyz="0 0 0.1", limit=""),
        joint("j2", "tool", "l2", axis="1 0 0", xyz="0 0.1 0.2"),
    )
    model = load_urdf(write(text), dtype=dtype)
    assert model.body_names == ("l1", "l2")
    assert {"base", "l1", "tool", "tip", "l2"} <= set(model.frame_names)
    assert model.frame_bodies[model.frame_index("tip")] == 0
    assert_close(model.total_mass(), 1.5 + 0.7 + 0.9, dtype)

    # Merge "tool" into "l1" by hand.
    R_fix = jaxdyn.builder.rpy_matrix(rpy_fix)
    R_in = jaxdyn.builder.rpy_matrix((0.1, 0.2, 0.3))
    m1, c1, I1 = 1.5, np.array([0, 0.05, 0.2]), np.array(
        [[0.02, 0.001, 0], [0.001, 0.03, 0], [0, 0, 0.015]])
    c_t, I_t = _shift_inertia(0.7, np.array([0.02, 0, 0.04]),
                              R_in @ np.diag([0.004, 0.005, 0.006]) @ R_in.T, R_fix, xyz_fix)
    m = m1 + 0.7
    c = (m1 * c1 + 0.7 * c_t) / m
    I = np.zeros((3, 3))
    for mk, ck, Ik in ((m1, c1, I1), (0.7, c_t, I_t)):
        d = ck - c
        I += Ik + mk * (d @ d * np.eye(3) - np.outer(d, d))
    b = jaxdyn.ModelBuilder()
    b.add_body("l1", joint="revolute", axis=(0, 1, 0), xyz=(0, 0, 0.5), mass=m, com=c,
               inertia=I, lower=-1, upper=1)
    b.add_body("l2", parent="l1", joint="revolute", axis=(1, 0, 0),
               xyz=R_fix @ np.array([0, 0.1, 0.2]) + xyz_fix, rotation=R_fix, mass=0.9,
               com=(0, 0, 0.25), inertia=np.diag([0.01, 0.01, 0.002]), lower=-1, upper=1)
    merged = b.build(dtype)

    assert (merged.parents, merged.joint_types) == (model.parents, model.joint_types)
    # The hand-merged numbers in the loaded model's structure (same pytree: one compile).
    dyn_fields = ("joint_rotation", "joint_translation", "joint_axis", "mass", "com",
                  "inertia", "armature", "gravity")
    merged = model.replace(**{f: getattr(merged, f) for f in dyn_fields})
    rng = np.random.default_rng(0)
    q, qd, qdd = (rng.standard_normal((3, 2)).astype(dtype) for _ in range(3))
    q[0] = 0.0
    ours, hand = _dynamics_and_tip(model, q, qd, qdd), _dynamics_and_tip(merged, q, qd, qdd)
    for a, b, what in zip(ours, hand, ("inverse dynamics", "mass matrix", "", "")):
        if what:
            assert_close(a, b, dtype, what=f"{what}: folded vs merged by hand")
    # The welded tip frame sits 0.1 along the tool's z axis (at q = 0: the first state).
    R, p = ours[2][0], ours[3][0]
    tip = model.frame_index("tip")
    assert_close(p[tip], np.array([0, 0, 0.5]) + xyz_fix + R_fix @ np.array([0, 0, 0.1]),
                 dtype)
    assert_close(R[tip], R_fix, dtype)


# ---- leniency where urdfdom (Pinocchio) is lenient: load with a warning --------------------


def _same_model(a, b):
    for name in ("mass", "com", "inertia", "joint_translation", "joint_rotation", "joint_axis"):
        np.testing.assert_array_equal(np.asarray(getattr(a, name)), np.asarray(getattr(b, name)))


@pytest.mark.parametrize("head, why", [
    ('<?xml version="0.0" ?>\n', "version other than 1.x"),
    ('\n  <?xml version="1.0" encoding="utf-8"?>\n', "does not open the file"),
    ('<!-- a comment -->\n<?xml version="1.0"?>\n', "does not open the file"),
])
def test_odd_xml_declaration_is_ignored_with_a_warning(write, head, why):
    body = robot(*chain()).split("\n", 1)[1]
    path = write(head + body)
    with pytest.warns(UserWarning, match=f"{re.escape(str(path))}: the XML declaration .* {why}"):
        model = load_urdf(path)
    _same_model(model, load_urdf(write(robot(*chain()), "clean.urdf")))


def test_lower_limit_above_upper_is_unlimited(write):
    parts = chain()
    parts[3] = joint("j1", "base", "l1", limit='<limit lower="1" upper="-1" effort="1" '
                                               'velocity="1"/>')
    path = write(robot(*parts))
    with pytest.warns(UserWarning, match=f"{re.escape(str(path))}: joint 'j1' has lower limit "
                                         "1 > upper limit -1; treated as unlimited"):
        model = load_urdf(path)
    b = model.body_names.index("l1")
    assert np.isneginf(model.q_lower[b]) and np.isposinf(model.q_upper[b])
    assert model.q_lower[model.body_names.index("l2")] == -1.0  # the other joint keeps its own


@pytest.mark.parametrize("geometry, what", [
    ('<plane normal="0 0 1"/>', "<plane>"),
    ('<cdf filename="ground.cdf"/>', "<cdf>"),
    ("", "an empty <geometry>"),
])
def test_unknown_geometry_is_ignored_with_a_warning(write, geometry, what):
    shapes = (f'<visual><geometry><box size="1 1 1"/></geometry></visual>'
              f'<collision><geometry>{geometry}</geometry></collision>')
    parts = chain()
    parts[1] = link("l1", extra=shapes)
    path = write(robot(*parts))
    with pytest.warns(UserWarning, match=f"link 'l1' has {re.escape(what)} in its <collision>"):
        model = load_urdf(path)
    _same_model(model, load_urdf(write(robot(*chain()), "clean.urdf")))


def test_leniency_keeps_the_strict_checks(write):
    """Truncated XML, missing inertia entries and negative masses stay errors."""
    text = '<?xml version="0.0" ?>\n' + robot(*chain()).split("\n", 1)[1]
    with pytest.warns(UserWarning, match="XML declaration"), pytest.raises(
            jaxdyn.ModelError, match="malformed XML"):
        load_urdf(write(text[:-30]))
    parts = chain()
    parts[1] = link("l1", mass=-1.0, extra='<visual><geometry><plane/></geometry></visual>')
    with pytest.warns(UserWarning, match="<plane>"), pytest.raises(jaxdyn.ModelError,
                                                                 match="negative mass"):
        load_urdf(write(robot(*parts)))
