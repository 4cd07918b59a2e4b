"""Identification of contact parameters through contact: a box's friction coefficient, mass
and contact time constant (MuJoCo's ``solref[0]``) from its logged motion, by gradients
through ``jaxdyn.rollout(..., world=...)``.

    python examples/identify_contact.py           # PNG in examples/figures/
    python examples/identify_contact.py --quick   # what make test runs; PNG in out/examples/
    python examples/identify_contact.py --quick --out /tmp/id   # --out chooses the folder

1. The scene: a 0.2 x 0.14 x 0.1 m box on a floor (MuJoCo's soft contact at its four
   corners, elliptic cone, 2 ms steps, float64), on the slide joints of a test rig (x and z:
   it translates, it does not rotate). True parameters: friction 0.6, mass 1.3 kg, time
   constant 0.03 s (damping ratio 1).
2. Two logged experiments, simulated with the true parameters, positions with Gaussian noise
   of ``NOISE`` (0.2 mm, motion capture's order):
   (a) *push*: from rest on the floor, a force ``2 + 10 sin(2 pi t)`` N along x for 1 s:
   beyond the friction limit (``mu m g = 7.7 N``) the box slides, within it it slows down
   and sticks until the next push; x(t) is logged (the sliding phases tell ``F / m - mu g``,
   the changing force separates the two);
   (b) *drop*: the box released 2 cm above the floor lands and settles; z(t) is logged.
3. The fit: least squares on the log parameters from friction 0.3, mass 2 kg, time constant
   0.06 s, by Levenberg-Marquardt on the residuals' Jacobian (``jax.jacfwd`` through both
   rollouts: three tangents, through the contact solve's implicit derivatives), until an
   iteration lowers the cost by less than 1e-10 of it. The full run also checks the loss's
   reverse-mode gradient (``jax.grad``) against ``J^T r`` at the start.
4. Reported: the recovered parameters' errors, the residuals' RMS against the noise, the
   fit's time.

Seen on a 2-core Intel Xeon (``--quick``, seeds 0-3): every parameter within 0.9 % (friction
and mass within 0.6 %), the residual RMS 0.199-0.213 mm against the 0.2 mm noise, 24-30
iterations, 15-30 s after about 30 s of compilation.

The set-up avoids what makes MuJoCo's soft contact non-smooth in its parameters. A constraint
row appears at the step a corner's distance turns negative, and the soft contact (a damping
of the approach velocity as much as a spring) pushes at once: where a parameter moves that
step, the motion jumps, and a least-squares fit stalls at the kink. A free box pushed along
the floor rocks by microns and its corners leave and touch the floor (they rest tens of
microns deep), hence the rig, which keeps them level. Pyramidal cones make a sliding box hop
(their edge rows' reference accelerations include the slip velocity), hence the elliptic
cone, and the push stays below about 0.8 m/s.

The mass changes the box's inertia with it (uniform density); MuJoCo's constants of the
impedance (``body_invweight0``, ``meaninertia``) stay those of the loaded model, as
``mj_setConst`` would leave them, in the data and in the fit alike.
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
if HERE not in sys.path:
    sys.path.insert(0, HERE)

SCENE = """
<mujoco>
  <option timestep="0.002" cone="elliptic"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="box" pos="0 0 0.1">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="z" type="slide" axis="0 0 1"/>
      <geom name="box" type="box" size="0.1 0.07 0.05" mass="1.3"/>
    </body>
  </worldbody>
