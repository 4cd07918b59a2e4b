"""MuJoCo's convex collider (``jaxdyn.collision.gjk``: GJK, EPA and multiCCD face clipping)
against MuJoCo C, contact by contact.

Each model is two free bodies with one geom each; at a pose ``d.qpos`` MuJoCo's ``mj_forward``
gives the contacts (``d.ncon``, ``d.contact``) and the geoms' world poses, which are passed to
the pair function in MuJoCo's order (the lower geom type first) with MuJoCo's margin. Meshes
are given by their vertices in the MJCF: an irregular polyhedron of 14 vertices (MuJoCo's
hill-climbing support), a hexagonal prism of 12 (planar faces of 6 and 4 vertices) and a
frustum of 8 (MuJoCo's exhaustive support, quadrilateral faces); their vertices and hull
polygons come from the compiled ``MjModel`` as ``load_scene`` reads them
(``jaxdyn.io.scene._meshes``).

The valid slots must be MuJoCo's contacts: as many, packed first, each MuJoCo contact matched
to a slot of the same distance, position and normal. The port follows MuJoCo's branches and
floating-point operations, so most contacts agree to rounding (1e-12); GJK and EPA iterate on
curved surfaces until a tolerance (``ccd_tolerance``, 1e-6), so a last-bit difference in an
early step can end them at another point within it: distances then agree to the tolerance and
positions and normals to what that tolerance leaves them on a curved surface (``TOL``;
observed: 1e-7, 4e-5 and 1e-3 at most, at one pose in 256). Where EPA ends on one of two
coplanar faces of its polytope (both at the same depth) the clipped contacts are MuJoCo's in
another order: such a slot is matched by position.

float64 is on for the whole suite (``conftest.py``). Each pair function is ``jit(vmap(...))``-ed
once per dtype, over batches of ``BATCH`` poses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdyn.collision import driver, gjk
from jaxdyn.collision.geoms import pad_meshes
from jaxdyn.collision.primitives import Shape
from jaxdyn.io.scene import _meshes

mujoco = pytest.importorskip("mujoco")

BATCH = 256
EXACT = 1e-10  # rounding
# within the CCD tolerance: EPA bounds the depth to ccd_tolerance (1e-6), which on a curved
# surface of radius r leaves the normal to sqrt(2e-6 / r) (3e-3 at 0.2 m) and the point to r
# times that
TOL = {"dist": 1e-6, "pos": 1e-3, "normal": 1e-2}
TOL_ALL = np.array([TOL["dist"], TOL["pos"], TOL["normal"]])
TOL32 = 1e-3
# poses where a last-bit difference ends EPA on another face of its polytope (XLA's vectorised
# code rounds differently by batch size and compile flags): MuJoCo's EPA can stop early on a
# support vertex it already has, found once the polytope is not exactly convex
MIN_AGREE = 0.99


def _polyhedron():
    """14 points on an ellipsoid: an irregular convex polyhedron of triangles."""
    p = np.random.default_rng(123).normal(size=(14, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True) * [0.3, 0.25, 0.2]


def _prism():
    """An irregular hexagonal prism: 12 vertices, hexagons on top and bottom."""
    ang = np.arange(6) * np.pi / 3 + 0.2
    rad = [0.3, 0.26, 0.31, 0.28, 0.33, 0.27]
    return np.array([[r * np.cos(a), r * np.sin(a), z] for z in (-0.12, 0.12)
                     for a, r in zip(ang, rad)])


def _frustum():
    """A rectangular frustum: 8 vertices, planar quadrilateral faces."""
    return np.array([[x * (0.25 if z < 0 else 0.15), y * (0.2 if z < 0 else 0.12), 0.15 * z]
                     for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)]) + [0.01, -0.02, 0.0]


def _bumped():
    """A box with a vertex just off its top and one off a side: 10 hull vertices, two of them
    inside a polygon MuJoCo merges from nearly coplanar faces (its support moves them to the
    polygon's outline)."""
    box = [[x, y, z] for x in (-0.2, 0.2) for y in (-0.15, 0.15) for z in (-0.1, 0.1)]
    return np.array(box + [[0.03, 0.02, 0.1 + 2e-6], [0.2 + 1e-6, 0.01, 0.02]])


MESHES = {"poly": _polyhedron(), "prism": _prism(), "frustum": _frustum(), "bumped": _bumped()}
ASSETS = "".join(f'<mesh name="{k}" vertex="{" ".join(f"{x:.6f}" for x in v.ravel())}"/>'
                 for k, v in MESHES.items())
MJCF = """
<mujoco>
  <option gravity="0 0 0"/>
  <asset>{assets}</asset>
  <worldbody>
    <body><freejoint/><geom {g1} margin="{m}"/></body>
    <body><freejoint/><geom {g2} margin="{m}"/></body>
  </worldbody>
</mujoco>
"""

# pair kind: (geom 0, geom 1) MJCF attributes, MuJoCo's order (lower type first)
PAIRS = {
    "box_mesh": ('type="box" size="0.3 0.2 0.15"', 'type="mesh" mesh="prism"'),
    "mesh_mesh": ('type="mesh" mesh="poly"', 'type="mesh" mesh="frustum"'),
    "sphere_mesh": ('type="sphere" size="0.2"', 'type="mesh" mesh="poly"'),
    "capsule_mesh": ('type="capsule" size="0.15 0.25"', 'type="mesh" mesh="frustum"'),
    "capsule_cylinder": ('type="capsule" size="0.15 0.25"', 'type="cylinder" size="0.2 0.2"'),
    "cylinder_cylinder": ('type="cylinder" size="0.2 0.2"', 'type="cylinder" size="0.15 0.3"'),
    "cylinder_box": ('type="cylinder" size="0.2 0.2"', 'type="box" size="0.3 0.2 0.15"'),
}
# pairs whose code paths the others cover (capsule edges, cylinder faces, mesh polygons): their
# compile time is left to the slow tests
SLOW = ("capsule_mesh", "cylinder_cylinder")
FUNCTIONS = {name: getattr(gjk, name) for name in PAIRS}
BATCHED = {name: jax.jit(jax.vmap(fn, in_axes=(0, 0, None))) for name, fn in FUNCTIONS.items()}


def _model(name, margin=0.0):
    g1, g2 = PAIRS[name]
    return mujoco.MjModel.from_xml_string(MJCF.format(assets=ASSETS, g1=g1, g2=g2, m=margin))


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def _qpos(pos1=(0, 0, 0), quat1=(1, 0, 0, 0), pos2=(0, 0, 0), quat2=(1, 0, 0, 0)):
    return np.concatenate([pos1, quat1, pos2, quat2]).astype(float)


def _random_qpos(rng, n, reach):
    """Body 1 near the origin, body 2 at a random direction and distance below ``reach``, both
    randomly rotated."""
    q = np.zeros((n, 14))
    q[:, 0:3] = rng.normal(size=(n, 3)) * 0.05
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    q[:, 7:10] = direction * rng.uniform(0, reach, (n, 1))
    for o in (3, 10):
        quat = rng.normal(size=(n, 4))
        q[:, o:o + 4] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return q


def _mujoco(m, qposes):
    """MuJoCo's contacts at each pose (list of (dist, pos, normal) arrays) and the two geoms'
    world poses, stacked over the poses."""
    d = mujoco.MjData(m)
    contacts, pos, mat = [], [], []
    for q in qposes:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        n = d.ncon
        assert all(tuple(d.contact.geom[i]) == (0, 1) for i in range(n))
        contacts.append((d.contact.dist[:n].copy(), d.contact.pos[:n].copy(),
                         d.contact.frame[:n, :3].copy()))
        pos.append(d.geom_xpos.copy())
        mat.append(d.geom_xmat.reshape(-1, 3, 3).copy())
    return contacts, np.stack(pos), np.stack(mat)


def _shapes(m, pos, mat, dtype):
    """The two geoms as pair functions see them at each pose: ``Shape``, and for meshes
    ``gjk.MeshShape`` with the vertices and hull polygons ``load_scene`` reads."""
    mesh_geoms = [g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH]
    if mesh_geoms:
        verts, neighbors, rbounds, *polygons = _meshes(m, mesh_geoms)
        meshes = pad_meshes(verts, neighbors, rbounds, dtype, *polygons)
    n = len(pos)
    out = []
    for g in (0, 1):
        size = np.repeat(m.geom_size[g][None], n, 0)
        p, r = pos[:, g].astype(dtype), mat[:, g].astype(dtype)
        if g in mesh_geoms:
            out.append(gjk.mesh_shapes(meshes, np.full(n, mesh_geoms.index(g)), p, r, size,
                                       dtype))
        else:
            out.append(Shape(jnp.asarray(p), jnp.asarray(r), jnp.asarray(size, dtype)))
    return out


def _jaxdyn(name, shapes, margin, dtype):
    """The pair function at every pose (batches of ``BATCH``, the last one padded)."""
    n = shapes[0].pos.shape[0]
    pad = -n % BATCH
    padded = [jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[:1], pad, 0)]),
                                     s) for s in shapes]
    parts = []
    for start in range(0, n + pad, BATCH):
        s1, s2 = (jax.tree_util.tree_map(lambda x, start=start: x[start:start + BATCH], s)
                  for s in padded)
        parts.append(jax.tree_util.tree_map(np.asarray, BATCHED[name](
            s1, s2, jnp.asarray(margin, dtype))))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n], *parts)


