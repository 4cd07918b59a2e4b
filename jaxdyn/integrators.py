"""Time integration: one step of the equations of motion, and rollouts over torque sequences.

The state is ``(q, qd)`` in jaxdyn's coordinates (``jaxdyn.joints``). During a step the
joint forces are ``tau`` (held constant over the step) plus the passive viscous damping
``-damping * qd``, and the accelerations come from ``forward_dynamics`` (ABA).

Methods (``METHODS``):

* ``"semi_implicit_euler"`` (the default): MuJoCo's ``Euler`` integrator. The acceleration
  treats the joint damping implicitly, ``a = (M + dt D)^-1 M a_explicit`` with ``D =
  diag(damping)`` (in the velocity coordinates of the step, world-frame linear velocity for
  free joints, as MuJoCo's ``qvel``), then ``qd' = qd + dt a``, ``q' = q (+) dt qd'``. Equal
  to ``mj_step`` with default flags (constraints aside) on damped models; stable for any
  damping, however stiff against light links. One ABA, one CRBA and one Cholesky solve.
  (MuJoCo's ``implicitfast`` does the same for joint damping; it differs only where actuators
  have velocity gains, which jaxdyn does not model.)
* ``"semi_implicit_euler_explicit_damping"``: the same with the damping explicit, ``a =
  a_explicit`` (MuJoCo's Euler with ``mjDSBL_EULERDAMP``): one ABA per step, unstable once
  ``dt`` exceeds about ``2 m / d`` for the lightest mode (``m`` its inertia, ``d`` its
  damping).
* ``"rk4"``: the classical Runge-Kutta tableau, every stage's configuration taken from the
  step's start, ``q_i = q (+) dt sum_j a_ij k_j``. For ball and free joints the orientation
  rates ``k_j`` are mapped into the Lie algebra by ``dexp^-1`` (Runge-Kutta-Munthe-Kaas),
  which keeps the method fourth order for every joint type (adding the body angular
  velocities directly would be second order). It agrees with MuJoCo's ``RK4`` integrator to
  rounding (tests/test_integrators.py). Four ABAs per step. Damping is explicit here: RK4 is
  stable for a damped mode only while ``dt d / m <= 2.78`` (its stability interval on the
  negative real axis), so stiff damping needs ``dt`` below ``2.78 m / d``; an implicit
  Runge-Kutta method would need a Newton solve per stage, so none is offered. Use
  ``semi_implicit_euler`` for stiffly damped robots.

``(+)`` is ``integrate_configuration``, which keeps quaternions unit. Free joints are
integrated with their linear velocity in the world frame (``R v``, MuJoCo's ``qvel``): a
lone free body without forces then keeps its world-frame velocity exactly, spinning or not.

Everything is differentiable in forward and reverse mode (``rollout`` is a ``lax.scan``;
``remat=True`` recomputes each step in the backward pass instead of storing it) and
``vmap``-able over initial states, torque sequences and models.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

from . import compute, linalg
from .checks import check_state, check_vector
from .contacts import Contacts, constrain, constrained_forward_dynamics, impulse_dynamics
from .dynamics import forward_dynamics, inverse_dynamics, mass_matrix
from .forward import forward_in_world
from .joint_types import joint_type
from .joints import (
    body_acceleration,
    body_velocity,
    difference_configuration,
    integrate_configuration,
    world_acceleration,
    world_velocity,
)
from .model import Model
from .world import World, check_world

SEMI_IMPLICIT_EULER = "semi_implicit_euler"
SEMI_IMPLICIT_EULER_EXPLICIT_DAMPING = "semi_implicit_euler_explicit_damping"
RK4 = "rk4"
METHODS = (SEMI_IMPLICIT_EULER, SEMI_IMPLICIT_EULER_EXPLICIT_DAMPING, RK4)

# Butcher tableau of the classical RK4: stage coefficients a_ij and weights b_i.
_RK4_A = ((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0))
_RK4_B = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)


def _check_method(method: str):
    if method not in METHODS:
        raise ValueError(f"unknown integration method {method!r}; expected one of {METHODS}")


def _qdd(model: Model, q, qd, tau, f_ext, contacts=None, dt=None, warm=None):
    """``(qdd, qacc)``: accelerations under ``tau`` and the passive damping ``-damping * qd``
    (and the active contacts of ``contacts``, if given: rigid ``Contacts``, or a ``World``'s
    soft constraints, MuJoCo's ``mj_forward`` for a step ``dt``, its solve started from
    ``warm``); ``qacc`` the world's solution in MuJoCo's coordinates and its mass matrix (None
    without a world): the next step's warm start and the implicit damping's inertia."""
    if isinstance(contacts, World):
        out = forward_in_world(model, contacts, q, qd, tau, dt, f_ext, warm)
        return out.qdd, (out.qacc, out.M)
    if contacts is not None:
        return constrained_forward_dynamics(model, q, qd, tau - model.damping * qd,
                                            contacts)[0], None
    return forward_dynamics(model, q, qd, tau - model.damping * qd, f_ext), None


def _semi_implicit_euler(model, q, qd, tau, dt, f_ext, contacts=None, implicit_damping=True,
                         warm=None):
    # a: d/dt of the world velocity, in the step's body coordinates (T^-1 of it)
    warm_next = None
    if implicit_damping and isinstance(contacts, Contacts):
        # the constrained accelerations of the implicitly damped inertia M + dt D: the free
        # ones of M + dt D (as below, in q's own coordinates), then the contacts' forces
        M = mass_matrix(model, q)
        M_damped = M + dt * jnp.diag(model.damping.astype(M.dtype))
        free = linalg.spd_solve(M_damped, M @ _qdd(model, q, qd, tau, f_ext)[0])
        qdd = constrain(model, q, qd, free, M_damped, contacts)[0]
        a = body_velocity(model, q, world_acceleration(model, q, qd, qdd))
        implicit_damping = False
    else:
        qdd, solved = _qdd(model, q, qd, tau, f_ext, contacts, dt, warm)
        a = body_velocity(model, q, world_acceleration(model, q, qd, qdd))
        if solved is not None:
            warm_next, M = solved
    if implicit_damping:  # (M + dt D) a_implicit = M a_explicit (MuJoCo's Euler)
        if warm_next is None:
            M = mass_matrix(model, q)
        a = linalg.spd_solve(M + dt * jnp.diag(model.damping.astype(M.dtype)), M @ a)
    w = world_velocity(model, q, qd) + dt * world_velocity(model, q, a)
    q_next = integrate_configuration(model, q, body_velocity(model, q, w), dt)
    return q_next, body_velocity(model, q_next, w), warm_next


def _semi_implicit_euler_explicit_damping(model, q, qd, tau, dt, f_ext, contacts=None,
                                          warm=None):
    return _semi_implicit_euler(model, q, qd, tau, dt, f_ext, contacts, implicit_damping=False,
                                warm=warm)


def _rotation_joints(model: Model):
    """Velocity index of the first of the 3 angular rates of every ball and free joint."""
    return [model.v_offsets[i] + joint_type(jt).rotation[1].start
            for i, jt in enumerate(model.joint_types) if joint_type(jt).rotation]


def _algebra_rates(model: Model, theta, w):
    """``w`` with every ball/free joint's body angular velocity ``omega`` replaced by the rate
    of its rotation vector ``theta`` (``R = R0 exp(theta)``): ``theta_dot = dexp_{-theta}^-1
    omega = omega + theta x omega / 2 + c(|theta|) theta x (theta x omega)``, with
    ``c = (1 - (t/2) cot(t/2)) / t^2`` (1/12 at t = 0)."""
    for a in _rotation_joints(model):
        t, om = theta[a:a + 3], w[a:a + 3]
        t_sq = jnp.dot(t, t)
        # the closed form cancels for small angles: its Taylor series there (error < 1e-16)
        small = t_sq < 1e-2
        safe = jnp.where(small, 1.0, t_sq)
        half = 0.5 * jnp.sqrt(safe)
        series = 1.0 / 12.0 + t_sq * (1.0 / 720.0 + t_sq * (1.0 / 30240.0 + t_sq / 1209600.0))
        c = jnp.where(small, series, (1.0 - half / jnp.tan(half)) / safe)
        tw = jnp.cross(t, om)
        w = w.at[a:a + 3].set(om + 0.5 * tw + c * jnp.cross(t, tw))
    return w


def _rk4(model, q, qd, tau, dt, f_ext, contacts=None, warm=None):
    """Runge-Kutta-Munthe-Kaas RK4: stage i sits at ``q (+) theta_i`` with ``theta_i = dt sum_j
    a_ij k_j`` in the Lie algebra of each joint, ``k_j`` the stage rates. A world's solves
    start from the previous stage's; the first stage's is the next step's warm start."""
    w0 = world_velocity(model, q, qd)
    rates, accelerations = [], []  # k_i (algebra rates) and d/dt of the world velocity
    warm_next = None
    for a in _RK4_A:
        theta = dt * sum(aj * kj for aj, kj in zip(a, rates)) if a else jnp.zeros_like(w0)
        if a:
            q_i = integrate_configuration(model, q, body_velocity(model, q, theta / dt), dt)
            w_i = w0 + dt * sum(aj * acc for aj, acc in zip(a, accelerations))
        else:
            q_i, w_i = q, w0
        qd_i = body_velocity(model, q_i, w_i)
        rates.append(_algebra_rates(model, theta, w_i))
        qdd_i, solved = _qdd(model, q_i, qd_i, tau, f_ext, contacts, dt, warm)
        if solved is not None:
            warm = solved[0]
            warm_next = warm if warm_next is None else warm_next
        accelerations.append(world_acceleration(model, q_i, qd_i, qdd_i))
    k_mean = sum(b * k for b, k in zip(_RK4_B, rates))
    wdot_mean = sum(b * acc for b, acc in zip(_RK4_B, accelerations))
    q_next = integrate_configuration(model, q, body_velocity(model, q, k_mean), dt)
    return q_next, body_velocity(model, q_next, w0 + dt * wdot_mean), warm_next


