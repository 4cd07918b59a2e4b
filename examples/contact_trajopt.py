"""Contact-implicit trajectory optimisation: a one-legged planar hopper gets from the floor
onto a box by gradient descent on its torque sequence through ``jaxdyn.rollout(...,
world=world)``. No contact is scheduled: when the foot leaves the floor, touches the box and
where, comes out of MuJoCo's contact dynamics and the optimiser.

    python examples/contact_trajopt.py           # 32 initial guesses, 600 Adam steps, then
                                                 # the problem with no margin and with
                                                 # MuJoCo's default solimp (300 steps each)
                                                 # to compare; PNGs in examples/figures/
    python examples/contact_trajopt.py --quick   # what make test runs (8 guesses, 250
                                                 # steps, one problem); PNGs in out/examples/
    python examples/contact_trajopt.py --margin 0 --candidates 64 --out /tmp/hop

The robot (MJCF text below, ``jaxdyn.load_scene(mujoco.MjModel.from_xml_string(...))``,
float32): a 3 kg torso on two slide joints (x forward, z up: it translates, it does not
pitch), a hip and a knee hinge (pitch axis; limits +-70 deg and -150 to -10 deg; joint
damping 2 N m s/rad), a thigh and a shin of 25 cm and a foot sphere of radius 2.5 cm, 3.85 kg
in all. Only the foot collides: with the floor and with a box 10 cm high whose top spans
x = 0.12-0.52 m (friction 1, solref (0.02, 1), pyramidal cone). The torso's and the leg's
capsules have no collision.

The hopper starts at rest on the floor at x = 0 in the standing pose (hip 0.6, knee -1.2
rad). The unknowns are the torque sequence of the hip and the knee: ``K = 33`` knots each,
every 25 ms, interpolated linearly to the ``dt = 5 ms`` steps of a 0.8 s horizon (single
shooting, 66 numbers). The joints get ``tau = 30 tanh((u + kp (q_stand - q)) / 30)`` N m: the
knots' torque ``u`` plus a fixed spring ``kp = 20`` N m/rad toward the standing pose (with the
joints' damping, a low-gain PD stabiliser; it pulls toward the standing pose throughout, the
jump included), saturated smoothly at 30 N m. The loss, averaged over the last ``REST =
0.2 s``: ``((x - 0.30) / 5 cm)^2 + ((z - z_goal) / 5 cm)^2 + 0.1 |qd|^2 + 10 |q_joints -
q_stand|^2`` (stand still at the standing pose on the box, 10 cm above the start), plus
``1e-3 mean(u^2)``. Nothing in it says when or where to touch.

The landscape has local minima (the commonest: the foot pushed against the box's side), so
``CANDIDATES`` initial guesses are optimised at once, one ``jax.vmap`` of the gradient: the
static torques (the hopper stands still) and the same plus smooth random torques (``PERTURB``
= 5 N m at knots 100 ms apart, seeded). Adam (written here) at learning rate 1 N m, decayed
along a half cosine to 0.1 N m, on every guess; the best final loss is kept. The gradient is
``jax.grad`` through the rollout and the contact solves' implicit derivatives.

What the gradients needed (measured on this problem while writing it):

* The damping inside the integrator. With the D term in the controller (explicit), the leg
  in flight, lighter than on the ground, chattered at the step rate (torques alternating
  +-30 N m) and single shooting found only local minima; as the joints' damping, MuJoCo's
  Euler step integrates it implicitly.
* A softer onset of contact. MuJoCo's default ``solimp = (0.9, 0.95, 0.001, 0.5, 2)`` makes a
  contact take about 90 % of its load in the step it becomes active, so the dynamics jump at
  ``dist = margin``: central differences (float64) of a 10-step rollout started at that
  boundary disagreed with the (one-sided) derivative by a factor of 300, while they agreed to
  1e-6 elsewhere. The foot has ``solimp = (0.0001, 0.95, 0.005, 0.5, 2)``; MuJoCo mixes a pair's
  solimp as the mean of its geoms' (equal ``solmix``), so the foot's contacts get (0.45,
  0.95, 0.003, 0.5, 2): about 45 % at the onset, rising over 3 mm. (Setting it on every
  geom, an onset at zero, was tried once with a single initial guess, which stuck at the
  box's side; it was not compared further.) The start and goal states put the foot ``SINK`` =
  4 mm inside the margin, near where the weight is carried.
* MuJoCo's ``margin`` (5 mm on the foot): the contacts act from 5 mm away, so a gradient sees
  a contact just before it touches. The full run solves the problem again with no margin
  and with MuJoCo's default ``solimp`` (the numbers below).
* Not multiple shooting, as it turned out: Levenberg-Marquardt on penalised defects (16
  segments of 50 ms, their start states unknowns too, Jacobians by ``jax.jvp`` per segment)
  was tried first and stalled in infeasible minima (defects of 0.04 m/s a segment, spread
  along the horizon) from an arc-shaped initial guess and from standing still.

For the figures the optimised trajectory is replayed through ``jaxdyn.world_forward`` (a
``vmap`` over time) for each contact's normal force (``contact_forces()``), split into the
floor, the box's top, its edge and its side (by the contact normal), and the same torque
function (knots and stabiliser) is replayed at ``dt = 1 ms`` to check that the motion is no
artefact of the 5 ms step.

The full run (2026-12-22, a 2-core Intel Xeon shared with other jobs, jax 0.10.2, CPU, float32),
examples/figures/contact_trajopt_motion.png, contact_trajopt_forces.png and
contact_trajopt_loss.png: compiled in 35-40 s (the gradient of 32 rollouts of 160 steps); 600
Adam steps at a median 0.33-0.42 s each (two runs, the same numbers) for the 32 guesses at once
(a single guess took about 0.11 s a step); every gradient finite. 8 guesses ended with losses
1.96-2.25 and 24 at 4.4-5.6 (single runs that ended there had the foot pressed against the box's
side). The best (guess 28): loss 17.3 -> 1.96. Its foot carries the weight on the floor until
0.595 s (unloading briefly at 0.435-0.44 s), leaves it, brushes the box's side (0.61-0.62,
0.645-0.655 s) and its edge (0.655-0.665, 0.675-0.69 s), passes 5 mm above the near edge, rises
to 11 cm, and lands on the box's top at 0.765 s, 35 ms before the horizon ends: the landing is
still being absorbed then (the top's normal force 110 N at 0.8 s, 1.37 m g on average over the
last 50 ms; speeds up to 2.4 m/s or rad/s in the last 0.2 s), so the loss's "stand still" window
is met by the torso being at the goal while still in the air and landing, not by standing. The
torso ends at (0.305, 0.542) m against the goal (0.30, 0.539), the foot's lowest point at
(0.207, 0.099) m on the top. Its initial guess never touches the box (the floor carries at least
0.58 m g throughout). Replayed at dt = 1 ms, the same torques end with the torso at (0.292,
0.546) m and the foot at (0.211, 0.098) m, on the box. The comparison (the same 32 guesses, 300
steps each): with no margin the best loss was 2.17, the torso ending 5 mm from the goal; with
MuJoCo's default solimp 0.99, 10 mm from it. So on this problem, with 32 guesses at once,
neither the margin nor the softer onset was needed: the lowest loss came with MuJoCo's defaults.
A 1 s horizon with a 0.3 s rest window (16 guesses, 250 steps) found no guess that got onto the
box (best loss 4.73). --quick (8 guesses, 250 steps; what the test runs) takes 2-3 minutes here
(the test: 80-160 s): its best guess (number 4; of 16 guesses it was the only one to reach the box)
lands on the top at 0.705 s, after touching the side and the edge, and ends 4 mm from the goal;
its 1 ms replay ends with the foot on the box's edge (x 0.111 m).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

import jaxdyn

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
if HERE not in sys.path:  # _progress.py, also when the tests load this file by its path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402

HOPPER = """
<mujoco model="planar hopper">
  <default>
    <geom contype="0" conaffinity="0" solimp="{solimp}"/>
    <joint damping="{kd}"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" contype="1" conaffinity="2"/>
    <geom name="box" type="box" pos="{box_x} 0 {box_half_height}"
          size="{box_half_length} 0.5 {box_half_height}" contype="1" conaffinity="2"/>
    <body name="torso">
      <joint name="x" type="slide" axis="1 0 0" damping="0"/>
      <joint name="z" type="slide" axis="0 0 1" damping="0"/>
      <geom name="torso" type="capsule" fromto="-0.1 0 0 0.1 0 0" size="0.04" mass="3"/>
      <body name="thigh">
        <joint name="hip" type="hinge" axis="0 1 0" range="-70 70"/>
        <geom name="thigh" type="capsule" fromto="0 0 0 0 0 -{link}" size="0.02" mass="0.5"/>
        <body name="shin" pos="0 0 -{link}">
          <joint name="knee" type="hinge" axis="0 1 0" range="-150 -10"/>
          <geom name="shin" type="capsule" fromto="0 0 0 0 0 -{link}" size="0.015" mass="0.3"/>
          <geom name="foot" type="sphere" pos="0 0 -{link}" size="{radius}" mass="0.05"
                contype="2" conaffinity="1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""
