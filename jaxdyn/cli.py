"""Command line: ``python -m jaxdyn demo`` and ``python -m jaxdyn info PATH``.

* ``demo``: inverse dynamics, mass matrix and forward dynamics of the embedded Franka Panda on
  a batch of random states (``jit`` + ``vmap``, float32 unless you enabled x64), with compile
  and run times apart, then a check against MuJoCo MJX (and MuJoCo C in float64) on a sample.
* ``info PATH``: a summary of a URDF or MJCF file as jaxdyn reads it: bodies, joints, nq/nv,
  total mass.

``main(argv)`` returns the exit status: 0 on success, 2 on a usage error or a file that
cannot be read (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math
import os
import sys
import time
import xml.etree.ElementTree as ET

#: Number of states of the demo's comparison with MuJoCo / MJX.
SAMPLE = 64


class CliError(Exception):
    """A problem to report as one line on stderr, with exit status 2."""


def main(argv=None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # --help (0) or a usage error (2): argparse has printed why
        return int(e.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return args.run(args)
    except CliError as e:
        print(f"jaxdyn {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxdyn {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # e.g. `python -m jaxdyn info robot.urdf | head`
        # Python would report the pipe again when it flushes stdout at exit: point stdout
        # at /dev/null first (the recipe of Python's signal module documentation).
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def _parser() -> argparse.ArgumentParser:
    script = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    prog = "python -m jaxdyn" if script in ("", "__main__.py", "-c") else script
    p = argparse.ArgumentParser(
        prog=prog,
        description="jaxdyn: differentiable, batched rigid-body dynamics in pure JAX.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    d = sub.add_parser(
        "demo", help="time batched dynamics of the embedded Panda and check them against MJX",
        description="Evaluate inverse dynamics, the mass matrix and forward dynamics of the "
                    "embedded Franka Panda on a batch of random states with jax.jit + "
                    "jax.vmap, then compare a sample with MuJoCo MJX and MuJoCo C.")
    d.add_argument("--batch", type=_positive_int, default=100_000, metavar="N",
                   help="number of random states (default: 100000)")
    d.add_argument("--chunk", type=_positive_int, default=10_000, metavar="N",
                   help="states per jitted call (default: 10000)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    d.add_argument("--no-mjx", action="store_true",
                   help="skip the MJX comparison (it compiles for about 10-15 s on a 2-core CPU)")
    d.set_defaults(run=_demo)

    i = sub.add_parser(
        "info", help="summarise a URDF or MJCF file",
        description="Print the bodies, joints, nq/nv and total mass of a URDF (.urdf) or "
                    "MJCF (.xml, .mjcf) file as jaxdyn loads it.")
    i.add_argument("path", metavar="PATH", help="a .urdf, .xml or .mjcf file")
    i.add_argument("--floating-base", action="store_true",
                   help="URDF only: give the root link a free joint (6 dofs, 7 coordinates)")
    i.add_argument("--ignore-mimic", action="store_true",
                   help="URDF only: read <mimic> joints as independent joints (as Pinocchio "
                        "does) instead of refusing the file")
    i.add_argument("--invalid-inertia", choices=("raise", "warn"), default="raise",
                   help="URDF only: what a link whose inertia is not positive semi-definite "
                        "gets: refuse the file (raise, the default) or keep it with a "
                        "warning (warn, as Pinocchio does)")
    i.set_defaults(run=_info)
    return p


# --------------------------------------------------------------------------------------------
# demo


def _progress(text: str, final: bool = False, start: bool = False) -> None:
    """A status line, redrawn in place on a terminal; elsewhere (a pipe, a log file) only the
    ``start`` and ``final`` states are printed, one line each."""
    if sys.stdout.isatty():
        print("\r" + text.ljust(78), end="\n" if final else "", flush=True)
    elif final or start:
        print(text, flush=True)


def _demo_kernels() -> dict:
    """The demo's kernels by name, each a function of (model, q, qd, qdd, tau)."""
    import jaxdyn

    return {
        "inverse_dynamics": lambda m, q, qd, qdd, tau: jaxdyn.inverse_dynamics(m, q, qd, qdd),
        "mass_matrix": lambda m, q, qd, qdd, tau: jaxdyn.mass_matrix(m, q),
        "forward_dynamics": lambda m, q, qd, qdd, tau: jaxdyn.forward_dynamics(m, q, qd, tau),
    }


