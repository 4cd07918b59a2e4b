"""MuJoCo Warp (``mujoco_warp``) as a benchmark peer, float32 only, as MJX is one in ``run.py``.

    python -m benchmarks.warp --robots panda,solo12 --batch 64

The robot is ``rigid_body_mj_model(model)`` (``to_mjcf``, constraints and passive forces off),
one MuJoCo Warp world per state (``make_data(mj, nworld=B, nconmax=0, njmax=0)``: no constraint
rows, so ``forward`` solves M qacc = f rather than running the solver), the states converted by
``MujocoMap.state``. Kernels, results in MuJoCo's coordinates: ``inverse`` -> ``qfrc_inverse``;
``kinematics``, ``com_pos``, ``crb`` -> ``M`` (MuJoCo's CSR lower triangle, made dense on the
host from the MjModel's ``M_rownnz`` / ``M_colind``, outside the timing); ``forward`` (input
``qfrc_applied`` = tau) -> ``qacc``; ``kinematics``, ``com_pos``, ``com_vel``, ``rne`` ->
``qfrc_bias``. On a CUDA device each kernel is captured once as a CUDA graph and replayed; on
the CPU (one thread runs a launch's threads in turn) it is called directly, or with
``--cpu-graph`` captured and replayed there too (no Python per launch). Timed:
the first call (Warp's module compile or its kernel-cache load, and the graph capture; modules
are shared, so the first kernel pays most) and the median of ``repeats`` further calls, each
ending in ``wp.synchronize()``; inputs are copied in before, outputs out after. ``check``
compares with MuJoCo C (``mj_inverse``, ``mj_fullM``, ``mj_forward``) on a few states.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from jaxdyn.io.mujoco_state import MujocoMap, full_mass_matrix, rigid_body_mj_model

from .common import load_robot, random_states

KERNELS = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "bias_forces")
#: The largest ``check`` error a float32 result may have.
TOLERANCE = 1e-3


class WarpBench:
    """One robot's MuJoCo Warp model and a batch of states on one Warp device.

    Args:
        model: a jaxdyn ``Model``.
        states: ``[q, qd, qdd, tau]``, jaxdyn's, NumPy (B, nq) and (B, nv).
        device: a Warp device (``"cuda:0"``, ``"cpu"``); default ``"cuda:0"`` where CUDA is
            available, else ``"cpu"``.
        graph: capture each kernel as a graph and replay it; default: on CUDA only. Warp
            captures on the CPU too (its launches replayed without Python: about 15x faster
            than direct calls for small batches).
    """

    def __init__(self, model, states, device=None, *, graph=None):
        import mujoco_warp as mjw
        import warp as wp

        self.wp, self.mjw = wp, mjw
        self.device = wp.get_device(device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
        self.graph = self.device.is_cuda if graph is None else bool(graph)
        self.model, self.mj = model, rigid_body_mj_model(model)
        self.inputs = [np.asarray(x, np.float64)
                       for x in MujocoMap(model, self.mj).state(*states)]
        self.batch, self.nv = self.inputs[0].shape[0], self.mj.nv
        with wp.ScopedDevice(self.device):
            self.m = mjw.put_model(self.mj)
            # no constraint rows (they are disabled): else ``forward`` runs the constraint
            # solver on zero rows instead of solving M qacc = qfrc_smooth
            self.d = mjw.make_data(self.mj, nworld=self.batch, nconmax=0, njmax=0)
        self._graphs = {}
        self._reference = None

    def _steps(self, kernel):
        """The MuJoCo Warp calls of ``kernel`` on (m, d), and the name of its output."""
        mjw = self.mjw
        return {
            "inverse_dynamics": ((mjw.inverse,), "qfrc_inverse"),
            "mass_matrix": ((mjw.kinematics, mjw.com_pos, mjw.crb), "M"),
            "forward_dynamics": ((mjw.forward,), "qacc"),
            "bias_forces": ((mjw.kinematics, mjw.com_pos, mjw.com_vel, mjw.rne), "qfrc_bias"),
        }[kernel]

    def _load(self):
        """Copy the states in (``forward`` overwrites ``qacc``, which ``inverse`` reads)."""
        d = self.d
        for field, x in zip((d.qpos, d.qvel, d.qacc, d.qfrc_applied), self.inputs):
            field.assign(x.astype(np.float32))
        self.wp.synchronize()

    def _call(self, kernel):
        """One call of ``kernel``, synchronized; with ``graph``, captured on the first."""
        wp, (steps, _) = self.wp, self._steps(kernel)
        with wp.ScopedDevice(self.device):
            if self.graph:
                if kernel not in self._graphs:
                    with wp.ScopedCapture() as capture:
                        for step in steps:
                            step(self.m, self.d)
                    self._graphs[kernel] = capture.graph
                wp.capture_launch(self._graphs[kernel])
            else:
                for step in steps:
                    step(self.m, self.d)
            wp.synchronize()

    def _result(self, kernel) -> np.ndarray:
        out = getattr(self.d, self._steps(kernel)[1]).numpy().astype(np.float64)
        if kernel != "mass_matrix":
            return out
        rows = np.repeat(np.arange(self.nv), self.mj.M_rownnz)
        cols = np.asarray(self.mj.M_colind)
        M = np.zeros((self.batch, self.nv, self.nv))
        M[:, cols, rows] = out
        M[:, rows, cols] = out
        return M

    def run(self, kernel) -> np.ndarray:
        """``kernel`` at all B states, float64 in MuJoCo's coordinates: (B, nv), or the dense
        (B, nv, nv) mass matrix."""
        self._load()
        self._call(kernel)
        return self._result(kernel)

    def reference(self, n: int) -> dict:
        """MuJoCo C's results at the first ``n`` states, by kernel: (n, nv) or (n, nv, nv)."""
        import mujoco

        n = min(n, self.batch)
        if self._reference is None or len(self._reference["inverse_dynamics"]) < n:
            m, d = self.mj, mujoco.MjData(self.mj)
            out = {k: [] for k in KERNELS}
            for s in range(n):
                d.qpos[:], d.qvel[:], d.qacc[:], d.qfrc_applied[:] = (x[s] for x in self.inputs)
                mujoco.mj_inverse(m, d)
                out["inverse_dynamics"].append(d.qfrc_inverse.copy())
                out["bias_forces"].append(d.qfrc_bias.copy())
                out["mass_matrix"].append(full_mass_matrix(m, d))
                mujoco.mj_forward(m, d)
                out["forward_dynamics"].append(d.qacc.copy())
            self._reference = {k: np.array(v) for k, v in out.items()}
        return {k: v[:n] for k, v in self._reference.items()}

    def check(self, kernel, n: int = 4) -> float:
        """max |Warp - MuJoCo C| / max(1, max |MuJoCo C|) over the first ``n`` states."""
        ref = self.reference(n)[kernel]
        got = self.run(kernel)[:len(ref)]
        return float(np.max(np.abs(got - ref)) / max(1.0, np.max(np.abs(ref))))

    def bench(self, kernel, repeats: int) -> tuple[float, float] | None:
        """(seconds of the first call, with Warp's module compile and the graph capture;
        median seconds of one call over ``repeats``), or None for a kernel not in KERNELS."""
        if kernel not in KERNELS:
            return None
        self._load()
        t0 = time.perf_counter()
        self._call(kernel)
        first = time.perf_counter() - t0
        runs = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            self._call(kernel)
            runs.append(time.perf_counter() - t0)
        return first, float(np.median(runs))


