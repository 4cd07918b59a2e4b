"""Gradients through contact (``jaxdyn.contacts.solver``'s implicit derivatives): against
central differences of the forward solve and against forward mode through the solver's own
iterations, in float64 and float32; reverse mode through rollouts with contact, whose memory
does not grow with the solver's iteration budget; no NaN at touch-down, zero normal force or
zero slip; and the margin that gives gradients before touch-down.

One compiled program per function and scene: the states (sliding, sticking, tilted on an edge)
are one ``vmap`` batch."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from helpers import assert_close, check_derivatives

import jaxdyn

BOX = """
<mujoco>
  <option timestep="0.002" cone="{cone}"/>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <body name="box" pos="0 0 0.2">
      <freejoint/>
      <geom name="box" type="box" size="0.1 0.07 0.05" mass="1.3" condim="{condim}"/>
    </body>
  </worldbody>
</mujoco>"""


def _box(cone, condim, dtype):
    m = mujoco.MjModel.from_xml_string(BOX.format(cone=cone, condim=condim))
    model, world = jaxdyn.load_scene(m, dtype=dtype)
    return model, world.with_options(tolerance=0.0)


def _box_states(model):
    """(q, qd, tau) batches of 3: sliding along x on a face, at rest pushed sideways below
    the friction limit (sticking), tilted on an edge and spinning."""
    dtype = model.dtype
    q0 = np.asarray(jaxdyn.neutral_configuration(model), float)
    flat = q0.copy()
    flat[2] = 0.0499
    tilt = q0.copy()
    a = 0.1
    tilt[3:7] = [np.cos(a / 2), 0.0, np.sin(a / 2), 0.0]
    tilt[2] = 0.05 * np.cos(a) + 0.1 * np.sin(a) - 2e-4
    q = np.stack([flat, flat, tilt])
    qd = np.zeros((3, model.nv))
    qd[0, 3], qd[0, 4] = 0.8, 0.1                    # sliding (body-frame linear velocity)
    qd[2] = [0.3, -0.2, 1.5, 0.2, 0.4, -0.1]         # tilted: rolling, spinning
    tau = np.zeros((3, model.nv))
    tau[1, 3], tau[1, 4] = 2.0, -1.0                 # 2.2 N against mu m g = 12.8 N: sticks
    tau[2, 0] = 0.3
    return tuple(jnp.asarray(x, dtype) for x in (q, qd, tau))


def _forward(model, world):
    """(q, qd, tau, friction, timeconst, mass) -> (qdd, constraint forces) of ``world_forward``,
    batched over states."""
    def one(q, qd, tau, friction, timeconst, mass):
        geoms = world.geoms.replace(friction=world.geoms.friction.at[:, 0].set(friction),
                                    solref=world.geoms.solref.at[:, 0].set(timeconst))
        out = jaxdyn.world_forward(model.replace(mass=mass), world.replace(geoms=geoms), q, qd,
                                   tau)
        return out.qdd, out.force
    return jax.vmap(one, in_axes=(0, 0, 0, None, None, None))


def _data(model, world, states):
    return (*states, jnp.asarray(0.7, model.dtype), world.geoms.solref[0, 0], model.mass)


CASES = [("pyramidal", 3), pytest.param("elliptic", 3, marks=pytest.mark.slow)]


@pytest.mark.parametrize("cone,condim", CASES)
def test_implicit_derivatives_match_central_differences_and_unrolled_iterations(cone, condim):
    """float64: jvp and vjp of the accelerations and constraint forces with respect to the
    state, the torques, the friction coefficient, the contacts' time constant and the masses,
    against central differences (1e-6) and against forward mode through the Newton
    iterations themselves (``implicit_gradient=False``)."""
    model, world = _box(cone, condim, np.float64)
    args = _data(model, world, _box_states(model))
    f = _forward(model, world)
    # the states are what they claim: every contact active, none at a zone boundary
    check_derivatives(f, args, modes=("fwd", "rev"), directions=2, eps=1e-7, rtol=1e-6)
    unrolled = _forward(model, world.with_options(implicit_gradient=False))
    t = jax.tree_util.tree_map(lambda x: jnp.asarray(
        np.random.default_rng(1).standard_normal(np.shape(x)), x.dtype), args)
    implicit = jax.jit(lambda a, t: jax.jvp(f, a, t))(args, t)
    reference = jax.jit(lambda a, t: jax.jvp(unrolled, a, t))(args, t)
    for k, what in enumerate(("qdd", "force")):
        assert_close(implicit[0][k], reference[0][k], np.float64, rtol=1e-12, what=what)
        # elliptic cones are solved to ~sqrt(eps) (the cost's stopping rule), so their
        # implicit tangents agree with the iterations' to about 1e-8
        assert_close(implicit[1][k], reference[1][k], np.float64,
                     rtol=1e-9 if cone == "pyramidal" else 1e-7, what=f"d {what}")


def test_implicit_derivatives_in_float32():
    """float32, pyramidal: the implicit tangents against forward mode through the
    iterations (1e-3 relative: the solve stops at float32's rounding)."""
    model, world = _box("pyramidal", 3, np.float32)
    args = _data(model, world, _box_states(model))
    t = jax.tree_util.tree_map(lambda x: jnp.asarray(
        np.random.default_rng(2).standard_normal(np.shape(x)), x.dtype), args)
    f = _forward(model, world)
    unrolled = _forward(model, world.with_options(implicit_gradient=False))
    implicit = jax.jit(lambda a, t: jax.jvp(f, a, t)[1])(args, t)
    reference = jax.jit(lambda a, t: jax.jvp(unrolled, a, t)[1])(args, t)
    for k, what in enumerate(("qdd", "force")):
        assert np.all(np.isfinite(np.asarray(implicit[k])))
        assert_close(implicit[k], reference[k], np.float32, rtol=1e-3, what=f"d {what}")


@pytest.mark.parametrize("condim", [3, pytest.param(6, marks=pytest.mark.slow)])
def test_elliptic_gradients_are_finite_at_zero_slip_zero_force_and_separation(condim):
    """Elliptic cones (condim 3: sliding friction; 6: with torsional and rolling friction),
    float32: reverse mode at the box exactly touching the floor at rest (zero slip), touching
    and leaving it (zero normal force), resting on it (sticking, every tangential velocity
    zero) and 1 cm above it: finite everywhere."""
    model, world = _box("elliptic", condim, np.float32)
    q0 = np.asarray(jaxdyn.neutral_configuration(model), float)
    q = np.stack([q0] * 4)
    q[:, 2] = [0.05, 0.05, 0.0499, 0.06]
    qd = np.zeros((4, model.nv))
    qd[1, 5] = 0.5                                   # leaving the floor
    states = tuple(jnp.asarray(x, model.dtype) for x in (q, qd, np.zeros((4, model.nv))))
    f = _forward(model, world)
    loss = lambda *a: jnp.sum(f(*a)[0] ** 2) + jnp.sum(jnp.sin(f(*a)[1]))
    grads = jax.jit(jax.grad(loss, argnums=tuple(range(6))))(*_data(model, world, states))
    for g in grads:
        assert np.all(np.isfinite(np.asarray(g)))


def _slide(model, world, steps):
    """The distance a box slides in ``steps`` steps from 1 m/s on the floor, as a function of
    the friction coefficient and the box's mass."""
    rest = jaxdyn.neutral_configuration(model).at[2].set(0.0499)
    qd = jnp.zeros(model.nv, model.dtype).at[3].set(1.0)
    taus = jnp.zeros((steps, model.nv), model.dtype).at[:, 3].set(3.0)

    def distance(friction, mass):
        w = world.replace(geoms=world.geoms.replace(
            friction=world.geoms.friction.at[:, 0].set(friction)))
        qs, _ = jaxdyn.rollout(model.replace(mass=mass), rest, qd, taus, 0.002, world=w)
        return qs[-1, 0] - qs[0, 0]
    return distance


@pytest.mark.slow
def test_rollout_gradient_memory_does_not_grow_with_solver_iterations():
    """Reverse mode through a 40-step rollout of a box sliding under a push (float64): the
    gradient with respect to the friction coefficient and the mass against central
    differences, and the compiled gradient's temporary memory the same for a budget of 4 and
    of 64 Newton iterations (the iterations are not stored)."""
    model, world = _box("pyramidal", 3, np.float64)
    world = world.with_options(tolerance=1e-12)
    mass = model.mass
    grads, memory = {}, {}
    for iterations in (4, 64):
        distance = _slide(model, world.with_options(iterations=iterations), 40)
        compiled = jax.jit(jax.grad(distance, argnums=(0, 1))).lower(0.5, mass).compile()
        memory[iterations] = compiled.memory_analysis().temp_size_in_bytes
        grads[iterations] = compiled(0.5, mass)
    assert memory[4] == memory[64], memory
    distance = jax.jit(_slide(model, world.with_options(iterations=64), 40))
    eps = 1e-6
    d_mu = (distance(0.5 + eps, mass) - distance(0.5 - eps, mass)) / (2 * eps)
    e = jnp.zeros_like(mass).at[0].set(eps)  # the box: body 0
    d_m = (distance(0.5, mass + e) - distance(0.5, mass - e)) / (2 * eps)
    assert_close(grads[64][0], d_mu, np.float64, rtol=1e-6, what="d distance / d mu")
    assert_close(grads[64][1][0], d_m, np.float64, rtol=1e-6, what="d distance / d mass")
    assert float(grads[64][0]) < 0 and float(grads[64][1][0]) < 0  # more friction, more mass:
    # less slide under the same push


def test_margin_gives_gradients_before_touch_down():
    """A box 5 mm above the floor: without a margin its acceleration does not depend on its
    height (no contact, zero gradient); with a 1 cm margin the contact is active and the
    gradient is not zero (MuJoCo's ``margin``: the soft contact acts from that distance)."""
    model, world = _box("pyramidal", 3, np.float64)
    q = jaxdyn.neutral_configuration(model).at[2].set(0.055)
    qd = jnp.zeros(model.nv, model.dtype)

    def vertical_acceleration(height, margin):
        geoms = world.geoms.replace(margin=jnp.full_like(world.geoms.margin, margin))
        out = jaxdyn.world_forward(model, world.replace(geoms=geoms), q.at[2].set(height), qd,
                                   jnp.zeros(model.nv, model.dtype))
        return out.qacc[5]  # the linear z (dofs: angular, then linear)

    grad = jax.jit(jax.grad(vertical_acceleration))
    assert float(grad(0.055, 0.0)) == 0.0
    assert float(grad(0.055, 0.01)) < -1.0  # lower: pushed harder


@pytest.fixture(scope="module")
def go1_states():
    """Go1 on the ground (its URDF's collision geometry, float32) and 10,000 states, a
    quarter of each kind: the lowest geom point exactly at the ground (touch-down) with
    random velocities; the same at rest (zero slip); 3 mm into the ground; 1 cm above it (no
    contact). Joint angles uniform within their limits, the base tilted up to ~0.5 rad."""
    import warnings

    from jaxdyn.collision import collide
    from jaxdyn.kinematics import parent_transforms, world_transforms

    path = jaxdyn.robots.example_robot_data_path("go1_description/urdf/go1.urdf")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=r".*no collision function")
        model, world = jaxdyn.load_scene(path, floating_base=True, ground=True,
                                         self_collisions=False, dtype=np.float32)
    n = 10_000
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(model.q_lower)[1:], np.asarray(model.q_upper)[1:]
    q = np.tile(np.asarray(jaxdyn.neutral_configuration(model)), (n, 1))
    q[:, 7:] = rng.uniform(np.maximum(lo, -3.0), np.minimum(hi, 3.0), (n, model.nq - 7))
    axis = rng.normal(0.0, 0.3, (n, 3))
    angle = np.linalg.norm(axis, axis=1, keepdims=True)
    q[:, 3:7] = np.concatenate([np.cos(angle / 2), np.sin(angle / 2) * axis / angle], 1)
    q = jnp.asarray(q, model.dtype)

    @jax.jit
    @jax.vmap
    def lowest(q):  # the deepest slot: with the whole robot in the ground (1 m down), every
        # slot reports its distance (separated boxes, cylinders report none)
        q = q.at[2].set(-1.0)
        return jnp.min(collide(world, *world_transforms(model, parent_transforms(model, q))).dist)

    depth = np.repeat([0.0, 0.0, 0.003, -0.01], n // 4)
    q = q.at[:, 2].set(-1.0 - lowest(q) - jnp.asarray(depth, model.dtype))
    qd = rng.normal(0.0, 1.0, (n, model.nv))
    qd[n // 4:n // 2] = 0.0
    tau = rng.normal(0.0, 5.0, (n, model.nv)) * (np.arange(model.nv) >= 6)
    return (model, world.with_options(max_contacts=8), q, jnp.asarray(qd, model.dtype),
            jnp.asarray(tau, model.dtype), depth)


@pytest.mark.slow
def test_no_nan_in_gradients_over_10000_quadruped_states(go1_states):
    """Reverse mode through one MuJoCo step of Go1 on the ground (float32, pyramidal cones,
    joint limits and friction loss) with respect to the state, the torques, the friction
    coefficient and the link masses: finite at every one of the 10,000 states, touch-down,
    zero slip and separation included; and the contacts are what the states claim."""
    model, world, q, qd, tau, depth = go1_states

    def loss(q, qd, tau, friction, mass):
        w = world.replace(geoms=world.geoms.replace(
            friction=world.geoms.friction.at[:, 0].set(friction)))
        qn, qdn = jaxdyn.step(model.replace(mass=mass), q, qd, tau, 0.002, world=w)
        return jnp.sum(qn ** 2) + jnp.sum(jnp.sin(qdn))

    grad = jax.grad(loss, argnums=(0, 1, 2, 3, 4))
    friction = jnp.asarray(0.8, model.dtype)

    @jax.jit
    def run(q, qd, tau):
        g = jax.lax.map(lambda s: grad(*s, friction, model.mass), (q, qd, tau),
                        batch_size=500)
        count = jax.lax.map(lambda s: jnp.sum(jaxdyn.world_forward(
            model, world, *s).contact.active), (q, qd, tau), batch_size=500)
        finite = jnp.stack([jnp.all(jnp.isfinite(x.reshape(len(q), -1)), 1)
                            for x in jax.tree_util.tree_leaves(g)])
        return jnp.all(finite, 0), count

    finite, count = (np.asarray(x) for x in run(q, qd, tau))
    assert finite.all(), f"{np.sum(~finite)} states with NaN/Inf gradients: " \
                         f"{np.flatnonzero(~finite)[:10]}"
    touch = depth == 0
    assert np.all(count[depth > 0] >= 1) and np.all(count[depth < 0] == 0)
    assert np.sum(count[touch] >= 1) > 0  # at the boundary: some touching, some not