LINK, RADIUS = 0.25, 0.025  # m
BOX = (0.12, 0.52, 0.10)  # m: the box's top from x, to x; its height
STAND = (0.6, -1.2)  # rad, hip and knee
X_GOAL = 0.30  # m
DT, HORIZON, KNOT_EVERY = 0.005, 0.8, 5  # s, s, steps
TAU_MAX, KP, KD = 30.0, 20.0, 2.0  # N m, N m/rad, N m s/rad (KD: the joints' damping)
REST = 0.2  # s, the end of the horizon the loss scores
POSITION_SCALE = 0.05  # m
LR = 1.0  # N m
MARGIN = 0.005  # m, on the foot
SMOOTH_SOLIMP = (0.0001, 0.95, 0.005, 0.5, 2.0)  # the force rises from zero over 5 mm
MUJOCO_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)  # MuJoCo's default
SINK = 0.004  # m, the start's and the goal's foot inside the margin
FINE = 5  # the check replays at DT / FINE
FLAT = np.deg2rad(10.0)  # a box contact's normal within this of vertical: on the top
CANDIDATES, PERTURB = 32, 5.0  # initial guesses optimised at once; their spread (N m)


def hopper_xml(solimp=SMOOTH_SOLIMP):
    x0, x1, h = BOX
    return HOPPER.format(box_x=(x0 + x1) / 2, box_half_length=(x1 - x0) / 2,
                         box_half_height=h / 2, link=LINK, radius=RADIUS, kd=KD,
                         solimp=" ".join(f"{v:g}" for v in solimp))


