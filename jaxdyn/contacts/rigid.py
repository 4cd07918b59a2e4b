"""Rigid contacts and loop closures: constrained forward dynamics, impulses, the KKT inverse
and their derivatives (Pinocchio's ``constraintDynamics``, ``forwardDynamics`` with a contact
Jacobian, ``impulseDynamics``, ``computeKKTContactDynamicMatrixInverse``,
``computeConstraintDynamicsDerivatives``, ``computeImpulseDynamicsDerivatives``).

A ``Contacts`` set holds ``nc`` contacts of fixed shape, so it batches under ``jax.vmap``:
each is a target (a body or frame name, with an optional point ``offset`` in its frame) with
a type, 3 (a point: its linear velocity is held at zero) or 6 (a frame: its whole twist),
and the coordinates of its constraint, ``"local"`` (the target frame) or
``"local_world_aligned"`` (world axes at the target's origin), as Pinocchio's
``RigidConstraintModel``. It is held against the world, or against another frame
(``others``: Pinocchio's ``joint2``, a loop closure; velocities are then relative, target
minus other). Its arrays are Baumgarte gains ``kp``, ``kd`` (nc,), the placement each
contact is held at (``rotation`` (nc, 3, 3), ``translation`` (nc, 3), in the other's frame,
the world's by default) and ``active`` (nc,): a schedule changes ``active``, not shapes.
Inactive contacts give ``forward_dynamics``. ``mujoco_equalities`` reads an MJCF file's
``connect`` and ``weld`` constraints as such contacts.

Stacking the contacts' rows (3 or 6 each, in contact order; a 6-D contact's rows are
``[angular; linear]``, jaxdyn's order, where Pinocchio's are ``[linear; angular]``):

* ``contact_jacobian`` ``Jc(q)`` (m, nv) and ``contact_drift`` ``gamma(q, qd)`` (m,), so that a
  held contact obeys ``Jc qdd + gamma = 0``. ``gamma`` is the contact's acceleration at
  ``qdd = 0`` (classical, ``pddot``, for a point; spatial for a frame) minus the Baumgarte
  term ``-kp e - kd edot`` (``e``: the placement error, ``-log6`` of the held placement
  relative to the target's for a frame, as Pinocchio).
* ``constrain``: the same solve from any unconstrained acceleration and inertia (the
  implicitly damped step of ``jaxdyn.step``).
* ``constrained_forward_dynamics`` ``(qdd, lam)`` with ``M qdd + h = tau + Jc^T lam`` and the
  constraint: ``lam`` are the contact forces (wrenches ``[torque; force]`` for a frame)
  on the robot, in each contact's coordinates. ``damping`` adds ``damping * 1`` to the
  Delassus matrix ``Jc M^-1 Jc^T`` (Pinocchio's ``forwardDynamics(..., damping)``).
* ``constrained_forward_dynamics_derivatives`` and ``impulse_dynamics_derivatives``: their
  partial derivatives as matrices, in Pinocchio's order (``computeConstraintDynamicsDerivatives``,
  ``computeImpulseDynamicsDerivatives``).

The Delassus solve is proximal (Pinocchio's ``ProximalSettings``): a few iterations
``(D + mu) lam_(k+1) = rhs + mu lam_k`` with one Cholesky factor (``jaxdyn.linalg``) of
``D + mu``, ``mu`` a small fraction of D's mean diagonal (``PROXIMAL``: 1e-9 and 4 iterations
in float64, 1e-4 and 8 in float32). An invertible D gives ``D^-1 rhs`` to rounding; a singular
one (redundant contacts: several contacts on one rigid body, a loop closed twice) gives the
least-norm forces and the one ``qdd`` they determine, never NaN. The constrained dynamics'
derivatives come from the implicit function theorem on its two residuals (see
``constrained_forward_dynamics``), the impacts' likewise; the other functions' are JAX's
through every step.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .. import compute, cores, linalg, spatial, tree
from .. import kinematics_derivatives as KD
from ..checks import check_state
from ..derivatives import _rnea_partials
from ..dynamics import bias_forces, inverse_dynamics, mass_matrix
from ..jacobians import _resolve, _target_motion, _target_pose
from ..kinematics import parent_transforms, world_transforms
from ..model import Model

__all__ = ["Contacts", "contacts", "contact_jacobian", "contact_drift",
           "constrain", "constrained_forward_dynamics",
           "constrained_forward_dynamics_derivatives",
           "impulse_dynamics", "impulse_dynamics_derivatives", "kkt_inverse",
           "mujoco_equalities"]

TYPES = (3, 6)
REFERENCES = ("local", "local_world_aligned")


def _static(**kw):
    return field(metadata={"static": True}, **kw)


@dataclass(frozen=True)
class Contacts:
    """``nc`` rigid contacts (module notes). Static: ``targets``, ``types``, ``references``,
    ``others`` (the second frame of each, a body or frame name, or None for the world);
    arrays: ``kp``, ``kd`` (nc,), ``offset`` (nc, 3) (the contact point in its target's
    frame), ``rotation`` (nc, 3, 3), ``translation`` (nc, 3) (the placement it is held at, in
    its ``other``'s frame: the world's for None), ``active`` (nc,) bool. Build with
    ``jaxdyn.contacts.contacts``."""

    targets: tuple[str, ...] = _static()
    types: tuple[int, ...] = _static()
    references: tuple[str, ...] = _static()
    others: tuple[str | None, ...] = _static(default=None)
    kp: jax.Array = None
    kd: jax.Array = None
    offset: jax.Array = None
    rotation: jax.Array = None
    translation: jax.Array = None
    active: jax.Array = None

    @property
    def size(self) -> int:
        """m: the number of constraint rows, the sum of the types."""
        return sum(self.types)

    def rows_active(self):
        """(m,) bool: each row's contact is active."""
        return jnp.repeat(jnp.asarray(self.active), np.asarray(self.types),
                          total_repeat_length=self.size)

    def replace(self, **changes) -> Contacts:
        """A copy with some arrays changed (e.g. ``active`` for a schedule)."""
        return Contacts(**{**self.__dict__, **changes})


