"""MuJoCo bridge: a ``Model`` as MJCF text, and a compiled ``mujoco.MjModel`` as a ``Model``.

    xml = jaxdyn.io.mujoco.to_mjcf(model)             # run the same robot in MuJoCo / MJX
    mj_model = mujoco.MjModel.from_xml_string(xml)
    model = jaxdyn.io.mujoco.from_mujoco(mj_model)    # and back
    model = jaxdyn.io.mujoco.load_mjcf("robot.xml")

``to_mjcf`` writes one nested ``<body>`` per jaxdyn body, placed at its joint placement
(``pos``/``quat``), so the MuJoCo body frame IS the jaxdyn body frame; the joint sits at the
body origin with jaxdyn's axis (revolute/continuous -> ``hinge``, prismatic -> ``slide``,
ball -> ``ball``, free -> ``freejoint``, or ``<joint type="free">`` when it has armature or
damping), with ``armature`` and ``damping``, and ``range`` where both limits are finite (an
MJCF range has two ends; a one-sided limit is not written); ``<inertial>``
holds the centre of mass, the mass and the rotational inertia as principal moments
(``diaginertia``) with their axes (``quat``), computed here in float64: MuJoCo's own
eigen-solver for ``fullinertia`` loses about 1e-14 relative, this path about 1e-15. Named
frames become ``<site>``s. Numbers are written with ``repr`` (shortest round-trip form), so
MuJoCo reads exactly the float64 values of the model. Without a ``world`` no geoms are
written: the model has no contacts and renders empty. ``to_mjcf(model, world=world)`` also
writes a ``jaxdyn.World``: its geoms, options, joint limits, friction loss, springs and the
pairs MuJoCo would not derive itself (``_world_elements``); MuJoCo then computes the same
contacts and constraint forces (for a world from ``world_from_urdf``: everything; for one
from an MJCF scene whose jointless bodies jaxdyn folded into their parents, MuJoCo's
``body_invweight0`` of the merged body replaces the folded body's own, which changes the
impedance of its contacts).

Massless bodies. MuJoCo refuses a moving body whose mass or any principal moment of inertia
is below ``mjMINVAL`` (1e-15): "mass and inertia of moving bodies must be larger than
mjMINVAL". jaxdyn allows point masses (the 2R arm) and massless intermediate links (a URDF's
dummy links). ``to_mjcf`` then adds MuJoCo's own ``<compiler boundmass boundinertia>`` at
``min_inertia`` (default 1e-14 kg and kg m^2) -- only when some body needs it, with an XML
comment naming those bodies. MuJoCo raises only the values below the bound, so the dynamics
change by at most that much (1e-14 against the robot's own inertia: invisible at float64
test tolerances for robots of ordinary scale; pass a smaller ``min_inertia`` for very light
robots, or ``min_inertia=None`` to get a ``ModelError`` instead). Inertias that are not those
of a physical body (principal moments violating the triangle inequality A + B >= C, which
jaxdyn accepts and MuJoCo rejects) are a ``ModelError``; violations at round-off level
(1e-12 relative) are set exactly onto the bound ``C = A + B``.

``from_mujoco`` reads the compiled model (``body_*``, ``jnt_*``, ``dof_*``, ``qpos0``,
``opt.gravity``), reproducing MuJoCo's kinematics exactly:

* A body with no joint folds into its parent (a fixed joint). Bodies welded to the world
  keep only their frames (their inertia never matters).
* A body with several joints becomes a chain of jaxdyn bodies, one per joint, in MuJoCo's
  order; all but the last are massless and named ``f"{body}/{joint}"``, the last one carries
  the MuJoCo body's name, inertia and children.
* A hinge or ball joint with an anchor (``jnt_pos != 0``) puts the jaxdyn joint frame at the
  anchor: the jaxdyn body frame is then the MuJoCo body frame shifted by the anchor (same
  orientation), and the MuJoCo body frame is kept as the frame ``f"{body}:body"``. The centre
  of mass and child placements are shifted to match. Slide anchors do not matter.
* A hinge or slide ``ref`` (``qpos0 != 0``) is folded into the placement, so ``q`` means
  exactly MuJoCo's ``qpos``. Ball and free joints use ``qpos`` directly in MuJoCo too.
* A free joint must be the only joint of a top-level body; its ``q`` is MuJoCo's ``qpos``
  (position, quaternion wxyz) and its ``qd`` is jaxdyn's body twist (see
  ``jaxdyn.io.mujoco_state`` for the map to MuJoCo's ``qvel``).
* Hinges limited in MuJoCo become ``revolute`` joints with those limits, unlimited ones
  ``revolute`` joints without limits (MuJoCo has no separate continuous joint).
* ``dof_armature`` and ``dof_damping`` are kept per dof. A free joint's three translational
  dofs must share one value: MuJoCo applies them along world axes, to the world-frame
  velocity of the body origin, so its armature force is ``a R (vdot + w x v)``; jaxdyn
  models exactly that (``jaxdyn.dynamics.free_armature_forces``), which needs ``a`` the same
  along every axis. Both directions (``to_mjcf``, ``from_mujoco``) are then exact.
* Sites become named frames.

Not representable, so a ``ModelError`` naming it: tendons with armature (they add to the
mass matrix), flexes. (MuJoCo's compiler itself rejects a free joint below the top level or
sharing its body, and a ball joint followed by a rotation in one body, whose velocity MuJoCo
would express in the final body frame; ``from_mujoco`` checks these again.) Dropped with a
``UserWarning`` (they are not rigid-body-tree dynamics and do not change ``M``, the bias
forces or inverse dynamics): equality constraints (``jaxdyn.contacts.mujoco_equalities``
makes its ``connect`` and ``weld`` constraints loop-closure contacts), tendons, joint
springs (``stiffness``), friction loss, gravity compensation, fluid forces
(``opt.density``/``opt.viscosity``, per-geom fluid shapes), mocap bodies (treated as fixed
at their model pose).
Collision geoms, joint-limit constraints and the contact options are a scene's world, not its
tree: ``from_mujoco`` warns that they are not in the ``Model`` (naming them), and
``jaxdyn.load_scene`` reads them into a ``World``. Actuators and sensors are ignored (pass
actuator forces as ``tau``). ``mjDSBL_GRAVITY`` gives zero gravity.

``mujoco`` is imported only when ``from_mujoco``/``load_mjcf`` run; ``to_mjcf`` needs nothing.
"""

