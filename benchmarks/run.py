"""jaxdyn against Pinocchio, MJX, frax and jaxsim: the same states, in one process, medians of
repeats.

    python -m benchmarks.run --help
    python -m benchmarks.run                      # the CPU table (make bench)
    python -m benchmarks.run --batches 1,4096,65536,1048576 --peers mjx,frax,jaxsim

Every row: library, kernel, robot, dtype, batch, device, compile seconds (jaxdyn and MJX:
``jit(f).lower(...).compile()``, apart from run time), median run seconds over ``--repeats``
calls, microseconds per state and states per second.

Kernels: inverse_dynamics, mass_matrix, forward_dynamics, bias_forces, and the derivatives
d tau / d(q, qd, qdd) (``d_inverse_dynamics``) and d qdd / d(q, qd, tau)
(``d_forward_dynamics``): ``jaxdyn.inverse_dynamics_derivatives`` and
``forward_dynamics_derivatives``, in the tangent space of q as Pinocchio's are; and
``grad_inverse_dynamics``, reverse mode through ID: ``vmap(grad(lambda q: sum(ID(q, qd,
qdd)**2)))`` (jaxdyn and frax), whose compile time is the point of the row.

Peers: Pinocchio (CPU; ``rneaInParallel`` / ``abaInParallel`` on all cores; ``crba``,
``nonLinearEffects``, ``computeRNEADerivatives``, ``computeABADerivatives`` looped in Python,
one call per state) and MJX (``mjx.inverse``; ``qM`` of ``mjx.fwd_position`` as a dense
``full_m``; ``mjx.forward`` with constraints disabled; ``qfrc_bias`` of ``mjx.fwd_velocity``).
MJX runs at most ``--mjx-max-batch`` states on the CPU (it is slow there); its rows say which
batch they ran. frax and jaxsim (``benchmarks/peers.py``: how they load the same URDF and how
states convert) run at ``--peer-batches``, in the row's dtype, after their float64 values
matched Pinocchio's on a few states (``max_err_vs_pinocchio`` in each row; a peer that
disagrees gets a failed row and is not timed). MuJoCo Warp (``--peers mujoco_warp``, float32;
``benchmarks/warp.py``: each kernel a CUDA graph replayed on a GPU) runs at every batch and is
checked against MuJoCo C after it is timed. ``--jaxdyn-kernels chain,fused`` times jaxdyn's
chain and fused kernels side by side (rows ``jaxdyn-chain``, ``jaxdyn-fused``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

from . import peers
from .common import (
    ROBOTS,
    ROOT,
    device_name,
    erd_path,
    jaxdyn_kernel,
    load_robot,
    machine,
    machine_line,
    random_states,
    time_jax,
    time_python,
)

KERNELS = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "bias_forces",
           "d_inverse_dynamics", "d_forward_dynamics", "grad_inverse_dynamics")
#: Kernels that ``--derivatives-max-batch`` caps.
DERIVATIVE_KERNELS = ("d_inverse_dynamics", "d_forward_dynamics", "grad_inverse_dynamics")
PEERS = ("pinocchio", "mjx", "mujoco_warp", *peers.PEERS)
#: The peers with a column of their own in ``markdown`` where rows have them.
COLUMN_PEERS = ("mujoco_warp", *peers.PEERS)


# ---- jaxdyn ---------------------------------------------------------------------------------


def jaxdyn_library(kernels: str) -> str:
    """The row's library name for ``--jaxdyn-kernels`` choice ``kernels``: ``jaxdyn`` for the
    backend's default path (``"auto"``), ``jaxdyn-chain`` / ``jaxdyn-fused`` when forced."""
    return "jaxdyn" if kernels == "auto" else f"jaxdyn-{kernels}"


def is_jaxdyn(library: str) -> bool:
    return library == "jaxdyn" or library.startswith("jaxdyn-")