</mujoco>"""

TRUE = {"friction": 0.6, "mass": 1.3, "timeconst": 0.03}
START = {"friction": 0.3, "mass": 2.0, "timeconst": 0.06}
NAMES = tuple(TRUE)
BOX = -1  # the body with the box's inertia: the last of the two slide joints
NOISE = 2e-4  # m, standard deviation of the position noise
DT = 0.002


def scene():
    """(model, world) of the box, float64, solved to 1e-10."""
    model, world = jaxdyn.load_scene(mujoco.MjModel.from_xml_string(SCENE), dtype=np.float64)
    return model, world.with_options(tolerance=1e-10)


def with_parameters(model, world, theta):
    """The model and world at ``theta = log(friction, mass, timeconst)``: every geom's sliding
    friction (the pair takes the larger of the two) and time constant (the pair's is their
    mean), the box's mass and, with it, its inertia."""
    friction, mass, timeconst = jnp.exp(theta)
    geoms = world.geoms.replace(friction=world.geoms.friction.at[:, 0].set(friction),
                                solref=world.geoms.solref.at[:, 0].set(timeconst))
    ratio = mass / model.mass[BOX]
    box = model.replace(mass=model.mass.at[BOX].set(mass),
                        inertia=model.inertia.at[BOX].multiply(ratio))
    return box, world.replace(geoms=geoms)


def experiments(model, world, steps_push, steps_drop):
    """The two experiments' initial states and forces: (q0, qd0, taus) each. The push starts
    from the box at rest on the floor (0.4 s of settling at the true parameters: the logged
    initial state), the drop from rest 2 cm above it."""
    box, w = with_parameters(model, world, jnp.log(jnp.asarray([TRUE[k] for k in NAMES])))
    zero = jnp.zeros(model.nv, model.dtype)
    qs, qds = jaxdyn.rollout(box, jnp.asarray([0.0, -0.0501], model.dtype), zero,
                             jnp.zeros((200, model.nv)), DT, world=w)
    t = DT * np.arange(steps_push)
    push = np.zeros((steps_push, model.nv))
    push[:, 0] = 2.0 + 10.0 * np.sin(2 * np.pi * t)
    return ((qs[-1], qds[-1], jnp.asarray(push, model.dtype)),
            (jnp.asarray([0.0, -0.03], model.dtype), zero,
             jnp.zeros((steps_drop, model.nv), model.dtype)))


def observe(model, world, theta, runs):
    """The logged signals at ``theta``: x(t) of the push and z(t) of the drop (every step)."""
    box, w = with_parameters(model, world, theta)
    (q0, qd0, push), (q1, qd1, drop) = runs
    xs, _ = jaxdyn.rollout(box, q0, qd0, push, DT, world=w)
    zs, _ = jaxdyn.rollout(box, q1, qd1, drop, DT, world=w)
    return jnp.concatenate([xs[1:, 0], 0.1 + zs[1:, 1]])  # the box's centre: 0.1 + q_z