from __future__ import annotations

import os
import warnings
import xml.etree.ElementTree as ET

import numpy as np

from ..builder import ModelBuilder, ModelError
from ..joint_types import joint_type
from ..model import BALL, FREE, PRISMATIC, REVOLUTE, Model
from ..spatial import matrix_to_quat

#: Default lower bound for masses and principal inertias in ``to_mjcf`` (MuJoCo needs
#: more than ``mjMINVAL`` = 1e-15; ten times that leaves room for MuJoCo's round-off).
MIN_INERTIA = 1e-14

_MJ_FREE, _MJ_BALL, _MJ_SLIDE, _MJ_HINGE = 0, 1, 2, 3
_MJ_TYPE_NAMES = {_MJ_FREE: "free", _MJ_BALL: "ball", _MJ_SLIDE: "slide", _MJ_HINGE: "hinge"}


# --------------------------------------------------------------------------------------------
# small float64 helpers (NumPy)


def _num(x) -> str:
    return repr(float(x))


def _vec(xs) -> str:
    return " ".join(_num(x) for x in np.asarray(xs, dtype=float).ravel())


def quat_to_rotation(quat) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4), wxyz, normalised here (NumPy,
    float64; any leading batch axes)."""
    q = np.asarray(quat, float)
    # One quaternion: normalised exactly as before batches were allowed (same rounding).
    n = np.linalg.norm(q) if q.ndim == 1 else np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q / n, -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def _axis_angle(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * (K @ K)


def _compose(X_ab, X_bc):
    return X_ab[0] @ X_bc[0], X_ab[0] @ X_bc[1] + X_ab[1]


_IDENTITY = (np.eye(3), np.zeros(3))


def _is_identity(X, tol=0.0) -> bool:
    return (np.abs(X[0] - np.eye(3)).max() <= tol) and (np.abs(X[1]).max() <= tol)


# --------------------------------------------------------------------------------------------
# Model -> MJCF


def _principal_inertia(I, who: str):
    """Principal moments (3,) and axes quaternion (4,) of a symmetric PSD inertia (3, 3)."""
    I = 0.5 * (I + I.T)
    w, V = np.linalg.eigh(I)
    scale = max(float(np.abs(w).max()), 1e-300)
    w = np.where(np.abs(w) <= 1e-12 * scale, np.maximum(w, 0.0), w)
    if w.min() < 0:
        raise ModelError(f"{who}: inertia is not positive semi-definite (principal moments "
                         f"{w.tolist()})")
    # eigh sorts ascending, so the one triangle inequality that can fail is w0 + w1 >= w2.
    excess = w[2] - (w[0] + w[1])
    if excess > 0:
        if excess > 1e-12 * scale:
            raise ModelError(
                f"{who}: principal moments of inertia {w.tolist()} violate the triangle "
                "inequality A + B >= C, which every rigid body satisfies and MuJoCo requires")
        w[2] = w[0] + w[1]
    if np.linalg.det(V) < 0:
        V[:, 0] = -V[:, 0]
    return w, matrix_to_quat(V)


def to_mjcf(model: Model, *, world=None, name: str = "jaxdyn",
            min_inertia: float | None = MIN_INERTIA, sites: bool = True) -> str:
    """MJCF text of ``model``: the same tree, inertias, joints, armature, damping, limits and
    gravity, so that MuJoCo and MJX compute the same dynamics (see the module notes), and
    with a ``world`` its contacts and constraints too (``_world_elements``).

    Args:
        model: a concrete (not traced) ``Model``; its numbers are written in float64.
        world: a ``jaxdyn.World`` of ``model`` (``jaxdyn.load_scene``): its geoms (in their
            bodies, meshes as ``<asset>`` vertex lists), options, joint limits, friction loss,
            springs and pairs are written too. Without it no geom is written and the joint
            ranges of the model are MuJoCo limits.
        name: the ``<mujoco model=...>`` name.
        min_inertia: lower bound for masses and principal inertias that MuJoCo needs for
            moving bodies (written as ``<compiler boundmass boundinertia>`` only if some body
            is below it); ``None``: raise ``ModelError`` for such bodies instead.
        sites: write every named frame that is not a body's own frame as a ``<site>``.
    Returns:
        The XML document as a string; load it with ``mujoco.MjModel.from_xml_string``.
    Raises:
        ModelError: a body's inertia cannot be written for MuJoCo, or a multi-dof joint has
            different armature/damping (or friction loss) on its dofs (MJCF has one value
            per joint), or the world holds what MJCF cannot say (``_world_elements``).
    """
    nums = _float64_numbers(model)
    if world is not None:
        from ..world import check_world

        check_world(model, world)
    root = ET.Element("mujoco", model=name)
    compiler = ET.SubElement(root, "compiler", angle="radian", inertiafromgeom="false",
                             autolimits="true")
    option = ET.SubElement(root, "option", gravity=_vec(nums["gravity"]))
    worldbody = ET.SubElement(root, "worldbody")
    elements: list[ET.Element] = []
    bounded: list[str] = []

    for i in range(model.nbodies):
        who = f"body {model.body_names[i]!r} (joint {model.joint_names[i]!r})"
        parent = worldbody if model.parents[i] < 0 else elements[model.parents[i]]
        body = _body_element(parent, model, nums, i, who)
        elements.append(body)
        _joint_element(body, model, nums, i, who, world)
        if _inertial_element(body, nums, i, who, min_inertia):
            bounded.append(model.body_names[i])

    if bounded:
        compiler.set("boundmass", _num(min_inertia))
        compiler.set("boundinertia", _num(min_inertia))
        root.insert(0, ET.Comment(
            f" jaxdyn: MuJoCo needs moving bodies with mass and principal inertias above "
            f"mjMINVAL; boundmass/boundinertia raise those of {', '.join(bounded)} "
            f"(and only those) to {min_inertia!r} "))
    if sites:
        _site_elements(model, worldbody, elements)
    if world is not None:
        _world_elements(root, option, worldbody, elements, model, world)

    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _float64_numbers(model: Model) -> dict:
    """The model's numbers that ``to_mjcf`` writes, as float64 NumPy arrays by field name."""
    fields = ("joint_rotation", "joint_translation", "joint_axis", "mass", "com", "inertia",
              "armature", "damping", "q_lower", "q_upper", "gravity")
    return {f: np.asarray(getattr(model, f), dtype=np.float64) for f in fields}


