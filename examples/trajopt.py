"""Batched trajectory optimisation on the Panda: many point-to-point reaching tasks at once.

    python examples/trajopt.py                          # 512 tasks, PNGs in examples/figures/
    python examples/trajopt.py --quick --out /tmp/to    # what make test runs (8 tasks)

Each task: from rest at a start configuration, bring the hand's tool centre point (the
Franka Hand's ``panda_hand_tcp``) to a goal position in ``T`` steps of ``dt`` and stop there,
with minimum effort ``sum_k |tau_k / tau_max|^2 dt``, within the torque limits (Franka's
datasheet: 87 N m for joints 1-4, 12 N m for 5-7) and the joint limits.

Direct transcription: the decision variables are the configurations ``q_1 .. q_T``; the torques
are the discrete inverse dynamics of semi-implicit Euler, ``jaxdyn.euler_torques`` (so a
``jaxdyn.rollout`` of them passes through the ``q_k`` exactly). The goal, the final rest and
the limits are quadratic penalties (hinges for the limits), so the problem is a nonlinear
least-squares problem, solved by Levenberg-Marquardt (damped Gauss-Newton) with one damping
per task. ``tau_k`` depends only on ``q_{k-1}, q_k, q_{k+1}``: its Jacobian comes per window from
``jaxdyn.inverse_dynamics_derivatives`` by the chain rule, and the normal equations are
banded (assembled dense here, 7 T unknowns per task). Every task's
iteration is one ``jax.vmap``-ed function.

A task counts as solved when, replaying its torques through ``jaxdyn.rollout`` from the start,
the hand ends within 1 mm of the goal at a joint speed below 0.01 rad/s, with every torque
and joint within its limits. The same torques are also replayed through RK4 at dt / 10 to
show the discretisation error of the transcription.
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

HERE = os.path.dirname(os.path.abspath(__file__))
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # N m, Franka datasheet
Q_HOME = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
TCP = "panda_hand_tcp"
# penalty weights: goal (per m^2), final joint speed (per (rad/s)^2), limit hinges
W_GOAL, W_REST, W_LIMIT = 1e6, 1e3, 1e4
# the hinges start this far inside the limits, so that the penalised optimum respects them
MARGIN_Q, MARGIN_TAU = 1e-3, 1e-2  # rad; fraction of tau_max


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
    i = model.frame_names.index(TCP)
    return X[1][i]


class Problem:
    """One reaching task's residuals, in windows ``(q_{k-1}, q_k, q_{k+1})``, k = 0 .. T-1."""

    def __init__(self, model, steps, dt):
        self.model, self.T, self.dt = model, steps, dt
        self.tau_max = jnp.asarray(TAU_MAX, model.dtype)
        self.lower, self.upper = model.q_lower + MARGIN_Q, model.q_upper - MARGIN_Q

    def padded(self, x, q_start):
        """(T + 2, 7): ``q_{-1}`` (rest before the start), ``q_0``, then ``x = q_1 .. q_T``."""
        return jnp.concatenate([q_start[None], q_start[None], x])

    def torques(self, w):
        """``tau_k`` of the window ``w = (q_{k-1}, q_k, q_{k+1})`` (3, 7): the semi-implicit
        Euler inverse dynamics (``jaxdyn.euler_torques``; for the Panda's revolute joints its
        differences are plain ``(q_{k+1} - q_k) / dt``)."""
        qd, qdd = self._rates(w)
        return jaxdyn.inverse_dynamics(self.model, w[1], qd, qdd) + self.model.damping * qd

    def _rates(self, w):
        return (w[1] - w[0]) / self.dt, (w[2] - 2.0 * w[1] + w[0]) / self.dt ** 2

    def torque_jacobian(self, w):
        """d tau_k / d(q_{k-1}, q_k, q_{k+1}) (7, 21), by the chain rule through
        ``jaxdyn.inverse_dynamics_derivatives``."""
        qd, qdd = self._rates(w)
        dq, dqd, M = jaxdyn.inverse_dynamics_derivatives(self.model, w[1], qd, qdd)
        dqd = dqd + jnp.diag(self.model.damping)
        h, h2 = 1.0 / self.dt, 1.0 / self.dt ** 2
        return jnp.concatenate([-h * dqd + h2 * M, dq + h * dqd - 2.0 * h2 * M, h2 * M], axis=1)

    def step_terms(self, w):
        """Residuals of window ``w`` (effort and torque limits of ``tau_k``, joint limits of
        ``q_{k+1}``), with their Gauss-Newton blocks ``H`` (21, 21) and ``g`` (21,). The
        hinges' derivatives are diagonal, so ``J^T J`` is formed without the full ``J``."""
        tau = self.torques(w)
        s = tau / self.tau_max
        excess = jnp.abs(s) - (1.0 - MARGIN_TAU)
        r_eff = np.sqrt(self.dt) * s
        r_tau = np.sqrt(W_LIMIT) * jax.nn.relu(excess)
        d_eff = np.sqrt(self.dt) / self.tau_max
        d_tau = np.sqrt(W_LIMIT) * jnp.sign(s) * (excess > 0) / self.tau_max
        Jt = self.torque_jacobian(w)
        H = Jt.T @ ((d_eff ** 2 + d_tau ** 2)[:, None] * Jt)
        g = Jt.T @ (d_eff * r_eff + d_tau * r_tau)
        q = w[2]
        r_up = np.sqrt(W_LIMIT) * jax.nn.relu(q - self.upper)
        r_lo = np.sqrt(W_LIMIT) * jax.nn.relu(self.lower - q)
        d_up = np.sqrt(W_LIMIT) * (q > self.upper)
        d_lo = np.sqrt(W_LIMIT) * (q < self.lower)
        H = H.at[14:, 14:].add(jnp.diag(d_up ** 2 + d_lo ** 2))
        g = g.at[14:].add(d_up * r_up - d_lo * r_lo)
        return jnp.concatenate([r_eff, r_tau, r_up, r_lo]), H, g

    def step_residual(self, w):
        tau = self.torques(w)
        s = tau / self.tau_max
        return jnp.concatenate([
            np.sqrt(self.dt) * s,
            np.sqrt(W_LIMIT) * jax.nn.relu(jnp.abs(s) - (1.0 - MARGIN_TAU)),
            np.sqrt(W_LIMIT) * jax.nn.relu(w[2] - self.upper),
            np.sqrt(W_LIMIT) * jax.nn.relu(self.lower - w[2])])

    def terminal(self, x_last2, goal):
        """Goal and final-rest residuals (10,) of ``(q_{T-1}, q_T)``."""
        return jnp.concatenate([
            np.sqrt(W_GOAL) * (tcp_position(self.model, x_last2[1]) - goal),
            np.sqrt(W_REST) * (x_last2[1] - x_last2[0]) / self.dt])

    def windows(self, x, q_start):
        Q = self.padded(x, q_start)
        return jnp.stack([Q[k:k + 3] for k in range(self.T)])  # (T, 3, 7)

    def cost(self, x, q_start, goal):
        r = jax.vmap(self.step_residual)(self.windows(x, q_start))
        return jnp.sum(r ** 2) + jnp.sum(self.terminal(x[-2:], goal) ** 2)

    def normal_equations(self, x, q_start, goal):
        """Gauss-Newton ``H = J^T J`` (7T, 7T) and ``g = J^T r`` (7T,), assembled from the
        windows' blocks and the terminal residual's Jacobian."""
        _, Hk, gk = jax.vmap(self.step_terms)(self.windows(x, q_start))
        # window k covers the blocks k, k+1, k+2 of (q_{-1} .. q_T); one scatter-add each
        T, nb = self.T, self.T + 2
        a = np.arange(3)
        rows = (np.arange(T)[:, None, None] + a[None, :, None]) * np.ones((1, 1, 3), int)
        cols = (np.arange(T)[:, None, None] + a[None, None, :]) * np.ones((1, 3, 1), int)
        blocks = Hk.reshape(T, 3, 7, 3, 7).transpose(0, 1, 3, 2, 4)  # (T, 3, 3, 7, 7)
        H = jnp.zeros((nb, nb, 7, 7), x.dtype).at[rows, cols].add(blocks)
        H = H.transpose(0, 2, 1, 3).reshape(7 * nb, 7 * nb)
        g = jnp.zeros((nb, 7), x.dtype).at[np.arange(T)[:, None] + a].add(
            gk.reshape(T, 3, 7)).reshape(-1)
        r_T = self.terminal(x[-2:], goal)
        J_T = jax.jacfwd(self.terminal)(x[-2:], goal).reshape(r_T.shape[0], 14)
        H = H.at[-14:, -14:].add(J_T.T @ J_T)
        g = g.at[-14:].add(J_T.T @ r_T)
        return H[14:, 14:], g[14:]


