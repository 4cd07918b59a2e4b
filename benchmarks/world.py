"""World simulation with contact: steps per second of jaxdyn, MJX and MuJoCo C on the same
scenes from the same initial states, in one process, medians of repeats.

    python -m benchmarks.world                    # B = 4096 worlds, T = 100 steps, every peer
    python -m benchmarks.world --scenes quadruped --batch 4096 --steps 100 --mjx-batch 256
    python -m benchmarks.world --quick            # B = 64, T = 10, one repeat (the test)

Scenes (``SCENES``), each a jaxdyn ``(Model, World)`` and the MjModel MuJoCo and MJX run:

* ``quadruped``: Go1 (example-robot-data's URDF, ``floating_base=True, ground=True,
  self_collisions=False``: its boxes, cylinders and foot spheres against the floor), jaxdyn with
  ``max_contacts=8`` (MuJoCo makes rows only for touching pairs anyway); MuJoCo and MJX run
  ``to_mjcf(model, world=world)`` with a ``<position kp=K>`` servo (kv = 0, K = ``GO1_KP``) on
  each of the 12 joints. It starts standing (thigh 0.9, calf -1.8 rad, base 0.30 m up, a small
  seeded perturbation per world) and holds the standing targets.
* ``arm_object``: the MJCF ``ARM_OBJECT`` (``load_scene`` of its MjModel): a 6-dof arm of
  capsules with joint limits and armature, a box on the floor and a second box stacked on it,
  the arm's end pushing them under sinusoidal joint targets of position servos (pairs
  plane-capsule, plane-box, capsule-box, box-box); jaxdyn with ``max_contacts=16``.

On both, jaxdyn's ``controller`` is the servos' law, ``tau = K (u - q_joint)`` with ``u`` the
targets (MuJoCo's position actuator with kv = 0); joint damping stays the model's and is
implicit on every side (MuJoCo's Euler). Before a scene is timed, jaxdyn's float64 rollout is
compared with MuJoCo C's (``mujoco.rollout``) from a few of the initial states over a few steps
(``check`` in the results: the largest difference of qpos and qvel, MuJoCo's coordinates).

Peers, every one from the same B initial states, T steps, the whole trajectory returned:

* ``jaxdyn``: ``jit(vmap(rollout))`` with the world and the controller, float32, the batch
  split over ``--cores`` CPU devices (``jaxdyn.use_cpu_cores``; sharded initial states);
* ``mjx``: ``jit(vmap(scan(mjx.step)))`` of ``mjx.put_model``, float32, on ``--mjx-cores``
  devices (default one: its batched LAPACK Cholesky can hang on several CPU devices,
  docs/notes/cpu-speed.md); on a CPU it is slow, so it runs ``--mjx-batch`` worlds (its row
  says which) and is compared per world-step;
* ``mujoco``: ``mujoco.rollout`` (MuJoCo C, float64) on ``--threads`` threads (default
  ``os.cpu_count()``: the CPU anchor), and ``mujoco_1thread`` on one.

Every row: compile seconds (``jit(f).lower(...).compile()``, jax peers, apart from the runs),
the median run seconds over ``--repeats`` calls, µs per world-step (run / (B T)) and
world-steps per second; ``ratios`` holds jaxdyn's world-steps per second over MJX's and over
MuJoCo C's (> 1: jaxdyn is faster). ``step_compile_s`` per scene is the compile of one batched
jaxdyn step, ``jit(vmap(step)).lower(...).compile()`` (target: <= 10 s on the CPU). Compile
times mean nothing with JAX's persistent compilation cache on (``compilation_cache`` in the
results names its folder, or is null).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

import jaxdyn

from .common import ROOT, erd_path, machine, machine_line, time_jax, time_python, version

SCENES = ("quadruped", "arm_object")
PEERS = ("jaxdyn", "mjx", "mujoco", "mujoco_1thread")

#: Go1's standing pose and servo gain.
GO1 = "go1_description/urdf/go1.urdf"
GO1_THIGH, GO1_CALF, GO1_HEIGHT, GO1_KP = 0.9, -1.8, 0.30, 60.0

#: A 6-dof arm of capsules (yaw, pitch, pitch, roll, pitch, roll; limits, armature, damping)
#: reaching down to a box on the floor with a second box stacked on it; position servos.
ARM_OBJECT = """
<mujoco model="arm_object">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <default>
    <joint damping="0.5" armature="0.01" limited="true"/>
    <geom friction="0.8 0.005 0.0001"/>
  </default>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
    <body name="link1" pos="0 0 0.1">
      <joint name="j1" axis="0 0 1" range="-2.5 2.5"/>
      <geom name="c1" type="capsule" fromto="0 0 -0.04 0 0 0.1" size="0.045" mass="1.5"/>
      <body name="link2" pos="0 0 0.12">
        <joint name="j2" axis="0 1 0" range="-1.6 1.6"/>
        <geom name="c2" type="capsule" fromto="0 0 0 0.25 0 0" size="0.035" mass="1.0"/>
        <body name="link3" pos="0.25 0 0">
          <joint name="j3" axis="0 1 0" range="-2.4 2.4"/>
          <geom name="c3" type="capsule" fromto="0 0 0 0.2 0 0" size="0.03" mass="0.7"/>
          <body name="link4" pos="0.2 0 0">
            <joint name="j4" axis="1 0 0" range="-2.8 2.8"/>
            <geom name="c4" type="capsule" fromto="0 0 0 0.06 0 0" size="0.028" mass="0.3"/>
            <body name="link5" pos="0.06 0 0">
              <joint name="j5" axis="0 1 0" range="-2.0 2.0"/>
              <geom name="c5" type="capsule" fromto="0 0 0 0.06 0 0" size="0.025" mass="0.2"/>
              <body name="link6" pos="0.06 0 0">
                <joint name="j6" axis="1 0 0" range="-2.8 2.8"/>
                <geom name="hand" type="capsule" fromto="0 0 0 0.05 0 0" size="0.02"
                      mass="0.1"/>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <body name="box1" pos="0.55 0.07 0.0398">
      <freejoint name="box1"/>
      <geom name="box1" type="box" size="0.04 0.04 0.04" mass="1.0"/>
    </body>
    <body name="box2" pos="0.55 0.07 0.1196">
      <freejoint name="box2"/>
      <geom name="box2" type="box" size="0.03 0.03 0.04" mass="0.5"/>
    </body>
  </worldbody>
  <actuator>
    <position joint="j1" kp="200"/>
    <position joint="j2" kp="300"/>
    <position joint="j3" kp="150"/>
    <position joint="j4" kp="20"/>
    <position joint="j5" kp="20"/>
    <position joint="j6" kp="10"/>
  </actuator>
