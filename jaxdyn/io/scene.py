"""Scenes: a robot with what it touches, as a ``(Model, World)`` pair.

    model, world = jaxdyn.load_scene("hopper.xml")        # an MJCF scene, through MuJoCo
    model, world = jaxdyn.load_scene("go1.urdf", floating_base=True, ground=True)  # on a floor

``world_from_mujoco`` reads a compiled ``MjModel`` (the ``Model`` comes from ``from_mujoco``):

* geoms (type, size, placement, friction, solref, solimp, margin, gap, condim,
  priority, contype, conaffinity), each fixed to the jaxdyn body its MuJoCo body became (a
  MuJoCo body without joints is folded into its parent, its geoms with it);
* convex meshes as MuJoCo holds them for collision (``mesh_vert``, float32 in MuJoCo, and the
  convex hull's vertex graph);
* the candidate pairs by MuJoCo's broadphase rules: not within one welded body, not both
  without dofs, not parent and child (unless ``mjDSBL_FILTERPARENT``), not an ``<exclude>``d
  body pair, the geoms' ``contype``/``conaffinity`` bitmasks; and every explicit ``<pair>``
  with its own parameters. Pairs jaxdyn has no function for are left out with a warning
  naming them (MuJoCo's own missing pairs, plane-plane and the like, silently as MuJoCo);
* joint limits (``jnt_range``, ``jnt_solref``, ``jnt_solimp``, ``jnt_margin``), dof friction
  loss, joint springs (``jnt_stiffness``, ``qpos_spring``), ``body_invweight0``,
  ``dof_invweight0``, ``stat.meaninertia``, and the options (cone, impratio, tolerances,
  iterations, disable flags).

Not read, with a warning when present: tendons, equality constraints other than connect, weld
and joint, ball and free joint springs, polynomial springs and dampers, height-field and SDF
geoms, noslip iterations, other solvers than Newton (the converged solution is the same),
actuators (pass their forces as ``tau``).

``world_from_urdf`` builds the world of a URDF robot (the ``Model`` from ``load_urdf``) as
MuJoCo would simulate the model ``to_mjcf(model, world=world)`` writes:

* every link's ``<collision>``: ``<sphere>``, ``<box>`` (half sizes), ``<cylinder>`` (kept a
  cylinder, as MuJoCo's URDF import does) and ``<mesh>`` (the convex hull of the file's
  vertices, scaled; other shapes are skipped with a warning), fixed to the jaxdyn body its link
  became (links folded by fixed joints are frames of their body) at the link frame composed
  with the collision ``<origin>``. A mesh geom's frame is moved to its hull's centroid, where
  MuJoCo puts it, and its ``rbound`` is MuJoCo's (the half diagonal of the hull's bounding box
  in its principal axes of inertia); hulls of fewer than 10 vertices have no neighbour lists
  (MuJoCo's exhaustive support: one plane contact). Mesh files: ``package://pkg/...`` is
  looked up in ``package_dirs``, ``ROS_PACKAGE_PATH`` and the folders above the URDF (one named
  ``pkg``, or holding ``pkg``); ``file://`` and plain paths are absolute or relative to the
  URDF;
* MuJoCo's default contact parameters (``jaxdyn.collision.geoms``), ``contype = conaffinity =
  1`` (``self_collisions=False``: the robot's ``conaffinity`` is 0, so it collides only with
  the world), and with ``ground`` a world plane named ``"ground"``;
* the candidate pairs by MuJoCo's rules for that model (``tree_pairs``: every jaxdyn body is
  its own MuJoCo body with dofs, the world's geoms are static);
* joint limits where both ``q_lower`` and ``q_upper`` of a 1-dof joint are finite, with
  MuJoCo's default ``solreflimit``/``solimplimit`` and zero margin; ``<dynamics friction>``
  as friction loss (MuJoCo's default ``solreffriction``/``solimpfriction``); no springs;
* ``jaxdyn.io.invweight.invweights`` (MuJoCo's ``body_invweight0``, ``dof_invweight0``,
  ``stat.meaninertia``) and ``Options()`` (MuJoCo's defaults, ``timestep`` 0.002).
"""

from __future__ import annotations

import os
import warnings

import jax.numpy as jnp
import numpy as np

from ..collision.driver import supported
from ..collision.geoms import (
    DEFAULT_FRICTION,
    DEFAULT_SOLIMP,
    DEFAULT_SOLREF,
    GEOM_TYPES,
    Geoms,
    pad_meshes,
)
from ..contacts.constraint import Equalities
from ..joint_types import FREE, joint_type
from ..model import Model, ModelError
from ..world import Options, Pairs, World
from .mujoco import _compose, _from_mujoco, _MujocoTree, joint_name, quat_to_rotation

_MJ_PAIRLESS = {("plane", "plane"), ("plane", "hfield"), ("hfield", "hfield")}


#: ``load_scene`` keyword arguments passed to ``load_urdf`` and to ``world_from_urdf``.
_URDF_MODEL_KWARGS = ("ignore_mimic", "invalid_inertia")
_URDF_WORLD_KWARGS = ("friction", "missing_meshes", "package_dirs")


