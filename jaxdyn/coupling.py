"""Coupled joints: URDF ``<mimic>`` joints in reduced coordinates (as Pinocchio 3's
``JointModelMimic``; MuJoCo couples joints with joint equality constraints instead).

A mimic joint follows its leader: ``q_f = multiplier * q_l + offset``, so ``qd_f =
multiplier * qd_l`` and ``qdd_f = multiplier * qdd_l``. ``Coupled`` holds the model with every
joint independent (``.model``, what ``load_urdf(..., ignore_mimic=True)`` gives) and the
coupling. Its functions take the independent coordinates (``.nq``, ``.nv``: every joint but
the followers, in body order) and work through the full model:

    q_full = expand_configuration(q),  qd_full = G qd,  qdd_full = G qdd,
    tau = G^T ID(q_full, qd_full, qdd_full),  M = G^T M_full G,  h = G^T h_full,
    qdd = M^-1 (tau - h)  (a Cholesky solve: ABA has no coupled joints),  J = J_full G,

``G`` (nv_full, nv) the coupling matrix (``coupling_matrix``). The follower's armature
enters as ``multiplier^2 * armature`` on its leader, the reflected inertia of a geared joint.
Followers may follow followers (the chain is resolved when loading); a follower must be a
1-dof joint following a 1-dof joint.

    cm = jaxdyn.load_urdf("gripper.urdf", couple_mimic=True)
    tau = jaxdyn.coupling.inverse_dynamics(cm, q, qd, qdd)     # q: (cm.nq,)
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from . import compute, dynamics, jacobians, joints, linalg
from .model import CONTINUOUS, PRISMATIC, REVOLUTE, Model, ModelError

_ONE_DOF = (REVOLUTE, CONTINUOUS, PRISMATIC)


@jax.tree_util.register_pytree_node_class
class Coupled:
    """A model with coupled (mimic) joints.

    Attributes:
        model: the full model, every joint independent.
        leader: (nbodies,) static: the body each body's joint follows, ``-1`` for the
            independent ones (chains resolved: a leader is always independent).
        multiplier, offset: (nbodies,) arrays, 1 and 0 for the independent bodies.
    """

    def __init__(self, model: Model, leader: tuple[int, ...], multiplier, offset):
        self.model, self.leader = model, tuple(int(b) for b in leader)
        self.multiplier, self.offset = multiplier, offset

    def tree_flatten(self):
        return (self.model, self.multiplier, self.offset), self.leader

    @classmethod
    def tree_unflatten(cls, leader, children):
        model, multiplier, offset = children
        return cls(model, leader, multiplier, offset)

    @property
    def independent(self) -> tuple[int, ...]:
        """Bodies whose joints have their own coordinates."""
        return tuple(b for b, lead in enumerate(self.leader) if lead < 0)

    @property
    def followers(self) -> tuple[int, ...]:
        return tuple(b for b, lead in enumerate(self.leader) if lead >= 0)

    @property
    def nq(self) -> int:
        return sum(self.model.q_slice(b).stop - self.model.q_slice(b).start
                   for b in self.independent)

    @property
    def nv(self) -> int:
        return sum(self.model.v_slice(b).stop - self.model.v_slice(b).start
                   for b in self.independent)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the independent joints, in ``q`` order."""
        return tuple(self.model.joint_names[b] for b in self.independent)


def couple(model: Model, mimics: dict[str, tuple[str, float, float]]) -> Coupled:
    """``Coupled`` from ``{follower joint: (leader joint, multiplier, offset)}``; followers
    of followers are resolved. Errors (``ModelError``) name the joints."""
    index = {name: b for b, name in enumerate(model.joint_names)}
    leader = [-1] * model.nbodies
    mult, off = np.ones(model.nbodies), np.zeros(model.nbodies)
    for follower, (lead, m, o) in mimics.items():
        for name, role in ((follower, "mimic"), (lead, "leader")):
            if name not in index:
                raise ModelError(f"{role} joint {name!r} (of mimic joint {follower!r}) is not "
                                 "a moving joint of the model")
            if model.joint_types[index[name]] not in _ONE_DOF:
                raise ModelError(f"{role} joint {name!r} (of mimic joint {follower!r}) is a "
                                 f"{model.joint_types[index[name]]} joint; mimic joints "
                                 "couple 1-dof joints")
        leader[index[follower]], mult[index[follower]], off[index[follower]] = index[lead], m, o
    # Resolve chains: q_c = m_c (m_b q_a + o_b) + o_c.
    for b in range(model.nbodies):
        seen = [b]
        while leader[b] >= 0 and leader[leader[b]] >= 0:
            a = leader[b]
            if a in seen:
                names = [model.joint_names[k] for k in seen]
                raise ModelError(f"mimic joints {names} follow each other in a loop")
            seen.append(a)
            mult[b], off[b], leader[b] = mult[b] * mult[a], mult[b] * off[a] + off[b], leader[a]
    return Coupled(model, tuple(leader), jnp.asarray(mult, model.dtype),
                   jnp.asarray(off, model.dtype))


# ---- coordinates ---------------------------------------------------------------------------


def _maps(cm: Coupled):
    """Static index maps: for every full q and v entry, the independent entry it comes
    from; and which full entries are followers' (one per follower body)."""
    m = cm.model
    red_q, red_v, k_q, k_v = {}, {}, 0, 0
    for b in cm.independent:
        red_q[b], red_v[b] = k_q, k_v
        k_q += m.q_slice(b).stop - m.q_slice(b).start
        k_v += m.v_slice(b).stop - m.v_slice(b).start
    src_q, src_v = np.zeros(m.nq, np.int32), np.zeros(m.nv, np.int32)
    for b in range(m.nbodies):
        lead = cm.leader[b]
        for src, sl, red in ((src_q, m.q_slice(b), red_q), (src_v, m.v_slice(b), red_v)):
            if lead < 0:
                src[sl] = red[b] + np.arange(sl.stop - sl.start)
            else:
                src[sl] = red[lead]
    follow_q = np.array([m.q_offsets[b] for b in cm.followers], np.int32)
    follow_v = np.array([m.v_offsets[b] for b in cm.followers], np.int32)
    return src_q, src_v, follow_q, follow_v


