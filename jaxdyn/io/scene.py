"""Scenes: a robot with what it touches, as a ``(Model, World)`` pair.

    model, world = jaxdyn.load_scene("hopper.xml")        # an MJCF scene, through MuJoCo
    model, world = jaxdyn.load_scene("go1.urdf", ground=True)  # a URDF robot on a floor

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

Not read, with a warning when present: tendons, equality constraints (for now), ball and free
joint springs, polynomial springs and dampers, ellipsoid/height-field/SDF geoms, noslip
iterations, other solvers than Newton (the converged solution is the same), actuators (pass
their forces as ``tau``).
"""

from __future__ import annotations

import os
import warnings

import jax.numpy as jnp
import numpy as np

from ..collision.driver import supported
from ..collision.geoms import GEOM_TYPES, Geoms, pad_meshes
from ..model import Model, ModelError
from ..world import Options, Pairs, World
from .mujoco import _compose, _MujocoTree, from_mujoco, quat_to_rotation

_MJ_PAIRLESS = {("plane", "plane"), ("plane", "hfield"), ("hfield", "hfield")}


def load_scene(path, dtype=None):
    """A robot and its world from an MJCF file (compiled by MuJoCo): ``(Model, World)``.

    Raises:
        ModelError: the file is missing, MuJoCo cannot compile it, or it holds something
            jaxdyn cannot represent (names it).
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelError(f"scene file not found: {path}")
    import mujoco

    try:
        mj_model = mujoco.MjModel.from_xml_path(path)
    except Exception as e:  # MuJoCo raises ValueError with its compiler message
        raise ModelError(f"MuJoCo could not load {path}: {e}") from e
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*jaxdyn.load_scene keeps them")
        model = from_mujoco(mj_model, dtype=dtype, source=path)
    return model, world_from_mujoco(model, mj_model, source=path)


def _geom_placements(model: Model, mj_model, source: str):
    """Per MuJoCo geom: (jaxdyn body index or -1, R (3, 3), p (3,)) of the geom in that body's
    frame, from the tree ``from_mujoco`` built."""
    tree = _MujocoTree(mj_model, source)
    for b in range(1, mj_model.nbody):
        tree.add_body(b)
    m = mj_model
    out = []
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        X_bg = (quat_to_rotation(m.geom_quat[g]), np.array(m.geom_pos[g], float))
        if b == 0:
            out.append((-1, *X_bg))
            continue
        X = _compose(tree.residual[b], X_bg)  # in the frame of the builder body attach[b]
        k = model.frame_index(tree.attach[b])
        body = model.frame_bodies[k]
        X_body_attach = (np.asarray(model.frame_rotation[k], float),
                         np.asarray(model.frame_translation[k], float))
        X = _compose(X_body_attach, X)
        out.append((body, *X))
    return out


def _meshes(mj_model, mesh_geoms):
    """``Meshes`` of the mesh geoms (one entry per geom), as MuJoCo's collision sees them:
    the vertices its support function searches and the ones it scans after the deepest
    (``jaxdyn.collision.convex``)."""
    m = mj_model
    verts, neighbors, rbounds = [], [], []
    for g in mesh_geoms:
        mid = int(m.geom_dataid[g])
        adr, n = int(m.mesh_vertadr[mid]), int(m.mesh_vertnum[mid])
        all_vert = np.asarray(m.mesh_vert[adr:adr + n], float)
        gadr = int(m.mesh_graphadr[mid])
        if gadr < 0:  # no hull graph: exhaustive search, every vertex scanned
            verts.append(all_vert)
            neighbors.append([list(range(n))] * n)
        elif n < 10:  # MuJoCo's exhaustive support (few vertices): one contact
            verts.append(all_vert)
            neighbors.append([[] for _ in range(n)])
        else:
            graph = np.asarray(m.mesh_graph[gadr:], int)
            numvert = int(graph[0])
            edgeadr = graph[2:2 + numvert]
            globalid = graph[2 + numvert:2 + 2 * numvert]
            edges = graph[2 + 2 * numvert:]
            verts.append(all_vert[globalid])
            nb = []
            for i in range(numvert):
                row, j = [], int(edgeadr[i])
                while edges[j] >= 0:
                    row.append(int(edges[j]))
                    j += 1
                nb.append(row)
            neighbors.append(nb)
        rbounds.append(float(m.geom_rbound[g]))
    return verts, neighbors, rbounds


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
    pairs, skipped = [], []

    def add(g1, g2, row):
        t1, t2 = types[g1], types[g2]
        if GEOM_TYPES.index(t1) > GEOM_TYPES.index(t2):
            g1, g2, t1, t2 = g2, g1, t2, t1
        if (t1, t2) in _MJ_PAIRLESS:
            return
        if not supported(t1, t2):
            skipped.append(f"{names[g1]!r}-{names[g2]!r} ({t1}-{t2})")
            return
        pairs.append((g1, g2, row))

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
            add(g1, g2, -1)
    for g1, g2, k in sorted(explicit.values(), key=lambda x: x[2]):
        add(g1, g2, k)
    if skipped:
        warnings.warn(f"world_from_mujoco{where}: no collision function for "
                      f"{len(skipped)} geom pair(s), left out: {', '.join(skipped[:12])}"
                      + (", ..." if len(skipped) > 12 else ""), UserWarning, stacklevel=3)
    return pairs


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
        meshes = pad_meshes(*_meshes(m, mesh_geoms), dtype)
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
        b = model.joint_index(mujoco.mj_id2name(m, Obj.mjOBJ_JOINT, j) or f"joint{j}")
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
        meaninertia=arr(m.stat.meaninertia), options=options)


def _warn_unread(m, where: str) -> None:
    """A warning naming what a MuJoCo scene holds that ``world_from_mujoco`` does not read."""
    import mujoco

    dropped = []
    if m.ntendon:
        dropped.append(f"{m.ntendon} tendon(s)")
    if m.neq:
        dropped.append(f"{m.neq} equality constraint(s)")
    unsupported = sorted({GEOM_TYPES[int(t)] if int(t) < len(GEOM_TYPES) else "sdf"
                          for t, c, a in zip(m.geom_type, m.geom_contype, m.geom_conaffinity)
                          if (c or a) and int(t) in (1, 4) or int(t) >= 8})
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


__all__ = ["load_scene", "world_from_mujoco"]