def foot_position(q, xp=np):
    """The foot sphere's centre (x, z) (..., 2) from q = (x, z, hip, knee) (..., 4)."""
    x, z, hip, knee = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # a hinge about +y turns the link's (0, 0, -1) into (-sin a, 0, -cos a)
    return xp.stack([x - LINK * (xp.sin(hip) + xp.sin(hip + knee)),
                     z - LINK * (xp.cos(hip) + xp.cos(hip + knee))], axis=-1)


def static_torques(model, q):
    """The hip and knee torques (2,) that hold the hopper at rest at ``q`` with its foot on
    the ground carrying the weight vertically: ``g(q) = tau + J^T (0, f)``, ``J`` the foot's
    (x, z) Jacobian, ``g`` the gravity forces (the z slide's row gives f)."""
    q = jnp.asarray(q, model.dtype)
    g = jaxdyn.gravity_forces(model, q)
    J = jax.jacfwd(lambda q: foot_position(q, jnp))(q)
    return np.asarray(g[2:] - J[1, 2:] * g[1])


def knots_to_steps(T, every):
    """The (T, K) matrix that interpolates K = T / every + 1 knots linearly to T steps."""
    K = T // every + 1
    return np.stack([np.interp(np.arange(T) / every, np.arange(K), np.eye(K)[j])
                     for j in range(K)], axis=1).astype(np.float32)


def controller():
    """``tau(q, qd, u)`` (4,): the knots' torque plus the spring toward the standing pose,
    saturated smoothly at ``TAU_MAX``; the slides are not actuated (the joints' damping is
    the model's, integrated implicitly)."""
    stand = jnp.asarray(STAND, jnp.float32)

    def tau(q, qd, u):
        joints = TAU_MAX * jnp.tanh((u + KP * (stand - q[2:])) / TAU_MAX)
        return jnp.concatenate([jnp.zeros(2, joints.dtype), joints])

    return tau


def with_contact(world, margin, solimp):
    """The world with ``margin`` (m) on the foot (a pair's margin is the larger of its two
    geoms': MuJoCo's ``mj_contactParam``) and ``solimp`` (5,) on every geom."""
    g = world.geoms
    return world.replace(geoms=g.replace(
        margin=g.margin.at[g.index("foot")].set(margin),
        solimp=g.solimp.at[g.index("foot")].set(jnp.asarray(solimp, g.solimp.dtype))))