def levenberg_marquardt_step(problem, x, lam, q_start, goal):
    """One damped Gauss-Newton step of one task; returns (x, lam, cost)."""
    cost = problem.cost(x, q_start, goal)
    H, g = problem.normal_equations(x, q_start, goal)
    D = jnp.diag(H) + 1e-9
    delta = jnp.linalg.solve(H + lam * jnp.diag(D), -g).reshape(x.shape)
    trial = problem.cost(x + delta, q_start, goal)
    better = trial < cost
    x = jnp.where(better, x + delta, x)
    lam = jnp.where(better, jnp.maximum(lam / 3.0, 1e-9), lam * 4.0)
    return x, lam, jnp.minimum(trial, cost)


def initial_guess(problem, q_start):
    """Stay at the start: (n, T, 7) configurations, and the LM damping (n,)."""
    x = jnp.repeat(q_start[:, None], problem.T, axis=1)
    return x, jnp.full(q_start.shape[0], 1e-2, x.dtype)


def compiled_solver(problem, q_start, goal):
    """The vmapped LM step and cost, compiled for this batch: (step, cost, seconds)."""
    t0 = time.perf_counter()
    x, lam = initial_guess(problem, q_start)
    step = jax.jit(jax.vmap(lambda x, lam, q, g: levenberg_marquardt_step(problem, x, lam, q, g)))
    step = step.lower(x, lam, q_start, goal).compile()
    cost = jax.jit(jax.vmap(problem.cost)).lower(x, q_start, goal).compile()
    return step, cost, time.perf_counter() - t0


