"""The batched kernels: RNEA, CRBA and ABA on scalars, walked as chains.

These are the bodies of ``inverse_dynamics`` (and the bias, gravity and Coriolis forces),
``mass_matrix`` and ``forward_dynamics`` for every model whose joints are 1-dof
(revolute, continuous, prismatic) with optional free-joint roots: ``supports(model)``. (Models
with ball joints, or free joints below another body, use ``jaxdyn.dynamics``' general
kernels.) They take ONE configuration like every kernel; the speed comes under ``jax.vmap``:

* arithmetic on scalars (``jaxdyn.soa``), so each operation is elementwise on the batch;
* the tree is walked as chains laid end to end in ONE ``lax.scan`` per pass, carrying only
  the previous body's state and a small stash for branch points (``jaxdyn.chains``), so the
  program does not grow with bodies or branches;
* every 1-dof joint is one step: a revolute joint rotates by ``q`` about its axis, a
  prismatic one translates along it, chosen by constant per-body flags (``rev``, ``pri``), so
  mixed chains stay one scan. The rotation ``R0 Rj(q)`` is Rodrigues'
  ``R0 + s R0 [a]x + (1 - c) R0 [a]x^2`` with the three matrices precomputed from the model.

Local names follow Featherstone as in ``jaxdyn.dynamics``: ``X = (R, p)`` the body's pose in
its parent (``X_parent_body``), ``S = (s_ang, s_lin)`` the motion subspace, ``v``/``a`` body
twist/acceleration, ``f`` wrench, ``IA``/``pA`` articulated inertia/bias force, ``U = IA S``,
``D = S^T U``, ``u = tau - S^T pA``. Every spatial quantity is in its body's frame.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .. import chains, soa, spatial, tree
from ..model import PRISMATIC, Model


def supports(model: Model) -> bool:
    """Whether these kernels take ``model`` (1-dof joints and free-joint roots only)."""
    return chains.supports(model.parents, model.joint_types)


def _plan(model: Model) -> chains.Plan:
    return chains.plan(model.parents, model.joint_types)


# ---- model data per slot (no state: computed once per call, not per configuration) -------


def _joint_data(model: Model, p: chains.Plan, dtype):
    """Per slot: (R0, R0 [a]x, R0 [a]x^2, p0, R0 a, flags, S) of the joint."""
    R0 = p.bodies(model.joint_rotation.astype(dtype))
    a = p.bodies(model.joint_axis.astype(dtype))
    skew = jax.vmap(spatial.skew)(a)
    K1 = R0 @ skew
    K2 = K1 @ skew
    R0a = jnp.einsum("bij,bj->bi", R0, a)
    pri = np.array([model.joint_types[b] == PRISMATIC for b in p.slot_body], dtype=bool)
    rev = ~pri
    return dict(R0=soa.from_matrix(R0), K1=soa.from_matrix(K1), K2=soa.from_matrix(K2),
                p0=soa.from_array(p.bodies(model.joint_translation.astype(dtype))),
                R0a=soa.from_array(R0a), rev=jnp.asarray(rev, dtype),
                pri=jnp.asarray(pri, dtype),
                S=(soa.from_array(jnp.where(pri[:, None], 0.0, a)),
                   soa.from_array(jnp.where(pri[:, None], a, 0.0))))


def _inertias(model: Model, dtype, p: chains.Plan | None = None, body: int | None = None):
    """Rigid-body inertias ``(m, h, I_o)`` about the body frame origins: of every slot of
    ``p``, or of one ``body``."""
    pick = (lambda a: a[body]) if p is None else p.bodies
    return soa.body_inertia(pick(model.mass.astype(dtype)),
                            soa.from_array(pick(model.com.astype(dtype))),
                            soa.from_matrix(pick(model.inertia.astype(dtype))))


def _pose(j, q):
    """``X_parent_body = (R, p)`` of one 1-dof body at its coordinate ``q``."""
    angle = j["rev"] * q
    c, s = jnp.cos(angle), jnp.sin(angle)
    R = tuple(r0 + s * k1 + (1 - c) * k2 for r0, k1, k2 in zip(j["R0"], j["K1"], j["K2"]))
    return R, soa.add(j["p0"], soa.scale(j["pri"] * q, j["R0a"]))


def _free_pose(model: Model, b: int, q):
    """``X_parent_body`` of free root ``b``: placement composed with (position, quaternion)."""
    o = model.q_offsets[b]
    Rj = spatial.quat_to_matrix(q[o + 3:o + 7])
    R0 = model.joint_rotation[b].astype(q.dtype)
    p0 = model.joint_translation[b].astype(q.dtype)
    return soa.from_matrix(R0 @ Rj), soa.from_array(R0 @ q[o:o + 3] + p0)


def _free_motion(x, b, model):
    """A free root's 6 velocity entries of the (nv,) ``x`` as a motion vector."""
    o = model.v_offsets[b]
    return tuple(x[o:o + 3]), tuple(x[o + 3:o + 6])


