"""Analytic policy gradients through contact: a small MLP policy for Go1 that holds a commanded
base height, trained by ``jax.grad`` through batched rollouts with MuJoCo's contact dynamics.

    python examples/apg_quadruped.py           # 32 robots a batch, 200 Adam steps (minutes on
                                               # 2 CPU cores), PNGs in examples/figures/
    python examples/apg_quadruped.py --quick   # what make test runs (8 robots, 30 steps);
                                               # PNGs in out/examples/ (ignored by git)
    python examples/apg_quadruped.py --iterations 500 --batch 64 --out /tmp/apg

The scene is ``examples/quadruped.py``'s: Go1 with its URDF collision geometry on a ground
plane, MuJoCo's default contact parameters, float32, ``dt = 0.002``, ``max_contacts = 8``, the
joint PD law ``tau = clip(kp (q* - q) - kd qd, -tau_max, tau_max)`` (``kp = 60``, ``kd = 2``,
the URDF's effort limits). The policy chooses the PD targets: ``q* = q_stand + 0.6 tanh(a)``
with ``a`` the output of an MLP (35 -> 64 -> 64 -> 12, tanh, written here in plain JAX) of
the base height, the gravity direction and the base twist in the body frame, the joint angles
(from the standing pose) and velocities, and the commanded height ``h*``; it runs at every
step (``rollout(controller=...)``). The untrained policy's last layer is zero: it holds the
standing pose, whose height (26.5 cm) does not depend on the command.

The task: from a drop (feet 0.5-4 cm above the ground, base tilted up to 5 degrees, joints
up to 0.1 rad off the standing pose), hold the base at ``h*`` (uniform in 20-32 cm, one per
robot and episode) upright and still. The cost of a step is
``((z - h*) / 5 cm)^2 + 10 (1 - up) + 0.1 |v_xy|^2 + 0.01 |w|^2 + 0.01 |a|^2`` (``up``: the
body z axis's vertical component; ``v_xy``: the base's horizontal velocity, m/s; ``w``: its
angular velocity, rad/s).

Training is short-horizon backpropagation through time (as in SHAC, Xu et al. 2022): every
robot lives an episode of ``EPISODE`` windows of ``--horizon`` steps (5 x 50 x 2 ms = 0.5 s);
each Adam step rolls every robot of the batch through one window (``jax.vmap`` of
``jaxdyn.rollout(..., world=world, controller=policy)``) and takes ``jax.grad`` of the mean
step cost with respect to the policy's parameters, the window's start state held fixed
(``stop_gradient``: the gradient is truncated at window boundaries). The robots' episodes are
staggered (robot ``i`` starts at window ``i mod EPISODE``), and a robot whose episode ends
starts again from a fresh drop with a fresh command. The gradient's global norm is clipped to
``CLIP`` = 1 (recorded unclipped; no gradient of the runs below reached it); Adam, written
here, at learning rate ``LR`` = 3e-3 decayed along a half cosine to 3e-4. The derivatives of
the contact solve are the implicit ones (``Options.implicit_gradient``, the default), so the
gradient's memory does not grow with the solver's iterations.

The evaluation: 32 (quick: 8) held-out robots and commands (another seed), whole episodes
(0.5 s) with the untrained and the trained policy, through the same compiled function as
training (its gradients discarded); the score is the RMS of ``z - h*`` over the episodes'
last 0.2 s (the drop and the landing are over by then).

``dt = 0.002`` because the PD law acts from the controller, explicitly, on the light calves, and
4 ms is already near its stability limit. A check (16 robots, 1 s of PD targets wiggled by 0.3
rad): joint speeds peaked at 9 rad/s with 2 ms, 30 rad/s with 4 ms, and the robots fell with 5,
8 and 10 ms (joint speeds 45-210 rad/s).

The full run (2026-12-22, a 2-core Intel Xeon shared with other jobs, jax 0.10.2, CPU, float32),
``examples/figures/apg_quadruped_loss.png`` and ``apg_quadruped_height.png``: compiled in 64 s
(the gradient of the 50-step window of 32 robots; 186 s while two other jobs ran); 200 Adam
steps at a median 0.86 s each (2.0 s in an earlier run of the same window, without the
learning-rate decay, beside other jobs), 3 min 9 s of training; every gradient finite (200/200),
norms 0.007-0.58. The training loss (the mean step cost of the batch's window, the first/last 10
steps) fell from 0.362 to 0.169; it stays noisy because a fifth of every batch is landing from a
fresh drop. The held-out episodes' mean step cost fell from 0.613 to 0.125, and their base
height RMS error over the last 0.2 s from 3.66 cm (the untrained policy stands at 26.5 cm
whatever the command) to 0.09 cm; most of it in the first 25 steps (about 0.2 cm there, the
figure). ``--quick`` (8 robots, 30 steps; what the test runs) takes about 2 minutes here, most
of it compiling.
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
if HERE not in sys.path:  # _progress.py and quadruped.py, also when loaded by file path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402
from quadruped import (  # noqa: E402  (the Go1 scene's constants and helpers)
    FEET,
    KD,
    KP,
    METHOD,
    STAND,
    URDF,
    base_quaternion,
    body_z_up,
    effort_limits,
)

DT, MAX_CONTACTS = 0.002, 8
EPISODE = 5  # windows per episode
HIDDEN = 64
OFFSET = 0.6  # rad, the largest PD target offset from the standing pose
HEIGHTS = (0.20, 0.32)  # m, the commanded base heights
DROP = (0.005, 0.04)  # m, the feet's initial height above the ground
TILT, JOINT_NOISE = np.deg2rad(5.0), 0.1  # rad
LR, CLIP = 3e-3, 1.0
HEIGHT_SCALE = 0.05  # m
LATE = 0.2  # s, the end of the episode the evaluation scores
OBS = 1 + 3 + 6 + 12 + 12 + 1


def init_policy(key, n_in=OBS, hidden=HIDDEN, n_out=12):
    """The MLP's parameters: a list of (W, b), Glorot-uniform weights, the last layer zero
    (the untrained policy holds the standing pose)."""
    sizes = [n_in, hidden, hidden, n_out]
    params = []
    for k, (a, b) in zip(jax.random.split(key, 3), zip(sizes[:-1], sizes[1:])):
        limit = np.sqrt(6.0 / (a + b))
        params.append((jax.random.uniform(k, (a, b), jnp.float32, -limit, limit),
                       jnp.zeros(b, jnp.float32)))
    params[-1] = (jnp.zeros_like(params[-1][0]), params[-1][1])
    return params


def mlp(params, x):
    for W, b in params[:-1]:
        x = jnp.tanh(x @ W + b)
    W, b = params[-1]
    return x @ W + b


def observation(q, qd, h, q_stand):
    """The policy's input (35,): base height, gravity in the body frame, body twist (angular,
    linear), joint angles from the standing pose, joint velocities / 10, the command."""
    w, x, y, z = q[3], q[4], q[5], q[6]
    gravity = -jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    return jnp.concatenate([(q[2:3] - 0.26) / HEIGHT_SCALE, gravity, qd[:6], q[7:] - q_stand,
                            0.1 * qd[6:], ((h - 0.26) / HEIGHT_SCALE)[None]])


def rotate(quat, v):
    """``R(quat) v`` (3,) for a unit quaternion (w, x, y, z)."""
    u = quat[1:]
    t = 2.0 * jnp.cross(u, v)
    return v + quat[0] * t + jnp.cross(u, t)


def step_cost(q, qd, a, h):
    """The cost of a step (module notes); qd's first six: body-frame angular, linear."""
    v_xy = rotate(q[3:7], qd[3:6])[:2]  # the base's horizontal velocity, world axes
    return (((q[2] - h) / HEIGHT_SCALE) ** 2 + 10.0 * (1.0 - body_z_up(q[3:7]))
            + 0.1 * jnp.sum(v_xy ** 2) + 0.01 * jnp.sum(qd[:3] ** 2) + 0.01 * jnp.sum(a ** 2))


