"""Batched trajectory optimisation on the Panda: many point-to-point reaching tasks at once,
in continuous time.

    python examples/trajopt.py           # 512 tasks (~5 min, 2 CPU cores), PNG in examples/figures/
    python examples/trajopt.py --quick   # what make test runs (8 tasks); PNG in out/examples/
                                         # (ignored by git)
    python examples/trajopt.py --quick --out /tmp/to    # --out chooses the folder in either mode

Each task: from rest at a start configuration, bring the hand's tool centre point (the
Franka Hand's ``panda_hand_tcp``) to a goal position in ``T`` intervals of ``dt`` and stop
there, with minimum effort ``sum_k |tau_k / tau_max|^2 dt``, within the torque, joint and
joint-speed limits of Franka's datasheet (87 / 12 N m; 2.175 / 2.61 rad/s).

Multiple shooting: the decision variables are, per interval ``k``, the torque ``tau_k`` (held
over the interval) and the state ``x_{k+1} = (q_{k+1}, qd_{k+1})`` at its end. The defects
``x_{k+1} - Phi(x_k, tau_k)``, with ``Phi`` RK4 (``--substeps`` steps per interval) through
``jaxdyn.forward_dynamics``, are residuals with a large weight; the goal, the final rest and
the limits are quadratic penalties (hinges for the limits). So the problem is a nonlinear
least-squares problem, solved by Levenberg-Marquardt (damped Gauss-Newton) with one damping
per task. A defect couples only ``(tau_k, x_{k+1})`` with ``x_k``: the normal equations are
block tridiagonal (blocks of 21), solved by a block Thomas recursion (a ``lax.scan``). The
Jacobians of ``Phi`` are forward mode through RK4 with the derivatives of forward dynamics
from ``jaxdyn.forward_dynamics_derivatives`` (a ``custom_jvp``). Every task's iteration is
one ``jax.vmap``-ed function, started coarse to fine.

A task counts as solved when its torques, replayed (zero-order hold) through
``jaxdyn.rollout`` with RK4 at ``dt / 10`` from the start, bring the hand within 1 mm of the
goal at a joint speed below 0.01 rad/s, with every torque, joint and speed within its limits.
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

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
if HERE not in sys.path:  # _progress.py, also when the tests load this file by its path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402

TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # N m, Franka datasheet
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])  # rad/s, datasheet
Q_HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
TCP = "panda_hand_tcp"
# penalty weights: defects, goal (per m^2), final joint speed (per (rad/s)^2), limit hinges
W_DEFECT, W_GOAL, W_REST, W_LIMIT = 1e8, 1e7, 1e5, 1e4
# the hinges start this far inside the limits, so that the penalised optimum respects them
MARGIN_Q, MARGIN_QD, MARGIN_TAU = 1e-3, 1e-2, 1e-2  # rad; rad/s; fraction of tau_max
REPLAY = 10  # RK4 steps per interval in the replay that decides "solved"
NX, NU = 14, 7  # state (q, qd) and torque sizes; a block of unknowns is (tau_k, x_{k+1})


def tasks(key, model, n):
    """(q_start (n, 7), goal (n, 3)): starts around the home pose, goals the hand positions of
    other random configurations (so they are reachable)."""
    k1, k2 = jax.random.split(key)
    lo, hi = np.asarray(model.q_lower) + 0.1, np.asarray(model.q_upper) - 0.1
    q_start = jnp.clip(Q_HOME + jax.random.uniform(k1, (n, 7), minval=-0.3, maxval=0.3), lo, hi)
    q_goal = jnp.clip(Q_HOME + jax.random.uniform(k2, (n, 7), minval=-0.7, maxval=0.7), lo, hi)
    goal = jax.vmap(lambda q: tcp_position(model, q))(q_goal)
    return q_start, goal


def tcp_position(model, q):
    X = jaxdyn.frame_poses(model, q)
    return X[1][model.frame_names.index(TCP)]


def forward_dynamics_with_analytic_jvp(model):
    """``forward_dynamics(model, q, qd, tau)`` whose forward-mode derivative comes from
    ``forward_dynamics_derivatives`` (once per state, whatever the number of tangents)."""

    @jax.custom_jvp
    def fd(q, qd, tau):
        return jaxdyn.forward_dynamics(model, q, qd, tau)

    @fd.defjvp
    def fd_jvp(primals, tangents):
        q, qd, tau = primals
        dq, dqd, Minv = jaxdyn.forward_dynamics_derivatives(model, q, qd, tau)
        tq, tqd, ttau = tangents  # the Panda's joints are revolute: q's tangent space is q's
        return fd(q, qd, tau), dq @ tq + dqd @ tqd + Minv @ ttau

    return fd


class Problem:
    """One reaching task: unknowns ``z`` (T, 21) = per interval ``(tau_k, q_{k+1}, qd_{k+1})``
    from the fixed ``x_0 = (q_start, 0)``."""

    def __init__(self, model, steps, dt, substeps):
        self.model, self.T, self.dt, self.substeps = model, steps, dt, substeps
        self.tau_max = jnp.asarray(TAU_MAX, model.dtype)
        self.qd_max = jnp.asarray(QD_MAX, model.dtype) - MARGIN_QD
        self.lower, self.upper = model.q_lower + MARGIN_Q, model.q_upper - MARGIN_Q
        self.fd = forward_dynamics_with_analytic_jvp(model)

    def flow(self, x, tau):
        """``Phi``: the state after one interval under ``tau``, RK4 with ``substeps`` steps
        (for revolute joints the same arithmetic as ``jaxdyn.rollout(..., method="rk4")``).
        Stages and steps are scans, so forward dynamics is compiled once."""
        h = self.dt / self.substeps
        c = jnp.asarray([0.0, 0.5, 0.5, 1.0], x.dtype)
        b = jnp.asarray([1.0, 2.0, 2.0, 1.0], x.dtype) / 6.0

        def rk4_step(x, _):
            def stage(carry, cb):
                k_prev, acc = carry
                xi = x + cb[0] * h * k_prev
                k = jnp.concatenate([xi[7:], self.fd(xi[:7], xi[7:], tau)])
                return (k, acc + cb[1] * k), None

            (_, acc), _ = jax.lax.scan(stage, (jnp.zeros_like(x), jnp.zeros_like(x)),
                                       jnp.stack([c, b], axis=1))
            return x + h * acc, None

        x, _ = jax.lax.scan(rk4_step, x, None, length=self.substeps)
        return x

    def states(self, z, q_start):
        """(T + 1, 14): ``x_0 .. x_T``."""
        x0 = jnp.concatenate([q_start, jnp.zeros_like(q_start)])
        return jnp.concatenate([x0[None], z[:, NU:]])

    def defects(self, z, q_start):
        x = self.states(z, q_start)
        return x[1:] - jax.vmap(self.flow)(x[:-1], z[:, :NU])

    def local_residuals(self, v):
        """Residuals of one block ``v = (tau_k, q_{k+1}, qd_{k+1})`` alone (effort, torque,
        joint and speed limits) and their derivatives (each depends on one unknown)."""
        tau, q, qd = v[:NU], v[NU:NU + 7], v[NU + 7:]
        s = tau / self.tau_max
        r = jnp.concatenate([
            np.sqrt(self.dt) * s,
            np.sqrt(W_LIMIT) * jax.nn.relu(jnp.abs(s) - (1.0 - MARGIN_TAU)),
            np.sqrt(W_LIMIT) * jax.nn.relu(q - self.upper),
            np.sqrt(W_LIMIT) * jax.nn.relu(self.lower - q),
            np.sqrt(W_LIMIT) * jax.nn.relu(jnp.abs(qd) - self.qd_max)])
        return r

    def terminal(self, x_T, goal):
        """Goal and final-rest residuals (10,)."""
        return jnp.concatenate([np.sqrt(W_GOAL) * (tcp_position(self.model, x_T[:7]) - goal),
                                np.sqrt(W_REST) * x_T[7:]])

    def cost(self, z, q_start, goal):
        d = self.defects(z, q_start)
        r = jax.vmap(self.local_residuals)(z)
        return (W_DEFECT * jnp.sum(d ** 2) + jnp.sum(r ** 2)
                + jnp.sum(self.terminal(z[-1, NU:], goal) ** 2))

    def normal_equations(self, z, q_start):
        """Gauss-Newton ``J^T J`` as block-tridiagonal blocks (diagonal (T, 21, 21), below
        the diagonal (T - 1, 21, 21): block ``k`` against block ``k - 1``) and ``J^T r``
        (T, 21), without the terminal residual."""
        x = self.states(z, q_start)
        Phi, (dPhi_dx, dPhi_du) = jax.vmap(lambda x, u: (self.flow(x, u), jax.jacfwd(
            self.flow, argnums=(0, 1))(x, u)))(x[:-1], z[:, :NU])
        d = x[1:] - Phi  # (T, 14)
        eye = jnp.eye(NX, dtype=z.dtype)
        A = jnp.concatenate([-dPhi_du, jnp.broadcast_to(eye, (self.T, NX, NX))], axis=2)
        E = -dPhi_dx  # d defect_k / d x_k, x_k the last 14 unknowns of block k - 1
        w = W_DEFECT
        diag = w * jnp.einsum("kia,kib->kab", A, A)
        diag = diag.at[:-1, NU:, NU:].add(w * jnp.einsum("kia,kib->kab", E[1:], E[1:]))
        below = jnp.zeros((self.T - 1, NU + NX, NU + NX), z.dtype)
        below = below.at[:, :, NU:].set(w * jnp.einsum("kia,kib->kab", A[1:], E[1:]))
        g = w * jnp.einsum("kia,ki->ka", A, d)
        g = g.at[:-1, NU:].add(w * jnp.einsum("kia,ki->ka", E[1:], d[1:]))
        r, Jr = jax.vmap(lambda v: (self.local_residuals(v),
                                    jax.jacfwd(self.local_residuals)(v)))(z)
        diag = diag + jnp.einsum("kia,kib->kab", Jr, Jr)
        g = g + jnp.einsum("kia,ki->ka", Jr, r)
        return diag, below, g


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


def levenberg_marquardt_step(problem, z, lam, q_start, goal):
    """One damped Gauss-Newton step of one task; returns (z, lam, cost)."""
    cost = problem.cost(z, q_start, goal)
    diag, below, g = problem.normal_equations(z, q_start)
    r_T = problem.terminal(z[-1, NU:], goal)
    J_T = jax.jacfwd(problem.terminal)(z[-1, NU:], goal)
    diag = diag.at[-1, NU:, NU:].add(J_T.T @ J_T)
    g = g.at[-1, NU:].add(J_T.T @ r_T)
    scale = jnp.diagonal(diag, axis1=1, axis2=2) + 1e-9
    damped = diag + lam * jax.vmap(jnp.diag)(scale)
    delta = block_tridiagonal_solve(damped, below, -g)
    trial = problem.cost(z + delta, q_start, goal)
    better = trial < cost
    z = jnp.where(better, z + delta, z)
    lam = jnp.where(better, jnp.maximum(lam / 5.0, 1e-12), lam * 4.0)
    return z, lam, jnp.minimum(trial, cost)


def initial_guess(problem, q_start):
    """Hold still at the start (gravity torques): (n, T, 21) unknowns, LM damping (n,)."""
    g = jax.vmap(lambda q: jaxdyn.gravity_forces(problem.model, q))(q_start)
    block = jnp.concatenate([g, q_start, jnp.zeros_like(q_start)], axis=1)
    z = jnp.repeat(block[:, None], problem.T, axis=1)
    return z, jnp.full(q_start.shape[0], 1e-6, z.dtype)


def compiled_solver(problem, q_start, goal):
    """The vmapped LM step and cost, compiled for this batch: (step, cost, seconds)."""
    t0 = time.perf_counter()
    z, lam = initial_guess(problem, q_start)
    step = jax.jit(jax.vmap(lambda z, lam, q, g: levenberg_marquardt_step(problem, z, lam, q,
                                                                          g)))
    step = step.lower(z, lam, q_start, goal).compile()
    cost = jax.jit(jax.vmap(problem.cost)).lower(z, q_start, goal).compile()
    return step, cost, time.perf_counter() - t0


def upsample(z, q_start):
    """(n, T, 21) -> (n, 2 T, 21): torques repeated, states interpolated at the midpoints."""
    x0 = jnp.concatenate([q_start, jnp.zeros_like(q_start)], axis=1)
    x = jnp.concatenate([x0[:, None], z[:, :, NU:]], axis=1)
    mid = 0.5 * (x[:, :-1] + x[:, 1:])
    xs = jnp.stack([mid, x[:, 1:]], axis=2).reshape(z.shape[0], -1, NX)
    taus = jnp.repeat(z[:, :, :NU], 2, axis=1)
    return jnp.concatenate([taus, xs], axis=2)


def solve(problem, step, cost, q_start, goal, iterations, z=None, label="", progress=None,
          offset=0, work=None):
    """Every task at once, ``iterations`` LM steps from ``z`` (default: ``initial_guess``);
    returns (z, cost history (iters + 1, n)). ``progress`` (a ``Progress`` over every level,
    this level its iterations ``offset + 1 .. offset + iterations``; ``work(i)`` the fraction of
    the whole solve done after this level's ``i``-th iteration) prints lines on the way."""
    z0, lam = initial_guess(problem, q_start)
    z = z0 if z is None else z
    history = [np.asarray(cost(z, q_start, goal))]
    for i in range(iterations):
        z, lam, c = step(z, lam, q_start, goal)
        history.append(np.asarray(c))
        if progress is not None:
            progress.update(offset + i + 1, f"{label}level {i + 1}/{iterations}, median cost "
                            f"{np.median(history[-1]):.3g}", None if work is None else work(i + 1))
    return z, np.stack(history)


def verify(model, problem, z, q_start, goal):
    """Replay each task's torques from the start through ``jaxdyn.rollout``: RK4 at
    ``dt / REPLAY`` (what decides "solved") and RK4 at ``dt / substeps`` (the transcription's
    own integrator: how well the defects closed). Returns per-task arrays."""
    dt = problem.dt
    zero = jnp.zeros(7, model.dtype)

    def one(z, q0, goal):
        taus = z[:, :NU]
        q, qd = jaxdyn.rollout(model, q0, zero, jnp.repeat(taus, REPLAY, axis=0), dt / REPLAY,
                               method="rk4")
        qs, _ = jaxdyn.rollout(model, q0, zero, jnp.repeat(taus, problem.substeps, axis=0),
                               dt / problem.substeps, method="rk4")
        planned = jnp.concatenate([q0[None], z[:, NU:NU + 7]])
        return {"taus": taus, "q": q[::REPLAY], "qd": qd[::REPLAY],
                "goal_error": jnp.linalg.norm(tcp_position(model, q[-1]) - goal),
                "planned_goal_error": jnp.linalg.norm(tcp_position(model, planned[-1]) - goal),
                "final_speed": jnp.max(jnp.abs(qd[-1])),
                "tracking": jnp.max(jnp.abs(qs[::problem.substeps] - planned)),
                "torque_ratio": jnp.max(jnp.abs(taus) / problem.tau_max),
                "speed_ratio": jnp.max(jnp.abs(qd) / jnp.asarray(QD_MAX)),
                "limit_violation": jnp.maximum(jnp.max(q - model.q_upper),
                                               jnp.max(model.q_lower - q)),
                "effort": jnp.sum((taus / problem.tau_max) ** 2) * dt}

    return jax.device_get(jax.jit(jax.vmap(one))(z, q_start, goal))


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="8 tasks, a shorter horizon")
    p.add_argument("--tasks", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--dt", type=float, default=None)
    p.add_argument("--substeps", type=int, default=2, help="RK4 steps per interval")
    p.add_argument("--no-coarse", dest="coarse", action="store_false",
                   help="no coarse-to-fine start (half the steps, then interpolated)")
    p.add_argument("--out", default=None,
                   help="folder of the PNG (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--no-plot", dest="plot", action="store_false")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    return args


def main(argv=None):
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    n = args.tasks or (8 if args.quick else 512)
    iterations = args.iterations or 40  # per level (coarse, then fine)
    steps = args.steps or (20 if args.quick else 40)  # 1 s either way
    dt = args.dt or (0.05 if args.quick else 0.025)

    model = jaxdyn.robots.panda(np.float64, with_hand=True)
    problem = Problem(model, steps, dt, args.substeps)
    q_start, goal = tasks(jax.random.PRNGKey(args.seed), model, n)

    # coarse to fine: solve with half the steps of twice the length, interpolate, refine
    coarse = Problem(model, steps // 2, 2 * dt, args.substeps) if args.coarse else None
    t_compile = 0.0
    print(f"{n} tasks; compiling the LM step{' of both levels' if coarse else ''} ...",
          flush=True)
    if coarse is not None:
        coarse_step, coarse_cost, t = compiled_solver(coarse, q_start, goal)
        t_compile += t
    step, cost, t = compiled_solver(problem, q_start, goal)
    t_compile += t
    print(f"{n} tasks; compiled in {t_compile:.1f} s", flush=True)
    t0 = time.perf_counter()
    z = None
    # one progress line over both levels; an iteration's work is about its number of intervals
    levels = ([coarse] if coarse is not None else []) + [problem]
    total_work = iterations * sum(level.T for level in levels)
    progress = Progress(iterations * len(levels), "LM iteration")
    if coarse is not None:
        z, history_coarse = solve(coarse, coarse_step, coarse_cost, q_start, goal, iterations,
                                  label="coarse ", progress=progress,
                                  work=lambda i: i * coarse.T / total_work)
        z = upsample(z, q_start)
    done = iterations * coarse.T if coarse is not None else 0
    z, history = solve(problem, step, cost, q_start, goal, iterations, z, label="fine ",
                       progress=progress, offset=iterations * (len(levels) - 1),
                       work=lambda i: (done + i * problem.T) / total_work)
    jax.block_until_ready(z)
    t_solve = time.perf_counter() - t0
    if coarse is not None:
        history = np.concatenate([history_coarse, history])
    v = verify(model, problem, z, q_start, goal)

    solved = ((v["goal_error"] < 1e-3) & (v["final_speed"] < 1e-2) & (v["torque_ratio"] <= 1.0)
              & (v["speed_ratio"] <= 1.0) & (v["limit_violation"] <= 0.0))
    results = {
        "tasks": n, "steps": steps, "dt": dt, "substeps": args.substeps,
        "iterations": iterations, "solved": int(solved.sum()),
        "cost_initial_median": float(np.median(history[0])),
        "cost_final_median": float(np.median(history[-1])),
        "effort_median": float(np.median(v["effort"])),
        "goal_error_median_mm": 1e3 * float(np.median(v["goal_error"])),
        "goal_error_max_mm": 1e3 * float(np.max(v["goal_error"])),
        "goal_error_solved_max_mm": 1e3 * float(np.max(v["goal_error"][solved], initial=0.0)),
        "planned_goal_error_median_mm": 1e3 * float(np.median(v["planned_goal_error"])),
        "final_speed_max": float(np.max(v["final_speed"])),
        "torque_ratio_max": float(np.max(v["torque_ratio"])),
        "speed_ratio_max": float(np.max(v["speed_ratio"])),
        "limit_violation_max": float(np.max(v["limit_violation"])),
        "rollout_tracking_max": float(np.max(v["tracking"])),
        "seconds_compile": t_compile, "seconds_solve": t_solve,
        "ms_per_task": 1e3 * t_solve / n, "device": jax.devices()[0].device_kind,
    }
    print(f"{n} reaching tasks on the Panda, {steps} intervals of {dt} s (RK4, "
          f"{args.substeps} steps each), {iterations} LM iterations per level, float64, "
          f"{results['device']}")
    print(f"solved {results['solved']} / {n} (replayed through jaxdyn.rollout, RK4 at dt/"
          f"{REPLAY}: goal < 1 mm, speed < 0.01 rad/s, within torque, joint and speed limits)")
    print(f"cost (median over tasks) {results['cost_initial_median']:.3g} -> "
          f"{results['cost_final_median']:.4g}; effort {results['effort_median']:.4g}")
    print(f"replayed goal error median {results['goal_error_median_mm']:.3g} mm, max "
          f"{results['goal_error_max_mm']:.3g} mm (solved tasks: max "
          f"{results['goal_error_solved_max_mm']:.3g} mm); max |tau|/tau_max "
          f"{results['torque_ratio_max']:.3f}, max |qd|/qd_max "
          f"{results['speed_ratio_max']:.3f}; the transcription's integrator reproduces the "
          f"planned q_k to {results['rollout_tracking_max']:.1e} rad")
    print(f"time: {t_solve:.1f} s for all tasks = {results['ms_per_task']:.1f} ms per task "
          f"(compilation {t_compile:.1f} s apart)")
    switch = len(history_coarse) if coarse is not None else None  # the fine level's first row
    paths = (plot(history, v, problem, args.out, dpi=100 if args.quick else 110, switch=switch)
             if args.plot else [])
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(history, v, problem, outdir, dpi, shown=4, switch=None):
    """The cost of every task over the LM iterations (``switch``: the row of ``history`` where
    the fine level starts), and the replayed joint trajectories and torques of ``shown``
    tasks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.6))
    ax = axes[0]
    pct = np.percentile(history, [10, 50, 90], axis=1)
    it = np.arange(history.shape[0])
    ax.fill_between(it, pct[0], pct[2], alpha=0.3, label="10-90 % of tasks")
    ax.semilogy(it, pct[1], label="median")
    if switch is not None:
        ax.axvline(switch - 0.5, color="0.4", ls="--", lw=1, label="coarse -> fine level")
    ax.set_xlabel("LM iteration (coarse level, then fine)" if switch else "LM iteration")
    ax.set_ylabel("cost (dimensionless)")
    ax.set_title(f"cost of {history.shape[1]} tasks", fontsize=10)
    t = problem.dt * np.arange(problem.T + 1)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(min(shown, v["q"].shape[0])):
        for j in range(7):
            axes[1].plot(t, v["q"][i, :, j], color=colors[i % len(colors)], lw=1,
                         label=f"task {i}" if j == 0 else None)
            s = v["taus"][i, :, j] / TAU_MAX[j]
            axes[2].step(t, np.append(s, s[-1]), where="post", color=colors[i % len(colors)],
                         lw=1)  # held over each interval, the last one up to T dt
    axes[1].set_title("joint trajectories, RK4 replay (7 joints per task)", fontsize=10)
    axes[1].set_ylabel("q (rad)")
    axes[2].axhline(1.0, color="k", ls=":", label="torque limit")
    axes[2].axhline(-1.0, color="k", ls=":")
    axes[2].set_title("torques / torque limit (7 joints per task)", fontsize=10)
    axes[2].set_ylabel("tau / tau_max")
    axes[2].set_ylim(-1.15, 1.15)
    for ax in axes[1:]:
        ax.set_xlabel("time (s)")
    # one legend row below the panels, clear of the data
    handles, labels = zip(*(hl for ax in axes for hl in zip(*ax.get_legend_handles_labels())))
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9,
               frameon=False)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = os.path.join(outdir, "trajopt_panda.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    main()
