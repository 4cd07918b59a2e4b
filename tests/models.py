"""The registry of test robots: every robot a test sweeps, its builder and what it supports.

A robot is one line of ``ROBOTS``::

    Robot("ur5", "revolute", urdf=UR5, mujoco=True, mjx=(F32,)),

* ``joints``: its moving joint types (``test_suite.py`` checks them, and the kernel path the
  capabilities below promise, against the built model).
* ``build``: ``dtype -> Model``; a ``urdf`` robot (a file of example-robot-data) is loaded by
  ``jaxdyn.load_urdf`` (floating base where ``joints`` has ``free``; mimic joints ignored).
* ``pinocchio``: compared with Pinocchio: ``"urdf"`` (Pinocchio parses the same file) or
  ``"api"`` (``reference.pinocchio_model_from``: the same tree through Pinocchio's API).
* ``mujoco``: its ``to_mjcf`` model is compared with MuJoCo C (``test_mujoco.py``);
  ``mjx``: the dtypes it is compared with MJX in (``test_mjx.py``; MJX compiles slowly).
* ``frame``: a frame the Pinocchio kinematics checks target.
* ``tags``: the sweeps that take it beyond its capabilities (``TAGS``).

Tests iterate the registry: ``robots("mujoco")`` gives pytest parameters (id: the name) of
every robot with all the capabilities named (``CAPABILITIES``); ``robots("mjx",
dtypes="mjx")`` gives ``(name, dtype)`` pairs; ``get(name, dtype)`` builds one (cached);
``random_state(model, seed)`` draws a state (what ``kernel_registry.arguments`` builds a
kernel's arguments from), ``stacked_states`` and ``random_batch`` batches of them.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import numpy as np
import pytest

import jaxdyn

F32, F64 = np.float32, np.float64
DTYPES = (F32, F64)

UR5 = "ur_description/urdf/ur5_robot.urdf"
SOLO12 = "solo_description/robots/solo12.urdf"
PANDA = "panda_description/urdf/panda.urdf"
KINOVA = "kinova_description/robots/kinova.urdf"
TALOS = "talos_data/robots/talos_reduced.urdf"

#: What the tags mean: the sweeps that take a robot beyond what its capabilities decide.
TAGS = {
    "small": "the small embedded robots every identity sweep takes, in both dtypes",
    "sample": "one robot per kernel path where a sweep is costly, and what make test-fast "
              "sweeps (models.fast_sample): the 2R arm (chain kernels) and the floating mixed "
              "tree (general kernels, every joint type); among the URDFs compared with "
              "Pinocchio, the Panda (fixed) and Solo12 (floating); among the chain kernels' "
              "trees, the one with two free bodies and branches",
    "arm": "the embedded Panda: the sweeps of the terms and the parameters take a real arm",
    "integrators": "the rollouts' sweeps (energy, discrete inverse dynamics)",
    "swing": "MuJoCo's integrators on a passive swing (test_integrators)",
    "chain_paths": "trees that exercise every path of jaxdyn.chains (test_kernels)",
}

#: Joint types with one dof (the chain kernels take them and free roots).
ONE_DOF = frozenset({"revolute", "continuous", "prismatic"})
ALL_JOINTS = ONE_DOF | {"ball", "free"}

#: What ``robots(*capabilities)`` selects by: the tags, and these.
CAPABILITIES = {
    "floating": "a free joint (floating base)",
    "fixed": "no free joint",
    "ball": "a ball joint",
    "one_dof": "only 1-dof joints",
    "all_joints": "every joint type: free, revolute, continuous, prismatic, ball",
    "chain_kernels": "the chain kernels take it (jaxdyn.kernels.supports: no ball joint)",
    "no_quaternions": "no ball or free joint (nq == nv)",
    "urdf": "a URDF file of example-robot-data",
    "pinocchio": "compared with Pinocchio",
    "mujoco": "compared with MuJoCo C through to_mjcf",
    "mjx": "compared with MJX",
    **TAGS,
}


@dataclasses.dataclass(frozen=True)
class Robot:
    name: str
    joints: str
    build: Callable | None = None
    urdf: str | None = None
    pinocchio: str | None = None
    mujoco: bool = False
    mjx: tuple = ()
    frame: str | None = None
    tags: frozenset = frozenset()

    def __post_init__(self):
        object.__setattr__(self, "tags", frozenset(self.tags))
        assert (self.build is None) != (self.urdf is None), f"{self.name}: build or urdf"
        assert self.joint_types <= ALL_JOINTS, f"{self.name}: joints {self.joints!r}"
        assert self.tags <= set(TAGS), f"{self.name}: unknown tags {sorted(self.tags - set(TAGS))}"
        assert self.pinocchio in (None, "urdf", "api"), f"{self.name}: pinocchio={self.pinocchio}"

    @property
    def joint_types(self) -> frozenset:
        return frozenset(self.joints.split())

    @property
    def floating(self) -> bool:
        return "free" in self.joint_types

    @property
    def capabilities(self) -> frozenset:
        jt = self.joint_types
        derived = {
            "floating": self.floating,
            "fixed": not self.floating,
            "ball": "ball" in jt,
            "one_dof": jt <= ONE_DOF,
            "all_joints": jt == ALL_JOINTS,
            "chain_kernels": "ball" not in jt,
            "no_quaternions": not jt & {"ball", "free"},
            "urdf": self.urdf is not None,
            "pinocchio": self.pinocchio is not None,
            "mujoco": self.mujoco,
            "mjx": bool(self.mjx),
        }
        return frozenset(k for k, v in derived.items() if v) | self.tags

    def make(self, dtype):
        if self.urdf is not None:
            from reference import erd_path

            return jaxdyn.load_urdf(erd_path(self.urdf), floating_base=self.floating, dtype=dtype,
                                    ignore_mimic=True)
        return self.build(dtype)


# --------------------------------------------------------------------------------------------
# Builders of the embedded test robots


def random_inertia(rng, scale=0.05):
    """A random physically valid rotational inertia (triangle inequality holds)."""
    a, b = rng.uniform(0.3, 1.0, size=2) * scale
    c = rng.uniform(abs(a - b) + 1e-3 * scale, a + b)
    A = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return A @ np.diag([a, b, c]) @ A.T


def mixed_tree(dtype=np.float64, floating_base=True):
    """A small branching tree with every joint type: a free (or fixed) base, revolute,
    continuous, prismatic and ball joints, a fixed joint folded away, off-axis placements."""
    rng = np.random.default_rng(7)

    def body(**kw):
        kw.setdefault("mass", float(rng.uniform(0.5, 2.0)))
        kw.setdefault("com", rng.normal(size=3) * 0.1)
        kw.setdefault("inertia", random_inertia(rng))
        return kw

    b = jaxdyn.ModelBuilder(gravity=(0.1, -0.2, -9.81), source="mixed_tree")
    if floating_base:
        b.add_body("base", joint="free", joint_name="root_joint", **body())
    else:
        b.add_body("base", joint="revolute", axis=(0, 0, 1), **body())
    b.add_body("arm1", parent="base", joint="revolute", axis=(0.3, 1.0, 0.2), xyz=(0.2, 0, 0.1),
               rpy=(0.3, -0.2, 0.5), armature=0.05, **body())
    b.add_body("arm2", parent="arm1", joint="prismatic", axis=(0, 0, 1), xyz=(0, 0.3, 0),
               rpy=(0.1, 0.4, -0.3), lower=-0.2, upper=0.3, **body())
    b.add_body("wrist", parent="arm2", joint="ball", xyz=(0.1, 0.05, 0.2), armature=0.02,
               **body())
    b.add_body("tool", parent="wrist", joint="fixed", xyz=(0.0, 0.0, 0.15), **body())
    b.add_body("finger", parent="tool", joint="continuous", axis=(1, 0, 0), xyz=(0.05, 0, 0),
               **body())
    b.add_body("leg", parent="base", joint="revolute", axis=(1, 0, 0), xyz=(-0.2, 0, -0.1),
               rpy=(-0.5, 0.1, 0.2), damping=0.3, **body())
    b.add_body("foot", parent="leg", joint="ball", xyz=(0, 0, -0.4), **body())
    return b.build(dtype)


def chain_tree(kind: str, dtype=np.float64):
    """Trees that exercise every path of jaxdyn.chains: branches at the root, mid-chain and at
    a free base, chains of one body, prismatic and revolute joints in one chain, two free
    bodies (``kind``: branchy, floating, two_free), three bodies (per-body arrays of shape
    (3, 3) must not be taken for matrices), and ``free_pair``: a free root with armature,
    a two-body chain and a branch at the base (the fused kernels' free-root tests; not in the
    registry, so no sweep takes it)."""
    rng = np.random.default_rng({"branchy": 3, "floating": 4, "two_free": 5, "three": 6,
                                 "free_pair": 7}[kind])

    def body(**kw):
        kw.setdefault("mass", float(rng.uniform(0.5, 2.0)))
        kw.setdefault("com", rng.normal(size=3) * 0.1)
        kw.setdefault("inertia", random_inertia(rng))
        kw.setdefault("xyz", rng.normal(size=3) * 0.2)
        kw.setdefault("rpy", rng.normal(size=3))
        return kw

    def axis():
        a = rng.normal(size=3)
        return a / np.linalg.norm(a)

    b = jaxdyn.ModelBuilder(gravity=(0.1, -0.2, -9.81), source=kind)
    if kind == "three":
        b.add_body("a", joint="revolute", axis=axis(), **body())
        b.add_body("b", parent="a", joint="prismatic", axis=axis(), **body())
        b.add_body("c", parent="a", joint="revolute", axis=(0, 0, 1), **body())
        return b.build(dtype)
    if kind == "free_pair":  # the smallest tree with a free root's paths: 4 bodies, nv 9
        b.add_body("base", joint="free", armature=0.1, **body(xyz=(0, 0, 0), rpy=(0, 0, 0)))
        b.add_body("a", parent="base", joint="revolute", axis=axis(), armature=0.02, **body())
        b.add_body("b", parent="a", joint="prismatic", axis=axis(), **body())
        b.add_body("c", parent="base", joint="revolute", axis=axis(), **body())
        return b.build(dtype)
    root = "free" if kind in ("floating", "two_free") else "revolute"
    placement = dict(xyz=(0, 0, 0), rpy=(0, 0, 0)) if root == "free" else {}
    b.add_body("base", joint=root, axis=axis(), armature=0.1, **body(**placement))
    joints = ["revolute", "prismatic", "continuous", "revolute", "revolute", "prismatic"]
    parents = ["base", "l0", "l1", "l1", "base", "l4"]  # branches at l1 and at the base
    for i, (jt, parent) in enumerate(zip(joints, parents)):
        b.add_body(f"l{i}", parent=parent, joint=jt, axis=axis(), armature=0.01 * i, **body())
    b.add_body("tip", parent="l5", joint="fixed", **body())
    b.add_body("single", parent="l3", joint="revolute", axis=axis(), **body())
    if kind == "two_free":
        b.add_body("ball2", joint="free", **body(xyz=(0, 0, 0), rpy=(0, 0, 0)))
        b.add_body("ball2_arm", parent="ball2", joint="revolute", axis=axis(), **body())
    return b.build(dtype)


def _random_tree(seed, nbodies, floating_base=False):
    from jaxdyn.robots.random_tree import random_tree

    return lambda dtype: random_tree(seed, nbodies, floating_base=floating_base, dtype=dtype)


# --------------------------------------------------------------------------------------------
# The registry

# Random trees: joint types revolute, prismatic, ball throughout, so MuJoCo's round trip keeps
# every body's type and order (test_mujoco: continuous joints come back as unlimited revolutes).
_TREE = "revolute prismatic ball"

ROBOTS = {r.name: r for r in [
    Robot("planar_2r", "revolute",
          build=lambda dtype: jaxdyn.robots.planar_2r(1.3, 0.8, 1.1, 0.7, dtype=dtype),
          mujoco=True, mjx=(F64,), tags={"small", "sample"}),
    Robot("double_pendulum", "revolute",
          build=lambda dtype: jaxdyn.robots.double_pendulum(dtype=dtype), mujoco=True,
          tags={"small"}),
    Robot("mixed_tree", "free revolute continuous prismatic ball", build=mixed_tree,
          pinocchio="api", tags={"small", "sample", "integrators", "swing"}),
    Robot("mixed_tree_fixed", "revolute continuous prismatic ball",
          build=functools.partial(mixed_tree, floating_base=False), tags={"small", "swing"}),
    Robot("panda", "revolute", build=lambda dtype: jaxdyn.robots.panda(dtype), mujoco=True,
          tags={"arm", "integrators", "swing"}),
    Robot("tree20_fixed_s0", _TREE, build=_random_tree(0, 20), mujoco=True),
    Robot("tree24_fixed_s1", _TREE, build=_random_tree(1, 24), mujoco=True),
    Robot("tree20_floating_s2", "free " + _TREE, build=_random_tree(2, 20, True), mujoco=True,
          mjx=(F32,)),
    Robot("ur5", "revolute", urdf=UR5, mujoco=True, mjx=(F32,)),
    Robot("solo12", "free revolute", urdf=SOLO12, pinocchio="urdf", mujoco=True,
          mjx=(F32, F64), frame="FL_FOOT", tags={"sample"}),
    # The Panda's second finger mimics the first; Pinocchio's parser treats it as an
    # independent joint by default, and so does ignore_mimic=True.
    Robot("panda_urdf", "revolute prismatic", urdf=PANDA, pinocchio="urdf", frame="panda_hand",
          tags={"sample"}),
    Robot("kinova", "revolute continuous", urdf=KINOVA, pinocchio="urdf"),
    Robot("talos_reduced", "free revolute", urdf=TALOS, pinocchio="urdf"),
    Robot("chain_branchy", "revolute prismatic continuous",
          build=functools.partial(chain_tree, "branchy"), tags={"chain_paths"}),
    Robot("chain_floating", "free revolute prismatic continuous",
          build=functools.partial(chain_tree, "floating"), tags={"chain_paths"}),
    Robot("chain_two_free", "free revolute prismatic continuous",
          build=functools.partial(chain_tree, "two_free"), tags={"chain_paths", "sample"}),
    Robot("chain_three", "revolute prismatic", build=functools.partial(chain_tree, "three"),
          tags={"chain_paths"}),
]}


def names(*capabilities: str) -> tuple[str, ...]:
    """The robots with all of ``capabilities`` (registry order)."""
    unknown = set(capabilities) - set(CAPABILITIES)
    if unknown:
        raise KeyError(f"unknown robot capabilities {sorted(unknown)}; "
                       f"they are {sorted(CAPABILITIES)}")
    return tuple(n for n, r in ROBOTS.items() if set(capabilities) <= r.capabilities)


def fast_sample(selected: tuple[str, ...]) -> tuple[str, ...]:
    """The robots of a sweep that ``make test-fast`` runs: those tagged ``sample`` (one per
    kernel path), or the sweep's first robot if none is. ``make test`` runs them all."""
    sample = tuple(n for n in selected if "sample" in ROBOTS[n].tags)
    return sample or selected[:1]


