"""System identification of the Panda's inertial and friction parameters with jaxdyn.

    python examples/sysid.py           # full run (4-5 min on 2 CPU cores), PNG in examples/figures/
    python examples/sysid.py --quick   # what make test runs; PNG in out/examples/ (ignored by git)
    python examples/sysid.py --quick --out /tmp/sysid   # --out chooses the folder in either mode

1. Excitation: Fourier-series joint trajectories (5 harmonics, 0.1 Hz base, 10 s), analytic
   q, qd, qdd; separate trajectories are held out.
2. "Measured" torques: the true model (the embedded Panda with armature, viscous and Coulomb
   friction) through ``jaxdyn.regressor``, plus Gaussian noise (0.2 N m).
3. (a) Least squares on the base parameters (``jaxdyn.regression.base_parameters``).
   (b) Gradient descent (optax Adam) on log-Cholesky inertial parameters (always physically
   consistent) and log friction parameters, through ``jaxdyn.inverse_dynamics`` vmapped over
   every sample of every trajectory, starting from masses and inertias perturbed by +-30 %.
4. Reported: held-out torque RMSE (against the noise level), base-parameter errors, and plots
   of the loss and of predicted against measured torques.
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
from jaxdyn import inertial, regression

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
if HERE not in sys.path:  # _progress.py, also when the tests load this file by its path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402

NOISE = 0.2  # N m, standard deviation of the torque noise


def fourier_trajectories(key, n_traj, n_samples, nv, harmonics=5, base_hz=0.1, duration=10.0,
                         amplitude=0.5, centre=None):
    """(q, qd, qdd), each (n_traj, n_samples, nv): ``q = q0 + sum_l a_l/(w l) sin(w l t) -
    b_l/(w l) cos(w l t)`` with random coefficients of scale ``amplitude``."""
    w = 2 * np.pi * base_hz
    t = jnp.linspace(0.0, duration, n_samples)
    ka, kb = jax.random.split(key)
    a = amplitude * jax.random.normal(ka, (n_traj, harmonics, nv)) / harmonics
    b = amplitude * jax.random.normal(kb, (n_traj, harmonics, nv)) / harmonics
    ell = jnp.arange(1, harmonics + 1)[:, None]
    wl = w * ell  # (harmonics, 1)
    s, c = jnp.sin(wl[None] * t[:, None, None]), jnp.cos(wl[None] * t[:, None, None])
    # s, c: (n_samples, harmonics, 1); sum over harmonics
    q = jnp.einsum("thk,nhj->ntj", s / wl, a) - jnp.einsum("thk,nhj->ntj", c / wl, b)
    qd = jnp.einsum("thk,nhj->ntj", c, a) + jnp.einsum("thk,nhj->ntj", s, b)
    qdd = jnp.einsum("thk,nhj->ntj", -s * wl, a) + jnp.einsum("thk,nhj->ntj", c * wl, b)
    q0 = jnp.zeros(nv) if centre is None else centre
    return q + q0, qd, qdd


def true_robot():
    """The Panda with armature and viscous damping per joint, and Coulomb friction."""
    model = jaxdyn.robots.panda(np.float64, armature=[0.3, 0.3, 0.25, 0.25, 0.15, 0.1, 0.1],
                                damping=[0.8, 0.8, 0.6, 0.6, 0.4, 0.3, 0.3])
    coulomb = np.array([0.5, 0.5, 0.4, 0.4, 0.2, 0.2, 0.2])
    return model, coulomb


def perturbed(model, key, spread=0.3):
    """Masses and inertias of every body scaled by factors in [1 - spread, 1 + spread]."""
    k1, k2 = jax.random.split(key)
    sm = jax.random.uniform(k1, (model.nbodies,), minval=1 - spread, maxval=1 + spread)
    si = jax.random.uniform(k2, (model.nbodies,), minval=1 - spread, maxval=1 + spread)
    return model.replace(mass=model.mass * sm, inertia=model.inertia * si[:, None, None])


def measure(model, coulomb, q, qd, qdd, key):
    """Torques of the true robot along the trajectories, plus noise: (n, T, nv)."""
    p = regression.parameter_vector(model, coulomb)
    Y = jax.vmap(jax.vmap(lambda q, qd, qdd: jaxdyn.regressor(model, q, qd, qdd)))
    tau = jnp.einsum("ntjp,p->ntj", Y(q, qd, qdd), p)
    return tau, tau + NOISE * jax.random.normal(key, tau.shape)


def stacked_regressor(model, q, qd, qdd):
    """Y of every sample, stacked: (n T nv, p)."""
    Y = jax.jit(jax.vmap(lambda q, qd, qdd: jaxdyn.regressor(model, q, qd, qdd)))
    flat = lambda x: x.reshape(-1, model.nv)
    Y = np.asarray(Y(flat(q), flat(qd), flat(qdd)))
    return Y.reshape(-1, Y.shape[-1])


def least_squares(W, tau, base):
    """Base parameters by least squares: beta (r,)."""
    beta, *_ = np.linalg.lstsq(base.columns(W), np.asarray(tau).ravel(), rcond=None)
    return beta


# ---- gradient descent on physically consistent parameters ---------------------------------


def unpack(model, params):
    """(model, coulomb) from log-Cholesky inertial parameters and log friction parameters."""
    pi = inertial.from_log_cholesky(params["theta"])
    m = inertial.with_inertial_parameters(model, pi)
    m = m.replace(armature=jnp.exp(params["log_armature"]),
                  damping=jnp.exp(params["log_damping"]))
    return m, jnp.exp(params["log_coulomb"])


def predict(model, params, q, qd, qdd):
    """Torques (..., nv) of the parameterised robot, vmapped over samples."""
    m, coulomb = unpack(model, params)
    f = lambda q, qd, qdd: (jaxdyn.inverse_dynamics(m, q, qd, qdd) + m.damping * qd
                            + coulomb * jnp.sign(qd))
    flat = lambda x: x.reshape(-1, model.nv)
    return jax.vmap(f)(flat(q), flat(qd), flat(qdd)).reshape(q.shape)


def gradient_descent(model0, q, qd, qdd, tau, steps, learning_rate=1e-2):
    import optax

    params = {"theta": inertial.to_log_cholesky(inertial.inertial_parameters(model0)),
              "log_armature": jnp.log(jnp.full(model0.nv, 0.1)),
              "log_damping": jnp.log(jnp.full(model0.nv, 0.1)),
              "log_coulomb": jnp.log(jnp.full(model0.nv, 0.1))}
    opt = optax.adam(learning_rate)
    state = opt.init(params)

    def loss(params):
        return jnp.mean((predict(model0, params, q, qd, qdd) - tau) ** 2)

    @jax.jit
    def step(params, state):
        value, grad = jax.value_and_grad(loss)(params)
        updates, state = opt.update(grad, state, params)
        return optax.apply_updates(params, updates), state, value

    history = []
    progress = Progress(steps, "Adam step")
    for i in range(steps):
        params, state, value = step(params, state)
        history.append(float(value))
        progress.update(i + 1, f"loss {history[-1]:.4g} (noise variance {NOISE**2:.3g})")
    return params, np.asarray(history)


def rmse(a, b):
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="fewer trajectories and steps")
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
    n_train, n_test, n_samples, steps = (8, 2, 100, 300) if args.quick else (32, 8, 200, 4000)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), 6)

    model, coulomb = true_robot()
    centre = jnp.asarray(jaxdyn.neutral_configuration(model))
    train = fourier_trajectories(keys[0], n_train, n_samples, model.nv, centre=centre)
    test = fourier_trajectories(keys[1], n_test, n_samples, model.nv, centre=centre)
    tau_train_true, tau_train = measure(model, coulomb, *train, keys[2])
    tau_test_true, tau_test = measure(model, coulomb, *test, keys[3])
    p_true = np.asarray(regression.parameter_vector(model, coulomb))

    # (a) least squares on the base parameters
    t0 = time.perf_counter()
    W = stacked_regressor(model, *train)
    base = regression.base_parameters(W)
    beta_true = base.base(p_true)
    beta_ls = least_squares(W, tau_train, base)
    W_test = stacked_regressor(model, *test)
    ls_pred = (base.columns(W_test) @ beta_ls).reshape(tau_test.shape)
    t_ls = time.perf_counter() - t0

    # (b) gradient descent from a perturbed model, physically consistent throughout
    model0 = perturbed(model, keys[4])
    print(f"(a) least squares done in {t_ls:.1f} s; (b) gradient descent: {steps} Adam steps on "
          f"{int(np.prod(tau_train.shape[:2]))} samples", flush=True)
    t0 = time.perf_counter()
    params, history = gradient_descent(model0, *train, tau_train, steps)
    t_gd = time.perf_counter() - t0
    gd_model, gd_coulomb = unpack(model0, params)
    gd_pred = predict(model0, params, *test)
    p_gd = np.asarray(regression.parameter_vector(gd_model, gd_coulomb))
    beta_gd = base.base(p_gd)
    beta_init = base.base(np.asarray(regression.parameter_vector(model0, jnp.full(7, 0.1))))

    rel = lambda beta: float(np.linalg.norm(beta - beta_true) / np.linalg.norm(beta_true))
    results = {
        "base_rank": base.rank, "n_params": W.shape[1],
        "noise": NOISE,
        "ls_heldout_rmse": rmse(ls_pred, tau_test),
        "ls_heldout_rmse_vs_true": rmse(ls_pred, tau_test_true),
        "ls_base_rel_error": rel(beta_ls),
        "gd_heldout_rmse": rmse(gd_pred, tau_test),
        "gd_heldout_rmse_vs_true": rmse(gd_pred, tau_test_true),
        "gd_base_rel_error": rel(beta_gd), "initial_base_rel_error": rel(beta_init),
        "initial_heldout_rmse": rmse(predict(model0, {
            "theta": inertial.to_log_cholesky(inertial.inertial_parameters(model0)),
            "log_armature": jnp.log(jnp.full(7, 0.1)), "log_damping": jnp.log(jnp.full(7, 0.1)),
            "log_coulomb": jnp.log(jnp.full(7, 0.1))}, *test), tau_test),
        "gd_consistent": all(inertial.is_physically_consistent(x).ok for x in
                             np.asarray(inertial.inertial_parameters(gd_model))),
        "loss_first": float(history[0]), "loss_last": float(history[-1]),
        "seconds_ls": t_ls, "seconds_gd": t_gd, "steps": steps,
        "samples": int(np.prod(tau_train.shape[:2])),
    }
    print(f"{results['samples']} training samples ({n_train} trajectories), {n_test} held out; "
          f"torque noise {NOISE} N m")
    print(f"base parameters: {base.rank} of {W.shape[1]}")
    print(f"(a) least squares: held-out RMSE {results['ls_heldout_rmse']:.4f} N m against the "
          f"measurements ({results['ls_heldout_rmse_vs_true']:.4f} against the true torques); "
          f"base-parameter error {results['ls_base_rel_error']:.2e} (relative); "
          f"{t_ls:.1f} s")
    print(f"(b) gradient descent, {steps} Adam steps from +-30 % masses and inertias: loss "
          f"{history[0]:.3f} -> {history[-1]:.4f}; held-out RMSE "
          f"{results['initial_heldout_rmse']:.3f} -> {results['gd_heldout_rmse']:.4f} N m "
          f"({results['gd_heldout_rmse_vs_true']:.4f} against the true torques); base-parameter "
          f"error {results['initial_base_rel_error']:.3f} -> {results['gd_base_rel_error']:.3f}; "
          f"every body consistent: {results['gd_consistent']}; {t_gd:.1f} s")
    paths = plot(history, tau_test, ls_pred, gd_pred, args.out, dpi=100 if args.quick else 110)
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(history, tau_test, ls_pred, gd_pred, outdir, dpi, duration=10.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    fig, axes = plt.subplots(2, 4, figsize=(14, 6.2))
    ax = axes[0, 0]
    ax.semilogy(np.arange(1, len(history) + 1), history, color="tab:purple", lw=1.2,
                label="training loss")
    ax.axhline(NOISE**2, color="k", ls=":", label="noise variance")
    ax.set_title("gradient descent: training loss", fontsize=10)
    ax.set_xlabel("Adam step")
    ax.set_ylabel("mean squared torque error (N^2 m^2)", fontsize=9)
    ax.legend(fontsize=8, loc="upper right")
    t = np.linspace(0.0, duration, tau_test.shape[1])  # the samples' times (fourier_trajectories)
    for j, ax in enumerate(axes.ravel()[1:]):
        ax.plot(t, tau_test[0, :, j], ".", color="0.6", ms=3,
                label=f"measured (noise {NOISE} N m)")
        ax.plot(t, ls_pred[0, :, j], "-", color="tab:blue", lw=1.4, label="least squares")
        ax.plot(t, gd_pred[0, :, j], "--", color="tab:orange", lw=1.4, label="gradient descent")
        ax.set_title(f"joint {j + 1}", fontsize=10)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("torque (N m)")
    fig.suptitle("Panda identification: the training loss, and the joint torques of a held-out "
                 "trajectory", y=0.99, fontsize=11)
    handles, labels = axes[0, 1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=3, fontsize=9, frameon=False,
               bbox_to_anchor=(0.5, 0.955))
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    path = os.path.join(outdir, "sysid_panda.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    main()
