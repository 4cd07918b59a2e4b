"""frax and jaxsim as peers of ``benchmarks/run.py``: the same URDF, the same states, checked
against Pinocchio (float64) before they are timed.

    python -m benchmarks.run --peers frax,jaxsim,pinocchio --robots panda,talos ...
    python -m benchmarks.peers --prepare     # the URDFs and jaxsim's SDFs for the GPU machine

Each peer loads ``erd_path(ROBOTS[name][0])`` itself (floating base for solo12 and talos) and
runs one state per call under ``jit(vmap(...))``; float32 runs trace, compile and run inside
``jax.enable_x64(False)`` so that the peers' own float constants are float32 too.

frax (``frax.Robot(urdf, floating_base="quaternion" | None)``): ``rnea(q, v, a,
gravity_accel=[0, 0, 9.81, 0, 0, 0], F_ext=None)`` (ID), ``mass_matrix(q)``,
``forward_dynamics(q, v, tau, None)`` (FD: CRBA + RNEA + a Cholesky solve) and
``nonlinear_bias(q, v)``. Its floating base follows MuJoCo: q = [p, quat wxyz, joints],
v = [world linear velocity of the base origin, body angular velocity, joints].

jaxsim (``JaxSimModel.build_from_model_description(sdf, gravity=9.81,
parametrized_links=())``, data in ``VelRepr.Body``): ``js.model.inverse_dynamics``,
``free_floating_mass_matrix``, ``forward_dynamics_aba`` and ``free_floating_bias_forces``
(fixed-base robots: the joint blocks). jaxsim reads URDF only through Gazebo's sdformat
(``gz sdf -p``); where no ``gz``/``ign`` is on PATH the same conversion is made by sdformat's
own ``cmdPrint`` from ``libsdformat12.so`` (Debian: ``apt-get install libsdformat12-12``). The
SDF is cached as ``benchmarks/device_robots/<urdf>.jaxsim.json`` (with the URDF's sha256),
which is also what the GPU machine reads. jaxsim makes a URDF without a ``world`` link
floating, so a fixed-base robot gets ``<link name="world"/>`` and a fixed joint to its root
link added to the URDF text (as ur5's own file has); where sdformat 12 fails on a file
(Talos: zero-mass links lumped through fixed joints give a non-finite inertial pose) the
zero-mass leaf links on fixed joints are removed (jaxsim drops zero-mass links anyway) and the
row's ``note`` says so.

State conversions (jaxdyn: free joint q = [p, quat wxyz], qd = body twist [w; v], forces
[n; f] in the body frame; joints matched by name): v_peer = T qd, a_peer = T qdd + c,
tau_peer = T tau with T orthogonal per state. frax: T = [[0, R], [I, 0]] on the free joint,
c = [R (w x v); 0]. jaxsim (body-fixed [v; w]): T = [[0, I], [I, 0]], c = 0. Results map back
with T^T (M: T^T M T; bias: T^T b + M T^T c; FD: T^T (a - c)).

Checks: before a kernel is timed, its float64 values on the first ``N_CHECK`` states, mapped
back, must be within ``TOLERANCE`` of Pinocchio's (``tests/reference.pinocchio_reference``;
where Pinocchio is not installed, as on the GPU machine, of jaxdyn's own float64 kernels), else
the row fails with the error and is not timed. ``grad_inverse_dynamics`` (frax) is checked
against 2 (dtau/dq)^T tau from ``computeRNEADerivatives`` for fixed bases; with a floating base
the loss is in frax's own coordinates, so only its ID is checked. frax's derivative kernels
(``jax.jacfwd`` of its ``rnea`` / ``forward_dynamics`` in (q, v, a / tau)) are checked against
jaxdyn's float64 derivatives for fixed bases, and not checked (ID only) for floating ones.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

from .common import ROBOTS, erd_path, jaxdyn_kernel

ROOT = os.path.dirname(os.path.abspath(__file__))
PEERS = ("frax", "jaxsim")
#: The largest allowed check error: max |peer - Pinocchio| / max(1, max |Pinocchio|) over
#: ``N_CHECK`` states, float64.
TOLERANCE = 1e-6
N_CHECK = 4
#: The derivative kernels: three (nv, nv) matrices per state, stacked (B, 3, nv, nv).
DERIVATIVES = ("d_inverse_dynamics", "d_forward_dynamics")


# ---- conversions ----------------------------------------------------------------------------


def quat_to_matrix(quat):
    """(B, 3, 3) rotations of (B, 4) wxyz quaternions (normalised)."""
    quat = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(quat, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


class StateMap:
    """jaxdyn states <-> a peer's: the peer's q is [p, quat wxyz, joints] (floating) or
    [joints]; its v is [base 6 (layout ``base``), joints]; joints in the peer's order
    (``joint_names``, 1-dof each)."""

    def __init__(self, model: jaxdyn.Model, joint_names, base: str | None):
        names = list(model.joint_names)
        free = [i for i, t in enumerate(model.joint_types) if t == "free"]
        assert base is None or len(free) == 1, "one free joint (the root) expected"
        assert base is not None or not free, "a floating model needs a floating peer"
        missing = [n for n in joint_names if n not in names]
        if missing or len(joint_names) + (1 if free else 0) != len(names):
            raise ValueError(f"joints differ: peer has {list(joint_names)}, jaxdyn {names}")
        self.model, self.base = model, base
        self.free = free[0] if free else None
        self.jq = np.array([model.q_slice(names.index(n)).start for n in joint_names], int)
        self.jv = np.array([model.v_slice(names.index(n)).start for n in joint_names], int)
        self.nb = 6 if base else 0

    def q(self, q):
        if self.free is None:
            return q[:, self.jq]
        sq = self.model.q_slice(self.free)
        return np.concatenate([q[:, sq][:, :7], q[:, self.jq]], axis=1)

    def T_c(self, q, qd):
        """(T (B, nv, nv), c (B, nv)): v_peer = T qd, a_peer = T qdd + c."""
        n, nv = len(q), self.model.nv
        T, c = np.zeros((n, nv, nv)), np.zeros((n, nv))
        for k, j in enumerate(self.jv):
            T[:, self.nb + k, j] = 1.0
        if self.free is not None:
            s = self.model.v_slice(self.free).start
            R = quat_to_matrix(q[:, self.model.q_slice(self.free)][:, 3:7])
            w, v = qd[:, s:s + 3], qd[:, s + 3:s + 6]
            if self.base == "world_linear":  # frax / MuJoCo: [R v; w]
                T[:, 0:3, s + 3:s + 6] = R
                c[:, 0:3] = np.einsum("bij,bj->bi", R, np.cross(w, v))
            elif self.base == "body":  # jaxsim VelRepr.Body: [v; w]
                T[:, 0:3, s + 3:s + 6] = np.eye(3)
            else:
                raise ValueError(self.base)
            T[:, 3:6, s:s + 3] = np.eye(3)
        return T, c

    def states(self, states):
        """(q, v, a, tau) of the peer, float64 NumPy (B, ...)."""
        q, qd, qdd, tau = (np.asarray(x, np.float64) for x in states)
        T, c = self.T_c(q, qd)
        mv = lambda A, x: np.einsum("bij,bj->bi", A, x)  # noqa: E731
        return self.q(q), mv(T, qd), mv(T, qdd) + c, mv(T, tau)

    def to_jaxdyn(self, kernel, out, states, M_ref):
        """A peer's batched result in jaxdyn's conventions (``M_ref``: jaxdyn-convention mass
        matrices, for the bias' c term)."""
        q, qd = (np.asarray(x, np.float64) for x in states[:2])
        T, c = self.T_c(q, qd)
        Tt = np.swapaxes(T, 1, 2)
        out = np.asarray(out, np.float64)
        mv = lambda A, x: np.einsum("bij,bj->bi", A, x)  # noqa: E731
        if kernel == "mass_matrix":
            return Tt @ out @ T
        if kernel == "forward_dynamics":
            return mv(Tt, out - c)
        if kernel == "bias_forces":
            return mv(Tt, out) + mv(M_ref, mv(Tt, c))
        if kernel == "grad_inverse_dynamics":  # fixed base only: q and v coordinates agree
            assert self.free is None
            return mv(Tt, out)
        if kernel in DERIVATIVES:  # fixed base only: T is a permutation, c = 0
            assert self.free is None
            return np.stack([Tt @ blk @ T for blk in np.split(out, 3, axis=-1)], 1)
        return mv(Tt, out)  # inverse_dynamics


# ---- frax -----------------------------------------------------------------------------------


class FraxPeer:
    name = "frax"
    kernels = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "bias_forces",
               "grad_inverse_dynamics", "d_inverse_dynamics", "d_forward_dynamics")

    def __init__(self, robot: str, urdf: str, floating: bool, model: jaxdyn.Model):
        import warnings

        with warnings.catch_warnings():  # frax's CPU-settings advice at import
            warnings.simplefilter("ignore")
            import frax
        self.robot = frax.Robot(urdf, floating_base="quaternion" if floating else None)
        names = list(self.robot.joint_names)[6 if floating else 0:]
        self.map = StateMap(model, names, "world_linear" if floating else None)
        self.floating, self.note = floating, None

    def kernel(self, kernel: str, dtype):
        r = self.robot

        def g():
            return jnp.array([0.0, 0.0, 9.81, 0.0, 0.0, 0.0], dtype)

        if kernel == "inverse_dynamics":
            return lambda q, v, a, tau: r.rnea(q, v, a, g(), None)
        if kernel == "mass_matrix":
            return lambda q, v, a, tau: r.mass_matrix(q)
        if kernel == "forward_dynamics":
            return lambda q, v, a, tau: r.forward_dynamics(q, v, tau, None)
        if kernel == "bias_forces":
            return lambda q, v, a, tau: r.nonlinear_bias(q, v)
        if kernel == "grad_inverse_dynamics":
            return lambda q, v, a, tau: jax.grad(
                lambda q: jnp.sum(r.rnea(q, v, a, g(), None) ** 2))(q)
        # The derivatives: jax.jacfwd in frax's coordinates, [d/dq, d/dv, d/da (or d/dtau)]
        # side by side (nv, nq + 2 nv).
        if kernel == "d_inverse_dynamics":
            return lambda q, v, a, tau: jnp.concatenate(jax.jacfwd(
                lambda q, v, a: r.rnea(q, v, a, g(), None), argnums=(0, 1, 2))(q, v, a), -1)
        if kernel == "d_forward_dynamics":
            return lambda q, v, a, tau: jnp.concatenate(jax.jacfwd(
                lambda q, v, tau: r.forward_dynamics(q, v, tau, None),
                argnums=(0, 1, 2))(q, v, tau), -1)
        return None