jax.tree_util.register_dataclass(
    Contacts, data_fields=["kp", "kd", "offset", "rotation", "translation", "active"],
    meta_fields=["targets", "types", "references", "others"])


def contacts(model: Model, targets, types=3, references="local_world_aligned", kp=0.0,
             kd=0.0, q=None, active=True, others=None, offsets=None) -> Contacts:
    """A contact set on ``targets`` (body or frame names).

    Args:
        types: 3 (point) or 6 (frame), one for all or one per contact.
        references: ``"local"`` or ``"local_world_aligned"``, one for all or one per contact.
        kp, kd: Baumgarte gains (scalars or (nc,)); 0 holds only the acceleration.
        q: (nq,) configuration whose placements the contacts hold (for the Baumgarte terms);
            default: those at ``q = neutral``.
        active: bool or (nc,) bools.
        others: what each contact holds its target against: None (the world; the default),
            or a body or frame name (a loop closure: Pinocchio's ``joint2``), one for all or
            one per contact.
        offsets: (3,) or (nc, 3): the contact points in their targets' frames (default 0).
    Raises:
        UnknownNameError: a target or other is not a body or frame of the model.
        ValueError: a type or reference is not one of ``TYPES`` / ``REFERENCES``; a target is
            fixed to the world; lengths or shapes that do not match the targets.
    """
    targets = (targets,) if isinstance(targets, str) else tuple(targets)
    if not targets:
        raise ValueError("contacts: give at least one target")
    nc = len(targets)
    per = lambda x: (x,) * nc if isinstance(x, (int, str)) or x is None else tuple(x)
    types, references, others = per(types), per(references), per(others)
    for name, values, allowed in (("types", types, TYPES), ("references", references,
                                                            REFERENCES), ("others", others, None)):
        if len(values) != nc:
            raise ValueError(f"contacts: {len(values)} {name} for {nc} targets")
        for v in values if allowed else ():
            if v not in allowed:
                raise ValueError(f"contacts: {name[:-1]} {v!r} is not one of {allowed}")
    for t in targets:
        if _resolve(model, t)[0] < 0:  # UnknownNameError with close matches
            raise ValueError(f"contacts: target {t!r} is fixed to the world: it cannot move")
    for o in others:
        if o is not None:
            _resolve(model, o)
    dtype = model.dtype
    offsets = jnp.zeros(3, dtype) if offsets is None else jnp.asarray(offsets, dtype)
    if offsets.shape not in ((3,), (nc, 3)):
        raise ValueError(f"contacts: offsets must have shape (3,) or ({nc}, 3), got "
                         f"{offsets.shape}")
    offsets = jnp.broadcast_to(offsets, (nc, 3))
    if q is None:
        from ..joints import neutral_configuration
        q = neutral_configuration(model)
    Xw = world_transforms(model, parent_transforms(model, jnp.asarray(q, dtype)))
    poses = [spatial.compose(spatial.inverse_transform(_frame_placement(model, Xw, o, None)),
                             _frame_placement(model, Xw, t, offsets[k]))
             for k, (t, o) in enumerate(zip(targets, others))]
    vec = lambda x: jnp.broadcast_to(jnp.asarray(x, dtype), (nc,))
    return Contacts(targets, types, references, others, kp=vec(kp), kd=vec(kd),
                    offset=offsets, rotation=jnp.stack([R for R, _ in poses]),
                    translation=jnp.stack([p for _, p in poses]),
                    active=jnp.broadcast_to(jnp.asarray(active, bool), (nc,)))


