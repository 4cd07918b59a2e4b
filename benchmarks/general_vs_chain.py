"""Same card, same states: the chain kernels (jaxdyn.kernels) against the general kernels
(jaxdyn.dynamics' ``_*_general``, walked per the backend's tree strategy) for ID, M and FD.

    python -m benchmarks.general_vs_chain --robots panda talos --batch 1048576
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.common import load_robot, random_states
from jaxdyn import dynamics, kernels


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--robots", nargs="+", default=["panda", "talos"])
    p.add_argument("--batch", type=int, default=1048576)
    p.add_argument("--repeats", type=int, default=10)
    a = p.parse_args()
    print("device:", jax.devices()[0].device_kind)
    for robot in a.robots:
        m = load_robot(robot).astype(jnp.float32)
        q, qd, qdd, tau = (jnp.asarray(x, jnp.float32) for x in random_states(m, a.batch))
        pairs = {
            "inverse_dynamics": ((q, qd, qdd), kernels.rnea, dynamics.rnea_general),
            "mass_matrix": ((q,), kernels.crba, dynamics.mass_matrix_general),
            "forward_dynamics": ((q, qd, tau), kernels.aba, dynamics.forward_dynamics_general),
        }
        for kernel, (args, chain, general) in pairs.items():
            for name, fn in (("chain", chain), ("general", general)):
                f = jax.jit(jax.vmap(lambda *s, fn=fn, m=m: fn(m, *s)))
                t = time.perf_counter()
                c = f.lower(*args).compile()
                tc = time.perf_counter() - t
                jax.block_until_ready(c(*args))
                ts = []
                for _ in range(a.repeats):
                    t = time.perf_counter()
                    jax.block_until_ready(c(*args))
                    ts.append(time.perf_counter() - t)
                print(f"{robot:6s} {kernel:17s} {name:8s} B={a.batch} compile {tc:5.2f} s "
                      f"{np.median(ts) / a.batch * 1e6:.4f} us/state", flush=True)


if __name__ == "__main__":
    main()