def load_scene(path, dtype=None, *, ground=False, floating_base=None, self_collisions=True,
               **kwargs):
    """A robot and its world, ``(Model, World)``, from an MJCF file (compiled by MuJoCo,
    ``world_from_mujoco``) or a URDF file (``load_urdf`` and ``world_from_urdf``), by the
    file's extension (``.urdf``: URDF), or from a compiled ``mujoco.MjModel``.

    Args:
        path: the ``.xml``/``.mjcf`` or ``.urdf`` file, or an ``MjModel``.
        dtype: float dtype of the model and world arrays.
        ground: add a world plane named ``"ground"`` at height 0 (True) or at this height (a
            float), with MuJoCo's default contact parameters (``add_ground``).
        floating_base: URDF only: give the root link a free joint (default False).
        self_collisions: URDF only: False makes the robot's geoms collide only with the world.
        **kwargs: URDF only: ``ignore_mimic``, ``invalid_inertia`` (``load_urdf``),
            ``friction``, ``missing_meshes``, ``package_dirs`` (``world_from_urdf``).
    Raises:
        ModelError: the file is missing, MuJoCo cannot compile it, or it holds something
            jaxdyn cannot represent (names it).
        TypeError: a keyword argument that does not apply to this kind of file.
    """
    mj_model = path if hasattr(path, "nbody") and hasattr(path, "opt") else None
    path = "an MjModel" if mj_model is not None else os.fspath(path)
    if mj_model is None and not os.path.isfile(path):
        raise ModelError(f"scene file not found: {path}")
    if mj_model is None and os.path.splitext(path)[1].lower() == ".urdf":
        from .urdf import load_urdf

        unknown = sorted(set(kwargs) - set(_URDF_MODEL_KWARGS) - set(_URDF_WORLD_KWARGS))
        if unknown:
            raise TypeError(f"load_scene({path!r}): unknown keyword argument(s) {unknown}; a "
                            f"URDF scene takes {list(_URDF_MODEL_KWARGS + _URDF_WORLD_KWARGS)}")
        model = load_urdf(path, floating_base=bool(floating_base), dtype=dtype,
                          **{k: v for k, v in kwargs.items() if k in _URDF_MODEL_KWARGS})
        world = world_from_urdf(model, path, ground=ground, self_collisions=self_collisions,
                                **{k: v for k, v in kwargs.items() if k in _URDF_WORLD_KWARGS})
        return model, world
    if kwargs or floating_base is not None or self_collisions is not True:
        given = sorted(kwargs) + ["floating_base"] * (floating_base is not None) + [
            "self_collisions"] * (self_collisions is not True)
        raise TypeError(f"load_scene({path!r}): {given} apply to URDF files only; an MJCF "
                        "scene's joints and collision bitmasks are its own")
    if mj_model is None:
        import mujoco

        try:
            mj_model = mujoco.MjModel.from_xml_path(path)
        except Exception as e:  # MuJoCo raises ValueError with its compiler message
            raise ModelError(f"MuJoCo could not load {path}: {e}") from e
    model = _from_mujoco(mj_model, dtype, path, scene=True)
    world = world_from_mujoco(model, mj_model, source=path)
    height = _ground_height(ground)
    if height is not None:
        world = add_ground(model, world, height, where=f" in {path}")
    return model, world


def _ground_height(ground) -> float | None:
    """The height of the ground ``load_scene``'s ``ground`` asks for: None (False or None),
    0 (True) or the number."""
    if ground is None or ground is False:
        return None
    if ground is True:
        return 0.0
    try:
        height = float(ground)
    except (TypeError, ValueError):
        raise TypeError(f"ground must be True, False or a height, got {ground!r}") from None
    if not np.isfinite(height):
        raise ValueError(f"ground height must be finite, got {ground!r}")
    return height


def _placer(model: Model, mj_model, source: str):
    """``place(b, X)``: a pose ``X = (R, p)`` in MuJoCo body ``b``'s frame as ``(jaxdyn body
    index or -1, R, p)`` in that jaxdyn body's frame, from the tree ``from_mujoco`` built."""
    tree = _MujocoTree(mj_model, source)
    for b in range(1, mj_model.nbody):
        tree.add_body(b)

    def place(b: int, X):
        if b == 0:
            return (-1, *X)
        X = _compose(tree.residual[b], X)  # in the frame of the builder body attach[b]
        k = model.frame_index(tree.attach[b])
        X_body_attach = (np.asarray(model.frame_rotation[k], float),
                         np.asarray(model.frame_translation[k], float))
        return (model.frame_bodies[k], *_compose(X_body_attach, X))

    return place


def _geom_placements(model: Model, mj_model, source: str):
    """Per MuJoCo geom: (jaxdyn body index or -1, R (3, 3), p (3,)) of the geom in that body's
    frame."""
    place = _placer(model, mj_model, source)
    m = mj_model
    return [place(int(m.geom_bodyid[g]), (quat_to_rotation(m.geom_quat[g]),
                                          np.array(m.geom_pos[g], float)))
            for g in range(m.ngeom)]


def _equalities(model: Model, mj_model, source: str, dtype) -> Equalities | None:
    """MuJoCo's connect, weld and joint equalities as ``Equalities`` (others are warned about
    and left out by ``_warn_unread``); None if there are none."""
    import mujoco

    m = mj_model
    Eq, Obj = mujoco.mjtEq, mujoco.mjtObj
    kinds = {int(Eq.mjEQ_CONNECT): "connect", int(Eq.mjEQ_WELD): "weld",
             int(Eq.mjEQ_JOINT): "joint"}
    place = _placer(model, m, source)
    eye, zero = np.eye(3), np.zeros(3)
    rows = []
    for e in range(m.neq):
        kind = kinds.get(int(m.eq_type[e]))
        if kind is None:
            continue
        data = np.asarray(m.eq_data[e], float)
        o1, o2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
        row = dict(name=mujoco.mj_id2name(m, Obj.mjOBJ_EQUALITY, e) or f"equality{e}",
                   kind=kind, body1=-1, body2=-1, joint1=-1, joint2=-1, anchor1=zero,
                   anchor2=zero, frame1=eye, frame2=eye, torquescale=1.0, polycoef=np.zeros(5),
                   ref1=0.0, ref2=0.0, invweight1=np.zeros(2), invweight2=np.zeros(2))
        if kind == "joint":
            row.update(joint1=model.joint_index(joint_name(m, o1)), polycoef=data[:5],
                       ref1=float(m.qpos0[int(m.jnt_qposadr[o1])]))
            if o2 >= 0:
                row.update(joint2=model.joint_index(joint_name(m, o2)),
                           ref2=float(m.qpos0[int(m.jnt_qposadr[o2])]))
        else:
            if int(m.eq_objtype[e]) == int(Obj.mjOBJ_SITE):
                b1, b2 = int(m.site_bodyid[o1]), int(m.site_bodyid[o2])
                X1 = (quat_to_rotation(m.site_quat[o1]), np.array(m.site_pos[o1], float))
                X2 = (quat_to_rotation(m.site_quat[o2]), np.array(m.site_pos[o2], float))
            elif kind == "connect":  # anchors in each body's frame
                b1, b2 = o1, o2
                X1, X2 = (eye, data[0:3]), (eye, data[3:6])
            else:  # weld: body 1's anchor is data[3:6], body 2's data[0:3]; relpose on side 1
                b1, b2 = o1, o2
                X1 = (quat_to_rotation(data[6:10]), data[3:6])
                X2 = (eye, data[0:3])
            j1, R1, p1 = place(b1, X1)
            j2, R2, p2 = place(b2, X2)
            row.update(body1=j1, body2=j2, anchor1=p1, anchor2=p2, frame1=R1, frame2=R2,
                       torquescale=float(data[10]) if kind == "weld" else 1.0,
                       invweight1=np.asarray(m.body_invweight0[b1], float),
                       invweight2=np.asarray(m.body_invweight0[b2], float))
        row.update(solref=np.asarray(m.eq_solref[e], float),
                   solimp=np.asarray(m.eq_solimp[e], float), active=bool(m.eq_active0[e]))
        rows.append(row)
    if not rows:
        return None
    arr = lambda k: jnp.asarray(np.asarray([r[k] for r in rows], float), dtype)
    static = lambda k: tuple(r[k] for r in rows)
    return Equalities(
        names=static("name"), kinds=static("kind"), body1=static("body1"),
        body2=static("body2"), joint1=static("joint1"), joint2=static("joint2"),
        anchor1=arr("anchor1"), anchor2=arr("anchor2"), frame1=arr("frame1"),
        frame2=arr("frame2"), torquescale=arr("torquescale"), polycoef=arr("polycoef"),
        ref1=arr("ref1"), ref2=arr("ref2"), solref=arr("solref"), solimp=arr("solimp"),
        invweight1=arr("invweight1"), invweight2=arr("invweight2"),
        active=jnp.asarray([r["active"] for r in rows]))