def robots(*capabilities: str, dtypes=None) -> list:
    """pytest parameters of the robots with all of ``capabilities``: the name (id: the name),
    or with ``dtypes="both"`` (float32 and float64) or ``dtypes="mjx"`` (the robot's ``mjx``
    dtypes) ``(name, dtype)`` pairs (id: ``name-float32``). Robots outside the sweep's
    ``fast_sample`` are marked ``slow`` (run by ``make test``, not ``make test-fast``)."""
    selected = names(*capabilities)
    fast = fast_sample(selected)
    marks = lambda n: () if n in fast else (pytest.mark.slow,)
    if dtypes is None:
        return [pytest.param(n, id=n, marks=marks(n)) for n in selected]
    pairs = [(n, d) for n in selected
             for d in {"both": DTYPES, "mjx": ROBOTS[n].mjx}[dtypes]]
    return [pytest.param(*p.values, id=p.id, marks=marks(p.values[0])) for p in cases(*pairs)]


def cases(*pairs) -> list:
    """pytest parameters ``(name, dtype)`` (id: ``name-float32``) for a sweep that picks each
    robot's dtypes itself (dtype-generic code, compile time the cost); the names must be
    registered."""
    for n, _ in pairs:
        if n not in ROBOTS:
            raise KeyError(f"no test robot {n!r}; robots are {list(ROBOTS)}")
    return [pytest.param(n, d, id=f"{n}-{np.dtype(d).name}") for n, d in pairs]


