"""Learning the Panda's forward dynamics: a structured jaxdyn model against an MLP.

    python examples/learn_dynamics.py          # full run (4-6 min on 2 CPU cores), PNG in
                                               # examples/figures/
    python examples/learn_dynamics.py --quick  # what make test runs; PNG in out/examples/
                                               # (ignored by git)
    python examples/learn_dynamics.py --quick --out /tmp/ld   # --out chooses the folder

1. The "true" robot: the embedded Panda with viscous and Coulomb friction at every joint and
   a 2 kg payload 10 cm beyond the flange, none of which the learners are told.
2. Data: random states (q within the joint limits, qd ~ N(0, 1) rad/s, tau uniform within
   30 % of the torque limits); the target is the measured acceleration qdd of the true robot
   (``jaxdyn.forward_dynamics``) plus 1 % noise.
3. (a) Structured: ``jaxdyn.forward_dynamics`` of a Panda whose inertial parameters are
   learnt in log-Cholesky form (physically consistent for every value) together with log
   viscous and Coulomb friction, starting from the nominal Panda (no payload, no friction).
   (b) Black box: an MLP (2 x 256, tanh) from (sin q, cos q, qd, tau) to qdd.
   Both are trained with optax Adam on the same data, for the same number of steps.
4. Reported: the held-out error (RMSE of qdd divided by its standard deviation, per joint,
   averaged) of both against the number of training samples (data efficiency), in a plot.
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
from jaxdyn import inertial

HERE = os.path.dirname(os.path.abspath(__file__))
FIGURES = os.path.join(HERE, "figures")  # the committed figures (full runs)
QUICK_OUT = os.path.join(os.path.dirname(HERE), "out", "examples")  # quick runs (git-ignored)
if HERE not in sys.path:  # _progress.py, also when the tests load this file by its path
    sys.path.insert(0, HERE)
from _progress import Progress  # noqa: E402

TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # N m, Franka datasheet
VISCOUS = np.array([0.6, 0.6, 0.5, 0.5, 0.2, 0.2, 0.1])  # N m s / rad
COULOMB = np.array([0.8, 0.8, 0.6, 0.6, 0.3, 0.3, 0.2])  # N m
PAYLOAD_KG, PAYLOAD_OFFSET = 2.0, np.array([0.0, 0.0, 0.207])  # in panda_link7: 10 cm past
NOISE = 0.01  # of each joint's acceleration standard deviation
SMOOTH = 0.05  # rad/s: the learner's Coulomb model is c tanh(qd / SMOOTH)


def payload_parameters(mass, offset):
    """Inertial parameters (10,) of a point mass at ``offset`` (body frame)."""
    x, y, z = offset
    return np.array([mass, mass * x, mass * y, mass * z, mass * (y * y + z * z),
                     mass * (x * x + z * z), mass * (x * x + y * y), -mass * x * y,
                     -mass * x * z, -mass * y * z])


def true_robot():
    """(model with the payload on the last link, viscous, coulomb)."""
    nominal = jaxdyn.robots.panda(np.float64)
    pi = np.asarray(inertial.inertial_parameters(nominal)).copy()
    pi[-1] += payload_parameters(PAYLOAD_KG, PAYLOAD_OFFSET)
    return inertial.with_inertial_parameters(nominal, jnp.asarray(pi)), VISCOUS, COULOMB


def true_acceleration(model, viscous, coulomb, q, qd, tau):
    friction = viscous * qd + coulomb * jnp.sign(qd)
    return jaxdyn.forward_dynamics(model, q, qd, tau - friction)


def sample(key, model, n):
    """(q, qd, tau), each (n, 7)."""
    k1, k2, k3 = jax.random.split(key, 3)
    lo, hi = np.asarray(model.q_lower) + 0.05, np.asarray(model.q_upper) - 0.05
    q = jax.random.uniform(k1, (n, 7), minval=lo, maxval=hi)
    qd = jax.random.normal(k2, (n, 7))
    tau = 0.3 * TAU_MAX * jax.random.uniform(k3, (n, 7), minval=-1.0, maxval=1.0)
    return q, qd, tau


def dataset(key, n):
    """Training or held-out data: inputs (q, qd, tau) and measured qdd, and the scale."""
    model, viscous, coulomb = true_robot()
    k1, k2 = jax.random.split(key)
    q, qd, tau = sample(k1, model, n)
    qdd = jax.jit(jax.vmap(lambda *x: true_acceleration(model, viscous, coulomb, *x)))(q, qd, tau)
    return (q, qd, tau), qdd


# ---- (a) the structured model ----------------------------------------------------------------


def structured_init(nominal):
    return {"theta": inertial.to_log_cholesky(inertial.inertial_parameters(nominal)),
            "log_viscous": jnp.log(jnp.full(7, 0.05)), "log_coulomb": jnp.log(jnp.full(7, 0.05))}


def structured_predict(nominal, params, q, qd, tau):
    """qdd (n, 7) of the parameterised robot."""
    model = inertial.with_inertial_parameters(nominal, inertial.from_log_cholesky(params["theta"]))
    friction = (jnp.exp(params["log_viscous"]) * qd
                + jnp.exp(params["log_coulomb"]) * jnp.tanh(qd / SMOOTH))
    return jax.vmap(lambda *x: jaxdyn.forward_dynamics(model, *x))(q, qd, tau - friction)


# ---- (b) the MLP --------------------------------------------------------------------------------


def mlp_init(key, sizes=(28, 256, 256, 7)):
    params = []
    for k, (a, b) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        params.append({"W": jax.random.normal(k, (a, b)) * np.sqrt(1.0 / a), "b": jnp.zeros(b)})
    return params


def mlp_predict(scale, params, q, qd, tau):
    h = jnp.concatenate([jnp.sin(q), jnp.cos(q), qd, tau / TAU_MAX], axis=-1)
    for layer in params[:-1]:
        h = jnp.tanh(h @ layer["W"] + layer["b"])
    return (h @ params[-1]["W"] + params[-1]["b"]) * scale


# ---- training --------------------------------------------------------------------------------


def trainer(predict, scale, steps, learning_rate):
    """(opt, step): optax Adam with a cosine decay on the normalised squared error. ``step``
    takes the whole data set and the indices of a minibatch, so that one compilation serves
    every training-set size."""
    import optax

    opt = optax.adam(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.05))

    def loss(params, inputs, qdd, idx):
        pred = predict(params, *(x[idx] for x in inputs))
        return jnp.mean(((pred - qdd[idx]) / scale) ** 2)

    @jax.jit
    def step(params, state, inputs, qdd, idx):
        value, grad = jax.value_and_grad(loss)(params, inputs, qdd, idx)
        updates, state = opt.update(grad, state, params)
        return optax.apply_updates(params, updates), state, value

    return opt, step


def train(opt, step, params, inputs, qdd, n, steps, batch, key, progress=None, offset=0,
          label=""):
    """``steps`` Adam steps on the first ``n`` samples, minibatches of ``batch`` drawn with
    replacement. Returns (params, loss history). ``progress`` (a ``Progress`` over the whole
    run, this training its steps ``offset + 1 .. offset + steps``) prints lines on the way."""
    state = opt.init(params)
    history = []
    for i in range(steps):
        idx = jax.random.randint(jax.random.fold_in(key, i), (batch,), 0, n)
        params, state, value = step(params, state, inputs, qdd, idx)
        history.append(float(value))
        if progress is not None:
            progress.update(offset + i + 1,
                            f"{label} step {i + 1}/{steps}, train loss {history[-1]:.3g}")
    return params, np.asarray(history)


def heldout_error(pred, qdd, scale):
    """RMSE per joint over the held-out set, divided by the joint's qdd std, averaged."""
    return float(np.mean(np.sqrt(np.mean(((np.asarray(pred) - qdd) / scale) ** 2, axis=0))))


