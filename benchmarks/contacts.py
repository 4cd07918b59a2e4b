"""jaxdyn.contacts against Pinocchio's contact dynamics: the same states and contacts, in one
process, medians of repeats.

    python -m benchmarks.contacts                 # make bench: B = 4096, docs block "contacts"
    python -m benchmarks.contacts --robots solo12 --batches 1,4096 --dtypes float32

Kernels (jaxdyn | Pinocchio, one call per state in a Python loop, as the ``crba`` row of
``benchmarks.run``; Pinocchio has no batched ``InParallel`` form of these):

* ``constrained_forward_dynamics`` | ``constraintDynamics``
* ``d_constrained_forward_dynamics`` (``constrained_forward_dynamics_derivatives``) |
  ``constraintDynamics`` + ``computeConstraintDynamicsDerivatives``
* ``impulse_dynamics`` | ``impulseDynamics``
* ``d_impulse_dynamics`` (``impulse_dynamics_derivatives``) | ``impulseDynamics`` +
  ``computeImpulseDynamicsDerivatives``
* ``frame_velocity_derivatives``, ``frame_acceleration_derivatives`` of the first contact's
  frame, ``"local"`` | ``computeForwardKinematicsDerivatives`` +
  ``getFrameVelocityDerivatives`` / ``getFrameAccelerationDerivatives`` (``LOCAL``)

Contacts (``CONTACTS``): Solo12 on its four feet (3-D, world-aligned), Talos on both soles
(6-D, local), the Panda's hand held (6-D, local); no Baumgarte gains; restitution 0. Before a
robot is timed, jaxdyn's float64 results on a few states are compared with Pinocchio's
(``max_err_vs_pinocchio`` in its rows). jaxdyn runs on every core (``jaxdyn.use_cpu_cores``);
Pinocchio on one.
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
from jaxdyn import contacts as C

from .common import (
    ROBOTS,
    ROOT,
    erd_path,
    load_robot,
    machine,
    machine_line,
    random_states,
    time_jax,
    time_python,
)
from .run import update_docs

#: robot -> (targets, type, reference)
CONTACTS = {"solo12": (("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"), 3, "local_world_aligned"),
            "talos": (("left_sole_link", "right_sole_link"), 6, "local"),
            "panda": (("panda_hand",), 6, "local")}
KERNELS = ("constrained_forward_dynamics", "d_constrained_forward_dynamics",
           "impulse_dynamics", "d_impulse_dynamics", "frame_velocity_derivatives",
           "frame_acceleration_derivatives")
NAMES = {"constrained_forward_dynamics": "constrained FD",
         "d_constrained_forward_dynamics": "d constrained FD",
         "impulse_dynamics": "impulse", "d_impulse_dynamics": "d impulse",
         "frame_velocity_derivatives": "frame velocity derivatives",
         "frame_acceleration_derivatives": "frame acceleration derivatives"}


def jaxdyn_kernel(model, cs, kernel: str):
    """A function of one state ``(q, qd, tau)`` for ``kernel``."""
    return {
        "constrained_forward_dynamics":
            lambda q, qd, tau: C.constrained_forward_dynamics(model, q, qd, tau, cs),
        "d_constrained_forward_dynamics":
            lambda q, qd, tau: C.constrained_forward_dynamics_derivatives(model, q, qd, tau, cs),
        "impulse_dynamics": lambda q, qd, tau: C.impulse_dynamics(model, q, qd, cs),
        "d_impulse_dynamics": lambda q, qd, tau: C.impulse_dynamics_derivatives(model, q, qd, cs),
        # the first contact's frame, "local"; tau stands in for qdd
        "frame_velocity_derivatives": lambda q, qd, tau: jaxdyn.frame_velocity_derivatives(
            model, q, qd, cs.targets[0], reference="local"),
        "frame_acceleration_derivatives":
            lambda q, qd, tau: jaxdyn.frame_acceleration_derivatives(
                model, q, qd, tau, cs.targets[0], reference="local"),
    }[kernel]


class PinocchioContacts:
    """Pinocchio's model of the robot with the same contacts, states converted once."""

    def __init__(self, name, model, cs, states):
        import pinocchio as pin

        sys.path.insert(0, os.path.join(ROOT, os.pardir, "tests"))
        from reference import PinocchioMap

        self.pin = pin
        rel, floating = ROBOTS[name]
        path = erd_path(rel)
        self.model = (pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if floating
                      else pin.buildModelFromUrdf(path))
        pm = PinocchioMap(model, self.model)
        self.P = pm.P
        q, qd, _, tau = states
        self.q = [pm.q(x) for x in q]
        self.v, self.tau = [pm.P @ x for x in qd], [pm.P @ x for x in tau]
        self.cms = pin.StdVec_RigidConstraintModel()
        for k, target in enumerate(cs.targets):
            f = self.model.frames[self.model.getFrameId(target)]
            kind = pin.ContactType.CONTACT_3D if cs.types[k] == 3 else pin.ContactType.CONTACT_6D
            frame = (pin.ReferenceFrame.LOCAL if cs.references[k] == "local"
                     else pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            self.cms.append(pin.RigidConstraintModel(kind, self.model, f.parentJoint,
                                                     f.placement, 0, pin.SE3.Identity(), frame))
        self.cds = pin.StdVec_RigidConstraintData()
        for cm in self.cms:
            self.cds.append(cm.createData())
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(cs.targets[0])
        pin.initConstraintDynamics(self.model, self.data, self.cms, self.cds)
        self.settings = pin.ProximalSettings(1e-12, 0.0, 1)

    def call(self, kernel: str, k: int):
        """``kernel`` at state k; returns (qdd or qd_plus in jaxdyn's order, lam/impulse in
        Pinocchio's order)."""
        pin, m, d, cms, cds, s = (self.pin, self.model, self.data, self.cms, self.cds,
                                  self.settings)
        if kernel.startswith("frame_"):
            pin.computeForwardKinematicsDerivatives(m, d, self.q[k], self.v[k], self.tau[k])
            local = pin.ReferenceFrame.LOCAL
            if kernel == "frame_velocity_derivatives":
                return pin.getFrameVelocityDerivatives(m, d, self.frame, local)
            return pin.getFrameAccelerationDerivatives(m, d, self.frame, local)
        if kernel in ("constrained_forward_dynamics", "d_constrained_forward_dynamics"):
            out = pin.constraintDynamics(m, d, self.q[k], self.v[k], self.tau[k], cms, cds, s)
            if kernel.startswith("d_"):
                pin.computeConstraintDynamicsDerivatives(m, d, cms, cds, s)
            return self.P.T @ out, np.array(d.lambda_c)
        out = pin.impulseDynamics(m, d, self.q[k], self.v[k], cms, cds, 0.0, s)
        if kernel.startswith("d_"):
            pin.computeImpulseDynamicsDerivatives(m, d, cms, cds, 0.0, s)
        return self.P.T @ out, np.array(d.impulse_c)

    def loop(self, kernel: str, n: int):
        def run():
            for k in range(n):
                self.call(kernel, k)
        return run


def rows_to_pin(types) -> np.ndarray:
    """Our stacked rows in Pinocchio's order ([linear; angular] per 6-D contact)."""
    order, start = [], 0
    for d in types:
        order += (list(range(start, start + 3)) if d == 3
                  else list(range(start + 3, start + 6)) + list(range(start, start + 3)))
        start += d
    return np.asarray(order)


def check(model, cs, pb, states, n=3) -> float:
    """The largest relative difference of jaxdyn's float64 (qdd, lam) and (qd_plus, impulse)
    from Pinocchio's on ``n`` states."""
    q, qd, _, tau = states
    order, worst = rows_to_pin(cs.types), 0.0
    for kernel in ("constrained_forward_dynamics", "impulse_dynamics"):
        fn = jax.jit(jaxdyn_kernel(model, cs, kernel))
        for k in range(n):
            ours = fn(q[k], qd[k], tau[k])
            ref = pb.call(kernel, k)
            for a, b in zip((np.asarray(ours[0]), np.asarray(ours[1])[order]), ref):
                worst = max(worst, float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))))
    return worst


