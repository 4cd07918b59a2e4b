"""MuJoCo's ``mj_collision``: every candidate geom pair of a ``World`` tested at a
configuration, into a fixed-size ``Contact`` buffer.

The candidate pairs are static (``World.pairs``: MuJoCo's filters, bitmasks, parent and
exclude rules applied once when the world is built), so the buffer's size is known before the
state: each pair owns ``mj_maxContact`` slots, and a slot is ``active`` where the pair
function found a contact closer than the pair's margin (MuJoCo keeps contacts up to
``margin + gap`` but excludes those beyond ``margin`` from the constraints; they have no rows
here either). Pairs are grouped by geom-type pair and each pair function runs once,
``vmap``-ed over its group, as MJX's collision driver does. Contact parameters are MuJoCo's
``mj_contactParam`` (priority, then max condim and solref/solimp/friction mixed by the
world's ``solmix``/``fricmix`` options) or an explicit pair's own; friction is unpacked to 5
coefficients ``(slide, slide, spin, roll, roll)`` and clamped to ``mjMINMU``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .. import spatial
from . import box, convex, gjk, primitives
from .geoms import GEOM_TYPES
from .primitives import Shape

#: MuJoCo's ``mjMINMU``: the smallest friction coefficient.
MINMU = 1e-5

#: (lower type, higher type) -> (pair function, slots per pair: MuJoCo's mj_maxContact).
PAIR_FUNCTIONS = {
    ("plane", "sphere"): (primitives.plane_sphere, 1),
    ("plane", "capsule"): (primitives.plane_capsule, 2),
    ("plane", "cylinder"): (primitives.plane_cylinder, 4),
    ("plane", "ellipsoid"): (primitives.plane_ellipsoid, 1),
    ("plane", "box"): (primitives.plane_box, 4),
    ("plane", "mesh"): (convex.plane_mesh, 3),
    ("sphere", "sphere"): (primitives.sphere_sphere, 1),
    ("sphere", "capsule"): (primitives.sphere_capsule, 1),
    ("sphere", "cylinder"): (primitives.sphere_cylinder, 1),
    ("sphere", "box"): (primitives.sphere_box, 1),
    ("capsule", "capsule"): (primitives.capsule_capsule, 2),
    ("capsule", "box"): (box.capsule_box, 4),
    ("box", "box"): (box.box_box, 8),
    # MuJoCo's convex collider (GJK, EPA, multiCCD face clipping)
    ("sphere", "ellipsoid"): (gjk.sphere_ellipsoid, 1),
    ("sphere", "mesh"): (gjk.sphere_mesh, 1),
    ("capsule", "ellipsoid"): (gjk.capsule_ellipsoid, 1),
    ("capsule", "cylinder"): (gjk.capsule_cylinder, 2),
    ("capsule", "mesh"): (gjk.capsule_mesh, 2),
    ("ellipsoid", "ellipsoid"): (gjk.ellipsoid_ellipsoid, 1),
    ("ellipsoid", "cylinder"): (gjk.ellipsoid_cylinder, 1),
    ("ellipsoid", "box"): (gjk.ellipsoid_box, 1),
    ("ellipsoid", "mesh"): (gjk.ellipsoid_mesh, 1),
    ("cylinder", "cylinder"): (gjk.cylinder_cylinder, 4),
    ("cylinder", "box"): (gjk.cylinder_box, 4),
    ("cylinder", "mesh"): (gjk.cylinder_mesh, 4),
    ("box", "mesh"): (gjk.box_mesh, 4),
    ("mesh", "mesh"): (gjk.mesh_mesh, 4),
}


def _static(**kw):
    return field(metadata={"static": True}, **kw)


def pair_kind(t1: str, t2: str) -> tuple[str, str]:
    """The (lower, higher) type pair in MuJoCo's order."""
    return (t1, t2) if GEOM_TYPES.index(t1) <= GEOM_TYPES.index(t2) else (t2, t1)