# ---- jaxsim ---------------------------------------------------------------------------------


def _urdf_variant(urdf_text: str, fixed_base: bool, prune_massless: bool):
    """(URDF text for jaxsim, notes): a world link + fixed joint for a fixed base without one;
    optionally zero-mass leaf links on fixed joints removed (repeatedly)."""
    notes = []
    root = ET.fromstring(urdf_text)
    links = {x.get("name"): x for x in root.findall("link")}
    joints = root.findall("joint")
    if fixed_base and "world" not in links:
        children = {j.find("child").get("link") for j in joints}
        (base,) = [n for n in links if n not in children]
        ET.SubElement(root, "link", name="world")
        j = ET.SubElement(root, "joint", name="jaxsim_world_joint", type="fixed")
        ET.SubElement(j, "parent", link="world")
        ET.SubElement(j, "child", link=base)
        notes.append(f"fixed base: <link name='world'/> and a fixed joint to {base!r} added")
    if prune_massless:
        removed = []
        while True:
            joints = root.findall("joint")
            parents = {j.find("parent").get("link") for j in joints}

            def massless(link):
                m = link.find("inertial/mass")
                return m is None or float(m.get("value")) == 0.0

            leaves = [j for j in joints if j.get("type") == "fixed"
                      and j.find("child").get("link") not in parents
                      and j.find("child").get("link") in links
                      and massless(links[j.find("child").get("link")])]
            if not leaves:
                break
            for j in leaves:
                name = j.find("child").get("link")
                root.remove(j)
                root.remove(links.pop(name))
                removed.append(name)
        notes.append(f"sdformat 12 failed on the file; zero-mass fixed leaf links removed: "
                     f"{removed}")
    if not notes:
        return urdf_text, notes
    return ET.tostring(root, encoding="unicode"), notes


