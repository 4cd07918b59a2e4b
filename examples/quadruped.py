"""Thousands of Go1 quadrupeds dropped on the ground, standing, then trotting forward: MuJoCo's
contact dynamics (``jaxdyn.load_scene``, ``jaxdyn.rollout(..., world=...)``) in one
``jax.jit(jax.vmap(rollout))`` over the robots.

    python examples/quadruped.py           # 4096 robots, 1 s standing + 1.5 s trotting
                                           # (about 11 min on 2 CPU cores), PNGs in
                                           # examples/figures/
    python examples/quadruped.py --quick   # what make test runs (16 robots, 0.5 s + 0.8 s);
                                           # PNGs in out/examples/ (ignored by git)
    python examples/quadruped.py --robots 8192 --trot 3   # more robots, a longer walk
    python examples/quadruped.py --quick --out /tmp/go1   # --out chooses the folder either way

The scene: Go1 (``go1_description/urdf/go1.urdf``, floating base, 18 dof, 13.1 kg) with its
URDF ``<collision>`` geometry (boxes, cylinders, the four foot spheres of radius 2 cm) on a
ground plane, MuJoCo's default contact parameters (friction 1, pyramidal cone, Newton solver),
the URDF's joint limits and friction loss (0.2 N m), float32, ``dt = 0.002`` (MuJoCo's
default step) and at most ``MAX_CONTACTS`` contacts, the deepest, with constraint rows (exact
while no more touch: a standing or trotting Go1 touches with its four feet).

Each robot starts at rest a little above the ground (the feet 0.5-4 cm up), its base tilted by
up to 3 degrees in roll and pitch and its joints off the standing pose by up to 0.05 rad
(seeded). A joint PD controller, ``tau = clip(kp (q* - q) - kd qd, -tau_max, tau_max)`` with
``kp = KP``, ``kd = KD`` and the URDF's ``<limit effort>`` (23.7 N m hip and thigh, 35.55 N m
calf), applied at every step (``rollout(controller=...)``), holds the standing pose ``q*`` =
(hip 0, thigh 0.9, calf -1.8 rad) for the stance phase, then follows an open-loop trot:
diagonal legs (FR + RL, FL + RR) in phase, the two pairs in antiphase, period ``PERIOD``; per
leg of phase ``phi``, thigh ``0.9 + SWING cos(phi)`` (the foot swings forward while
``sin(phi) > 0``, pushes back on the ground otherwise) and calf ``-1.8 - LIFT max(sin(phi),
0)`` (the foot lifts during the swing), the amplitudes ramped in over the first period. The
targets are one (T, 12) array, the same for every robot: the robots differ only by their
initial states, which the gait forgets (the spread of the distances walked is millimetres).

The standing pose the robots should reach is predicted from statics, not from the simulation
(``standing_pose``): the base height, roll and pitch, the joint angles (the PD sag ``tau /
kp``) and vertical foot forces that put the four foot spheres on the ground and balance the
base and every joint against gravity (``gravity_forces``, ``frame_jacobian``), by
Gauss-Newton. Vertical, because MuJoCo's soft friction lets a foot creep (a few mm/s, the slip
figure) while it carries a tangential force, until none is left. The simulated bases settle
1-3 mm below it (the soft contacts' penetration). A robot "stands" at the end of the stance
phase when its base is within ``STAND_BAND`` of that height and upright (body z axis within
10 degrees of vertical); it "walks" at the end when it has not fallen (base above
``FALLEN_HEIGHT`` and its z axis within 45 degrees of vertical).

For robot 0 the script replays the trajectory through ``jaxdyn.world_forward`` (a ``vmap``
over time, the PD torques of each step) for the contact forces (``contact_forces()``,
MuJoCo's ``mj_contactForce``): each foot's normal force is the sum over the active contact
slots of its geom; and the slip, the speed along the ground of the foot's material point at
its contact (``frame_velocity`` of the foot frame, world axes, moved to the contact point)
while the foot touches.

The robots run in batches of ``--batch`` (512) through one compiled function (compiled once,
ahead of time, for the batch shape); each rollout warm-starts its constraint solves from the
previous step (MuJoCo's ``qacc_warmstart``). The time per world-step is the batches' wall
time over ``N T``.

The full run (2026-12-22, a 2-core Intel Xeon, jax 0.10.2, float32): compiled in 17.9 s; 4096
robots x 1250 steps in 599 s, 117 us per world-step; all robots standing at the end of the
stance (bases 26.4-26.5 cm, the statics' 26.5 cm) and all trotting at the end, 0.711 +- 0.001
m forward in 1.5 s (0.47 m/s); robot 0's feet carried 1.001 m g over the stance's last 0.2 s,
with peaks of 87-126 N (m g = 129 N) in the trot; slip in contact: median 17 mm/s, 95th
percentile 248 mm/s (the figures).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import xml.etree.ElementTree as ET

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

URDF = "go1_description/urdf/go1.urdf"
LEGS = ("FR", "FL", "RR", "RL")
FEET = tuple(f"{leg}_foot" for leg in LEGS)  # frames and sphere geoms of the same names
STAND = (0.0, 0.9, -1.8)  # hip, thigh, calf (rad), every leg
KP, KD = 60.0, 2.0  # N m/rad, N m s/rad
PERIOD, SWING, LIFT = 0.4, 0.35, 0.8  # s; thigh swing and calf lift amplitudes (rad)
PHASE = {"FR": 0.0, "FL": np.pi, "RR": np.pi, "RL": 0.0}  # diagonal pairs in antiphase
DT, MAX_CONTACTS = 0.002, 8
# MuJoCo's Euler step with the joint damping explicit (mjDSBL_EULERDAMP; module notes)
METHOD = "semi_implicit_euler_explicit_damping"
DROP = (0.005, 0.04)  # m, the feet's initial height above the ground
TILT, JOINT_NOISE = np.deg2rad(3.0), 0.05  # rad, the largest initial roll/pitch, joint offset
STAND_BAND, FALLEN_HEIGHT = 0.015, 0.15  # m
UPRIGHT_STAND, UPRIGHT_WALK = np.cos(np.deg2rad(10.0)), np.cos(np.deg2rad(45.0))
G = 9.81  # m/s^2


def effort_limits(path, model):
    """The URDF's ``<limit effort>`` (N m) of the actuated joints, in the model's order (12,)."""
    effort = {j.get("name"): float(j.find("limit").get("effort"))
              for j in ET.parse(path).getroot().iter("joint") if j.find("limit") is not None}
    return np.array([effort[name] for name in model.joint_names[1:]])


def pd_controller(tau_max):
    """``tau(q, qd, q*)`` (nv,): the joint PD law, clipped; no force on the base."""
    tau_max = np.asarray(tau_max, np.float32)

    def pd(q, qd, q_target):
        tau = jnp.clip(KP * (q_target - q[7:]) - KD * qd[6:], -tau_max, tau_max)
        return jnp.concatenate([jnp.zeros(6, tau.dtype), tau])

    return pd


def base_quaternion(roll, pitch):
    """The quaternion (w, x, y, z) of ``R_x(roll) R_y(pitch)`` (..., 4)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([cr * cp, sr * cp, cr * sp, sr * sp], axis=-1)