def start_state(margin):
    """At rest in the standing pose, the foot's lowest point ``SINK`` inside the margin."""
    q = np.array([0.0, 0.0, *STAND])
    q[1] = margin - SINK + RADIUS - foot_position(q)[1]
    return q


def make_problem(model, world, T, every, dt):
    """``f(u, margin, solimp) -> ((loss, (q, qd)), dloss/du)`` for the knots u (K, 2)."""
    interp = jnp.asarray(knots_to_steps(T, every))
    tau = controller()
    rest = int(round(REST / dt))
    stand = jnp.asarray(STAND, jnp.float32)
    q_start = jnp.asarray(start_state(0.0), jnp.float32)

    def loss(u, margin, solimp):
        q0 = q_start.at[1].add(margin)
        z_goal = q0[1] + BOX[2]
        qs, qds = jaxdyn.rollout(model, q0, jnp.zeros(model.nv, jnp.float32), interp @ u, dt,
                                 world=with_contact(world, margin, solimp), controller=tau)
        q, qd = qs[-rest:], qds[-rest:]
        scored = (((q[:, 0] - X_GOAL) / POSITION_SCALE) ** 2
                  + ((q[:, 1] - z_goal) / POSITION_SCALE) ** 2
                  + 0.1 * jnp.sum(qd ** 2, 1) + 10.0 * jnp.sum((q[:, 2:] - stand) ** 2, 1))
        return jnp.mean(scored) + 1e-3 * jnp.mean(u ** 2), (qs, qds)

    return jax.value_and_grad(loss, has_aux=True)


def optimise(compiled, u0, margin, solimp, iterations, label):
    """Adam on every candidate of the batch u0 (N, K, 2) at once; returns the knots (N, K,
    2), the losses (iterations + 1, N) (the last: the final knots'), the gradient norms
    (iterations, N), whether every gradient was finite, the median seconds per step, and the
    first and last trajectories (N, T + 1, ...)."""
    u = jnp.asarray(u0, jnp.float32)
    margin, solimp = jnp.float32(margin), jnp.asarray(solimp, jnp.float32)
    m, v = jnp.zeros_like(u), jnp.zeros_like(u)
    losses, norms, finite, times = [], [], [], []
    first = None
    progress = Progress(iterations, f"Adam step ({label})")
    for it in range(1, iterations + 1):
        t0 = time.perf_counter()
        (loss, traj), g = compiled(u, margin, solimp)
        if first is None:
            first = [np.asarray(x) for x in traj]
        lr = LR * (0.1 + 0.45 * (1.0 + np.cos(np.pi * (it - 1) / max(iterations - 1, 1))))
        m = (0.9 * m + 0.1 * g).astype(jnp.float32)  # float32 also with jax_enable_x64
        v = (0.999 * v + 0.001 * g * g).astype(jnp.float32)
        u = (u - lr * (m / (1 - 0.9 ** it)) / (jnp.sqrt(v / (1 - 0.999 ** it)) + 1e-8)).astype(
            jnp.float32)
        g = np.asarray(g).reshape(len(g), -1)
        times.append(time.perf_counter() - t0)
        losses.append(np.asarray(loss))
        norms.append(np.linalg.norm(g, axis=1))
        finite.append(bool(np.all(np.isfinite(g))))
        progress.update(it, f"loss best {losses[-1].min():.4g}, median "
                            f"{np.median(losses[-1]):.4g}; |grad| {np.median(norms[-1]):.3g}")
    (loss, traj), _ = compiled(u, margin, solimp)
    losses.append(np.asarray(loss))
    return (np.asarray(u), np.asarray(losses), np.asarray(norms), bool(np.all(finite)),
            float(np.median(times[1:])), first, [np.asarray(x) for x in traj])