def bench_warp(model, kernel, states, dtype, repeats) -> tuple[float, float] | None:
    """``WarpBench(model, states).bench(kernel, repeats)``, None for any dtype but float32 or
    a kernel not in KERNELS. Raises RuntimeError if the result then differs from MuJoCo C's
    by more than TOLERANCE (``check``)."""
    if np.dtype(dtype) != np.float32 or kernel not in KERNELS:
        return None
    wb = WarpBench(model, states)
    out = wb.bench(kernel, repeats)  # first: the first call is the one that compiles
    err = wb.check(kernel)
    if not err <= TOLERANCE:
        raise RuntimeError(f"MuJoCo Warp {kernel} differs from MuJoCo C by {err:.2e} (> "
                           f"{TOLERANCE:g}) on a robot of nq={model.nq}, nv={model.nv}, "
                           f"{model.nbodies} bodies")
    return out


def main(argv=None):
    import jax
    import warp as wp

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robots", default="panda", type=lambda s: s.split(","))
    p.add_argument("--batch", default=64, type=int)
    p.add_argument("--repeats", default=20, type=int)
    p.add_argument("--device", default=None, help="Warp device (default: cuda:0, else cpu)")
    p.add_argument("--cpu-graph", action="store_true", help="capture graphs on the CPU too")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_x64", True)  # the float64 jaxdyn model and its states
    wp.config.log_level = wp.LOG_WARNING  # no line per compiled module
    for robot in args.robots:
        model = load_robot(robot)
        wb = WarpBench(model, random_states(model, args.batch), args.device,
                       graph=True if args.cpu_graph else None)
        print(f"{robot}: nq {model.nq}, nv {model.nv}, batch {args.batch}, "
              f"warp {wp.__version__} on {wb.device.alias} ({wb.device.name}), "
              f"{'graphs' if wb.graph else 'direct calls'}")
        for kernel in KERNELS:
            first, median = wb.bench(kernel, args.repeats)
            err = wb.check(kernel)
            print(f"  {kernel:17s} check {err:.1e}  first call {first:8.4f} s  median "
                  f"{median * 1e3:9.3f} ms  {median / args.batch * 1e6:8.2f} us/state")


if __name__ == "__main__":
    main()
