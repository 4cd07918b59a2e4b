"""The kernel contract: jit, vmap over states AND models, no recompilation, clear errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from kernel_registry import KERNELS, call, kernels, output_shapes
from models import get, random_state, stacked_states

import jaxdyn


def test_no_recompilation_on_second_call():
    model = get("mixed_tree", np.float64)
    traces = []

    def f(model, q, qd, qdd):
        traces.append(1)
        return jaxdyn.inverse_dynamics(model, q, qd, qdd)

    jf = jax.jit(f)
    for seed in range(3):
        jf(model, *random_state(model, seed)[:3])
    # A model with other numbers but the same topology reuses the compiled function.
    heavier = model.replace(mass=2.0 * model.mass)
    jf(heavier, *random_state(model, 5)[:3])
    assert len(traces) == 1


def test_vmap_over_states_and_models():
    model = get("planar_2r", np.float64)
    q, qd, qdd, _ = stacked_states(model, range(5))
    batched = jax.vmap(jaxdyn.inverse_dynamics, in_axes=(None, 0, 0, 0))(model, q, qd, qdd)
    for b in range(5):
        np.testing.assert_allclose(batched[b], jaxdyn.inverse_dynamics(model, q[b], qd[b], qdd[b]),
                                   rtol=1e-12)
    # A batch of perturbed models (system identification): vmap over the pytree.
    scales = jnp.linspace(0.5, 1.5, 4)
    models = jax.vmap(lambda s: model.replace(mass=s * model.mass))(scales)
    out = jax.vmap(jaxdyn.mass_matrix, in_axes=(0, None))(models, q[0])
    for k, s in enumerate(scales):
        expected = jaxdyn.mass_matrix(model.replace(mass=s * model.mass), q[0])
        np.testing.assert_allclose(out[k], expected, rtol=1e-12)


def test_float32_model_computes_in_float32():
    model = get("mixed_tree", np.float32)
    q, qd, qdd, _ = (np.asarray(x, np.float32) for x in random_state(model, 0))
    assert jaxdyn.inverse_dynamics(model, q, qd, qdd).dtype == jnp.float32
    assert jaxdyn.mass_matrix(model, q).dtype == jnp.float32


@pytest.mark.parametrize("kernel", kernels())
def test_kernel_returns_its_shapes_in_the_model_dtype(kernel):
    """Every kernel of the registry, traced (jax.eval_shape) for a float32 model with float64
    states and external wrenches (float32: see the next test): the shapes of its output
    kind, all float32. (Wrong shapes and dtypes of the inputs: test_bad_input.py.)"""
    model = get("mixed_tree", np.float32)
    state = {**dict(zip(("q", "qd", "qdd", "tau"), random_state(model, 0))),
             "f_ext": np.zeros((model.nbodies, 6), np.float32)}
    out = jax.eval_shape(lambda: call(kernel, model, state, f_ext=True))
    shapes = jax.tree_util.tree_map(lambda x: x.shape, out)
    assert tuple(shapes) == output_shapes(kernel, model), (shapes, output_shapes(kernel, model))
    assert {x.dtype for x in jax.tree_util.tree_leaves(out)} == {jnp.dtype(jnp.float32)}


def test_external_wrenches_are_cast_to_the_model_dtype():
    """(Found by the kernel registry's sweep: f_ext was not cast, so some kernels of a float32
    model returned float64 for float64 wrenches.)"""
    model = get("mixed_tree", np.float32)
    state = {**dict(zip(("q", "qd", "qdd", "tau"), random_state(model, 0))),
             "f_ext": np.zeros((model.nbodies, 6))}
    leaks = []
    for kernel in (k for k in KERNELS.values() if k.f_ext):
        out = jax.eval_shape(lambda k=kernel: call(k, model, state, f_ext=True))
        if {x.dtype for x in jax.tree_util.tree_leaves(out)} != {jnp.dtype(jnp.float32)}:
            leaks.append(kernel.name)
    assert not leaks, f"float64 outputs of a float32 model with float64 f_ext: {leaks}"


def test_external_force_shape_error():
    model = get("planar_2r", np.float64)
    with pytest.raises(ValueError, match=r"`f_ext` must have shape \(2, 6\)"):
        jaxdyn.inverse_dynamics(model, np.zeros(2), np.zeros(2), np.zeros(2), np.zeros((2, 3)))


def test_model_is_a_pytree_with_static_topology():
    model = get("mixed_tree", np.float64)
    leaves, treedef = jax.tree_util.tree_flatten(model)
    assert all(isinstance(x, jax.Array) for x in leaves)
    rebuilt = jax.tree_util.tree_unflatten(treedef, leaves)
    assert rebuilt.joint_types == model.joint_types and rebuilt.nq == model.nq
    assert model.nq == model.nv + 1 + model.joint_types.count("ball")  # one per quaternion
    assert model.joint_names[0] == "root_joint"
    assert "tool" in model.frame_names and "tool" not in model.body_names  # fixed joint folded