def _demo(args) -> int:
    """``demo``: time the kernels on a batch of random states, check them against each other
    and, on a sample, against MuJoCo C and MJX; print the table."""
    import numpy as np

    from jaxdyn.robots.panda import panda

    t_start = time.perf_counter()
    model = panda()  # JAX's default dtype: float32 unless x64 is enabled
    n = args.batch
    chunk = min(args.chunk, n)
    n_pad = math.ceil(n / chunk) * chunk  # every call has the same shape: one compile per kernel
    _print_demo_header(model, n)
    states, chunks = _demo_states(model, args.seed, n_pad, chunk)
    rows, results = _time_kernels(model, chunks, n)

    state = [np.asarray(x[:n], dtype=np.float64) for x in states]
    consistency = _self_consistency(results, state)
    m = min(SAMPLE, n)
    notes = []
    errors = _reference_errors(model, results, state, m, with_mjx=not args.no_mjx, notes=notes)
    _print_demo_report(rows, errors, n=n, n_pad=n_pad, m=m, dtype=np.dtype(model.dtype).name,
                       consistency=consistency, notes=notes)
    print(f"total demo time: {time.perf_counter() - t_start:.1f} s")
    return 0


def _print_demo_header(model, n: int) -> None:
    """The demo's first line: version, robot, batch, dtype and device."""
    import jax
    import numpy as np

    import jaxdyn

    dev = jax.devices()[0]
    where = (f"CPU ({os.cpu_count()} cores)" if dev.platform == "cpu"
             else f"{dev.platform.upper()} ({dev.device_kind})")
    print(f"jaxdyn {jaxdyn.__version__} demo: Franka Panda (7 dof), {n} random states, "
          f"{np.dtype(model.dtype).name}, on {where}")