</mujoco>"""
#: The arm's starting pose (the hand low over the floor, 1-2 cm beside the lower box) and
#: its targets: ARM_POSE + amplitude * sin(2 pi f t + phase) per joint.
ARM_POSE = (0.0, 0.2, 0.281, 0.0, -0.481, 0.0)
ARM_WAVE = ((0.3, 1.0, 0.0), (0.03, 1.0, 0.0), (0.05, 1.0, 1.0), (0.2, 2.0, 0.0),
            (0.08, 1.0, 0.5), (0.3, 2.0, 0.0))
MAX_CONTACTS = {"quadruped": 8, "arm_object": 16}


# ---- the scenes --------------------------------------------------------------------------


@dataclass
class Scene:
    """A scene's jaxdyn model and world (float64), the MjModel MuJoCo and MJX run, the servos
    (``q_index``, ``v_index``, ``kp``: one per actuator, in MuJoCo's actuator order), the
    initial states (jaxdyn's ``q0``, ``qd0``; MuJoCo's ``qpos``, ``qvel``), the controls (at
    least ``steps`` rows, nu) and ``steps``, the steps timed."""

    name: str
    model: jaxdyn.Model
    world: jaxdyn.World
    mj_model: object
    q_index: np.ndarray
    v_index: np.ndarray
    kp: np.ndarray
    q0: np.ndarray
    qd0: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    steps: int

    @property
    def timed_ctrl(self) -> np.ndarray:
        """(steps, nu): the controls of the timed runs."""
        return self.ctrl[:self.steps]

    @property
    def dt(self) -> float:
        return float(self.mj_model.opt.timestep)

    def controller(self, dtype):
        """jaxdyn's servo law ``tau = K (u - q_joint)`` (a new function: build it once)."""
        nv, qi, vi = self.model.nv, self.q_index, self.v_index
        kp = jnp.asarray(self.kp, dtype)

        def servo(q, qd, u):
            return jnp.zeros(nv, dtype).at[vi].set(kp * (u - q[qi]))
        return servo


def _quat(rotvec) -> np.ndarray:
    """The unit quaternion (wxyz) of a rotation vector."""
    rotvec = np.asarray(rotvec, float)
    angle = np.linalg.norm(rotvec)
    if angle == 0.0:
        return np.array([1.0, 0.0, 0.0, 0.0])
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * rotvec / angle])