def _sdformat(urdf_text: str) -> str:
    """``gz sdf -p`` of a URDF text (rod's helper where gz/ign is on PATH, else sdformat's
    cmdPrint from libsdformat12 in a subprocess, which prints the same)."""
    from rod.utils.gazebo import GazeboHelper

    if GazeboHelper.has_gazebo():
        return GazeboHelper.process_model_description_with_sdformat(urdf_text)
    code = ("import ctypes, sys\n"
            "f = ctypes.CDLL('libsdformat12.so.12').cmdPrint\n"
            "f.restype = ctypes.c_int\n"
            "r = f(sys.argv[1].encode(), 0, 0, ctypes.c_float(0.01), 0, 0, 0)\n"
            "sys.stdout.flush()\n"
            "sys.exit(0 if r == 0 else 1)\n")
    with tempfile.NamedTemporaryFile("w", suffix=".urdf", delete=False) as f:
        f.write(urdf_text)
    try:
        cp = subprocess.run([sys.executable, "-c", code, f.name], capture_output=True,
                            text=True)
    finally:
        os.unlink(f.name)
    if cp.returncode != 0 or "<sdf" not in cp.stdout:
        err = [re.sub(r"\x1b\[[0-9;]*m", "", x) for x in cp.stderr.splitlines() if x.strip()]
        msg = next((x for x in err if "Error" in x), err[-1] if err else f"exit {cp.returncode}")
        if "cannot open shared object" in msg:
            msg += (" (jaxsim reads URDF through sdformat: put Gazebo's gz on PATH or "
                    "apt-get install libsdformat12-12, or carry the cached *.jaxsim.json)")
        raise RuntimeError("sdformat (libsdformat12 cmdPrint) failed: " + msg)
    return cp.stdout[cp.stdout.find("<sdf"):]