def standing_pose(model, radius, iterations=20):
    """The statics' standing pose under the PD law (nq,), not the simulation's: the base
    height, roll and pitch, the 12 joint angles and 4 vertical foot forces ``f`` (19 unknowns)
    that put the foot spheres on the ground, balance the base (``Jz[:, :6]^T f = g[:6]``,
    ``Jz`` the feet's world-z Jacobian rows) and the joints (``kp (q* - q) = g[6:] - Jz[:,
    6:]^T f``), by Gauss-Newton. Vertical forces: the feet's tangential forces relax to zero
    as the soft contacts creep."""
    stand = jnp.asarray(np.tile(STAND, 4), model.dtype)
    feet = [model.frame_names.index(f) for f in FEET]

    def configuration(x):
        c, s = jnp.cos(x[1:3] / 2), jnp.sin(x[1:3] / 2)  # R_x(roll) R_y(pitch)
        quat = jnp.stack([c[0] * c[1], s[0] * c[1], c[0] * s[1], s[0] * s[1]])
        return jnp.concatenate([jnp.zeros(2, x.dtype), x[:1], quat, x[3:15]])

    def residual(x):
        q, f = configuration(x), x[15:]
        _, p = jaxdyn.frame_poses(model, q)
        g = jaxdyn.gravity_forces(model, q)
        Jz = jnp.stack([jaxdyn.frame_jacobian(model, q, name)[5] for name in FEET])
        return jnp.concatenate([p[jnp.asarray(feet), 2] - radius, g[:6] - Jz[:, :6].T @ f,
                                KP * (stand - x[3:15]) - g[6:] + Jz[:, 6:].T @ f])

    step = jax.jit(lambda x: (residual(x), jax.jacfwd(residual)(x)))
    weight = float(jaxdyn.total_mass(model)) * G
    x = np.concatenate([[0.28, 0.0, 0.0], np.asarray(stand), np.full(4, weight / 4)])
    for _ in range(iterations):
        r, J = (np.asarray(a, np.float64) for a in step(jnp.asarray(x, model.dtype)))
        x = x - np.linalg.lstsq(J, r, rcond=None)[0]
    return np.asarray(configuration(jnp.asarray(x, model.dtype)), np.float64)