def bench_jaxdyn(model, kernel, states, dtype, repeats, kernels: str = "auto"):
    """(compile s, run s) of ``vmap`` of the public function on ``model``'s ``kernels`` path
    (``compute.KERNEL_CHOICES``: the chain kernels, the fused ones, or the backend's choice)."""
    model = model.with_compute(kernels=kernels)
    fn = jax.vmap(jaxdyn_kernel(model.astype(dtype), kernel))
    args = [jax.device_put(jnp.asarray(x, dtype)) for x in states]
    return time_jax(fn, args, repeats)


# ---- Pinocchio ------------------------------------------------------------------------------


class PinocchioBench:
    """Pinocchio's model of the same robot, states converted once (outside the timing)."""

    KERNELS = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "bias_forces",
               "d_inverse_dynamics", "d_forward_dynamics")

    def __init__(self, name: str, model: jaxdyn.Model, states, threads: int):
        import pinocchio as pin

        sys.path.insert(0, os.path.join(ROOT, os.pardir, "tests"))
        from reference import PinocchioMap

        self.pin = pin
        rel, floating = ROBOTS[name]
        path = erd_path(rel)
        self.model = (pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating
                      else pin.buildModelFromUrdf(path))
        pm = PinocchioMap(model, self.model)
        q, qd, qdd, tau = states
        self.q = np.asfortranarray(np.stack([pm.q(x) for x in q], axis=1))
        self.v, self.a, self.tau = (np.asfortranarray(np.stack([pm.v(x) for x in X], axis=1))
                                    for X in (qd, qdd, tau))
        self.threads = threads
        self.pool = pin.ModelPool(self.model, threads)
        self.data = self.model.createData()

    def threads_of(self, kernel: str) -> int:
        """The threads Pinocchio runs ``kernel`` on: ``--threads`` for the InParallel calls,
        one for the Python loops."""
        return self.threads if kernel in ("inverse_dynamics", "forward_dynamics") else 1

    def run(self, kernel: str):
        pin, m, d = self.pin, self.model, self.data
        q, v, a, tau = self.q, self.v, self.a, self.tau
        n = q.shape[1]
        if kernel == "inverse_dynamics":
            return lambda: pin.rneaInParallel(self.threads, self.pool, q, v, a)
        if kernel == "forward_dynamics":
            return lambda: pin.abaInParallel(self.threads, self.pool, q, v, tau)
        per_state = {
            "mass_matrix": lambda k: pin.crba(m, d, q[:, k]),
            "bias_forces": lambda k: pin.nonLinearEffects(m, d, q[:, k], v[:, k]),
            "d_inverse_dynamics": lambda k: pin.computeRNEADerivatives(
                m, d, q[:, k], v[:, k], a[:, k]),
            "d_forward_dynamics": lambda k: pin.computeABADerivatives(
                m, d, q[:, k], v[:, k], tau[:, k]),
        }[kernel]

        def loop():
            for k in range(n):
                per_state(k)

        return loop


# ---- MJX ------------------------------------------------------------------------------------


def mjx_setup(model, states, dtype):
    """(mjx module, mjx model, batched MJX state args) of ``to_mjcf(model)`` with constraints
    and passive forces disabled; the states converted by ``jaxdyn.io.mujoco_state``."""
    from mujoco import mjx

    from jaxdyn.io.mujoco_state import MujocoMap, rigid_body_mj_model

    mj = rigid_body_mj_model(model)
    args = MujocoMap(model, mj).state(*states)
    with jax.enable_x64(np.dtype(dtype) == np.float64):
        mx = mjx.put_model(mj)
    return mjx, mx, [jnp.asarray(x, dtype) for x in args]