def upsample(x, q_start, factor):
    """(n, T, 7) -> (n, factor T, 7): linear interpolation in time (q_0 = q_start)."""
    Q = jnp.concatenate([q_start[:, None], x], axis=1)
    s = jnp.arange(1, factor + 1) / factor
    fine = Q[:, :-1, None] + s[None, None, :, None] * (Q[:, 1:] - Q[:, :-1])[:, :, None]
    return fine.reshape(x.shape[0], -1, x.shape[2])


def solve(problem, step, cost, q_start, goal, iterations, x=None):
    """Every task at once, ``iterations`` LM steps from ``x`` (default: ``initial_guess``);
    returns (x, cost history (iters + 1, n))."""
    x0, lam = initial_guess(problem, q_start)
    x = x0 if x is None else x
    history = [np.asarray(cost(x, q_start, goal))]
    for _ in range(iterations):
        x, lam, c = step(x, lam, q_start, goal)
        history.append(np.asarray(c))
    return x, np.stack(history)


def verify(model, problem, x, q_start, goal):
    """Replay each task's torques: semi-implicit Euler at dt (the transcription's own
    integrator) and RK4 at dt / 10. Returns a dict of per-task arrays."""
    dt = problem.dt
    zero = jnp.zeros(7, model.dtype)

    def one(x, q0, goal):
        Q = jnp.concatenate([q0[None], x])
        taus, _ = jaxdyn.euler_torques(model, Q, zero, dt)
        q, qd = jaxdyn.rollout(model, q0, zero, taus, dt)
        q4, qd4 = jaxdyn.rollout(model, q0, zero, jnp.repeat(taus, 10, axis=0), dt / 10,
                                 method="rk4")
        return {"taus": taus, "q": q,
                "goal_error": jnp.linalg.norm(tcp_position(model, q[-1]) - goal),
                "final_speed": jnp.max(jnp.abs(qd[-1])),
                "tracking": jnp.max(jnp.abs(q - Q)),
                "rk4_goal_error": jnp.linalg.norm(tcp_position(model, q4[-1]) - goal),
                "torque_ratio": jnp.max(jnp.abs(taus) / problem.tau_max),
                "limit_violation": jnp.maximum(jnp.max(q - model.q_upper),
                                               jnp.max(model.q_lower - q)),
                "effort": jnp.sum((taus / problem.tau_max) ** 2) * dt}

    return jax.device_get(jax.jit(jax.vmap(one))(x, q_start, goal))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="8 tasks, a shorter horizon")
    p.add_argument("--tasks", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--dt", type=float, default=None)
    p.add_argument("--no-coarse", dest="coarse", action="store_false",
                   help="no coarse-to-fine start (half the steps, then interpolated)")
    p.add_argument("--out", default=os.path.join(HERE, "figures"))
    p.add_argument("--no-plot", dest="plot", action="store_false")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    n = args.tasks or (8 if args.quick else 512)
    iterations = args.iterations or 25  # per level (coarse, then fine)
    steps = args.steps or (20 if args.quick else 40)  # 1 s either way
    dt = args.dt or (0.05 if args.quick else 0.025)

    model = jaxdyn.robots.panda(np.float64, with_hand=True)
    problem = Problem(model, steps, dt)
    q_start, goal = tasks(jax.random.PRNGKey(args.seed), model, n)

    # coarse to fine: solve with half the steps of twice the length, interpolate, refine
    coarse = Problem(model, steps // 2, 2 * dt) if args.coarse else None
    t_compile = 0.0
    if coarse is not None:
        coarse_step, coarse_cost, t = compiled_solver(coarse, q_start, goal)
        t_compile += t
    step, cost, t = compiled_solver(problem, q_start, goal)
    t_compile += t
    t0 = time.perf_counter()
    x = None
    if coarse is not None:
        x, history_coarse = solve(coarse, coarse_step, coarse_cost, q_start, goal, iterations)
        x = upsample(x, q_start, 2)
    x, history = solve(problem, step, cost, q_start, goal, iterations, x)
    jax.block_until_ready(x)
    t_solve = time.perf_counter() - t0
    if coarse is not None:
        history = np.concatenate([history_coarse, history])
    v = verify(model, problem, x, q_start, goal)

    solved = ((v["goal_error"] < 1e-3) & (v["final_speed"] < 1e-2) & (v["torque_ratio"] <= 1.0)
              & (v["limit_violation"] <= 0.0))
    results = {
        "tasks": n, "steps": steps, "dt": dt, "iterations": iterations,
        "solved": int(solved.sum()),
        "cost_initial_median": float(np.median(history[0])),
        "cost_final_median": float(np.median(history[-1])),
        "effort_median": float(np.median(v["effort"])),
        "goal_error_median_mm": 1e3 * float(np.median(v["goal_error"])),
        "goal_error_max_mm": 1e3 * float(np.max(v["goal_error"])),
        "rk4_goal_error_median_mm": 1e3 * float(np.median(v["rk4_goal_error"])),
        "final_speed_max": float(np.max(v["final_speed"])),
        "torque_ratio_max": float(np.max(v["torque_ratio"])),
        "limit_violation_max": float(np.max(v["limit_violation"])),
        "rollout_tracking_max": float(np.max(v["tracking"])),
        "seconds_compile": t_compile, "seconds_solve": t_solve,
        "ms_per_task": 1e3 * t_solve / n, "device": jax.devices()[0].device_kind,
    }
    print(f"{n} reaching tasks on the Panda, {steps} steps of {dt} s, {iterations} LM "
          f"iterations, float64, {results['device']}")
    print(f"solved {results['solved']} / {n} (goal < 1 mm, speed < 0.01 rad/s, within torque "
          f"and joint limits, checked by jaxdyn.rollout)")
    print(f"cost (median over tasks) {results['cost_initial_median']:.3g} -> "
          f"{results['cost_final_median']:.4g}; effort {results['effort_median']:.4g}")
    print(f"goal error median {results['goal_error_median_mm']:.3g} mm, max "
          f"{results['goal_error_max_mm']:.3g} mm (RK4 at dt/10: median "
          f"{results['rk4_goal_error_median_mm']:.3g} mm); max |tau|/tau_max "
          f"{results['torque_ratio_max']:.3f}; rollout reproduces the q_k to "
          f"{results['rollout_tracking_max']:.1e} rad")
    print(f"time: {t_solve:.1f} s for {iterations} iterations of all tasks = "
          f"{results['ms_per_task']:.1f} ms per task (compilation {t_compile:.1f} s apart)")
    paths = plot(history, v, problem, args.out, dpi=50 if args.quick else 110) if args.plot else []
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(history, v, problem, outdir, dpi, shown=4):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    ax = axes[0]
    pct = np.percentile(history, [10, 50, 90], axis=1)
    it = np.arange(history.shape[0])
    ax.fill_between(it, pct[0], pct[2], alpha=0.3, label="10-90 % of tasks")
    ax.semilogy(it, pct[1], label="median")
    ax.set_xlabel("LM iteration")
    ax.set_title(f"cost of {history.shape[1]} tasks", fontsize=10)
    ax.legend(fontsize=8)
    t = problem.dt * np.arange(problem.T + 1)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i in range(min(shown, v["q"].shape[0])):
        for j in range(7):
            axes[1].plot(t, v["q"][i, :, j], color=colors[i % len(colors)], lw=1,
                         label=f"task {i}" if j == 0 else None)
            axes[2].step(t[:-1], v["taus"][i, :, j] / TAU_MAX[j], where="post",
                         color=colors[i % len(colors)], lw=1)
    axes[1].set_title("joint trajectories (rad), 7 joints per task", fontsize=10)
    axes[1].legend(fontsize=8)
    axes[2].axhline(1.0, color="k", ls=":")
    axes[2].axhline(-1.0, color="k", ls=":")
    axes[2].set_title("torques / torque limit", fontsize=10)
    for ax in axes[1:]:
        ax.set_xlabel("time (s)")
    fig.tight_layout()
    path = os.path.join(outdir, "trajopt_panda.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    main()