def _servos(model, mj_model):
    """(q_index, v_index, kp) of the MjModel's position actuators on 1-dof joints, checked to
    be ``K (u - q)``: gain K, bias (0, -K, 0), gear 1, no control or force limits."""
    import mujoco

    q_index, v_index, kp = [], [], []
    for a in range(mj_model.nu):
        joint = mujoco.mj_id2name(mj_model, mujoco.mjtObj.mjOBJ_JOINT,
                                  mj_model.actuator_trnid[a, 0])
        k = float(mj_model.actuator_gainprm[a, 0])
        if (not np.allclose(mj_model.actuator_biasprm[a, :3], [0.0, -k, 0.0])
                or not np.allclose(mj_model.actuator_gear[a], [1, 0, 0, 0, 0, 0])
                or mj_model.actuator_ctrllimited[a] or mj_model.actuator_forcelimited[a]):
            raise ValueError(f"actuator {a} (joint {joint}) is not a plain position servo")
        i = model.joint_names.index(joint)
        q_index.append(model.q_offsets[i])
        v_index.append(model.v_offsets[i])
        kp.append(k)
    return np.asarray(q_index), np.asarray(v_index), np.asarray(kp)


def _scene(name, model, world, mj_model, q0, qd0, ctrl, steps) -> Scene:
    from jaxdyn.io.mujoco_state import MujocoMap

    mm = MujocoMap(model, mj_model)
    return Scene(name, model, world, mj_model, *_servos(model, mj_model), q0, qd0,
                 mm.qpos(q0), mm.qvel(q0, qd0), ctrl, steps)


def quadruped(batch: int, steps: int, seed: int = 0, ctrl_steps: int = 0) -> Scene:
    """Go1 standing on the floor, its 12 joints held at the standing pose by servos."""
    import mujoco

    model, world = jaxdyn.load_scene(erd_path(GO1), np.float64, floating_base=True,
                                     ground=True, self_collisions=False)
    world = world.with_options(max_contacts=MAX_CONTACTS["quadruped"])
    joints = model.joint_names[1:]
    servos = "".join(f'\n    <position name="{j}" joint="{j}" kp="{GO1_KP}"/>' for j in joints)
    xml = jaxdyn.to_mjcf(model, world=world)
    xml = xml.replace("</mujoco>", f"  <actuator>{servos}\n  </actuator>\n</mujoco>")
    mj_model = mujoco.MjModel.from_xml_string(xml)
    stand = np.asarray(jaxdyn.neutral_configuration(model), float).copy()
    stand[2] = GO1_HEIGHT
    for i, joint in enumerate(model.joint_names[1:], start=1):
        stand[model.q_offsets[i]] = (GO1_THIGH if "thigh" in joint else
                                     GO1_CALF if "calf" in joint else 0.0)
    rng = np.random.default_rng(seed)
    q0 = np.tile(stand, (batch, 1))
    q0[:, 2] += rng.uniform(-0.01, 0.01, batch)
    q0[:, 3:7] = [_quat(r) for r in rng.uniform(-0.03, 0.03, (batch, 3))]
    q0[:, 7:] += rng.uniform(-0.05, 0.05, (batch, model.nq - 7))
    qd0 = np.zeros((batch, model.nv))
    ctrl = np.tile(stand[_servos(model, mj_model)[0]], (max(steps, ctrl_steps), 1))
    return _scene("quadruped", model, world, mj_model, q0, qd0, ctrl, steps)