def mujoco_equalities(model: Model, mj_model, references="local_world_aligned", kp=None,
                      kd=None) -> Contacts:
    """The ``connect`` and ``weld`` equality constraints of a MuJoCo model (an ``MjModel``, or
    the path of its MJCF file) as contacts between two frames (``from_mujoco``/``load_mjcf``
    drop them with a warning): closed chains such as four-bar linkages.

    * ``connect``: a 3-D contact, ``body1``'s anchor (its offset) held at the anchor MuJoCo
      computed in ``body2``'s frame (``eq_data``); with sites, ``site1`` held at ``site2``.
    * ``weld``: a 6-D contact, ``body1``'s frame held at the pose ``relpose`` gives it in
      ``body2``'s frame (MuJoCo's compiled ``eq_data``, the pose at ``qpos0`` unless set);
      with sites, the two site frames coincide.

    ``body2`` the world gives a contact against the world. ``active``: MuJoCo's
    ``eq_active0``. MuJoCo's constraints are soft (``solref``); here they are rigid, with
    Baumgarte gains ``kp``, ``kd`` (default from each ``solref = (timeconst, dampratio)``:
    ``kp = 1 / (timeconst dampratio)^2``, ``kd = 2 / timeconst``, MuJoCo's reference
    acceleration at impedance 1). ``model`` must be this MuJoCo model's jaxdyn model (the
    same body and site names).

    Raises:
        ValueError: the model has no connect or weld constraint; another equality type
            (joint, tendon, distance, flex coupling), which is not a contact; a
            ``solref`` with negative (direct) stiffness when ``kp``/``kd`` are not given.
    """
    import mujoco

    if isinstance(mj_model, (str, bytes)) or hasattr(mj_model, "__fspath__"):
        mj_model = mujoco.MjModel.from_xml_path(str(mj_model))
    m = mj_model
    Eq, Obj = mujoco.mjtEq, mujoco.mjtObj
    name = lambda objtype, i: mujoco.mj_id2name(m, objtype, int(i))
    targets, types, others, offsets, held, active, gains = [], [], [], [], [], [], []
    for e in range(m.neq):
        what = name(Obj.mjOBJ_EQUALITY, e) or f"equality {e}"
        kind = int(m.eq_type[e])
        if kind not in (int(Eq.mjEQ_CONNECT), int(Eq.mjEQ_WELD)):
            raise ValueError(f"mujoco_equalities: {what!r} is a {Eq(kind).name} constraint; only "
                             "connect and weld constraints are contacts")
        data = np.asarray(m.eq_data[e], float)
        sites = int(m.eq_objtype[e]) == int(Obj.mjOBJ_SITE)
        objtype = Obj.mjOBJ_SITE if sites else Obj.mjOBJ_BODY
        t, o = name(objtype, m.eq_obj1id[e]), name(objtype, m.eq_obj2id[e])
        if not sites and int(m.eq_obj2id[e]) == 0:
            o = None  # the world body
        if kind == int(Eq.mjEQ_CONNECT):
            offset = np.zeros(3) if sites else data[0:3]
            pose = (np.eye(3), np.zeros(3) if sites else data[3:6])
        else:
            offset = np.zeros(3)
            if sites:
                pose = (np.eye(3), np.zeros(3))
            else:  # relpose: body2's pose in body1's frame; held: body1's in body2's
                R = np.asarray(spatial.quat_to_matrix(data[6:10]))
                pose = (R.T, -R.T @ data[3:6])
        if (kp is None or kd is None) and (m.eq_solref[e] <= 0).any():
            raise ValueError(f"mujoco_equalities: {what!r} has a direct solref "
                             f"{m.eq_solref[e].tolist()}; pass kp and kd")
        timeconst, dampratio = (float(x) for x in m.eq_solref[e])
        gains.append((1.0 / (timeconst * dampratio) ** 2, 2.0 / timeconst))
        targets.append(t)
        types.append(3 if kind == int(Eq.mjEQ_CONNECT) else 6)
        others.append(o)
        offsets.append(offset)
        held.append(pose)
        active.append(bool(m.eq_active0[e]))
    if not targets:
        raise ValueError("mujoco_equalities: the MuJoCo model has no equality constraint")
    dtype = model.dtype
    cs = contacts(model, targets, types, references, others=others,
                  offsets=np.stack(offsets), active=np.asarray(active),
                  kp=np.asarray([g[0] for g in gains]) if kp is None else kp,
                  kd=np.asarray([g[1] for g in gains]) if kd is None else kd)
    return cs.replace(rotation=jnp.asarray(np.stack([R for R, _ in held]), dtype),
                      translation=jnp.asarray(np.stack([p for _, p in held]), dtype))


def _frame_placement(model, Xw, target, offset):
    """X_world_target (R, p) of a target (with an offset) from the world transforms; the
    identity for ``target = None`` (the world)."""
    dtype = Xw[0].dtype
    if target is None:
        return jnp.eye(3, dtype=dtype), jnp.zeros(3, dtype)
    return _target_pose(model, Xw, target, offset)[1]


def target_placement(model: Model, q, target: str):
    """(R (3, 3), p (3,)): the world placement of ``target`` at ``q``."""
    _, _, X_wt = _target_motion(model, q, jnp.zeros(model.nv, model.dtype),
                                jnp.zeros(model.nv, model.dtype), target, None)
    return X_wt


def _quaternion(R):
    """Unit quaternion (w, x, y, z) of a rotation matrix, traceable (Shepperd's method: the
    branch of the largest of 1 + trace and the diagonal terms)."""
    t = jnp.trace(R)
    d = jnp.diagonal(R)
    cands = jnp.stack([
        jnp.stack([1 + t, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]),
        jnp.stack([R[2, 1] - R[1, 2], 1 + 2 * d[0] - t, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]]),
        jnp.stack([R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 + 2 * d[1] - t, R[1, 2] + R[2, 1]]),
        jnp.stack([R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 + 2 * d[2] - t]),
    ])
    k = jnp.argmax(jnp.stack([t, d[0], d[1], d[2]]))
    quat = cands[k]
    return quat / jnp.linalg.norm(quat)


def _log6(R, p):
    """Pinocchio's ``log6`` of (R, p) in jaxdyn's order ``[angular; linear]`` (6,)."""
    w = spatial.quat_log(_quaternion(R))
    theta_sq = jnp.dot(w, w)
    small = theta_sq < 1e-8
    t = jnp.sqrt(jnp.where(small, 1.0, theta_sq))
    # V^-1 = 1 - [w]/2 + c [w]^2, c = (1 - t sin t / (2 (1 - cos t))) / t^2 (1/12 at t = 0)
    c = jnp.where(small, 1.0 / 12.0 + theta_sq / 720.0,
                  (1.0 - t * jnp.sin(t) / (2.0 * (1.0 - jnp.cos(t)))) / jnp.where(small, 1.0,
                                                                                theta_sq))
    v = p - 0.5 * spatial.cross(w, p) + c * spatial.cross(w, spatial.cross(w, p))
    return jnp.concatenate([w, v])


