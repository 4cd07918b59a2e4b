"""The joint-torque regressor (Pinocchio's ``computeJointTorqueRegressor``) as one fused program:
the generator and the batched kernel.

Inverse dynamics is linear in each body's ten inertial parameters ``pi_i = (m, h = m c, I about
the origin)`` (``jaxdyn.inertial``), the kernels' own inertia fields: body ``i``'s Newton-Euler
wrench is ``f_i = Y_i pi_i``, and the regressor's entry for dof ``j`` and body ``i`` (where
``j``'s body is ``i`` or an ancestor of it; else 0) is ``s_j . Y_i = Y_i^T s_j``, with ``s_j``
dof ``j``'s motion axis carried into body ``i``'s frame. With body ``i``'s twist ``(w, u)``,
acceleration ``(alpha, beta)``, ``c = beta + w x u`` and ``s = (sigma, nu)``, ``rho = sigma x w``
(``f_i`` as ``kernels.chain``'s ``I a + v x* I v``):

* mass: ``nu . c``;
* first moment ``h``: ``c x sigma + nu x alpha + (nu x w) x w``;
* rotational inertia, entry ``(k, l)``: ``sigma_k alpha_l + rho_k w_l``, plus its mirror
  ``(l, k)`` off the diagonal.

So the generated code carries each dof's axis down its subtree (one motion transform per body
and dof above it) and writes ten short dot products per (dof, body) pair, O(nv nbodies) per
state (``regression`` has the same regressor on the general kernels, by the wrench columns).
"""

from __future__ import annotations

import jax.numpy as jnp

from ... import soa
from ...model import FREE, Model
from .programs import once_on, run, states
from .rnea import body_motions
from .topology import Topology, dof_motions

#: The rotational inertia's six parameters as their (row, column) entries.
INERTIA_ENTRIES = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def parameter_row(s, v, a):
    """``Y_i^T s`` (10 scalars): the ten inertial parameters' share of ``s . f_i``, for a motion
    axis ``s = (sigma, nu)`` and the body's twist ``v`` and acceleration ``a`` (its frame)."""
    (sigma, nu), (w, u), (alpha, beta) = s, v, a
    c = soa.add(beta, soa.cross(w, u))
    h = soa.add(soa.add(soa.cross(c, sigma), soa.cross(nu, alpha)),
                soa.cross(soa.cross(nu, w), w))
    rho = soa.cross(sigma, w)
    inertia = []
    for k, l in INERTIA_ENTRIES:
        entry = sigma[k] * alpha[l] + rho[k] * w[l]
        inertia.append(entry if k == l else entry + sigma[l] * alpha[k] + rho[l] * w[k])
    return [soa.dot(nu, c), *h, *inertia]


def regressor_columns(top: Topology, param, q, qd, qdd, once=lambda t: t):
    """The bodies' columns of the regressor, unrolled: RNEA's pass 1, then for each body the
    axes of the dofs that move it, in its frame, and their ``parameter_row`` (module notes).

    Args: as ``rnea_columns``; ``once`` as ``aba_columns``' (each body's motion and each
        carried axis pass through it).
    Returns: the ``nv * 10 nbodies`` entries, row-major (row: dof; column ``10 i + k``:
        parameter ``k`` of body ``i``); 0.0 off the bodies' supports."""
    X, v, a = body_motions(top, param, q, qd, qdd)
    Y = [[0.0] * (10 * top.nbodies) for _ in range(top.nv)]  # structural zeros
    axes = {}  # body -> [(dof, its axis in the body's frame)] of the dofs that move it
    for i in range(top.nbodies):
        v_i, a_i = once((v[i], a[i]))
        parent = top.parents[i]
        carried = [] if parent < 0 else [
            (d, once(soa.motion_to_child(X[i], s))) for d, s in axes[parent]]
        axes[i] = carried + dof_motions(top, param, i)
        for d, s in axes[i]:
            Y[d][10 * i:10 * i + 10] = parameter_row(s, v_i, a_i)
    return [x for row in Y for x in row]


def regressor(model: Model, q, qd, qdd, *, impl: str = "pallas", block: int = 128,
              interpret: bool = False):
    """Batched ``regression.regressor`` (Pinocchio's ``computeJointTorqueRegressor``): (B, nq),
    (B, nv), (B, nv) -> Y (B, nv, 10 nbodies + 3 nv), columns as ``jaxdyn.regressor``'s (the
    bodies' parameters, then armature, viscous damping and Coulomb friction per dof). The
    bodies' columns come from the kernel, the three diagonal blocks from XLA."""
    top = Topology.of(model)
    inputs = states(top, q=q, qd=qd, qdd=qdd)
    generate = lambda param, cols: regressor_columns(
        top, param, cols["q"], cols["qd"], cols["qdd"],
        once_on(top, param, impl == "xla" or interpret))
    out = run(generate, model, inputs, top.nv * 10 * top.nbodies, impl, block, interpret,
              f"jaxdyn_regressor_{top.nbodies}b")
    bodies = out.reshape(out.shape[0], top.nv, 10 * top.nbodies)
    return jnp.concatenate([bodies, joint_columns(top, inputs["qd"], inputs["qdd"])], axis=-1)


def joint_columns(top: Topology, qd, qdd):
    """(B, nv, 3 nv): the regressor's diagonal blocks of the armature (``qdd``, plus ``w x v``
    on each free joint's linear dofs), viscous damping (``qd``) and Coulomb friction
    (``sign(qd)``), as ``regression``'s (batched: (B, nv) states)."""
    rate = qdd
    for b in range(top.nbodies):
        if top.joint_types[b] == FREE:
            o = top.v_offsets[b]
            rate = rate.at[:, o + 3:o + 6].add(jnp.cross(qd[:, o:o + 3], qd[:, o + 3:o + 6]))
    eye = jnp.eye(top.nv, dtype=qd.dtype)
    return jnp.concatenate([x[:, :, None] * eye for x in (rate, qd, jnp.sign(qd))], axis=-1)