def mjx_kernel(mjx, mx, kernel: str):
    def data(qpos, qvel, qacc, qfrc):
        return mjx.make_data(mx).replace(qpos=qpos, qvel=qvel, qacc=qacc, qfrc_applied=qfrc)

    if kernel == "inverse_dynamics":
        return lambda *s: mjx.inverse(mx, data(*s)).qfrc_inverse
    if kernel == "mass_matrix":
        return lambda *s: mjx.full_m(mx, mjx.fwd_position(mx, data(*s)))
    if kernel == "forward_dynamics":
        return lambda *s: mjx.forward(mx, data(*s)).qacc
    if kernel == "bias_forces":
        def bias(*s):
            d = mjx.fwd_position(mx, data(*s))
            return mjx.fwd_velocity(mx, d).qfrc_bias
        return bias
    return None


def bench_mjx(model, kernel, states, dtype, repeats):
    with jax.enable_x64(np.dtype(dtype) == np.float64):
        mjx, mx, args = mjx_setup(model, states, dtype)
        fn = mjx_kernel(mjx, mx, kernel)
        if fn is None:
            return None
        return time_jax(jax.vmap(fn), args, repeats)


# ---- the run --------------------------------------------------------------------------------


def run(args) -> list[dict]:
    rows = []
    device = device_name()
    print(f"device: {device}\nmachine: {machine_line()}", flush=True)

    def emit(**row):
        row.update(device=device)
        row["per_state_us"] = 1e6 * row["run_s"] / row["run_batch"]
        row["states_per_s"] = row["run_batch"] / row["run_s"]
        rows.append(row)
        if args.partial:  # so that a run killed at a time limit still leaves its rows
            with open(args.partial, "w") as f:
                json.dump({"machine": machine(), "rows": rows, "partial": True}, f)
        err = row.get("max_err_vs_pinocchio", row.get("max_err"))
        print(f"{row['library']:9s} {row['robot']:7s} {row['kernel']:21s} {row['dtype']:8s} "
              f"B={row['run_batch']:8d} compile={row.get('compile_s') or 0:6.2f}s "
              f"{row['per_state_us']:10.3f} us/state"
              + ("" if err is None else f"  (err vs {row['checked_against'].split()[0]} "
                 f"{err:.1e})"), flush=True)

    for robot in args.robots:
        model = load_robot(robot)
        states_all = random_states(model, max(args.batches))
        rel, floating = ROBOTS[robot]
        peer_benches = {}  # name -> PeerBench, or the exception that stopped it loading
        timed = args.peer_batches is None or set(args.batches) & set(args.peer_batches)
        for name in (p for p in args.peers if p in peers.PEERS and timed):
            try:
                peer_benches[name] = peers.PeerBench(name, robot, erd_path(rel), floating,
                                                     model, states_all, args.kernels, rel)
            except Exception as e:  # noqa: BLE001 - not installed, no URDF support, ...
                peer_benches[name] = e
        for batch in args.batches:
            states = [x[:batch] for x in states_all]
            pin_bench = None
            if "pinocchio" in args.peers:
                pin_bench = PinocchioBench(robot, model, states, args.threads)
            for kernel in args.kernels:
                if (kernel in DERIVATIVE_KERNELS and args.derivatives_max_batch is not None
                        and batch > args.derivatives_max_batch):
                    print(f"(skipping {kernel} at B={batch} > --derivatives-max-batch)")
                    continue
                for dtype in args.dtypes:
                    for path in args.jaxdyn_kernels:
                        lib = jaxdyn_library(path)
                        try:
                            c, r = bench_jaxdyn(model, kernel, states, dtype, args.repeats,
                                                path)
                            emit(library=lib, robot=robot, kernel=kernel, dtype=dtype,
                                 batch=batch, run_batch=batch, compile_s=c, run_s=r)
                        except Exception as e:  # noqa: BLE001 - e.g. out of device memory
                            failed(rows, lib, robot, kernel, dtype, batch, e)
                    if "mjx" in args.peers and dtype in args.mjx_dtypes and (
                            args.mjx_batches is None or batch in args.mjx_batches):
                        mb = min(batch, args.mjx_max_batch)
                        try:
                            out = bench_mjx(model, kernel, [x[:mb] for x in states], dtype,
                                            args.repeats)
                        except Exception as e:  # noqa: BLE001
                            failed(rows, "mjx", robot, kernel, dtype, batch, e)
                            out = None
                        if out is not None:
                            emit(library="mjx", robot=robot, kernel=kernel, dtype=dtype,
                                 batch=batch, run_batch=mb, compile_s=out[0], run_s=out[1])
                    if "mujoco_warp" in args.peers and dtype == "float32":
                        try:
                            from .warp import bench_warp

                            out = bench_warp(model, kernel, states, dtype, args.repeats)
                        except Exception as e:  # noqa: BLE001 - not installed, a bad check
                            failed(rows, "mujoco_warp", robot, kernel, dtype, batch, e)
                            out = None
                        if out is not None:
                            emit(library="mujoco_warp", robot=robot, kernel=kernel, dtype=dtype,
                                 batch=batch, run_batch=batch, compile_s=out[0], run_s=out[1],
                                 checked_against="mujoco (C)")
                    if args.peer_batches is None or batch in args.peer_batches:
                        for name, pb in peer_benches.items():
                            bench_peer(rows, emit, name, pb, robot, kernel, states, dtype,
                                       batch, args.repeats)
                if pin_bench is not None and kernel in PinocchioBench.KERNELS:
                    r = time_python(pin_bench.run(kernel), args.repeats)
                    emit(library="pinocchio", robot=robot, kernel=kernel, dtype="float64",
                         batch=batch, run_batch=batch, compile_s=None, run_s=r,
                         threads=pin_bench.threads_of(kernel))
    return rows