def _frames(model, contacts, k, kin):
    """``((b1, X_wc1), (b2, X_wc2))`` of contact k in ``kin``'s frame: c1 its target (with its
    offset) on body b1, c2 the placement it is held at in its other's body b2 (-1: the
    world)."""
    dtype = kin.R.dtype
    held = (contacts.rotation[k].astype(dtype), contacts.translation[k].astype(dtype))
    Xw = (kin.R, kin.p)
    b1, _, X_b1c1 = _target_pose(model, Xw, contacts.targets[k],
                                 contacts.offset[k].astype(dtype))
    if contacts.others[k] is None:
        b2, X_b2c2 = -1, held
    else:
        b2, _, X_b2o = _target_pose(model, Xw, contacts.others[k], None)
        X_b2c2 = spatial.compose(X_b2o, held)
    return (b1, KD.placement(kin, b1, X_b1c1)), (b2, KD.placement(kin, b2, X_b2c2))


def _rates(contacts, k, X1, V1, A1, X2, V2, A2):
    """``(velocity, acceleration)`` (d,) each of contact k (module notes) from its frames'
    placements ``X1``, ``X2`` and their bodies' world twists ``V`` and spatial accelerations
    ``A`` (zero for the world): ``velocity = Jc qd``, the relative twist in the contact's
    reference, and ``acceleration = Jc qdd + gamma``, its derivative minus the Baumgarte term.
    As Pinocchio's ``getConstraintJacobian`` and the drift of ``constraintDynamics``:
    velocities relative, c1 minus c2, in c1's coordinates (``"local"``) or world axes at c1;
    a point's acceleration is its classical one. Linear in ``(V, A)`` at fixed placements
    but for ``kp``, ``kd`` and the classical and ``"local"`` terms, so ``Jc``'s rows are the
    velocity at ``V = S_j``."""
    d, ref = contacts.types[k], contacts.references[k]
    dtype = X1[0].dtype
    kp, kd = contacts.kp[k].astype(dtype), contacts.kd[k].astype(dtype)
    V1, A1 = spatial.motion_to_child(X1, V1), spatial.motion_to_child(X1, A1)
    V2, A2 = spatial.motion_to_child(X2, V2), spatial.motion_to_child(X2, A2)
    (R1, p1), (R2, p2) = X1, X2
    R1t = spatial.transpose(R1)
    R_rel, p_rel = spatial.matmul(R1t, R2), spatial.matvec(R1t, p2 - p1)
    if d == 3:
        rotate = lambda x: spatial.matvec(R_rel, x)
        classical = lambda V, A: A[3:] + spatial.cross(V[:3], V[3:])
        velocity = V1[3:] - rotate(V2[3:])
        acceleration = (classical(V1, A1) - rotate(classical(V2, A2))
                        - (kp * p_rel - kd * velocity))       # - (-kp e - kd edot)
        if ref == "local_world_aligned":
            return spatial.matvec(R1, velocity), spatial.matvec(R1, acceleration)
        return velocity, acceleration
    to_c1 = lambda m: spatial.motion_to_parent((R_rel, p_rel), m)   # c2 coordinates -> c1
    V2_c1 = to_c1(V2)
    velocity = V1 - V2_c1
    acceleration = A1 - to_c1(A2)
    if ref == "local":
        acceleration = acceleration + spatial.cross_motion(velocity, V2_c1)
    acceleration = acceleration - (kp * _log6(R_rel, p_rel) - kd * velocity)  # e = -log6
    if ref == "local_world_aligned":
        both = lambda x: jnp.concatenate([spatial.matvec(R1, x[:3]), spatial.matvec(R1, x[3:])])
        return both(velocity), both(acceleration)
    return velocity, acceleration


def _body_motion(kin, b):
    """(V, A) world twist and acceleration of body ``b`` (zero for the world, ``b < 0``)."""
    if b < 0:
        zero = jnp.zeros(6, kin.v.dtype)
        return zero, zero
    return kin.v[b], kin.a[b]


def _one_row_block(model, contacts, k, kin):
    """``(Jc rows (d, nv), rate (d,))`` of contact k (``_contact_rows``)."""
    support = jnp.asarray(tree.dof_support(model), kin.S.dtype)
    (b1, X1), (b2, X2) = _frames(model, contacts, k, kin)
    moves = lambda b: support[:, b][:, None] if b >= 0 else jnp.zeros_like(support[:, :1])
    velocity = lambda V1, V2: _rates(contacts, k, X1, V1, V1, X2, V2, V2)[0]
    J = jax.vmap(velocity)(moves(b1) * kin.S, moves(b2) * kin.S).T
    return J, _rates(contacts, k, X1, *_body_motion(kin, b1), X2, *_body_motion(kin, b2))[1]


def _contact_rows(model, contacts, kin):
    """``(Jc (m, nv), rates (m,))`` from one kinematics pass: ``rates`` the contacts'
    ``acceleration`` (``_rates``) at ``kin``'s accelerations (``gamma`` at ``qdd = 0``)."""
    parts = [_one_row_block(model, contacts, k, kin) for k in range(len(contacts.targets))]
    return jnp.concatenate([J for J, _ in parts]), jnp.concatenate([r for _, r in parts])


def _stacked(model, q, qd, contacts):
    """(Jc (m, nv), gamma (m,)): one kinematics pass for every contact."""
    q, qd = check_state(model, q=q, qd=qd)
    kin = KD.kinematics_pass(model, q, qd, jnp.zeros_like(qd), centred=True)
    return _contact_rows(model, contacts, kin)


@jax.jit
@compute.scoped
def contact_jacobian(model: Model, q, contacts: Contacts):
    """``Jc(q)`` (m, nv): the contacts' rows of ``frame_jacobian`` in their references (3-D:
    the linear rows), active or not."""
    return _stacked(model, q, jnp.zeros(model.nv, jnp.result_type(q, model.dtype)),
                    contacts)[0]


@jax.jit
@compute.scoped
def contact_drift(model: Model, q, qd, contacts: Contacts):
    """``gamma(q, qd)`` (m,): a held contact obeys ``Jc qdd + gamma = 0`` (module notes)."""
    return _stacked(model, q, qd, contacts)[1]