def _body_element(parent: ET.Element, model: Model, nums: dict, i: int, who: str) -> ET.Element:
    """The ``<body>`` of body ``i`` under ``parent``, at its joint placement (a free joint's
    body has none: MuJoCo's free joint ignores the body pose, so it must be the identity)."""
    Rj, pj = nums["joint_rotation"][i], nums["joint_translation"][i]
    jt = model.joint_types[i]
    if jt == FREE and (model.parents[i] >= 0 or not _is_identity((Rj, pj), 1e-12)):
        raise ModelError(f"{who}: a free joint must hang from the world with an identity "
                         "placement (MuJoCo's free joint ignores the body's pose)")
    attrs = {"name": model.body_names[i]}
    if jt != FREE:
        attrs["pos"] = _vec(pj)
        attrs["quat"] = _vec(matrix_to_quat(Rj))
    return ET.SubElement(parent, "body", attrs)


def _joint_element(body: ET.Element, model: Model, nums: dict, i: int, who: str,
                   world=None) -> None:
    """Body ``i``'s joint in ``body``: ``<joint>`` with its type, axis, limits, armature and
    damping (and with a ``world`` its limits, friction loss and spring:
    ``_world_joint_attributes``), or ``<freejoint>`` for a free joint with nothing else."""
    jname, jt = model.joint_names[i], model.joint_types[i]
    sv = model.v_slice(i)
    arm, damp = nums["armature"][sv], nums["damping"][sv]
    if np.ptp(arm) > 0 or np.ptp(damp) > 0:
        raise ModelError(f"{who}: MJCF holds one armature and one damping per joint; "
                         f"this {jt} joint has armature {arm.tolist()} and damping "
                         f"{damp.tolist()} on its dofs")
    jattrs = {"name": jname}
    lower, upper = nums["q_lower"][i], nums["q_upper"][i]
    spec = joint_type(jt)
    jattrs["type"] = spec.mjcf
    if spec.nv == 1:  # hinge or slide: an axis, and limits where the type has them
        jattrs["axis"] = _vec(nums["joint_axis"][i])
        if spec.limited and np.isfinite(lower) and np.isfinite(upper):
            jattrs["limited"] = "true"
            jattrs["range"] = _vec([lower, upper])
        else:
            jattrs["limited"] = "false"
    if arm[0] != 0:
        jattrs["armature"] = _num(arm[0])
    if damp[0] != 0:
        jattrs["damping"] = _num(damp[0])
    if world is not None:
        jattrs.pop("limited", None)
        jattrs.pop("range", None)
        jattrs.update(_world_joint_attributes(model, nums, world, i, who))
    if jt == FREE and len(jattrs) == 2:
        ET.SubElement(body, "freejoint", name=jname)
    else:
        ET.SubElement(body, "joint", jattrs)


