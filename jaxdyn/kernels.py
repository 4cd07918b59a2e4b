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

from . import chains, soa, spatial, tree
from .kinematics import joint_layout
from .model import PRISMATIC, Model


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


def _chain_state(model: Model, p: chains.Plan, x):
    """The 1-dof bodies' entries of a velocity-space (nv,) vector, per slot."""
    return p.take(x, model.v_offsets)


def _chain_q(model: Model, p: chains.Plan, q):
    """The 1-dof bodies' coordinates of ``q`` (nq,), per slot."""
    return p.take(q, model.q_offsets)


# ---- RNEA ----------------------------------------------------------------------------------


def rnea(model: Model, q, qd, qdd, f_ext=None, gravity=None):
    """``tau = M qdd + h - J^T f_ext`` (nv,) without armature (``jaxdyn.dynamics._rnea``'s
    contract): pass 1 twists, accelerations and net wrenches; pass 2 accumulates."""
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


def _mass_matrix_pattern(model: Model) -> np.ndarray:
    """(nv, nv) static mask of the upper triangle's structural nonzeros: ``i <= j`` and dof
    ``i``'s body is dof ``j``'s body or one of its ancestors."""
    body = joint_layout(model).dof_body
    return tree.ancestor_mask(model)[body][:, body] & np.triu(np.ones((model.nv,) * 2, bool))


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
    if p.size:
        X_chain = (Rw, soa.sub(pw, origin))
        I_chain = soa.inertia_to_parent(X_chain, _inertias(model, dtype, p))
        S_chain = soa.motion_to_parent(X_chain, j["S"])
        # Subtree sums: every inertia is in the one reference frame already.
        IC_chain, _, free_up = chains.backward(p, lambda x, I: (I, None), None, I_chain)
        IC_chain = IC_chain.tree()
    else:
        free_up = [None] * len(p.free)

    cols_S, cols_F = [], []  # per dof, in concat(free..., chain) order
    for k, b in enumerate(p.free):
        X = (free_poses[k][0], soa.sub(free_poses[k][1], origin))
        IC = soa.inertia_to_parent(X, _inertias(model, dtype, body=b))
        if free_up[k] is not None:
            IC = soa.tree_add(IC, free_up[k])
        for S in _free_axes(X):
            cols_S.append(S)
            cols_F.append(soa.inertia_times(IC, S))
    # Stack the six components of Sw and F = IC Sw over dofs: (nv,) each.
    comps = lambda cols: [jnp.stack([c[h][e] for c in cols]) for h in range(2) for e in range(3)]
    Sd, Fd = comps(cols_S) if cols_S else None, comps(cols_F) if cols_F else None
    if p.size:
        F_chain = soa.inertia_times(IC_chain, S_chain)
        flat = lambda m: [m[h][e] for h in range(2) for e in range(3)]
        Sc, Fc = flat(S_chain), flat(F_chain)
        Sd = Sc if Sd is None else [jnp.concatenate([a, b]) for a, b in zip(Sd, Sc)]
        Fd = Fc if Fd is None else [jnp.concatenate([a, b]) for a, b in zip(Fd, Fc)]
    # Sw and F as (nv, 6) in dof order; M = Sw F^T on the pairs, mirrored. One small dot per
    # state: XLA batches it well (Talos: 6 against 16 µs/state for the gathered pair products,
    # docs/kernels.md), unlike the 6x6 products of the traversal.
    dof_of = _dof_order(model, p)
    Sw, F = (jnp.stack([a[dof_of] for a in cols], -1) for cols in (Sd, Fd))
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
        pA = soa.cross_force(v, soa.inertia_times(I, v))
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
        U = (soa.articulated_times(IA, S))
        Dinv, u = ((1.0 / (soa.spatial_dot(S, U) + pivot), tau_i - soa.spatial_dot(S, pA)))
        Ia = (soa.articulated_minus_outer(IA, U, Dinv))
        pa = soa.spatial_add(soa.spatial_add(pA, soa.articulated_times(Ia, c)),
                             (soa.scale(Dinv * u, U[0]), soa.scale(Dinv * u, U[1])))
        up = soa.articulated_to_parent(X, Ia), soa.force_to_parent(X, pa)
        return up, (U, Dinv, u)

    def accelerate(x, a_p):
        X, S, c, U, Dinv, u = x
        a = (soa.spatial_add(soa.motion_to_child(X, a_p), c))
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