def sdf_cache_path(rel: str) -> str:
    """Where jaxsim's SDF of ``rel`` is cached: under ``JAXDYN_ROBOTS_DIR`` when set (the GPU
    machine), else benchmarks/device_robots/ (what ``--prepare`` fills)."""
    root = os.environ.get("JAXDYN_ROBOTS_DIR") or os.path.join(ROOT, "device_robots")
    return os.path.join(root, rel + ".jaxsim.json")


def jaxsim_sdf(urdf: str, rel: str, floating: bool) -> tuple[str, list[str]]:
    """(SDF text, notes) of a robot for jaxsim, from the cache when its URDF hash matches."""
    with open(urdf) as f:
        text = f.read()
    key = {"urdf_sha256": hashlib.sha256(text.encode()).hexdigest(), "floating": floating}
    path = sdf_cache_path(rel)
    if os.path.exists(path):
        with open(path) as f:
            cached = json.load(f)
        if all(cached.get(k) == v for k, v in key.items()):
            return cached["sdf"], cached["notes"]
    errors = []
    for prune in (False, True):
        variant, notes = _urdf_variant(text, not floating, prune)
        try:
            sdf = _sdformat(variant)
            break
        except Exception as e:  # noqa: BLE001 - tried again with the massless leaves pruned
            errors.append(str(e))
    else:
        raise RuntimeError("URDF -> SDF failed: " + " / ".join(errors))
    if errors:
        notes[-1] += f" (first error: {errors[0][:160]})"
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump({**key, "notes": notes, "sdf": sdf}, f)
    return sdf, notes