def _span(data, adr, num, i):
    """Entry i of a MuJoCo list array (``data[adr[i]:adr[i] + num[i]]``) as ints."""
    return [int(x) for x in data[int(adr[i]):int(adr[i]) + int(num[i])]]


def _meshes(mj_model, mesh_geoms):
    """``Meshes`` fields of the mesh geoms (one entry per geom, ``pad_meshes``' arguments
    after ``dtype``), as MuJoCo's collision sees them: the vertices its support function
    searches, the ones it scans after the deepest (``jaxdyn.collision.convex``) and the convex
    hull's polygons (``jaxdyn.collision.gjk``) on those vertices."""
    m = mj_model
    verts, neighbors, rbounds, polygons, normals, vert_polygons = [], [], [], [], [], []
    for g in mesh_geoms:
        mid = int(m.geom_dataid[g])
        adr, n = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        all_vert = np.asarray(m.mesh_vert[adr:adr + n], float)
        gadr = int(m.mesh_graphadr[mid])
        globalid = np.arange(n)  # the mesh vertex of each vertex kept
        if gadr < 0:  # no hull graph: exhaustive search, every vertex scanned
            neighbors.append([list(range(n))] * n)
        elif n < 10:  # MuJoCo's exhaustive support (few vertices): one contact
            neighbors.append([[] for _ in range(n)])
        else:
            graph = np.asarray(m.mesh_graph[gadr:], int)
            numvert = int(graph[0])
            edgeadr = graph[2:2 + numvert]
            globalid = graph[2 + numvert:2 + 2 * numvert]
            edges = graph[2 + 2 * numvert:]
            nb = []
            for i in range(numvert):
                row, j = [], int(edgeadr[i])
                while edges[j] >= 0:
                    row.append(int(edges[j]))
                    j += 1
                nb.append(row)
            neighbors.append(nb)
        verts.append(all_vert[globalid])
        rbounds.append(float(m.geom_rbound[g]))

        # hull polygons, on the vertices kept (polygons only use hull vertices)
        local = {int(v): i for i, v in enumerate(globalid)}
        padr, pnum = int(m.mesh_polyadr[mid]), int(m.mesh_polynum[mid])
        polygons.append([[local.get(v, -1) for v in _span(m.mesh_polyvert, m.mesh_polyvertadr,
                                                          m.mesh_polyvertnum, p)]
                         for p in range(padr, padr + pnum)])
        normals.append(np.asarray(m.mesh_polynormal[padr:padr + pnum], float))
        vert_polygons.append([_span(m.mesh_polymap, m.mesh_polymapadr, m.mesh_polymapnum,
                                    adr + int(v)) for v in globalid])
    return verts, neighbors, rbounds, polygons, normals, vert_polygons


def _ordered_pairs(raw, types, names, who: str):
    """The pairs (g1, g2, row) of ``raw`` jaxdyn can test, lower type first: MuJoCo's own
    missing pairs (plane-plane and the like) dropped silently, those without a jaxdyn pair
    function dropped with a warning naming them (``who`` names the caller)."""
    pairs, skipped = [], []
    for g1, g2, row in raw:
        t1, t2 = types[g1], types[g2]
        if GEOM_TYPES.index(t1) > GEOM_TYPES.index(t2):
            g1, g2, t1, t2 = g2, g1, t2, t1
        if (t1, t2) in _MJ_PAIRLESS:
            continue
        if not supported(t1, t2):
            skipped.append(f"{names[g1]!r}-{names[g2]!r} ({t1}-{t2})")
            continue
        pairs.append((g1, g2, row))
    if skipped:
        warnings.warn(f"{who}: no collision function for {len(skipped)} geom pair(s), left "
                      f"out: {', '.join(skipped[:12])}" + (", ..." if len(skipped) > 12 else ""),
                      UserWarning, stacklevel=3)
    return pairs