def _zero_motion(dtype):
    z = jnp.zeros((), dtype)
    return (z, z, z), (z, z, z)


def _world_acceleration(model: Model, dtype, gravity=None):
    """The world's spatial acceleration that stands in for gravity: ``(0, -g)``."""
    g = (model.gravity if gravity is None else gravity).astype(dtype)
    z = jnp.zeros((), dtype)
    return (z, z, z), (-g[0], -g[1], -g[2])


def _external(f_ext, dtype, p: chains.Plan | None = None, body: int | None = None):
    """External wrenches of every slot or of one ``body``."""
    f = (f_ext[body] if p is None else p.bodies(f_ext)).astype(dtype)
    return soa.from_array(f[..., :3]), soa.from_array(f[..., 3:])


def _dof_order(model: Model, p: chains.Plan) -> np.ndarray:
    """Index of each dof in ``concat(free roots' 6 dofs..., slots)``."""
    index = np.zeros(model.nv, dtype=np.int32)
    for k, b in enumerate(p.free):
        o = model.v_offsets[b]
        index[o:o + 6] = 6 * k + np.arange(6)
    for b, s in p.slot_of.items():
        index[model.v_offsets[b]] = 6 * len(p.free) + s
    return index


def _gather_dofs(model, p, free_parts, chain_part):
    """(nv,) from free roots' 6-vectors (lists of 6 scalars) and a per-slot array."""
    parts = [jnp.stack(f) for f in free_parts]
    if chain_part is not None:
        parts.append(chain_part)
    return jnp.concatenate(parts)[_dof_order(model, p)]


def _stack_dofs(model, p, free_parts, chain_part):
    """(nv, 6) in dof order from per-dof motions: each free root's (6,)-shaped one and the
    per-slot one ((n,) components)."""
    parts = list(free_parts) + ([] if chain_part is None else [chain_part])
    comps = [jnp.concatenate([m[h][e] for m in parts]) for h in range(2) for e in range(3)]
    return jnp.stack(comps, -1)[_dof_order(model, p)]


def _chain_state(model: Model, p: chains.Plan, x):
    """The 1-dof bodies' entries of a velocity-space (nv,) vector, per slot."""
    return p.take(x, model.v_offsets)


def _chain_q(model: Model, p: chains.Plan, q):
    """The 1-dof bodies' coordinates of ``q`` (nq,), per slot."""
    return p.take(q, model.q_offsets)


# ---- RNEA ----------------------------------------------------------------------------------


