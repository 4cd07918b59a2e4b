"""Test robots shared by the test files, built per dtype (cached)."""

from __future__ import annotations

import functools

import numpy as np

import jaxdyn


def _inertia(rng, scale=0.05):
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
        kw.setdefault("inertia", _inertia(rng))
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


@functools.cache
def get(name: str, dtype=np.float64):
    """A test robot by name."""
    if name == "planar_2r":
        return jaxdyn.robots.planar_2r(1.3, 0.8, 1.1, 0.7, dtype=dtype)
    if name == "double_pendulum":
        return jaxdyn.robots.double_pendulum(dtype=dtype)
    if name == "mixed_tree":
        return mixed_tree(dtype)
    if name == "mixed_tree_fixed":
        return mixed_tree(dtype, floating_base=False)
    raise KeyError(name)


NAMES = ("planar_2r", "double_pendulum", "mixed_tree", "mixed_tree_fixed")


def random_state(model, seed=0, scale=1.0):
    """(q, qd, qdd, tau) as float64 NumPy arrays."""
    import jax

    rng = np.random.default_rng(seed)
    q = np.asarray(jaxdyn.random_configuration(model.astype(np.float64),
                                               jax.random.PRNGKey(seed)))
    qd, qdd, tau = (scale * rng.normal(size=model.nv) for _ in range(3))
    return q, qd, qdd, tau