class JaxsimPeer:
    name = "jaxsim"
    kernels = ("inverse_dynamics", "mass_matrix", "forward_dynamics", "bias_forces")

    def __init__(self, robot: str, urdf: str, floating: bool, model: jaxdyn.Model,
                 rel: str | None = None):
        os.environ.setdefault("JAXSIM_LOGGING_LEVEL", "ERROR")
        import jaxsim.api as js  # noqa: F401 - fails here when jaxsim is missing

        self.sdf, notes = jaxsim_sdf(urdf, rel or os.path.basename(urdf), floating)
        self.note = "; ".join(notes) or None
        self.floating = floating
        self._models = {}
        m = self.jaxsim_model(np.float64)
        if m.floating_base() != floating:
            raise ValueError(f"jaxsim built a {'floating' if m.floating_base() else 'fixed'}"
                             "-base model")
        self.map = StateMap(model, list(m.joint_names()), "body" if floating else None)

    def jaxsim_model(self, dtype):
        """The model built under the dtype's x64 setting (jaxsim's arrays are ``float``)."""
        key = np.dtype(dtype).name
        if key not in self._models:
            import jaxsim.api as js
            import rod

            # A rod.Model, not the text: rod takes any text with "<robot" in it (Talos' SDF
            # has <robotNamespace>) for a URDF to convert again.
            with jax.enable_x64(key == "float64"):
                self._models[key] = js.model.JaxSimModel.build_from_model_description(
                    rod.Sdf.load(self.sdf, is_urdf=False).models()[0], gravity=9.81,
                    parametrized_links=())
        return self._models[key]

    def kernel(self, kernel: str, dtype):
        import jaxsim.api as js
        from jaxsim import VelRepr

        m, fl = self.jaxsim_model(dtype), self.floating

        def data(q, v):
            if not fl:
                return js.data.JaxSimModelData.build(
                    model=m, velocity_representation=VelRepr.Body, joint_positions=q,
                    joint_velocities=v)
            return js.data.JaxSimModelData.build(
                model=m, velocity_representation=VelRepr.Body, base_position=q[:3],
                base_quaternion=q[3:7], joint_positions=q[7:], base_linear_velocity=v[:3],
                base_angular_velocity=v[3:6], joint_velocities=v[6:])

        def inverse(q, v, a, tau):
            if not fl:
                return js.model.inverse_dynamics(m, data(q, v), joint_accelerations=a,
                                                 base_acceleration=jnp.zeros(6, a.dtype))[1]
            f_b, t = js.model.inverse_dynamics(m, data(q, v), joint_accelerations=a[6:],
                                               base_acceleration=a[:6])
            return jnp.concatenate([f_b, t])

        def mass(q, v, a, tau):
            M = js.model.free_floating_mass_matrix(m, data(q, v))
            return M if fl else M[6:, 6:]

        def forward(q, v, a, tau):
            if not fl:
                return js.model.forward_dynamics_aba(m, data(q, v), joint_forces=tau)[1]
            # The base's generalised force is a wrench on the base link (body frame in Body).
            f = jnp.zeros((m.number_of_links(), 6), tau.dtype).at[0].set(tau[:6])
            vb, s = js.model.forward_dynamics_aba(m, data(q, v), joint_forces=tau[6:],
                                                  link_forces=f)
            return jnp.concatenate([vb, s])

        def bias(q, v, a, tau):
            h = js.model.free_floating_bias_forces(m, data(q, v))
            return h if fl else h[6:]

        return {"inverse_dynamics": inverse, "mass_matrix": mass, "forward_dynamics": forward,
                "bias_forces": bias}.get(kernel)