def _demo_states(model, seed: int, n_pad: int, chunk: int):
    """``n_pad`` random states in the model's dtype, q uniform within the joint limits, qd, qdd,
    tau standard normal: ``((q, qd, qdd, tau), chunks of chunk states each)``."""
    import jax

    import jaxdyn

    kq, kv, ka, kt = jax.random.split(jax.random.PRNGKey(seed), 4)
    sample_q = jax.jit(jax.vmap(jaxdyn.random_configuration, in_axes=(None, 0)))
    q = sample_q(model, jax.random.split(kq, n_pad))
    qd, qdd, tau = (jax.random.normal(k, (n_pad, model.nv), model.dtype) for k in (kv, ka, kt))
    chunks = [tuple(x[c * chunk:(c + 1) * chunk] for x in (q, qd, qdd, tau))
              for c in range(n_pad // chunk)]
    jax.block_until_ready(chunks)
    return (q, qd, qdd, tau), chunks


def _time_kernels(model, chunks, n: int):
    """Compile and run every demo kernel on all chunks: ``(rows, results)``, rows by kernel
    name ``[compile s, run s, µs per state]``, results the first ``n`` outputs in float64."""
    import jax.numpy as jnp
    import numpy as np

    kernels = _demo_kernels()
    n_chunks, chunk = len(chunks), len(chunks[0][0])
    rows, results = {}, {}
    print(f"Each kernel is compiled once for a chunk of {chunk} states (jax.jit(jax.vmap(f))), "
          f"then run on {n_chunks} chunk(s).")
    for k, (name, f) in enumerate(kernels.items(), 1):
        t_compile, t_run, outs = _time_kernel(f"[{k}/{len(kernels)}] {name}", model, f, chunks)
        results[name] = np.asarray(jnp.concatenate(outs)[:n], dtype=np.float64)
        rows[name] = [t_compile, t_run, 1e6 * t_run / (n_chunks * chunk)]
    return rows, results


def _time_kernel(tag: str, model, f, chunks):
    """``jax.jit(jax.vmap(f))`` compiled for one chunk, warmed up, then run on every chunk:
    ``(compile s, run s, outputs per chunk)``, with progress lines."""
    import jax

    n_chunks = len(chunks)
    _progress(f"{tag}: compiling ...", start=True)
    t0 = time.perf_counter()
    exe = jax.jit(jax.vmap(f, in_axes=(None, 0, 0, 0, 0))).lower(model, *chunks[0]).compile()
    t_compile = time.perf_counter() - t0
    jax.block_until_ready(exe(model, *chunks[0]))  # warm-up call, not timed
    outs = []
    t0 = time.perf_counter()
    for c, args_c in enumerate(chunks):
        outs.append(jax.block_until_ready(exe(model, *args_c)))
        _progress(f"{tag}: compiled in {t_compile:.1f} s, running chunk {c + 1}/{n_chunks}")
    t_run = time.perf_counter() - t0
    _progress(f"{tag}: compiled in {t_compile:.1f} s, {n_chunks * len(chunks[0][0])} states in "
              f"{t_run:.3f} s", final=True)
    return t_compile, t_run, outs


def _self_consistency(results, state) -> float:
    """How well the three kernels agree with each other on every state, no reference needed:
    ID = M qdd + h and M FD + h = tau, so M (FD - qdd) = tau - ID (largest relative error)."""
    import numpy as np

    lhs = np.einsum("bij,bj->bi", results["mass_matrix"], results["forward_dynamics"] - state[2])
    rhs = state[3] - results["inverse_dynamics"]
    return float(np.max(np.abs(lhs - rhs).max(1) / np.abs(rhs).max(1)))


def _reference_errors(model, results, state, m: int, with_mjx: bool, notes: list) -> dict:
    """Per reference ("mjx", "mujoco") and kernel, the largest relative error of jaxdyn's
    results on the first ``m`` states (max over states of max|jaxdyn - ref| / max|ref|);
    references that could not run are left out (``notes`` says why)."""
    import numpy as np

    sample = [x[:m] for x in state]
    errors = {"mjx": {}, "mujoco": {}}
    refs = _mujoco_references(model, sample, with_mjx=with_mjx, notes=notes)
    for which, ref in refs.items():
        for name, r in results.items():
            a = r[:m].reshape(m, -1)
            b = ref[name].reshape(m, -1)
            errors[which][name] = float(np.max(np.abs(a - b).max(1) / np.abs(b).max(1)))
    return errors


def _print_demo_report(rows, errors, *, n, n_pad, m, dtype, consistency, notes) -> None:
    """The demo's table of times and errors, and the lines that explain it."""
    print()
    header = ["kernel", "batch", "compile s", "run s", "per state µs",
              "max rel. error vs MJX", "vs MuJoCo C (f64)"]
    table = []
    for name, (tc, tr, per) in rows.items():
        table.append([name, str(n), f"{tc:.2f}", f"{tr:.4f}" if tr < 1 else f"{tr:.2f}",
                      f"{per:.2f}",
                      _fmt_err(errors["mjx"].get(name)), _fmt_err(errors["mujoco"].get(name))])
    _print_table(header, table, align="lrrrrrr")
    print()
    print(f"run s: all {n_pad} states once compiled (after one untimed warm-up call); "
          "per state µs = run s / states.")
    print(f"errors: on {m} states, max over states of max|jaxdyn - ref| / max|ref| "
          f"(jaxdyn in {dtype}).")
    print(f"self-consistency on all {n} states: M (FD - qdd) = tau - ID holds to a relative "
          f"{consistency:.1e}.")
    for line in notes:
        print(line)


def _fmt_err(e) -> str:
    return "skipped" if e is None else f"{e:.1e}"


def _print_table(header, rows, align: str) -> None:
    """A plain-text table; ``align`` holds "l" or "r" per column."""
    widths = [max(len(r[c]) for r in [header, *rows]) for c in range(len(header))]

    def line(cells):
        return " | ".join(cell.ljust(w) if a == "l" else cell.rjust(w)
                          for cell, w, a in zip(cells, widths, align)).rstrip()

    print(line(header))
    print("-+-".join("-" * w for w in widths))
    for r in rows:
        print(line(r))


def _mujoco_references(model, sample, with_mjx: bool, notes: list) -> dict:
    """ID, M, bias and FD of MuJoCo C (float64) and MJX (ID, M, FD) on the sample states, in
    jaxdyn's conventions (``jaxdyn.io.mujoco_state``).

    Returns ``{"mujoco": {...}, "mjx": {...}}`` with the references that could be computed;
    why any is missing goes into ``notes``.
    """
    try:
        import mujoco  # noqa: F401 - is it installed?
    except ImportError:
        notes.append("MuJoCo is not installed (pip install mujoco mujoco-mjx): "
                     "skipped the comparison with MuJoCo and MJX.")
        return {}
    try:
        from jaxdyn.io.mujoco_state import MujocoMap, mujoco_dynamics, rigid_body_mj_model
    except ImportError:
        notes.append("jaxdyn.io.mujoco.to_mjcf is not available: skipped the comparison "
                     "with MuJoCo and MJX.")
        return {}

    # Rigid-body terms only: no contacts, limits, springs or dampers; dofs matched by name.
    mm = MujocoMap(model, rigid_body_mj_model(model))
    out = {"mujoco": mujoco_dynamics(mm, *sample)}
    if not with_mjx:
        notes.append("--no-mjx: skipped the comparison with MJX.")
        return out
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # MJX prints about optional backends
            from mujoco import mjx
    except ImportError:
        notes.append("MuJoCo MJX is not installed (pip install mujoco-mjx): "
                     "skipped the comparison with MJX.")
        return out
    out["mjx"] = _mjx_reference(mjx, mm, sample)
    return out


def _mjx_reference(mjx, mm, sample) -> dict:
    """MJX's ID, M and FD on the sample states (``mm``: a ``MujocoMap``), in MJX's default
    dtype, converted to jaxdyn's conventions in float64."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    try:
        mx = mjx.put_model(mm.mj_model, impl="jax")
        d0 = mjx.make_data(mx, impl="jax")
    except TypeError:  # MJX before its `impl` argument
        mx = mjx.put_model(mm.mj_model)
        d0 = mjx.make_data(mx)
    dtype = d0.qpos.dtype

    def mjx_all(qpos, qvel, qacc, qfrc):
        di = mjx.inverse(mx, d0.replace(qpos=qpos, qvel=qvel, qacc=qacc))
        df = mjx.forward(mx, d0.replace(qpos=qpos, qvel=qvel, qfrc_applied=qfrc))
        return di.qfrc_inverse, mjx.full_m(mx, di), df.qacc

    # Compiled for one state and called per state: on a CPU this compiles about 2x faster
    # than jit(vmap(...)) of MJX and runs as fast for a small sample.
    _progress("MJX reference: compiling mjx.inverse + mjx.forward for one state "
              "(about 10-15 s on a 2-core CPU) ...", start=True)
    t0 = time.perf_counter()
    mj_sample = [jnp.asarray(x, dtype) for x in mm.state(*sample)]
    exe = jax.jit(mjx_all).lower(*(x[0] for x in mj_sample)).compile()
    t_compile = time.perf_counter() - t0
    m = len(sample[0])
    res = [exe(*(x[s] for x in mj_sample)) for s in range(m)]
    jax.block_until_ready(res)
    t_run = time.perf_counter() - t0 - t_compile
    _progress(f"MJX reference: compiled in {t_compile:.1f} s, {m} states in {t_run:.2f} s "
              f"({np.dtype(dtype).name})", final=True)
    inv, M, acc = (np.stack([np.asarray(r[k], np.float64) for r in res]) for k in range(3))
    return mm.dynamics(sample[0], sample[1], qfrc_inverse=inv, M=M, qacc=acc)


# --------------------------------------------------------------------------------------------
# info

_URDF_EXT = (".urdf",)
_MJCF_EXT = (".xml", ".mjcf")


def _load_model(path: str, floating_base: bool = False, ignore_mimic: bool = False,
                invalid_inertia: str = "raise"):
    """Load ``path`` with the loader its extension names; every failure is a ``CliError``."""
    if not os.path.exists(path):
        raise CliError(f"no such file: {path}")
    if not os.path.isfile(path):
        raise CliError(f"not a file: {path}")
    ext = os.path.splitext(path)[1].lower()
    if ext not in _URDF_EXT + _MJCF_EXT:
        raise CliError(f"{path}: unknown file type {ext or '(no extension)'!r}; "
                       "expected .urdf (URDF) or .xml / .mjcf (MJCF)")
    if floating_base and ext in _MJCF_EXT:
        raise CliError(f"{path}: --floating-base is for URDF files; an MJCF file declares "
                       "its own <freejoint>")
    for flag, given in (("--ignore-mimic", ignore_mimic),
                        ("--invalid-inertia", invalid_inertia != "raise")):
        if given and ext in _MJCF_EXT:
            raise CliError(f"{path}: {flag} is for URDF files")
    try:
        ET.parse(path)
    except ET.ParseError as e:
        raise CliError(f"{path}: malformed XML: {e}") from None
    except OSError as e:
        raise CliError(f"cannot read {path}: {e.strerror or e}") from None

    try:
        if ext in _URDF_EXT:
            from jaxdyn.io.urdf import load_urdf

            return load_urdf(path, floating_base=floating_base, ignore_mimic=ignore_mimic,
                             invalid_inertia=invalid_inertia)
        from jaxdyn.io.mujoco import load_mjcf

        return load_mjcf(path)
    except ImportError as e:
        need = "yourdfpy" if ext in _URDF_EXT else "mujoco"
        raise CliError(f"cannot read {path}: {e} (is {need} installed? pip install {need})"
                       ) from None
    except Exception as e:  # the loaders raise ModelError / ValueError naming the problem
        msg = "; ".join(line.strip() for line in str(e).splitlines() if line.strip())
        msg = (msg or type(e).__name__).replace("ignore_mimic=True", "--ignore-mimic")
        msg = msg.replace("invalid_inertia='warn'", "--invalid-inertia warn")
        raise CliError(msg if path in msg else f"cannot load {path}: {msg}") from None


def _limits(model, i: int) -> str:
    import numpy as np

    from jaxdyn.joint_types import joint_type

    spec = joint_type(model.joint_types[i])
    if spec.nv != 1:  # ball and free joints have no position limits
        return "-"
    lo, hi = float(model.q_lower[i]), float(model.q_upper[i])
    if not (np.isfinite(lo) or np.isfinite(hi)):
        return "none"
    return f"[{lo:.6g}, {hi:.6g}] {spec.unit}"


def _info(args) -> int:
    import numpy as np

    model = _load_model(args.path, args.floating_base, args.ignore_mimic, args.invalid_inertia)
    kind = "URDF" if args.path.lower().endswith(_URDF_EXT) else "MJCF"
    base = "floating base" if model.has_floating_base else "fixed base"
    print(f"{args.path}: {kind}, {base}")
    print(f"bodies: {model.nbodies} moving (one joint each; links welded by fixed joints are "
          f"folded into them), {len(model.frame_names)} named frames")
    print(f"nq = {model.nq}, nv = {model.nv}")
    print(f"total mass: {float(model.total_mass()):.6g} kg (moving bodies)")
    g = np.asarray(model.gravity, dtype=float)
    print(f"gravity: ({g[0]:g}, {g[1]:g}, {g[2]:g}) m/s^2")
    print("joints:")
    header = ["#", "name", "type", "parent body", "child body", "limits"]
    rows = []
    for i in range(model.nbodies):
        parent = "(world)" if model.parents[i] < 0 else model.body_names[model.parents[i]]
        rows.append([str(i), model.joint_names[i], model.joint_types[i], parent,
                     model.body_names[i], _limits(model, i)])
    _print_table(header, rows, align="rlllll")
    return 0