def bench_peer(rows, emit, name, pb, robot, kernel, states, dtype, batch, repeats):
    """One row of frax or jaxsim (``peers.PeerBench``): timed, or failed with the reason (not
    loaded, an exception, or values that disagree with Pinocchio)."""
    if isinstance(pb, Exception):
        failed(rows, name, robot, kernel, dtype, batch, pb)
        return
    try:
        out = pb.bench(kernel, states, dtype, repeats, time_jax)
    except Exception as e:  # noqa: BLE001 - e.g. out of device memory
        failed(rows, name, robot, kernel, dtype, batch, e)
        return
    if out is None:  # the peer has no such kernel
        return
    fields, bad = out
    if bad:
        failed(rows, name, robot, kernel, dtype, batch, bad, **fields)
    else:
        emit(library=name, robot=robot, kernel=kernel, dtype=dtype, batch=batch,
             run_batch=batch, **fields)


def failed(rows, library, robot, kernel, dtype, batch, error, **fields):
    """A run that could not complete (kept in the JSON as ``error``, left out of tables);
    ``error`` an exception or the reason in words."""
    text = (str(error).splitlines() or [""])[0][:300]
    msg = text if isinstance(error, str) else f"{type(error).__name__}: {text}"
    print(f"{library:9s} {robot:7s} {kernel:21s} {dtype:8s} B={batch:8d} FAILED {msg}",
          flush=True)
    rows.append({"library": library, "robot": robot, "kernel": kernel, "dtype": dtype,
                 "batch": batch, "error": msg, **fields})


def ratios(rows: list[dict]) -> list[dict]:
    """jaxdyn's speed-up (per state) over each peer, per robot, kernel, dtype and batch."""
    out = []
    for r in rows:
        if not is_jaxdyn(r["library"]):
            continue
        for peer in PEERS:
            dt = "float64" if peer == "pinocchio" else r["dtype"]
            match = [p for p in rows if p["library"] == peer and p["robot"] == r["robot"]
                     and p["kernel"] == r["kernel"] and p["batch"] == r["batch"]
                     and p["dtype"] == dt]
            if match:
                out.append({"library": r["library"], "robot": r["robot"],
                            "kernel": r["kernel"], "dtype": r["dtype"],
                            "batch": r["batch"], "peer": peer,
                            "speedup": match[0]["per_state_us"] / r["per_state_us"]})
    return out