_STEPPERS = {SEMI_IMPLICIT_EULER: _semi_implicit_euler,
             SEMI_IMPLICIT_EULER_EXPLICIT_DAMPING: _semi_implicit_euler_explicit_damping,
             RK4: _rk4}


@functools.partial(jax.jit, static_argnames=("method",))
@compute.scoped
def step(model: Model, q, qd, tau, dt, method: str = SEMI_IMPLICIT_EULER, f_ext=None,
         contacts=None, world=None):
    """One time step of the equations of motion under the joint forces ``tau``.

    Args:
        q: (nq,) configuration. qd: (nv,) velocity. tau: (nv,) joint forces, held over the
            step (damping is added: see the module notes). dt: scalar step (s).
        method: one of ``METHODS``.
        f_ext: optional (nbodies, 6) external wrench per body, body frame, held over the step.
        contacts: optional ``jaxdyn.contacts.Contacts``: the accelerations are the
            constrained ones (``constrained_forward_dynamics``'s; for the default method,
            those of its implicitly damped inertia ``M + dt D``: ``jaxdyn.contacts.constrain``).
        world: optional ``jaxdyn.World`` (``jaxdyn.load_scene``): the accelerations are
            MuJoCo's ``mj_forward``'s (``jaxdyn.world_forward``: contacts found by collision,
            joint limits, friction loss, springs), so the default method is ``mj_step`` with
            MuJoCo's Euler integrator and ``"rk4"`` its RK4 (collision at every stage).
    Returns:
        (q_next (nq,), qd_next (nv,)).
    """
    _check_method(method)
    held = _held(model, f_ext, contacts, world)
    q, qd, tau = check_state(model, q=q, qd=qd, tau=tau)
    return _STEPPERS[method](model, q, qd, tau, jnp.asarray(dt, model.dtype), f_ext, held)[:2]