def arm_object(batch: int, steps: int, seed: int = 0, ctrl_steps: int = 0) -> Scene:
    """``ARM_OBJECT``: the arm pushing the two boxes under sinusoidal servo targets."""
    import mujoco

    mj_model = mujoco.MjModel.from_xml_string(ARM_OBJECT)
    with warnings.catch_warnings():  # its actuators: jaxdyn's controller is their law
        warnings.filterwarnings("ignore", message=r".*actuator")
        model, world = jaxdyn.load_scene(mj_model, np.float64)
    world = world.with_options(max_contacts=MAX_CONTACTS["arm_object"])
    from jaxdyn.io.mujoco_state import MujocoMap

    mm = MujocoMap(model, mj_model)
    qpos = np.tile(mj_model.qpos0, (batch, 1))
    rng = np.random.default_rng(seed)
    qpos[:, :6] = np.asarray(ARM_POSE) + rng.uniform(-0.03, 0.03, (batch, 6))
    for box in ("box1", "box2"):  # the boxes moved by up to 3 mm and turned by up to 3 deg
        a = mj_model.jnt_qposadr[mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_JOINT, box)]
        qpos[:, a:a + 2] += rng.uniform(-0.003, 0.003, (batch, 2))
        qpos[:, a + 3:a + 7] = [_quat([0.0, 0.0, z]) for z in rng.uniform(-0.05, 0.05, batch)]
    q0 = mm.q(qpos)
    qd0 = np.zeros((batch, model.nv))
    t = np.arange(max(steps, ctrl_steps)) * mj_model.opt.timestep
    ctrl = np.stack([ARM_POSE[j] + a * np.sin(2 * np.pi * f * t + phase)
                     for j, (a, f, phase) in enumerate(ARM_WAVE)], axis=1)
    return _scene("arm_object", model, world, mj_model, q0, qd0, ctrl, steps)


BUILDERS = {"quadruped": quadruped, "arm_object": arm_object}


# ---- the peers ---------------------------------------------------------------------------


def jaxdyn_rollout(scene: Scene, dtype):
    """``f(q0, qd0, ctrl)`` of one world, its (qs, qds), in ``dtype``."""
    model, world = scene.model.astype(dtype), scene.world.astype(dtype)
    servo, dt = scene.controller(dtype), scene.dt

    def one(q0, qd0, ctrl):
        return jaxdyn.rollout(model, q0, qd0, ctrl, dt, world=world, controller=servo)
    return one


def jaxdyn_step(scene: Scene, dtype):
    """``f(q, qd, u)`` of one world: one step under the servos."""
    model, world = scene.model.astype(dtype), scene.world.astype(dtype)
    servo, dt = scene.controller(dtype), scene.dt

    def one(q, qd, u):
        return jaxdyn.step(model, q, qd, servo(q, qd, u), dt, world=world)
    return one


def mjx_rollout(scene: Scene):
    """``f(qpos, qvel, ctrl)`` of one world: ``lax.scan`` of ``mjx.step``, its (qpos, qvel)
    trajectory; float32 (call it with x64 off)."""
    from mujoco import mjx

    mx = mjx.put_model(scene.mj_model)

    def one(qpos, qvel, ctrl):
        d = mjx.make_data(mx).replace(qpos=qpos, qvel=qvel)

        def body(d, u):
            d = mjx.step(mx, d.replace(ctrl=u))
            return d, (d.qpos, d.qvel)
        return jax.lax.scan(body, d, ctrl)[1]
    return one


def mujoco_states(scene: Scene, n: int | None = None) -> np.ndarray:
    """MuJoCo's ``mjSTATE_FULLPHYSICS`` vectors of the first ``n`` initial states."""
    import mujoco

    m, spec = scene.mj_model, mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(m)
    n = len(scene.qpos) if n is None else n
    out = np.empty((n, mujoco.mj_stateSize(m, spec)))
    for k in range(n):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = scene.qpos[k], scene.qvel[k]
        mujoco.mj_getState(m, d, out[k], spec)
    return out