def robot(name: str) -> Robot:
    if name not in ROBOTS:
        raise KeyError(f"no test robot {name!r}; robots are {list(ROBOTS)}")
    return ROBOTS[name]


@functools.cache
def get(name: str, dtype=np.float64):
    """A test robot by name, built in ``dtype`` (cached)."""
    return robot(name).make(dtype)


#: The small robots: ``names("small")``.
NAMES = names("small")


def pinocchio_model(name: str):
    """A new Pinocchio model of robot ``name`` (its ``pinocchio`` kind): from the URDF (a free
    flyer for a floating base) or built through Pinocchio's API."""
    import pinocchio as pin

    r = robot(name)
    if r.pinocchio == "urdf":
        from reference import erd_path

        path = erd_path(r.urdf)
        return (pin.buildModelFromUrdf(path, pin.JointModelFreeFlyer()) if r.floating
                else pin.buildModelFromUrdf(path))
    if r.pinocchio == "api":
        from reference import pinocchio_model_from

        return pinocchio_model_from(get(name))
    raise ValueError(f"robot {name!r} is not compared with Pinocchio")


@functools.cache
def mjcf(name: str) -> str:
    """``to_mjcf`` of robot ``name`` (float64; cached)."""
    return jaxdyn.to_mjcf(get(name, np.float64))