def rnea(model: Model, q, qd, qdd, f_ext=None, gravity=None):
    """``tau = M qdd + h - J^T f_ext`` (nv,) without armature (the contract of
    ``jaxdyn.dynamics.rigid_body_forces``): pass 1 twists, accelerations and net wrenches;
    pass 2 accumulates."""
    p = _plan(model)
    dtype = q.dtype
    a0 = _world_acceleration(model, dtype, gravity)
    j = _joint_data(model, p, dtype)
    inputs = dict(j=j, I=_inertias(model, dtype, p), q=_chain_q(model, p, q),
                  qd=_chain_state(model, p, qd), qdd=_chain_state(model, p, qdd))
    if f_ext is not None:
        inputs["f_ext"] = _external(f_ext, dtype, p)

    def net_wrench(I, v, a, f_ext_i):
        f = soa.spatial_add(soa.inertia_times(I, a), soa.cross_force(v, soa.inertia_times(I, v)))
        if f_ext_i is not None:
            f = (soa.sub(f[0], f_ext_i[0]), soa.sub(f[1], f_ext_i[1]))
        return f

    # Free roots: S = 1, so vJ = qd and the velocity-product term v x vJ vanishes.
    free_values, free_f = [], []
    for b in p.free:
        X = _free_pose(model, b, q)
        v = _free_motion(qd, b, model)
        a = soa.spatial_add(soa.motion_to_child(X, a0), _free_motion(qdd, b, model))
        I = _inertias(model, dtype, body=b)
        fe = None if f_ext is None else _external(f_ext, dtype, body=b)
        free_values.append((v, a))
        free_f.append(net_wrench(I, v, a, fe))

    def forward(x, parent):
        v_p, a_p = parent
        X = (_pose(x["j"], x["q"]))
        S = x["j"]["S"]
        vJ = (soa.scale(x["qd"], S[0]), soa.scale(x["qd"], S[1]))
        v = (soa.spatial_add(soa.motion_to_child(X, v_p), vJ))
        aJ = (soa.scale(x["qdd"], S[0]), soa.scale(x["qdd"], S[1]))
        a = (soa.spatial_add(soa.spatial_add(soa.motion_to_child(X, a_p), aJ),
                                   soa.cross_motion(v, vJ)))
        return (v, a), (X, net_wrench(x["I"], v, a, x.get("f_ext")))

    def backward(x, f):
        X, S = x
        return soa.force_to_parent(X, f), soa.spatial_dot(S, f)

    tau_chain = None
    free_up = [None] * len(p.free)
    if p.size:
        _, (X, f) = chains.forward(p, forward, inputs, (_zero_motion(dtype), a0), free_values)
        _, tau_chain, free_up = chains.backward(p, backward, (X, j["S"]), f)
        tau_chain = tau_chain.tree()
    free_tau = []
    for k in range(len(p.free)):
        f = free_f[k] if free_up[k] is None else soa.spatial_add(free_f[k], free_up[k])
        free_tau.append(f[0] + f[1])
    return _gather_dofs(model, p, free_tau, tau_chain)


# ---- CRBA ----------------------------------------------------------------------------------


def _free_axes(X):
    """A free root's six dof axes (unit twists of its body frame) moved into the reference
    frame by ``X = (R, p)``: (angular V3, linear V3) per dof."""
    R, p = X
    z = jnp.zeros_like(R[0])
    axes = []
    for k in range(3):
        w = (R[k], R[3 + k], R[6 + k])
        axes.append((w, soa.cross(p, w)))
    for k in range(3):
        axes.append(((z, z, z), (R[k], R[3 + k], R[6 + k])))
    return axes


def _free_axes_stacked(X):
    """``_free_axes`` with the six dofs side by side: a motion whose components are (6,)."""
    axes = _free_axes(X)
    return tuple(tuple(jnp.stack([ax[h][e] for ax in axes]) for e in range(3))
                 for h in range(2))


def _mass_matrix_pattern(model: Model) -> np.ndarray:
    """(nv, nv) static mask of the upper triangle's structural nonzeros: ``i <= j`` and dof
    ``i``'s body is dof ``j``'s body or one of its ancestors."""
    return tree.dof_ancestry(model) & np.triu(np.ones((model.nv,) * 2, bool))


def crba(model: Model, q):
    """``M(q)`` (nv, nv) without armature: world-aligned dof axes ``Sw`` (pass 1), subtree
    inertias ``IC`` in the same frame (pass 2), ``M[i, j] = Sw_i^T IC_b(j) Sw_j`` for ``i``
    on ``j``'s path to the root. The frame is world-aligned at body 0's origin (float32
    keeps its digits where the robot is)."""
    p = _plan(model)
    dtype = q.dtype
    j = _joint_data(model, p, dtype)
    q_chain = _chain_q(model, p, q)

    identity = tuple(jnp.asarray(float(a == b), dtype) for a in range(3) for b in range(3))
    world = (identity, tuple(jnp.zeros((), dtype) for _ in range(3)))
    free_poses = [_free_pose(model, b, q) for b in p.free]

    def forward(x, parent):
        Rw_p, pw_p = parent
        R, pos = (_pose(x["j"], x["q"]))
        pose = soa.mm(Rw_p, R), soa.add(pw_p, soa.mv(Rw_p, pos))
        return pose, None

    # World poses, then moved to the reference origin (body 0's).
    if p.size:
        poses, _ = chains.forward(p, forward, dict(j=j, q=q_chain), world, free_poses)
        Rw, pw = poses.tree()
    origin = free_poses[0][1] if p.free and p.free[0] == 0 else tuple(a[p.slot_of[0]]
                                                                      for a in pw)
    I_chain = S_chain = None
    if p.size:
        X_chain = (Rw, soa.sub(pw, origin))
        I_chain = soa.inertia_to_parent(X_chain, _inertias(model, dtype, p))
        S_chain = soa.motion_to_parent(X_chain, j["S"])
    X_free = [(R, soa.sub(pos, origin)) for R, pos in free_poses]
    I_free = [soa.inertia_to_parent(X, _inertias(model, dtype, body=b))
              for X, b in zip(X_free, p.free)]
    # Subtree sums: every inertia is in the one reference frame already.
    IC_chain, IC_free = chains.subtree_sums(p, I_chain, I_free)
    S_free = [_free_axes_stacked(X) for X in X_free]
    F_free = [soa.inertia_times(IC, S) for IC, S in zip(IC_free, S_free)]
    F_chain = None if I_chain is None else soa.inertia_times(IC_chain, S_chain)
    # Sw and F = IC Sw as (nv, 6) in dof order; M = Sw F^T on the pairs, mirrored. One small
    # dot per state: XLA batches it well (Talos: 6 against 16 µs/state for the gathered pair
    # products, docs/kernels.md), unlike the 6x6 products of the traversal.
    Sw = _stack_dofs(model, p, S_free, S_chain)
    F = _stack_dofs(model, p, F_free, F_chain)
    upper = jnp.where(_mass_matrix_pattern(model), Sw @ F.T, 0.0)
    return upper + jnp.triu(upper, 1).T