def _candidate_pairs(mj_model, types, names, where: str):
    """(geom1, geom2, explicit row) of every pair MuJoCo's collision would test, lower type
    first; the pairs jaxdyn cannot test are warned about and left out."""
    import mujoco

    m = mj_model
    weld = np.asarray(m.body_weldid)
    parent = np.asarray(m.body_parentid)
    dofnum = np.asarray(m.body_dofnum)
    filterparent = not (m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_FILTERPARENT))
    excluded = set(int(s) for s in np.asarray(m.exclude_signature))
    explicit = {}
    for k in range(m.npair):
        g1, g2 = int(m.pair_geom1[k]), int(m.pair_geom2[k])
        explicit[(min(g1, g2), max(g1, g2))] = (g1, g2, k)
    raw = []
    for g1 in range(m.ngeom):
        for g2 in range(g1 + 1, m.ngeom):
            if (g1, g2) in explicit:
                continue
            b1, b2 = int(m.geom_bodyid[g1]), int(m.geom_bodyid[g2])
            w1, w2 = int(weld[b1]), int(weld[b2])
            if w1 == w2 or (dofnum[w1] == 0 and dofnum[w2] == 0):
                continue
            pw1, pw2 = int(weld[parent[w1]]), int(weld[parent[w2]])
            if filterparent and w1 and w2 and (w1 == pw2 or w2 == pw1):
                continue
            if ((min(b1, b2) << 16) + max(b1, b2)) in excluded:
                continue
            c1, a1 = int(m.geom_contype[g1]), int(m.geom_conaffinity[g1])
            c2, a2 = int(m.geom_contype[g2]), int(m.geom_conaffinity[g2])
            if not (c1 & a2) and not (c2 & a1):
                continue
            raw.append((g1, g2, -1))
    raw += sorted(explicit.values(), key=lambda x: x[2])
    return _ordered_pairs(raw, types, names, f"world_from_mujoco{where}")


def tree_pairs(parents, geoms, among=None) -> list[tuple[int, int]]:
    """The geom pairs (g1, g2), ``g1 < g2``, MuJoCo's broadphase rules pass in the model
    ``to_mjcf`` writes (one MuJoCo body with dofs per jaxdyn body; world geoms static): not on
    one body, not both on the world, not on a parent and its child body, and ``contype`` of
    one matching ``conaffinity`` of the other. Every type pair, including those jaxdyn cannot
    test.

    Args:
        parents: (nbodies,) each jaxdyn body's parent (-1: the world), ``model.parents``.
        geoms: the ``Geoms``.
        among: the geoms that may pair with any other (default all).
    """
    bodies, c, a = geoms.bodies, geoms.contype, geoms.conaffinity
    out = []
    new = set(range(geoms.count) if among is None else among)
    for g1 in range(geoms.count):
        for g2 in range(g1 + 1, geoms.count):
            if g1 not in new and g2 not in new:
                continue
            b1, b2 = bodies[g1], bodies[g2]
            if b1 == b2:  # one body, or both on the world
                continue
            if b1 >= 0 and b2 >= 0 and (parents[b1] == b2 or parents[b2] == b1):
                continue
            if not (c[g1] & a[g2]) and not (c[g2] & a[g1]):
                continue
            out.append((g1, g2))
    return out


def _dof_index(model: Model, mj_model):
    """(nv,) ints: the MuJoCo dof of each jaxdyn dof (``MujocoMap.v_index``)."""
    from .mujoco_state import MujocoMap

    return MujocoMap(model, mj_model).v_index


def world_from_mujoco(model: Model, mj_model, *, source: str | None = None,
                      dtype=None) -> World:
    """The ``World`` of a compiled ``MjModel`` for the jaxdyn ``model`` that
    ``from_mujoco(mj_model)`` made (module notes)."""
    import mujoco

    m = mj_model
    where = f" in {source}" if source else ""
    dtype = dtype or model.dtype
    arr = lambda x: jnp.asarray(np.asarray(x, float), dtype)
    Obj, Dis = mujoco.mjtObj, mujoco.mjtDisableBit
    _warn_unread(m, where)

    names = [mujoco.mj_id2name(m, Obj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)]
    types = [GEOM_TYPES[int(t)] if int(t) < len(GEOM_TYPES) else "sdf" for t in m.geom_type]
    place = _geom_placements(model, m, source or "an MjModel")
    mesh_geoms = [g for g in range(m.ngeom) if types[g] == "mesh"]
    meshes = None
    if mesh_geoms:
        verts, neighbors, rbounds, *polygons = _meshes(m, mesh_geoms)
        meshes = pad_meshes(verts, neighbors, rbounds, dtype, *polygons)
    meshes_of = tuple(mesh_geoms.index(g) if g in mesh_geoms else -1 for g in range(m.ngeom))
    geoms = Geoms(
        names=tuple(names), types=tuple(types), bodies=tuple(p[0] for p in place),
        meshes_of=meshes_of, condim=tuple(int(c) for c in m.geom_condim),
        priority=tuple(int(p) for p in m.geom_priority),
        contype=tuple(int(c) for c in m.geom_contype),
        conaffinity=tuple(int(c) for c in m.geom_conaffinity),
        size=arr(m.geom_size), pos=arr([p[2] for p in place]) if m.ngeom else arr(np.zeros((0, 3))),
        rot=arr([p[1] for p in place]) if m.ngeom else arr(np.zeros((0, 3, 3))),
        friction=arr(m.geom_friction), solref=arr(m.geom_solref), solimp=arr(m.geom_solimp),
        margin=arr(m.geom_margin), gap=arr(m.geom_gap),
        meshes=meshes)

    cand = _candidate_pairs(m, types, names, where)
    rows = sorted({r for _, _, r in cand if r >= 0})
    row_of = {r: i for i, r in enumerate(rows)}
    pick = lambda x, width: arr(np.asarray(x)[rows].reshape(len(rows), width))
    pairs = Pairs(geom1=tuple(g1 for g1, _, _ in cand), geom2=tuple(g2 for _, g2, _ in cand),
                  explicit=tuple(row_of[r] if r >= 0 else -1 for _, _, r in cand),
                  condim=tuple(int(m.pair_dim[r]) for r in rows),
                  friction=pick(m.pair_friction, 5), solref=pick(m.pair_solref, 2),
                  solreffriction=pick(m.pair_solreffriction, 2), solimp=pick(m.pair_solimp, 5),
                  margin=arr(np.asarray(m.pair_margin)[rows]),
                  gap=arr(np.asarray(m.pair_gap)[rows]))

    nb = model.nbodies
    limited = [False] * nb
    lim_ref, lim_imp = np.tile([0.02, 1.0], (nb, 1)), np.tile([0.9, 0.95, 0.001, 0.5, 2], (nb, 1))
    lim_margin, ball_range = np.zeros(nb), np.zeros(nb)
    stiffness, springref = np.zeros(nb), np.zeros(nb)
    for j in range(m.njnt):
        b = model.joint_index(joint_name(m, j))
        lim_ref[b], lim_imp[b], lim_margin[b] = m.jnt_solref[j], m.jnt_solimp[j], m.jnt_margin[j]
        if m.jnt_limited[j] and int(m.jnt_type[j]) != 0:
            limited[b] = True
            ball_range[b] = max(m.jnt_range[j])
        if int(m.jnt_type[j]) in (2, 3):  # slide, hinge
            stiffness[b] = m.jnt_stiffness[j]
            springref[b] = m.qpos_spring[int(m.jnt_qposadr[j])]
    v_index = _dof_index(model, m)
    floss = np.asarray(m.dof_frictionloss)[v_index]
    flags = int(m.opt.disableflags)
    options = Options(
        cone="elliptic" if int(m.opt.cone) == int(mujoco.mjtCone.mjCONE_ELLIPTIC) else
        "pyramidal", iterations=int(m.opt.iterations), ls_iterations=int(m.opt.ls_iterations),
        solmix=("average", "series")[int(m.opt.solmix)],
        fricmix=("max", "geometric", "min")[int(m.opt.fricmix)],
        contact=not (flags & int(Dis.mjDSBL_CONTACT)) and not (flags & int(Dis.mjDSBL_CONSTRAINT)),
        limit=not (flags & int(Dis.mjDSBL_LIMIT)) and not (flags & int(Dis.mjDSBL_CONSTRAINT)),
        frictionloss=not (flags & int(Dis.mjDSBL_FRICTIONLOSS))
        and not (flags & int(Dis.mjDSBL_CONSTRAINT)),
        equality=not (flags & int(Dis.mjDSBL_EQUALITY)),
        refsafe=not (flags & int(Dis.mjDSBL_REFSAFE)),
        timestep=arr(m.opt.timestep), impratio=arr(m.opt.impratio),
        tolerance=arr(m.opt.tolerance), ls_tolerance=arr(m.opt.ls_tolerance))
    geom_body = np.asarray(m.geom_bodyid, int)
    return World(
        geoms=geoms, pairs=pairs, limited=tuple(limited),
        friction_dofs=tuple(int(i) for i in np.flatnonzero(floss)),
        limit_solref=arr(lim_ref), limit_solimp=arr(lim_imp), limit_margin=arr(lim_margin),
        ball_range=arr(ball_range), frictionloss=arr(floss),
        friction_solref=arr(np.asarray(m.dof_solref)[v_index]),
        friction_solimp=arr(np.asarray(m.dof_solimp)[v_index]),
        stiffness=arr(stiffness), springref=arr(springref),
        geom_invweight=arr(np.asarray(m.body_invweight0)[geom_body].reshape(m.ngeom, 2)),
        dof_invweight=arr(np.asarray(m.dof_invweight0)[v_index]),
        meaninertia=arr(m.stat.meaninertia),
        equalities=_equalities(model, m, source or "an MjModel", dtype), options=options)