def supported(t1: str, t2: str) -> bool:
    """Whether jaxdyn has a pair function for geoms of types ``t1`` and ``t2``."""
    return pair_kind(t1, t2) in PAIR_FUNCTIONS


@dataclass(frozen=True)
class Contact:
    """``ncon`` contact slots (MuJoCo's ``mjContact`` array, fixed size).

    Static: ``dim`` (ncon,) each slot's condim.
    Arrays: ``geom1``, ``geom2`` (ncon,) int the geoms of each slot (a slot keeps its pair
    unless ``Options.max_contacts`` compacts the buffer), ``dist`` (ncon,) signed distance
    (negative: penetration), ``pos`` (ncon, 3) the
    point midway between the surfaces, ``frame`` (ncon, 3, 3) rows (normal from geom1 to
    geom2, tangent, tangent), ``includemargin`` (ncon,), ``friction`` (ncon, 5), ``solref``
    (ncon, 2), ``solreffriction`` (ncon, 2), ``solimp`` (ncon, 5), and ``active`` (ncon,)
    bool: the slot holds a contact that gets constraint rows."""

    dim: tuple[int, ...] = _static()
    geom1: jax.Array = None
    geom2: jax.Array = None
    dist: jax.Array = None
    pos: jax.Array = None
    frame: jax.Array = None
    includemargin: jax.Array = None
    friction: jax.Array = None
    solref: jax.Array = None
    solreffriction: jax.Array = None
    solimp: jax.Array = None
    active: jax.Array = None

    @property
    def count(self) -> int:
        return len(self.dim)


jax.tree_util.register_dataclass(
    Contact,
    data_fields=["geom1", "geom2", "dist", "pos", "frame", "includemargin", "friction",
                 "solref", "solreffriction", "solimp", "active"],
    meta_fields=["dim"])


def geom_poses(geoms, body_rotations, body_positions):
    """World poses of every geom, ``(pos (ngeom, 3), mat (ngeom, 3, 3))``, from the bodies'
    world poses (R (nbodies, 3, 3), p (nbodies, 3))."""
    dtype = body_rotations.dtype
    nb = body_rotations.shape[0]
    R = jnp.concatenate([body_rotations, jnp.eye(3, dtype=dtype)[None]])
    p = jnp.concatenate([body_positions, jnp.zeros((1, 3), dtype)])
    idx = np.array([b if b >= 0 else nb for b in geoms.bodies], np.int32)
    rot, pos = jnp.asarray(geoms.rot, dtype), jnp.asarray(geoms.pos, dtype)
    return (spatial.matvec(R[idx], pos) + p[idx], spatial.matmul(R[idx], rot))


def _groups(world):
    """Static: (pair kind, pair indices) per kind, in ``PAIR_FUNCTIONS`` order."""
    types = world.geoms.types
    by_kind = {}
    for k, (g1, g2) in enumerate(zip(world.pairs.geom1, world.pairs.geom2)):
        kind = (types[g1], types[g2])
        if kind not in PAIR_FUNCTIONS:
            raise ValueError(
                f"no collision function for geoms {world.geoms.names[g1]!r} ({types[g1]}) and "
                f"{world.geoms.names[g2]!r} ({types[g2]}); supported pairs: "
                f"{', '.join('-'.join(p) for p in PAIR_FUNCTIONS)}")
        by_kind.setdefault(kind, []).append(k)
    return [(kind, by_kind[kind]) for kind in PAIR_FUNCTIONS if kind in by_kind]


def _shapes(geoms, pos, mat, idx, dtype):
    """``Shape`` of the geoms ``idx`` (a static index array), with their meshes' vertices."""
    size = jnp.asarray(geoms.size, dtype)[idx]
    meshes = [geoms.meshes_of[g] for g in idx]
    if min(meshes) < 0:
        return Shape(pos[idx], mat[idx], size)
    return gjk.mesh_shapes(geoms.meshes, np.asarray(meshes, np.int32), pos[idx], mat[idx], size,
                           dtype)