def targets(steps_stance, steps_trot, dt):
    """The PD targets (T, 12): the standing pose, then the trot (module notes)."""
    t = dt * np.arange(steps_trot)
    ramp = np.clip(t / PERIOD, 0.0, 1.0)
    q_target = np.tile(np.tile(STAND, 4), (steps_stance + steps_trot, 1))
    for k, leg in enumerate(LEGS):
        phi = 2 * np.pi * t / PERIOD + PHASE[leg]
        q_target[steps_stance:, 3 * k + 1] += ramp * SWING * np.cos(phi)
        q_target[steps_stance:, 3 * k + 2] -= ramp * LIFT * np.maximum(np.sin(phi), 0.0)
    return q_target.astype(np.float32)


def initial_states(model, n, height_touch, seed):
    """n configurations (n, nq): dropped from ``DROP`` above touching, tilted, joints off."""
    rng = np.random.default_rng(seed)
    q0 = np.zeros((n, model.nq))
    q0[:, 2] = height_touch + rng.uniform(*DROP, n)
    q0[:, 3:7] = base_quaternion(*rng.uniform(-TILT, TILT, (2, n)))
    q0[:, 7:] = np.tile(STAND, 4) + rng.uniform(-JOINT_NOISE, JOINT_NOISE, (n, 12))
    return q0.astype(np.float32)


def body_z_up(quat):
    """The z component of the body's z axis in the world (..., ): 1 upright, -1 upside down."""
    x, y = quat[..., 1], quat[..., 2]
    return 1.0 - 2.0 * (x * x + y * y)


def simulate(model, world, q0, q_target, pd, batch):
    """Roll every robot out, ``batch`` at a time through one compiled ``vmap(rollout)``: the
    base poses (N, T + 1, 7), the first robot's full (q, qd), the compile and run times (s)."""
    n, nv = q0.shape[0], model.nv
    roll = jax.jit(jax.vmap(
        lambda q, u: jaxdyn.rollout(model, q, jnp.zeros(nv, q.dtype), u, DT, METHOD,
                                    world=world, controller=pd), in_axes=(0, None)))
    batch = min(batch, n)
    u = jnp.asarray(q_target)
    t0 = time.perf_counter()
    compiled = roll.lower(jax.ShapeDtypeStruct((batch, model.nq), q0.dtype), u).compile()
    t_compile = time.perf_counter() - t0
    starts = range(0, n, batch)
    progress = Progress(len(starts), "batch of robots")
    base, first = [], None
    t0 = time.perf_counter()
    for i, start in enumerate(starts):
        rows = q0[start:start + batch]
        padded = np.concatenate([rows, np.repeat(rows[-1:], batch - len(rows), axis=0)])
        q, qd = compiled(jnp.asarray(padded), u)
        q = np.asarray(q)
        base.append(q[:len(rows), :, :7])
        if first is None:
            first = (q[0], np.asarray(qd)[0])
        progress.update(i + 1, f"{start + len(rows)} robots")
    t_run = time.perf_counter() - t0
    return np.concatenate(base), first, t_compile, t_run