def markdown(rows: list[dict], batch: int | None = None,
             machine_record: dict | None = None) -> str:
    """jaxdyn's rows with each peer's µs per state and jaxdyn's speed-up over it (x). The frax
    and jaxsim columns appear where the rows have them."""
    extra = [p for p in COLUMN_PEERS if any(r["library"] == p for r in rows)]
    note = "".join(f"; {p}: same dtype" for p in extra) + (
        ", values checked before timing (the rows' checked_against)" if extra else "") + (
        "; MuJoCo Warp checked against MuJoCo C after timing" if "mujoco_warp" in extra
        else "")
    where = (f"Device: {rows[0]['device']}" if machine_record is None
             else f"Machine: {machine_line(machine_record)}")
    paths = sorted({r["library"] for r in rows if is_jaxdyn(r["library"])})
    path = len(paths) > 1  # a column naming jaxdyn's path when several were timed
    lines = [f"{where}. Microseconds per state (median of repeats); "
             "x = jaxdyn's speed-up over the peer (Pinocchio: float64, all cores for "
             f"ID/FD; MJX: same dtype, batch capped as noted{note}).", "",
             "| robot | kernel | dtype | batch |" + (" jaxdyn path |" if path else "")
             + " jaxdyn µs | compile s | Pinocchio µs | x | "
             "MJX µs (batch) | x |" + "".join(f" {p} µs | x {p} |" for p in extra),
             "|---|---|---|---|" + ("---|" if path else "") + "---|---|---|---|---|---|"
             + "---|---|" * len(extra)]
    for r in rows:
        if not is_jaxdyn(r["library"]) or (batch is not None and r["batch"] != batch):
            continue

        def peer(lib, dt, r=r):
            m = [p for p in rows if p["library"] == lib and p["robot"] == r["robot"]
                 and p["kernel"] == r["kernel"] and p["batch"] == r["batch"]
                 and p["dtype"] == dt]
            return m[0] if m else None

        p, x = peer("pinocchio", "float64"), peer("mjx", r["dtype"])
        cells = [r["robot"], r["kernel"], r["dtype"], str(r["batch"])]
        cells += [r["library"]] if path else []
        cells += [f"{r['per_state_us']:.3g}", f"{r['compile_s']:.2f}"]
        cells += ([f"{p['per_state_us']:.3g}", f"{p['per_state_us'] / r['per_state_us']:.2f}"]
                  if p else ["-", "-"])
        cells += ([f"{x['per_state_us']:.3g} ({x['run_batch']})",
                   f"{x['per_state_us'] / r['per_state_us']:.0f}"] if x else ["-", "-"])
        for lib in extra:
            y = peer(lib, r["dtype"])
            cells += ([f"{y['per_state_us']:.3g}", f"{y['per_state_us'] / r['per_state_us']:.2f}"]
                      if y else ["-", "-"])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: The design goals on the CPU (docs/performance.md): (kernel, peer, speed-up over the peer).
TARGETS = (("inverse_dynamics", "pinocchio", 2.0), ("forward_dynamics", "pinocchio", 2.0),
           ("mass_matrix", "pinocchio", 2.0), ("d_inverse_dynamics", "pinocchio", 1.0),
           ("inverse_dynamics", "mjx", 500.0), ("mass_matrix", "mjx", 500.0),
           ("forward_dynamics", "mjx", 500.0))