def _factor(model, M):
    """``M = L^T L`` by the tree's sparse factorisation (``jaxdyn.linalg.TreeFactor``: plain
    JAX, no LAPACK, whose batched factor under ``jax.jacfwd`` and ``jax.vmap`` hung on its
    second call, docs/notes/contacts.md; and unlike a dense Cholesky it walks the tree)."""
    return linalg.TreeFactor(M, tree.dof_parents(model))


#: The proximal iterations of the Delassus solve, by dtype: the relative regularisation mu
#: (of the mean diagonal) and the iteration count (module notes).
PROXIMAL = {np.dtype(np.float32): (1e-4, 8), np.dtype(np.float64): (1e-9, 4)}


def _delassus_solve(D, rhs):
    """``lam`` with ``D lam = rhs`` for D (m, m) symmetric positive SEMI-definite, by proximal
    iterations ``(D + mu) lam_(k+1) = rhs + mu lam_k`` from ``lam_0 = 0`` (Pinocchio's
    ``ProximalSettings``): one factor of ``D + mu`` (``linalg.TreeFactor`` of a chain, a
    dense factor unrolled), which exists when D is singular (redundant contacts), where they
    converge to the least-norm solution; otherwise to ``D^-1 rhs``, each iteration shrinking
    the error by ``mu / (sigma + mu)`` for every eigenvalue sigma of D. Linear in ``rhs``, so
    tangents take the same solve."""
    mu_rel, iterations = PROXIMAL.get(np.dtype(D.dtype), PROXIMAL[np.dtype(np.float64)])
    m = D.shape[0]
    mu = mu_rel * jnp.trace(D) / m
    F = linalg.TreeFactor(D + mu * jnp.eye(m, dtype=D.dtype), linalg.chain(m))
    lam = F.solve(rhs)
    for _ in range(iterations - 1):
        lam = F.solve(rhs + mu * lam)
    return lam


def _masked(contacts, J, damping):
    """J with inactive rows zeroed, and a function D -> the Delassus matrix to factor."""
    rows = contacts.rows_active()
    J = jnp.where(rows[:, None], J, 0.0)
    m = J.shape[0]
    eye = jnp.eye(m, dtype=J.dtype)
    both = rows[:, None] & rows[None, :]
    return J, rows, lambda D: jnp.where(both, D + damping * eye, eye)


@jax.jit
@cores.spread_batch
@compute.scoped
def constrained_forward_dynamics(model: Model, q, qd, tau, contacts: Contacts, damping=0.0):
    """``(qdd (nv,), lam (m,))`` with ``M qdd + h = tau + Jc^T lam`` and ``Jc qdd + gamma = 0``
    for the active contacts (``lam`` = 0 for the others); Pinocchio's ``constraintDynamics``
    (and ``forwardDynamics(model, data, q, v, tau, J, gamma, damping)``).

    ``qdd = a0 + M^-1 Jc^T lam`` with ``a0 = M^-1 (tau - h)`` (``forward_dynamics``) and
    ``(Jc M^-1 Jc^T + damping) lam = -(gamma + Jc a0)``, so no active contact gives
    ``forward_dynamics`` (to rounding) and ``lam = 0``. M (CRBA) is factored once as
    ``L^T L`` with the tree's sparsity (``jaxdyn.linalg.TreeFactor``), for ``a0`` and the
    Delassus matrix ``(L^-T Jc^T)^T (L^-T Jc^T)``, as Pinocchio's ``constraintDynamics`` does
    with its sparse contact Cholesky.

    Derivatives (in the state, ``tau``, the model's and the contacts' numbers) are those of
    the implicit function: the tangents of the residuals ``ID(q, qd, qdd) - tau - Jc^T lam``
    and ``Jc qdd + gamma + damping lam`` (forward mode of the RNEA and of the contact
    kinematics) solved with the same Delassus factor, as Pinocchio's
    ``computeConstraintDynamicsDerivatives`` builds them from the RNEA derivatives."""
    return _constrained_implicit(model, q, qd, tau, contacts, damping)


def _constrained(model, q, qd, tau, contacts, damping):
    """``(qdd, lam)`` by the CRBA, the RNEA's bias and one sparse factor of M shared by the
    unconstrained accelerations and the Delassus matrix (docs/contacts.md, "How it is
    solved")."""
    M = mass_matrix(model, q)
    F = _factor(model, M)
    a0 = F.solve(tau - bias_forces(model, q, qd))
    return _constrain_factored(model, q, qd, a0, F, contacts, damping)


def constrain(model: Model, q, qd, a0, M, contacts: Contacts, damping=0.0):
    """``(qdd, lam)`` of the contacts from the unconstrained accelerations ``a0`` (nv,) of an
    inertia ``M`` (nv, nv) with the tree's sparsity: ``M qdd = M a0 + Jc^T lam``,
    ``Jc qdd + gamma + damping lam = 0`` on the active contacts. ``constrained_forward_dynamics``
    is this with ``forward_dynamics`` and ``mass_matrix``; ``jaxdyn.step`` passes MuJoCo's
    implicitly damped ``M + dt D``. Derivatives: JAX's through the solves."""
    return _constrain_factored(model, q, qd, a0, _factor(model, M), contacts, damping)


def _constrain_factored(model, q, qd, a0, F, contacts, damping):
    """``constrain`` with M's factor ``F``: ``Y = L^-T Jc^T``, the Delassus matrix ``Y^T Y``,
    ``qdd = a0 + L^-1 Y lam``."""
    J, gamma = _stacked(model, q, qd, contacts)
    J, rows, delassus = _masked(contacts, J, damping)
    Y = F.half(J.T)
    rhs = jnp.where(rows, -(gamma + J @ a0), 0.0)
    lam = _delassus_solve(delassus(Y.T @ Y), rhs)
    return a0 + F.finish(Y @ lam), lam