def parse_args(argv=None):
    """The command line; ``out`` defaults to examples/figures/, or out/examples/ with --quick."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="two data sizes, fewer steps")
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
    sizes = (32, 512) if args.quick else (32, 128, 512, 2048, 8192)
    steps = 200 if args.quick else 3000
    batch = 64 if args.quick else 256
    keys = jax.random.split(jax.random.PRNGKey(args.seed), 4)

    inputs_all, clean_all = dataset(keys[0], max(sizes))
    test_inputs, test_qdd = dataset(keys[1], 4096)
    scale = np.std(np.asarray(clean_all), axis=0)
    rng = np.random.default_rng(args.seed)
    measured_all = np.asarray(clean_all) + NOISE * scale * rng.standard_normal(clean_all.shape)
    test_qdd = np.asarray(test_qdd)

    nominal = jaxdyn.robots.panda(np.float64)
    s_predict = lambda params, *x: structured_predict(nominal, params, *x)
    m_predict = lambda params, *x: mlp_predict(jnp.asarray(scale), params, *x)
    s_test = jax.jit(lambda params: s_predict(params, *test_inputs))
    m_test = jax.jit(lambda params: m_predict(params, *test_inputs))
    results = {"sizes": list(sizes), "steps": steps, "noise": NOISE,
               "nominal_error": heldout_error(s_test(structured_init(nominal)), test_qdd, scale),
               "structured": [], "mlp": [], "seconds_structured": [], "seconds_mlp": []}
    s_opt, s_step = trainer(s_predict, scale, steps, 2e-2)
    m_opt, m_step = trainer(m_predict, scale, steps, 1e-3)
    measured_all = jnp.asarray(measured_all)
    print(f"training both learners for {steps} Adam steps at each of {len(sizes)} data sizes "
          f"({2 * len(sizes) * steps} steps in all)", flush=True)
    progress = Progress(2 * len(sizes) * steps, "Adam step")
    for k, n in enumerate(sizes):
        t0 = time.perf_counter()
        sp, s_hist = train(s_opt, s_step, structured_init(nominal), inputs_all, measured_all, n,
                           steps, batch, keys[2], progress, 2 * k * steps,
                           f"{n} samples, structured")
        results["seconds_structured"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        mp, m_hist = train(m_opt, m_step, mlp_init(keys[3]), inputs_all, measured_all, n, steps,
                           batch, keys[2], progress, (2 * k + 1) * steps, f"{n} samples, MLP")
        results["seconds_mlp"].append(time.perf_counter() - t0)
        results["structured"].append(heldout_error(s_test(sp), test_qdd, scale))
        results["mlp"].append(heldout_error(m_test(mp), test_qdd, scale))
        consistent = all(inertial.is_physically_consistent(x).ok for x in
                         np.asarray(inertial.from_log_cholesky(sp["theta"])))
        print(f"{n:6d} samples: held-out error structured {results['structured'][-1]:.4f}, "
              f"MLP {results['mlp'][-1]:.4f} (train loss {s_hist[-1]:.2e} / {m_hist[-1]:.2e}; "
              f"{results['seconds_structured'][-1]:.1f} s / {results['seconds_mlp'][-1]:.1f} s; "
              f"structured bodies consistent: {consistent})")
        results["consistent"] = consistent
        results["viscous"] = np.exp(np.asarray(sp["log_viscous"])).tolist()
        results["coulomb"] = np.exp(np.asarray(sp["log_coulomb"])).tolist()
    print(f"nominal Panda (no payload, no friction): held-out error "
          f"{results['nominal_error']:.4f}; measurement noise {NOISE:.3f}")
    print("learnt viscous", np.round(results["viscous"], 3), "true", VISCOUS)
    print("learnt Coulomb", np.round(results["coulomb"], 3), "true", COULOMB)
    paths = plot(results, args.out, dpi=100 if args.quick else 110)
    for path in paths:
        print("wrote", path)
    return results, paths


def plot(results, outdir, dpi):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(outdir, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    ax.loglog(results["sizes"], results["structured"], "o-", label="structured (jaxdyn)")
    ax.loglog(results["sizes"], results["mlp"], "s-", label="MLP 2 x 256")
    ax.axhline(results["nominal_error"], color="0.5", ls="--", label="nominal Panda, untrained")
    ax.axhline(results["noise"], color="k", ls=":", label="measurement noise")
    ax.set_xticks(results["sizes"], [str(n) for n in results["sizes"]])  # the sizes run
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("training samples")
    ax.set_ylabel("held-out qdd error (RMSE / std)")
    ax.set_title(f"Panda forward dynamics, {results['steps']} Adam steps each", fontsize=10)
    ax.legend(fontsize=9, loc="center right")  # between the MLP's and the structured errors
    fig.tight_layout()
    path = os.path.join(outdir, "learn_dynamics_panda.png")
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return [path]


if __name__ == "__main__":
    main()