def feet_contact(model, world, q, qd, q_target, pd):
    """One robot's feet over its trajectory (states 0..T-1): normal force (T, 4) (N), in
    contact (T, 4), slip speed of the contact point along the ground (T, 4) (m/s), and the
    normal force of every active contact (T,) (N)."""
    geoms = [world.geoms.index(f) for f in FEET]
    feet = [model.frame_names.index(f) for f in FEET]

    def at(q, qd, q_star):
        out = jaxdyn.world_forward(model, world, q, qd, pd(q, qd, q_star))
        c, f_n = out.contact, out.contact_forces()[:, 0]
        _, p = jaxdyn.frame_poses(model, q)
        force, touch, slip = [], [], []
        for g, frame, name in zip(geoms, feet, FEET):
            mine = c.active & ((c.geom1 == g) | (c.geom2 == g))
            force.append(jnp.sum(jnp.where(mine, f_n, 0.0)))
            touch.append(jnp.any(mine))
            point = jnp.sum(jnp.where(mine[:, None], c.pos, 0.0), 0) / jnp.maximum(
                jnp.sum(mine), 1)  # the contact point (the mean of the foot's slots)
            V = jaxdyn.frame_velocity(model, q, qd, name, reference="local_world_aligned")
            v = V[3:] + jnp.cross(V[:3], point - p[frame])  # the material point's velocity
            slip.append(jnp.linalg.norm(v[:2]))  # along the ground (normal +z)
        total = jnp.sum(jnp.where(c.active, f_n, 0.0))
        return jnp.stack(force), jnp.stack(touch), jnp.stack(slip), total

    return [np.asarray(x) for x in jax.jit(jax.vmap(at))(
        jnp.asarray(q[:-1]), jnp.asarray(qd[:-1]), jnp.asarray(q_target))]


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="16 robots, 0.5 s + 0.8 s")
    p.add_argument("--robots", type=int, default=None, help="number of robots (default 4096)")
    p.add_argument("--stance", type=float, default=None, help="standing time (s)")
    p.add_argument("--trot", type=float, default=None, help="trotting time (s)")
    p.add_argument("--batch", type=int, default=512, help="robots per compiled call")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None,
                   help="folder of the PNGs (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--no-plot", dest="plot", action="store_false")
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    return args


