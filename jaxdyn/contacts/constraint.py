"""MuJoCo's soft constraints as fixed-size rows: ``make_constraint`` is ``mj_makeConstraint``
(rows, Jacobian, ``mj_diagApprox``, ``mj_makeImpedance``) and ``mj_referenceConstraint``
(velocities and reference accelerations) for a ``World``'s joint limits, dof friction loss
and the contacts collision found.

Rows are in MuJoCo's order: friction loss, limits, contacts (equalities, first in MuJoCo, are
not rows yet). Their number is static: two per limited 1-dof joint (lower, upper), one per
limited ball joint, one per friction-loss dof, and per contact slot 1 (condim 1), ``2 (condim
- 1)`` (pyramidal cone) or ``condim`` (elliptic); a row is ``active`` where MuJoCo would create
it (a limit within its margin, a contact slot that holds a contact), and an inactive row has
zero Jacobian, ``D`` and force, so shapes never depend on the state.

Coordinates: rows act on MuJoCo's velocity coordinates ``u = jaxdyn.joints.world_velocity(q,
qd)`` (a free joint's linear velocity in the world frame), in jaxdyn's dof order: the row
Jacobian ``J`` maps ``u`` to the rows' velocities, exactly as MuJoCo's ``efc_J`` maps
``qvel``, and the reference accelerations ``aref`` are MuJoCo's ``efc_aref``.

Impedance (``mj_makeImpedance``): ``solimp = (dmin, dmax, width, midpoint, power)`` gives the
impedance ``imp`` of a row's violation ``pos - margin``; ``R = (1 - imp) / imp * A_ii``, with
``A_ii`` MuJoCo's approximation of the inverse inertia seen by the row (``mj_diagApprox``:
the bodies' and dofs' ``invweight0``); ``solref = (timeconst, dampratio)`` (or negative: direct
stiffness and damping) gives ``K`` and ``B``, and ``aref = -B vel - K imp (pos - margin)``.
Frictional contacts then take ``R_1 = R_0 / impratio`` and MuJoCo's regularised friction
``mu = friction_0 sqrt(R_1 / R_0)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .. import spatial, tree
from ..joint_types import BALL, joint_type
from ..joints import free_joints
from ..kinematics import dof_axes

# MuJoCo's mjtConstraint numbers, so rows compare directly with ``efc_type``.
EQUALITY, FRICTION_DOF, LIMIT_JOINT = 0, 1, 3
CONTACT_FRICTIONLESS, CONTACT_PYRAMIDAL, CONTACT_ELLIPTIC = 5, 6, 7

MINVAL = 1e-15
MINIMP, MAXIMP = 0.0001, 0.9999


def _static(**kw):
    return field(metadata={"static": True}, **kw)


@dataclass(frozen=True)
class Constraints:
    """``nefc`` constraint rows (MuJoCo's ``efc_*`` arrays, fixed size; module notes).

    Static: ``type`` (nefc,) MuJoCo's ``mjtConstraint`` numbers, ``id`` (nefc,) the dof,
    body (joint) or contact slot of each row, ``cones``: per condim ``d`` of elliptic contacts,
    ``(d, first rows, contact slots)``.
    Arrays: ``J`` (nefc, nv) in MuJoCo's velocity coordinates, ``pos``, ``margin``,
    ``frictionloss``, ``vel``, ``aref``, ``R``, ``D`` (nefc,), ``active`` (nefc,) bool;
    ``mu`` (ncon,) the regularised friction and ``friction`` (ncon, 5) of each contact slot
    (used by elliptic cones).
    """

    type: tuple[int, ...] = _static()
    id: tuple[int, ...] = _static()
    cones: tuple = _static(default=())
    J: jax.Array = None
    pos: jax.Array = None
    margin: jax.Array = None
    frictionloss: jax.Array = None
    vel: jax.Array = None
    aref: jax.Array = None
    R: jax.Array = None
    D: jax.Array = None
    active: jax.Array = None
    mu: jax.Array = None
    friction: jax.Array = None

    @property
    def count(self) -> int:
        return len(self.type)


jax.tree_util.register_dataclass(
    Constraints,
    data_fields=["J", "pos", "margin", "frictionloss", "vel", "aref", "R", "D", "active",
                 "mu", "friction"],
    meta_fields=["type", "id", "cones"])


# --------------------------------------------------------------------------------------------
# Jacobians in MuJoCo's velocity coordinates


def velocity_axes(model, Xw):
    """Every dof's motion (nv, 6) ``[angular; linear at the world origin]`` per unit of MuJoCo's
    velocity coordinate: jaxdyn's dof axes, with a free joint's linear dofs the world axes."""
    axes = dof_axes(model, Xw)
    for _, _, sv in free_joints(model):
        lin = jnp.concatenate([jnp.zeros((3, 3), axes.dtype), jnp.eye(3, dtype=axes.dtype)], 1)
        axes = axes.at[sv.start + 3:sv.stop].set(lin)
    return axes


def point_jacobians(model, axes, bodies, points):
    """``(Jp (n, 3, nv), Jr (n, 3, nv))``: the linear velocity of each world point ``points``
    (n, 3) moving with body ``bodies[k]`` (static; -1: the world, zero) and its angular
    velocity, per unit of MuJoCo's velocity coordinates (``velocity_axes``)."""
    support = np.concatenate([tree.dof_support(model), np.zeros((model.nv, 1), bool)], 1)
    mask = jnp.asarray(support[:, np.asarray(bodies, int)].T)  # (n, nv)
    w, v = axes[:, :3], axes[:, 3:]  # (nv, 3)
    lin = v[None] + spatial.cross(w[None], points[:, None, :])  # (n, nv, 3)
    Jp = jnp.where(mask[:, :, None], lin, 0.0).transpose(0, 2, 1)
    Jr = jnp.where(mask[:, :, None], w[None], 0.0).transpose(0, 2, 1)
    return Jp, Jr


# --------------------------------------------------------------------------------------------
# impedance


def _solref(solref, dt, refsafe, default=(0.02, 1.0)):
    """``getsolparam``'s checks of a solref (..., 2): mixed signs take ``default`` (MuJoCo's
    (0.02, 1); zero for a ``solreffriction``); ``timeconst >= 2 dt`` for the standard form
    when ``refsafe``."""
    mixed = (solref[..., 0] > 0) ^ (solref[..., 1] > 0)
    default = jnp.asarray(default, solref.dtype)
    solref = jnp.where(mixed[..., None], default, solref)
    if refsafe:
        t0 = jnp.where(solref[..., 0] > 0, jnp.maximum(solref[..., 0], 2 * dt), solref[..., 0])
        solref = jnp.stack([t0, solref[..., 1]], axis=-1)
    return solref


def _solimp(solimp):
    """``getsolparam``'s clamps of a solimp (..., 5)."""
    lo, hi = MINIMP, MAXIMP
    return jnp.stack([jnp.clip(solimp[..., 0], lo, hi), jnp.clip(solimp[..., 1], lo, hi),
                      jnp.maximum(solimp[..., 2], 0.0), jnp.clip(solimp[..., 3], lo, hi),
                      jnp.maximum(solimp[..., 4], 1.0)], axis=-1)


def _power(a, b):
    return jnp.where(b == 1, a, jnp.where(b == 2, a * a, jnp.power(jnp.maximum(a, 0.0), b)))


def impedance(solimp, pos, margin):
    """MuJoCo's ``getimpedance``: the impedance (...,) of a violation ``pos - margin`` (...,)
    for ``solimp`` (..., 5) (already clamped)."""
    d0, d1, width, mid, p = (solimp[..., i] for i in range(5))
    flat = (d0 == d1) | (width <= MINVAL)
    x = jnp.abs((pos - margin) / jnp.where(width > MINVAL, width, 1.0))
    a = 1 / _power(mid, p - 1)
    b = 1 / _power(1 - mid, p - 1)
    y = jnp.where(p == 1, x, jnp.where(x <= mid, a * _power(x, p), 1 - b * _power(1 - x, p)))
    imp = d0 + y * (d1 - d0)
    imp = jnp.where(x >= 1, d1, jnp.where(x <= 0, d0, imp))
    return jnp.where(flat, 0.5 * (d0 + d1), imp)


def _reference_gains(solref, solimp):
    """``(K, B)`` of ``mj_makeImpedance`` for solref (..., 2), solimp (..., 5)."""
    dmax = solimp[..., 1]
    t, z = solref[..., 0], solref[..., 1]
    K = jnp.where(t > 0, 1 / jnp.maximum(MINVAL, dmax * dmax * t * t * z * z),
                  -t / jnp.maximum(MINVAL, dmax * dmax))
    B = jnp.where(z > 0, 2 / jnp.maximum(MINVAL, dmax * t), -z / jnp.maximum(MINVAL, dmax))
    return K, B


# --------------------------------------------------------------------------------------------
# rows


class _Rows:
    """Rows collected block by block: lists of per-block arrays, concatenated at the end."""

    def __init__(self):
        self.type, self.id = [], []
        self.friction_row, self.imp_row = [], []  # static: K = 0; the row giving imp
        self.parts = {k: [] for k in ("J", "pos", "margin", "frictionloss", "active", "diag",
                                      "solref", "solimp")}

    def add(self, types, ids, friction_row, imp_row, **arrays):
        self.type += list(types)
        self.id += list(ids)
        self.friction_row += list(friction_row)
        self.imp_row += list(imp_row)
        for k, v in arrays.items():
            self.parts[k].append(v)


def _limit_rows(model, world, q, rows, dtype):
    """Joint limits (``mj_instantiateLimit``): per limited 1-dof joint a lower and an upper
    row, per limited ball joint one row along its rotation axis."""
    nv = model.nv
    limited = [b for b in range(model.nbodies) if world.limited[b]]
    single = [b for b in limited if joint_type(model.joint_types[b]).nv == 1]
    balls = [b for b in limited if model.joint_types[b] == BALL]
    other = [b for b in limited if b not in single and b not in balls]
    if other:
        raise ValueError(f"joint {model.joint_names[other[0]]!r}: a "
                         f"{model.joint_types[other[0]]} joint cannot be limited")
    margin_all = jnp.asarray(world.limit_margin, dtype)
    solref_all = jnp.asarray(world.limit_solref, dtype)
    solimp_all = jnp.asarray(world.limit_solimp, dtype)
    invweight = jnp.asarray(world.dof_invweight, dtype)
    if single:
        b = np.asarray(single)
        dofs = np.asarray([model.v_offsets[i] for i in single])
        value = q[np.asarray([model.q_offsets[i] for i in single])]
        lo, hi = jnp.asarray(model.q_lower, dtype)[b], jnp.asarray(model.q_upper, dtype)[b]
        n = 2 * len(single)
        dist = jnp.stack([value - lo, hi - value], 1).reshape(n)  # lower, upper per joint
        margin = jnp.repeat(margin_all[b], 2)
        active = dist < margin
        sign = np.tile([1.0, -1.0], len(single))
        J = jnp.zeros((n, nv), dtype).at[np.arange(n), np.repeat(dofs, 2)].set(sign)
        rows.add([LIMIT_JOINT] * n, np.repeat(b, 2).tolist(), friction_row=[False] * n,
                 imp_row=np.arange(n) + len(rows.type), J=jnp.where(active[:, None], J, 0.0),
                 pos=dist, margin=margin, frictionloss=jnp.zeros(n, dtype), active=active,
                 diag=jnp.repeat(invweight[dofs], 2), solref=jnp.repeat(solref_all[b], 2, 0),
                 solimp=jnp.repeat(solimp_all[b], 2, 0))
    for b in balls:
        dof = model.v_offsets[b]
        quat = q[model.q_slice(b)]
        axis, angle = _unit(spatial.quat_log(quat / jnp.linalg.norm(quat)))
        dist = (jnp.asarray(world.ball_range, dtype)[b] - angle)[None]
        active = dist < margin_all[b]
        J = jnp.zeros((1, nv), dtype).at[0, dof:dof + 3].set(-axis)
        rows.add([LIMIT_JOINT], [b], friction_row=[False], imp_row=[len(rows.type)],
                 J=jnp.where(active[:, None], J, 0.0), pos=dist, margin=margin_all[b][None],
                 frictionloss=jnp.zeros(1, dtype), active=active, diag=invweight[dof][None],
                 solref=solref_all[b][None], solimp=solimp_all[b][None])


def _unit(v):
    """(v / |v|, |v|), (1, 0, 0) below MINVAL (``mju_normalize3``)."""
    sq = jnp.dot(v, v)
    n = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
    small = n < MINVAL
    return jnp.where(small, jnp.array([1.0, 0.0, 0.0], v.dtype), v / jnp.where(small, 1, n)), n


def _friction_rows(model, world, rows, dtype):
    """Dof friction loss (``mj_instantiateFriction``): one row per dof of
    ``world.friction_dofs``, a unit Jacobian."""
    dofs = list(world.friction_dofs)
    if not dofs:
        return
    n = len(dofs)
    idx = np.asarray(dofs)
    J = jnp.zeros((n, model.nv), dtype).at[np.arange(n), idx].set(1.0)
    floss = jnp.asarray(world.frictionloss, dtype)[idx]
    rows.add([FRICTION_DOF] * n, dofs, J=J, pos=jnp.zeros(n, dtype), margin=jnp.zeros(n, dtype),
             frictionloss=floss, active=floss > 0,
             diag=jnp.asarray(world.dof_invweight, dtype)[idx],
             solref=jnp.asarray(world.friction_solref, dtype)[idx],
             solimp=jnp.asarray(world.friction_solimp, dtype)[idx],
             friction_row=[True] * n, imp_row=np.arange(n) + len(rows.type))


def _contact_rows(model, world, contact, axes, rows, dtype):
    """Contacts (``mj_instantiateContact``, ``mj_diagApprox``): per slot its rows in the
    contact frame, pyramid edges ``normal +- friction_k tangent_k`` or the elliptic cone's
    ``condim`` rows; slots of one condim as one block. Returns the blocks' layout
    ``(kind, dim, slots, first row, rows per slot)`` for the friction adjustments."""
    if contact.count == 0:
        return []
    pyramidal = world.options.cone == "pyramidal"
    bodies1 = [world.geoms.bodies[g] for g in contact.geom1]
    bodies2 = [world.geoms.bodies[g] for g in contact.geom2]
    Jp1, Jr1 = point_jacobians(model, axes, bodies1, contact.pos)
    Jp2, Jr2 = point_jacobians(model, axes, bodies2, contact.pos)
    # (ncon, 6, nv): normal, tangent 1, tangent 2, spin, roll 1, roll 2 (geom 2 relative to 1)
    full = jnp.concatenate([contact.frame @ (Jp2 - Jp1), contact.frame @ (Jr2 - Jr1)], axis=1)
    inv = jnp.asarray(world.geom_invweight, dtype)
    g1, g2 = np.asarray(contact.geom1), np.asarray(contact.geom2)
    tran = inv[g1, 0] + inv[g2, 0]
    rotw = inv[g1, 1] + inv[g2, 1]
    layout = []
    for dim in sorted(set(contact.dim)):
        slots = np.flatnonzero(np.asarray(contact.dim) == dim)
        n = len(slots)
        F, act = full[slots], contact.active[slots]
        dist, incl = contact.dist[slots], contact.includemargin[slots]
        tr, rw = tran[slots], rotw[slots]
        if dim == 1:
            kind, r = CONTACT_FRICTIONLESS, 1
            J, pos, margin, diag = F[:, :1], dist[:, None], incl[:, None], tr[:, None]
            friction_row = [False]
        elif pyramidal:
            kind, r = CONTACT_PYRAMIDAL, 2 * (dim - 1)
            mu = contact.friction[slots, :dim - 1]
            edges = F[:, 1:dim] * mu[:, :, None]
            J = jnp.stack([F[:, :1] + edges, F[:, :1] - edges], 2).reshape(n, r, -1)
            pos = jnp.broadcast_to(dist[:, None], (n, r))
            margin = jnp.broadcast_to(incl[:, None], (n, r))
            w = jnp.where(jnp.arange(dim - 1) < 2, tr[:, None], rw[:, None])
            diag = jnp.repeat(tr[:, None] + mu * mu * w, 2, axis=1)
            friction_row = [False] * r
        else:
            kind, r = CONTACT_ELLIPTIC, dim
            J = F[:, :dim]
            pos = jnp.zeros((n, r), dtype).at[:, 0].set(dist)
            margin = jnp.zeros((n, r), dtype).at[:, 0].set(incl)
            diag = jnp.where(jnp.arange(dim) < 3, tr[:, None], rw[:, None])
            friction_row = [j > 0 for j in range(r)]
        first = len(rows.type)
        layout.append((kind, dim, slots, first, r))
        rows.add([kind] * (n * r), np.repeat(slots, r).tolist(), friction_row=friction_row * n,
                 imp_row=np.repeat(first + r * np.arange(n), r),
                 J=jnp.where(act[:, None, None], J, 0.0).reshape(n * r, -1),
                 pos=pos.reshape(-1), margin=margin.reshape(-1),
                 frictionloss=jnp.zeros(n * r, dtype), active=jnp.repeat(act, r),
                 diag=diag.reshape(-1), solref=jnp.repeat(contact.solref[slots], r, 0),
                 solimp=jnp.repeat(contact.solimp[slots], r, 0))
    return layout


def make_constraint(model, world, q, u, contact, dt) -> Constraints:
    """MuJoCo's ``mj_makeConstraint`` and ``mj_referenceConstraint``: the rows (module notes)
    of ``world``'s limits and friction loss and of the ``contact`` buffer (``collide``'s), at
    ``q`` (nq,) and MuJoCo velocity coordinates ``u`` (nv,), for a step ``dt`` (the solref
    safety bound ``timeconst >= 2 dt``)."""
    from ..kinematics import parent_transforms, world_transforms

    dtype = jnp.result_type(q, model.dtype)
    opts = world.options
    rows = _Rows()
    if opts.frictionloss:
        _friction_rows(model, world, rows, dtype)
    if opts.limit:
        _limit_rows(model, world, q, rows, dtype)
    layout = []
    if opts.contact and contact is not None and contact.count:
        axes = velocity_axes(model, world_transforms(model, parent_transforms(model, q)))
        layout = _contact_rows(model, world, contact, axes, rows, dtype)
    nefc = len(rows.type)
    ncon = 0 if contact is None else contact.count
    if nefc == 0:
        z = jnp.zeros((0,), dtype)
        return Constraints((), (), (), jnp.zeros((0, model.nv), dtype), z, z, z, z, z, z, z,
                           z.astype(bool), jnp.zeros((ncon,), dtype), jnp.zeros((ncon, 5), dtype))
    cat = {k: jnp.concatenate(v) for k, v in rows.parts.items()}
    J, pos, margin, active = cat["J"], cat["pos"], cat["margin"], cat["active"]
    solref = _solref(cat["solref"], jnp.asarray(dt, dtype), opts.refsafe)
    solimp = _solimp(cat["solimp"])
    # one impedance per constraint: a contact's rows take its first (normal) row's
    imp_row = np.asarray(rows.imp_row)
    imp = impedance(solimp, pos[imp_row], margin[imp_row])
    R = jnp.maximum(MINVAL, (1 - imp) * cat["diag"] / imp)
    K, B = _reference_gains(solref, solimp)
    types = np.asarray(rows.type)
    friction_row = np.asarray(rows.friction_row)
    K = jnp.where(friction_row, 0.0, K)
    if ncon and opts.cone == "elliptic":  # solreffriction on the tangent rows, where given
        contact_of = np.asarray(rows.id)
        srf = _solref(contact.solreffriction[np.where(types >= CONTACT_FRICTIONLESS,
                                                      contact_of, 0)],
                      jnp.asarray(dt, dtype), opts.refsafe, default=(0.0, 0.0))
        given = (srf[:, 0] != 0) | (srf[:, 1] != 0)
        tangent = jnp.asarray((types == CONTACT_ELLIPTIC) & friction_row) & given
        _, B_f = _reference_gains(srf, solimp)
        B = jnp.where(tangent, B_f, B)

    mu = jnp.zeros(ncon, dtype)
    friction = contact.friction if ncon else jnp.zeros((0, 5), dtype)
    impratio = jnp.asarray(opts.impratio, dtype)
    cones = []
    for kind, dim, slots, first, r in layout:
        if kind == CONTACT_FRICTIONLESS:
            continue
        starts = first + r * np.arange(len(slots))
        r0 = R[starts]
        r1 = r0 / jnp.maximum(MINVAL, impratio)
        f = friction[slots]
        mu_k = f[:, 0] * jnp.sqrt(r1 / r0)
        mu = mu.at[slots].set(mu_k)
        if kind == CONTACT_ELLIPTIC:
            # R_j mu_j^2 = R_1 mu_1^2 for the further friction directions
            rest = r1[:, None] * (f[:, :1] ** 2) / (f[:, 1:dim - 1] ** 2)
            R = R.at[starts + 1].set(r1)
            if dim > 2:
                R = R.at[starts[:, None] + np.arange(2, dim)].set(rest)
            cones.append((dim, tuple(int(x) for x in starts), tuple(int(x) for x in slots)))
        else:  # one R for all pyramid edges: the elliptic model's friction impedance
            R = R.at[starts[:, None] + np.arange(r)].set((2 * mu_k * mu_k * r0)[:, None])
    D = jnp.where(active, 1 / R, 0.0)
    vel = J @ u
    aref = -B * vel - K * imp * (pos - margin)
    return Constraints(tuple(rows.type), tuple(int(i) for i in rows.id), tuple(cones), J, pos,
                       margin, cat["frictionloss"], vel, jnp.where(active, aref, 0.0),
                       R, D, active, mu, friction)


def contact_forces(c: Constraints, force, contact) -> jax.Array:
    """MuJoCo's ``mj_contactForce`` for every contact slot: (ncon, 6) the force and torque of
    geom 1 on geom 2 in each contact's frame, ``(normal, tangent 1, tangent 2, spin, roll 1,
    roll 2)`` (zero past the slot's condim and for inactive slots), from the rows' forces
    ``force`` (nefc,): a pyramid's normal force is the sum of its edges' forces and its
    friction ``mu_k (f_k+ - f_k-)``; an elliptic cone's rows are the components."""
    ncon = contact.count
    out = jnp.zeros((ncon, 6), force.dtype)
    types, ids = np.asarray(c.type), np.asarray(c.id)
    for dim in sorted(set(contact.dim)):
        slots = np.flatnonzero(np.asarray(contact.dim) == dim)
        for kind in (CONTACT_FRICTIONLESS, CONTACT_PYRAMIDAL, CONTACT_ELLIPTIC):
            rows = np.flatnonzero((types == kind) & np.isin(ids, slots))
            if not rows.size:
                continue
            k = ids[rows].reshape(len(slots), -1)[:, 0]
            f = force[rows].reshape(len(slots), -1)
            if kind == CONTACT_PYRAMIDAL:
                edges = f.reshape(len(slots), dim - 1, 2)
                normal = jnp.sum(f, axis=1)
                tangent = contact.friction[k, :dim - 1] * (edges[..., 0] - edges[..., 1])
                f = jnp.concatenate([normal[:, None], tangent], axis=1)
            out = out.at[k, :f.shape[1]].set(f)
    return out