def targets(rows: list[dict], batch: int, robots=("panda", "talos"),
            compile_robot: str = "talos", compile_limit_s: float = 3.0) -> str:
    """The design goals (``TARGETS``) with the measured speed-ups (float32 / float64) at
    ``batch``, and jaxdyn's compile time of ID + M + FD for ``compile_robot``."""
    got = {(x["robot"], x["kernel"], x["dtype"], x["peer"]): x["speedup"]
           for x in ratios(rows) if x["batch"] == batch and x["library"] == "jaxdyn"}
    robots = [r for r in robots if any(k[0] == r for k in got)]
    if not robots:
        return ""
    lines = [f"Speed-ups at batch {batch} against the design goals (float32 / float64; a goal "
             "is met when the speed-up reaches it):",
             "", "| goal | " + " | ".join(robots) + " |", "|---|" + "---|" * len(robots)]
    for kernel, peer, need in TARGETS:
        cells = []
        for robot in robots:
            xs = [got.get((robot, kernel, dt, peer)) for dt in ("float32", "float64")]
            cells.append(" / ".join("-" if x is None else f"{x:.2f}x" for x in xs))
        lines.append(f"| {kernel} >= {need:g}x {peer} | " + " | ".join(cells) + " |")
    for dtype in ("float32", "float64"):
        c = [r["compile_s"] for r in rows if r["library"] == "jaxdyn"
             and r["robot"] == compile_robot and r["batch"] == batch and r["dtype"] == dtype
             and r["kernel"] in ("inverse_dynamics", "mass_matrix", "forward_dynamics")]
        if len(c) == 3:
            lines.append(f"| compile ID + M + FD <= {compile_limit_s:g} s ({compile_robot}, "
                         f"{dtype}) | {sum(c):.2f} s |" + " |" * (len(robots) - 1))
    return "\n".join(lines)