def _world_joint_attributes(model: Model, nums: dict, world, i: int, who: str) -> dict:
    """The ``<joint>`` attributes of body ``i``'s joint that ``world`` holds: ``limited`` and
    ``range`` (1-dof joints: the model's ``q_lower``/``q_upper``; ball joints: ``0
    ball_range``), ``solreflimit``, ``solimplimit``, ``margin``; ``frictionloss``,
    ``solreffriction``, ``solimpfriction``; ``stiffness`` and ``springref`` (1-dof)."""
    jt = model.joint_types[i]
    spec = joint_type(jt)
    out = {}
    arr = lambda x: np.asarray(x, np.float64)
    if spec.nv == 1 or jt == BALL:
        out["limited"] = "true" if world.limited[i] else "false"
    if world.limited[i]:
        if spec.nv == 1:
            lower, upper = nums["q_lower"][i], nums["q_upper"][i]
            if not (np.isfinite(lower) and np.isfinite(upper)):
                raise ModelError(f"{who}: the world limits this joint, but its range "
                                 f"[{lower}, {upper}] is not finite (MJCF needs both ends)")
            out["range"] = _vec([lower, upper])
        elif jt == BALL:
            out["range"] = _vec([0.0, arr(world.ball_range)[i]])
        else:
            raise ModelError(f"{who}: a {jt} joint cannot be limited")
        out["solreflimit"] = _vec(arr(world.limit_solref)[i])
        out["solimplimit"] = _vec(arr(world.limit_solimp)[i])
        out["margin"] = _num(arr(world.limit_margin)[i])
    sv = model.v_slice(i)
    dofs = range(sv.start, sv.stop)
    rows = [d for d in dofs if d in world.friction_dofs]
    if rows:
        floss = arr(world.frictionloss)[sv]
        ref, imp = arr(world.friction_solref)[sv], arr(world.friction_solimp)[sv]
        if (len(rows) != len(dofs) or np.ptp(floss) > 0 or np.ptp(ref, axis=0).max() > 0
                or np.ptp(imp, axis=0).max() > 0):
            raise ModelError(f"{who}: MJCF holds one frictionloss (and solreffriction, "
                             f"solimpfriction) per joint; the world gives its dofs "
                             f"{floss.tolist()} (friction rows on dofs {rows})")
        out["frictionloss"] = _num(floss[0])
        out["solreffriction"] = _vec(ref[0])
        out["solimpfriction"] = _vec(imp[0])
    stiffness = arr(world.stiffness)[i]
    if stiffness != 0:
        if spec.nv != 1:
            raise ModelError(f"{who}: the world gives this {jt} joint a spring; jaxdyn's "
                             "springs are those of 1-dof joints")
        out["stiffness"] = _num(stiffness)
        out["springref"] = _num(arr(world.springref)[i])
    return out


def _inertial_element(body: ET.Element, nums: dict, i: int, who: str,
                      min_inertia: float | None) -> bool:
    """Body ``i``'s ``<inertial>`` (principal moments and axes) in ``body``; True when its
    mass or a principal moment is below ``min_inertia`` (MuJoCo's bound must raise it)."""
    mass, com = nums["mass"][i], nums["com"][i]
    moments, iquat = _principal_inertia(nums["inertia"][i], who)
    bounded = False
    if mass < (min_inertia or 1e-15) or moments.min() < (min_inertia or 1e-15):
        if min_inertia is None:
            raise ModelError(
                f"{who}: mass {mass!r} or a principal inertia {moments.tolist()} is "
                "below MuJoCo's mjMINVAL (1e-15); MuJoCo rejects such moving bodies "
                "(pass min_inertia to bound them)")
        bounded = True
    ET.SubElement(body, "inertial", pos=_vec(com), mass=_num(mass),
                  quat=_vec(iquat), diaginertia=_vec(moments))
    return bounded


def _site_elements(model: Model, world: ET.Element, elements: list[ET.Element]) -> None:
    """A ``<site>`` for every named frame that is not a body's own frame (the first of
    frames sharing a name: MuJoCo site names must be unique)."""
    seen = set()
    for k, fname in enumerate(model.frame_names):
        b = model.frame_bodies[k]
        R = np.asarray(model.frame_rotation[k], dtype=np.float64)
        p = np.asarray(model.frame_translation[k], dtype=np.float64)
        if b >= 0 and fname == model.body_names[b] and _is_identity((R, p)):
            continue  # the body's own frame
        if fname in seen:
            continue  # MuJoCo site names must be unique; the first one wins
        seen.add(fname)
        parent = world if b < 0 else elements[b]
        ET.SubElement(parent, "site", name=fname, pos=_vec(p), quat=_vec(matrix_to_quat(R)))


#: The MJCF ``<flag>`` of each ``Options`` switch (written ``"disable"`` when off).
_OPTION_FLAGS = ("contact", "limit", "frictionloss", "equality", "refsafe")
#: Sizes MJCF takes per geom type.
_SIZE_COUNT = {"plane": 3, "sphere": 1, "capsule": 2, "ellipsoid": 3, "cylinder": 2, "box": 3}


