"""The fused kernels (``jaxdyn.kernels.fused``, issue 26) against the chain kernels and MJX on
one GPU: the same states, in one process, medians of repeats.

    python -m benchmarks.fused --robots panda,talos --batches 65536,1048576 --out f.json

For each robot, dtype and kernel (``--kernels``: inverse dynamics, with the reverse-mode
gradient of a loss through it as ``grad-*``, the mass matrix, forward dynamics (and its
gradient), and ``inverse_dynamics_derivatives`` / ``forward_dynamics_derivatives``, the
three matrices stacked), the joint-torque ``regressor`` and ``grad_inertial`` (the gradient of
a mean squared inverse-dynamics error in the bodies' masses and inertias, identification's
gradient: through the regressor on the fused path): the fused results against
the chain kernels' (``jax.vmap`` of the public function) on 4096 states (max relative error),
then each variant's compile seconds
(``jit(f).lower(...).compile()``) and median run seconds: ``chain``, ``fused-xla``,
``fused-pallas-b<block>`` for each ``--blocks``, and ``mjx`` (``--mjx``). Every row also gives
the state bytes a kernel must move (inputs read once, outputs written once) over its run time,
against the card's copy bandwidth measured in the same run (``x + 1`` over 4 GiB).

``--lower-for-cuda`` needs no GPU: it times tracing each Pallas kernel and lowering it for
CUDA (Pallas' Triton lowering, into the Triton module XLA compiles on a GPU) and reports the
module's size, the part of a GPU compile that runs in Python.
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn
from jaxdyn.kernels import fused

from . import common
from . import run as bench


def copy_bandwidth() -> float:
    """Bytes read plus written per second by ``x + 1`` over 4 GiB (float32)."""
    x = jnp.ones((1 << 30,), jnp.float32)
    f = jax.jit(lambda a: a + 1.0)
    f(x).block_until_ready()
    ts = []
    for _ in range(10):
        t = time.perf_counter()
        f(x).block_until_ready()
        ts.append(time.perf_counter() - t)
    del x
    return 2 * 4 * 2**30 / float(np.median(ts))


def variants(model, blocks, kernel):
    """name -> batched function of (q, qd, qdd, tau) for ``kernel``."""
    chain = model.with_compute(kernels="chain")
    pallas = model.with_compute(kernels="fused")
    if kernel == "mass_matrix":
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jaxdyn.mass_matrix(m, q))
        out = {"chain": one(chain), "public-fused": one(pallas),
               "fused-xla": lambda q, qd, qdd, tau: fused.mass_matrix(model, q, impl="xla")}
        batched = lambda b: lambda q, qd, qdd, tau: fused.mass_matrix(model, q, block=b)
    elif kernel == "forward_dynamics":
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jaxdyn.forward_dynamics(m, q, qd, tau))
        grad = lambda m: jax.vmap(jax.grad(lambda q, qd, qdd, tau: jnp.sum(
            jaxdyn.forward_dynamics(m, q, qd, tau) ** 2)))
        out = {"chain": one(chain), "public-fused": one(pallas), "grad-chain": grad(chain),
               "grad-fused": grad(pallas),
               "fused-xla": lambda q, qd, qdd, tau: fused.forward_dynamics(model, q, qd, tau,
                                                                           impl="xla")}
        out["fused-xla-cholesky"] = lambda q, qd, qdd, tau: fused.forward_dynamics_cholesky(
            model, q, qd, tau, impl="xla")
        cholesky = lambda b: lambda q, qd, qdd, tau: fused.forward_dynamics_cholesky(
            model, q, qd, tau, block=b)
        for b in blocks:  # the Cholesky route (M and its sparse factorisation)
            out[f"fused-pallas-cholesky-b{b}"] = cholesky(b)
        batched = lambda b: lambda q, qd, qdd, tau: fused.forward_dynamics(model, q, qd, tau,
                                                                           block=b)
    elif kernel == "inverse_dynamics_derivatives":
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jnp.stack(
            jaxdyn.inverse_dynamics_derivatives(m, q, qd, qdd)))
        stacked = lambda impl, b=128: lambda q, qd, qdd, tau: jnp.stack(
            fused.inverse_dynamics_derivatives(model, q, qd, qdd, impl=impl, block=b), 1)
        out = {"chain": one(chain), "public-fused": one(pallas), "fused-xla": stacked("xla")}
        batched = lambda b: stacked("pallas", b)
    elif kernel == "regressor":
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jaxdyn.regressor(m, q, qd, qdd))
        out = {"chain": one(chain), "public-fused": one(pallas),
               "fused-xla": lambda q, qd, qdd, tau: fused.regressor(model, q, qd, qdd,
                                                                    impl="xla")}
        batched = lambda b: lambda q, qd, qdd, tau: fused.regressor(model, q, qd, qdd, block=b)
    elif kernel == "grad_inertial":
        def grad(m):
            def loss(mass, inertia, q, qd, qdd, tau):
                moved = m.replace(mass=mass, inertia=inertia)
                tau_id = jax.vmap(lambda *s: jaxdyn.inverse_dynamics(moved, *s))(q, qd, qdd)
                return jnp.mean((tau_id - tau) ** 2)
            g = jax.grad(loss, argnums=(0, 1))
            return lambda q, qd, qdd, tau: jnp.concatenate(
                [x.ravel() for x in g(m.mass, m.inertia, q, qd, qdd, tau)])
        out = {"chain": grad(chain), "public-fused": grad(pallas),
               "public-fused-xla": grad(model.with_compute(kernels="fused-xla"))}
        batched = None
    elif kernel == "forward_dynamics_derivatives":
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jnp.stack(
            jaxdyn.forward_dynamics_derivatives(m, q, qd, tau)))
        out = {"chain": one(chain), "public-fused": one(pallas)}
        batched = None
    else:
        one = lambda m: jax.vmap(lambda q, qd, qdd, tau: jaxdyn.inverse_dynamics(m, q, qd, qdd))
        grad = lambda m: jax.vmap(jax.grad(lambda q, qd, qdd, tau: jnp.sum(
            jaxdyn.inverse_dynamics(m, q, qd, qdd) ** 2)))
        # public-fused: the public function on the fused path (its custom_vmap: one call)
        out = {"chain": one(chain), "public-fused": one(pallas), "grad-chain": grad(chain),
               "grad-fused": grad(pallas),
               "fused-xla": lambda q, qd, qdd, tau: fused.inverse_dynamics(model, q, qd, qdd,
                                                                           impl="xla")}
        batched = lambda b: lambda q, qd, qdd, tau: fused.inverse_dynamics(model, q, qd, qdd,
                                                                           block=b)
    for b in blocks if batched else ():
        out[f"fused-pallas-b{b}"] = batched(b)
    return out


def state_bytes(model, dtype, kernel) -> int:
    """Inputs read and outputs written once: q, qd, qdd and tau (ID); q, qd, tau and qdd (FD);
    q and M (M); q, qd, qdd (or tau) and three (nv, nv) matrices (derivatives); q, qd, qdd and
    Y (regressor); q, qd, qdd, tau (grad_inertial)."""
    n = model.nq + 3 * model.nv
    if kernel == "regressor":
        n = model.nq + 2 * model.nv + model.nv * (10 * model.nbodies + 3 * model.nv)
    elif kernel == "mass_matrix":
        n = model.nq + model.nv ** 2
    elif kernel.endswith("_derivatives"):
        n = model.nq + 2 * model.nv + 3 * model.nv ** 2
    return n * np.dtype(dtype).itemsize


#: The batched kernels' state arguments (q, qd, qdd, tau) -> theirs.
KERNEL_ARGS = {"inverse_dynamics": lambda q, qd, qdd, tau: (q, qd, qdd),
               "mass_matrix": lambda q, qd, qdd, tau: (q,),
               "forward_dynamics": lambda q, qd, qdd, tau: (q, qd, tau),
               "inverse_dynamics_derivatives": lambda q, qd, qdd, tau: (q, qd, qdd),
               "regressor": lambda q, qd, qdd, tau: (q, qd, qdd),
               "grad_inverse_dynamics": lambda q, qd, qdd, tau: (q, qd, qdd),
               "forward_dynamics_cholesky": lambda q, qd, qdd, tau: (q, qd, tau)}


def lowering_rows(robot, model, kernels, batch, block):
    """Rows of seconds to trace and lower each Pallas kernel for CUDA (no GPU needed), with
    the size of the lowered module's text (the Triton IR is embedded in it);
    ``grad_inverse_dynamics``: the reverse-mode gradient of a sum of squared torques in the
    state through the fused rules (the ID and derivative kernels)."""
    states = [jnp.zeros((batch, n), model.dtype) for n in (model.nq, model.nv, model.nv,
                                                            model.nv)]
    rows = []
    for kernel in kernels:
        args = KERNEL_ARGS[kernel](*states)
        batched = fused.BATCHED.get(kernel, fused.forward_dynamics_cholesky)
        fn = lambda *a, batched=batched: batched(model, *a, block=block)
        if kernel == "grad_inverse_dynamics":  # the public rule's kernels, not interpreted
            fn = jax.grad(lambda *a: jnp.sum(jax.vmap(
                lambda *s: fused.inverse_dynamics_one(
                    model, *s, reference=jaxdyn.dynamics.chain_inverse_dynamics))(*a) ** 2),
                argnums=(0, 1, 2))
        t0 = time.perf_counter()
        text = jax.jit(fn).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
        rows.append(dict(robot=robot, kernel=kernel, dtype=str(model.dtype), batch=batch,
                         block=block, lower_s=time.perf_counter() - t0, module_chars=len(text)))
        print(f"  {robot} {kernel:<30} traced and lowered for CUDA in "
              f"{rows[-1]['lower_s']:6.2f} s  ({len(text) / 1e6:.1f} M characters)")
    return rows


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="panda,talos", type=lambda s: s.split(","))
    p.add_argument("--batches", default="65536,1048576",
                   type=lambda s: [int(x) for x in s.split(",")])
    p.add_argument("--dtypes", default="float32", type=lambda s: s.split(","))
    p.add_argument("--blocks", default="64,128,256", type=lambda s: [int(x) for x in s.split(",")])
    p.add_argument("--kernels", default="inverse_dynamics,mass_matrix,forward_dynamics",
                   type=lambda s: s.split(","))
    p.add_argument("--mjx", action="store_true", help="time MJX too")
    p.add_argument("--repeats", default=20, type=int)
    p.add_argument("--out", default=None)
    p.add_argument("--lower-for-cuda", action="store_true",
                   help="only time tracing and lowering the Pallas kernels for CUDA (no GPU)")
    a = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # float64 rows; float32 ones stay float32
    if a.lower_for_cuda:
        rows = [row for robot in a.robots for dtype in a.dtypes
                for row in lowering_rows(robot, common.load_robot(robot).astype(np.dtype(dtype)),
                                         [k for k in a.kernels if k in KERNEL_ARGS],
                                         a.batches[0], a.blocks[0])]
        result = {"machine": common.machine(), "rows": rows}
        if a.out:
            with open(a.out, "w") as f:
                json.dump(result, f, indent=1)
        return result
    bw = copy_bandwidth()
    device = common.device_name()
    print(f"{device}; copy bandwidth {bw / 1e12:.2f} TB/s\n{common.machine_line()}")
    rows = []
    for robot in a.robots:
        model64 = common.load_robot(robot)
        for dtype_name, kernel in [(d, k) for d in a.dtypes for k in a.kernels]:
            dtype = np.dtype(dtype_name)
            model = model64.astype(dtype)
            fns = variants(model, a.blocks, kernel)
            # Correctness first: every variant against the chain kernels on 4096 states.
            check = [jnp.asarray(x, dtype) for x in common.random_states(model64, 4096, seed=1)]
            refs = {k: np.asarray(jax.jit(fns[k])(*check), np.float64)
                    for k in ("chain", "grad-chain") if k in fns}
            errors = {}
            for name, fn in fns.items():
                ref = refs["grad-chain" if name.startswith("grad") else "chain"]
                try:
                    out = np.asarray(jax.jit(fn)(*check), np.float64)
                    errors[name] = float(np.max(np.abs(out - ref)) / np.max(np.abs(ref)))
                except Exception as e:  # noqa: BLE001  (its timing row says why)
                    errors[name] = float("nan")
                    print(f"  {name}: failed: {type(e).__name__}: {str(e)[:300]}")
            print(robot, kernel, dtype_name, "max rel. error vs chain:",
                  {k: f"{v:.1e}" for k, v in errors.items()})
            for batch in a.batches:
                states = [jax.device_put(jnp.asarray(x, dtype))
                          for x in common.random_states(model64, batch)]
                timed = dict(fns)
                for name, fn in timed.items():
                    try:
                        compile_s, run_s = common.time_jax(fn, states, a.repeats)
                    except Exception as e:  # noqa: BLE001  (a row that says why)
                        print(f"  {name}: failed: {type(e).__name__}: {str(e)[:300]}")
                        rows.append(dict(robot=robot, kernel=kernel, dtype=dtype_name, batch=batch,
                                         variant=name, error=f"{type(e).__name__}: {e}"[:500]))
                        continue
                    rows.append(dict(robot=robot, kernel=kernel, dtype=dtype_name, batch=batch,
                                     variant=name,
                                     compile_s=compile_s, run_s=run_s,
                                     us_per_state=1e6 * run_s / batch,
                                     states_per_s=batch / run_s,
                                     bandwidth_fraction=state_bytes(model, dtype, kernel) * batch
                                     / run_s / bw, max_rel_err_vs_chain=errors[name]))
                if a.mjx:
                    try:
                        mjx_states = [np.asarray(x) for x in common.random_states(model64, batch)]
                        out = bench.bench_mjx(model64, kernel, mjx_states, dtype,
                                              a.repeats)
                        if out is None:  # MJX has no such function
                            raise LookupError(f"no MJX {kernel}")
                        rows.append(dict(robot=robot, kernel=kernel, dtype=dtype_name, batch=batch,
                                         variant="mjx",
                                         compile_s=out[0], run_s=out[1],
                                         us_per_state=1e6 * out[1] / batch,
                                         states_per_s=batch / out[1]))
                    except Exception as e:  # noqa: BLE001
                        print(f"  mjx: failed: {type(e).__name__}: {str(e)[:300]}")
                if a.out:  # after every batch: a run stopped at its time limit keeps its rows
                    with open(a.out, "w") as f:
                        json.dump({"device": device, "machine": common.machine(),
                                   "copy_bandwidth": bw, "rows": rows}, f, indent=1)
                here = [r for r in rows if (r["robot"], r["kernel"], r["dtype"], r["batch"])
                        == (robot, kernel, dtype_name, batch)]
                chain = next((r for r in here if r["variant"] == "chain" and "run_s" in r), None)
                for r in here:
                    if "run_s" in r:
                        speedup = chain["run_s"] / r["run_s"] if chain else float("nan")
                        print(f"  {kernel[:2]} B={batch:>8} {r['variant']:<20} "
                              f"compile {r['compile_s']:6.2f} s"
                              f"  {r['us_per_state'] * 1e3:8.3f} ns/state  "
                              f"{r['states_per_s'] / 1e6:9.1f} M/s  x{speedup:5.2f} vs chain"
                              + (f"  {100 * r['bandwidth_fraction']:.1f} % of copy bw"
                                 if "bandwidth_fraction" in r else ""))
    result = {"device": device, "machine": common.machine(), "copy_bandwidth": bw, "rows": rows}
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)
    return result


if __name__ == "__main__":
    main()