def _default_friction(friction):
    """A geom's friction (3,): MuJoCo's default, or ``friction`` (a sliding coefficient with
    MuJoCo's torsional and rolling ones, or all three)."""
    if friction is None:
        return np.asarray(DEFAULT_FRICTION, float)
    f = np.asarray(friction, float).reshape(-1)
    if f.size == 1:
        return np.array([f[0], DEFAULT_FRICTION[1], DEFAULT_FRICTION[2]])
    if f.size != 3 or not np.all(np.isfinite(f)) or f.min() < 0:
        raise ValueError(f"friction must be one number or (sliding, torsional, rolling), "
                         f"finite and >= 0; got {friction!r}")
    return f


def _ground_geom(height: float, friction) -> dict:
    """The fields of a world plane at ``height`` with MuJoCo's default contact parameters."""
    return dict(name="ground", type="plane", body=-1, size=(0.0, 0.0, 1.0),
                rot=np.eye(3), pos=np.array([0.0, 0.0, float(height)]),
                friction=_default_friction(friction), contype=1, conaffinity=1, mesh=None)


def _make_geoms(rows: list[dict], dtype) -> Geoms:
    """``Geoms`` of per-geom dicts (name, type, body, size, rot, pos, friction, contype,
    conaffinity, mesh: None or (vertices, neighbours, rbound)) with MuJoCo's default solref,
    solimp, condim 3, priority, margin and gap 0."""
    arr = lambda x, shape: jnp.asarray(np.asarray(x, float).reshape(shape), dtype)
    n = len(rows)
    mesh_rows = [r for r in rows if r["mesh"] is not None]
    meshes = None
    if mesh_rows:
        meshes = pad_meshes([r["mesh"][0] for r in mesh_rows], [r["mesh"][1] for r in mesh_rows],
                            [r["mesh"][2] for r in mesh_rows], dtype)
    meshes_of, k = [], 0
    for r in rows:
        meshes_of.append(k if r["mesh"] is not None else -1)
        k += r["mesh"] is not None
    return Geoms(
        names=tuple(r["name"] for r in rows), types=tuple(r["type"] for r in rows),
        bodies=tuple(int(r["body"]) for r in rows), meshes_of=tuple(meshes_of),
        condim=(3,) * n, priority=(0,) * n, contype=tuple(int(r["contype"]) for r in rows),
        conaffinity=tuple(int(r["conaffinity"]) for r in rows),
        size=arr([r["size"] for r in rows], (n, 3)), pos=arr([r["pos"] for r in rows], (n, 3)),
        rot=arr([r["rot"] for r in rows], (n, 3, 3)),
        friction=arr([r["friction"] for r in rows], (n, 3)),
        solref=arr(np.tile(DEFAULT_SOLREF, (n, 1)), (n, 2)),
        solimp=arr(np.tile(DEFAULT_SOLIMP, (n, 1)), (n, 5)),
        margin=arr(np.zeros(n), (n,)), gap=arr(np.zeros(n), (n,)), meshes=meshes)


def _no_explicit_pairs(pairs, dtype) -> Pairs:
    """``Pairs`` of ((g1, g2, -1), ...): all with parameters mixed from their geoms."""
    z = lambda *shape: jnp.zeros(shape, dtype)
    return Pairs(geom1=tuple(p[0] for p in pairs), geom2=tuple(p[1] for p in pairs),
                 explicit=(-1,) * len(pairs), condim=(), friction=z(0, 5), solref=z(0, 2),
                 solreffriction=z(0, 2), solimp=z(0, 5), margin=z(0), gap=z(0))