def _world_elements(root: ET.Element, option: ET.Element, worldbody: ET.Element,
                    elements: list[ET.Element], model: Model, world) -> None:
    """A ``World``'s options, geoms and pairs into the document ``to_mjcf`` writes.

    * ``<option>``: timestep, impratio, tolerance, ls_tolerance, iterations, ls_iterations,
      cone, solmix, fricmix, and a ``<flag ...="disable">`` for every switch that is off.
    * Every geom in its body (world geoms in ``<worldbody>``) at its placement, with its
      contact parameters and bitmasks; a mesh geom's vertices as an ``<asset><mesh
      vertex=...>`` of the geom's name (MuJoCo takes their convex hull and, as for any
      mesh, moves the geom frame to its centroid and principal axes; it holds the vertices
      as float32).
    * The pairs: MuJoCo derives its own candidates from the bodies and bitmasks
      (``jaxdyn.io.scene.tree_pairs``). Every explicit pair of the world is a
      ``<contact><pair>`` with its own parameters; a pair of the world MuJoCo would not
      derive is a ``<pair>`` with the parameters jaxdyn mixes from its geoms (the same
      contacts); a body pair all of whose derived pairs the world leaves out is an
      ``<exclude>``. A world that leaves out only some of a body pair's derived pairs (a
      hand-edited ``Pairs``) is a ``ModelError`` naming them: MuJoCo excludes whole body pairs.

    MuJoCo computes its ``body_invweight0``, ``dof_invweight0`` and ``stat.meaninertia``
    itself from the written model (``jaxdyn.io.invweight.invweights`` gives the same numbers);
    a world's own values are not written. Equality constraints are not written (a warning).
    """
    from ..collision.driver import contact_params, supported
    from ..collision.geoms import GEOM_TYPES
    from .scene import _MJ_PAIRLESS, tree_pairs

    opts, geoms = world.options, world.geoms
    f = lambda x: float(np.asarray(x, np.float64))
    option.set("timestep", _num(f(opts.timestep)))
    option.set("impratio", _num(f(opts.impratio)))
    option.set("tolerance", _num(f(opts.tolerance)))
    option.set("ls_tolerance", _num(f(opts.ls_tolerance)))
    option.set("iterations", str(int(opts.iterations)))
    option.set("ls_iterations", str(int(opts.ls_iterations)))
    option.set("cone", opts.cone)
    option.set("solmix", opts.solmix)
    option.set("fricmix", opts.fricmix)
    off = {flag: "disable" for flag in _OPTION_FLAGS if not getattr(opts, flag)}
    if off:
        ET.SubElement(option, "flag", off)
    if world.equalities is not None:
        warnings.warn("to_mjcf: the world's equality constraints are not written",
                      UserWarning, stacklevel=3)

    arr = lambda x: np.asarray(x, np.float64)
    size, pos, rot = arr(geoms.size), arr(geoms.pos), arr(geoms.rot)
    friction, solref, solimp = arr(geoms.friction), arr(geoms.solref), arr(geoms.solimp)
    margin, gap = arr(geoms.margin), arr(geoms.gap)
    asset = None
    for g in range(geoms.count):
        kind, gname = geoms.types[g], geoms.names[g]
        attrs = {"name": gname, "type": kind}
        if kind == "mesh":
            m = geoms.meshes
            k = geoms.meshes_of[g]
            vert = arr(m.vert[k])[np.asarray(m.valid[k])]
            if asset is None:
                asset = ET.Element("asset")
                root.insert(list(root).index(worldbody), asset)
            ET.SubElement(asset, "mesh", name=gname, vertex=_vec(vert))
            attrs["mesh"] = gname
        elif kind in _SIZE_COUNT:
            attrs["size"] = _vec(size[g, :_SIZE_COUNT[kind]])
        else:
            raise ModelError(f"to_mjcf: geom {gname!r} is a {kind}, which to_mjcf cannot "
                             "write")
        attrs.update(pos=_vec(pos[g]), quat=_vec(matrix_to_quat(rot[g])),
                     friction=_vec(friction[g]), solref=_vec(solref[g]),
                     solimp=_vec(solimp[g]), margin=_num(margin[g]), gap=_num(gap[g]),
                     condim=str(geoms.condim[g]), priority=str(geoms.priority[g]),
                     contype=str(geoms.contype[g]), conaffinity=str(geoms.conaffinity[g]))
        b = geoms.bodies[g]
        ET.SubElement(worldbody if b < 0 else elements[b], "geom", attrs)

    # Pairs: MuJoCo's own candidates, against the world's.
    key = lambda g1, g2: (min(g1, g2), max(g1, g2))
    pp = world.pairs
    mixed = {key(g1, g2): k for k, (g1, g2, r) in
             enumerate(zip(pp.geom1, pp.geom2, pp.explicit)) if r < 0}
    explicit = {key(g1, g2): k for k, (g1, g2, r) in
                enumerate(zip(pp.geom1, pp.geom2, pp.explicit)) if r >= 0}
    derived = {}
    for g1, g2 in tree_pairs(model.parents, geoms):
        t = tuple(sorted((geoms.types[g1], geoms.types[g2]), key=GEOM_TYPES.index))
        if t not in _MJ_PAIRLESS:
            derived[key(g1, g2)] = t
    by_body: dict[tuple[int, int], list] = {}
    for (g1, g2), t in derived.items():
        if (g1, g2) not in mixed and (g1, g2) not in explicit and supported(*t):
            b = tuple(sorted((geoms.bodies[g1], geoms.bodies[g2])))
            by_body.setdefault(b, []).append((g1, g2))
    excludes, partial = [], []
    for b, missing in by_body.items():
        kept = [p for p in mixed if p in derived
                and tuple(sorted((geoms.bodies[p[0]], geoms.bodies[p[1]]))) == b]
        (partial if kept else excludes).append((b, missing))
    if partial:
        names = [f"{geoms.names[g1]!r}-{geoms.names[g2]!r}" for _, ms in partial
                 for g1, g2 in ms]
        raise ModelError(
            f"to_mjcf: the world leaves out the geom pairs {', '.join(names[:8])}"
            + (", ..." if len(names) > 8 else "") + " that MuJoCo derives from the bodies and "
            "bitmasks, but keeps other pairs of the same bodies; MJCF can exclude only whole "
            "body pairs (set the geoms' contype/conaffinity instead)")
    extra = sorted(k for p, k in mixed.items() if p not in derived)
    rows = sorted(explicit.values()) + extra
    if not rows and not excludes:
        return
    contact = ET.SubElement(root, "contact")
    body_name = lambda b: "world" if b < 0 else model.body_names[b]
    for (b1, b2), _ in sorted(excludes):
        ET.SubElement(contact, "exclude", body1=body_name(b1), body2=body_name(b2))
    if rows:
        condim, fr, ref, reff, imp, mar, gp = (
            x if isinstance(x, list) else arr(x) for x in contact_params(world, rows, np.float64))
        for i, k in enumerate(rows):
            ET.SubElement(contact, "pair", geom1=geoms.names[pp.geom1[k]],
                          geom2=geoms.names[pp.geom2[k]], condim=str(condim[i]),
                          friction=_vec(fr[i]), solref=_vec(ref[i]),
                          solreffriction=_vec(reff[i]), solimp=_vec(imp[i]),
                          margin=_num(mar[i]), gap=_num(gp[i]))