@functools.cache
def mujoco_model(name: str):
    """The MjModel of ``mjcf(name)`` with constraints and passive forces disabled (cached)."""
    import mujoco
    from reference import disable_constraints_and_passive

    return disable_constraints_and_passive(mujoco.MjModel.from_xml_string(mjcf(name)))


# --------------------------------------------------------------------------------------------
# States


def random_state(model, seed=0, scale=1.0):
    """(q, qd, qdd, tau) as float64 NumPy arrays."""
    rng = np.random.default_rng(seed)
    q = np.asarray(jaxdyn.random_configuration(model.astype(np.float64),
                                               jax.random.PRNGKey(seed)))
    qd, qdd, tau = (scale * rng.normal(size=model.nv) for _ in range(3))
    return q, qd, qdd, tau


def stacked_states(model, seeds, dtype=None):
    """``random_state`` at each seed, stacked: (q, qd, qdd, tau) of shape (len(seeds), n); as
    jax arrays in ``dtype`` if given, else float64 NumPy arrays."""
    rows = [random_state(model, s) for s in seeds]
    out = [np.stack([r[k] for r in rows]) for k in range(4)]
    return out if dtype is None else [jax.numpy.asarray(x, dtype) for x in out]


def random_batch(model, seed, n):
    """n float64 states from one seed: q from random_configuration, qd/qdd/tau ~ N(0, 1),
    f_ext ~ N(0, 1) (nbodies, 6): (q, qd, qdd, tau, f_ext), each with a leading axis n."""
    rng = np.random.default_rng(seed)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    q = np.stack([np.asarray(jaxdyn.random_configuration(model.astype(np.float64), k))
                  for k in keys])
    qd, qdd, tau = (rng.standard_normal((n, model.nv)) for _ in range(3))
    f_ext = rng.standard_normal((n, model.nbodies, 6))
    return q, qd, qdd, tau, f_ext