def add_ground(model: Model, world: World, height: float = 0.0, *, friction=None,
               where: str = "") -> World:
    """``world`` with a world plane ``"ground"`` at ``height`` (normal +z; MuJoCo's default
    contact parameters, ``friction`` as ``world_from_urdf``'s) and its candidate pairs with
    every geom on a body (``tree_pairs``' rules: the bitmasks; an MJCF scene's ``<exclude>``s
    do not apply to it)."""
    geoms = world.geoms
    if "ground" in geoms.names:
        raise ModelError(f"add_ground{where}: the world already has a geom named 'ground'")
    dtype = world.dtype
    row = _ground_geom(height, friction)
    cat = lambda old, new: jnp.concatenate(
        [jnp.asarray(old, dtype), jnp.asarray(np.asarray(new, float)[None], dtype)])
    new = geoms.replace(
        names=geoms.names + ("ground",), types=geoms.types + ("plane",),
        bodies=geoms.bodies + (-1,), meshes_of=geoms.meshes_of + (-1,),
        condim=geoms.condim + (3,), priority=geoms.priority + (0,),
        contype=geoms.contype + (1,), conaffinity=geoms.conaffinity + (1,),
        size=cat(geoms.size, row["size"]), pos=cat(geoms.pos, row["pos"]),
        rot=cat(geoms.rot, row["rot"]), friction=cat(geoms.friction, row["friction"]),
        solref=cat(geoms.solref, DEFAULT_SOLREF), solimp=cat(geoms.solimp, DEFAULT_SOLIMP),
        margin=cat(geoms.margin, 0.0), gap=cat(geoms.gap, 0.0))
    g = geoms.count
    raw = [(g1, g2, -1) for g1, g2 in tree_pairs(model.parents, new, among=[g])]
    added = _ordered_pairs(raw, new.types, new.names, f"add_ground{where}")
    pp = world.pairs
    pairs = Pairs(
        geom1=pp.geom1 + tuple(p[0] for p in added), geom2=pp.geom2 + tuple(p[1] for p in added),
        explicit=pp.explicit + (-1,) * len(added), condim=pp.condim, friction=pp.friction,
        solref=pp.solref, solreffriction=pp.solreffriction, solimp=pp.solimp,
        margin=pp.margin, gap=pp.gap)
    return world.replace(geoms=new, pairs=pairs,
                         geom_invweight=cat(world.geom_invweight, np.zeros(2)))


# --------------------------------------------------------------------------------------------
# URDF


def world_from_urdf(model: Model, path, *, ground=False, self_collisions: bool = True,
                    friction=None, missing_meshes: str = "raise", package_dirs=(),
                    dtype=None) -> World:
    """The ``World`` of a URDF robot (module notes) for the ``model`` ``load_urdf(path)``
    made.

    Args:
        model: the robot's ``Model`` (``load_urdf(path, floating_base=...)``).
        path: the URDF file.
        ground: add a world plane ``"ground"`` at height 0 (True) or at this height (a float).
        self_collisions: False: the robot's geoms get ``conaffinity`` 0 and collide only with
            the world.
        friction: every geom's friction: a sliding coefficient (MuJoCo's torsional and
            rolling defaults) or (sliding, torsional, rolling); default MuJoCo's (1, 0.005,
            0.0001).
        missing_meshes: ``"raise"`` or ``"skip"`` (a warning naming the link and file).
        package_dirs: folders to look for ``package://`` packages in, first.
        dtype: of the arrays (default the model's).
    Raises:
        ModelError: the file is malformed, the model was not made from it (names the link or
            joint), a mesh file is missing or its hull degenerate (names link and file).
    """
    from .invweight import invweights

    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelError(f"URDF file not found: {path}")
    if missing_meshes not in ("raise", "skip"):
        raise ValueError(f"missing_meshes must be 'raise' or 'skip', got {missing_meshes!r}")
    dtype = dtype or model.dtype
    robot = _parse_collisions(path)
    _check_urdf_model(model, robot, path)

    rows = []
    height = _ground_height(ground)
    if height is not None:
        rows.append(_ground_geom(height, friction))
    robot_rows = _collision_geoms(model, robot, path, missing_meshes, package_dirs)
    fr = _default_friction(friction)
    taken = {r["name"] for r in rows}
    for r in robot_rows:
        name, k = r["name"], 1
        while name in taken:
            name, k = f"{r['name']}_{k}", k + 1
        taken.add(name)
        rows.append(dict(r, name=name, friction=fr, contype=1,
                         conaffinity=1 if self_collisions else 0))
    geoms = _make_geoms(rows, dtype)
    raw = [(g1, g2, -1) for g1, g2 in tree_pairs(model.parents, geoms)]
    pairs = _no_explicit_pairs(_ordered_pairs(raw, geoms.types, geoms.names,
                                              f"world_from_urdf({path!r})"), dtype)

    nb, nv = model.nbodies, model.nv
    lower, upper = np.asarray(model.q_lower, float), np.asarray(model.q_upper, float)
    limited = tuple(bool(joint_type(model.joint_types[b]).nv == 1 and np.isfinite(lower[b])
                         and np.isfinite(upper[b])) for b in range(nb))
    floss = np.zeros(nv)
    for j in robot.joints:
        text = j.dynamics.friction if j.dynamics is not None else None
        if text is None or j.type == "fixed":
            continue
        try:
            f = float(text)
        except (TypeError, ValueError):
            f = np.nan
        if not (np.isfinite(f) and f >= 0):
            raise ModelError(f"joint {j.name!r} of {path}: <dynamics friction={text!r}> must be "
                             "a finite number >= 0 (MuJoCo's frictionloss)")
        floss[model.v_offsets[model.joint_index(j.name)]] = f
    w = invweights(model)
    arr = lambda x: jnp.asarray(np.asarray(x, float), dtype)
    ref, imp = np.asarray(DEFAULT_SOLREF, float), np.asarray(DEFAULT_SOLIMP, float)
    return World(
        geoms=geoms, pairs=pairs, limited=limited,
        friction_dofs=tuple(int(i) for i in np.flatnonzero(floss)),
        limit_solref=arr(np.tile(ref, (nb, 1))), limit_solimp=arr(np.tile(imp, (nb, 1))),
        limit_margin=arr(np.zeros(nb)), ball_range=arr(np.zeros(nb)), frictionloss=arr(floss),
        friction_solref=arr(np.tile(ref, (nv, 1))), friction_solimp=arr(np.tile(imp, (nv, 1))),
        stiffness=arr(np.zeros(nb)), springref=arr(np.zeros(nb)),
        geom_invweight=arr(w.of_geoms(geoms.bodies)), dof_invweight=arr(w.dof),
        meaninertia=arr(w.meaninertia),
        options=_default_options(arr))