def mujoco_qpos_qvel(scene: Scene, states: np.ndarray):
    """(qpos, qvel) of ``mjSTATE_FULLPHYSICS`` vectors (..., nstate)."""
    import mujoco

    m, spec = scene.mj_model, mujoco.mjtState.mjSTATE_FULLPHYSICS
    d = mujoco.MjData(m)
    flat = states.reshape(-1, states.shape[-1])
    qpos, qvel = np.empty((len(flat), m.nq)), np.empty((len(flat), m.nv))
    for k, s in enumerate(flat):
        mujoco.mj_setState(m, d, s, spec)
        qpos[k], qvel[k] = d.qpos, d.qvel
    return qpos.reshape(states.shape[:-1] + (m.nq,)), qvel.reshape(states.shape[:-1] + (m.nv,))


class MujocoRollout:
    """``mujoco.rollout`` of a scene on ``threads`` threads (the pool made once, outside the
    timing) from its first ``n`` initial states over its first ``steps`` controls, the output
    buffer allocated once."""

    def __init__(self, scene: Scene, threads: int, n: int | None = None,
                 steps: int | None = None):
        import mujoco
        from mujoco import rollout

        self.mj_model, self.threads = scene.mj_model, threads
        self.initial = mujoco_states(scene, n)
        n, ctrl = len(self.initial), scene.ctrl[:scene.steps if steps is None else steps]
        self.ctrl = np.ascontiguousarray(np.broadcast_to(ctrl, (n,) + ctrl.shape))
        self.nstep = len(ctrl)
        self.data = [mujoco.MjData(scene.mj_model) for _ in range(threads)]
        self.pool = rollout.Rollout(nthread=threads if threads > 1 else 0)
        self.out = np.empty((n, self.nstep, self.initial.shape[1]))

    def __call__(self) -> np.ndarray:
        """(n, steps, nstate): the state after each step."""
        self.pool.rollout(self.mj_model, self.data, self.initial, self.ctrl, nstep=self.nstep,
                          state=self.out)
        return self.out

    def close(self):
        self.pool.close()


# ---- the check -----------------------------------------------------------------------------


def check(scene: Scene, states: int, steps: int) -> dict:
    """jaxdyn's float64 rollout against MuJoCo C's from the first ``states`` initial states
    over ``steps`` steps: the largest absolute difference of qpos and of qvel (MuJoCo's
    coordinates) from ``mujoco.rollout`` (the timed peer, one thread), that rollout's
    difference from a loop of ``mj_step``, and the most contacts MuJoCo had."""
    import mujoco

    from jaxdyn.io.mujoco_state import MujocoMap

    with jax.enable_x64(True):
        one = jaxdyn_rollout(scene, np.float64)
        qs, qds = jax.jit(jax.vmap(one, in_axes=(0, 0, None)))(
            jnp.asarray(scene.q0[:states]), jnp.asarray(scene.qd0[:states]),
            jnp.asarray(scene.ctrl[:steps]))
    mm = MujocoMap(scene.model, scene.mj_model)
    qs, qds = np.asarray(qs[:, 1:]), np.asarray(qds[:, 1:])
    ours_qpos, ours_qvel = mm.qpos(qs), mm.qvel(qs, qds)
    ref = MujocoRollout(scene, 1, states, steps)
    qpos, qvel = mujoco_qpos_qvel(scene, ref())
    ref.close()
    m, d = scene.mj_model, mujoco.MjData(scene.mj_model)
    ncon, loop_err = 0, 0.0
    for s in range(states):
        mujoco.mj_resetData(m, d)
        d.qpos[:], d.qvel[:] = scene.qpos[s], scene.qvel[s]
        for k in range(steps):
            d.ctrl[:] = scene.ctrl[k]
            mujoco.mj_step(m, d)
            ncon = max(ncon, int(d.ncon))
            loop_err = max(loop_err, float(np.max(np.abs(d.qpos - qpos[s, k]))),
                           float(np.max(np.abs(d.qvel - qvel[s, k]))))
    err_qpos = float(np.max(np.abs(ours_qpos - qpos)))
    err_qvel = float(np.max(np.abs(ours_qvel - qvel)))
    return dict(states=states, steps=steps, dtype="float64", max_err_qpos=err_qpos,
                max_err_qvel=err_qvel, max_err=max(err_qpos, err_qvel),
                rollout_vs_mj_step=loop_err, mujoco_max_ncon=ncon,
                max_contacts=scene.world.options.max_contacts)