def _safe(ok, x):
    return jnp.where(ok, x, 1.0)


def mix_solref(ref1, ref2, solmix: str):
    """The solref (P, 2) of equal-priority geoms (MuJoCo 4's ``mj_contactParam``):
    ``"average"``: the mean of standard ones, the minimum of direct ones; ``"series"``: the
    viscoelastic series of the two (springs and dampers in series, the softer dominating),
    where both are valid and not both rigid."""
    standard = (ref1[:, :1] > 0) & (ref2[:, :1] > 0)
    legacy = jnp.where(standard, 0.5 * (ref1 + ref2), jnp.minimum(ref1, ref2))
    if solmix != "series":
        return legacy
    r10, r11, r20, r21 = ref1[:, 0], ref1[:, 1], ref2[:, 0], ref2[:, 1]
    std1, std2 = (r10 > 0) & (r11 > 0), (r20 > 0) & (r21 > 0)
    dir1, dir2 = (r10 <= 0) & (r11 <= 0), (r20 <= 0) & (r21 <= 0)
    valid = (std1 | dir1) & (std2 | dir2)
    k1_zero, k2_zero = dir1 & (r10 == 0), dir2 & (r20 == 0)
    b1, b2 = jnp.maximum(-r11, 0.0), jnp.maximum(-r21, 0.0)
    both_b = (b1 > 0) & (b2 > 0)
    b_harm = jnp.where(both_b, 2.0 * b1 * b2 / _safe(both_b, b1 + b2), 0.0)
    b_damper = jnp.where(k1_zero & k2_zero, b_harm, jnp.where(k1_zero, b1, b2))
    damper = jnp.stack([jnp.zeros_like(r10), -b_damper], axis=-1)
    s1 = jnp.where(std1, r10 * r11, 1.0 / jnp.sqrt(_safe(dir1 & (r10 < 0), -r10)))
    s2 = jnp.where(std2, r20 * r21, 1.0 / jnp.sqrt(_safe(dir2 & (r20 < 0), -r20)))
    z1 = jnp.where(std1, r11, 0.5 * (-r11) * s1)
    z2 = jnp.where(std2, r21, 0.5 * (-r21) * s2)
    smax = jnp.maximum(s1, s2)
    has = smax > 0
    c1, c2 = (s1 / _safe(has, smax)) ** 2, (s2 / _safe(has, smax)) ** 2
    csum = _safe(has, c1 + c2)
    zeta = (c1 * z1 + c2 * z2) / csum
    sm = _safe(has, smax) * jnp.sqrt(0.5 * csum)
    both_std = std1 & std2
    out_std = jnp.stack([sm / _safe(both_std & (zeta > 0), zeta), zeta], axis=-1)
    inv = 1.0 / _safe(sm > 0, sm)
    out_dir = jnp.stack([-(inv * inv), -jnp.maximum(2.0 * inv * zeta, 0.0)], axis=-1)
    spring = jnp.where(both_std[:, None], out_std, out_dir)
    series = jnp.where((k1_zero | k2_zero)[:, None], damper, spring)
    return jnp.where((valid & (k1_zero | k2_zero | has))[:, None], series, legacy)


def mix_solimp(imp1, imp2, solmix: str):
    """The solimp (P, 5) of equal-priority geoms: the mean; ``"series"`` takes the harmonic
    mean of ``dmin`` and ``dmax``."""
    avg = 0.5 * (imp1 + imp2)
    if solmix != "series":
        return avg
    d1, d2 = imp1[:, :2], imp2[:, :2]
    both = (d1 > 0) & (d2 > 0)
    harm = jnp.where(both, 2.0 * d1 * d2 / _safe(both, d1 + d2), 0.0)
    return jnp.concatenate([harm, avg[:, 2:]], axis=-1)