@jax.custom_jvp
def _constrained_implicit(model, q, qd, tau, contacts, damping):
    return _constrained(model, q, qd, tau, contacts, damping)


@functools.partial(_constrained_implicit.defjvp, symbolic_zeros=True)
def _constrained_implicit_jvp(primals, tangents):
    model, q, qd, tau, contacts, damping = primals
    qdd, lam = _constrained(*primals)
    dense = jax.tree_util.tree_map(cores.dense_tangent, primals, tangents,
                                   is_leaf=lambda t: t is None)

    def residuals(model, q, qd, tau, contacts, damping):
        J, gamma = _stacked(model, q, qd, contacts)
        J, rows, _ = _masked(contacts, J, damping)
        r1 = inverse_dynamics(model, q, qd, qdd) - tau - J.T @ lam
        r2 = jnp.where(rows, J @ qdd + gamma + damping * lam, 0.0)
        return r1, r2

    _, (dr1, dr2) = jax.jvp(residuals, primals, dense)
    return (qdd, lam), _implicit_tangents(model, q, contacts, damping, dr1, dr2)


def _implicit_tangents(model, q, contacts, damping, dr1, dr2):
    """``(dx, dlam)`` solving ``[[M, -Jc^T], [Jc, damping]] [dx; dlam] = -[dr1; dr2]``
    (inactive rows: ``dlam = 0``): the implicit-function tangents of the constrained
    dynamics (x = qdd) and of impacts (x = qd_plus)."""
    J = contact_jacobian(model, q, contacts)
    J, rows, delassus = _masked(contacts, J, damping)
    F = _factor(model, mass_matrix(model, q))
    Y = F.half(J.T)
    Minv_dr1 = F.solve(-dr1)  # apart: the tangents' part must stay linear
    dlam = _delassus_solve(delassus(Y.T @ Y), jnp.where(rows, -dr2 - J @ Minv_dr1, 0.0))
    return Minv_dr1 + F.finish(Y @ dlam), dlam


@jax.jit
@cores.spread_batch
@compute.scoped
def impulse_dynamics(model: Model, q, qd_minus, contacts: Contacts, restitution=0.0,
                     damping=0.0):
    """``(qd_plus (nv,), impulse (m,))`` of an impact: ``M (qd_plus - qd_minus) = Jc^T
    impulse`` and ``Jc qd_plus = -restitution Jc qd_minus`` on the active contacts
    (Pinocchio's ``impulseDynamics``). Derivatives: the implicit function theorem on
    ``M (qd_plus - qd_minus) - Jc^T impulse`` and ``Jc (qd_plus + restitution qd_minus) +
    damping impulse`` (as ``constrained_forward_dynamics``)."""
    return _impulse_implicit(model, q, qd_minus, contacts, restitution, damping)


def _impulse(model, q, qd_minus, contacts, restitution, damping):
    J = contact_jacobian(model, q, contacts)
    J, rows, delassus = _masked(contacts, J, damping)
    F = _factor(model, mass_matrix(model, q))
    Y = F.half(J.T)
    rhs = jnp.where(rows, -(1.0 + restitution) * (J @ qd_minus), 0.0)
    impulse = _delassus_solve(delassus(Y.T @ Y), rhs)
    return qd_minus + F.finish(Y @ impulse), impulse


@jax.custom_jvp
def _impulse_implicit(model, q, qd_minus, contacts, restitution, damping):
    return _impulse(model, q, qd_minus, contacts, restitution, damping)


@functools.partial(_impulse_implicit.defjvp, symbolic_zeros=True)
def _impulse_implicit_jvp(primals, tangents):
    model, q, qd_minus, contacts, restitution, damping = primals
    qd_plus, impulse = _impulse(*primals)
    dense = jax.tree_util.tree_map(cores.dense_tangent, primals, tangents,
                                   is_leaf=lambda t: t is None)

    def residuals(model, q, qd_minus, contacts, restitution, damping):
        J = contact_jacobian(model, q, contacts)
        J, rows, _ = _masked(contacts, J, damping)
        r1 = mass_matrix(model, q) @ (qd_plus - qd_minus) - J.T @ impulse
        r2 = jnp.where(rows, J @ (qd_plus + restitution * qd_minus) + damping * impulse, 0.0)
        return r1, r2

    _, (dr1, dr2) = jax.jvp(residuals, primals, dense)
    return (qd_plus, impulse), _implicit_tangents(model, q, contacts, damping, dr1, dr2)