# ---- ABA -----------------------------------------------------------------------------------


def aba(model: Model, q, qd, tau, f_ext=None):
    """``qdd = M^-1 (tau + J^T f_ext - h)`` (nv,), armature included, by the articulated-body
    algorithm: pass 1 twists ``v``, velocity products ``c`` and bias forces ``pA``; pass 2
    (tips to root) articulated inertias; a free root's 6x6 solve; pass 3 accelerations."""
    p = _plan(model)
    dtype = q.dtype
    a0 = _world_acceleration(model, dtype)
    j = _joint_data(model, p, dtype)
    arm = model.armature.astype(dtype)
    inputs = dict(j=j, I=_inertias(model, dtype, p), q=_chain_q(model, p, q),
                  qd=_chain_state(model, p, qd))
    if f_ext is not None:
        inputs["f_ext"] = _external(f_ext, dtype, p)

    def bias_force(I, v, f_ext_i):
        # I v feeds all 6 entries of v x* I v: computed once (soa.computed_once; `one` from
        # the mass, an input).
        pA = soa.cross_force(v, soa.computed_once(soa.inertia_times(I, v), I[0] * 0.0 + 1.0))
        if f_ext_i is not None:
            pA = (soa.sub(pA[0], f_ext_i[0]), soa.sub(pA[1], f_ext_i[1]))
        return pA

    free = []
    for b in p.free:
        X = _free_pose(model, b, q)
        v = _free_motion(qd, b, model)
        I = _inertias(model, dtype, body=b)
        fe = None if f_ext is None else _external(f_ext, dtype, body=b)
        free.append(dict(X=X, v=v, I=I, pA=bias_force(I, v, fe)))

    def velocities(x, v_p):
        X = (_pose(x["j"], x["q"]))
        S = x["j"]["S"]
        vJ = (soa.scale(x["qd"], S[0]), soa.scale(x["qd"], S[1]))
        v = (soa.spatial_add(soa.motion_to_child(X, v_p), vJ))
        return v, (X, soa.cross_motion(v, vJ), bias_force(x["I"], v, x.get("f_ext")))

    def articulate(x, total):
        X, S, c, tau_i, pivot = x
        IA, pA = total
        # U, Ia and the rotated blocks of Ia each feed many of the step's 27 outputs: computed
        # once (soa.computed_once; `one` from the armature, an input XLA cannot fold).
        one = pivot * 0.0 + 1.0
        U = soa.computed_once(soa.articulated_times(IA, S), one)
        Dinv, u = ((1.0 / (soa.spatial_dot(S, U) + pivot), tau_i - soa.spatial_dot(S, pA)))
        Ia = soa.computed_once(soa.articulated_minus_outer(IA, U, Dinv), one)
        pa = soa.spatial_add(soa.spatial_add(pA, soa.articulated_times(Ia, c)),
                             (soa.scale(Dinv * u, U[0]), soa.scale(Dinv * u, U[1])))
        up = soa.articulated_to_parent(X, Ia, one), soa.force_to_parent(X, pa)
        return up, (U, Dinv, u)

    def accelerate(x, a_p):
        X, S, c, U, Dinv, u = x
        a = soa.computed_once(soa.spatial_add(soa.motion_to_child(X, a_p), c),
                              Dinv * 0.0 + 1.0)  # read by qdd and by the 6 outputs
        qdd = Dinv * (u - soa.spatial_dot(U, a))
        return soa.spatial_add(a, (soa.scale(qdd, S[0]), soa.scale(qdd, S[1]))), qdd

    free_up = [None] * len(p.free)
    if p.size:
        _, (X, c, pA) = chains.forward(p, velocities, inputs, _zero_motion(dtype),
                                       [f["v"] for f in free])
        tau_c, arm_c = _chain_state(model, p, tau), _chain_state(model, p, arm)
        IA = soa.articulated(inputs["I"])
        _, (U, Dinv, u), free_up = chains.backward(p, articulate, (X, j["S"], c, tau_c, arm_c),
                                                  (IA, pA))

    # Free roots (S = 1): (IA + armature) qdd = tau - pA - IA a', with a' = X a0 the
    # acceleration with the joint locked (v x vJ = v x v = 0).
    free_qdd, free_a = [], []
    for k, b in enumerate(p.free):
        IA, pA = soa.articulated(free[k]["I"]), free[k]["pA"]
        if free_up[k] is not None:
            IA, pA = soa.tree_add(IA, free_up[k][0]), soa.tree_add(pA, free_up[k][1])
        a_locked = soa.motion_to_child(free[k]["X"], a0)
        o = model.v_offsets[b]
        IA_a = soa.articulated_times(IA, a_locked)
        rhs = [t - f - g for t, f, g in zip(tau[o:o + 6], pA[0] + pA[1], IA_a[0] + IA_a[1])]
        D = soa.articulated_rows(IA)
        for i in range(6):
            D[i][i] = D[i][i] + arm[o + i]
        qf = tuple(soa.cholesky_solve(D, rhs))
        free_qdd.append(qf)
        free_a.append(soa.spatial_add(a_locked, (qf[:3], qf[3:])))

    qdd_chain = None
    if p.size:
        _, qdd_chain = chains.forward(p, accelerate, (X, j["S"], c, U, Dinv, u), a0, free_a)
        qdd_chain = qdd_chain.tree()
    return _gather_dofs(model, p, free_qdd, qdd_chain)