def main(argv=None):
    args = parse_args(argv)
    n = args.robots or (16 if args.quick else 4096)
    stance = args.stance or (0.5 if args.quick else 1.0)
    trot = args.trot or (0.8 if args.quick else 1.5)
    k_switch, k_trot = int(round(stance / DT)), int(round(trot / DT))
    T = k_switch + k_trot

    path = jaxdyn.robots.example_robot_data_path(URDF)
    model, world = jaxdyn.load_scene(path, floating_base=True, ground=True,
                                     self_collisions=False, dtype=np.float32)
    world = world.with_options(max_contacts=MAX_CONTACTS, timestep=DT)
    radius = float(world.geoms.size[world.geoms.index(FEET[0])][0])
    tau_max = effort_limits(path, model)
    pd = pd_controller(tau_max)
    weight = float(jaxdyn.total_mass(model)) * G
    q_stand = standing_pose(model, radius)
    z_stand = float(q_stand[2])
    q_touch = np.zeros(model.nq)
    q_touch[3], q_touch[7:] = 1.0, np.tile(STAND, 4)
    _, p = jaxdyn.frame_poses(model, jnp.asarray(q_touch, model.dtype))
    z_touch = radius - float(np.asarray(p)[model.frame_names.index(FEET[0]), 2])
    q0 = initial_states(model, n, z_touch, args.seed)
    q_target = targets(k_switch, k_trot, DT)

    print(f"{n} Go1 robots, {T} steps of {DT} s ({stance:g} s standing, {trot:g} s trotting), "
          f"batches of {min(args.batch, n)}; compiling ...", flush=True)
    base, (q_one, qd_one), t_compile, t_run = simulate(model, world, q0, q_target, pd,
                                                        args.batch)
    print(f"compiled in {t_compile:.1f} s; simulated in {t_run:.1f} s", flush=True)
    t0 = time.perf_counter()
    force, touch, slip, total = feet_contact(model, world, q_one, qd_one, q_target, pd)
    t_replay = time.perf_counter() - t0

    z, x, up = base[..., 2], base[..., 0], body_z_up(base[..., 3:7])
    standing = (np.abs(z[:, k_switch] - z_stand) < STAND_BAND) & (up[:, k_switch] > UPRIGHT_STAND)
    walking = (z[:, -1] > FALLEN_HEIGHT) & (up[:, -1] > UPRIGHT_WALK)
    distance = x[:, -1] - x[:, k_switch]
    late = slice(k_switch - int(round(0.2 / DT)), k_switch)  # the stance's last 0.2 s
    steady = touch[k_switch + int(round(PERIOD / DT)):]  # the trot after its ramp
    r = {
        "robots": n, "steps": T, "dt": DT, "stance_s": stance, "trot_s": trot,
        "batch": min(args.batch, n), "seconds_compile": t_compile, "seconds_run": t_run,
        "seconds_replay": t_replay, "us_per_world_step": 1e6 * t_run / (n * T),
        "device": jax.devices()[0].device_kind,
        "mass": weight / G, "z_stand_predicted": z_stand, "z_touch": z_touch,
        "z_end_stance": z[:, k_switch], "up_end_stance": up[:, k_switch],
        "up_stand_predicted": float(body_z_up(q_stand[3:7])),
        "joint_error_end_stance": float(np.abs(q_one[k_switch, 7:] - q_stand[7:]).max()),
        "standing_fraction": float(standing.mean()), "walking_fraction": float(walking.mean()),
        "distance": distance, "distance_mean": float(distance.mean()),
        "distance_std": float(distance.std()), "distance_min": float(distance.min()),
        "distance_max": float(distance.max()),
        "distance_mean_walking": float(distance[walking].mean()) if walking.any() else 0.0,
        "lateral_drift_mean": float(np.mean(base[:, -1, 1] - base[:, k_switch, 1])),
        "z_trot_mean": float(z[walking, k_switch:].mean()) if walking.any() else 0.0,
        "feet_force_peak": dict(zip(FEET, force.max(0).tolist())),
        "stance_force_ratio": float(force[late].sum(1).mean() / weight),
        "stance_total_force_ratio": float(total[late].mean() / weight),
        "stance_feet_touching": float(touch[late].all(1).mean()),
        "trot_duty": dict(zip(FEET, steady.mean(0).tolist())),
        "slip_median": float(np.median(slip[touch])) if touch.any() else 0.0,
        "slip_p95": float(np.percentile(slip[touch], 95)) if touch.any() else 0.0,
        "weight": weight,
    }
    print(f"time per world-step {r['us_per_world_step']:.1f} us ({n} robots x {T} steps in "
          f"{t_run:.1f} s; compilation {t_compile:.1f} s apart; one robot's contact replay "
          f"{t_replay:.1f} s), {r['device']}")
    print(f"standing at the end of the stance: {100 * r['standing_fraction']:.1f} % (base within "
          f"{100 * STAND_BAND:g} cm of the statics' {100 * z_stand:.1f} cm: "
          f"{100 * z[:, k_switch].min():.1f}-{100 * z[:, k_switch].max():.1f} cm)")
    print(f"walking at the end: {100 * r['walking_fraction']:.1f} % (base above "
          f"{100 * FALLEN_HEIGHT:g} cm, z axis within 45 deg of vertical)")
    print(f"forward distance in {trot:g} s of trot: {r['distance_mean']:.3f} +- "
          f"{r['distance_std']:.3f} m (min {r['distance_min']:.3f}, max "
          f"{r['distance_max']:.3f}; {r['distance_mean'] / trot:.2f} m/s), lateral drift "
          f"{r['lateral_drift_mean']:.3f} m")
    print("robot 0: feet normal force peaks "
          + ", ".join(f"{f} {v:.0f} N" for f, v in r["feet_force_peak"].items())
          + f" (weight {weight:.0f} N); last 0.2 s of the stance: feet "
          f"{r['stance_force_ratio']:.3f} m g, all contacts {r['stance_total_force_ratio']:.3f}"
          f" m g; slip in contact median {1e3 * r['slip_median']:.1f} mm/s, 95 % "
          f"{1e3 * r['slip_p95']:.0f} mm/s")
    paths = plot(r, z, x, force, touch, slip, k_switch, args.out,
                 dpi=100 if args.quick else 110) if args.plot else []
    for path in paths:
        print("wrote", path)
    return r, paths