# --------------------------------------------------------------------------------------------
# MjModel -> Model


def load_mjcf(path, dtype=None) -> Model:
    """Load an MJCF (or URDF) file with MuJoCo and convert it with ``from_mujoco``.

    Raises:
        ModelError: the file is missing or MuJoCo cannot compile it (names the path), or the
            model holds something jaxdyn cannot represent.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ModelError(f"MJCF file not found: {path}")
    import mujoco

    try:
        mj_model = mujoco.MjModel.from_xml_path(path)
    except Exception as e:  # MuJoCo raises ValueError with its compiler message
        raise ModelError(f"MuJoCo could not load {path}: {e}") from e
    return from_mujoco(mj_model, dtype=dtype, source=path)


def joint_name(mj_model, j: int) -> str:
    """The name of MuJoCo joint ``j`` in jaxdyn: its own, or ``f"{body}_joint{k}"`` for the
    ``k``-th unnamed joint of its body."""
    import mujoco

    m = mj_model
    b = int(m.jnt_bodyid[j])
    body = _name(m, mujoco.mjtObj.mjOBJ_BODY, b, f"body{b}")
    return _name(m, mujoco.mjtObj.mjOBJ_JOINT, j, f"{body}_joint{j - int(m.body_jntadr[b])}")


def _name(mj_model, objtype, i: int, default: str) -> str:
    import mujoco

    n = mujoco.mj_id2name(mj_model, objtype, i)
    return n if n else default


def from_mujoco(mj_model, dtype=None, *, source: str | None = None) -> Model:
    """A ``Model`` of a compiled ``mujoco.MjModel`` (see the module notes for the mapping).

    Args:
        mj_model: the compiled MuJoCo model.
        dtype: float dtype of the result (default as ``ModelBuilder.build``).
        source: a name for error messages (default: the MuJoCo model's name).
    Returns:
        The ``Model``; its joint names are MuJoCo's, and ``q`` means MuJoCo's ``qpos``.
    Raises:
        ModelError: naming the body or joint that cannot be represented.
    """
    return _from_mujoco(mj_model, dtype, source)


def _from_mujoco(mj_model, dtype, source, scene: bool = False) -> Model:
    """``from_mujoco``; ``scene``: for ``load_scene`` (``_check_unsupported``)."""
    source = source or "an MjModel"
    _check_unsupported(mj_model, f" in {source}", scene)
    tree = _MujocoTree(mj_model, source)
    for b in range(1, mj_model.nbody):
        tree.add_body(b)
    tree.add_sites()
    return tree.build(dtype)


class _MujocoTree:
    """``from_mujoco``'s work: MuJoCo's bodies, joints and sites into a ``ModelBuilder``.

    Per MuJoCo body ``b`` it keeps the builder body whose frame G the MuJoCo body frame F is
    rigidly attached to (``attach[b]``) and the residual transform X_G_F (``residual[b]``);
    per joint, its (armature, damping) in jaxdyn's dof order.
    """

    def __init__(self, m, source: str):
        import mujoco

        self.m, self.where, self.obj = m, f" in {source}", mujoco.mjtObj
        gravity = np.array(m.opt.gravity, dtype=float)
        if m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_GRAVITY):
            gravity = np.zeros(3)
        self.builder = ModelBuilder(gravity=gravity, source=source)
        self.attach: list[str | None] = [None] * m.nbody
        self.residual = [_IDENTITY] * m.nbody
        self.dof_values: list[tuple[np.ndarray, np.ndarray]] = []  # (armature, damping)
        self.body_names = [_name(m, self.obj.mjOBJ_BODY, b, f"body{b}")
                           for b in range(m.nbody)]

    def add_body(self, b: int) -> None:
        """MuJoCo body ``b`` (its parent added before): folded into its parent when it has
        no joint, else a chain of jaxdyn bodies, one per joint, the last one named ``b``'s
        name and carrying its inertia."""
        m, bname = self.m, self.body_names[b]
        parent = int(m.body_parentid[b])
        X_pb = (quat_to_rotation(m.body_quat[b]), np.array(m.body_pos[b], float))
        X_base = _compose(self.residual[parent], X_pb)  # F_0 (before joints) in parent's G
        com_F = np.array(m.body_ipos[b], float)
        Ri = quat_to_rotation(m.body_iquat[b])
        inertial = dict(mass=float(m.body_mass[b]), com=com_F,
                        inertia=Ri @ np.diag(np.array(m.body_inertia[b], float)) @ Ri.T)
        parent_name = self.attach[parent]
        jnum = int(m.body_jntnum[b])

        if jnum == 0:
            self.builder.add_body(bname, parent=parent_name, joint="fixed",
                                  joint_name=f"{bname}_weld", xyz=X_base[1],
                                  rotation=X_base[0], **inertial)
            self.attach[b], self.residual[b] = bname, _IDENTITY
            return

        C = X_base  # the first joint starts from F_0, the next ones from their residual
        rotated_after_ball = None
        for k in range(jnum):
            parent_name, C, rotated_after_ball = self._add_joint(
                b, k, parent_name, C, rotated_after_ball, inertial)
        self.attach[b], self.residual[b] = bname, C
        if not _is_identity(C):
            self.builder.add_frame(f"{bname}:body", bname, xyz=C[1], rotation=C[0])

    def _add_joint(self, b: int, k: int, parent_name, X_start, rotated_after_ball,
                   inertial: dict):
        """Joint ``k`` of body ``b`` as a builder body hanging from ``parent_name``, placed
        from ``X_start``: returns (its name, its residual C, the name of a ball joint met in
        this body so far)."""
        m, bname = self.m, self.body_names[b]
        j = int(m.body_jntadr[b]) + k
        jtype = int(m.jnt_type[j])
        jname = joint_name(m, j)
        who = f"joint {jname!r} of body {bname!r}{self.where}"
        axis = np.array(m.jnt_axis[j], float)
        if rotated_after_ball is not None and jtype in (_MJ_HINGE, _MJ_BALL):
            raise ModelError(
                f"{who}: it follows ball joint {rotated_after_ball!r} in the same body; "
                "MuJoCo then expresses the ball's angular velocity in the final body "
                "frame, which a jaxdyn ball joint cannot represent (put the ball joint "
                "last, or in its own body)")
        jt, P, C_next, nv = _joint_frames(m, b, j, who)
        if jt == FREE:
            X_start = _IDENTITY  # MuJoCo ignores the body pose: qpos is the world pose
        elif jt == BALL:
            rotated_after_ball = jname
        placement = _compose(X_start, P)
        lower, upper = -np.inf, np.inf
        if jt in (REVOLUTE, PRISMATIC) and m.jnt_limited[j]:
            lower, upper = (float(v) for v in m.jnt_range[j])
        self.dof_values.append(_dof_values(m, j, nv, jt, who))
        last = k == int(m.body_jntnum[b]) - 1
        name_k = bname if last else f"{bname}/{jname}"
        body_inertial = {}
        if last:  # C_next is a pure translation
            body_inertial = dict(inertial, com=inertial["com"] + C_next[1])
        self.builder.add_body(name_k, parent=parent_name, joint=jt, joint_name=jname,
                              axis=axis if jt in (REVOLUTE, PRISMATIC) else (0.0, 0.0, 1.0),
                              xyz=placement[1], rotation=placement[0], lower=lower,
                              upper=upper, **body_inertial)
        return name_k, C_next, rotated_after_ball

    def add_sites(self) -> None:
        """Every MuJoCo site as a named frame of the builder body its body is attached to."""
        m = self.m
        for s in range(m.nsite):
            sb = int(m.site_bodyid[s])
            X = _compose(self.residual[sb], (quat_to_rotation(m.site_quat[s]),
                                             np.array(m.site_pos[s], float)))
            self.builder.add_frame(_name(m, self.obj.mjOBJ_SITE, s, f"site{s}"),
                                   self.attach[sb], xyz=X[1], rotation=X[0])

    def build(self, dtype) -> Model:
        """The built ``Model`` with MuJoCo's per-dof armature and damping."""
        model = self.builder.build(dtype)
        # Per-dof armature and damping, in jaxdyn's dof order (the builder keeps joint order).
        assert len(self.dof_values) == model.nbodies
        arm = np.concatenate([d[0] for d in self.dof_values])
        damp = np.concatenate([d[1] for d in self.dof_values])
        if arm.min() < 0 or damp.min() < 0:
            raise ModelError(f"negative armature or damping{self.where}")
        import jax.numpy as jnp

        return model.replace(armature=jnp.asarray(arm, dtype=model.dtype),
                             damping=jnp.asarray(damp, dtype=model.dtype))


def _joint_frames(m, b: int, j: int, who: str):
    """(jaxdyn joint type, placement P of the joint frame in the frame before it, residual
    C_next from the joint frame to what follows, nv) of MuJoCo joint ``j`` of body ``b``:
    anchors (``jnt_pos``) and hinge/slide ``ref`` (``qpos0``) fold into P and C_next."""
    jtype = int(m.jnt_type[j])
    axis = np.array(m.jnt_axis[j], float)
    anchor = np.array(m.jnt_pos[j], float)
    q0 = float(m.qpos0[int(m.jnt_qposadr[j])])
    if jtype == _MJ_FREE:
        if int(m.body_jntnum[b]) != 1:
            raise ModelError(f"{who}: a free joint must be the only joint of its body")
        if int(m.body_parentid[b]) != 0:
            raise ModelError(f"{who}: a free joint must be on a top-level body")
        return FREE, _IDENTITY, _IDENTITY, 6
    if jtype == _MJ_BALL:
        return BALL, (np.eye(3), anchor), (np.eye(3), -anchor), 3
    if jtype == _MJ_HINGE:
        return REVOLUTE, (_axis_angle(axis, -q0), anchor), (np.eye(3), -anchor), 1
    if jtype == _MJ_SLIDE:
        return PRISMATIC, (np.eye(3), -q0 * axis / np.linalg.norm(axis)), _IDENTITY, 1
    raise ModelError(f"{who}: unknown MuJoCo joint type {jtype}")  # pragma: no cover


def _dof_values(m, j: int, nv: int, jt: str, who: str):
    """(armature, damping) of MuJoCo joint ``j``'s ``nv`` dofs, in jaxdyn's dof order."""
    dadr = int(m.jnt_dofadr[j])
    arm = np.array(m.dof_armature[dadr:dadr + nv], float)
    damp = np.array(m.dof_damping[dadr:dadr + nv], float)
    if jt == FREE:
        if np.ptp(arm[:3]) > 0 or np.ptp(damp[:3]) > 0:
            raise ModelError(
                f"{who}: the free joint's translational dofs have different armature "
                f"{arm[:3].tolist()} or damping {damp[:3].tolist()}; MuJoCo applies "
                "them along world axes, jaxdyn along body axes, so they must be equal")
        # MuJoCo's free dofs are [linear (world); angular (body)], jaxdyn's
        # [angular; linear] (both body): uniform linear values carry over.
        arm, damp = np.concatenate([arm[3:], arm[:3]]), np.concatenate([damp[3:], damp[:3]])
    return arm, damp


def _check_unsupported(m, where: str, scene: bool = False) -> None:
    """Errors for what changes the tree's dynamics and cannot be represented; warnings for
    what is dropped (``scene``: for ``jaxdyn.load_scene``, which keeps or names the world's
    parts itself: equalities, tendons, springs, friction loss, geoms, limits)."""
    import mujoco

    def jname(j):
        return _name(m, mujoco.mjtObj.mjOBJ_JOINT, j, f"joint{j}")

    if getattr(m, "nflex", 0):
        raise ModelError(f"flexes (deformable bodies) are not supported{where}")
    if m.ntendon and np.any(np.asarray(getattr(m, "tendon_armature", np.zeros(0))) != 0):
        t = int(np.flatnonzero(np.asarray(m.tendon_armature))[0])
        tname = _name(m, mujoco.mjtObj.mjOBJ_TENDON, t, f"tendon{t}")
        raise ModelError(f"tendon {tname!r} has armature, which adds to the mass matrix; "
                         f"tendons are not supported{where}")
    dropped = []
    if m.neq and not scene:
        dropped.append(f"{m.neq} equality constraint(s) (connect and weld ones: "
                       "jaxdyn.contacts.mujoco_equalities)")
    if m.ntendon and not scene:
        dropped.append(f"{m.ntendon} tendon(s)")
    stiff = np.flatnonzero(np.asarray(m.jnt_stiffness))
    if stiff.size and not scene:
        dropped.append("joint springs (stiffness) on " + ", ".join(map(repr, map(jname, stiff))))
    fl = np.flatnonzero(np.asarray(m.dof_frictionloss))
    if fl.size and not scene:
        joints = sorted({jname(int(m.dof_jntid[d])) for d in fl})
        dropped.append("friction loss on " + ", ".join(map(repr, joints)))
    if np.any(np.asarray(m.body_gravcomp) != 0):
        dropped.append("gravity compensation")
    if m.opt.density > 0 or m.opt.viscosity > 0:
        # MuJoCo then applies fluid forces to every body: the ellipsoid model on geoms with a
        # fluid shape, the inertia-box model on the others.
        shaped = [_name(m, mujoco.mjtObj.mjOBJ_GEOM, g, f"geom{g}") for g in range(m.ngeom)
                  if m.geom_fluid[g, 0] > 0]
        dropped.append(f"fluid forces (opt.density={m.opt.density:g}, "
                       f"opt.viscosity={m.opt.viscosity:g}"
                       + (f", fluid shapes on {', '.join(map(repr, shaped))}" if shaped else "")
                       + ")")
    mocap = [b for b in range(m.nbody) if m.body_mocapid[b] >= 0]
    if mocap:
        dropped.append("mocap bodies (kept fixed at their model pose): " + ", ".join(
            repr(_name(m, mujoco.mjtObj.mjOBJ_BODY, b, f"body{b}")) for b in mocap))
    if dropped:
        warnings.warn(f"from_mujoco{where}: not rigid-body tree dynamics, dropped: "
                      + "; ".join(dropped), UserWarning, stacklevel=3)
    world = [] if scene else _world_parts(m)
    if world:
        warnings.warn(f"from_mujoco{where}: the Model is the rigid-body tree; not in it: "
                      + "; ".join(world) + " (jaxdyn.load_scene keeps them)", UserWarning,
                      stacklevel=3)


def _world_parts(m) -> list[str]:
    """What of a MuJoCo model is world, not tree: collision geoms, joint-limit constraints,
    contact and solver options (``jaxdyn.load_scene`` reads them into a ``World``)."""
    import mujoco

    parts = []
    colliding = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    if colliding:
        names = [_name(m, mujoco.mjtObj.mjOBJ_GEOM, g, f"geom{g}") for g in colliding]
        parts.append(f"{len(colliding)} collision geom(s) ({', '.join(map(repr, names[:6]))}"
                     + (", ..." if len(names) > 6 else "") + ")")
    limited = [_name(m, mujoco.mjtObj.mjOBJ_JOINT, j, f"joint{j}") for j in range(m.njnt)
               if m.jnt_limited[j]]
    if limited:
        parts.append(f"the limit constraints of {len(limited)} joint(s) (their ranges are the "
                     "Model's q_lower/q_upper)")
    return parts


__all__ = ["MIN_INERTIA", "from_mujoco", "load_mjcf", "to_mjcf"]