# ---- timing ---------------------------------------------------------------------------------


def place(batched, shared, cores: int):
    """(``batched`` split over the first ``cores`` JAX devices along their first axis,
    ``shared`` replicated on them); all on the first device where one is used or the batch
    does not divide."""
    from jaxdyn import parallel

    devices = jax.devices()[:cores]
    if len(devices) == 1 or len(batched[0]) % len(devices):
        return ([jax.device_put(x, devices[0]) for x in batched],
                [jax.device_put(x, devices[0]) for x in shared])
    mesh = parallel.batch_mesh(devices)
    return [parallel.shard(x, mesh) for x in batched], [parallel.replicate(x, mesh)
                                                         for x in shared]


def row(scene: Scene, peer: str, dtype: str, batch: int, run_batch: int, steps: int,
        run_s: float, compile_s: float | None = None, **extra) -> dict:
    per_step = run_s / (run_batch * steps)
    return dict(scene=scene.name, peer=peer, dtype=dtype, batch=batch, run_batch=run_batch,
                steps=steps, compile_s=compile_s, run_s=run_s, us_per_world_step=1e6 * per_step,
                world_steps_per_s=1.0 / per_step, **extra)


def bench_jaxdyn(scene: Scene, args) -> tuple[dict, dict]:
    """(the rollout's row, the one-step compile's record), float32."""
    one = jaxdyn_rollout(scene, np.float32)
    B, T = len(scene.q0), scene.steps
    f32 = lambda x: np.asarray(x, np.float32)
    (q0, qd0), (ctrl,) = place([f32(scene.q0), f32(scene.qd0)], [f32(scene.timed_ctrl)],
                               args.cores)
    compile_s, run_s = time_jax(jax.vmap(one, in_axes=(0, 0, None)), [q0, qd0, ctrl],
                                args.repeats)
    out = row(scene, "jaxdyn", "float32", B, B, T, run_s, compile_s, cores=args.cores,
              max_contacts=scene.world.options.max_contacts)
    u = np.tile(f32(scene.ctrl[0]), (B, 1))
    states, _ = place([f32(scene.q0), f32(scene.qd0), u], [], args.cores)
    step_compile_s, step_run_s = time_jax(jax.vmap(jaxdyn_step(scene, np.float32)), states, 1)
    return out, dict(step_compile_s=step_compile_s, step_run_s=step_run_s,
                     step_us_per_world=1e6 * step_run_s / B)


def bench_mjx(scene: Scene, args) -> dict:
    """MJX's row, float32, at ``--mjx-batch`` worlds (the first of the initial states)."""
    B, T = len(scene.q0), scene.steps
    n = min(B, args.mjx_batch)
    with jax.enable_x64(False):
        one = mjx_rollout(scene)
        f32 = lambda x: np.asarray(x, np.float32)
        (qpos, qvel), (ctrl,) = place([f32(scene.qpos[:n]), f32(scene.qvel[:n])],
                                      [f32(scene.timed_ctrl)], args.mjx_cores)
        compile_s, run_s = time_jax(jax.vmap(one, in_axes=(0, 0, None)), [qpos, qvel, ctrl],
                                    args.repeats)
    return row(scene, "mjx", "float32", B, n, T, run_s, compile_s, cores=args.mjx_cores,
               version=version("mujoco-mjx"))