def levenberg_marquardt(r_and_J, theta, iterations, damping=1e-3, rtol=1e-10):
    """Levenberg-Marquardt on the residuals: ``r_and_J(theta)`` gives them (m,) and their
    Jacobian (m, n). The parameters after each iteration and the cost ``1/2 |r|^2`` at each;
    it stops when an iteration lowers the cost by less than ``rtol`` of it."""
    history = [np.asarray(theta)]
    r, J = r_and_J(theta)
    costs = [0.5 * float(r @ r)]
    for _ in range(iterations):
        cost = costs[-1]
        A, g = J.T @ J, J.T @ r
        while True:
            step = -jnp.linalg.solve(A + damping * jnp.diag(jnp.diag(A)), g)
            r_new, J_new = r_and_J(theta + step)
            if 0.5 * float(r_new @ r_new) <= cost:
                theta, r, J, damping = theta + step, r_new, J_new, max(damping / 3, 1e-9)
                break
            damping *= 4
            if damping > 1e6:
                return history, costs
        history.append(np.asarray(theta))
        costs.append(0.5 * float(r @ r))
        if cost - costs[-1] < rtol * cost:
            break
    return history, costs


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="no reverse-mode check (one compile less)")
    p.add_argument("--out", default=None,
                   help="folder of the PNG (default: examples/figures/; with --quick "
                        "out/examples/ at the repository root, ignored by git)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    args.out = args.out or (QUICK_OUT if args.quick else FIGURES)
    return args


def main(argv=None):
    args = parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    model, world = scene()
    runs = experiments(model, world, steps_push=500, steps_drop=150)
    theta_true = jnp.log(jnp.asarray([TRUE[k] for k in NAMES]))
    theta0 = jnp.log(jnp.asarray([START[k] for k in NAMES]))

    signals = lambda th: observe(model, world, th, runs)
    with_jacobian = jax.jit(lambda th: (signals(th), jax.jacfwd(signals)(th)))
    clean = with_jacobian(theta_true)[0]
    rng = np.random.default_rng(args.seed)
    measured = clean + NOISE * rng.standard_normal(clean.shape)

    def r_and_J(theta):
        x, J = with_jacobian(theta)
        return x - measured, J

    grad_error = None
    if not args.quick:  # reverse mode through both rollouts, against the forward-mode J^T r
        grad = jax.jit(jax.grad(lambda th: 0.5 * jnp.sum((signals(th) - measured) ** 2)))
        r0, J0 = r_and_J(theta0)
        grad_error = float(jnp.max(jnp.abs(grad(theta0) - J0.T @ r0))
                           / jnp.max(jnp.abs(J0.T @ r0)))

    t0 = time.perf_counter()
    history, costs = levenberg_marquardt(r_and_J, theta0, 40)
    seconds = time.perf_counter() - t0
    found = dict(zip(NAMES, np.exp(history[-1]).tolist()))
    errors = {k: found[k] / TRUE[k] - 1 for k in NAMES}
    rms = float(np.sqrt(2 * costs[-1] / measured.size))
    results = {"true": TRUE, "start": START, "found": found, "relative_errors": errors,
               "noise": NOISE, "residual_rms": rms, "iterations": len(history) - 1,
               "costs": costs, "seconds": seconds, "grad_vs_jacobian": grad_error,
               "samples": int(measured.size)}
    print(f"{measured.size} positions logged (push: x, drop: z), noise {NOISE * 1e3:.1f} mm")
    if grad_error is not None:
        print(f"reverse-mode gradient against J^T r (forward mode): {grad_error:.1e} relative")
    for k in NAMES:
        print(f"  {k:9s} true {TRUE[k]:.4g}  start {START[k]:.4g}  found {found[k]:.5g}  "
              f"error {100 * errors[k]:+.2f} %")
    print(f"residual RMS {rms * 1e3:.3f} mm (noise {NOISE * 1e3:.1f} mm); "
          f"{len(history) - 1} Levenberg-Marquardt iterations, {seconds:.1f} s")
    paths = plot(lambda th: np.asarray(with_jacobian(jnp.asarray(th))[0]), runs[0][2].shape[0],
                 measured, history, args.out)
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(signals, n_push, measured, history, outdir):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    start, end = signals(history[0]), signals(history[-1])
    measured = np.asarray(measured)
    t_push = DT * np.arange(1, n_push + 1)
    t_drop = DT * np.arange(1, measured.size - n_push + 1)
    fig, ax = plt.subplots(1, 3, figsize=(14, 3.8))
    for a, t, sl, label in ((ax[0], t_push, slice(0, n_push), "push: x (m)"),
                            (ax[1], t_drop, slice(n_push, None), "drop: z (m)")):
        a.plot(t, measured[sl], ".", ms=2, color="0.5", label="measured")
        a.plot(t, start[sl], "--", label="start")
        a.plot(t, end[sl], label="identified")
        a.set_xlabel("t (s)")
        a.set_ylabel(label)
        a.legend()
    a = ax[2]
    ratios = np.exp(np.asarray(history)) / np.asarray([TRUE[k] for k in NAMES])
    for k, name in enumerate(NAMES):
        a.plot(ratios[:, k], "o-", label=name)
    a.axhline(1.0, color="k", lw=0.5)
    a.set_xlabel("Levenberg-Marquardt iteration")
    a.set_ylabel("parameter / true")
    a.legend()
    fig.suptitle("A box's friction, mass and contact time constant from its logged motion")
    fig.tight_layout()
    path = os.path.join(outdir, "identify_contact.png")
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    main()