def _scales(cm: Coupled, n: int, follow, dtype):
    """(n,) multipliers of the full entries (1 for the independent ones)."""
    scale = jnp.ones(n, dtype)
    if len(follow):
        scale = scale.at[follow].set(cm.multiplier[np.array(cm.followers)].astype(dtype))
    return scale


def expand_configuration(cm: Coupled, q):
    """Full ``q`` (model.nq,) from the independent ``q`` (cm.nq,)."""
    src_q, _, follow_q, _ = _maps(cm)
    q = jnp.asarray(q)
    out = q[src_q] * _scales(cm, cm.model.nq, follow_q, q.dtype)
    if len(follow_q):
        out = out.at[follow_q].add(cm.offset[np.array(cm.followers)].astype(q.dtype))
    return out


def coupling_matrix(cm: Coupled, dtype=None):
    """``G`` (model.nv, cm.nv): ``qd_full = G qd``."""
    _, src_v, _, follow_v = _maps(cm)
    dtype = dtype or cm.model.dtype
    G = jnp.zeros((cm.model.nv, cm.nv), dtype)
    return G.at[np.arange(cm.model.nv), src_v].set(_scales(cm, cm.model.nv, follow_v, dtype))


def reduce_configuration(cm: Coupled, q_full):
    """The independent coordinates (cm.nq,) of a full ``q`` (its followers' entries are not
    read)."""
    idx = np.concatenate([np.arange(cm.model.q_slice(b).start, cm.model.q_slice(b).stop)
                          for b in cm.independent])
    return jnp.asarray(q_full)[idx]


def neutral_configuration(cm: Coupled):
    """The independent coordinates of the full model's neutral configuration."""
    return reduce_configuration(cm, joints.neutral_configuration(cm.model))


def _check(cm: Coupled, **arrays):
    for name, x in arrays.items():
        n = cm.nq if name == "q" else cm.nv
        if x is not None and jnp.shape(x) != (n,):
            raise ValueError(f"`{name}` must have shape ({n},) (the coupled model's "
                             f"{'nq' if name == 'q' else 'nv'} = {n}: independent joints "
                             f"{list(cm.joint_names)}), got shape {jnp.shape(x)}")


# ---- dynamics ------------------------------------------------------------------------------


@jax.jit
@compute.scoped
def inverse_dynamics(cm: Coupled, q, qd, qdd, f_ext=None):
    """``tau`` (cm.nv,) in the independent coordinates: ``G^T ID(q_full, G qd, G qdd)``."""
    _check(cm, q=q, qd=qd, qdd=qdd)
    G = coupling_matrix(cm, jnp.result_type(qd))
    return G.T @ dynamics.inverse_dynamics(cm.model, expand_configuration(cm, q), G @ qd,
                                           G @ qdd, f_ext)


@jax.jit
@compute.scoped
def mass_matrix(cm: Coupled, q):
    """``M`` (cm.nv, cm.nv) = ``G^T M_full G``."""
    _check(cm, q=q)
    M = dynamics.mass_matrix(cm.model, expand_configuration(cm, q))
    G = coupling_matrix(cm, M.dtype)
    return G.T @ M @ G


@jax.jit
@compute.scoped
def bias_forces(cm: Coupled, q, qd, f_ext=None):
    """``h`` (cm.nv,) = ``G^T h_full(q_full, G qd)``."""
    _check(cm, q=q, qd=qd)
    G = coupling_matrix(cm, jnp.result_type(qd))
    return G.T @ dynamics.bias_forces(cm.model, expand_configuration(cm, q), G @ qd, f_ext)


@jax.jit
@compute.scoped
def gravity_forces(cm: Coupled, q):
    """``g`` (cm.nv,) = ``G^T g_full(q_full)``."""
    _check(cm, q=q)
    g = dynamics.gravity_forces(cm.model, expand_configuration(cm, q))
    return coupling_matrix(cm, g.dtype).T @ g


@jax.jit
@compute.scoped
def forward_dynamics(cm: Coupled, q, qd, tau, f_ext=None):
    """``qdd`` (cm.nv,) = ``M^-1 (tau - h)`` by a Cholesky solve of the coupled ``M``."""
    _check(cm, q=q, qd=qd, tau=tau)
    M = mass_matrix(cm, q)
    return linalg.spd_solve(M, tau - bias_forces(cm, q, qd, f_ext))


@functools.partial(jax.jit, static_argnames=("target", "reference"))
@compute.scoped
def frame_jacobian(cm: Coupled, q, target: str, offset=None,
                   reference: str = "local_world_aligned"):
    """``J`` (6, cm.nv) = ``J_full G`` (``jaxdyn.frame_jacobian``'s conventions)."""
    _check(cm, q=q)
    J = jacobians.frame_jacobian(cm.model, expand_configuration(cm, q), target, offset,
                                 reference)
    return J @ coupling_matrix(cm, J.dtype)


__all__ = ["Coupled", "couple", "expand_configuration", "reduce_configuration",
           "coupling_matrix", "neutral_configuration", "inverse_dynamics", "mass_matrix",
           "bias_forces", "gravity_forces", "forward_dynamics", "frame_jacobian"]
