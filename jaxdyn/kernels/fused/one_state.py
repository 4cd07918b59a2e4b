"""The public functions' one-state form of the fused kernels: batched by ``custom_vmap``,
differentiated by exact ``custom_jvp`` rules (notes below)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.custom_derivatives import SymbolicZero

from ... import linalg, soa, spatial
from ...cores import dense_tangent
from ...model import FREE, Model
from .aba import forward_dynamics
from .crba import mass_matrix
from .rnea import inverse_dynamics
from .rnea_derivatives import inverse_dynamics_derivatives
from .topology import Topology
from .torque_regressor import regressor

#: The batched kernels by name: ``(model, *states, impl=, interpret=)``.
BATCHED = {"inverse_dynamics": inverse_dynamics, "mass_matrix": mass_matrix,
           "forward_dynamics": forward_dynamics,
           "inverse_dynamics_derivatives": inverse_dynamics_derivatives, "regressor": regressor}


# ---- one state, as the public functions take it ----------------------------------------------
#
# Each public function of ONE state becomes ``_one_state(name, ...)``: a ``custom_vmap`` (its
# ``jax.vmap`` runs the batched kernel once; a state outside ``vmap`` runs the chain kernels)
# under a ``custom_jvp`` whose tangents are exact and linear in the input tangents, so reverse
# mode transposes them:
#
# * inverse dynamics: ``d tau = dID/dq dq + dID/dqd dqd + M dqdd``, the three matrices from the
#   fused derivative kernel (``inverse_dynamics_derivatives``);
# * forward dynamics: ``d qdd = M^-1 (d tau - dID/dq dq - dID/dqd dqd)``, the same kernel at
#   ``qdd = FD(q, qd, tau)`` (the implicit function theorem on ``ID(q, qd, FD) = tau``), M
#   factored in plain JAX (``linalg.cholesky``);
# * the model's inertial numbers (masses, centres of mass, inertias, armature) in both: inverse
#   dynamics is linear in the inertial parameters, ``d tau = Y d pi`` with ``Y`` the fused
#   regressor kernel (``regressor``) and ``d pi`` the tangent of ``parameters``' inertia
#   fields;
# * the rest (the mass matrix and the regressor; tangents of the model's other numbers and of
#   ``f_ext``; the derivative kernel's own, i.e. second derivatives): ``jax.jvp`` of
#   ``reference``, the same function by the chain kernels. (Autodiff of the unrolled code from
#   outside, measured on the CPU: 24-46 s to compile a 10-body tree's jacfwd and grad when the
#   model is a jit argument, as every one of its numbers is sliced apart.)


def _batched(name: str, impl: str, interpret: bool, model, *states):
    return BATCHED[name](model, *states, impl=impl, interpret=interpret)


def _first(tree):
    return jax.tree_util.tree_map(lambda x: x[0], tree)


def _xla_one(name: str, model, *states):
    add = lambda x: None if x is None else x[None]
    return _first(_batched(name, "xla", False, model, *map(add, states)))


def _state_dtype(states):
    """The dtype the batched kernels compute in: the states' common one (``programs.states``)."""
    dtype = jnp.result_type(*(x for x in states if x is not None))
    return dtype if jnp.issubdtype(dtype, jnp.floating) else jnp.result_type(float)


@functools.cache
def _vmappable(name: str, impl: str, interpret: bool, single):
    """``BATCHED[name]`` of ONE state, whose ``jax.vmap`` is one call of the batched kernel (a
    ``vmap`` over the model's numbers takes the same code on XLA: the kernel reads one set).
    Outside ``vmap`` the state is ``single``'s, the same function on the chain kernels: a
    block of one state would waste the kernel, and ``custom_vmap`` traces this unbatched
    function even when it is vmapped, which for the unrolled tree costs seconds (Talos's
    derivative kernel: 17.5 s to trace and lower for CUDA through here, 8.1 s batched)."""

    @jax.custom_batching.custom_vmap
    def one(model, *states):
        out = single(model, *states)
        return jax.tree_util.tree_map(lambda x: x.astype(_state_dtype(states)), out)

    @one.def_vmap
    def one_vmap(axis_size, in_batched, model, *states):
        model_b, *state_b = in_batched
        if any(jax.tree_util.tree_leaves(model_b)):
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, tuple(in_batched))
            out = jax.vmap(functools.partial(_xla_one, name), in_axes=axes,
                           axis_size=axis_size)(model, *states)
        else:
            full = lambda x, b: (x if b or x is None
                                 else jnp.broadcast_to(x, (axis_size,) + x.shape))
            out = _batched(name, impl, interpret, model,
                           *(full(x, b) for x, b in zip(states, state_b)))
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return one


