"""MuJoCo's soft constraints as fixed-size rows: ``make_constraint`` is ``mj_makeConstraint``
(rows, Jacobian, ``mj_diagApprox``, ``mj_makeImpedance``) and ``mj_referenceConstraint``
(velocities and reference accelerations) for a ``World``'s joint limits, dof friction loss
and the contacts collision found.

Rows are in MuJoCo's order: equalities, friction loss, limits, contacts. Their number is
static: 3 per connect, 6 per weld, 1 per joint coupling, one per friction-loss dof, two per
limited 1-dof joint (lower, upper), one per limited ball joint, and per contact slot 1 (condim
1), ``2 (condim - 1)`` (pyramidal cone) or ``condim`` (elliptic); a row is ``active`` where
MuJoCo would create it (an active equality, a limit within its margin, a contact slot that
holds a contact), and an inactive row has zero Jacobian, ``D`` and force, so shapes never
depend on the state.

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
    ``(d, first rows, contact slots)``; ``dof_of_row`` (nefc,): the dof of a row whose Jacobian
    is a unit vector (+-1 on one dof: a 1-dof joint's limit, a friction loss), -1 for the
    others (their Hessian terms are diagonal).
    Arrays: ``J`` (nefc, nv) in MuJoCo's velocity coordinates, ``pos``, ``margin``,
    ``frictionloss``, ``vel``, ``aref``, ``R``, ``D`` (nefc,), ``active`` (nefc,) bool;
    ``mu`` (ncon,) the regularised friction and ``friction`` (ncon, 5) of each contact slot
    (used by elliptic cones).
    """

    type: tuple[int, ...] = _static()
    id: tuple[int, ...] = _static()
    cones: tuple = _static(default=())
    dof_of_row: tuple[int, ...] = _static(default=())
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
    meta_fields=["type", "id", "cones", "dof_of_row"])


EQUALITY_KINDS = ("connect", "weld", "joint")


@dataclass(frozen=True)
class Equalities:
    """Soft equality constraints (MuJoCo's ``connect``, ``weld`` and ``joint`` equalities).

    Static: ``names``, ``kinds`` (``EQUALITY_KINDS``), ``body1``, ``body2`` (neq,) the jaxdyn
    bodies of a connect or weld (-1: the world), ``joint1``, ``joint2`` (neq,) the jaxdyn
    bodies (joints) of a joint equality (-1: none).
    Arrays (neq, ...): ``anchor1``, ``anchor2`` (3) the points held together, in body 1's and
    body 2's frames; ``frame1``, ``frame2`` (3, 3) the orientations a weld holds equal, in the
    bodies' frames (MuJoCo's body or site frames, a weld's ``relpose`` folded into
    ``frame1``); ``torquescale``; ``polycoef`` (5) and ``ref1``, ``ref2`` of a joint coupling
    ``q1 - ref1 = c0 + c1 x + c2 x^2 + c3 x^3 + c4 x^4``, ``x = q2 - ref2``; ``solref`` (2),
    ``solimp`` (5); ``invweight1``, ``invweight2`` (2) of the two bodies (MuJoCo's
    ``body_invweight0``); ``active`` bool (MuJoCo's ``eq_active``).
    """

    names: tuple[str, ...] = _static()
    kinds: tuple[str, ...] = _static()
    body1: tuple[int, ...] = _static()
    body2: tuple[int, ...] = _static()
    joint1: tuple[int, ...] = _static()
    joint2: tuple[int, ...] = _static()
    anchor1: jax.Array = None
    anchor2: jax.Array = None
    frame1: jax.Array = None
    frame2: jax.Array = None
    torquescale: jax.Array = None
    polycoef: jax.Array = None
    ref1: jax.Array = None
    ref2: jax.Array = None
    solref: jax.Array = None
    solimp: jax.Array = None
    invweight1: jax.Array = None
    invweight2: jax.Array = None
    active: jax.Array = None

    @property
    def count(self) -> int:
        return len(self.kinds)

    def replace(self, **changes) -> Equalities:
        return Equalities(**{**self.__dict__, **changes})