def _contact_partials(model, kin, contacts, rows, force, rate="acceleration"):
    """The contact terms of the constrained dynamics' derivatives, from the analytical
    kinematics derivatives (``jaxdyn.kinematics_derivatives``) at ``kin`` (centred; its
    velocities and accelerations those ``rate`` is taken at):

    * ``d(Jc^T force)/dq`` (nv, nv): ``Jc^T force = S^T F`` with ``F_j`` (nv, 6) the world
      wrenches ``W`` of the contacts dof j moves, so column j is ``S_j . (S_j' x* F_j')`` (for
      the dofs j' that j moves: ``dS_j'/dq_j = S_j x S_j'``) plus ``S_j' . dF_j'/dq_j``;
    * ``d rate/dq`` and ``d rate/dqd`` (m, nv) of the active rows of ``rate``, the contacts'
      ``"acceleration"`` (``Jc qdd + gamma``) or ``"velocity"`` (``Jc qd``).

    Each is the jvp of one contact's small function of its two frames along every dof's
    tangent (``_one_contact_partials``), no pass over the tree."""
    S = kin.S
    bodies = tuple(sorted({b for k in range(len(contacts.targets))
                           for b, _ in _frames(model, contacts, k, kin) if b >= 0}))
    tangents = KD.body_tangents(model, kin, bodies) if bodies else None
    force = jnp.where(rows, force, 0.0)
    starts = np.cumsum((0,) + contacts.types)
    parts = [_one_contact_partials(model, kin, contacts, k, force[starts[k]:starts[k + 1]],
                                   rate, bodies, tangents)
             for k in range(len(contacts.targets))]
    F = sum(p[0] for p in parts)
    Y = jax.vmap(spatial.cross_force)(S, F)                       # S_j' x* F_j'
    ancestry = jnp.asarray(tree.dof_ancestry(model).T, S.dtype)  # [j', j]: j moves j'
    dJtf_dq = ancestry * (Y @ S.T) + sum(p[1] for p in parts)
    d_rate_dq = jnp.where(rows[:, None], jnp.concatenate([p[2] for p in parts]), 0.0)
    d_rate_dqd = jnp.where(rows[:, None], jnp.concatenate([p[3] for p in parts]), 0.0)
    return dJtf_dq, d_rate_dq, d_rate_dqd


def _side_tangents(kin, b, X, bodies, tangents):
    """Tangents along every dof of a contact side on body ``b`` at placement ``X``:
    ``((dR, dp), (dv_dq, da_dq, dv_dqd, da_dqd))``, leading axis nv (zero for the world)."""
    nv = kin.S.shape[0]
    if b < 0:
        zero = jnp.zeros((nv, 6), kin.S.dtype)
        return (jnp.zeros((nv, 3, 3), zero.dtype), jnp.zeros((nv, 3), zero.dtype)), (zero,) * 4
    dX, *motion = (t[:, bodies.index(b)] for t in tangents)
    return jax.vmap(KD.placement_tangent, in_axes=(None, 0))(X, dX), tuple(motion)


def _one_contact_partials(model, kin, contacts, k, lam, rate, bodies, tangents):
    """Contact k's share of ``_contact_partials``: ``(F (nv, 6), S_j' . dF_j'/dq_j (nv, nv),
    d rate/dq (d, nv), d rate/dqd (d, nv))``."""
    dtype = kin.S.dtype
    support = np.asarray(tree.dof_support(model))
    (b1, X1), (b2, X2) = _frames(model, contacts, k, kin)
    (dR1, dp1), (dv1, da1, dvd1, dad1) = _side_tangents(kin, b1, X1, bodies, tangents)
    (dR2, dp2), (dv2, da2, dvd2, dad2) = _side_tangents(kin, b2, X2, bodies, tangents)

    def wrenches(R1, p1, R2, p2):
        """The world wrenches (6,) on body 1 and body 2 whose power on their twists is
        ``lam . velocity``."""
        def power(V1, V2):
            return jnp.dot(lam, _rates(contacts, k, (R1, p1), V1, V1, (R2, p2), V2, V2)[0])
        return jax.grad(power, argnums=(0, 1))(jnp.zeros(6, dtype), jnp.zeros(6, dtype))

    placements = (X1[0], X1[1], X2[0], X2[1])
    W = wrenches(*placements)
    dW = KD.along(wrenches, placements, (dR1, dp1, dR2, dp2))          # (nv, 6) each
    F = jnp.zeros((model.nv, 6), dtype)
    S_dF = jnp.zeros((model.nv, model.nv), dtype)
    for b, W_s, dW_s in ((b1, W[0], dW[0]), (b2, W[1], dW[1])):
        if b >= 0:
            m = jnp.asarray(support[:, b], dtype)[:, None]
            F = F + m * W_s
            S_dF = S_dF + m * (kin.S @ dW_s.T)

    which = 0 if rate == "velocity" else 1

    def rates(R1, p1, V1, A1, R2, p2, V2, A2):
        return _rates(contacts, k, (R1, p1), V1, A1, (R2, p2), V2, A2)[which]

    primals = (X1[0], X1[1], *_body_motion(kin, b1), X2[0], X2[1], *_body_motion(kin, b2))
    zR, zp = jnp.zeros_like(dR1), jnp.zeros_like(dp1)
    d_dq = KD.along(rates, primals, (dR1, dp1, dv1, da1, dR2, dp2, dv2, da2)).T
    d_dqd = KD.along(rates, primals, (zR, zp, dvd1, dad1, zR, zp, dvd2, dad2)).T
    return F, S_dF, d_dq, d_dqd


def _kkt_solve(F, J, rows, delassus, r1, r2):
    """``(dx (nv, k), dlam (m, k))`` solving ``[[M, -Jc^T], [Jc, damping]] [dx; dlam] =
    -[r1; r2]`` on the active rows (inactive: ``dlam = 0``), with M's factor ``F`` and one
    factor of the Delassus matrix: with ``Y = L^-T Jc^T`` and ``z = -L^-T r1``,
    ``Jc M^-1 r1 = -Y^T z``, so ``dlam = D^-1 (-r2 - Y^T z)`` and ``dx = L^-1 (z + Y dlam)``:
    one half solve and one finish for all columns."""
    m = J.shape[0]
    half = F.half(jnp.concatenate([J.T, -r1], axis=1))
    Y, z = half[:, :m], half[:, m:]
    dlam = _delassus_solve(delassus(Y.T @ Y), jnp.where(rows[:, None], -r2 - Y.T @ z, 0.0))
    return F.finish(z + Y @ dlam), dlam


