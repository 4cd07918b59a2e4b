"""What every benchmark shares: the robots, their states, the timers and the machine record.

``machine()`` is written into every results file (CPU model, cores, SIMD flags, GPU, library
versions, XLA_FLAGS, JAX's devices), since the same kernel has run 2.5x apart on two machines
of one kind. ``run.py`` (the peers' table) and ``peers.py`` (frax, jaxsim) import this module,
not each other.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

ROOT = os.path.dirname(os.path.abspath(__file__))

#: name -> (example-robot-data file, floating base). The Panda's fingers (one mimics the
#: other) are independent joints on every side (nv = 9), as Pinocchio's parser makes them.
ROBOTS = {
    "ur5": ("ur_description/urdf/ur5_robot.urdf", False),
    "panda": ("panda_description/urdf/panda.urdf", False),
    "solo12": ("solo_description/robots/solo12.urdf", True),
    "talos": ("talos_data/robots/talos_reduced.urdf", True),
}

#: The libraries whose versions a results file records (distribution names).
LIBRARIES = ("jax", "jaxlib", "numpy", "pin", "mujoco", "mujoco-mjx", "mujoco-warp",
             "warp-lang", "frax", "jaxsim")

#: The SIMD extensions recorded (``/proc/cpuinfo`` flag names).
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512bw", "avx512vl",
              "avx512_bf16", "amx_tile")


# ---- models and states -------------------------------------------------------------------


def erd_path(rel: str) -> str:
    """A file of example-robot-data's robots/ folder (``JAXDYN_ROBOTS_DIR`` overrides where
    that folder is: the GPU machine gets a copy of the few files needed)."""
    return jaxdyn.robots.example_robot_data_path(rel)


def load_robot(name: str) -> jaxdyn.Model:
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; robots: {list(ROBOTS)}")
    rel, floating = ROBOTS[name]
    return jaxdyn.load_urdf(erd_path(rel), floating_base=floating, dtype=np.float64,
                            ignore_mimic=True)


def random_states(model, n: int, seed: int = 0):
    """(q, qd, qdd, tau), float64 NumPy, (n, nq) and (n, nv)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    q = np.asarray(jax.jit(jax.vmap(lambda k: jaxdyn.random_configuration(model, k)))(keys))
    rng = np.random.default_rng(seed)
    return (q, *(rng.standard_normal((n, model.nv)) for _ in range(3)))


# ---- timers ---------------------------------------------------------------------------------


def jaxdyn_kernel(model, kernel: str):
    """(function of one state, the state arguments it takes) for ``kernel``."""
    m = model
    if kernel == "inverse_dynamics":
        return lambda q, qd, qdd, tau: jaxdyn.inverse_dynamics(m, q, qd, qdd)
    if kernel == "mass_matrix":
        return lambda q, qd, qdd, tau: jaxdyn.mass_matrix(m, q)
    if kernel == "forward_dynamics":
        return lambda q, qd, qdd, tau: jaxdyn.forward_dynamics(m, q, qd, tau)
    if kernel == "bias_forces":
        return lambda q, qd, qdd, tau: jaxdyn.bias_forces(m, q, qd)
    if kernel == "d_inverse_dynamics":
        return lambda q, qd, qdd, tau: jaxdyn.inverse_dynamics_derivatives(m, q, qd, qdd)
    if kernel == "d_forward_dynamics":
        return lambda q, qd, qdd, tau: jaxdyn.forward_dynamics_derivatives(m, q, qd, tau)
    if kernel == "grad_inverse_dynamics":
        return lambda q, qd, qdd, tau: jax.grad(
            lambda q: jnp.sum(jaxdyn.inverse_dynamics(m, q, qd, qdd) ** 2))(q)
    raise ValueError(f"unknown kernel {kernel!r}")


def time_jax(fn, args, repeats: int):
    """(compile seconds, median run seconds) of jit(fn)(*args)."""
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


def time_python(fn, repeats: int) -> float:
    """Median seconds of ``fn()`` over ``repeats`` calls, after one call."""
    fn()
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return float(np.median(runs))


# ---- the machine --------------------------------------------------------------------------


def _cpuinfo() -> dict:
    """``model name`` and ``flags`` of the first processor in ``/proc/cpuinfo`` (Linux)."""
    out = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "flags") and key not in out:
                    out[key] = value.strip()
                if len(out) == 2:
                    break
    except OSError:
        pass
    return out


def version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:
        return None


def device_name() -> str:
    d = jax.devices()[0]
    if d.platform == "cpu":
        return f"cpu ({cpu_model()}, {os.cpu_count()} cores)"
    return f"{d.platform} ({d.device_kind})"


def cpu_model() -> str:
    return _cpuinfo().get("model name") or platform.processor() or platform.machine()


def machine() -> dict:
    """The record of where a benchmark ran: CPU model, cores (and those this process may
    use), SIMD flags, JAX's devices, Python, the libraries' versions, XLA_FLAGS."""
    info = _cpuinfo()
    flags = set(info.get("flags", "").split())
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count()
    devices = jax.devices()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "simd": [f for f in SIMD_FLAGS if f in flags],
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "jax_backend": devices[0].platform,
        "jax_devices": [f"{d.platform}:{d.device_kind}" for d in devices],
        "versions": {lib: version(lib) for lib in LIBRARIES},
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
    }


def machine_line(m: dict | None = None) -> str:
    """``machine()`` in one line, for tables and logs."""
    m = machine() if m is None else m
    versions = ", ".join(f"{k} {v}" for k, v in m["versions"].items() if v)
    devices = sorted(set(m["jax_devices"]))
    return (f"{m['cpu']}, {m['cores']} cores ({m['usable_cores']} usable), "
            f"SIMD {'/'.join(m['simd']) or 'none recorded'}; JAX devices "
            f"{', '.join(devices)} x{len(m['jax_devices'])}; Python {m['python']}; {versions}; "
            f"XLA_FLAGS={m['XLA_FLAGS'] or '(none)'}")