def _default_options(arr) -> Options:
    """``Options()`` (MuJoCo's defaults) with its numbers as arrays (``arr``)."""
    o = Options()
    return o.replace(timestep=arr(o.timestep), impratio=arr(o.impratio),
                     tolerance=arr(o.tolerance), ls_tolerance=arr(o.ls_tolerance))


_SHAPES = ("box", "cylinder", "sphere", "mesh")


def _parse_collisions(path: str):
    """The yourdfpy robot of the URDF at ``path`` (strictly parsed as ``load_urdf`` does),
    without ``<visual>``s and with only the ``<collision>``s of a URDF shape (the others
    skipped with a warning naming the link)."""
    import io

    import yourdfpy
    from lxml import etree

    from .urdf import _Checker, _parse_strict, _xml_declaration

    with open(path, "rb") as f:
        data = f.read()
    root = _parse_strict(_xml_declaration(data, path), path)
    _Checker(path).robot(root)
    for el in list(root.iter("visual")):
        el.getparent().remove(el)
    for el in list(root.iter("collision")):
        link = el.getparent()
        geometry = el.find("geometry")
        shapes = [] if geometry is None else [c for c in geometry if isinstance(c.tag, str)]
        if len(shapes) != 1 or shapes[0].tag not in _SHAPES:
            what = (f"<{shapes[0].tag}>" if len(shapes) == 1 else
                    "an empty <geometry>" if not shapes else "several shapes in one <geometry>")
            warnings.warn(f"{path}: link {link.get('name')!r} has {what} in a <collision>; "
                          f"skipped (URDF collision shapes: {', '.join(_SHAPES)})",
                          UserWarning, stacklevel=4)
            link.remove(el)
    try:
        urdf = yourdfpy.URDF.load(
            io.BytesIO(etree.tostring(root)), build_scene_graph=False, load_meshes=False,
            build_collision_scene_graph=False, load_collision_meshes=False)
    except Exception as e:
        raise ModelError(f"yourdfpy could not parse {path}: {type(e).__name__}: {e}") from e
    return urdf.robot


def _check_urdf_model(model: Model, robot, path: str) -> None:
    """A ``ModelError`` unless ``model`` is the one ``load_urdf(path)`` makes: every link a
    frame, every moving joint a joint of the model moving its child link, no other joint."""
    frames = set(model.frame_names)
    for link in robot.links:
        if link.name not in frames:
            raise ModelError(f"world_from_urdf: the model has no frame for link {link.name!r} "
                             f"of {path}: it was not made from this URDF")
    moving = [j for j in robot.joints if j.type != "fixed"]
    for j in moving:
        if j.name not in model.joint_names:
            raise ModelError(f"world_from_urdf: the model has no joint {j.name!r} of {path}: "
                             "it was not made from this URDF")
        b = model.joint_names.index(j.name)
        if model.frame_bodies[model.frame_index(j.child)] != b:
            raise ModelError(f"world_from_urdf: joint {j.name!r} of {path} does not move link "
                             f"{j.child!r} in the model: it was not made from this URDF")
    extra = model.nbodies - len(moving)
    if extra not in (0, 1) or (extra == 1 and FREE not in model.joint_types):
        raise ModelError(f"world_from_urdf: the model has {model.nbodies} joints, {path} "
                         f"{len(moving)} moving ones: it was not made from this URDF")


def _collision_geoms(model: Model, robot, path: str, missing_meshes: str,
                     package_dirs) -> list[dict]:
    """Per URDF ``<collision>``, its geom's fields (``_make_geoms``' rows, without contact
    parameters), placed in the frame of the jaxdyn body its link became."""
    rows = []
    for link in robot.links:
        k = model.frame_index(link.name)
        body = model.frame_bodies[k]
        X_body_link = (np.asarray(model.frame_rotation[k], float),
                       np.asarray(model.frame_translation[k], float))
        for i, col in enumerate(link.collisions):
            name = col.name or (link.name if len(link.collisions) == 1 else f"{link.name}_{i}")
            T = np.eye(4) if col.origin is None else np.asarray(col.origin, float)
            X = _compose(X_body_link, (T[:3, :3], T[:3, 3]))
            g = col.geometry
            who = f"link {link.name!r} of {path}"
            mesh = None
            if g.sphere is not None:
                kind, size = "sphere", (float(g.sphere.radius), 0.0, 0.0)
            elif g.box is not None:
                kind, size = "box", tuple(0.5 * np.asarray(g.box.size, float))
            elif g.cylinder is not None:
                kind = "cylinder"
                size = (float(g.cylinder.radius), 0.5 * float(g.cylinder.length), 0.0)
            else:
                file = _resolve_mesh(g.mesh.filename, path, package_dirs)
                if file is None:
                    msg = (f"{who}: mesh file {g.mesh.filename!r} not found (looked relative "
                           "to the URDF, in package_dirs, ROS_PACKAGE_PATH and the folders "
                           "above the URDF)")
                    if missing_meshes == "raise":
                        raise ModelError(msg)
                    warnings.warn(msg + "; its collision skipped", UserWarning, stacklevel=3)
                    continue
                kind, size = "mesh", (0.0, 0.0, 0.0)
                vert, neighbors, rbound, centroid = _hull(file, g.mesh.scale, who)
                mesh = (vert, neighbors, rbound)
                X = (X[0], X[1] + X[0] @ centroid)
            used = {"sphere": 1, "cylinder": 2, "box": 3, "mesh": 0}[kind]  # sizes that matter
            if used and min(size[:used]) <= 0:
                raise ModelError(f"{who}: the <{kind}> collision has a size <= 0: {size}")
            rows.append(dict(name=name, type=kind, body=body, size=size, rot=X[0], pos=X[1],
                             mesh=mesh))
    return rows