def plot(r, z, x, force, touch, slip, k_switch, outdir, dpi):
    """Base height and forward position over the robots; robot 0's feet forces and slip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    t = DT * np.arange(z.shape[1])
    t_switch = DT * k_switch
    paths = []

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3))
    for ax, y, label in ((axes[0], z, "base height (m)"),
                         (axes[1], x - x[:, :1], "base forward position x - x0 (m)")):
        ax.fill_between(t, y.min(0), y.max(0), color="C0", alpha=0.25, label="min-max")
        ax.plot(t, y.mean(0), color="C0", lw=1.5, label="mean")
        ax.plot(t, y[0], color="C1", lw=0.8, label="robot 0")
        ax.axvline(t_switch, color="0.3", ls="--", lw=1, label="stance -> trot")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(label)
    axes[0].axhline(r["z_stand_predicted"], color="k", ls=":", lw=0.8,
                    label="standing height (statics)")
    axes[0].axhline(FALLEN_HEIGHT, color="C3", ls=":", lw=0.8, label="fallen below")
    axes[0].set_title(f"{r['robots']} Go1 robots: base height", fontsize=10)
    axes[1].set_title(f"forward position: {r['distance_mean']:.2f} +- {r['distance_std']:.2f} m"
                      f" in the trot", fontsize=10)
    axes[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    paths.append(os.path.join(outdir, "quadruped_base.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    ts = t[:-1]
    fig, axes = plt.subplots(4, 1, figsize=(10, 7), sharex=True)
    for ax, name, f in zip(axes, FEET, force.T):
        ax.plot(ts, f, color="C0", lw=0.8)
        ax.axhline(r["weight"] / 4, color="k", ls=":", lw=0.8)
        ax.axvline(t_switch, color="0.3", ls="--", lw=1)
        ax.set_ylabel(f"{name} (N)", fontsize=8)
    axes[0].set_title(f"robot 0: feet normal contact forces (dotted: m g / 4 = "
                      f"{r['weight'] / 4:.1f} N; dashed: stance -> trot)", fontsize=10)
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    paths.append(os.path.join(outdir, "quadruped_forces.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 4))
    for k, name in enumerate(FEET):
        ax.plot(ts, np.where(touch[:, k], 1e3 * slip[:, k], np.nan), lw=0.8, color=f"C{k}",
                label=name)
    ax.axvline(t_switch, color="0.3", ls="--", lw=1, label="stance -> trot")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("slip speed in contact (mm/s)")
    ax.set_title("robot 0: speed of each foot's contact point along the ground, while it "
                 "touches", fontsize=10)
    ax.legend(fontsize=8, ncol=5)
    fig.tight_layout()
    paths.append(os.path.join(outdir, "quadruped_slip.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)
    return paths


if __name__ == "__main__":
    main()
