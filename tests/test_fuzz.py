"""Property tests (hypothesis) over random trees.

Two families, because every new topology costs a compile (seconds) and a new parameter set
does not:

* ``test_random_topologies``: hypothesis draws the tree (1-6 bodies, any parent, joint types
  revolute / continuous / prismatic / ball and a free or fixed root, arbitrary or
  axis-aligned axes, placements, physically valid inertias down to 1e-3 kg) and a state
  (velocities up to 100 rad/s). Checked: FD(ID(qdd)) == qdd, M symmetric positive definite,
  and ID, M, FD against Pinocchio built through its own API.
* ``test_random_parameters_*``: fixed topologies with every joint type; hypothesis draws every
  number of the model (masses, centres of mass, inertias, axes, placements, armature,
  gravity) and the state, compiled once. Checked: RNEA == Euler-Lagrange (autodiff of the
  Lagrangian, ``jaxdyn.euler_lagrange_torques``) and ID, M, FD against MJX.

``derandomize=True``: CI runs the same examples every time (the database is off);
``HYPOTHESIS_PROFILE=explore`` draws 20 times as many new ones (about 10 minutes).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from reference import (
    MujocoMap,
    disable_constraints_and_passive,
    mjx_quantities,
    pinocchio_model_from,
    pinocchio_reference,
)

import jaxdyn
from jaxdyn.builder import rpy_matrix

settings.register_profile("ci", derandomize=True, database=None, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("explore", deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)
#: Examples per test = base x this (each new topology is a compile of a few seconds).
SCALE = 20 if PROFILE == "explore" else 1

JOINTS = ("revolute", "continuous", "prismatic", "ball")
finite = dict(allow_nan=False, allow_infinity=False)


def _unit(v):
    v = np.asarray(v, float)
    n = np.linalg.norm(v)
    return v / n if n > 1e-3 else np.array([0.0, 0.0, 1.0])


axes = st.one_of(
    st.sampled_from([(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0), (0, 0, -1.0)]),
    st.tuples(*[st.floats(-1, 1, **finite)] * 3).map(_unit),
)
#: Continuous joints about x, y or z (Pinocchio's unbounded revolute joints have no others).
aligned = st.sampled_from([(1.0, 0, 0), (0, 1.0, 0), (0, 0, 1.0)])
vec3 = st.tuples(*[st.floats(-0.5, 0.5, **finite)] * 3)
angles3 = st.tuples(*[st.floats(-np.pi, np.pi, **finite)] * 3)


@st.composite
def inertials(draw):
    """(mass, com, inertia about the com): positive mass, principal moments from non-negative
    second moments of the mass distribution (so the triangle inequality holds), rotated."""
    mass = 10.0 ** draw(st.floats(-3, 1, **finite))
    second = np.array(draw(st.tuples(*[st.floats(1e-4, 0.1, **finite)] * 3))) * mass
    principal = np.array([second[1] + second[2], second[0] + second[2], second[0] + second[1]])
    R = rpy_matrix(draw(angles3))
    return mass, np.array(draw(vec3)) * 0.4, R @ np.diag(principal) @ R.T


@st.composite
def trees(draw, max_bodies=6):
    """A ModelBuilder spec drawn by hypothesis, built into a float64 Model."""
    n = draw(st.integers(1, max_bodies))
    floating = draw(st.booleans())
    b = jaxdyn.ModelBuilder(gravity=(0, 0, -9.81), source="hypothesis tree")
    for i in range(n):
        mass, com, inertia = draw(inertials())
        if i == 0:
            jt = "free" if floating else draw(st.sampled_from(JOINTS))
            parent = None
        else:
            jt = draw(st.sampled_from(JOINTS))
            parent = f"b{draw(st.integers(0, i - 1))}"
        kw = {} if jt == "free" else dict(
            axis=draw(aligned if jt == "continuous" else axes), xyz=draw(vec3),
            rpy=draw(angles3), armature=draw(st.sampled_from([0.0, 0.01, 0.1])))
        if jt == "prismatic":
            kw.update(lower=-0.5, upper=0.5)
        b.add_body(f"b{i}", parent=parent, joint=jt, joint_name=f"j{i}", mass=mass, com=com,
                   inertia=inertia, **kw)
    return b.build(np.float64)


@st.composite
def states(draw, model):
    """(q, qd, qdd, tau): q from a drawn seed; velocity scale 0, 1e-3, 1 or 100."""
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    q = np.asarray(jaxdyn.random_configuration(model, jax.random.PRNGKey(seed)), float)
    scale = draw(st.sampled_from([0.0, 1e-3, 1.0, 100.0]))
    qd = scale * rng.standard_normal(model.nv)
    qdd, tau = (10.0 * rng.standard_normal(model.nv) for _ in range(2))
    return q, qd, qdd, tau


def _rel(actual, expected):
    expected = np.asarray(expected, float)
    return float(np.max(np.abs(np.asarray(actual) - expected))) / max(
        1e-12, float(np.max(np.abs(expected))))


@jax.jit
def _kernels(model, q, qd, qdd, tau):
    id_ = jaxdyn.inverse_dynamics(model, q, qd, qdd)
    return {"inverse_dynamics": id_, "mass_matrix": jaxdyn.mass_matrix(model, q),
            "forward_dynamics": jaxdyn.forward_dynamics(model, q, qd, tau),
            "roundtrip": jaxdyn.forward_dynamics(model, q, qd, id_)}


@settings(max_examples=6 * SCALE)
@given(data=st.data())
def test_random_topologies(data):
    model = data.draw(trees())
    q, qd, qdd, tau = data.draw(states(model))
    out = jax.tree_util.tree_map(np.asarray, _kernels(model, q, qd, qdd, tau))
    M = out["mass_matrix"]
    assert np.array_equal(M, M.T), "M is not exactly symmetric"
    assert np.linalg.eigvalsh(M).min() > 0, "M is not positive definite"
    assert _rel(out["roundtrip"], qdd) <= 1e-8, "FD(ID(qdd)) != qdd"
    ref = pinocchio_reference(pinocchio_model_from(model), model, q, qd, qdd, tau)
    for what in ("inverse_dynamics", "mass_matrix", "forward_dynamics"):
        assert _rel(out[what], ref[what]) <= 1e-9, f"{what} differs from Pinocchio"


# ---- fixed topologies, random numbers -------------------------------------------------------

#: (name, parents, joint types): every joint type, branching, a free and a fixed root.
TOPOLOGIES = [
    ("floating", (-1, 0, 1, 2, 0, 4), ("free", "revolute", "prismatic", "ball", "continuous",
                                       "revolute")),
    ("fixed", (-1, 0, 0, 2), ("ball", "revolute", "prismatic", "continuous")),
]


@st.composite
def parameters(draw, parents, joint_types):
    b = jaxdyn.ModelBuilder(gravity=draw(st.tuples(*[st.floats(-10, 10, **finite)] * 3)),
                            source="hypothesis parameters")
    for i, (p, jt) in enumerate(zip(parents, joint_types)):
        mass, com, inertia = draw(inertials())
        kw = {} if jt == "free" else dict(
            axis=draw(axes), xyz=draw(vec3), rpy=draw(angles3),
            armature=draw(st.floats(0, 0.1, **finite)))
        b.add_body(f"b{i}", parent=None if p < 0 else f"b{p}", joint=jt, joint_name=f"j{i}",
                   mass=mass, com=com, inertia=inertia, **kw)
    return b.build(np.float64)


def _both_sides(model, q, qd, qdd):
    return (jaxdyn.euler_lagrange_torques(model, q, qd, qdd),
            jaxdyn.inverse_dynamics(model, q, qd, qdd))


_el_and_rnea = jax.jit(_both_sides)


@pytest.mark.parametrize("name, parents, joint_types", TOPOLOGIES, ids=[t[0] for t in TOPOLOGIES])
def test_random_parameters_euler_lagrange(name, parents, joint_types):
    @settings(max_examples=25 * SCALE)
    @given(data=st.data())
    def check(data):
        model = data.draw(parameters(parents, joint_types))
        q, qd, qdd, _ = data.draw(states(model))
        el, rnea = _el_and_rnea(model, q, qd, qdd)
        assert _rel(rnea, el) <= 1e-9, f"RNEA {rnea} != Euler-Lagrange {el}"

    check()


@pytest.mark.parametrize("name, parents, joint_types", TOPOLOGIES, ids=[t[0] for t in TOPOLOGIES])
def test_random_parameters_mjx(name, parents, joint_types):
    mujoco = pytest.importorskip("mujoco")
    mjx = pytest.importorskip("mujoco.mjx")
    mjx_fn = jax.jit(mjx_quantities)

    @settings(max_examples=6 * SCALE)
    @given(data=st.data())
    def check(data):
        model = data.draw(parameters(parents, joint_types))
        q, qd, qdd, tau = data.draw(states(model))
        mj = disable_constraints_and_passive(mujoco.MjModel.from_xml_string(jaxdyn.to_mjcf(model)))
        mm = MujocoMap(model, mj)
        qfrc = np.linalg.solve(mm.T(q).T, tau)
        inv, M, _, qacc = mjx_fn(mjx.put_model(mj), *(jnp.asarray(x) for x in (
            mm.qpos(q), mm.qvel(q, qd), mm.qacc(q, qd, qdd), qfrc)))
        out = _kernels(model, q, qd, qdd, tau)
        assert _rel(out["inverse_dynamics"], mm.force(q, np.asarray(inv))) <= 1e-9
        assert _rel(out["mass_matrix"], mm.matrix(q, np.asarray(M))) <= 1e-9
        assert _rel(out["forward_dynamics"], mm.qdd(q, qd, np.asarray(qacc))) <= 1e-9

    check()