jax.tree_util.register_dataclass(
    Equalities,
    data_fields=["anchor1", "anchor2", "frame1", "frame2", "torquescale", "polycoef", "ref1",
                 "ref2", "solref", "solimp", "invweight1", "invweight2", "active"],
    meta_fields=["names", "kinds", "body1", "body2", "joint1", "joint2"])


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
    (n, 3) moving with body ``bodies[k]`` (static ints, or an int array; -1: the world, zero)
    and its angular velocity, per unit of MuJoCo's velocity coordinates
    (``velocity_axes``)."""
    support = np.concatenate([tree.dof_support(model), np.zeros((model.nv, 1), bool)], 1).T
    if isinstance(bodies, (list, tuple)):
        mask = jnp.asarray(support[np.asarray(bodies, int)])  # (n, nv); -1 is the last row
    else:
        mask = jnp.asarray(support)[bodies]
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
        self.friction_row = []  # static: K = 0
        self.dof = []  # static: the dof of a unit-vector row, -1
        self.parts = {k: [] for k in ("J", "pos", "margin", "frictionloss", "active", "diag",
                                      "solref", "solimp", "imp_pos", "imp_margin")}

    def add(self, types, ids, friction_row, dof=None, **arrays):
        """Rows of one block; ``imp_pos``/``imp_margin`` (default ``pos``/``margin``): the
        violation each row's impedance is computed from (a constraint's rows share one:
        ``getposdim``); ``dof``: per row, the dof of a unit-vector Jacobian (or -1)."""
        self.type += list(types)
        self.id += list(ids)
        self.friction_row += list(friction_row)
        self.dof += list(dof) if dof is not None else [-1] * len(types)
        arrays.setdefault("imp_pos", arrays["pos"])
        arrays.setdefault("imp_margin", arrays["margin"])
        for k, v in arrays.items():
            self.parts[k].append(v)


def _world_point(Xw, body, local):
    """World points (n, 3) of points ``local`` (n, 3) fixed to ``body`` (static; -1: world)."""
    R, p = Xw
    nb = R.shape[0]
    idx = np.asarray([b if b >= 0 else nb for b in body])
    R = jnp.concatenate([R, jnp.eye(3, dtype=R.dtype)[None]])[idx]
    p = jnp.concatenate([p, jnp.zeros((1, 3), p.dtype)])[idx]
    return spatial.matvec(R, local) + p, R


def _weld_error(R1, R2):
    """(e_w (n,), e_v (n, 3)): the unit quaternion of ``R2^T R1`` (w >= 0), MuJoCo's weld
    error ``neg(q2) q1``."""
    from .rigid import _quaternion

    e = jax.vmap(lambda a, b: _quaternion(spatial.matmul(spatial.transpose(b), a)))(R1, R2)
    return e[:, 0], e[:, 1:]


def _connect_weld(model, eqs, q, kinds):
    """(cpos (m,), J (m, nv), per-constraint violation norms (n,)) of the connect (3 rows)
    or weld (6 rows) equalities ``kinds`` selects, in MuJoCo's velocity coordinates."""
    from ..kinematics import parent_transforms, world_transforms

    k = np.asarray(kinds)
    b1 = [eqs.body1[i] for i in k]
    b2 = [eqs.body2[i] for i in k]
    Xw = world_transforms(model, parent_transforms(model, q))
    axes = velocity_axes(model, Xw)
    p1, R1 = _world_point(Xw, b1, eqs.anchor1[k])
    p2, R2 = _world_point(Xw, b2, eqs.anchor2[k])
    Jp1, Jr1 = point_jacobians(model, axes, b1, p1)
    Jp2, Jr2 = point_jacobians(model, axes, b2, p2)
    cpos, J = p1 - p2, Jp1 - Jp2  # (n, 3), (n, 3, nv): body 1 relative to body 2
    if eqs.kinds[k[0]] == "connect":
        return cpos.reshape(-1), J.reshape(-1, model.nv), jnp.linalg.norm(cpos, axis=1)
    ts = eqs.torquescale[k]
    ew, ev = _weld_error(spatial.matmul(R1, eqs.frame1[k]), spatial.matmul(R2, eqs.frame2[k]))
    # d/dt of the error's vector part: 1/2 (e_w b + b x e_v), b = frame 2's axes of
    # omega_1 - omega_2 (the vector part of (0, b) * e)
    b = jnp.einsum("nji,njv->niv", spatial.matmul(R2, eqs.frame2[k]), Jr1 - Jr2)
    Jrot = 0.5 * (ew[:, None, None] * b + jnp.cross(b, ev[:, :, None], axisa=1, axisb=1,
                                                     axisc=1))
    crot = ts[:, None] * ev
    cpos6 = jnp.concatenate([cpos, crot], axis=1)
    J6 = jnp.concatenate([J, ts[:, None, None] * Jrot], axis=1)
    return cpos6.reshape(-1), J6.reshape(-1, model.nv), jnp.linalg.norm(cpos6, axis=1)