def _errors(found, k, j, contact):
    dist, pos, normal = contact
    return np.array([abs(found.dist[k, j] - dist), np.abs(found.pos[k, j] - pos).max(),
                     np.abs(found.normal[k, j] - normal).max()])


def _compare_pose(found, k, contact_arrays, tol):
    """The errors (dist, pos, normal) of each of MuJoCo's contacts at pose k against its slot
    (module notes); raises AssertionError where the valid slots are not MuJoCo's contacts."""
    dist, pos, normal = contact_arrays
    valid = found.valid[k]
    n = len(dist)
    assert valid.sum() == n, f"pose {k}: {valid.sum()} contacts, MuJoCo {n}"
    assert valid[:n].all(), f"pose {k}: valid slots not packed first"
    free, errors, reordered = list(range(n)), [], 0
    for c in range(n):
        contact = (dist[c], pos[c], normal[c])
        j = c if c in free and (_errors(found, k, c, contact) <= tol).all() else min(
            free, key=lambda s: np.abs(found.pos[k, s] - pos[c]).max())
        reordered += j != c
        free.remove(j)
        err = _errors(found, k, j, contact)
        assert (err <= tol).all(), f"pose {k}, contact {c}: errors {err}"
        errors.append(err)
    return errors, reordered > 0


def _compare(found, contacts, tol, min_agree=1.0):
    """The valid slots against MuJoCo's contacts at every pose (module notes), at least
    ``min_agree`` of the poses agreeing: returns the largest errors (dist, pos, normal), the
    number of contacts equal to rounding and of all, of reordered poses and of poses that do
    not agree (printed)."""
    assert not found.tangent.any()
    worst, exact, total, reordered, failed = np.zeros(3), 0, 0, 0, []
    for k, contact_arrays in enumerate(contacts):
        try:
            errors, moved = _compare_pose(found, k, contact_arrays, tol)
        except AssertionError as e:
            failed.append(str(e))
            continue
        reordered += moved
        for err in errors:
            worst = np.maximum(worst, err)
            exact += err.max() <= EXACT
            total += 1
    for f in failed:
        print("  differs:", f)
    assert len(failed) <= (1 - min_agree) * len(contacts), failed[:3]
    return worst, exact, total, reordered, len(failed)