def _held(model, f_ext, contacts, world):
    """What constrains the robot: rigid ``contacts``, a ``world``, or None (checked)."""
    if world is not None:
        if contacts is not None:
            raise ValueError("pass rigid `contacts` or a `world`, not both")
        check_world(model, world)
        return world
    if contacts is not None and f_ext is not None:
        raise ValueError("contacts and f_ext together are not supported: pass one")
    return contacts


@functools.partial(jax.jit, static_argnames=("method", "remat", "controller"))
@compute.scoped
def rollout(model: Model, q0, qd0, taus, dt, method: str = SEMI_IMPLICIT_EULER, f_ext=None,
            remat: bool = False, contacts=None, schedule=None, world=None, controller=None):
    """Simulate ``T`` steps from ``(q0, qd0)`` under the torque sequence ``taus`` (a
    ``lax.scan`` of ``step``).

    Args:
        q0: (nq,) initial configuration. qd0: (nv,) initial velocity.
        taus: (T, nv) joint forces, one row per step (zero-order hold). dt: scalar step (s).
        method: one of ``METHODS``.
        f_ext: optional external wrenches, body frame: (nbodies, 6) for every step, or
            (T, nbodies, 6) per step.
        remat: recompute each step in reverse mode instead of storing its intermediates
            (``jax.checkpoint``): memory O(T) states instead of O(T) ABA passes.
        contacts: optional ``jaxdyn.contacts.Contacts`` held during the steps (see
            ``step``).
        schedule: optional (T, nc) bools, the contacts active at each step (default:
            ``contacts.active`` throughout). A contact that becomes active at a step first
            stops its velocity by an impact (``impulse_dynamics``, restitution 0), as
            contact-implicit schedules need.
        world: optional ``jaxdyn.World``: every step is MuJoCo's (see ``step``); each step's
            constraint solve starts from the previous one's solution (MuJoCo's warm start).
        controller: optional feedback ``tau = controller(q, qd, u)`` (a function, static:
            pass the same object to reuse the compiled rollout), applied at every step with
            ``u = taus[k]``, which may then have any per-step shape (T, ...): targets of a
            PD controller, a policy's inputs.
    Returns:
        (q (T + 1, nq), qd (T + 1, nv)): the initial state, then the state after each step.
    """
    _check_method(method)
    q0, qd0 = check_state(model, q=q0, qd=qd0)
    taus = jnp.asarray(taus)
    if controller is None and (taus.ndim != 2 or taus.shape[1] != model.nv):
        raise ValueError(f"`taus` must have shape (T, {model.nv}) (steps, the model's nv), got "
                         f"shape {tuple(taus.shape)}")
    if controller is None:
        taus = taus.astype(model.dtype)
    per_step = f_ext is not None and jnp.ndim(f_ext) == 3
    if f_ext is not None:
        expected = (taus.shape[0], model.nbodies, 6) if per_step else (model.nbodies, 6)
        if jnp.shape(f_ext) != expected:
            raise ValueError(f"`f_ext` must have shape (nbodies, 6) = {(model.nbodies, 6)} or "
                             f"(T, nbodies, 6) = {(taus.shape[0], model.nbodies, 6)}, got "
                             f"shape {tuple(jnp.shape(f_ext))}")
    held = _held(model, f_ext, contacts, world)
    if schedule is not None:
        if contacts is None:
            raise ValueError("a contact `schedule` needs `contacts`")
        schedule = jnp.asarray(schedule, bool)
        if schedule.shape != (taus.shape[0], len(contacts.targets)):
            raise ValueError(f"`schedule` must have shape (T, nc) = "
                             f"{(taus.shape[0], len(contacts.targets))}, got "
                             f"{tuple(schedule.shape)}")
    dt = jnp.asarray(dt, model.dtype)
    stepper = _STEPPERS[method]

    def body(carry, inputs):
        q, qd, before, warm = carry
        tau, f, now = inputs
        now_held = held
        if schedule is not None:
            qd = impulse_dynamics(model, q, qd, contacts.replace(active=now & ~before))[0]
            now_held, before = contacts.replace(active=now), now
        if controller is not None:
            tau = jnp.asarray(controller(q, qd, tau), model.dtype)
        q, qd, warm = stepper(model, q, qd, tau, dt, f if per_step else f_ext, now_held,
                              warm=warm)
        return (q, qd, before, warm), (q, qd)

    if remat:
        body = jax.checkpoint(body)
    start = None if contacts is None else jnp.asarray(contacts.active, bool)
    warm0 = jnp.zeros(model.nv, model.dtype) if world is not None else None  # mjData's
    _, (qs, qds) = jax.lax.scan(body, (q0, qd0, start, warm0),
                                (taus, f_ext if per_step else None, schedule))
    return jnp.concatenate([q0[None], qs]), jnp.concatenate([qd0[None], qds])