# ---- RNEA derivatives ----------------------------------------------------------------------


def _inertia_rate(Y, v):
    """The symmetric part of Pinocchio's inertia variation ``v x* Y - Y v x`` of a rigid
    inertia ``Y = (m, h, I)`` moving with twist ``v = (w, u)``, as ``(A, b)``: the 6x6
    matrix ``[[A, [b]x], [[b]x^T, 0]]`` with ``A = [w]x I - I [w]x - (u h^T + h u^T)
    + 2 (h . u) 1`` and ``b = m u + w x h`` (its lower-right block vanishes)."""
    mass, h, Io = Y
    w, u = v
    Wx, If = soa.skew(w), soa.sym_full(Io)
    WI = soa.mm(Wx, If)  # [w]x I; I [w]x = -([w]x I)^T
    hu = soa.dot(h, u)
    A = tuple(WI[3 * i + j] + WI[3 * j + i] - u[i] * h[j] - h[i] * u[j]
              + (2 * hu if i == j else 0.0) for i, j in soa._UPPER)
    return A, soa.add(soa.scale(mass, u), soa.cross(w, h))


def _rate_times(rate, H, m, sign=1.0):
    """``(C + sign X(H)) m`` for the inertia rate ``C = (A, b)`` (``_inertia_rate``) and
    ``X(H) m = m x* H``: the subtree's ``dY/dt`` (``sign = 1``) or its transpose (-1)."""
    A, b = rate
    Cm = soa.add(soa.smv(A, m[0]), soa.cross(b, m[1])), soa.cross(m[0], b)
    XH = soa.cross_force(m, H)
    return soa.add(Cm[0], soa.scale(sign, XH[0])), soa.add(Cm[1], soa.scale(sign, XH[1]))


