"""Gradients through contact: the reverse-mode gradient of a T-step rollout loss of Go1 on the
floor, against the forward rollout alone, for jaxdyn and MJX, in one process, same states.

    python -m benchmarks.contact_gradients                 # B = 256 worlds (MJX 32), T = 100
    python -m benchmarks.contact_gradients --quick         # B = 8, T = 10, one repeat

The scene is ``benchmarks.world``'s ``quadruped`` (Go1's URDF collision geometry on the floor,
12 position servos holding the standing pose, float32). The loss of one world is

    L(u) = sum_t (z_t - z*)^2 + 1e-3 |qd_t|^2

over the T states of a rollout under the servo targets ``u`` (T, 12) (``z`` the base height,
``z* = 0.3``); the gradient is ``dL/du`` of every world, the batch mean's gradient
(``jax.grad``). Rows: the forward rollout and the gradient, µs per world-step, compile seconds,
and whether every gradient entry is finite.

* ``jaxdyn``: ``rollout(..., world=world, controller=servo)``; the constraint solve's implicit
  derivatives (``Options.implicit_gradient``), its Newton solve to MuJoCo's tolerance
  (1e-8, 100 iterations at most), on ``--cores`` CPU devices;
* ``mjx``: ``lax.scan`` of ``mjx.step``; MJX differentiates its solver only with
  ``opt.iterations = 1`` (one Newton step, a while_loop otherwise: no reverse mode), so its
  rows use one iteration, both forward and gradient (a solve jaxdyn's rows do not truncate),
  on one device, ``--mjx-batch`` worlds.

``ratios``: jaxdyn's gradient time over its forward time (target <= 3), and MJX's gradient
time over jaxdyn's (target >= 3), per world-step.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

from .common import machine, machine_line, time_jax, version
from .world import ROOT, jaxdyn_rollout, place, quadruped

Z_TARGET = 0.3


def loss_of(qs, qds):
    """One world's loss of its (T + 1, nq) positions and (T + 1, nv) velocities."""
    return jnp.sum((qs[1:, 2] - Z_TARGET) ** 2) + 1e-3 * jnp.sum(qds[1:] ** 2)


def _pair(one):
    """(forward mean loss, its gradient) of ``one(q0, qd0, u) -> (qs, qds)`` over a batch."""
    def mean_loss(q0, qd0, u):
        return jnp.mean(jax.vmap(lambda a, b, c: loss_of(*one(a, b, c)))(q0, qd0, u))
    return mean_loss, jax.grad(mean_loss, argnums=2)


def _rows(peer, fns, args_, batch, steps, repeats, **extra):
    out = []
    for kind, fn in zip(("forward", "gradient"), fns):
        compile_s, run_s = time_jax(fn, args_, repeats)
        value = jax.jit(fn)(*args_)
        out.append(dict(peer=peer, kind=kind, batch=batch, steps=steps, compile_s=compile_s,
                        run_s=run_s, us_per_world_step=1e6 * run_s / (batch * steps),
                        finite=bool(np.all(np.isfinite(np.asarray(value)))), **extra))
        print(f"{peer:7s} {kind:9s} B={batch:5d} T={steps}: {out[-1]['us_per_world_step']:9.2f} "
              f"µs per world-step, compile {compile_s:6.1f} s, finite {out[-1]['finite']}",
              flush=True)
    return out


def _write(args, rows, t0, partial):
    result = {"machine": machine(), "rows": rows, "ratios": ratios(rows),
              "options": vars(args), "compilation_cache": jax.config.jax_compilation_cache_dir,
              "seconds": time.perf_counter() - t0, "argv": sys.argv[1:], "partial": partial}
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    return result


def run(args, t0):
    """The rows, written to ``args.out`` as each peer's come (``partial`` until the end)."""
    scene = quadruped(args.batch, args.steps, seed=args.seed)
    f32 = lambda x: np.asarray(x, np.float32)
    u = np.tile(f32(scene.timed_ctrl)[None], (args.batch, 1, 1))
    u = u + np.random.default_rng(args.seed).normal(0.0, 0.05, u.shape).astype(np.float32)
    rows = []
    if "jaxdyn" in args.peers:
        states, _ = place([f32(scene.q0), f32(scene.qd0), u], [], args.cores)
        rows += _rows("jaxdyn", _pair(jaxdyn_rollout(scene, np.float32)), states, args.batch,
                      args.steps, args.repeats, cores=args.cores)
        _write(args, rows, t0, True)
    if "mjx" in args.peers:
        from mujoco import mjx

        n = min(args.batch, args.mjx_batch)
        m = scene.mj_model
        m.opt.iterations = 1
        with jax.enable_x64(False):
            mx = mjx.put_model(m)

            def one(qpos, qvel, ctrl):
                d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)

                def body(d, c):
                    d = mjx.step(mx, d.replace(ctrl=c))
                    return d, (d.qpos, d.qvel)
                qs, qds = jax.lax.scan(body, d, ctrl)[1]
                return (jnp.concatenate([qpos[None], qs]), jnp.concatenate([qvel[None], qds]))

            states, _ = place([f32(scene.qpos[:n]), f32(scene.qvel[:n]), u[:n]], [], 1)
            rows += _rows("mjx", _pair(one), states, n, args.steps, args.repeats,
                          solver_iterations=1, version=version("mujoco-mjx"))
    return rows


def ratios(rows):
    t = {(r["peer"], r["kind"]): r["us_per_world_step"] for r in rows}
    out = {}
    if ("jaxdyn", "gradient") in t:
        out["jaxdyn_gradient_over_forward"] = t["jaxdyn", "gradient"] / t["jaxdyn", "forward"]
    if ("mjx", "gradient") in t and ("jaxdyn", "gradient") in t:
        out["mjx_gradient_over_jaxdyn_gradient"] = t["mjx", "gradient"] / t["jaxdyn", "gradient"]
    if ("mjx", "gradient") in t:
        out["mjx_gradient_over_forward"] = t["mjx", "gradient"] / t["mjx", "forward"]
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--peers", default="jaxdyn,mjx", type=lambda s: s.split(","))
    p.add_argument("--batch", default=256, type=int, help="worlds (B)")
    p.add_argument("--mjx-batch", default=32, type=int, help="worlds MJX runs")
    p.add_argument("--steps", default=100, type=int, help="steps per world (T)")
    p.add_argument("--cores", default=None, type=int,
                   help="CPU devices jaxdyn splits its batch over (jaxdyn.use_cpu_cores)")
    p.add_argument("--repeats", default=3, type=int)
    p.add_argument("--seed", default=0, type=int)
    p.add_argument("--quick", action="store_true", help="B = 8, T = 10, one repeat")
    p.add_argument("--out", default=os.path.join(ROOT, "results", "contact_gradients_cpu.json"))
    args = p.parse_args(argv)
    if args.quick:
        args.batch, args.mjx_batch, args.steps, args.repeats = 8, 8, 10, 1
    args.cores = jaxdyn.use_cpu_cores(args.cores)
    t0 = time.perf_counter()
    print(machine_line(), flush=True)
    result = _write(args, run(args, t0), t0, False)
    print(json.dumps(result["ratios"], indent=1))
    return result


if __name__ == "__main__":
    main()
