"""Scenes for the world-contact tests (MJCF text) and MuJoCo C references on them.

Each scene is small and deterministic; the ones the tests roll out for 200 steps are not
chaotic (a box settling on the floor, a sphere rolling, a capsule sliding to rest, an arm
pressed against its joint limits), so MuJoCo and jaxdyn stay within rounding of each other
for the whole run when both solve to convergence."""

from __future__ import annotations

import os

import numpy as np

SUITE = None  # dm_control's suite folder, found on first use


def suite(name: str) -> str:
    """The path of dm_control's ``suite/<name>.xml``."""
    global SUITE
    if SUITE is None:
        import importlib.util

        spec = importlib.util.find_spec("dm_control")
        SUITE = os.path.join(os.path.dirname(spec.origin), "suite")
    return os.path.join(SUITE, f"{name}.xml")


FLOOR = '<geom name="floor" type="plane" size="5 5 0.1"/>'

#: A box (free joint) settling onto the floor from a small drop, tilted about y.
BOX = f"""
<mujoco model="box">
  <option timestep="0.002"/>
  <worldbody>
    {FLOOR}
    <body name="box" pos="0 0 0.12" euler="0 4 0">
      <freejoint name="box"/>
      <geom name="box" type="box" size="0.1 0.07 0.05" mass="1.3"/>
    </body>
  </worldbody>
</mujoco>"""

#: A sphere rolling on the floor (rolling friction, condim 6, elliptic cone).
SPHERE = """
<mujoco model="sphere">
  <option timestep="0.002" cone="elliptic" impratio="3"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" condim="6" friction="0.8 0.01 0.002"/>
    <body name="ball" pos="0 0 0.0995">
      <freejoint name="ball"/>
      <geom name="ball" type="sphere" size="0.1" mass="0.6" condim="6"/>
    </body>
  </worldbody>
</mujoco>"""

#: An ellipsoid rocking and rolling on the floor (plane-ellipsoid: its support point).
ELLIPSOID = """
<mujoco model="ellipsoid">
  <option timestep="0.002"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="egg" pos="0 0 0.09" euler="0 40 0">
      <freejoint name="egg"/>
      <geom name="egg" type="ellipsoid" size="0.12 0.07 0.05" mass="0.5"/>
    </body>
  </worldbody>
</mujoco>"""

#: A capsule lying on the floor, sliding along its axis until friction stops it.
CAPSULE = f"""
<mujoco model="capsule">
  <option timestep="0.002"/>
  <worldbody>
    {FLOOR}
    <body name="capsule" pos="0 0 0.0498" euler="0 90 20">
      <freejoint name="capsule"/>
      <geom name="capsule" type="capsule" size="0.05 0.2" mass="0.8" friction="0.4"/>
    </body>
  </worldbody>
</mujoco>"""

#: A pile of primitives over the floor, for contacts of every pair kind jaxdyn tests:
#: plane with sphere, capsule, cylinder, box and mesh; sphere, capsule and box among
#: themselves; sphere and cylinder; condim 1 (an explicit pair), 3, 4 and 6; a positive
#: margin and gap on one geom.
MESH_VERTICES = " ".join(f"{x:.6f}" for v in [
    (0.06, 0.02, 0.01), (-0.05, 0.04, 0.02), (0.01, -0.06, 0.03), (-0.02, -0.03, -0.05),
    (0.04, 0.05, -0.03), (-0.06, -0.01, -0.02), (0.02, 0.01, 0.06), (0.05, -0.04, -0.04),
    (-0.03, 0.06, -0.01), (0.00, -0.02, -0.065), (-0.045, -0.05, 0.035), (0.035, 0.03, 0.045)]
    for x in v)