def bench_mujoco(scene: Scene, peer: str, threads: int, n: int, args) -> dict:
    """MuJoCo C's row (``mujoco.rollout``, float64) on ``threads`` threads, ``n`` worlds."""
    import mujoco

    B, T = len(scene.q0), scene.steps
    runner = MujocoRollout(scene, threads, min(n, B))
    try:
        run_s = time_python(runner, args.repeats)
    finally:
        runner.close()
    return row(scene, peer, "float64", B, len(runner.initial), T, run_s, threads=threads,
               version=mujoco.__version__)


# ---- the run ------------------------------------------------------------------------------


def run(args) -> tuple[list[dict], list[dict]]:
    """(the rows, one record per scene: its sizes, the check, the step's compile)."""
    rows, scenes = [], []
    print(f"machine: {machine_line()}", flush=True)
    for name in args.scenes:
        scene = BUILDERS[name](args.batch, args.steps, args.seed, args.check_steps)
        m = scene.mj_model
        record = dict(scene=name, nq=scene.model.nq, nv=scene.model.nv, ngeom=int(m.ngeom),
                      candidate_pairs=scene.world.pairs.count, nu=int(m.nu), dt=scene.dt,
                      batch=args.batch, steps=args.steps,
                      max_contacts=scene.world.options.max_contacts)
        record["check"] = check(scene, min(args.check_states, args.batch), args.check_steps)
        c = record["check"]
        print(f"{name}: nv {record['nv']}, {record['ngeom']} geoms, {record['candidate_pairs']} "
              f"candidate pairs, jaxdyn max_contacts={record['max_contacts']}; check "
              f"(float64, {c['states']} states x {c['steps']} steps) jaxdyn vs mujoco.rollout: "
              f"qpos {c['max_err_qpos']:.1e}, qvel {c['max_err_qvel']:.1e}; rollout vs mj_step "
              f"{c['rollout_vs_mj_step']:.1e}; MuJoCo's contacts <= {c['mujoco_max_ncon']}",
              flush=True)
        scenes.append(record)
        for peer in args.peers:
            try:
                if peer == "jaxdyn":
                    out, step = bench_jaxdyn(scene, args)
                    record.update(step)
                    print(f"  jaxdyn one step: compile {step['step_compile_s']:.1f} s",
                          flush=True)
                elif peer == "mjx":
                    out = bench_mjx(scene, args)
                elif peer == "mujoco":
                    out = bench_mujoco(scene, peer, args.threads, args.batch, args)
                else:
                    out = bench_mujoco(scene, peer, 1, args.mujoco_1thread_batch, args)
            except Exception as e:  # a peer that cannot run this scene gets a failed row
                out = dict(scene=name, peer=peer, error=f"{type(e).__name__}: {e}"[:500])
                print(f"  {peer}: FAILED {out['error']}", flush=True)
                rows.append(out)
                continue
            rows.append(out)
            compile_s = "" if out["compile_s"] is None else f", compile {out['compile_s']:.1f} s"
            print(f"  {peer} B={out['run_batch']} T={out['steps']}: "
                  f"{out['us_per_world_step']:.2f} µs/world-step, "
                  f"{out['world_steps_per_s']:.3g} world-steps/s{compile_s}", flush=True)
    return rows, scenes


def ratios(rows: list[dict]) -> dict:
    """Per scene, jaxdyn's world-steps per second over each peer's (> 1: jaxdyn faster)."""
    out = {}
    for r in rows:
        if r.get("peer") == "jaxdyn" and "error" not in r:
            out[r["scene"]] = {f"jaxdyn_over_{p['peer']}": r["world_steps_per_s"] /
                               p["world_steps_per_s"] for p in rows
                               if p["scene"] == r["scene"] and p["peer"] != "jaxdyn"
                               and "error" not in p}
    return out