def candidates(u_static, K, n, seed):
    """n initial knot sequences (n, K, 2): the static torques, and n - 1 of them plus smooth
    random torques (``PERTURB`` N m at knots every 100 ms, interpolated)."""
    rng = np.random.default_rng(seed)
    coarse = rng.normal(0.0, PERTURB, (n, (K - 1) // 4 + 1, 2))
    coarse[0] = 0.0
    W = knots_to_steps(K - 1, 4)
    W = np.concatenate([W, np.eye(W.shape[1])[-1:]], axis=0)  # (K, coarse knots)
    return (np.asarray(u_static)[None, None] + np.einsum("kc,ncj->nkj", W, coarse)).astype(
        np.float32)


def contact_forces(model, world, qs, qds, taus):
    """The foot's normal force (T,) (N) on the floor, on the box's top, on its near edge and
    on its side at every state, told apart by the contact normal (MuJoCo's ``frame[0]``): the
    top's within ``FLAT`` of vertical, the side's of horizontal, the edge's between."""
    floor, box, foot = (world.geoms.index(n) for n in ("floor", "box", "foot"))

    def at(q, qd, tau):
        out = jaxdyn.world_forward(model, world, q, qd, tau)
        c, f_n = out.contact, out.contact_forces()[:, 0]
        pair = lambda other: c.active & (((c.geom1 == other) & (c.geom2 == foot))
                                         | ((c.geom1 == foot) & (c.geom2 == other)))
        n_z = jnp.abs(c.frame[:, 0, 2])
        top, side = n_z > np.cos(FLAT), n_z < np.sin(FLAT)
        on_box = pair(box)
        return tuple(jnp.sum(jnp.where(mask, f_n, 0.0)) for mask in
                     (pair(floor), on_box & top, on_box & ~top & ~side, on_box & side))

    return [np.asarray(x) for x in jax.jit(jax.vmap(at))(qs, qds, taus)]


def phases(force, dt, threshold):
    """The (start, end) times (s) of the runs of steps where ``force > threshold`` (N)."""
    on = np.concatenate([[False], force > threshold, [False]])
    edges = np.flatnonzero(np.diff(on.astype(int)))
    return [(dt * a, dt * b) for a, b in zip(edges[::2], edges[1::2])]


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="8 initial guesses, 250 Adam steps, one problem")
    p.add_argument("--iterations", type=int, default=None, help="Adam steps (default 600)")
    p.add_argument("--margin", type=float, default=MARGIN, help="the foot's margin (m)")
    p.add_argument("--candidates", type=int, default=None,
                   help=f"initial guesses optimised at once (default {CANDIDATES}; --quick 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None,
                   help="folder of the PNGs (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--no-plot", dest="plot", action="store_false")
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    return args


def summary(qs, margin, iterations_result):
    """The end state of a replay against the goal (m)."""
    z_goal = start_state(margin)[1] + BOX[2]
    return {"x_final": float(qs[-1, 0]), "z_final": float(qs[-1, 1]), "z_goal": float(z_goal),
            "position_error": float(np.hypot(qs[-1, 0] - X_GOAL, qs[-1, 1] - z_goal)),
            **iterations_result}


def main(argv=None):
    args = parse_args(argv)
    iterations = args.iterations or (250 if args.quick else 600)
    T = int(round(HORIZON / DT))
    K = T // KNOT_EVERY + 1
    model, world = jaxdyn.load_scene(mujoco.MjModel.from_xml_string(hopper_xml()))
    weight = float(jaxdyn.total_mass(model)) * 9.81
    margin = args.margin
    print(f"planar hopper ({weight / 9.81:.2f} kg), {T} steps of {DT} s, {K} knots x 2 joints;"
          f" margin {1e3 * margin:g} mm; compiling ...", flush=True)
    t0 = time.perf_counter()
    n = args.candidates or (8 if args.quick else CANDIDATES)
    compiled = jax.jit(jax.vmap(make_problem(model, world, T, KNOT_EVERY, DT),
                                in_axes=(0, None, None))).lower(
        jnp.zeros((n, K, 2), jnp.float32), jnp.float32(margin),
        jnp.asarray(SMOOTH_SOLIMP, jnp.float32)).compile()
    t_compile = time.perf_counter() - t0
    print(f"compiled in {t_compile:.1f} s", flush=True)
    u_static = static_torques(model, start_state(margin))
    print(f"static torques (hip, knee): {np.round(u_static, 3)} N m; {n} initial guesses",
          flush=True)

    def solve(m_, solimp, label, iterations=iterations):
        """The batch of initial guesses optimised; the best by its final loss."""
        u0 = candidates(static_torques(model, start_state(m_)), K, n, args.seed)
        res = optimise(compiled, u0, m_, solimp, iterations, label)
        best = int(np.argmin(res[1][-1]))
        return best, u0, res

    best, u0s, (us, losses_all, norms_all, finite, t_step, first_all, (qs_all, qds_all)) = \
        solve(margin, SMOOTH_SOLIMP, f"margin {1e3 * margin:g} mm")
    u, u0, losses, norms = us[best], u0s[best], losses_all[:, best], norms_all[:, best]
    first = [x[best] for x in first_all]
    qs, qds = qs_all[best], qds_all[best]
    variants = {}
    if not args.quick:  # the same problem with no margin, and with MuJoCo's default solimp
        for name, m_, solimp in (("no margin", 0.0, SMOOTH_SOLIMP),
                                 ("MuJoCo's default solimp", margin, MUJOCO_SOLIMP)):
            b, _, res = solve(m_, solimp, name, iterations // 2)
            variants[name] = summary(res[6][0][b], m_, {
                "margin": m_, "solimp": solimp, "loss": res[1][:, b],
                "loss_last": float(res[1][-1, b]), "final_losses": res[1][-1],
                "all_finite": res[3]})

    # the contact forces along the optimised trajectory and the first one, by world_forward
    w = with_contact(world, margin, SMOOTH_SOLIMP)
    tau = controller()
    interp = knots_to_steps(T, KNOT_EVERY)
    t0 = time.perf_counter()
    taus = jax.vmap(tau)(jnp.asarray(qs[:-1]), jnp.asarray(qds[:-1]), jnp.asarray(interp @ u))
    f_floor, f_top, f_edge, f_side = contact_forces(model, w, jnp.asarray(qs[:-1]),
                                                    jnp.asarray(qds[:-1]), taus)
    taus0 = jax.vmap(tau)(jnp.asarray(first[0][:-1]), jnp.asarray(first[1][:-1]),
                          jnp.asarray(interp @ u0))
    f_floor0, f_top0, f_edge0, f_side0 = contact_forces(
        model, w, jnp.asarray(first[0][:-1]), jnp.asarray(first[1][:-1]), taus0)
    # the same torque function at DT / FINE (the knots interpolated to the fine steps)
    fine = jnp.asarray(knots_to_steps(T * FINE, KNOT_EVERY * FINE) @ u)
    q_fine, _ = jax.jit(lambda u: jaxdyn.rollout(
        model, jnp.asarray(start_state(margin), jnp.float32), jnp.zeros(model.nv, jnp.float32),
        u, DT / FINE, world=w, controller=tau))(fine)
    q_fine = np.asarray(q_fine, np.float64)
    t_replay = time.perf_counter() - t0

    foot = foot_position(qs.astype(np.float64))
    foot_fine = foot_position(q_fine)
    threshold = 0.01 * weight  # N: a contact "carries" above 1 % of the weight
    floor_phases = phases(f_floor, DT, threshold)
    top_phases, side_phases = phases(f_top, DT, threshold), phases(f_side, DT, threshold)
    edge_phases = phases(f_edge, DT, threshold)
    rest = int(round(REST / DT))
    # the foot's height above the box's top where its centre passes over the near edge
    crossing = np.flatnonzero((foot[:-1, 0] < BOX[0]) & (foot[1:, 0] >= BOX[0]))
    clearance = (float(foot[crossing[0] + 1, 1] - RADIUS - BOX[2]) if len(crossing)
                 else float("nan"))
    r = summary(qs, margin, {
        "iterations": iterations, "steps": T, "dt": DT, "knots": K, "margin": margin,
        "seconds_compile": t_compile, "seconds_per_iteration": t_step,
        "seconds_replay": t_replay, "device": jax.devices()[0].device_kind,
        "loss": losses, "grad_norm": norms, "all_finite": finite, "candidates": n,
        "best": best, "final_losses": losses_all[-1],
        "loss_first": float(losses[0]), "loss_last": float(losses[-1]), "x_goal": X_GOAL,
        "z_start": float(qs[0, 1]), "foot_final": foot[-1], "foot_final_fine": foot_fine[-1],
        "x_final_fine": float(q_fine[-1, 0]), "z_final_fine": float(q_fine[-1, 1]),
        "speed_final_max": float(np.abs(qds[-rest:]).max()),
        "torso_apex": float(qs[:, 1].max()), "foot_apex": float(foot[:, 1].max() - RADIUS),
        "edge_clearance": clearance, "floor_phases": floor_phases, "top_phases": top_phases,
        "edge_phases": edge_phases, "side_phases": side_phases, "weight": weight,
        "floor_force_start": float(f_floor[:rest].mean()),
        "floor_force_end": float(f_floor[-rest:].mean()),
        "top_force_end": float(f_top[-rest:].mean()),
        "side_force_end": float(f_side[-rest:].mean()),
        "edge_force_end": float(f_edge[-rest:].mean()),
        "top_force_last": float(f_top[-int(round(0.05 / DT)):].mean()),
        "box_force_initial_max": float(max(f_top0.max(), f_edge0.max(), f_side0.max())),
        "floor_force_initial_min": float(f_floor0.min()),
        "liftoff": floor_phases[-1][1] if floor_phases else float("nan"),
        "first": first, "qs": qs, "qds": qds, "q_fine": q_fine, "u": u,
        "f_floor": f_floor, "f_top": f_top, "f_edge": f_edge, "f_side": f_side,
        "f_floor0": f_floor0,
        "taus": np.asarray(taus), "variants": variants,
    })
    fmt = lambda ph: ", ".join(f"{a:.3f}-{b:.3f} s" for a, b in ph) or "none"
    print(f"{iterations} Adam steps of {n} initial guesses at once: median {1e3 * t_step:.0f} "
          f"ms a step (compilation {t_compile:.1f} s apart), {r['device']}; gradients finite "
          f"at every step: {finite}; final losses {np.round(np.sort(losses_all[-1]), 2)}")
    print(f"the best (guess {best}): loss {r['loss_first']:.4g} -> {r['loss_last']:.4g}")
    print(f"end: torso at ({r['x_final']:.3f}, {r['z_final']:.3f}) m, goal ({X_GOAL}, "
          f"{r['z_goal']:.3f}) (10 cm above the start); foot's lowest point at "
          f"({foot[-1, 0]:.3f}, {foot[-1, 1] - RADIUS:.4f}) m (the box's top: x {BOX[0]}-"
          f"{BOX[1]}, z {BOX[2]}); speeds in the last {REST:g} s up to "
          f"{r['speed_final_max']:.3f} m/s or rad/s")
    print(f"apex: torso {r['torso_apex']:.3f} m, foot's lowest point {r['foot_apex']:.3f} m; "
          f"over the box's near edge the foot is {1e3 * clearance:.0f} mm above its top")
    print(f"foot carrying (> {threshold:.2f} N) on the floor: {fmt(floor_phases)}; on the "
          f"box's top: {fmt(top_phases)}; on its edge: {fmt(edge_phases)}; on its side: "
          f"{fmt(side_phases)}")
    print(f"the last {REST:g} s: the box's top carries {r['top_force_end'] / weight:.3f} m g "
          f"(the last 50 ms: {r['top_force_last'] / weight:.3f} m g), its edge "
          f"{r['edge_force_end'] / weight:.3f} m g, the floor "
          f"{r['floor_force_end'] / weight:.3f} m g; its initial guess: the floor "
          f"carries at least {r['floor_force_initial_min'] / weight:.3f} m g throughout, the box"
          f" {r['box_force_initial_max']:.2f} N at most")
    print(f"replayed at dt = {1e3 * DT / FINE:g} ms: torso ends at ({r['x_final_fine']:.3f}, "
          f"{r['z_final_fine']:.3f}) m, foot's lowest point at ({foot_fine[-1, 0]:.3f}, "
          f"{foot_fine[-1, 1] - RADIUS:.4f}) m")
    for name, c in variants.items():
        print(f"{name}: loss {c['loss'][0]:.4g} -> {c['loss_last']:.4g}, torso ends at "
              f"({c['x_final']:.3f}, {c['z_final']:.3f}) m (goal z {c['z_goal']:.3f}), "
              f"{1e3 * c['position_error']:.0f} mm from the goal; gradients finite: "
              f"{c['all_finite']}")
    paths = plot(r, args.out, dpi=100 if args.quick else 110) if args.plot else []
    for path in paths:
        print("wrote", path)
    return r, paths


def plot(r, outdir, dpi):
    """The motion (stick figures, heights), the contact forces and torques, the loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    paths = []
    qs, first = r["qs"].astype(np.float64), r["first"][0].astype(np.float64)
    t = DT * np.arange(len(qs))
    x0, x1, h = BOX
    foot = foot_position(qs)

    fig, axes = plt.subplots(2, 1, figsize=(11, 8), gridspec_kw={"height_ratios": [1.2, 1]})
    ax = axes[0]
    ax.fill_between([x0, x1], 0, h, color="0.75", label="box")
    ax.axhline(0, color="k", lw=1)
    cmap = plt.get_cmap("viridis")
    for k in range(0, len(qs), 8):
        x, z, hip, knee = qs[k]
        kx, kz = x - LINK * np.sin(hip), z - LINK * np.cos(hip)
        fx, fz = foot[k]
        color = cmap(k / (len(qs) - 1))
        ax.plot([x, kx, fx], [z, kz, fz], "-", color=color, lw=1.2)
        ax.plot([x], [z], "s", color=color, ms=4)
    ax.plot(foot[:, 0], foot[:, 1] - RADIUS, color="C3", lw=1, label="foot (lowest point)")
    ax.plot(qs[:, 0], qs[:, 1], color="k", lw=0.8, ls=":", label="torso")
    ax.plot([X_GOAL], [r["z_goal"]], "x", color="k", ms=8, label="goal (torso)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_title(f"the optimised motion, every {8 * DT * 1e3:.0f} ms (colour: time, 0 -> "
                 f"{t[-1]:g} s)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1]
    ax.plot(t, qs[:, 1], color="k", label="torso height")
    ax.plot(t, first[:, 1], color="k", ls=":", label="torso height, its initial guess")
    ax.plot(t, foot[:, 1] - RADIUS, color="C3", label="foot's lowest point")
    ax.plot(t, qs[:, 0], color="C0", label="torso x")
    ax.axhline(h, color="0.5", ls="--", lw=0.8, label="box top")
    for phases_, color in ((r["floor_phases"], "C1"), (r["top_phases"], "C2"),
                           (r["edge_phases"], "C5"), (r["side_phases"], "C4")):
        for a, b in phases_:
            ax.axvspan(a, b, color=color, alpha=0.15)
    ax.set_xlabel("time (s)   (shaded: the foot carrying on the floor, orange; on the box's "
                  "top, green; on its edge, brown; on its side, purple)")
    ax.set_ylabel("m")
    ax.legend(fontsize=7, ncol=3, loc="upper left")
    fig.tight_layout()
    paths.append(os.path.join(outdir, "contact_trajopt_motion.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    ts = t[:-1]
    fig, axes = plt.subplots(3, 1, figsize=(10, 7.5), sharex=True)
    axes[0].plot(ts, r["f_floor"], color="C1", label="foot on the floor")
    axes[0].plot(ts, r["f_top"], color="C2", label="foot on the box's top")
    axes[0].plot(ts, r["f_edge"], color="C5", label="foot on the box's edge")
    axes[0].plot(ts, r["f_side"], color="C4", label="foot on the box's side")
    axes[0].plot(ts, r["f_floor0"], color="C1", ls=":", lw=0.8,
                 label="foot on the floor, the initial guess")
    axes[0].axhline(r["weight"], color="k", ls=":", lw=0.8, label="m g")
    axes[0].set_ylabel("normal force (N)")
    axes[0].set_title(f"contact forces (world_forward along the trajectory; margin "
                      f"{1e3 * r['margin']:g} mm)", fontsize=10)
    axes[0].legend(fontsize=8)
    axes[1].plot(ts, r["taus"][:, 2], label="hip")
    axes[1].plot(ts, r["taus"][:, 3], label="knee")
    for s in (1, -1):
        axes[1].axhline(s * TAU_MAX, color="k", ls=":", lw=0.8)
    axes[1].set_ylabel("joint torque (N m)")
    axes[1].legend(fontsize=8)
    axes[2].plot(t, qs[:, 1], color="k", label="torso height (m)")
    axes[2].plot(t, foot[:, 1] - RADIUS, color="C3", label="foot's lowest point (m)")
    axes[2].plot(t, r["qds"][:, 1], color="C0", lw=0.8, label="torso vertical speed (m/s)")
    axes[2].axhline(h, color="0.5", ls="--", lw=0.8)
    axes[2].set_xlabel("time (s)")
    axes[2].legend(fontsize=8, ncol=3)
    fig.tight_layout()
    paths.append(os.path.join(outdir, "contact_trajopt_forces.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(np.arange(len(r["loss"])), r["loss"], label=f"margin {1e3 * r['margin']:g} mm, "
            f"the foot's solimp {SMOOTH_SOLIMP[:3]}")
    for name, c in r["variants"].items():
        ax.plot(np.arange(len(c["loss"])), c["loss"], lw=0.8, label=name)
    ax.set_yscale("log")
    ax.set_xlabel("Adam step")
    ax.set_ylabel("loss")
    ax.set_title(f"single shooting through MuJoCo's contact dynamics: the best of "
                 f"{r['candidates']} initial guesses", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(os.path.join(outdir, "contact_trajopt_loss.png"))
    fig.savefig(paths[-1], dpi=dpi)
    plt.close(fig)
    return paths


if __name__ == "__main__":
    main()