def _resolve_mesh(filename: str, urdf_path: str, package_dirs) -> str | None:
    """The path of a URDF mesh ``filename`` (module notes), or None if no file is there."""
    base = os.path.dirname(os.path.abspath(urdf_path))
    if filename.startswith("file://"):
        rel = filename[len("file://"):]
        candidates = [rel if os.path.isabs(rel) else os.path.join(base, rel)]
    elif filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        roots = [os.fspath(d) for d in package_dirs]
        roots += [d for d in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if d]
        up = base
        while True:
            roots.append(up)
            parent = os.path.dirname(up)
            if parent == up:
                break
            up = parent
        candidates = []
        for root in roots:
            if os.path.basename(os.path.normpath(root)) == package:
                candidates.append(os.path.join(root, rest))
            candidates.append(os.path.join(root, package, rest))
    else:
        candidates = [filename if os.path.isabs(filename) else os.path.join(base, filename)]
    return next((c for c in candidates if os.path.isfile(c)), None)


def _hull(file: str, scale, who: str):
    """(hull vertices (V, 3) about the hull's centroid, neighbour lists, MuJoCo's rbound,
    the centroid (3,) in the mesh file's frame) of a mesh file's vertices times ``scale``."""
    import trimesh
    from scipy.spatial import ConvexHull

    try:
        mesh = trimesh.load(file, force="mesh")
        points = np.asarray(mesh.vertices, float).reshape(-1, 3)
    except Exception as e:
        raise ModelError(f"{who}: could not read the mesh file {file!r}: "
                         f"{type(e).__name__}: {e}") from e
    if scale is not None:
        points = points * np.broadcast_to(np.asarray(scale, float).reshape(-1), (3,))
    try:
        hull = ConvexHull(points)
    except Exception as e:  # scipy's QhullError: flat, collinear or too few points
        raise ModelError(f"{who}: the mesh {file!r} has no convex hull of volume "
                         f"({len(points)} vertices): {str(e).splitlines()[0]}") from e
    local = {int(g): i for i, g in enumerate(hull.vertices)}
    vert = points[hull.vertices]
    tris = np.vectorize(local.get)(hull.simplices)  # (F, 3) local indices
    # Volume centroid and covariance of the solid hull (tetrahedra from an interior point).
    apex = vert.mean(axis=0)
    a, b, c = (vert[tris[:, k]] - apex for k in range(3))
    vol = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c))) / 6
    if vol.sum() <= 0:
        raise ModelError(f"{who}: the mesh {file!r} has a convex hull of zero volume")
    centroid = apex + (vol[:, None] * (a + b + c) / 4).sum(axis=0) / vol.sum()
    vert = vert - centroid
    a, b, c = (vert[tris[:, k]] for k in range(3))
    s = a + b + c
    cov = np.einsum("f,fij->ij", vol / 20, np.einsum("fi,fj->fij", a, a)
                    + np.einsum("fi,fj->fij", b, b) + np.einsum("fi,fj->fij", c, c)
                    + np.einsum("fi,fj->fij", s, s))
    _, axes = np.linalg.eigh(cov)  # MuJoCo's principal axes of inertia (the same vectors)
    rbound = float(np.sqrt((np.abs(vert @ axes).max(axis=0) ** 2).sum()))
    n = len(vert)
    if n < 10:  # MuJoCo's exhaustive support: no neighbour scan, one plane contact
        neighbors = [[] for _ in range(n)]
    else:
        sets = [set() for _ in range(n)]
        for t in tris:
            for i in range(3):
                sets[t[i]].update((int(t[(i + 1) % 3]), int(t[(i + 2) % 3])))
        neighbors = [sorted(x) for x in sets]
    return vert, neighbors, rbound, centroid


def _warn_unread(m, where: str) -> None:
    """A warning naming what a MuJoCo scene holds that ``world_from_mujoco`` does not read."""
    import mujoco

    dropped = []
    if m.ntendon:
        dropped.append(f"{m.ntendon} tendon(s)")
    other = [e for e in range(m.neq) if int(m.eq_type[e]) not in (
        int(mujoco.mjtEq.mjEQ_CONNECT), int(mujoco.mjtEq.mjEQ_WELD), int(mujoco.mjtEq.mjEQ_JOINT))]
    if other:
        dropped.append(f"{len(other)} equality constraint(s) other than connect, weld and "
                       f"joint (" + ", ".join(mujoco.mjtEq(int(m.eq_type[e])).name
                                             for e in other) + ")")
    unsupported = sorted({GEOM_TYPES[int(t)] if int(t) < len(GEOM_TYPES) else "sdf"
                          for t, c, a in zip(m.geom_type, m.geom_contype, m.geom_conaffinity)
                          if (c or a) and int(t) == 1 or int(t) >= 8})
    if unsupported:
        dropped.append("collisions of " + ", ".join(unsupported) + " geoms")
    for j in range(m.njnt):
        if int(m.jnt_type[j]) in (0, 1) and m.jnt_stiffness[j]:
            dropped.append("ball and free joint springs")
            break
    if np.any(np.asarray(getattr(m, "jnt_stiffnesspoly", np.zeros(1)))) or np.any(
            np.asarray(getattr(m, "dof_dampingpoly", np.zeros(1)))):
        dropped.append("polynomial springs and dampers")
    if m.opt.noslip_iterations > 0:
        dropped.append(f"noslip iterations ({m.opt.noslip_iterations})")
    if int(m.opt.solver) != int(mujoco.mjtSolver.mjSOL_NEWTON):
        dropped.append("the solver choice (jaxdyn solves by Newton; converged, the solution is "
                       "the same)")
    if dropped:
        warnings.warn(f"world_from_mujoco{where}: not read: " + "; ".join(dropped),
                      UserWarning, stacklevel=3)


__all__ = ["add_ground", "load_scene", "tree_pairs", "world_from_mujoco", "world_from_urdf"]