def _equality_rows(model, world, q, qd, u, rows, dtype):
    """Equality constraints (``mj_instantiateEquality``): 3 rows per connect, 6 per weld
    (translation, then rotation), 1 per joint coupling; connects and welds subtract MuJoCo's
    ``Jdot v`` from their reference acceleration (``mj_Jdotv``), which is returned."""
    from ..joints import integrate_configuration

    eqs = world.equalities
    inv_dof = jnp.asarray(world.dof_invweight, dtype)
    jdotv = []
    for kind in EQUALITY_KINDS:
        idx = [i for i in range(eqs.count) if eqs.kinds[i] == kind]
        if not idx:
            continue
        k = np.asarray(idx)
        n = len(idx)
        act = jnp.asarray(eqs.active, bool)[k]
        if kind == "joint":
            j1 = [eqs.joint1[i] for i in idx]
            j2 = [eqs.joint2[i] for i in idx]
            has2 = np.asarray([j >= 0 for j in j2])
            q1 = q[np.asarray([model.q_offsets[j] for j in j1])]
            q2 = q[np.asarray([model.q_offsets[max(j, 0)] for j in j2])]
            c = eqs.polycoef[k]
            x = jnp.where(has2, q2 - eqs.ref2[k], 0.0)
            poly = c[:, 1] * x + c[:, 2] * x ** 2 + c[:, 3] * x ** 3 + c[:, 4] * x ** 4
            cpos = q1 - eqs.ref1[k] - c[:, 0] - jnp.where(has2, poly, 0.0)
            deriv = c[:, 1] + 2 * c[:, 2] * x + 3 * c[:, 3] * x ** 2 + 4 * c[:, 4] * x ** 3
            d1 = np.asarray([model.v_offsets[j] for j in j1])
            d2 = np.asarray([model.v_offsets[max(j, 0)] for j in j2])
            J = jnp.zeros((n, model.nv), dtype).at[np.arange(n), d1].add(1.0)
            J = J.at[np.arange(n), d2].add(jnp.where(has2, -deriv, 0.0))
            diag = inv_dof[d1] + jnp.where(has2, inv_dof[d2], 0.0)
            norms, r = jnp.abs(cpos), 1
            jdotv.append(jnp.zeros(n, dtype))
        else:
            cpos, J, norms = _connect_weld(model, eqs, q, idx)
            r = 3 if kind == "connect" else 6
            # Jdot u: the rate of J u along the motion (u held), forward-mode
            moved = lambda e, idx=idx: _connect_weld(
                model, eqs, integrate_configuration(model, q, qd, e), idx)[1] @ u
            jdotv.append(jax.jvp(moved, (jnp.zeros((), dtype),), (jnp.ones((), dtype),))[1])
            w1, w2 = eqs.invweight1[k], eqs.invweight2[k]
            tran, rot = w1[:, 0] + w2[:, 0], w1[:, 1] + w2[:, 1]
            diag = (tran[:, None] if r == 3 else
                    jnp.concatenate([jnp.repeat(tran[:, None], 3, 1),
                                     jnp.repeat(rot[:, None], 3, 1)], 1)).reshape(-1)
        m = n * r
        rep = lambda x, r=r: jnp.repeat(x, r, axis=0)
        rows.add([EQUALITY] * m, np.repeat(k, r).tolist(), friction_row=[False] * m,
                 J=jnp.where(rep(act)[:, None], J, 0.0), pos=cpos,
                 margin=jnp.zeros(m, dtype), frictionloss=jnp.zeros(m, dtype),
                 active=rep(act), diag=jnp.broadcast_to(diag, (m,)),
                 solref=rep(eqs.solref[k]), solimp=rep(eqs.solimp[k]), imp_pos=rep(norms),
                 imp_margin=jnp.zeros(m, dtype))
    return jnp.concatenate(jdotv) if jdotv else jnp.zeros(0, dtype)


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
        sign = jnp.asarray(np.tile([1.0, -1.0], len(single)), dtype)
        J = jnp.zeros((n, nv), dtype).at[np.arange(n), np.repeat(dofs, 2)].set(sign)
        rows.add([LIMIT_JOINT] * n, np.repeat(b, 2).tolist(), friction_row=[False] * n,
                 dof=np.repeat(dofs, 2).tolist(),
                 J=jnp.where(active[:, None], J, 0.0),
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
        rows.add([LIMIT_JOINT], [b], friction_row=[False], J=jnp.where(active[:, None], J, 0.0),
                 pos=dist, margin=margin_all[b][None],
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
    rows.add([FRICTION_DOF] * n, dofs, dof=dofs, J=J, pos=jnp.zeros(n, dtype),
             margin=jnp.zeros(n, dtype),
             frictionloss=floss, active=floss > 0,
             diag=jnp.asarray(world.dof_invweight, dtype)[idx],
             solref=jnp.asarray(world.friction_solref, dtype)[idx],
             solimp=jnp.asarray(world.friction_solimp, dtype)[idx],
             friction_row=[True] * n)


def _contact_rows(model, world, contact, axes, rows, dtype):
    """Contacts (``mj_instantiateContact``, ``mj_diagApprox``): per slot its rows in the
    contact frame, pyramid edges ``normal +- friction_k tangent_k`` or the elliptic cone's
    ``condim`` rows; slots of one condim as one block. Returns the blocks' layout
    ``(kind, dim, slots, first row, rows per slot)`` for the friction adjustments."""
    if contact.count == 0:
        return []
    pyramidal = world.options.cone == "pyramidal"
    body_of = jnp.asarray(np.asarray(world.geoms.bodies, np.int32))
    bodies1, bodies2 = body_of[contact.geom1], body_of[contact.geom2]
    Jp1, Jr1 = point_jacobians(model, axes, bodies1, contact.pos)
    Jp2, Jr2 = point_jacobians(model, axes, bodies2, contact.pos)
    # (ncon, 6, nv): normal, tangent 1, tangent 2, spin, roll 1, roll 2 (geom 2 relative to 1)
    full = jnp.concatenate([contact.frame @ (Jp2 - Jp1), contact.frame @ (Jr2 - Jr1)], axis=1)
    inv = jnp.asarray(world.geom_invweight, dtype)
    g1, g2 = contact.geom1, contact.geom2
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
                 imp_pos=jnp.repeat(dist, r), imp_margin=jnp.repeat(incl, r),
                 J=jnp.where(act[:, None, None], J, 0.0).reshape(n * r, -1),
                 pos=pos.reshape(-1), margin=margin.reshape(-1),
                 frictionloss=jnp.zeros(n * r, dtype), active=jnp.repeat(act, r),
                 diag=diag.reshape(-1), solref=jnp.repeat(contact.solref[slots], r, 0),
                 solimp=jnp.repeat(contact.solimp[slots], r, 0))
    return layout


def make_constraint(model, world, q, qd, contact, dt) -> Constraints:
    """MuJoCo's ``mj_makeConstraint`` and ``mj_referenceConstraint``: the rows (module notes)
    of ``world``'s equalities, friction loss and limits and of the ``contact`` buffer
    (``collide``'s), at ``q`` (nq,) and ``qd`` (nv,) (jaxdyn's coordinates), for a step ``dt``
    (the solref safety bound ``timeconst >= 2 dt``)."""
    from ..joints import world_velocity
    from ..kinematics import parent_transforms, world_transforms

    dtype = jnp.result_type(q, model.dtype)
    opts = world.options
    u = world_velocity(model, q, qd)
    rows = _Rows()
    jdotv = None
    if opts.equality and world.equalities is not None and world.equalities.count:
        jdotv = _equality_rows(model, world, q, qd, u, rows, dtype)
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
        return Constraints((), (), (), (), jnp.zeros((0, model.nv), dtype), z, z, z, z, z, z, z,
                           z.astype(bool), jnp.zeros((ncon,), dtype), jnp.zeros((ncon, 5), dtype))
    cat = {k: jnp.concatenate(v) for k, v in rows.parts.items()}
    J, pos, margin, active = cat["J"], cat["pos"], cat["margin"], cat["active"]
    solref = _solref(cat["solref"], jnp.asarray(dt, dtype), opts.refsafe)
    solimp = _solimp(cat["solimp"])
    imp = impedance(solimp, cat["imp_pos"], cat["imp_margin"])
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
    if jdotv is not None:  # connects and welds: minus Jdot u (mj_Jdotv)
        aref = aref.at[:jdotv.shape[0]].add(-jdotv)
    return Constraints(tuple(rows.type), tuple(int(i) for i in rows.id), tuple(cones),
                       tuple(int(i) for i in rows.dof), J, pos,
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