def mix_friction(f1, f2, fricmix: str):
    """The friction (P, 3) of equal-priority geoms: element-wise max, geometric mean or min."""
    if fricmix == "geometric":
        prod = jnp.maximum(f1, 0.0) * jnp.maximum(f2, 0.0)
        return jnp.where(prod > 0, jnp.sqrt(_safe(prod > 0, prod)), 0.0)
    return jnp.minimum(f1, f2) if fricmix == "min" else jnp.maximum(f1, f2)


def contact_params(world, pairs: list[int], dtype):
    """Per pair of ``pairs``: (condim list, friction (P, 5), solref (P, 2), solreffriction
    (P, 2), solimp (P, 5), margin (P,), gap (P,)): an explicit pair's own, else from its geoms
    (``mj_contactParam``: the higher priority geom's, or for equal priorities the larger
    condim and the parameters mixed by ``Options.solmix`` and ``fricmix``; margins and gaps
    add)."""
    geoms, pp, opts = world.geoms, world.pairs, world.options
    g1 = np.array([pp.geom1[k] for k in pairs])
    g2 = np.array([pp.geom2[k] for k in pairs])
    arr = lambda x: jnp.asarray(x, dtype)
    prio1 = np.array([geoms.priority[g] for g in g1])
    prio2 = np.array([geoms.priority[g] for g in g2])
    cd1 = np.array([geoms.condim[g] for g in g1])
    cd2 = np.array([geoms.condim[g] for g in g2])
    condim = np.where(prio1 > prio2, cd1, np.where(prio1 < prio2, cd2, np.maximum(cd1, cd2)))
    first = jnp.asarray(prio1 > prio2)[:, None]
    second = jnp.asarray(prio1 < prio2)[:, None]
    ref1, ref2 = arr(geoms.solref)[g1], arr(geoms.solref)[g2]
    imp1, imp2 = arr(geoms.solimp)[g1], arr(geoms.solimp)[g2]
    fr1, fr2 = arr(geoms.friction)[g1], arr(geoms.friction)[g2]
    pick = lambda a, b, mixed: jnp.where(first, a, jnp.where(second, b, mixed))
    solref = pick(ref1, ref2, mix_solref(ref1, ref2, opts.solmix))
    solimp = pick(imp1, imp2, mix_solimp(imp1, imp2, opts.solmix))
    fri = pick(fr1, fr2, mix_friction(fr1, fr2, opts.fricmix))
    friction = jnp.stack([fri[:, 0], fri[:, 0], fri[:, 1], fri[:, 2], fri[:, 2]], axis=1)
    margin = arr(geoms.margin)[g1] + arr(geoms.margin)[g2]
    gap = arr(geoms.gap)[g1] + arr(geoms.gap)[g2]
    solreffriction = jnp.zeros((len(pairs), 2), dtype)

    rows = np.array([pp.explicit[k] for k in pairs])
    own = rows >= 0
    if own.any():
        r = np.where(own, rows, 0)
        condim = np.where(own, np.array([pp.condim[i] if i >= 0 else 0 for i in rows]), condim)
        o = jnp.asarray(own)
        o2 = o[:, None]
        friction = jnp.where(o2, arr(pp.friction)[r], friction)
        solref = jnp.where(o2, arr(pp.solref)[r], solref)
        solreffriction = jnp.where(o2, arr(pp.solreffriction)[r], solreffriction)
        solimp = jnp.where(o2, arr(pp.solimp)[r], solimp)
        margin = jnp.where(o, arr(pp.margin)[r], margin)
        gap = jnp.where(o, arr(pp.gap)[r], gap)
    return ([int(c) for c in condim], jnp.maximum(friction, MINMU), solref, solreffriction,
            solimp, margin, gap)


def slot_layout(world):
    """Static: (geom1, geom2, dim) per contact slot of the full buffer, in its order."""
    geom1, geom2, dim = [], [], []
    for kind, pairs in _groups(world):
        n = PAIR_FUNCTIONS[kind][1]
        condim = contact_params(world, pairs, np.float64)[0] if pairs else []
        for k, c in zip(pairs, condim):
            geom1 += [world.pairs.geom1[k]] * n
            geom2 += [world.pairs.geom2[k]] * n
            dim += [c] * n
    return tuple(geom1), tuple(geom2), tuple(dim)