def make_window(model, world, tau_max, horizon):
    """``window(params, q, qd, h) -> ((loss, (z, q_end, qd_end, cost)), grads)``: one window of
    ``horizon`` steps for a batch (B, nq), (B, nv), (B,), its mean step cost and the gradient
    with respect to ``params``; z (B, horizon + 1) the base heights."""
    q_stand = jnp.asarray(np.tile(STAND, 4), jnp.float32)
    tau_max = jnp.asarray(tau_max, jnp.float32)
    zeros6 = jnp.zeros(6, jnp.float32)

    def loss(params, q0, qd0, h):
        def one(q0, qd0, h):
            def policy(q, qd, u):  # u: unused (the rollout's per-step input)
                a = mlp(params, observation(q, qd, h, q_stand))
                target = q_stand + OFFSET * jnp.tanh(a)
                tau = jnp.clip(KP * (target - q[7:]) - KD * qd[6:], -tau_max, tau_max)
                return jnp.concatenate([zeros6, tau])

            qs, qds = jaxdyn.rollout(model, q0, qd0, jnp.zeros((horizon, 1), jnp.float32), DT,
                                     METHOD, world=world, controller=policy)
            a = jax.vmap(lambda q, qd: mlp(params, observation(q, qd, h, q_stand)))(
                qs[:-1], qds[:-1])  # the actions taken (recomputed: the rollout keeps states)
            cost = jax.vmap(step_cost, in_axes=(0, 0, 0, None))(qs[1:], qds[1:], a, h)
            return jnp.mean(cost), (qs[:, 2], qs[-1], qds[-1])

        q0, qd0 = jax.lax.stop_gradient((q0, qd0))
        cost, (z, q_end, qd_end) = jax.vmap(one)(q0, qd0, h)
        return jnp.mean(cost), (z, q_end, qd_end, cost)

    return jax.value_and_grad(loss, has_aux=True)


