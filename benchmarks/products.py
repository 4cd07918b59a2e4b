"""Small matrix products as fused column sums (``model.with_compute(products="columns")``) against
XLA dots (``"dot"``), on the same kernels and states (docs/design.md).

    python -m benchmarks.products --robots panda,talos --batch 4096
"""

from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from .common import device_name, load_robot, random_states, time_jax
from .run import jaxdyn_kernel

KERNELS = ("inverse_dynamics", "mass_matrix", "forward_dynamics")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robots", default="panda,talos", type=lambda s: s.split(","))
    p.add_argument("--batch", default=4096, type=int)
    p.add_argument("--kernels", default=",".join(KERNELS), type=lambda s: s.split(","))
    p.add_argument("--repeats", default=5, type=int)
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    rows = []
    for robot in args.robots:
        model = load_robot(robot).astype(np.float32)
        states = [jnp.asarray(x, jnp.float32) for x in random_states(model, args.batch)]
        for kernel in args.kernels:
            for products in ("columns", "dot"):  # a static option of the model
                fn = jax.vmap(jaxdyn_kernel(model.with_compute(products=products), kernel))
                c, r = time_jax(fn, states, args.repeats)
                rows.append(dict(device=device_name(), robot=robot, kernel=kernel,
                                 products=products, batch=args.batch, compile_s=c, run_s=r,
                                 per_state_us=1e6 * r / args.batch))
                print(f"{robot:7s} {kernel:18s} {products:8s} compile {c:6.2f} s "
                      f"{1e6 * r / args.batch:10.4f} us/state", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