# ---- checks and timing ----------------------------------------------------------------------


def make_peer(name, robot, urdf, floating, model, rel=None):
    if name == "frax":
        return FraxPeer(robot, urdf, floating, model)
    if name == "jaxsim":
        return JaxsimPeer(robot, urdf, floating, model, rel)
    raise ValueError(f"unknown peer {name!r}; peers: {PEERS}")


def jaxdyn_reference(model, states, kernels) -> dict:
    """{kernel: (B, ...)}: jaxdyn's own float64 kernels (``benchmarks.run.jaxdyn_kernel``) on
    the chain kernels, the derivative ones stacked (B, 3, nv, nv)."""
    with jax.enable_x64(True):
        m = model.astype(np.float64).with_compute(kernels="chain")
        out = {}
        for k in kernels:
            f = jaxdyn_kernel(m, k)
            g = (lambda *s, f=f: jnp.stack(f(*s))) if k in DERIVATIVES else f
            out[k] = np.asarray(jax.jit(jax.vmap(g))(*[jnp.asarray(x) for x in states]))
    return out


def reference(model, urdf, floating, states, kernels):
    """({kernel: (B, ...) in jaxdyn's conventions}, source): Pinocchio's rnea, crba, aba,
    nonLinearEffects (and 2 dtau/dq^T tau for the gradient of a fixed-base robot); jaxdyn's
    own float64 kernels where Pinocchio is not installed (the GPU machine), and for the
    derivative kernels (fixed bases; tests/test_derivatives.py checks those against
    Pinocchio's computeRNEADerivatives / computeABADerivatives)."""
    q, qd, qdd, tau = (np.asarray(x, np.float64) for x in states)
    try:
        import pinocchio as pin
    except ImportError:
        pin = None
    if pin is None:
        wanted = [k for k in set(kernels) | {"mass_matrix"}
                  if not (floating and k in DERIVATIVES)]
        return (jaxdyn_reference(model, states, wanted),
                "jaxdyn (float64; Pinocchio not installed)")
    sys.path.insert(0, os.path.join(ROOT, os.pardir, "tests"))
    from reference import PinocchioMap, pinocchio_reference

    pm_model = (pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer()) if floating
                else pin.buildModelFromUrdf(urdf))
    refs = [pinocchio_reference(pm_model, model, *s) for s in zip(q, qd, qdd, tau)]
    out = {k: np.stack([r[k] for r in refs]) for k in refs[0]}
    if "grad_inverse_dynamics" in kernels and not floating:
        pm, data = PinocchioMap(model, pm_model), pm_model.createData()
        grads = []
        for s in zip(q, qd, qdd):
            args = (pm.q(s[0]), pm.v(s[1]), pm.v(s[2]))
            t = pin.rnea(pm_model, data, *args)
            dq = pin.computeRNEADerivatives(pm_model, data, *args)[0]
            grads.append(pm.from_v(2 * dq.T @ t))
        out["grad_inverse_dynamics"] = np.stack(grads)
    if not floating:
        out.update(jaxdyn_reference(model, states, [k for k in DERIVATIVES if k in kernels]))
    return out, "pinocchio"


def rel_err(x, ref) -> float:
    return float(np.max(np.abs(x - ref)) / max(1.0, float(np.max(np.abs(ref)))))


def check(peer, kernel, states, ref, ref_name):
    """(max error, what it was checked against, None or why it disagrees): the peer's float64
    kernel on the check states against the reference."""
    if kernel not in ref:
        return None, None, None
    with jax.enable_x64(True):
        fn = jax.jit(jax.vmap(peer.kernel(kernel, np.float64)))
        out = fn(*[jnp.asarray(x, jnp.float64) for x in peer.map.states(states)])
    got = peer.map.to_jaxdyn(kernel, out, states, ref["mass_matrix"])
    err = rel_err(got, ref[kernel])
    if kernel in DERIVATIVES:
        ref_name = "jaxdyn (float64)"
    bad = None if err <= TOLERANCE else (f"disagrees with {ref_name}: max error {err:.3g} > "
                                         f"{TOLERANCE:g} (float64, {len(got)} states)")
    return err, ref_name, bad