def learning_rate(it, iterations):
    """``LR`` decayed along a half cosine to ``LR / 10`` at the last step."""
    return LR * (0.1 + 0.45 * (1.0 + np.cos(np.pi * it / max(iterations - 1, 1))))


def adam_update(params, grads, m, v, t, lr, b1=0.9, b2=0.999, eps=1e-8):
    """One Adam step (Kingma and Ba), the gradient clipped to global norm ``CLIP`` first;
    returns (params, m, v, the unclipped norm, all finite)."""
    leaves = jax.tree_util.tree_leaves(grads)
    norm = jnp.sqrt(sum(jnp.sum(g ** 2) for g in leaves))
    finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(g)) for g in leaves]))
    scale = jnp.minimum(1.0, CLIP / jnp.maximum(norm, 1e-12))
    grads = jax.tree_util.tree_map(lambda g: g * scale, grads)
    m = jax.tree_util.tree_map(lambda m, g: (b1 * m + (1 - b1) * g).astype(m.dtype), m, grads)
    v = jax.tree_util.tree_map(lambda v, g: (b2 * v + (1 - b2) * g * g).astype(v.dtype), v,
                               grads)
    mh = 1.0 / (1 - b1 ** t)
    vh = 1.0 / (1 - b2 ** t)
    params = jax.tree_util.tree_map(  # the parameters' dtype kept (also with jax_enable_x64)
        lambda p, m, v: (p - lr * (m * mh) / (jnp.sqrt(v * vh) + eps)).astype(p.dtype),
        params, m, v)
    return params, m, v, norm, finite


def drops(model, n, z_touch, rng):
    """n dropped states (n, nq), (n, nv) and commands (n,) (module notes)."""
    q = np.zeros((n, model.nq))
    q[:, 2] = z_touch + rng.uniform(*DROP, n)
    q[:, 3:7] = base_quaternion(*rng.uniform(-TILT, TILT, (2, n)))
    q[:, 7:] = np.tile(STAND, 4) + rng.uniform(-JOINT_NOISE, JOINT_NOISE, (n, 12))
    h = rng.uniform(*HEIGHTS, n)
    return q.astype(np.float32), np.zeros((n, model.nv), np.float32), h.astype(np.float32)


def evaluate(window, params, q0, qd0, h, horizon):
    """Whole episodes from (q0, qd0): base heights (B, EPISODE horizon + 1), mean cost."""
    q, qd, zs, costs = jnp.asarray(q0), jnp.asarray(qd0), [], []
    for _ in range(EPISODE):
        (loss, (z, q, qd, _)), _ = window(params, q, qd, jnp.asarray(h))
        zs.append(np.asarray(z)[:, :-1] if len(zs) < EPISODE - 1 else np.asarray(z))
        costs.append(float(loss))
    return np.concatenate(zs, axis=1), float(np.mean(costs))


def height_error(z, h, horizon):
    """RMS of z - h* over the episodes' last ``LATE`` seconds (m)."""
    late = z[:, -int(round(LATE / DT)):]
    return float(np.sqrt(np.mean((late - h[:, None]) ** 2)))


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="8 robots a batch, 30 Adam steps")
    p.add_argument("--iterations", type=int, default=None, help="Adam steps (default 200)")
    p.add_argument("--batch", type=int, default=None, help="robots per step (default 32)")
    p.add_argument("--horizon", type=int, default=50, help="steps per window")
    p.add_argument("--eval-every", type=int, default=None,
                   help="Adam steps between held-out evaluations (default 25; --quick: none "
                        "but before and after)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None,
                   help="folder of the PNGs (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--no-plot", dest="plot", action="store_false")
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    if args.eval_every is None:
        args.eval_every = 0 if args.quick else 25
    return args