PILE = f"""
<mujoco model="pile">
  <option timestep="0.002"/>
  <asset>
    <mesh name="rock" vertex="{MESH_VERTICES}"/>
  </asset>
  <worldbody>
    <!-- contype/conaffinity: the rock touches the floor alone, the cylinder the floor and
         sphere3 (the convex collider's pairs, checked in test_collision_convex.py, would only
         add compile time here) -->
    <geom name="floor" type="plane" size="5 5 0.1" contype="7" conaffinity="7"/>
    <body name="b0" pos="0 0 0.06" euler="0 0 10">
      <freejoint/>
      <geom name="box0" type="box" size="0.12 0.08 0.05" mass="2"/>
    </body>
    <body name="b1" pos="0.02 0.01 0.155" euler="20 30 0">
      <freejoint/>
      <geom name="box1" type="box" size="0.05 0.05 0.045" mass="0.5"/>
    </body>
    <body name="s0" pos="0.3 0 0.08">
      <freejoint/>
      <geom name="sphere0" type="sphere" size="0.08" condim="4" mass="0.7"/>
    </body>
    <body name="s1" pos="0.25 0.05 0.23">
      <freejoint/>
      <geom name="sphere1" type="sphere" size="0.07" condim="1" mass="0.3"/>
    </body>
    <body name="c0" pos="-0.3 0 0.05" euler="0 90 0">
      <freejoint/>
      <geom name="capsule0" type="capsule" size="0.05 0.15" condim="6" mass="0.6"
            margin="0.01" gap="0.005"/>
    </body>
    <body name="c1" pos="-0.25 0.02 0.14" euler="80 0 30">
      <freejoint/>
      <geom name="capsule1" type="capsule" size="0.04 0.12" mass="0.4"/>
    </body>
    <body name="c2" pos="0.13 0.09 0.145" euler="0 60 0">
      <freejoint/>
      <geom name="capsule2" type="capsule" size="0.03 0.06" mass="0.2"/>
    </body>
    <body name="y0" pos="0 0.35 0.06" euler="10 0 0">
      <freejoint/>
      <geom name="cylinder0" type="cylinder" size="0.07 0.05" mass="0.8" contype="4"
            conaffinity="4"/>
    </body>
    <body name="m0" pos="0 -0.35 0.07" euler="15 25 35">
      <freejoint/>
      <geom name="rock" type="mesh" mesh="rock" mass="0.5" contype="2" conaffinity="2"/>
    </body>
    <body name="s2" pos="0.03 0.0 0.262">
      <freejoint/>
      <geom name="sphere2" type="sphere" size="0.06" mass="0.2"/>
    </body>
    <body name="s3" pos="0.01 0.36 0.175">
      <freejoint/>
      <geom name="sphere3" type="sphere" size="0.05" mass="0.2" contype="5" conaffinity="5"/>
    </body>
  </worldbody>
  <contact>
    <pair geom1="sphere1" geom2="capsule2" condim="1"/>
  </contact>
</mujoco>"""

#: A 3-link arm pushed into its joint limits, with friction loss, damping and a spring.
ARM = """
<mujoco model="arm">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <default><joint type="hinge" axis="0 1 0" damping="0.05" armature="0.01"/></default>
  <worldbody>
    <body name="l1" pos="0 0 1">
      <joint name="j1" range="-0.5 0.5" frictionloss="0.3"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.03" contype="0" conaffinity="0"/>
      <body name="l2" pos="0.3 0 0">
        <joint name="j2" range="-1 0.2" stiffness="2" springref="0.1" frictionloss="0.1"/>
        <geom type="capsule" fromto="0 0 0 0.25 0 0" size="0.025" contype="0" conaffinity="0"/>
        <body name="l3" pos="0.25 0 0">
          <joint name="j3" range="-0.3 0.3" margin="0.01"
                 solreflimit="0.01 0.8" solimplimit="0.8 0.95 0.002 0.4 3"/>
          <geom type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" contype="0"
                conaffinity="0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def compile_scene(xml: str):
    """(MjModel, temporary MJCF path) of a scene's text (``load_scene`` reads a file)."""
    import tempfile

    import mujoco

    f = tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False)
    f.write(xml)
    f.close()
    return mujoco.MjModel.from_xml_path(f.name), f.name


def converged(mj_model):
    """``mj_model`` solving its constraints to convergence (tolerance 0: until no step lowers
    the cost, at most 200 Newton iterations), in place; returned."""
    mj_model.opt.tolerance = 0.0
    mj_model.opt.iterations = 200
    return mj_model