def cast(cs, dtype):
    """The contact set's float arrays in ``dtype``."""
    return jax.tree_util.tree_map(lambda x: x.astype(dtype) if x.dtype.kind == "f" else x, cs)


def run(args) -> list[dict]:
    rows = []
    for name in args.robots:
        model = load_robot(name)
        targets, kind, ref = CONTACTS[name]
        cs = C.contacts(model, targets, kind, ref)
        states = random_states(model, max(args.batches), seed=0)
        pb = PinocchioContacts(name, model, cs, states)
        err = check(model, cs, pb, states)
        print(f"{name}: {len(targets)} contacts ({kind}-D, {ref}), jaxdyn float64 against "
              f"Pinocchio: {err:.1e}", flush=True)
        common = dict(robot=name, contacts=f"{len(targets)} x {kind}-D {ref}",
                      max_err_vs_pinocchio=err)
        for kernel in args.kernels:
            for batch in args.batches:
                for dtype in args.dtypes:
                    m, c = model.astype(dtype), cast(cs, dtype)
                    arrays = [jax.device_put(jnp.asarray(x[:batch], dtype))
                              for x in (states[0], states[1], states[3])]
                    compile_s, run_s = time_jax(jax.vmap(jaxdyn_kernel(m, c, kernel)), arrays,
                                                args.repeats)
                    rows.append(dict(common, library="jaxdyn", kernel=kernel, dtype=dtype,
                                     batch=batch, compile_s=compile_s, run_s=run_s,
                                     per_state_us=1e6 * run_s / batch))
                    print(f"  jaxdyn {kernel} {dtype} B={batch}: {rows[-1]['per_state_us']:.2f}"
                          f" µs/state (compile {compile_s:.1f} s)", flush=True)
                n = min(batch, args.pinocchio_max_batch)
                run_s = time_python(pb.loop(kernel, n), args.repeats)
                rows.append(dict(common, library="pinocchio", kernel=kernel, dtype="float64",
                                 batch=batch, run_batch=n, run_s=run_s,
                                 per_state_us=1e6 * run_s / n))
                print(f"  pinocchio {kernel} B={n}: {rows[-1]['per_state_us']:.2f} µs/state",
                      flush=True)
    return rows