def _is_zero(tangent) -> bool:
    """Whether a (pytree) tangent is all symbolic zeros (None: an absent argument)."""
    return all(isinstance(t, SymbolicZero) for t in jax.tree_util.tree_leaves(
        tangent, is_leaf=lambda t: isinstance(t, SymbolicZero)))


def _reference_tangent(reference, primals, tangents, which):
    """``jax.jvp`` of ``reference(*primals)`` in the arguments ``which`` (the others held), or
    None where their tangents are all zero."""
    which = [i for i in which if not _is_zero(tangents[i])]
    if not which:
        return None

    def partial_reference(*xs):
        args = list(primals)
        for i, x in zip(which, xs):
            args[i] = x
        return reference(*args)

    dense = tuple(jax.tree_util.tree_map(dense_tangent, primals[i], tangents[i],
                                         is_leaf=lambda t: t is None) for i in which)
    return jax.jvp(partial_reference, tuple(primals[i] for i in which), dense)[1]


def _times(J, tangent):
    """``J @ tangent``, or None for a symbolic zero."""
    return None if isinstance(tangent, SymbolicZero) else J @ tangent.astype(J.dtype)


def _sum(like, *terms):
    terms = [t for t in terms if t is not None]
    return functools.reduce(jnp.add, terms) if terms else jnp.zeros_like(like)


def _quaternion_product_matrix(Q):
    """(4, 4) ``L`` with ``Q (x) P = L P``, quaternions (w, x, y, z)."""
    w, x, y, z = Q
    return jnp.array([[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]])


def tangent_to_coordinates(top: Topology, q):
    """(nq, nv) ``D``: the coordinate change ``dq = D de`` of a tangent step ``de`` of
    ``joints.integrate_configuration`` at ``e = 0`` (q (nq,), one state). 1-dof joints: 1;
    free joints: ``dp = R du`` and ``dQ = Q (x) (0, dw) / 2``."""
    D = jnp.zeros((top.nq, top.nv), q.dtype)
    for b in range(top.nbodies):
        o, oq = top.v_offsets[b], top.q_offsets[b]
        if top.joint_types[b] != FREE:
            D = D.at[oq, o].set(1.0)
            continue
        Q = q[oq + 3:oq + 7]
        D = D.at[oq:oq + 3, o + 3:o + 6].set(spatial.quat_to_matrix(Q))
        D = D.at[oq + 3:oq + 7, o:o + 3].set(_quaternion_product_matrix(Q)[:, 1:] / 2)
    return D


def coordinates_to_tangent(top: Topology, q):
    """(nv, nq) ``G``: the tangent ``de = G dq`` of a coordinate change (``G D = 1``; ``G``
    drops a quaternion's change of length, which no kernel sees): free joints
    ``du = R^T dp`` and ``dw = 2 vec(conj(Q) (x) dQ) / |Q|^2``."""
    G = jnp.zeros((top.nv, top.nq), q.dtype)
    for b in range(top.nbodies):
        o, oq = top.v_offsets[b], top.q_offsets[b]
        if top.joint_types[b] != FREE:
            G = G.at[o, oq].set(1.0)
            continue
        Q = q[oq + 3:oq + 7]
        conj = Q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)
        G = G.at[o + 3:o + 6, oq:oq + 3].set(spatial.quat_to_matrix(Q).T)
        G = G.at[o:o + 3, oq + 3:oq + 7].set(
            2 * _quaternion_product_matrix(conj)[1:] / jnp.sum(Q * Q))
    return G


@functools.cache
def _partials_of(reference):
    """The partials of ``reference`` (inverse dynamics) as the derivative kernel gives them
    (``d/dq`` in the tangent space), by ``jax.jacfwd``: that kernel's own derivatives."""
    def partials(model, q, qd, qdd, f_ext):
        jac = lambda k: jax.jacfwd(reference, argnums=k)(model, q, qd, qdd, f_ext)
        return jac(1) @ tangent_to_coordinates(Topology.of(model), q), jac(2), jac(3)
    return partials