@jax.jit
@cores.spread_batch
@compute.scoped
def constrained_forward_dynamics_derivatives(model: Model, q, qd, tau, contacts: Contacts,
                                             damping=0.0):
    """Partial derivatives of ``(qdd, lam) = constrained_forward_dynamics(model, q, qd, tau,
    contacts, damping)`` (Pinocchio's ``computeConstraintDynamicsDerivatives``).

    Returns:
        ``(dqdd_dq, dqdd_dqd, dqdd_dtau)``, each (nv, nv), and ``(dlam_dq, dlam_dqd,
        dlam_dtau)``, each (m, nv) (zero rows for inactive contacts), as one 6-tuple in
        Pinocchio's order; ``d/dq`` in the tangent space of ``q`` (``jaxdyn.derivatives``).

    The implicit function theorem on ``ID(q, qd, qdd) - tau - Jc^T lam = 0`` and
    ``Jc qdd + gamma + damping lam = 0``: the RNEA's analytical derivatives
    (``computeRNEADerivatives``), forward mode of the contact kinematics for
    ``d(Jc^T lam)/dq`` and ``d(Jc qdd + gamma)/d(q, qd)``, and one KKT solve with the factors
    of M and of the Delassus matrix for all ``3 nv`` columns."""
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    qdd, lam = _constrained(model, q, qd, tau, contacts, damping)
    dID_dq, dID_dqd, M = _rnea_partials(model, q, qd, qdd, None)
    kin = KD.kinematics_pass(model, q, qd, qdd, centred=True)
    J, _ = _contact_rows(model, contacts, kin)
    J, rows, delassus = _masked(contacts, J, damping)
    dJtl_dq, dacc_dq, dacc_dqd = _contact_partials(model, kin, contacts, rows, lam)
    nv, m = model.nv, J.shape[0]
    eye = jnp.eye(nv, dtype=M.dtype)
    r1 = jnp.concatenate([dID_dq - dJtl_dq, dID_dqd, -eye], axis=1)
    r2 = jnp.concatenate([dacc_dq, dacc_dqd, jnp.zeros((m, nv), M.dtype)], axis=1)
    dqdd, dlam = _kkt_solve(_factor(model, M), J, rows, delassus, r1, r2)
    return (dqdd[:, :nv], dqdd[:, nv:2 * nv], dqdd[:, 2 * nv:],
            dlam[:, :nv], dlam[:, nv:2 * nv], dlam[:, 2 * nv:])


@jax.jit
@cores.spread_batch
@compute.scoped
def impulse_dynamics_derivatives(model: Model, q, qd_minus, contacts: Contacts,
                                 restitution=0.0, damping=0.0):
    """Partial derivatives of ``(qd_plus, impulse) = impulse_dynamics(model, q, qd_minus,
    contacts, restitution, damping)`` (Pinocchio's ``computeImpulseDynamicsDerivatives``).

    Returns:
        ``(dqd_plus_dq, dqd_plus_dqd_minus)``, each (nv, nv), and ``(dimpulse_dq,
        dimpulse_dqd_minus)``, each (m, nv), as one 4-tuple; ``d/dq`` in the tangent space.

    The implicit function theorem on ``M(q) (qd_plus - qd_minus) - Jc^T impulse = 0`` and
    ``Jc (qd_plus + restitution qd_minus) + damping impulse = 0``: ``d(M dv)/dq`` is the
    RNEA's analytical derivative at zero velocity and gravity (acceleration ``dv``), then one
    KKT solve for all ``2 nv`` columns."""
    q, qd_minus = check_state(model, q=q, qd=qd_minus)
    qd_plus, impulse = impulse_dynamics(model, q, qd_minus, contacts, restitution, damping)
    weightless = model.replace(gravity=jnp.zeros_like(model.gravity))
    zero = jnp.zeros_like(qd_minus)
    dMdv_dq, _, M = _rnea_partials(weightless, q, zero, qd_plus - qd_minus, None)
    kin = KD.kinematics_pass(model, q, qd_plus + restitution * qd_minus, zero, centred=True)
    J, _ = _contact_rows(model, contacts, kin)
    J, rows, delassus = _masked(contacts, J, damping)
    dJti_dq, dvel_dq, _ = _contact_partials(model, kin, contacts, rows, impulse, "velocity")
    r1 = jnp.concatenate([dMdv_dq - dJti_dq, -M], axis=1)
    r2 = jnp.concatenate([dvel_dq, restitution * J], axis=1)
    dv, dimpulse = _kkt_solve(_factor(model, M), J, rows, delassus, r1, r2)
    nv = model.nv
    return dv[:, :nv], dv[:, nv:], dimpulse[:, :nv], dimpulse[:, nv:]


@jax.jit
@cores.spread_batch
@compute.scoped
def kkt_inverse(model: Model, q, contacts: Contacts, damping=0.0):
    """Inverse (nv + m, nv + m) of the KKT matrix ``[[M, Jc^T], [Jc, -damping]]`` of the active
    contacts (Pinocchio's ``computeKKTContactDynamicMatrixInverse``). An inactive contact's
    rows and columns are those of a ``-1`` on the diagonal, so the blocks keep their shape."""
    J = contact_jacobian(model, q, contacts)
    J, rows, delassus = _masked(contacts, J, damping)
    M = mass_matrix(model, q)
    Minv = _factor(model, M).solve(jnp.eye(model.nv, dtype=M.dtype))
    Minv_Jt = Minv @ J.T
    Dinv = _delassus_solve(delassus(J @ Minv_Jt), jnp.eye(J.shape[0], dtype=M.dtype))
    top_left = Minv - Minv_Jt @ Dinv @ Minv_Jt.T
    top_right = Minv_Jt @ Dinv
    return jnp.block([[top_left, top_right], [top_right.T, -Dinv]])