class PeerBench:
    """One peer for one robot: loaded once, checked once per kernel, timed per dtype."""

    def __init__(self, name, robot, urdf, floating, model, states, kernels, rel=None):
        self.name = name
        self.peer = make_peer(name, robot, urdf, floating, model, rel)
        self.floating = floating
        self.check_states = [np.asarray(x[:N_CHECK], np.float64) for x in states]
        wanted = [k for k in kernels if k in self.peer.kernels]
        self.ref, self.ref_name = reference(model, urdf, floating, self.check_states, wanted)
        self.checks = {}

    def check(self, kernel):
        if kernel not in self.checks:
            if kernel in ("grad_inverse_dynamics", *DERIVATIVES) and self.floating:
                # The loss is in the peer's own coordinates; ID itself is checked.
                err, against, bad = self.check("inverse_dynamics")
                self.checks[kernel] = (None, f"not checked (floating base: {self.name}'s "
                                       f"coordinates); ID vs {against}: "
                                       f"{err if err is None else f'{err:.3g}'}", bad)
            else:
                self.checks[kernel] = check(self.peer, kernel, self.check_states, self.ref,
                                            self.ref_name)
        return self.checks[kernel]

    def bench(self, kernel, states, dtype, repeats, timer):
        """None (the peer has no such kernel) or (fields, error): fields for the row, error the
        reason it was not timed."""
        if kernel not in self.peer.kernels:
            return None
        err, against, bad = self.check(kernel)
        fields = {"max_err_vs_pinocchio" if against == "pinocchio" else "max_err": err,
                  "checked_against": against, "check_dtype": "float64"}
        if self.peer.note:
            fields["note"] = self.peer.note
        if bad:
            return fields, bad
        with jax.enable_x64(np.dtype(dtype) == np.float64):
            fn = jax.vmap(self.peer.kernel(kernel, dtype))
            args = [jax.device_put(jnp.asarray(x, dtype)) for x in self.peer.map.states(states)]
            fields["compile_s"], fields["run_s"] = timer(fn, args, repeats)
        return fields, None


# ---- the GPU machine's files ----------------------------------------------------------------


def prepare(robots, dest):
    """Copy the robots' URDFs into ``dest`` (as ``JAXDYN_ROBOTS_DIR`` expects) with jaxsim's
    cached SDFs beside them."""
    os.environ.pop("JAXDYN_ROBOTS_DIR", None)
    for name in robots:
        rel, floating = ROBOTS[name]
        src, dst = erd_path(rel), os.path.join(dest, rel)
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        if os.path.abspath(src) != os.path.abspath(dst):
            shutil.copyfile(src, dst)
        try:
            _, notes = jaxsim_sdf(src, rel, floating)
            cached = sdf_cache_path(rel)
            if os.path.abspath(cached) != os.path.abspath(dst + ".jaxsim.json"):
                shutil.copyfile(cached, dst + ".jaxsim.json")
            print(f"{name}: {dst} (+ .jaxsim.json{'; ' + '; '.join(notes) if notes else ''})")
        except Exception as e:  # noqa: BLE001
            print(f"{name}: {dst} (no jaxsim SDF: {e})")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--prepare", action="store_true",
                   help="copy the URDFs and jaxsim's SDFs into --dest for the GPU machine")
    p.add_argument("--robots", default="ur5,panda,solo12,talos", type=lambda s: s.split(","))
    p.add_argument("--dest", default=os.path.join(ROOT, "device_robots"))
    args = p.parse_args(argv)
    if args.prepare:
        prepare(args.robots, args.dest)
    else:
        p.print_help()


if __name__ == "__main__":
    main()