def _state_tangents(model, q, tangents):
    """The tangents of (q, qd, qdd or tau), with q's moved into its tangent space."""
    dq, dv, da = tangents
    if not isinstance(dq, SymbolicZero):
        dq = coordinates_to_tangent(Topology.of(model), q) @ dq.astype(q.dtype)
    return dq, dv, da


#: The model's arrays inverse dynamics depends on only through the inertial parameters and
#: the armature, in which it is linear (the regressor's columns).
INERTIAL = ("mass", "com", "inertia", "armature")


def _inertial_parameters(mass, com, inertia, armature):
    """``(pi_0, ..., pi_{n-1}, armature)`` (10 nbodies + nv,) as ``parameters`` computes them
    (``soa.body_inertia``)."""
    m, h, I = soa.body_inertia(mass, soa.from_array(com), soa.from_matrix(inertia))
    per_body = jnp.concatenate([m[:, None], jnp.stack(h, -1), jnp.stack(I, -1)], axis=1)
    return jnp.concatenate([per_body.reshape(-1), armature])


def _held_tangent(kernel, reference, primals, tangents):
    """Inverse dynamics' tangent with the state held: in the model's inertial arrays
    (``INERTIAL``) the fused regressor times their parameters' tangent; in its other numbers
    and in ``f_ext``, ``jax.jvp`` of ``reference`` (None where all these tangents are zero)."""
    model, q, qd, qdd, f_ext = primals
    dmodel = tangents[0]
    moved = [k for k in INERTIAL if not _is_zero(getattr(dmodel, k))]
    if not moved:
        return _reference_tangent(reference, primals, tangents, (0, 4))
    zero = lambda k: SymbolicZero(jax.typeof(getattr(model, k)).to_tangent_aval())
    rest = (dataclasses.replace(dmodel, **{k: zero(k) for k in moved}), *tangents[1:])
    others = _reference_tangent(reference, primals, rest, (0, 4))
    arrays = [getattr(model, k) for k in INERTIAL]
    d_arrays = [dense_tangent(x, getattr(dmodel, k)) for x, k in zip(arrays, INERTIAL)]
    d_pi = jax.jvp(_inertial_parameters, arrays, d_arrays)[1]
    Y = kernel("regressor")(model, q, qd, qdd)
    inertial = Y[:, :d_pi.shape[0]] @ d_pi.astype(Y.dtype)
    return _sum(inertial, inertial, others)


def _inverse_dynamics_tangent(kernel, reference, primals, tangents, tau):
    model, q, qd, qdd, f_ext = primals
    terms = [_held_tangent(kernel, reference, primals, tangents)]
    if not all(isinstance(t, SymbolicZero) for t in tangents[1:4]):
        partials = kernel("inverse_dynamics_derivatives")(model, q, qd, qdd, f_ext)
        terms += [_times(J, t) for J, t in
                  zip(partials, _state_tangents(model, q, tangents[1:4]))]
    return _sum(tau, *terms)


def _forward_dynamics_tangent(kernel, reference, primals, tangents, qdd):
    model, q, qd, tau, f_ext = primals
    dq, dqd, dtau = _state_tangents(model, q, tangents[1:4])
    d_dq, d_dqd, M = kernel("inverse_dynamics_derivatives")(model, q, qd, qdd, f_ext)
    # ID's tangent at qdd with qdd held: the model's numbers and f_ext, q and qd.
    held = _held_tangent(kernel, reference, (model, q, qd, qdd, f_ext), tangents)
    dID = _sum(qdd, held, _times(d_dq, dq), _times(d_dqd, dqd))
    rhs = -dID if isinstance(dtau, SymbolicZero) else dtau.astype(qdd.dtype) - dID
    return linalg.cho_solve(linalg.cholesky(M), rhs)


def _reference_rule(kernel, reference, primals, tangents, out):
    return _reference_tangent(reference, primals, tangents, range(len(primals)))


#: The tangent rule of each one-state function: ``(kernel, reference, primals, tangents, out)
#: -> tangent of out``, with ``kernel(name)`` the one-state function ``name`` on the same path.
TANGENT_RULES = {"inverse_dynamics": _inverse_dynamics_tangent,
                 "forward_dynamics": _forward_dynamics_tangent,
                 "mass_matrix": _reference_rule,
                 "inverse_dynamics_derivatives": _reference_rule,
                 "regressor": _reference_rule}