def main(argv=None):
    args = parse_args(argv)
    iterations = args.iterations or (30 if args.quick else 200)
    B = args.batch or (8 if args.quick else 32)
    H = args.horizon

    path = jaxdyn.robots.example_robot_data_path(URDF)
    model, world = jaxdyn.load_scene(path, floating_base=True, ground=True,
                                     self_collisions=False, dtype=np.float32)
    world = world.with_options(max_contacts=MAX_CONTACTS, timestep=DT)
    radius = float(world.geoms.size[world.geoms.index(FEET[0])][0])
    q_touch = np.zeros(model.nq)
    q_touch[3], q_touch[7:] = 1.0, np.tile(STAND, 4)
    _, p = jaxdyn.frame_poses(model, jnp.asarray(q_touch, model.dtype))
    z_touch = radius - float(np.asarray(p)[model.frame_names.index(FEET[0]), 2])
    tau_max = effort_limits(path, model)

    window = make_window(model, world, tau_max, H)
    params = init_policy(jax.random.PRNGKey(args.seed))
    n_params = sum(int(np.prod(x.shape)) for x in jax.tree_util.tree_leaves(params))
    print(f"Go1, policy MLP {OBS}-{HIDDEN}-{HIDDEN}-12 ({n_params} parameters); {B} robots a "
          f"batch, windows of {H} steps of {DT} s, episodes of {EPISODE} windows; "
          f"compiling ...", flush=True)
    t0 = time.perf_counter()
    spec = (jax.ShapeDtypeStruct((B, model.nq), jnp.float32),
            jax.ShapeDtypeStruct((B, model.nv), jnp.float32),
            jax.ShapeDtypeStruct((B,), jnp.float32))
    window = jax.jit(window).lower(params, *spec).compile()
    update = jax.jit(adam_update)
    t_compile = time.perf_counter() - t0
    print(f"compiled in {t_compile:.1f} s", flush=True)

    rng_eval = np.random.default_rng(args.seed + 1000)
    q_eval, qd_eval, h_eval = drops(model, B, z_touch, rng_eval)
    z_before, cost_before = evaluate(window, params, q_eval, qd_eval, h_eval, H)
    err_before = height_error(z_before, h_eval, H)
    print(f"untrained: held-out episode cost {cost_before:.4f}, height RMS error over the last "
          f"{LATE:g} s {100 * err_before:.2f} cm", flush=True)

    rng = np.random.default_rng(args.seed)
    q, qd, h = drops(model, B, z_touch, rng)
    phase = np.arange(B) % EPISODE
    m = jax.tree_util.tree_map(jnp.zeros_like, params)
    v = jax.tree_util.tree_map(jnp.zeros_like, params)
    losses, norms, finite, times = [], [], [], []
    curve = [(0, cost_before, err_before)]  # (Adam step, held-out cost, height error)
    progress = Progress(iterations, "Adam step")
    for it in range(iterations):
        t0 = time.perf_counter()
        (loss, (_, q_end, qd_end, _)), grads = window(params, jnp.asarray(q), jnp.asarray(qd),
                                                      jnp.asarray(h))
        params, m, v, norm, ok = update(params, grads, m, v, it + 1,
                                        learning_rate(it, iterations))
        losses.append(float(loss))
        norms.append(float(norm))
        finite.append(bool(ok))
        times.append(time.perf_counter() - t0)
        q, qd = np.array(q_end), np.array(qd_end)
        phase += 1
        done = phase >= EPISODE
        if done.any():  # fresh drops and commands for the robots whose episode ended
            q[done], qd[done], h[done] = drops(model, int(done.sum()), z_touch, rng)
            phase[done] = 0
        if args.eval_every and (it + 1) % args.eval_every == 0 and it + 1 < iterations:
            z_eval, cost = evaluate(window, params, q_eval, qd_eval, h_eval, H)
            curve.append((it + 1, cost, height_error(z_eval, h_eval, H)))
        progress.update(it + 1, f"loss {losses[-1]:.4f}, |grad| {norms[-1]:.3g}")

    z_after, cost_after = evaluate(window, params, q_eval, qd_eval, h_eval, H)
    err_after = height_error(z_after, h_eval, H)
    curve.append((iterations, cost_after, err_after))
    k = max(1, min(10, iterations // 4))
    steady = sorted(times[1:])[len(times[1:]) // 2] if len(times) > 1 else times[0]
    r = {
        "iterations": iterations, "batch": B, "horizon": H, "dt": DT, "episode": EPISODE,
        "parameters": n_params, "seconds_compile": t_compile,
        "seconds_per_iteration": steady, "seconds_train": float(np.sum(times)),
        "device": jax.devices()[0].device_kind,
        "loss": np.asarray(losses), "grad_norm": np.asarray(norms),
        "all_finite": bool(np.all(finite)), "finite_count": int(np.sum(finite)),
        "loss_first": float(np.mean(losses[:k])), "loss_last": float(np.mean(losses[-k:])),
        "eval_cost_before": cost_before, "eval_cost_after": cost_after,
        "height_error_before": err_before, "height_error_after": err_after,
        "eval_curve": np.asarray(curve), "z_before": z_before, "z_after": z_after, "h_eval": h_eval,
    }
    print(f"{iterations} Adam steps of {B} robots x {H} steps: median {steady:.2f} s a step "
          f"(compilation {t_compile:.1f} s apart), {r['device']}; gradients finite at "
          f"{r['finite_count']}/{iterations} steps, |grad| {np.min(norms):.3g}-"
          f"{np.max(norms):.3g}")
    print(f"training loss (mean of the first/last {k} steps): {r['loss_first']:.4f} -> "
          f"{r['loss_last']:.4f}")
    print(f"held-out episodes: cost {cost_before:.4f} -> {cost_after:.4f}; base height RMS "
          f"error over the last {LATE:g} s {100 * err_before:.2f} cm -> {100 * err_after:.2f} cm")
    paths = plot(r, args.out, dpi=100 if args.quick else 110) if args.plot else []
    for path in paths:
        print("wrote", path)
    return r, paths


def plot(r, outdir, dpi):
    """The learning curves; the held-out robots' base heights before and after training."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    paths = []
    it = np.arange(1, r["iterations"] + 1)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    axes[0].plot(it, r["loss"], lw=0.8, color="C0", label="window loss (batch mean)")
    n = max(1, min(EPISODE * 4, len(it) // 5))
    if len(it) >= n:
        smooth = np.convolve(r["loss"], np.ones(n) / n, mode="valid")
        axes[0].plot(it[n - 1:], smooth, lw=1.8, color="C1", label=f"mean of {n}")
    c = r["eval_curve"]
    axes[0].plot(c[:, 0], c[:, 1], "o-", color="k", lw=1.2, ms=4,
                 label=f"held-out episodes ({len(r['h_eval'])} robots, 0.5 s)")
    axes[0].set_yscale("log")
    axes[0].set_xlabel("Adam step")
    axes[0].set_ylabel("mean step cost")
    axes[0].set_title(f"training loss: {r['batch']} robots x {r['horizon']} steps per step",
                      fontsize=10)
    axes[0].legend(fontsize=8)
    axes[1].plot(c[:, 0], 100 * c[:, 2], "o-", color="k", lw=1.2, ms=4)
    axes[1].set_ylim(bottom=0)
    axes[1].set_xlabel("Adam step")
    axes[1].set_ylabel("base height RMS error (cm)")
    axes[1].set_title(f"held-out robots, the episodes' last {LATE:g} s: "
                      f"{100 * c[0, 2]:.2f} -> {100 * c[-1, 2]:.2f} cm", fontsize=10)
    axes[2].plot(it, r["grad_norm"], lw=0.8, color="C2")
    axes[2].axhline(CLIP, color="k", ls=":", lw=1, label=f"clipped to {CLIP:g}")
    axes[2].set_yscale("log")
    axes[2].set_xlabel("Adam step")
    axes[2].set_ylabel("gradient norm (before clipping)")
    axes[2].set_title(f"finite at {r['finite_count']}/{r['iterations']} steps", fontsize=10)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    paths.append(os.path.join(outdir, "apg_quadruped_loss.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    t = DT * np.arange(r["z_before"].shape[1])
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3), sharey=True)
    show = np.argsort(r["h_eval"])[np.linspace(0, len(r["h_eval"]) - 1, 6).astype(int)]
    for ax, z, title, err in ((axes[0], r["z_before"], "untrained (standing pose)",
                               r["height_error_before"]),
                              (axes[1], r["z_after"], "trained", r["height_error_after"])):
        for c, i in enumerate(show):
            ax.plot(t, 100 * z[i], color=f"C{c}", lw=1.2)
            ax.axhline(100 * r["h_eval"][i], color=f"C{c}", ls=":", lw=1)
        ax.axvspan(t[-1] - LATE, t[-1], color="0.9", zorder=-1)
        ax.set_xlabel("time (s)")
        ax.set_title(f"{title}: height RMS error in the last {LATE:g} s (shaded), "
                     f"{len(r['h_eval'])} robots: {100 * err:.1f} cm", fontsize=9)
    axes[0].set_ylabel("base height (cm); dotted: commanded")
    fig.tight_layout()
    paths.append(os.path.join(outdir, "apg_quadruped_height.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)
    return paths


if __name__ == "__main__":
    main()
