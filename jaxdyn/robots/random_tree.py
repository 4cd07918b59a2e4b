"""Seeded random kinematic trees, for tests and benchmarks.

    model = jaxdyn.robots.random_tree.random_tree(0, nbodies=30, floating_base=True)

The same seed always gives the same model (NumPy's ``default_rng``). Every body is physically
valid: positive mass, a rotational inertia about the centre of mass whose principal moments
satisfy the triangle inequality, rotated by a random rotation. So the model loads in MuJoCo
(``jaxdyn.io.mujoco.to_mjcf``) and Pinocchio without any bound or fix-up.
"""

from __future__ import annotations

import numpy as np

from ..builder import ModelBuilder
from ..model import BALL, CONTINUOUS, FREE, PRISMATIC, REVOLUTE, Model

_ALLOWED = (REVOLUTE, CONTINUOUS, PRISMATIC, BALL)


def _random_rotation(rng) -> np.ndarray:
    """Uniform on SO(3) (a normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _random_inertia(rng, mass: float) -> np.ndarray:
    """A rotational inertia about the centre of mass: principal moments of a solid box of
    random size (so A + B >= C always holds, strictly), rotated randomly."""
    sx, sy, sz = rng.uniform(0.05, 0.4, size=3) ** 2
    moments = mass / 12.0 * np.array([sy + sz, sx + sz, sx + sy])
    R = _random_rotation(rng)
    I = R @ np.diag(moments) @ R.T
    return 0.5 * (I + I.T)


def random_tree(seed: int, nbodies: int = 20, floating_base: bool = False,
                joint_types=(REVOLUTE, PRISMATIC, BALL), dtype=None) -> Model:
    """A random branching tree of ``nbodies`` bodies with mixed joint types.

    Topology: the ``k``-th body drawn hangs from the one drawn before it with probability 1/2
    (long chains) and from a uniformly chosen earlier one otherwise (branches); the bodies
    are then numbered depth-first, as MuJoCo numbers the bodies of an MJCF. Each joint has a
    random type from ``joint_types``, a random unit axis, and a random placement (offset up
    to 0.3 along each axis, uniform random rotation). Bodies: mass uniform in [0.2, 2],
    centre of mass up to 0.1 from the joint along each axis, the inertia of a solid box of
    random size (see ``_random_inertia``). Revolute joints get limits ``[-lo, hi]`` with
    ``lo, hi`` in [1, 3]; prismatic ones [-0.5, 0.5]; every joint but a free one gets
    armature in [0, 0.05] and damping in [0, 0.5]. Each leaf body carries a frame
    ``f"{body}_tip"``. Gravity is (0, 0, -9.81).

    Args:
        seed: the NumPy random seed.
        nbodies: number of moving bodies (>= 1).
        floating_base: the root gets a free joint (no armature or damping).
        joint_types: the types to draw from; any of "revolute", "continuous",
            "prismatic", "ball".
        dtype: float dtype of the model (default as ``ModelBuilder.build``).
    Returns:
        The ``Model``, with bodies ``body0..`` and joints ``joint0..`` (the free joint of a
        floating base is ``"root_joint"``).
    """
    joint_types = tuple(joint_types)
    if nbodies < 1:
        raise ValueError(f"nbodies must be >= 1, got {nbodies}")
    if not joint_types or any(t not in _ALLOWED for t in joint_types):
        raise ValueError(f"joint_types must be a non-empty subset of {_ALLOWED}, "
                         f"got {joint_types}")
    rng = np.random.default_rng(seed)
    drawn = []  # per generated body: parent (generation index) and add_body arguments
    for k in range(nbodies):
        if k == 0:
            parent = -1
        elif rng.uniform() < 0.5:
            parent = k - 1
        else:
            parent = int(rng.integers(0, k))
        free = k == 0 and floating_base
        jt = FREE if free else str(joint_types[int(rng.integers(len(joint_types)))])
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        xyz = rng.uniform(-0.3, 0.3, size=3)
        R = _random_rotation(rng)
        mass = float(rng.uniform(0.2, 2.0))
        com = rng.uniform(-0.1, 0.1, size=3)
        inertia = _random_inertia(rng, mass)
        armature = float(rng.uniform(0.0, 0.05))
        damping = float(rng.uniform(0.0, 0.5))
        lower, upper = -np.inf, np.inf
        if jt == REVOLUTE:
            lower, upper = -float(rng.uniform(1.0, 3.0)), float(rng.uniform(1.0, 3.0))
        elif jt == PRISMATIC:
            lower, upper = -0.5, 0.5
        if free:
            xyz, R, armature, damping = np.zeros(3), np.eye(3), 0.0, 0.0
        drawn.append((parent, dict(joint=jt, axis=axis, xyz=xyz, rotation=R, mass=mass,
                                   com=com, inertia=inertia, armature=armature,
                                   damping=damping, lower=lower, upper=upper)))
    tips = [rng.uniform(-0.2, 0.2, size=3) for _ in range(nbodies)]

    # Number the bodies depth-first (children in generation order): the order MuJoCo gives
    # the bodies of an MJCF, so that from_mujoco(to_mjcf(model)) keeps it.
    children = [[] for _ in range(nbodies)]
    for k, (parent, _) in enumerate(drawn):
        if parent >= 0:
            children[parent].append(k)
    order, stack = [], [0]
    while stack:
        k = stack.pop()
        order.append(k)
        stack.extend(reversed(children[k]))
    index = {k: n for n, k in enumerate(order)}

    b = ModelBuilder(gravity=(0.0, 0.0, -9.81), source=f"random_tree(seed={seed})")
    for n, k in enumerate(order):
        parent, kw = drawn[k]
        free = kw["joint"] == FREE
        b.add_body(f"body{n}", parent=None if parent < 0 else f"body{index[parent]}",
                   joint_name="root_joint" if free else f"joint{n}", **kw)
    for n, k in enumerate(order):
        if not children[k]:
            b.add_frame(f"body{n}_tip", f"body{n}", xyz=tips[k])
    return b.build(dtype)