def collide(world, body_rotations, body_positions) -> Contact:
    """MuJoCo's ``mj_collision`` at the bodies' world poses (R (nbodies, 3, 3), p (nbodies,
    3), e.g. ``jaxdyn.forward_kinematics``): the ``Contact`` buffer of every candidate pair,
    compacted to ``world.options.max_contacts`` per condim when set (``compact_contacts``).

    Contacts are compared one by one with MuJoCo's by geom pair and position (MuJoCo orders
    them by its broadphase; here they are in pair-kind order)."""
    dtype = body_rotations.dtype
    geoms = world.geoms
    pos, mat = geom_poses(geoms, body_rotations, body_positions)
    parts, dims = [], []
    for kind, pairs in _groups(world):
        fn, n = PAIR_FUNCTIONS[kind]
        i1 = np.array([world.pairs.geom1[k] for k in pairs])
        i2 = np.array([world.pairs.geom2[k] for k in pairs])
        condim, friction, solref, solreffriction, solimp, margin, gap = contact_params(
            world, pairs, dtype)
        f = jax.vmap(fn)(_shapes(geoms, pos, mat, i1, dtype), _shapes(geoms, pos, mat, i2, dtype),
                         margin + gap)
        frame = jax.vmap(jax.vmap(primitives.make_frame))(f.normal, f.tangent)
        per_slot = lambda x, n=n: jnp.repeat(x, n, axis=0)
        parts.append(dict(
            geom1=jnp.asarray(np.repeat(i1, n), jnp.int32),
            geom2=jnp.asarray(np.repeat(i2, n), jnp.int32),
            dist=f.dist.reshape(-1), pos=f.pos.reshape(-1, 3), frame=frame.reshape(-1, 3, 3),
            includemargin=per_slot(margin), friction=per_slot(friction),
            solref=per_slot(solref), solreffriction=per_slot(solreffriction),
            solimp=per_slot(solimp),
            active=(f.valid & (f.dist < margin[:, None])).reshape(-1)))
        dims += np.repeat(condim, n).tolist()
    if not parts:
        z = jnp.zeros((0,), dtype)
        zi = jnp.zeros((0,), jnp.int32)
        return Contact((), zi, zi, z, z.reshape(0, 3), z.reshape(0, 3, 3), z, z.reshape(0, 5),
                       z.reshape(0, 2), z.reshape(0, 2), z.reshape(0, 5), z.astype(bool))
    cat = {k: jnp.concatenate([p[k] for p in parts]) for k in parts[0]}
    contact = Contact(tuple(dims), **cat)
    cap = world.options.max_contacts
    return contact if cap is None else compact_contacts(contact, cap)


def compact_contacts(contact: Contact, capacity: int) -> Contact:
    """The buffer with at most ``capacity`` slots per condim: the deepest active contacts of
    each condim (``lax.top_k`` of ``-dist``), then inactive slots. Exact while no condim has
    more active contacts than ``capacity``; beyond that, the shallowest are dropped (MJX's
    ``max_contact_points`` does the same)."""
    dims = np.asarray(contact.dim)
    keep, out_dims = [], []
    for d in sorted(set(contact.dim)):
        slots = np.flatnonzero(dims == d)
        if len(slots) <= capacity:
            keep.append(jnp.asarray(slots))
            out_dims += [d] * len(slots)
            continue
        score = jnp.where(contact.active[slots], -contact.dist[slots], -jnp.inf)
        _, best = jax.lax.top_k(score, capacity)
        keep.append(jnp.asarray(slots)[best])
        out_dims += [d] * capacity
    idx = jnp.concatenate(keep)
    arrays = {k: getattr(contact, k)[idx] for k in ("geom1", "geom2", "dist", "pos", "frame",
                                                     "includemargin", "friction", "solref",
                                                     "solreffriction", "solimp", "active")}
    return Contact(tuple(out_dims), **arrays)