def _check(name, qposes, margin=0.0, dtype=np.float64, tol=TOL_ALL, min_agree=MIN_AGREE):
    """The pair function against MuJoCo at ``qposes``, printed: (the results of ``_compare``,
    number of poses with 0..4 contacts)."""
    m = _model(name, margin)
    contacts, pos, mat = _mujoco(m, qposes)
    found = _jaxdyn(name, _shapes(m, pos, mat, dtype), 2 * margin, dtype)
    counts = np.bincount([len(c[0]) for c in contacts], minlength=5)
    worst, exact, total, reordered, failed = _compare(found, contacts, tol, min_agree)
    print(f"{name} margin {margin}: {len(qposes)} poses, contacts per pose {counts.tolist()}, "
          f"{exact} of {total} contacts equal to {EXACT:.0e}, max errors dist {worst[0]:.1e} "
          f"pos {worst[1]:.1e} normal {worst[2]:.1e}; {reordered} poses reordered, {failed} "
          "differ")
    return (worst, exact, total, failed), counts


# --------------------------------------------------------------------------------------------


def test_registered_in_driver():
    """Every pair MuJoCo routes to ``mjc_Convex`` among the geoms jaxdyn has, with MuJoCo 4.2's
    ``mj_maxContact`` (multiCCD on: 1 with a sphere or ellipsoid, 2 with a capsule, else 4);
    the pairs with primitive functions keep them."""
    for kind in [("sphere", "ellipsoid"), ("sphere", "mesh"), ("capsule", "ellipsoid"),
                 ("capsule", "cylinder"), ("capsule", "mesh"), ("ellipsoid", "ellipsoid"),
                 ("ellipsoid", "cylinder"), ("ellipsoid", "box"), ("ellipsoid", "mesh"),
                 ("cylinder", "cylinder"), ("cylinder", "box"), ("cylinder", "mesh"),
                 ("box", "mesh"), ("mesh", "mesh")]:
        fn, n = driver.PAIR_FUNCTIONS[kind]
        assert fn is getattr(gjk, "_".join(kind)) and n == gjk.slots(*kind)
    assert [gjk.slots(*k) for k in [("sphere", "mesh"), ("capsule", "mesh"), ("box", "mesh"),
                                    ("cylinder", "cylinder")]] == [1, 2, 4, 4]
    assert driver.PAIR_FUNCTIONS[("sphere", "cylinder")][0].__module__.endswith("primitives")