def mj_trajectory(mj_model, steps: int, qfrc=None, qvel=None):
    """MuJoCo C's ``(qpos, qvel)`` (steps + 1, ...) from the model's initial state (or the
    initial ``qvel``), under a constant ``qfrc_applied`` (nv,)."""
    import mujoco

    d = mujoco.MjData(mj_model)
    if qvel is not None:
        d.qvel[:] = qvel
    if qfrc is not None:
        d.qfrc_applied[:] = qfrc
    qpos, qv = [d.qpos.copy()], [d.qvel.copy()]
    for _ in range(steps):
        mujoco.mj_step(mj_model, d)
        qpos.append(d.qpos.copy())
        qv.append(d.qvel.copy())
    return np.array(qpos), np.array(qv)


def mj_forward_at(mj_model, qpos, qvel, qfrc=None):
    """MuJoCo C's ``mj_forward`` at one state: (qacc, contacts as a list of dicts with
    ``geom``, ``pos``, ``frame``, ``dist``, and the constraint forces and types of the
    contact, limit and friction rows)."""
    import mujoco

    d = mujoco.MjData(mj_model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    if qfrc is not None:
        d.qfrc_applied[:] = qfrc
    mujoco.mj_forward(mj_model, d)
    contacts = [dict(geom=tuple(int(g) for g in c.geom), pos=c.pos.copy(),
                     frame=c.frame.reshape(3, 3).copy(), dist=float(c.dist),
                     excluded=bool(c.exclude))
                for c in d.contact]
    return d.qacc.copy(), contacts, d.efc_force.copy(), d.efc_type.copy()

#: Equality constraints: a 2-link pendulum whose tip is connected to the world (a closed
#: chain), two free bodies welded (one weld with a torque scale, one by sites), and a joint
#: coupling by a polynomial.
EQUALITY = """
<mujoco model="equality">
  <compiler angle="radian"/>
  <option timestep="0.002"/>
  <worldbody>
    <body name="a1" pos="0 0 1">
      <joint name="h1" type="hinge" axis="0 1 0" damping="0.01"/>
      <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" contype="0" conaffinity="0"/>
      <body name="a2" pos="0.3 0 0">
        <joint name="h2" type="hinge" axis="0 1 0"/>
        <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" contype="0" conaffinity="0"/>
        <site name="tip" pos="0 0 -0.3"/>
      </body>
    </body>
    <body name="p1" pos="1 0 1">
      <joint name="k1" type="hinge" axis="1 0 0"/>
      <geom type="box" size="0.05 0.05 0.2" pos="0 0 -0.2" contype="0" conaffinity="0"/>
    </body>
    <body name="p2" pos="1.3 0 1">
      <joint name="k2" type="hinge" axis="1 0 0"/>
      <geom type="box" size="0.05 0.05 0.2" pos="0 0 -0.2" contype="0" conaffinity="0"/>
    </body>
    <body name="f1" pos="0 1 1" euler="0.1 0.2 0.3">
      <freejoint/>
      <geom type="box" size="0.1 0.05 0.03" contype="0" conaffinity="0"/>
      <site name="s1" pos="0.1 0 0" euler="0.3 0 0"/>
    </body>
    <body name="f2" pos="0.25 1 1.05">
      <freejoint/>
      <geom type="sphere" size="0.05" contype="0" conaffinity="0"/>
      <site name="s2" pos="-0.05 0 0"/>
    </body>
    <body name="f3" pos="0 1.5 1">
      <freejoint/>
      <geom type="sphere" size="0.05" contype="0" conaffinity="0"/>
    </body>
    <site name="anchor" pos="0.3 0 0.7"/>
  </worldbody>
  <equality>
    <connect name="closure" site1="tip" site2="anchor"/>
    <joint name="coupling" joint1="k2" joint2="k1" polycoef="0.1 0.8 0.3 0 0"/>
    <weld name="glue" body1="f1" body2="f2" torquescale="0.5"/>
    <weld name="sites" site1="s1" site2="s2" active="false"/>
    <weld name="hold" body1="f3" solref="0.05 1"/>
  </equality>
</mujoco>"""