def _reference_motion(model: Model, p: chains.Plan, q, qd, qdd, gravity=None):
    """Pass 1 in the reference frame (world-aligned at body 0's origin: float32 keeps its
    digits where the robot is): every body's pose ``(R, p)``, twist ``v`` and acceleration
    ``a`` (gravity included, as the world's ``(0, -g)``), and its dof axis ``J`` and parent's
    ``v_p``, ``a_p``.

    Returns:
        ``(chain, free)``: per slot ``dict(X, v, a, J, v_p, a_p)`` (``None`` without 1-dof
        bodies), and per free root ``dict(X, v, a)``.
    """
    dtype = q.dtype
    a0 = _world_acceleration(model, dtype, gravity)
    j = _joint_data(model, p, dtype)
    free_poses = [_free_pose(model, b, q) for b in p.free]
    if p.free and p.free[0] == 0:
        origin = free_poses[0][1]
    else:
        s0 = p.slot_of[0]
        origin = _pose(jax.tree_util.tree_map(lambda a: a[s0], j), q[model.q_offsets[0]])[1]
    identity = tuple(jnp.asarray(float(a == b), dtype) for a in range(3) for b in range(3))
    zero3 = tuple(jnp.zeros((), dtype) for _ in range(3))

    free = []
    for k, b in enumerate(p.free):
        X = (free_poses[k][0], soa.sub(free_poses[k][1], origin))
        # S = 1: the velocity product v x vJ = v x v vanishes.
        a = soa.spatial_add(soa.motion_to_child(free_poses[k], a0), _free_motion(qdd, b, model))
        free.append(dict(X=X, v=soa.motion_to_parent(X, _free_motion(qd, b, model)),
                         a=soa.motion_to_parent(X, a)))
    if not p.size:
        return None, free

    def forward(x, parent):
        Rw_p, pw_p, v_p, a_p = parent
        R, pos = _pose(x["j"], x["q"])
        Xw = soa.mm(Rw_p, R), soa.add(pw_p, soa.mv(Rw_p, pos))
        J = soa.motion_to_parent(Xw, x["j"]["S"])
        vJ = soa.scale(x["qd"], J[0]), soa.scale(x["qd"], J[1])
        v = soa.spatial_add(v_p, vJ)
        aJ = soa.scale(x["qdd"], J[0]), soa.scale(x["qdd"], J[1])
        a = soa.spatial_add(soa.spatial_add(a_p, aJ), soa.cross_motion(v, vJ))
        return (Xw[0], Xw[1], v, a), (J, v_p, a_p)

    world = (identity, soa.scale(-1.0, origin), (zero3, zero3), a0)
    values, (J, v_p, a_p) = chains.forward(
        p, forward, dict(j=j, q=_chain_q(model, p, q), qd=_chain_state(model, p, qd),
                         qdd=_chain_state(model, p, qdd)), world,
        [(f["X"][0], f["X"][1], f["v"], f["a"]) for f in free])
    R, pos, v, a = values.tree()
    return dict(X=(R, pos), v=v, a=a, J=J.tree(), v_p=v_p.tree(), a_p=a_p.tree()), free


def _net_wrench(Y, v, a, X, fe):
    """Newton-Euler ``Y a + v x* Y v`` minus the external wrench ``fe`` (body frame, moved by
    ``X``), and the momentum ``Y v``; all in one frame."""
    h = soa.inertia_times(Y, v)
    f = soa.spatial_add(soa.inertia_times(Y, a), soa.cross_force(v, h))
    if fe is not None:
        fw = soa.force_to_parent(X, fe)
        f = soa.sub(f[0], fw[0]), soa.sub(f[1], fw[1])
    return f, h