def _params(names):
    return [pytest.param(n, marks=pytest.mark.slow) if n in SLOW else n for n in names]


@pytest.mark.parametrize("name", _params(PAIRS))
def test_random_poses(name):
    """256 random poses: apart, touching, penetrating (deep ones through EPA)."""
    qposes = _random_qpos(np.random.default_rng(0), BATCH, 0.7)
    (_, exact, total, _), counts = _check(name, qposes)
    assert counts[0] > 20 and counts[1:].sum() > 100
    if not name.startswith("sphere"):
        assert counts[2:].sum() > 4  # clipped features
    # most contacts are MuJoCo's to rounding (the others iterate on curved surfaces)
    assert exact >= (0.99 if "cylinder" not in name else 0.8) * total


@pytest.mark.parametrize("name", _params(PAIRS))
def test_random_poses_with_margin(name):
    """A margin (each geom's 0.015: MuJoCo passes 0.03): geoms first tested shrunk by it,
    contacts up to the margin apart."""
    qposes = _random_qpos(np.random.default_rng(1), BATCH, 0.8)
    (_, exact, total, _), counts = _check(name, qposes, margin=0.015)
    assert counts[1:].sum() > 100 and exact >= 0.8 * total


@pytest.mark.parametrize("name", ["sphere_mesh", pytest.param("box_mesh", marks=pytest.mark.slow)])
def test_float32(name):
    """float32 agrees to 1e-3 at almost every pose (MuJoCo computes in float64; EPA's
    tolerance is below float32's resolution)."""
    rng = np.random.default_rng(2)
    qposes = _random_qpos(rng, BATCH, 0.7)
    m = _model(name)
    contacts, pos, mat = _mujoco(m, qposes)
    found = _jaxdyn(name, _shapes(m, pos, mat, np.float32), 0.0, np.float32)
    *_, failed = _compare(found, contacts, np.full(3, TOL32), min_agree=0.97)
    print(f"{name} float32: {len(qposes) - failed} of {len(qposes)} poses agree to {TOL32}")