@jax.jit
@compute.scoped
def trajectory_inverse_dynamics(model: Model, q, qd, qdd, f_ext=None):
    """``inverse_dynamics`` at every sample of a trajectory (a ``vmap`` over time).

    Args:
        q: (T, nq). qd, qdd: (T, nv). f_ext: optional (T, nbodies, 6).
    Returns:
        tau (T, nv) (rigid-body terms; damping not included, as in ``inverse_dynamics``).
    """
    if f_ext is None:
        return jax.vmap(lambda *x: inverse_dynamics(model, *x))(q, qd, qdd)
    return jax.vmap(lambda *x: inverse_dynamics(model, *x))(q, qd, qdd, f_ext)


@functools.partial(jax.jit, static_argnames=("method",))
@compute.scoped
def euler_torques(model: Model, q, qd0, dt, method: str = SEMI_IMPLICIT_EULER):
    """The torques under which ``rollout(model, q[0], qd0, taus, dt, method)`` (semi-implicit
    Euler) passes exactly through the configurations ``q[1:]``: the discrete inverse dynamics
    that a direct transcription (collocation) of a trajectory optimisation constrains.

    With ``u_k = difference_configuration(q_k, q_{k+1}, dt)``, the step's new velocity is
    ``qd_{k+1} = u_k`` (moved to ``q_{k+1}`` for free joints), its acceleration
    ``(qd_{k+1} - qd_k) / dt``, and ``tau_k`` is ``inverse_dynamics`` there plus the damping
    at the new velocity ``damping * u_k`` (implicit damping, the default method) or at the
    old one ``damping * qd_k`` (``"semi_implicit_euler_explicit_damping"``).

    Args:
        q: (T + 1, nq) configurations. qd0: (nv,) initial velocity. dt: scalar step (s).
        method: ``"semi_implicit_euler"`` or ``"semi_implicit_euler_explicit_damping"``.
    Returns:
        (taus (T, nv), qd (T + 1, nv)): the torques and the velocities of the rollout.
    """
    q = jnp.asarray(q)
    if q.ndim != 2 or q.shape[1] != model.nq or q.shape[0] < 2:
        raise ValueError(f"`q` must have shape (T + 1, {model.nq}) with T >= 1 (the model's "
                         f"nq), got shape {tuple(q.shape)}")
    if method not in (SEMI_IMPLICIT_EULER, SEMI_IMPLICIT_EULER_EXPLICIT_DAMPING):
        raise ValueError(f"euler_torques inverts a semi-implicit Euler step: method must be "
                         f"{SEMI_IMPLICIT_EULER!r} or {SEMI_IMPLICIT_EULER_EXPLICIT_DAMPING!r},"
                         f" got {method!r}")
    q = q.astype(model.dtype)
    qd0 = check_vector(model, "qd0", qd0, model.nv, "nv")
    dt = jnp.asarray(dt, model.dtype)
    u = jax.vmap(lambda a, b: difference_configuration(model, a, b, dt))(q[:-1], q[1:])
    w_next = jax.vmap(lambda a, v: world_velocity(model, a, v))(q[:-1], u)
    qd_next = jax.vmap(lambda a, w: body_velocity(model, a, w))(q[1:], w_next)
    qd = jnp.concatenate([qd0[None], qd_next])
    w_now = jax.vmap(lambda a, v: world_velocity(model, a, v))(q[:-1], qd[:-1])
    qdd = jax.vmap(lambda a, v, wd: body_acceleration(model, a, v, wd))(
        q[:-1], qd[:-1], (w_next - w_now) / dt)
    damped = u if method == SEMI_IMPLICIT_EULER else qd[:-1]
    taus = trajectory_inverse_dynamics(model, q[:-1], qd[:-1], qdd) + model.damping * damped
    return taus, qd