def plot(rows: list[dict], path: str):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = sorted({r["robot"] for r in rows})
    kernels = [k for k in KERNELS if any(r["kernel"] == k for r in rows)]
    fig, axes = plt.subplots(len(robots), len(kernels), figsize=(3.2 * len(kernels),
                                                                  2.6 * len(robots)),
                             squeeze=False, sharex=True)
    for i, robot in enumerate(robots):
        for j, kernel in enumerate(kernels):
            ax = axes[i][j]
            for lib in (*sorted({r["library"] for r in rows if is_jaxdyn(r["library"])}),
                        *PEERS):
                for dtype in sorted({r["dtype"] for r in rows}):
                    pts = sorted((r["run_batch"], r["states_per_s"]) for r in rows
                                 if r["library"] == lib and r["robot"] == robot
                                 and r["kernel"] == kernel and r["dtype"] == dtype)
                    if pts:
                        ax.loglog(*zip(*pts), marker="o", label=f"{lib} {dtype}")
            ax.set_title(f"{robot}: {kernel}", fontsize=8)
            ax.tick_params(labelsize=7)
            if i == len(robots) - 1:
                ax.set_xlabel("batch", fontsize=8)
            if j == 0:
                ax.set_ylabel("states / s", fontsize=8)
    axes[0][0].legend(fontsize=6)
    fig.suptitle(rows[0]["device"], fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


#: The page whose ``bench:<NAME>`` blocks ``--docs NAME`` (alias ``--readme NAME``) rewrites.
DOCS_PAGE = os.path.normpath(os.path.join(ROOT, os.pardir, "docs", "performance.md"))


def docs_block(rows: list[dict], batch: int, machine_record: dict | None = None) -> str:
    """The text of a ``bench:<NAME>`` block: the design goals, then jaxdyn's rows at ``batch``
    with each peer's."""
    return targets(rows, batch) + "\n\n" + markdown(rows, batch, machine_record)


def update_docs(table: str, marker: str, path: str = DOCS_PAGE):
    """Replace the text between ``<!-- bench:MARKER:start -->`` and ``...:end -->`` of
    ``path`` (docs/performance.md) by ``table``."""
    text = open(path, encoding="utf-8").read()
    start, end = f"<!-- bench:{marker}:start -->", f"<!-- bench:{marker}:end -->"
    if text.count(start) != 1 or text.count(end) != 1:
        raise SystemExit(f"{path} needs one {start} ... {end} block")
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    with open(path, "w", encoding="utf-8") as f:
        f.write(head + start + "\n" + table + "\n" + end + tail)


def peer_list(s: str) -> list[str]:
    out = [x for x in s.split(",") if x]
    unknown = [x for x in out if x not in PEERS]
    if unknown:
        raise argparse.ArgumentTypeError(f"unknown peers {unknown}; peers: {list(PEERS)}")
    return out


def batch_list(s: str) -> list[int] | None:
    return None if s == "all" else [int(x) for x in s.split(",")]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="ur5,panda,solo12,talos",
                   type=lambda s: s.split(","), help=f"of {list(ROBOTS)}")
    p.add_argument("--kernels", default=",".join(KERNELS), type=lambda s: s.split(","))
    p.add_argument("--batches", default="1,64,4096,65536",
                   type=lambda s: [int(x) for x in s.split(",")])
    p.add_argument("--dtypes", default="float32,float64", type=lambda s: s.split(","))
    p.add_argument("--peers", default=",".join(p for p in PEERS if p != "mujoco_warp"),
                   type=peer_list,
                   help=f"comma list of {list(PEERS)} ('' for none)")
    p.add_argument("--peer-batches", default="4096", type=batch_list,
                   help="batches at which frax and jaxsim run ('all': every batch)")
    p.add_argument("--cores", default=None, type=int,
                   help="CPU devices for jaxdyn (jaxdyn.use_cpu_cores; default: one per usable "
                        "core; 1: one device)")
    p.add_argument("--threads", default=os.cpu_count(), type=int,
                   help="Pinocchio's threads for rneaInParallel/abaInParallel")
    p.add_argument("--jaxdyn-kernels", default="auto", type=lambda s: s.split(","),
                   help="jaxdyn's paths, comma list of auto (the backend's: row 'jaxdyn'), "
                        "chain, fused (rows 'jaxdyn-chain', 'jaxdyn-fused')")
    p.add_argument("--mjx-max-batch", default=4096, type=int)
    p.add_argument("--mjx-batches", default=None, type=lambda s: [int(x) for x in s.split(",")],
                   help="batches at which MJX runs (default: all)")
    p.add_argument("--derivatives-max-batch", default=None, type=int,
                   help="run the derivative kernels only at batches up to this")
    p.add_argument("--mjx-dtypes", default="float32,float64", type=lambda s: s.split(","),
                   help="dtypes at which MJX runs")
    p.add_argument("--repeats", default=5, type=int)
    p.add_argument("--docs-batch", "--readme-batch", dest="docs_batch", default=4096, type=int,
                   help="the batch whose rows go into docs/performance.md (all rows are "
                        "printed)")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/"
                                               "<device>.json)")
    p.add_argument("--partial", default=None, help="JSON rewritten after every row")
    p.add_argument("--docs", "--readme", dest="docs", default=None, metavar="NAME",
                   help="rewrite the bench:NAME block of docs/performance.md (--readme is an "
                        "older name of this flag)")
    args = p.parse_args(argv)
    jaxdyn.use_cpu_cores(args.cores)  # before JAX's first computation
    jax.config.update("jax_enable_x64", True)
    all_rows = run(args)
    rows = [r for r in all_rows if "error" not in r]
    kind = "cpu" if jax.devices()[0].platform == "cpu" else "gpu"
    out = args.out or os.path.join(ROOT, "results", f"{kind}.json")
    os.makedirs(os.path.dirname(out), exist_ok=True)
    with open(out, "w") as f:
        json.dump({"machine": machine(), "rows": all_rows, "ratios": ratios(rows),
                   "argv": sys.argv[1:]}, f, indent=1)
    plot(rows, os.path.splitext(out)[0] + ".png")
    print(markdown(rows))
    print()
    print(targets(rows, args.docs_batch))
    if args.docs:
        update_docs(docs_block(rows, args.docs_batch, machine()), args.docs)


if __name__ == "__main__":
    main()