def markdown(rows: list[dict], batch: int, machine_record: dict | None = None,
             cores: int | None = None) -> str:
    """jaxdyn (float32 / float64) and Pinocchio (float64), µs per state at ``batch``, with
    jaxdyn's speed-up over Pinocchio on one core and on ``cores`` (default: jaxdyn's devices)
    cores, its one-core time divided by their number (Pinocchio's contact functions have no
    parallel form in Python)."""
    cores = cores or jax.device_count()
    at = [r for r in rows if r["batch"] == batch]
    pick = lambda lib, robot, kernel, dtype: next(
        (r for r in at if (r["library"], r["robot"], r["kernel"], r["dtype"]) ==
         (lib, robot, kernel, dtype)), None)
    lines = [f"Machine: {machine_line(machine_record)}.", "",
             f"B = {batch}, µs per state (jaxdyn on every core; Pinocchio one call per state on "
             "one core; the last column against Pinocchio on as many cores, its time divided "
             "by their number).",
             "", "| robot | contacts | kernel | jaxdyn float32 | jaxdyn float64 | Pinocchio | "
             "x Pinocchio (f32 / f64) | x Pinocchio, same cores (f32 / f64) |",
             "|---|---|---|---|---|---|---|---|"]
    robots = list(dict.fromkeys(r["robot"] for r in at))
    for robot in robots:
        for kernel in KERNELS:
            p = pick("pinocchio", robot, kernel, "float64")
            ours = [pick("jaxdyn", robot, kernel, d) for d in ("float32", "float64")]
            if p is None or None in ours:
                continue
            speed = lambda n, p=p, ours=ours: " / ".join(
                f"{p['per_state_us'] / n / r['per_state_us']:.2f}x" for r in ours)
            lines.append(f"| {robot} | {p['contacts']} | {NAMES[kernel]} | "
                         f"{ours[0]['per_state_us']:.3g} | {ours[1]['per_state_us']:.3g} | "
                         f"{p['per_state_us']:.3g} | {speed(1)} | {speed(cores)} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--robots", default="panda,solo12,talos", type=lambda s: s.split(","),
                   help=f"of {list(CONTACTS)}")
    p.add_argument("--kernels", default=",".join(KERNELS), type=lambda s: s.split(","))
    p.add_argument("--batches", default="4096", type=lambda s: [int(x) for x in s.split(",")])
    p.add_argument("--dtypes", default="float32,float64", type=lambda s: s.split(","))
    p.add_argument("--pinocchio-max-batch", default=1024, type=int,
                   help="states in Pinocchio's Python loop (its per-state time does not "
                        "depend on the batch)")
    p.add_argument("--cores", default=None, type=int, help="CPU devices for jaxdyn")
    p.add_argument("--repeats", default=5, type=int)
    p.add_argument("--out", default=os.path.join(ROOT, "results", "contacts_cpu.json"))
    p.add_argument("--docs", default=None, metavar="NAME",
                   help="rewrite the bench:NAME block of docs/performance.md")
    args = p.parse_args(argv)
    for kernel in args.kernels:
        if kernel not in KERNELS:
            raise SystemExit(f"unknown kernel {kernel!r}; kernels: {list(KERNELS)}")
    jaxdyn.use_cpu_cores(args.cores)
    jax.config.update("jax_enable_x64", True)
    rows = run(args)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"machine": machine(), "rows": rows, "argv": sys.argv[1:]}, f, indent=1)
    table = markdown(rows, max(args.batches), machine())
    print(table)
    if args.docs:
        update_docs(table, args.docs)


if __name__ == "__main__":
    main()