def markdown(rows: list[dict], scenes: list[dict], machine_record: dict | None = None) -> str:
    ratio = ratios(rows)
    lines = [f"Machine: {machine_line(machine_record)}.", "",
             "World simulation, µs per world-step (run / (worlds x steps)); jaxdyn x: jaxdyn's "
             "world-steps per second over the peer's.", "",
             "| scene | peer | dtype | worlds | steps | compile s | run s | µs / world-step | "
             "world-steps / s | jaxdyn x |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['scene']} | {r['peer']} | failed: {r['error'][:60]} |||||||")
            continue
        x = ratio.get(r["scene"], {}).get(f"jaxdyn_over_{r['peer']}")
        compile_s = "" if r["compile_s"] is None else f"{r['compile_s']:.1f}"
        lines.append(f"| {r['scene']} | {r['peer']} | {r['dtype']} | {r['run_batch']} | "
                     f"{r['steps']} | {compile_s} | {r['run_s']:.3g} | "
                     f"{r['us_per_world_step']:.3g} | {r['world_steps_per_s']:.3g} | "
                     f"{'' if x is None else f'{x:.2f}x'} |")
    lines.append("")
    for s in scenes:
        c = s["check"]
        step = (f"; one jaxdyn step compiles in {s['step_compile_s']:.1f} s"
                if "step_compile_s" in s else "")
        lines.append(f"{s['scene']}: nv {s['nv']}, {s['candidate_pairs']} candidate pairs, "
                     f"jaxdyn max_contacts={s['max_contacts']} (MuJoCo: rows for touching pairs "
                     f"only; it had <= {c['mujoco_max_ncon']} contacts in the check); float64 "
                     f"check against MuJoCo C, {c['states']} states x {c['steps']} steps: "
                     f"{c['max_err']:.1e}{step}.")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", default=",".join(SCENES), type=lambda s: s.split(","),
                   help=f"comma list of {list(SCENES)}")
    p.add_argument("--peers", default=",".join(PEERS), type=lambda s: [x for x in s.split(",")
                                                                      if x],
                   help=f"comma list of {list(PEERS)}")
    p.add_argument("--batch", default=4096, type=int, help="worlds (B)")
    p.add_argument("--steps", default=100, type=int, help="steps per world (T)")
    p.add_argument("--mjx-batch", default=64, type=int,
                   help="worlds MJX runs (it is slow on a CPU; compared per world-step)")
    p.add_argument("--mjx-cores", default=1, type=int,
                   help="CPU devices MJX splits its batch over (default 1: its batched LAPACK "
                        "Cholesky can hang on several CPU devices, docs/notes/cpu-speed.md)")
    p.add_argument("--mujoco-1thread-batch", default=1024, type=int,
                   help="worlds MuJoCo C runs on one thread")
    p.add_argument("--threads", default=os.cpu_count(), type=int,
                   help="MuJoCo C's threads (the CPU anchor; default os.cpu_count())")
    p.add_argument("--cores", default=None, type=int,
                   help="CPU devices the jax peers split their batch over "
                        "(jaxdyn.use_cpu_cores; default: one per usable core)")
    p.add_argument("--repeats", default=5, type=int)
    p.add_argument("--check-states", default=3, type=int)
    p.add_argument("--check-steps", default=50, type=int,
                   help="steps of the float64 check (Go1 lands on its feet in about 30)")
    p.add_argument("--seed", default=0, type=int)
    p.add_argument("--quick", action="store_true", help="B = 64, T = 10, one repeat")
    p.add_argument("--out", default=os.path.join(ROOT, "results", "world_cpu.json"))
    args = p.parse_args(argv)
    for name, known in (("scenes", SCENES), ("peers", PEERS)):
        unknown = [x for x in getattr(args, name) if x not in known]
        if unknown:
            raise SystemExit(f"unknown {name} {unknown}; {name}: {list(known)}")
    if args.quick:
        args.batch, args.steps, args.repeats = 64, 10, 1
        args.mjx_batch, args.mujoco_1thread_batch = 16, 64
    args.cores = jaxdyn.use_cpu_cores(args.cores)  # before JAX's first computation
    jax.config.update("jax_enable_x64", True)  # the float64 check; the timed peers are float32
    t0 = time.perf_counter()
    rows, scenes = run(args)
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump({"machine": machine(), "scenes": scenes, "rows": rows,
                   "ratios": ratios(rows), "options": vars(args),
                   "compilation_cache": jax.config.jax_compilation_cache_dir,
                   "seconds": time.perf_counter() - t0, "argv": sys.argv[1:]}, f, indent=1)
    print(markdown(rows, scenes))


if __name__ == "__main__":
    main()
