"""Tree-traversal strategies compared on the same kernels (docs/design.md).

    python -m benchmarks.traversal [--robots panda,talos] [--batch 4096] [--dtype float32]

For each strategy in ``jaxdyn.tree.STRATEGIES`` (the choice is read at trace time, so jit
caches are cleared between strategies): compile seconds (``jit(vmap(f)).lower().compile()``)
and median run microseconds per state of inverse_dynamics, mass_matrix and forward_dynamics,
plus the jaxpr size (equations, nested ones included) of one unbatched inverse_dynamics.
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn
from jaxdyn import tree

from .common import device_name, load_robot, random_states, time_jax
from .run import jaxdyn_kernel

KERNELS = ("inverse_dynamics", "mass_matrix", "forward_dynamics")


def jaxpr_size(jaxpr) -> int:
    n = 0
    for eqn in jaxpr.eqns:
        n += 1
        for p in eqn.params.values():
            for sub in (p if isinstance(p, (list, tuple)) else [p]):
                if hasattr(sub, "jaxpr") and hasattr(sub.jaxpr, "eqns"):
                    n += jaxpr_size(sub.jaxpr)
                elif hasattr(sub, "eqns"):
                    n += jaxpr_size(sub)
    return n


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="panda,talos", type=lambda s: s.split(","))
    p.add_argument("--batch", default=4096, type=int)
    p.add_argument("--kernels", default=",".join(KERNELS), type=lambda s: s.split(","))
    p.add_argument("--strategies", default=",".join(tree.STRATEGIES),
                   type=lambda s: s.split(","))
    p.add_argument("--dtype", default="float32")
    p.add_argument("--repeats", default=5, type=int)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    rows = []
    if True:  # each strategy is a static option of the model (jaxdyn.compute)
        for robot in args.robots:
            model = load_robot(robot)
            states = random_states(model, args.batch)
            for strategy in args.strategies:
                m32 = model.astype(args.dtype).with_compute(strategy=strategy)
                q, qd, qdd = (jnp.asarray(x[0], args.dtype) for x in states[:3])
                eqns = jaxpr_size(jax.make_jaxpr(jaxdyn.inverse_dynamics.__wrapped__)(
                    m32, q, qd, qdd).jaxpr)
                for kernel in args.kernels:
                    fn = jax.vmap(jaxdyn_kernel(m32, kernel))
                    xs = [jnp.asarray(x, args.dtype) for x in states]
                    c, r = time_jax(fn, xs, args.repeats)
                    row = {"robot": robot, "strategy": strategy, "kernel": kernel,
                           "batch": args.batch, "dtype": args.dtype, "compile_s": c,
                           "per_state_us": 1e6 * r / args.batch, "id_jaxpr_eqns": eqns,
                           "device": device_name()}
                    rows.append(row)
                    print(f"{robot:6s} {strategy:9s} {kernel:17s} compile {c:6.2f} s  "
                          f"{row['per_state_us']:8.3f} us/state  (ID jaxpr {eqns} eqns)",
                          flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(rows, f, indent=1)
    return rows


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