# (pair, description, qpos, number of MuJoCo contacts)
CASES = [
    ("box_mesh", "prism resting on the box (hexagon clipped to a quadrilateral)",
     _qpos(pos2=(0.02, 0.01, 0.15 + 0.12 - 0.005), quat2=_quat([0, 0, 1], 0.3)), 4),
    ("box_mesh", "prism on its side on the box", _qpos(
        pos2=(0.0, 0.0, 0.15 + 0.29), quat2=_quat([1, 0, 0], np.pi / 2)), None),
    ("box_mesh", "box corner in the prism's face", _qpos(
        quat1=_quat([1, 1, 0], 0.9), pos2=(0.0, 0.0, 0.42)), None),
    ("mesh_mesh", "frustum on the polyhedron", _qpos(pos2=(0.0, 0.0, 0.33)), None),
    ("mesh_mesh", "polyhedron deep in the frustum (EPA)", _qpos(pos2=(0.05, 0.0, 0.1)), None),
    ("capsule_mesh", "capsule lying on the frustum's top (an edge on a face)", _qpos(
        quat1=_quat([0, 1, 0], np.pi / 2), pos1=(0.0, 0.0, 0.15 + 0.15 - 0.01)), 2),
    ("capsule_mesh", "capsule end on the frustum's top", _qpos(
        pos1=(0.02, 0.0, 0.15 + 0.25 + 0.15 - 0.01)), 1),
    ("cylinder_box", "cylinder standing on the box's corner (a 16-gon cap clipped)", _qpos(
        quat1=_quat([0, 0, 1], 0.1), pos2=(0.22, -0.1, -0.2 - 0.15 + 0.01)), 4),
    ("cylinder_box", "cylinder lying on the box (its side line clipped)", _qpos(
        quat1=_quat([1, 0, 0], np.pi / 2), pos2=(0.0, 0.0, -0.2 - 0.15 + 0.01)), 2),
    ("cylinder_cylinder", "cylinders on their caps", _qpos(
        pos2=(0.05, 0.02, 0.49), quat2=_quat([0, 0, 1], 0.2)), 4),
    ("capsule_cylinder", "capsule lying on the cylinder's cap", _qpos(
        quat1=_quat([0, 1, 0], np.pi / 2), pos2=(0.0, 0.0, -0.15 - 0.2 + 0.01)), 2),
    ("sphere_mesh", "sphere on the polyhedron", _qpos(pos2=(0.0, 0.0, 0.38)), 1),
]


@pytest.mark.parametrize("name", _params(sorted({c[0] for c in CASES})))
def test_named_poses(name):
    cases = [c for c in CASES if c[0] == name]
    contacts, pos, mat = _mujoco(_model(name), [c[2] for c in cases])
    for (_, what, _, n), c in zip(cases, contacts):
        print(f"{name}: {what}: {len(c[0])} contacts")
        assert n is None or len(c[0]) == n, what
    found = _jaxdyn(name, _shapes(_model(name), pos, mat, np.float64), 0.0, np.float64)
    _compare(found, contacts, TOL_ALL)


@pytest.mark.slow
def test_merged_polygons():
    """A mesh with vertices inside merged polygons against a box and the frustum."""
    rng = np.random.default_rng(11)
    for name, geoms in [("box_mesh", ('type="box" size="0.3 0.2 0.15"', 'type="mesh" '
                                      'mesh="bumped"')),
                        ("mesh_mesh", ('type="mesh" mesh="bumped"', 'type="mesh" '
                                       'mesh="frustum"'))]:
        PAIRS[f"{name}_bumped"] = geoms
        BATCHED[f"{name}_bumped"] = BATCHED[name]
        try:
            (_, exact, total, _), counts = _check(f"{name}_bumped", _random_qpos(rng, BATCH, 0.6))
        finally:
            del PAIRS[f"{name}_bumped"], BATCHED[f"{name}_bumped"]
        assert counts[2:].sum() > 4 and exact >= 0.99 * total