def rnea_derivatives(model: Model, q, qd, qdd, f_ext=None):
    """``(d tau / d q, d tau / d qd)`` (nv, nv) of ``rnea`` (no armature), ``d/dq`` in the
    tangent space of ``q``, and the mass matrix (no armature), by the analytical recursions
    of Carpentier & Mansard (RSS 2018; Pinocchio's ``computeRNEADerivatives``).

    Pass 1 (root to tips) gives every body's pose, twist ``v`` and acceleration ``a`` (gravity
    included) in one world-aligned frame at body 0's origin; pass 2 sums over subtrees the
    inertia ``Y``, its rate ``dY = v x* Y - Y v x + X(Y v)`` and the net wrenches ``f``.
    With ``J`` a dof's axis and ``v_p``, ``a_p`` its parent body's motion, per dof:
    ``dV = v_p x J``, ``dA_q = a_p x J + v_p x dV``, ``dA_v = v x J + dV``, and on the
    subtree sums of its body ``G = dY dV + Y dA_q + J x* f``, ``P = Y J``,
    ``Q = dY^T J``, ``dF_v = dY J + Y dA_v``. Then for dof ``k`` on the path of dof ``l``
    to the root, ``d tau_k / d q_l = J_k . G_l`` and, below it,
    ``d tau_l / d q_k = P_l . dA_q,k + Q_l . dV_k``; the same with ``dF_v``, ``dA_v`` and
    ``J`` for ``qd``; ``M_kl = J_k . P_l``. (Within a free root's own 6x6 block the
    ``J x* f`` term is left out.)"""
    p = _plan(model)
    dtype = q.dtype
    a0 = _world_acceleration(model, dtype)
    zero3 = tuple(jnp.zeros((), dtype) for _ in range(3))
    chain, free = _reference_motion(model, p, q, qd, qdd)

    fe = (lambda **kw: None) if f_ext is None else (lambda **kw: _external(f_ext, dtype, **kw))

    def body_terms(X, v, a, I, fe):
        """Per body, in the reference frame: (Y, dY's symmetric part, momentum, wrench)."""
        Y = soa.inertia_to_parent(X, I)
        f, h = _net_wrench(Y, v, a, X, fe)
        return Y, _inertia_rate(Y, v), h, f

    def dof_terms(J, v, v_p, a_p, sums, act=True):
        """Per dof: the columns (J, G, P, Q, dF_v, dA_q, dV, dA_v) of the final products."""
        Y, rate, H, f = sums
        dV = soa.cross_motion(v_p, J)
        dAq = soa.spatial_add(soa.cross_motion(a_p, J), soa.cross_motion(v_p, dV))
        dAv = soa.spatial_add(soa.cross_motion(v, J), dV)
        G = soa.spatial_add(_rate_times(rate, H, dV), soa.inertia_times(Y, dAq))
        if act:
            G = soa.spatial_add(G, soa.cross_force(J, f))
        P = soa.inertia_times(Y, J)
        Q = _rate_times(rate, H, J, -1.0)
        dFv = soa.spatial_add(_rate_times(rate, H, J), soa.inertia_times(Y, dAv))
        return J, G, P, Q, dFv, dAq, dV, dAv

    terms = None if chain is None else body_terms(
        chain["X"], chain["v"], chain["a"], _inertias(model, dtype, p), fe(p=p))
    free_terms = [body_terms(fr["X"], fr["v"], fr["a"], _inertias(model, dtype, body=b),
                             fe(body=b)) for fr, b in zip(free, p.free)]
    # Subtree sums: every term is in the one reference frame already.
    sums, free_sums = chains.subtree_sums(p, terms, free_terms)
    chain_cols = None if chain is None else dof_terms(chain["J"], chain["v"], chain["v_p"],
                                                      chain["a_p"], sums)
    free_cols, own_blocks = [], []
    for fr, sums in zip(free, free_sums):
        J = _free_axes_stacked(fr["X"])
        free_cols.append(dof_terms(J, fr["v"], (zero3, zero3), a0, sums))
        # The joint's own block without the J x* f term: J_m . (J_n x* f) per pair.
        Jf = soa.cross_force(J, sums[3])
        own_blocks.append(sum(J[h][e][:, None] * Jf[h][e][None, :]
                              for h in range(2) for e in range(3)))

    J, G, P, Q, dFv, dAq, dV, dAv = (
        _stack_dofs(model, p, [cols[i] for cols in free_cols],
                    None if chain_cols is None else chain_cols[i]) for i in range(8))
    anc = tree.dof_ancestry(model)
    below = anc.T & ~anc  # [l, k]: dof l's body is a strict descendant of dof k's body
    dq = (jnp.where(anc, J @ G.T, 0.0)
          + jnp.where(below, jnp.concatenate([P, Q], 1) @ jnp.concatenate([dAq, dV], 1).T, 0.0))
    dv = (jnp.where(anc, J @ dFv.T, 0.0)
          + jnp.where(below, jnp.concatenate([P, Q], 1) @ jnp.concatenate([dAv, J], 1).T, 0.0))
    for k, b in enumerate(p.free):
        o = model.v_offsets[b]
        dq = dq.at[o:o + 6, o:o + 6].add(-own_blocks[k])
    Mu = jnp.where(_mass_matrix_pattern(model), J @ P.T, 0.0)
    return dq, dv, Mu + jnp.triu(Mu, 1).T