def _chain_partials():
    """``dynamics.chain_rnea_partials``: the chain kernels' analytical RNEA derivatives
    (imported here: ``jaxdyn.dynamics`` imports the kernels)."""
    from ...dynamics import chain_rnea_partials
    return chain_rnea_partials


#: The single-state function on the chain kernels where it is not the reference.
_SINGLE = {"inverse_dynamics_derivatives": _chain_partials}


#: The regressor's single states and derivatives: its own program on XLA (the general
#: regressor is a layer above the kernels).
_regressor_xla = functools.partial(_xla_one, "regressor")


@functools.cache
def _one_state(name: str, impl: str, interpret: bool, reference, single=None):
    """``(model, *state) -> result`` of ONE state by ``BATCHED[name]``: batched by
    ``_vmappable``, differentiated by ``TANGENT_RULES[name]`` (section notes). ``reference``:
    the same function by other kernels (inverse dynamics for ``"forward_dynamics"`` and
    ``"inverse_dynamics"``); ``single``: the function on the chain kernels for a state
    outside ``vmap`` (``reference`` where None)."""
    one = _vmappable(name, impl, interpret, reference if single is None else single)
    rule = TANGENT_RULES[name]

    def kernel(other):
        ref = {"inverse_dynamics_derivatives": lambda: _partials_of(reference),
               "regressor": lambda: _regressor_xla}.get(other, lambda: reference)()
        return _one_state(other, impl, interpret, ref, _SINGLE.get(other, lambda: None)())

    @jax.custom_jvp
    def differentiable(model, *states):
        return one(model, *states)

    @functools.partial(differentiable.defjvp, symbolic_zeros=True)
    def differentiable_jvp(primals, tangents):
        out = differentiable(*primals)  # itself, so that higher orders take these rules too
        return out, rule(kernel, reference, primals, tangents, out)

    return differentiable


def inverse_dynamics_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.inverse_dynamics`` of ONE state (nq,), (nv,), (nv,) [, (nbodies, 6)] by the
    fused kernel: under ``jax.vmap`` the batch runs as one kernel call (outside it, by
    ``reference``); ``jax.jvp``, ``jax.grad`` and ``jax.jacfwd`` are exact (``_one_state``).
    ``reference``: the same function of ``(model, q, qd, qdd, f_ext)`` by the chain
    kernels."""
    return _one_state("inverse_dynamics", impl, interpret, reference)(model, q, qd, qdd, f_ext)


def mass_matrix_one(model: Model, q, *, reference, impl: str = "pallas",
                    interpret: bool = False):
    """``dynamics.mass_matrix`` of ONE configuration (nq,) by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q)`` gives its derivatives."""
    return _one_state("mass_matrix", impl, interpret, reference)(model, q)


def forward_dynamics_one(model: Model, q, qd, tau, f_ext=None, *, reference, single,
                         impl: str = "pallas", interpret: bool = False):
    """``dynamics.forward_dynamics`` of ONE state by the fused kernel (as
    ``inverse_dynamics_one``); ``reference(model, q, qd, qdd, f_ext)``: INVERSE dynamics by
    other kernels, for the tangents of the model's numbers and of ``f_ext``;
    ``single(model, q, qd, tau, f_ext)``: forward dynamics by the chain kernels (a state
    outside ``vmap``)."""
    return _one_state("forward_dynamics", impl, interpret, reference, single)(
        model, q, qd, tau, f_ext)


def inverse_dynamics_derivatives_one(model: Model, q, qd, qdd, f_ext=None, *, reference,
                                     impl: str = "pallas", interpret: bool = False):
    """``derivatives.inverse_dynamics_derivatives`` (its three (nv, nv) matrices, ``d/dq`` in
    q's tangent space) of ONE state by the fused kernel (as ``inverse_dynamics_one``);
    ``reference``: inverse dynamics by other kernels (for second derivatives)."""
    return _one_state("inverse_dynamics_derivatives", impl, interpret,
                      _partials_of(reference), _chain_partials())(model, q, qd, qdd, f_ext)


def regressor_one(model: Model, q, qd, qdd, *, impl: str = "pallas", interpret: bool = False):
    """``regression.regressor`` (nv, 10 nbodies + 3 nv) of ONE state by the fused kernel (as
    ``inverse_dynamics_one``); outside ``vmap`` and for its derivatives, the same generated
    code on XLA."""
    return _one_state("regressor", impl, interpret, _regressor_xla)(model, q, qd, qdd)
