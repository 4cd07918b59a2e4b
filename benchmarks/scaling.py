"""Scaling of the batched kernels over 1..N devices (jaxdyn.parallel: the batch split with a
NamedSharding, the model replicated).

    # CPU: forced host devices (they share this machine's cores)
    XLA_FLAGS=--xla_force_host_platform_device_count=4 python -m benchmarks.scaling \\
        --devices 1 2 4 --batches 65536 --out benchmarks/results/scaling_cpu.json
    # GPUs: python -m benchmarks.scaling --devices 1 2 4 8 --batches 1048576 16777216

Kernels: inverse_dynamics, forward_dynamics, and ``gradient``: d/d(body masses) of the mean
squared inverse-dynamics torque over the batch (the masses replicated, so XLA all-reduces the
per-device gradients). Inputs are placed on the devices before timing; the time is the median
of ``--repeats`` runs of the compiled function, compile apart. Each row: robot, kernel,
dtype, batch, devices, us/state, speed-up over one device and parallel efficiency.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn
from jaxdyn import parallel

from .common import device_name, load_robot, random_states

KERNELS = ("inverse_dynamics", "forward_dynamics", "gradient")


def kernel_and_args(model, kernel, states, mesh):
    """(function of the placed arguments, placed arguments)."""
    q, qd, qdd, tau = states
    if kernel == "gradient":
        def loss(mass, q, qd, qdd):
            m = model.replace(mass=mass)
            return jnp.mean(jax.vmap(lambda *x: jaxdyn.inverse_dynamics(m, *x))(q, qd, qdd) ** 2)
        return jax.grad(loss), (parallel.replicate(model.mass, mesh),
                                *parallel.shard((q, qd, qdd), mesh))
    if kernel == "inverse_dynamics":
        fn = jax.vmap(jaxdyn.inverse_dynamics, (None, 0, 0, 0))
        return fn, (parallel.replicate(model, mesh), *parallel.shard((q, qd, qdd), mesh))
    if kernel == "forward_dynamics":
        fn = jax.vmap(jaxdyn.forward_dynamics, (None, 0, 0, 0))
        return fn, (parallel.replicate(model, mesh), *parallel.shard((q, qd, tau), mesh))
    raise ValueError(f"unknown kernel {kernel!r}; kernels: {KERNELS}")


def time_compiled(fn, args, repeats):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        runs.append(time.perf_counter() - t0)
    return compile_s, float(np.median(runs))


def run(args):
    devices = jax.devices()
    rows = []
    for robot in args.robots:
        model64 = load_robot(robot) if robot != "panda_embedded" else jaxdyn.robots.panda()
        for dtype in args.dtypes:
            model = model64.astype(np.dtype(dtype))
            for batch in args.batches:
                states = [x.astype(dtype) for x in random_states(model64, batch)]
                for kernel in args.kernels:
                    base = None
                    for n in args.devices:
                        if n > len(devices):
                            print(f"skip {n} devices: only {len(devices)}")
                            continue
                        mesh = parallel.batch_mesh(devices[:n])
                        fn, placed = kernel_and_args(model, kernel, states, mesh)
                        compile_s, run_s = time_compiled(fn, placed, args.repeats)
                        base = run_s if n == args.devices[0] else base
                        speedup = base / run_s * args.devices[0]
                        row = {"robot": robot, "kernel": kernel, "dtype": dtype, "batch": batch,
                               "devices": n, "us_per_state": 1e6 * run_s / batch,
                               "seconds": run_s, "compile_s": compile_s,
                               "speedup": speedup, "efficiency": speedup / n,
                               "device": device_name()}
                        rows.append(row)
                        print(f"{robot:8s} {kernel:17s} {dtype:8s} B={batch:<9d} devices={n}: "
                              f"{row['us_per_state']:.4f} us/state, speed-up {speedup:.2f}, "
                              f"efficiency {row['efficiency']:.2f} (compile {compile_s:.1f} s)",
                              flush=True)
    return rows


def markdown(rows) -> str:
    """One row per (robot, kernel, dtype, batch): us/state and speed-up per device count."""
    counts = sorted({r["devices"] for r in rows})
    head = "| robot | kernel | dtype | batch | " + " | ".join(
        f"{n} device{'s' if n > 1 else ''}" for n in counts) + " |"
    lines = [head, "|" + "---|" * (4 + len(counts))]
    keys = []
    for r in rows:
        k = (r["robot"], r["kernel"], r["dtype"], r["batch"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        cells = []
        for n in counts:
            m = [r for r in rows if (r["robot"], r["kernel"], r["dtype"], r["batch"]) == k
                 and r["devices"] == n]
            cells.append(f"{m[0]['us_per_state']:.3g} us ({m[0]['speedup']:.2f}x)" if m else "")
        lines.append(f"| {k[0]} | {k[1]} | {k[2]} | {k[3]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", nargs="+", default=["panda", "talos"])
    p.add_argument("--kernels", nargs="+", default=list(KERNELS))
    p.add_argument("--dtypes", nargs="+", default=["float32"])
    p.add_argument("--batches", nargs="+", type=int, default=[65536])
    p.add_argument("--devices", nargs="+", type=int, default=[1, 2, 4])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--out", default=None, help="JSON file for the rows")
    args = p.parse_args(argv)
    if "float64" in args.dtypes:
        jax.config.update("jax_enable_x64", True)
    rows = run(args)
    print(markdown(rows))
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump({"device": device_name(), "n_devices": len(jax.devices()),
                       "xla_flags": os.environ.get("XLA_FLAGS", ""), "rows": rows}, f, indent=1)
        print("wrote", args.out)
    return rows


if __name__ == "__main__":
    main()
