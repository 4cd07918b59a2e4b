"""MuJoCo's ``mj_forward`` on a ``World``: collision, constraints and their solve, giving the
accelerations of a robot that touches the world.

    out = jaxdyn.world_forward(model, world, q, qd, tau)
    out.qdd            # (nv,) accelerations, jaxdyn's coordinates
    out.contact        # the Contact buffer (positions, frames, distances, active slots)
    out.force          # (nefc,) constraint forces (MuJoCo's efc_force)

The stages, each a function of its own: ``jaxdyn.collision.collide`` (``mj_collision``),
``jaxdyn.contacts.constraint.make_constraint`` (``mj_makeConstraint``,
``mj_referenceConstraint``), ``jaxdyn.contacts.solver.solve`` (``mj_fwdConstraint``, Newton).
The smooth dynamics are jaxdyn's (ABA and CRBA, equal to MuJoCo's ``qacc_smooth`` and ``qM``)
under ``tau`` plus the passive forces (``passive_forces``: joint damping and springs).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import compute
from .checks import check_state
from .collision.driver import Contact, collide
from .contacts.constraint import Constraints, contact_forces, make_constraint
from .contacts.solver import solve
from .dynamics import forward_dynamics, mass_matrix
from .joint_types import joint_type
from .joints import body_acceleration, world_acceleration, world_velocity_matrix
from .kinematics import parent_transforms, world_transforms
from .model import Model
from .world import World, check_world


class WorldForward(NamedTuple):
    """What ``world_forward`` computed.

    Fields:
        qdd: (nv,) accelerations (jaxdyn's coordinates).
        qacc: (nv,) the same in MuJoCo's velocity coordinates (``jaxdyn.joints.world_velocity``;
            MuJoCo's ``qacc`` in jaxdyn's dof order).
        contact: the ``jaxdyn.collision.Contact`` buffer.
        constraints: the ``jaxdyn.contacts.constraint.Constraints`` rows.
        force: (nefc,) the rows' forces (``efc_force``).
        qfrc_constraint: (nv,) the generalised constraint force in jaxdyn's coordinates
            (``J^T force`` mapped back).
        iterations: () Newton iterations. gradient: () the final scaled gradient norm.
        M: (nv, nv) the mass matrix at ``q`` (jaxdyn's coordinates; armature included).
    """

    qdd: jax.Array
    qacc: jax.Array
    contact: Contact
    constraints: Constraints
    force: jax.Array
    qfrc_constraint: jax.Array
    iterations: jax.Array
    gradient: jax.Array
    M: jax.Array

    def contact_forces(self):
        """(ncon, 6) each contact slot's force and torque in its frame (normal, two tangents,
        spin, two rolls; MuJoCo's ``mj_contactForce``), zero for inactive slots."""
        if self.contact is None:
            return jnp.zeros((0, 6), self.qdd.dtype)
        return contact_forces(self.constraints, self.force, self.contact)


def passive_forces(model: Model, world: World, q, qd):
    """MuJoCo's ``qfrc_passive`` (nv,) that jaxdyn models: joint damping ``-damping qd`` and
    the springs of 1-dof joints ``-stiffness (q - springref)`` (``World.stiffness``)."""
    tau = -model.damping * qd
    if world is None:
        return tau
    stiffness = jnp.asarray(world.stiffness, tau.dtype)
    springref = jnp.asarray(world.springref, tau.dtype)
    for b, jt in enumerate(model.joint_types):
        if joint_type(jt).nv == 1 and joint_type(jt).nq == 1:
            i, v = model.q_offsets[b], model.v_offsets[b]
            tau = tau.at[v].add(-stiffness[b] * (q[i] - springref[b]))
    return tau


def forward_in_world(model: Model, world: World, q, qd, tau, dt, f_ext=None,
                     qacc_warmstart=None) -> WorldForward:
    """``world_forward`` without the checks (``q``, ``qd``, ``tau`` of the model's dtype);
    ``qacc_warmstart`` (nv,): a start for the solve in MuJoCo's coordinates (a previous
    ``qacc``)."""
    dtype = q.dtype
    # MuJoCo's qacc_smooth = M^-1 qfrc_smooth, by the ABA (not a second batched LAPACK
    # factorisation: on the CPU, two that may run at once can deadlock XLA's thread pool,
    # jaxlib 0.10.2; docs/notes/world-contact.md)
    a0 = forward_dynamics(model, q, qd, tau + passive_forces(model, world, q, qd), f_ext)
    M = mass_matrix(model, q)
    W = world_velocity_matrix(model, q)
    M_u = W @ M @ W.T
    a0_u = world_acceleration(model, q, qd, a0)
    contact = None
    if world.options.contact and world.pairs.count:
        R, p = world_transforms(model, parent_transforms(model, q))
        contact = collide(world, R, p)
    rows = make_constraint(model, world, q, qd, contact, dt)
    opts = world.options
    sol = solve(rows, M_u, a0_u, tolerance=opts.tolerance, ls_tolerance=opts.ls_tolerance,
                meaninertia=world.meaninertia, iterations=opts.iterations,
                ls_iterations=opts.ls_iterations, qacc_start=qacc_warmstart,
                implicit=opts.implicit_gradient)
    qdd = body_acceleration(model, q, qd, sol.qacc)
    qfrc = W.T @ (rows.J.T @ sol.force) if rows.count else jnp.zeros(model.nv, dtype)
    return WorldForward(qdd, sol.qacc, contact, rows, sol.force, qfrc, sol.iterations,
                        sol.gradient, M)


@jax.jit
@compute.scoped
def world_forward(model: Model, world: World, q, qd, tau, dt=None) -> WorldForward:
    """MuJoCo's ``mj_forward`` (module notes): the accelerations of ``model`` at ``(q, qd)``
    under the joint forces ``tau`` (nv,), with ``world``'s contacts, joint limits and friction
    loss, and what the constraint stages computed on the way.

    Args:
        model: the robot; world: its ``World`` (``jaxdyn.load_scene``).
        q: (nq,), qd: (nv,), tau: (nv,) (applied joint forces; the passive damping and springs
            are added).
        dt: the time step the constraints' ``solref`` is bounded by (``timeconst >= 2 dt``);
            default ``world.options.timestep``.
    Returns:
        ``WorldForward``.
    """
    check_world(model, world)
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    dt = world.options.timestep if dt is None else dt
    return forward_in_world(model, world, q, qd, tau, jnp.asarray(dt, q.dtype))
