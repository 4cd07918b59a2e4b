"""Batched jumps of the Solo12 quadruped with a contact schedule: vertical jumps of
different heights, optimised at once.

    python examples/legged.py           # 8 jumps, 4-11 cm (4-6 min, 2 CPU cores), PNGs in
                                        # examples/figures/
    python examples/legged.py --quick   # what make test runs (2 jumps, 25 ms intervals); PNGs
                                        # in out/examples/ (ignored by git)
    python examples/legged.py --quick --out /tmp/jump   # --out chooses the folder in either mode

Each task: Solo12 (floating base, 18 dof, 2.5 kg) stands at rest on its four feet in the
SRDF "standing" pose, pushes off (stance: FL_FOOT, FR_FOOT, HL_FOOT, HR_FOOT held), flies
(no contact), lands on the same footholds (an impact, then the four feet held again) and
comes to rest in the standing pose. The jump height ``h`` is the base's highest point above
its standing height; the flight lasts ``2 sqrt(2 h / g)`` (rounded to an even number of
intervals), so every task has its own schedule: a (T, 4) array of ``active`` masks of one
``jaxdyn.contacts.Contacts`` set, whose shapes never change, so one compiled function serves
every task.

The dynamics of an interval is one step of semi-implicit Euler (``dt``; ``jaxdyn.step``'s
``"semi_implicit_euler_explicit_damping"`` arithmetic) through
``jaxdyn.contacts.constrained_forward_dynamics``, which gives the accelerations and the
contact forces ``lam`` of the held feet (per foot a 3-D force in world axes, ``lam[3 k + 2]``
the normal force), held with Baumgarte gains (critically damped, ``w dt = 0.5``). The
touchdown interval starts with the impact, ``impulse_dynamics`` (restitution 0), whose
derivatives are ``impulse_dynamics_derivatives``. Multiple shooting: the unknowns are, per
interval ``k``, the 12 joint torques ``tau_k`` (held over the interval; the base is
unactuated) and the state ``x_{k+1} = (q_{k+1}, qd_{k+1})`` at its end, moved in the tangent
space (``jaxdyn.integrate_configuration``: 36 numbers a state, the quaternion kept unit).
Residuals: the defects ``x_{k+1} (-) Phi(x_k, tau_k)`` (a large weight); minimum effort
``sum |tau / tau_max|^2 dt``; hinge penalties on the torque limit (2.7 N m: the Solo12
actuator's peak joint torque, 0.025 N m/A x 12 A x 9:1 gear), on the normal forces of the
held feet (``f_n >= 0.25 N``: unilateral) and their friction cone (``|f_t| <= 0.6 f_n``,
inside the checked ``mu = 0.7``), on the touchdown impulses (the same cone, ``i_n >= 0``)
and on the feet's height in flight (``>= 0``); the feet at their footholds at touchdown,
the apex height, a light posture and speed regularisation and the final rest in the standing
pose as penalties. Levenberg-Marquardt (one damping per task) on this least-squares
problem, with the block-tridiagonal normal equations (blocks of 48) solved by a block
Thomas recursion, as in ``examples/trajopt.py``. The Jacobians are forward mode
(``jax.jvp``) through the Euler step, where ``constrained_forward_dynamics`` brings its own
rule (the implicit function theorem); the intervals of every task are one ``jax.vmap``
batch. The full run starts coarse (intervals of ``2 dt``), then refines.

A task counts as solved when its torques, replayed from rest through ``jaxdyn.rollout(...,
"semi_implicit_euler_explicit_damping", contacts=cs, schedule=schedule)`` (which applies
the impact where the feet touch down), reach the jump height within 2 mm and end at rest
(base within 2 mm of its standing height, every speed below 0.01 m/s or rad/s), with the
replay's contact forces and touchdown impulses unilateral and inside the friction cone
``mu = 0.7``, the torques within 2.7 N m, the held feet within 5 mm of their footholds
(Euler's drift of a held contact grows as ``dt^2``: about 4 mm at 25 ms, 0.7 mm at 10 ms,
most of it in the step after the impact) and the feet above the ground in flight.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn
from jaxdyn import contacts as C
from jaxdyn import spatial

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
if HERE not in sys.path:  # _progress.py, also when the tests load this file by its path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402

URDF = "solo_description/robots/solo12.urdf"
FEET = ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
# example-robot-data's SRDF "standing" pose (rad), per leg hip abduction, hip and knee flexion
STANDING = {"FL": (0.1, 0.8, -1.6), "FR": (-0.1, 0.8, -1.6),
            "HL": (0.1, -0.8, 1.6), "HR": (-0.1, -0.8, 1.6)}
TAU_MAX = 2.7  # N m, every joint (Solo12's actuator: 0.025 N m/A x 12 A x 9:1 gear)
MU = 0.7  # friction coefficient the replay is checked against
MU_PLAN, F_MIN = 0.6, 0.25  # the planned cone and the least normal force (N) of a held foot
BAUMGARTE = 0.5  # Baumgarte gains of the held feet: kd = 2 w, kp = w^2 with w dt = this
G = 9.81  # m/s^2
# penalty weights: defects (per m^2, rad^2, (m/s)^2), torque hinge (per (tau/tau_max)^2),
# contact hinges (per (f / m g)^2, an impulse as m g dt), flight clearance and the feet at
# their footholds at touchdown (per m^2), apex (per m^2), final rest (per tangent unit^2),
# regularisation (per s)
W_DEFECT, W_LIMIT, W_FORCE, W_CLEAR = 1e8, 1e4, 1e4, 1e6
W_TOUCH, W_APEX, W_FINAL = 1e6, 1e6, 1e5
W_POSTURE, W_SPEED = 1.0, 1e-2
MARGIN_TAU = 0.02  # the torque hinge starts this fraction inside the limit
# "solved" (the replay): apex and final base height within these (m), final speeds below
# (m/s, rad/s), the feet within HELD_TOL (m) of their footholds while held
APEX_TOL, REST_TOL, SPEED_TOL, HELD_TOL = 2e-3, 2e-3, 1e-2, 5e-3
NU, NX = 12, 36  # torques and tangent state size; a block of unknowns is (tau_k, x_{k+1})
NZ = NU + 19 + 18  # a block as stored: (tau_k, q_{k+1}, qd_{k+1})


def standing_pose(model):
    """The SRDF standing pose with the base lowered until the feet touch z = 0 (nq,)."""
    q = np.zeros(model.nq)
    q[3] = 1.0  # quaternion (w, x, y, z): level
    q[7:] = [STANDING[name[:2]][("HAA", "HFE", "KFE").index(name[3:])]
             for name in model.joint_names[1:]]
    _, p = jaxdyn.frame_poses(model, jnp.asarray(q))
    feet = [model.frame_names.index(f) for f in FEET]
    q[2] = -float(np.mean(np.asarray(p)[feet, 2]))  # the base at 0: feet at -q[2]
    return jnp.asarray(q, model.dtype)


def feet_contacts(model, q, dt):
    """The four feet, 3-D point contacts in world axes held at their placements at ``q``, with
    Baumgarte gains for intervals of ``dt`` (kd = 2 w, kp = w^2: a critically damped error,
    w dt = BAUMGARTE)."""
    w = BAUMGARTE / dt  # 1/s
    return jax.jit(lambda q: C.contacts(model, FEET, 3, "local_world_aligned", kp=w ** 2,
                                        kd=2 * w, q=q))(q)  # one compiled call, not many


def static_torques(model, q, cs):
    """Joint torques (12,) that hold the standing pose, with the contact forces of least norm:
    ``S^T tau + Jc^T lam = g(q)`` (S selects the 12 actuated joints)."""
    g = np.asarray(jaxdyn.gravity_forces(model, q))
    J = np.asarray(C.contact_jacobian(model, q, cs))
    A = np.concatenate([np.eye(model.nv)[:, 6:], J.T], axis=1)
    return jnp.asarray(np.linalg.lstsq(A, g, rcond=None)[0][:NU], model.dtype)


def schedules(heights, dt, push, land):
    """Per task: the contact schedule (n, T, 4) (interval k: feet held during it), the
    takeoff and touchdown intervals (n,), the apex state index (n,) and T. Push-off ``push``
    s, flight ``2 sqrt(2 h / g)`` rounded to an even number of intervals, landing at least
    ``land`` s."""
    flight = 2 * np.maximum(1, np.round(np.sqrt(8 * np.asarray(heights) / G) / (2 * dt)))
    k_off = int(round(push / dt))
    T = k_off + int(flight.max()) + int(round(land / dt))
    T += T % 2  # an even number of intervals (the coarse level has half)
    k_touch = (k_off + flight).astype(int)
    k = np.arange(T)
    active = (k[None] < k_off) | (k[None] >= k_touch[:, None])
    return (np.repeat(active[:, :, None], 4, axis=2), np.full(len(heights), k_off), k_touch,
            k_off + (k_touch - k_off) // 2, T)


def value_and_jacfwd(f, x):
    """``f(x)`` and its Jacobian (forward mode: one ``jvp`` per column, the primal once)."""
    basis = jnp.eye(x.shape[0], dtype=x.dtype)
    return jax.vmap(lambda t: jax.jvp(f, (x,), (t,)), out_axes=(None, -1))(basis)


class Problem:
    """The jumps: unknowns ``z`` (T, 49) per task = per interval ``(tau_k, q_{k+1},
    qd_{k+1})`` from the fixed ``x_0`` = standing at rest; the tangent of a block is 48."""

    def __init__(self, model, steps, dt, q_stand, cs):
        self.model, self.T, self.dt, self.q_stand, self.cs = model, steps, dt, q_stand, cs
        self.feet = [model.frame_names.index(f) for f in FEET]
        self.weight = float(jnp.sum(model.mass)) * G  # N

    # -- the dynamics ------------------------------------------------------------------
    def euler(self, q, qd, u, active):
        """One step of ``"semi_implicit_euler_explicit_damping"`` (jaxdyn.step's arithmetic:
        the base's linear velocity integrated in world axes) under the joint torques ``u`` with
        the feet ``active`` held; returns (q', qd', lam (12,))."""
        tau = jnp.concatenate([jnp.zeros(6, u.dtype), u])
        qdd, lam = C.constrained_forward_dynamics(self.model, q, qd, tau,
                                                  self.cs.replace(active=active))
        R = spatial.quat_to_matrix(q[3:7])
        w, v = qd[:3], qd[3:6]
        v_world = R @ v + self.dt * R @ (qdd[3:6] + jnp.cross(w, v))
        step = jnp.concatenate([w + self.dt * qdd[:3], R.T @ v_world,
                                qd[6:] + self.dt * qdd[6:]])
        q_next = jaxdyn.integrate_configuration(self.model, q, step, self.dt)
        R_next = spatial.quat_to_matrix(q_next[3:7])
        return q_next, step.at[3:6].set(R_next.T @ v_world), lam

    def retract(self, q, qd, dx):
        """The state ``(q, qd) (+) dx``, dx in the tangent space (36,)."""
        return jaxdyn.integrate_configuration(self.model, q, dx[:18], 1.0), qd + dx[18:]

    def flow(self, q, qd, u, active):
        """``y = (q' (19), qd' (18), lam (12))`` and ``dy / d(dx_k, tau_k)`` (49, 48)."""
        def f(w):
            qq, vv = self.retract(q, qd, w[:NX])
            return jnp.concatenate(self.euler(qq, vv, u + w[NX:], active))

        return value_and_jacfwd(f, jnp.zeros(NX + NU, qd.dtype))

    # -- the residuals -----------------------------------------------------------------
    def interval_residuals(self, y, u, dx, q, qd, active):
        """Residuals of interval k from its flow ``y``, torques ``u`` and the end state
        ``(q, qd) (+) dx``: defects, effort, torque and contact hinges."""
        q1, qd1 = self.retract(q, qd, dx)
        defect = jnp.concatenate([jaxdyn.difference_configuration(self.model, y[:19], q1, 1.0),
                                  qd1 - y[19:37]])
        lam = y[37:].reshape(4, 3) / self.weight
        fn, ft = lam[:, 2], jnp.sqrt(lam[:, 0] ** 2 + lam[:, 1] ** 2 + 1e-12)
        s = u / TAU_MAX
        on = active.astype(u.dtype)
        return jnp.concatenate([
            np.sqrt(W_DEFECT) * defect,
            np.sqrt(self.dt) * s,
            np.sqrt(W_LIMIT) * jax.nn.relu(jnp.abs(s) - (1.0 - MARGIN_TAU)),
            np.sqrt(W_FORCE) * on * jax.nn.relu(F_MIN / self.weight - fn),
            np.sqrt(W_FORCE) * on * jax.nn.relu(ft - MU_PLAN * fn)])

    def state_residuals(self, dx, q, qd, flags):
        """Residuals of a state alone (``flags``: this state's weights: in flight, the
        touchdown (feet at their footholds), the apex, the final one; ``apex``: the target base
        height, m)."""
        q, qd = self.retract(q, qd, dx)
        p = jaxdyn.frame_poses(self.model, q)[1][jnp.asarray(self.feet)]  # (4, 3) m
        pose = jaxdyn.difference_configuration(self.model, self.q_stand, q, 1.0)
        return jnp.concatenate([
            np.sqrt(W_POSTURE * self.dt) * pose,
            np.sqrt(W_SPEED * self.dt) * qd,
            np.sqrt(W_CLEAR) * flags["flight"] * jax.nn.relu(-p[:, 2]),
            np.sqrt(W_TOUCH) * flags["touch"] * (p - self.cs.translation).ravel(),
            np.sqrt(W_APEX) * flags["is_apex"] * (q[2:3] - flags["apex"]),
            np.sqrt(W_FINAL) * flags["final"] * jnp.concatenate([pose, qd])])

    def touchdown(self, q, qd, new):
        """The impact of the feet ``new`` touching down at ``(q, qd)`` (``impulse_dynamics``,
        restitution 0, as the replay's): ``qd+``, the unilateral and friction-cone hinges on
        the impulses (8,) (scaled by ``m g dt``), and their derivatives in the state's tangent
        (18, 36), (8, 36), from ``impulse_dynamics_derivatives``."""
        cs = self.cs.replace(active=new)
        qd_plus, impulse = C.impulse_dynamics(self.model, q, qd, cs)
        dv_dq, dv_dqd, di_dq, di_dqd = C.impulse_dynamics_derivatives(self.model, q, qd, cs)

        def hinges(impulse):
            i = impulse.reshape(4, 3) / (self.weight * self.dt)
            i_t = jnp.sqrt(i[:, 0] ** 2 + i[:, 1] ** 2 + 1e-12)
            return np.sqrt(W_FORCE) * jnp.concatenate([jax.nn.relu(-i[:, 2]),
                                                       jax.nn.relu(i_t - MU_PLAN * i[:, 2])])

        r, dr = value_and_jacfwd(hinges, impulse)
        return (qd_plus, r, jnp.concatenate([dv_dq, dv_dqd], axis=1),
                dr @ jnp.concatenate([di_dq, di_dqd], axis=1))

    def states(self, z):
        """q (T + 1, 19), qd (T + 1, 18): ``x_0 .. x_T``."""
        q = jnp.concatenate([self.q_stand[None], z[:, NU:NU + 19]])
        qd = jnp.concatenate([jnp.zeros((1, 18), z.dtype), z[:, NU + 19:]])
        return q, qd

    def evaluate(self, z, task):
        """Every task at once (``z`` (n, T, 49)): the costs (n,), and the Gauss-Newton normal
        equations as block-tridiagonal blocks (diagonal (n, T, 48, 48), below it (n, T - 1,
        48, 48): block k against block k - 1) and ``J^T r`` (n, T, 48). The intervals of every
        task are one batch (one ``vmap``) for the dynamics."""
        n, T = z.shape[:2]
        q, qd = jax.vmap(self.states)(z)  # (n, T + 1, 19), (n, T + 1, 18)
        u, active = z[..., :NU], task["active"]
        flat = lambda a: a.reshape((n * T,) + a.shape[2:])
        zero = jnp.zeros(NX, z.dtype)
        # the touchdown: interval k_touch starts from the impact's velocities
        i, k = jnp.arange(n), task["k_touch"]
        qd_plus, r_imp, dv, J_imp = jax.vmap(self.touchdown)(q[i, k], qd[i, k],
                                                             active[i, k] & ~active[i, k - 1])
        y, Jy = jax.vmap(self.flow)(flat(q[:, :-1]), flat(qd[:, :-1].at[i, k].set(qd_plus)),
                                    flat(u), flat(active))
        y, Jy = y.reshape(n, T, -1), Jy.reshape((n, T) + Jy.shape[1:])
        # d(q, qd+) / d(q, qd) of the touchdown state, chained into its interval's Jacobian
        chain = jnp.broadcast_to(jnp.eye(NX, dtype=z.dtype), (n, NX, NX)).at[:, 18:].set(dv)
        Jx = Jy[..., :NX].at[i, k].set(jnp.einsum("nyx,nxw->nyw", Jy[i, k, :, :NX], chain))

        def interval(y, u, q1, qd1, active):
            f = lambda y, u, dx: self.interval_residuals(y, u, dx, q1, qd1, active)
            return f(y, u, zero), jax.jacfwd(f, argnums=(0, 1, 2))(y, u, zero)

        r1, (Jr_y, Jr_u, Jr_x) = jax.vmap(interval)(flat(y), flat(u), flat(q[:, 1:]),
                                                    flat(qd[:, 1:]), flat(active))
        flags = {key: flat(task[key]) for key in ("flight", "touch", "is_apex", "final", "apex")}

        def state(q1, qd1, flags):
            f = lambda dx: self.state_residuals(dx, q1, qd1, flags)
            return f(zero), jax.jacfwd(f)(zero)

        r2, Js = jax.vmap(state)(flat(q[:, 1:]), flat(qd[:, 1:]), flags)
        unflat = lambda a: a.reshape((n, T) + a.shape[1:])
        r1, Jr_y, Jr_u, Jr_x, r2, Js = map(unflat, (r1, Jr_y, Jr_u, Jr_x, r2, Js))
        # the impact's residuals belong to the touchdown state x_{k_touch}: block k_touch - 1
        r2 = jnp.concatenate([r2, jnp.zeros((n, T, 8), z.dtype).at[i, k - 1].set(r_imp)], axis=2)
        Js = jnp.concatenate([Js, jnp.zeros((n, T, 8, NX), z.dtype).at[i, k - 1].set(J_imp)],
                             axis=2)
        r = jnp.concatenate([r1, r2], axis=2)  # (n, T, residuals)
        m2 = r2.shape[2]
        E = jnp.concatenate([jnp.einsum("nkry,nkyx->nkrx", Jr_y, Jx),
                             jnp.zeros((n, T, m2, NX), z.dtype)], axis=2)
        A = jnp.concatenate([
            jnp.concatenate([jnp.einsum("nkry,nkyu->nkru", Jr_y, Jy[..., NX:]) + Jr_u, Jr_x],
                            axis=3),
            jnp.concatenate([jnp.zeros((n, T, m2, NU), z.dtype), Js], axis=3)], axis=2)
        diag = jnp.einsum("nkia,nkib->nkab", A, A)
        diag = diag.at[:, :-1, NU:, NU:].add(jnp.einsum("nkia,nkib->nkab", E[:, 1:], E[:, 1:]))
        below = jnp.zeros((n, T - 1, NU + NX, NU + NX), z.dtype)
        below = below.at[..., NU:].set(jnp.einsum("nkia,nkib->nkab", A[:, 1:], E[:, 1:]))
        g = jnp.einsum("nkia,nki->nka", A, r)
        g = g.at[:, :-1, NU:].add(jnp.einsum("nkia,nki->nka", E[:, 1:], r[:, 1:]))
        return jnp.sum(r ** 2, axis=(1, 2)), diag, below, g

    def update(self, z, delta):
        """``z (+) delta``: torques and speeds added, configurations moved on the manifold."""
        q, qd = jax.vmap(self.retract)(z[:, NU:NU + 19], z[:, NU + 19:], delta[:, NU:])
        return jnp.concatenate([z[:, :NU] + delta[:, :NU], q, qd], axis=1)


def block_tridiagonal_solve(diag, below, g):
    """``H x = g`` for a symmetric block-tridiagonal ``H`` (blocks ``diag`` (T, n, n) and
    ``below`` (T - 1, n, n), ``H[k, k-1] = below[k-1]``): block Thomas elimination."""

    def forward(carry, blocks):
        S_prev, y_prev = carry
        B, D, gk = blocks
        L = jnp.linalg.solve(S_prev, B.T).T  # B S_prev^-1
        S = D - L @ B.T
        y = gk - L @ y_prev
        return (S, y), (S, y)

    S0, y0 = diag[0], g[0]
    _, (S, y) = jax.lax.scan(forward, (S0, y0), (below, diag[1:], g[1:]))
    S = jnp.concatenate([S0[None], S])
    y = jnp.concatenate([y0[None], y])

    def backward(x_next, blocks):
        S_k, y_k, B_next = blocks
        x = jnp.linalg.solve(S_k, y_k - B_next.T @ x_next)
        return x, x

    x_last = jnp.linalg.solve(S[-1], y[-1])
    _, xs = jax.lax.scan(backward, x_last, (S[:-1], y[:-1], below), reverse=True)
    return jnp.concatenate([xs, x_last[None]])


def levenberg_marquardt_step(problem, state, task):
    """One damped Gauss-Newton step of every task (one damping each). ``state`` = (z,
    damping, cost, normal equations at z); the trial point's cost and normal equations come
    from one evaluation, kept where the cost falls (so a step needs one pass of the
    derivatives, and one compiled function serves the start: a state with infinite cost and
    ``g = 0`` takes the step 0)."""
    z, lam, cost, diag, below, g = state
    scale = jnp.diagonal(diag, axis1=2, axis2=3) + 1e-9
    damped = diag + lam[:, None, None, None] * jax.vmap(jax.vmap(jnp.diag))(scale)
    delta = jax.vmap(block_tridiagonal_solve)(damped, below, -g)
    trial = jax.vmap(problem.update)(z, delta)
    new = (trial,) + problem.evaluate(trial, task)
    better = jnp.isfinite(new[1]) & (new[1] < cost)
    keep = lambda a, b: jnp.where(better.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)
    z, cost, diag, below, g = jax.tree_util.tree_map(keep, new, (z, cost, diag, below, g))
    lam = jnp.where(better, jnp.maximum(lam / 5.0, 1e-12), lam * 4.0)
    return z, lam, cost, diag, below, g


def tasks(problem, heights, active, k_off, k_touch, k_apex, u_static):
    """The per-task arrays (schedules, residual weights per state ``x_{k+1}``) and the initial
    guess: standing still, the static torques, a ballistic base in flight."""
    n, T, dt = len(heights), problem.T, problem.dt
    j = np.arange(1, T + 1)[None]  # the state index of each block
    z_stand = float(problem.q_stand[2])
    task = {"active": jnp.asarray(active),
            "flight": jnp.asarray((j > k_off[:, None]) & (j < k_touch[:, None]), float),
            "touch": jnp.asarray(j == k_touch[:, None], float),
            "k_touch": jnp.asarray(k_touch),
            "is_apex": jnp.asarray(j == k_apex[:, None], float),
            "final": jnp.asarray(np.broadcast_to(j == T, (n, T)), float),
            "apex": jnp.asarray(np.repeat(z_stand + np.asarray(heights)[:, None], T, 1))}
    t = dt * (j - k_off[:, None])  # time since takeoff, s
    t_f = dt * (k_touch - k_off)[:, None]
    flying = (t > 0) & (t < t_f)
    z = np.where(flying, z_stand + 0.5 * G * t * (t_f - t), z_stand)
    vz = np.where(flying, G * (0.5 * t_f - t), 0.0)
    blocks = np.zeros((n, T, NZ))
    blocks[:, :, :NU] = np.asarray(u_static)
    blocks[:, :, NU:NU + 19] = np.asarray(problem.q_stand)
    blocks[:, :, NU + 2] = z
    blocks[:, :, NU + 19 + 5] = vz  # the base's linear z velocity (body axes = world: level)
    return task, jnp.asarray(blocks, problem.model.dtype)


def compiled_solver(problem, z, task):
    """The LM step of every task at once, compiled for this batch: (step, seconds)."""
    t0 = time.perf_counter()
    step = jax.jit(lambda s, t: levenberg_marquardt_step(problem, s, t))
    step = step.lower(start_state(problem, z), task).compile()
    return step, time.perf_counter() - t0


def start_state(problem, z):
    """The state that makes the first LM step evaluate ``z`` itself (step 0, cost inf)."""
    n, T, n_b = z.shape[0], problem.T, NU + NX
    eye = jnp.broadcast_to(jnp.eye(n_b, dtype=z.dtype), (n, T, n_b, n_b))
    return (z, jnp.full(n, 1e-5, z.dtype), jnp.full(n, jnp.inf, z.dtype), eye,
            jnp.zeros((n, T - 1, n_b, n_b), z.dtype), jnp.zeros((n, T, n_b), z.dtype))


def upsample(problem, z, k_touch):
    """(n, T, 49) -> (n, 2 T, 49): torques repeated, states at the midpoints interpolated on
    the manifold; in the touchdown interval ``k_touch`` (n,) the midpoint takes the speeds at
    its end (the impact is at its start)."""
    q, qd = jax.vmap(problem.states)(z)
    half = jax.vmap(jax.vmap(lambda a, b: jaxdyn.integrate_configuration(
        problem.model, a, jaxdyn.difference_configuration(problem.model, a, b, 1.0), 0.5)))
    i = jnp.arange(z.shape[0])
    speed = (0.5 * (qd[:, :-1] + qd[:, 1:])).at[i, k_touch].set(qd[i, k_touch + 1])
    mid = jnp.concatenate([half(q[:, :-1], q[:, 1:]), speed], axis=2)
    x = jnp.concatenate([q[:, 1:], qd[:, 1:]], axis=2)
    xs = jnp.stack([mid, x], axis=2).reshape(z.shape[0], -1, 37)
    return jnp.concatenate([jnp.repeat(z[:, :, :NU], 2, axis=1), xs], axis=2)


def solve(problem, step, z, task, iterations, label="", progress=None, offset=0, work=None):
    """Every task at once: ``iterations`` LM steps from ``z`` (the first evaluates ``z``);
    returns (z, cost history (iterations, n)). ``progress`` prints lines on the way (as
    ``examples/trajopt.py``)."""
    state, history = start_state(problem, z), []
    for i in range(iterations):
        state = step(state, task)
        history.append(np.asarray(state[2]))
        if progress is not None:
            progress.update(offset + i + 1, f"{label}level {i + 1}/{iterations}, median cost "
                            f"{np.median(history[-1]):.3g}", None if work is None else work(i + 1))
    return state[0], np.stack(history)


def verify(problem, z, task, heights, k_off, k_touch):
    """Replay each task's torques from rest through ``jaxdyn.rollout`` with the contact
    schedule (an impact, ``impulse_dynamics``, where the feet touch down), and measure the
    replay: per-task arrays. The forces are ``constrained_forward_dynamics``'s at each step's
    start (after the impact), as the rollout applies them."""
    model, cs, dt, T = problem.model, problem.cs, problem.dt, problem.T
    q0, zero = problem.q_stand, jnp.zeros(model.nv, model.dtype)
    feet = jnp.asarray(problem.feet)
    active = task["active"]
    n = active.shape[0]
    taus = jnp.concatenate([jnp.zeros((n, T, 6), z.dtype), z[..., :NU]], axis=2)

    @jax.jit
    def replay(taus, active, k):
        q, qd = jax.vmap(lambda taus, schedule: jaxdyn.rollout(
            model, q0, zero, taus, dt, "semi_implicit_euler_explicit_damping", contacts=cs,
            schedule=schedule))(taus, active)
        i = jnp.arange(n)
        qd_plus, impulse = jax.vmap(lambda q, qd, new: C.impulse_dynamics(
            model, q, qd, cs.replace(active=new)))(q[i, k], qd[i, k],
                                                   active[i, k] & ~active[i, k - 1])
        start = qd[:, :-1].at[i, k].set(qd_plus)  # the velocities each step starts from
        _, lam = jax.vmap(lambda q, qd, tau, a: C.constrained_forward_dynamics(
            model, q, qd, tau, cs.replace(active=a)))(
            q[:, :-1].reshape(n * T, -1), start.reshape(n * T, -1), taus.reshape(n * T, -1),
            active.reshape(n * T, -1))
        p = jax.vmap(lambda q: jaxdyn.frame_poses(model, q)[1][feet])(q.reshape(-1, model.nq))
        return q, qd, lam.reshape(n, T, 4, 3), impulse.reshape(n, 4, 3), p.reshape(n, T + 1, 4, 3)

    q, qd, f, impulse, p = jax.device_get(replay(taus, active, jnp.asarray(k_touch)))
    active, u = np.asarray(active), np.asarray(z[..., :NU])
    fn, ft = f[..., 2], np.linalg.norm(f[..., :2], axis=-1)
    i_n, i_t = impulse[..., 2], np.linalg.norm(impulse[..., :2], axis=-1)
    k = np.arange(T + 1)
    # x_k is held where interval k or k - 1 holds the feet (its start or its end)
    held = (np.concatenate([active[:, :1], active], 1)
            | np.concatenate([active, active[:, -1:]], 1))
    drift = np.linalg.norm(p - np.asarray(cs.translation), axis=-1)
    flying = (k > np.asarray(k_off)[:, None]) & (k < np.asarray(k_touch)[:, None])
    planned = np.concatenate([np.asarray(z[..., NU:]), np.concatenate([q[:, 1:], qd[:, 1:]], 2)])
    z_stand = float(problem.q_stand[2])
    return {
        "q": q, "qd": qd, "taus": u, "fn": fn, "ft": ft, "active": active, "foot_z": p[..., 2],
        "apex_error": q[:, :, 2].max(1) - z_stand - np.asarray(heights),
        "final_height_error": q[:, -1, 2] - z_stand,
        "final_speed": np.abs(qd[:, -1]).max(1),
        "final_pose_error": np.abs(q[:, -1] - np.asarray(q0)).max(1),
        "fn_min": np.where(active, fn, np.inf).min((1, 2)),
        # the residuals of the unilateral and cone constraints (N): 0 where they hold
        "unilateral_residual": np.where(active, np.maximum(0.0, -fn), 0.0).max((1, 2)),
        "cone_residual": np.where(active, np.maximum(0.0, ft - MU * fn), 0.0).max((1, 2)),
        "cone_ratio": np.where(active, ft / np.maximum(fn, 1e-12), 0.0).max((1, 2)),
        "impulse_cone_ratio": (i_t / np.maximum(i_n, 1e-12)).max(1),
        "impulse_normal_min": i_n.min(1), "impulse_max": np.linalg.norm(impulse, axis=-1).max(1),
        "torque_ratio": np.abs(u).max((1, 2)) / TAU_MAX,
        "held_drift": np.where(held, drift, 0.0).max((1, 2)),
        "clearance": np.where(flying[..., None], p[..., 2], np.inf).min((1, 2)),
        # the replay against the plan: the plan's (q_k, qd_k), k >= 1, are z's states
        "tracking": np.abs(planned[:n] - planned[n:]).max((1, 2)),
        "effort": ((u / TAU_MAX) ** 2).sum((1, 2)) * dt,
    }


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="2 jumps, longer intervals")
    p.add_argument("--tasks", type=int, default=None, help="jumps, heights spread over "
                   "4-11 cm")
    p.add_argument("--iterations", type=int, default=None, help="LM iterations per level")
    p.add_argument("--dt", type=float, default=None, help="interval (s)")
    p.add_argument("--coarse", dest="coarse", action="store_true", default=None,
                   help="start coarse (intervals of 2 dt), then refine (default: full mode)")
    p.add_argument("--no-coarse", dest="coarse", action="store_false")
    p.add_argument("--out", default=None,
                   help="folder of the PNGs (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--no-plot", dest="plot", action="store_false")
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    if args.coarse is None:
        args.coarse = not args.quick
    return args


def main(argv=None):
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    n = args.tasks or (2 if args.quick else 8)
    iterations = args.iterations or (20 if args.quick else 50)
    dt = args.dt or (0.025 if args.quick else 0.01)
    heights = np.linspace(0.04, 0.11, n) if n > 1 else np.array([0.08])  # m
    push, land = (0.25, 0.4) if args.quick else (0.3, 0.4)  # s

    model = jaxdyn.load_urdf(jaxdyn.robots.example_robot_data_path(URDF), floating_base=True)
    q_stand = standing_pose(model)
    cs = feet_contacts(model, q_stand, dt)
    u_static = static_torques(model, q_stand, cs)
    active, k_off, k_touch, k_apex, steps = schedules(heights, dt, push, land)
    problem = Problem(model, steps, dt, q_stand, cs)
    task, z = tasks(problem, heights, active, k_off, k_touch, k_apex, u_static)

    coarse = None
    if args.coarse:  # every phase boundary is an even interval: the coarse schedule is exact
        coarse = Problem(model, steps // 2, 2 * dt, q_stand, feet_contacts(model, q_stand,
                                                                          2 * dt))
        c_task, c_z = tasks(coarse, heights, active[:, ::2], k_off // 2, k_touch // 2,
                            k_apex // 2, u_static)
    print(f"{n} jumps on Solo12, {steps} intervals of {dt} s; compiling the LM step"
          f"{' of both levels' if coarse else ''} ...", flush=True)
    t_compile = 0.0
    if coarse is not None:
        coarse_step, t = compiled_solver(coarse, c_z, c_task)
        t_compile += t
    step, t = compiled_solver(problem, z, task)
    t_compile += t
    print(f"compiled in {t_compile:.1f} s", flush=True)
    t0 = time.perf_counter()
    levels = ([coarse] if coarse is not None else []) + [problem]
    total_work = iterations * sum(level.T for level in levels)
    progress = Progress(iterations * len(levels), "LM iteration")
    history = []
    if coarse is not None:
        c_z, h = solve(coarse, coarse_step, c_z, c_task, iterations, "coarse ", progress,
                       work=lambda i: i * coarse.T / total_work)
        history.append(h)
        z = upsample(coarse, c_z, k_touch // 2)
    done = iterations * coarse.T if coarse is not None else 0
    z, h = solve(problem, step, z, task, iterations, "fine " if coarse else "", progress,
                 offset=iterations * (len(levels) - 1),
                 work=lambda i: (done + i * problem.T) / total_work)
    history.append(h)
    jax.block_until_ready(z)
    t_solve = time.perf_counter() - t0
    history = np.concatenate(history)
    t0 = time.perf_counter()
    v = verify(problem, z, task, heights, k_off, k_touch)
    t_verify = time.perf_counter() - t0

    solved = ((np.abs(v["apex_error"]) < APEX_TOL) & (np.abs(v["final_height_error"]) < REST_TOL)
              & (v["final_speed"] < SPEED_TOL) & (v["fn_min"] >= 0.0) & (v["cone_ratio"] <= MU)
              & (v["impulse_normal_min"] >= 0.0) & (v["impulse_cone_ratio"] <= MU)
              & (v["torque_ratio"] <= 1.0) & (v["held_drift"] < HELD_TOL)
              & (v["clearance"] >= 0.0))
    results = {
        "tasks": n, "steps": steps, "dt": dt, "iterations": iterations,
        "heights": heights.tolist(), "solved": int(solved.sum()),
        "solved_mask": solved.tolist(),
        "cost_initial_median": float(np.median(history[0])),
        "cost_final_median": float(np.median(history[-1])),
        "apex_error_max_mm": 1e3 * float(np.max(np.abs(v["apex_error"]))),
        "final_height_error_max_mm": 1e3 * float(np.max(np.abs(v["final_height_error"]))),
        "final_speed_max": float(np.max(v["final_speed"])),
        "final_pose_error_max": float(np.max(v["final_pose_error"])),
        "fn_min": float(np.min(v["fn_min"])), "cone_ratio_max": float(np.max(v["cone_ratio"])),
        "unilateral_residual_max": float(np.max(v["unilateral_residual"])),
        "cone_residual_max": float(np.max(v["cone_residual"])),
        "mu": MU, "torque_ratio_max": float(np.max(v["torque_ratio"])),
        "held_drift_max_mm": 1e3 * float(np.max(v["held_drift"])),
        "clearance_min_mm": 1e3 * float(np.min(v["clearance"])),
        "impulse_max": float(np.max(v["impulse_max"])),
        "impulse_normal_min": float(np.min(v["impulse_normal_min"])),
        "impulse_cone_ratio_max": float(np.max(v["impulse_cone_ratio"])),
        "rollout_tracking_max": float(np.max(v["tracking"])),
        "effort_median": float(np.median(v["effort"])),
        "seconds_compile": t_compile, "seconds_solve": t_solve, "seconds_verify": t_verify,
        "device": jax.devices()[0].device_kind,
    }
    print(f"{n} vertical jumps of Solo12 ({', '.join(f'{100 * x:.1f}' for x in heights)} cm), "
          f"{steps} intervals of {dt} s, {iterations} LM iterations per level, float64, "
          f"{results['device']}")
    print(f"solved {results['solved']} / {n} (replayed through jaxdyn.rollout with the contact "
          f"schedule: apex within {1e3 * APEX_TOL:g} mm, at rest in the standing pose, forces "
          f"and impulses in the cone mu = {MU} and unilateral, |tau| <= {TAU_MAX} N m, feet "
          f"held within {1e3 * HELD_TOL:g} mm)")
    print(f"cost (median over tasks) {results['cost_initial_median']:.3g} -> "
          f"{results['cost_final_median']:.4g}; effort {results['effort_median']:.4g} s")
    print(f"replay: apex error max {results['apex_error_max_mm']:.3g} mm, final height error "
          f"max {results['final_height_error_max_mm']:.3g} mm, final speed max "
          f"{results['final_speed_max']:.2g}; min normal force {results['fn_min']:.3g} N, max "
          f"|f_t| / f_n {results['cone_ratio_max']:.3f}; max |tau| / tau_max "
          f"{results['torque_ratio_max']:.3f}; feet held within "
          f"{results['held_drift_max_mm']:.3g} mm, flight clearance min "
          f"{results['clearance_min_mm']:.3g} mm; touchdown impulse max "
          f"{results['impulse_max']:.2g} N s per foot (|i_t| / i_n max "
          f"{results['impulse_cone_ratio_max']:.3f}); rollout reproduces the plan to "
          f"{results['rollout_tracking_max']:.1e}")
    print(f"time: {t_solve:.1f} s for all tasks (compilation {t_compile:.1f} s apart; replay "
          f"and checks {t_verify:.1f} s)")
    switch = len(history) - iterations if coarse is not None else None
    paths = (plot(history, v, problem, heights, args.out, dpi=100 if args.quick else 110,
                  switch=switch) if args.plot else [])
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(history, v, problem, heights, outdir, dpi, switch=None):
    """The base height of every task over time, the cost over the LM iterations, and the
    contact normal forces and friction-cone ratio of every task (the replay)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    t = problem.dt * np.arange(problem.T + 1)
    colors = plt.cm.viridis(np.linspace(0.0, 0.9, len(heights)))
    z_stand = float(problem.q_stand[2])
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.6))
    ax = axes[0]
    for i, h in enumerate(heights):
        ax.plot(t, 100 * (v["q"][i, :, 2] - z_stand), color=colors[i], lw=1.2,
                label=f"h = {100 * h:.1f} cm")
        ax.axhline(100 * h, color=colors[i], ls=":", lw=0.8)
        ax.plot(t, 100 * v["foot_z"][i, :, 0], color=colors[i], lw=0.8, ls="--")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("height above standing (cm)")
    ax.set_title("base height (solid), FL foot height (dashed), targets (dotted)", fontsize=9)
    ax.legend(fontsize=7, ncol=2, loc="upper left")
    ax = axes[1]
    ts = problem.dt * np.arange(problem.T)
    for i in range(len(heights)):
        fn = np.where(v["active"][i], v["fn"][i], np.nan)
        ax.plot(ts, fn.sum(axis=1) / problem.weight, color=colors[i], lw=1.2)
    ax.axhline(1.0, color="k", ls=":", lw=0.8, label="body weight")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("sum of normal forces / m g")
    ax.set_title("contact normal forces, 4 feet (none in flight)", fontsize=9)
    ax.legend(fontsize=8)
    ax = axes[2]
    for i in range(len(heights)):
        ratio = np.where(v["active"][i], v["ft"][i] / np.maximum(v["fn"][i], 1e-12), np.nan)
        ax.plot(ts, ratio.max(axis=1), color=colors[i], lw=1.2)
    ax.axhline(MU, color="k", ls=":", lw=0.8, label=f"friction cone, mu = {MU}")
    ax.set_ylim(0.0, 1.1 * MU)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("max over feet of |f_t| / f_n")
    ax.set_title("friction-cone ratio (the replay)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = os.path.join(outdir, "legged_solo12.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4))
    it = np.arange(history.shape[0])
    for i in range(history.shape[1]):
        ax.semilogy(it, history[:, i], color=colors[i], lw=1)
    if switch is not None:
        ax.axvline(switch - 0.5, color="0.4", ls="--", lw=1, label="coarse -> fine level")
        ax.legend(fontsize=8)
    ax.set_xlabel("LM iteration")
    ax.set_ylabel("cost (dimensionless)")
    ax.set_title(f"cost of {history.shape[1]} jumps", fontsize=10)
    fig.tight_layout()
    path_cost = os.path.join(outdir, "legged_cost.png")
    fig.savefig(path_cost, dpi=dpi)
    plt.close(fig)
    return [path, path_cost]


if __name__ == "__main__":
    main()
