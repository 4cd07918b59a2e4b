"""Bad input at run time and through the Python API: what each gets (docs/errors.md).

Loader errors (files, XML, joints, inertias) are tested in ``test_urdf.py`` and
``test_mujoco.py``; ``test_errors_table_names_existing_tests`` checks that every row of the
docs/errors.md's table points at a test that exists.
"""

from __future__ import annotations

import ast
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from kernel_registry import STATE, call, kernel_of, kernels
from models import get, random_state

import jaxdyn
from jaxdyn.checks import checkify

ERRORS_PAGE = os.path.join(os.path.dirname(__file__), os.pardir, "docs", "errors.md")


@pytest.fixture(scope="module")
def model():
    return get("mixed_tree", np.float64)


@pytest.fixture(scope="module")
def state(model):
    q, qd, qdd, tau = random_state(model, 3)
    return {"q": q, "qd": qd, "qdd": qdd, "tau": tau}


def test_errors_table_names_existing_tests():
    """Every row of docs/errors.md's bad-input table names ``tests/FILE.py::test_NAME`` tests that
    exist (so every documented behaviour is tested)."""
    text = open(ERRORS_PAGE).read()
    section = text.split("### Bad input", 1)[1].split("\n## ", 1)[0]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "::" in line]
    assert len(rows) >= 15, f"the bad-input table has only {len(rows)} rows"
    for row in rows:
        refs = re.findall(r"`tests/(\w+)\.py::(\w+)`", row)
        assert refs, f"row without a test reference: {row}"
        for module, name in refs:
            assert name in _functions(module), f"{module}.{name} missing"


def _functions(module: str) -> set[str]:
    """The functions a test file defines (read, not imported: test files import no other)."""
    with open(os.path.join(os.path.dirname(__file__), f"{module}.py")) as f:
        return {n.name for n in ast.parse(f.read()).body if isinstance(n, ast.FunctionDef)}


# ---- states: length, batch axis, dtype ---------------------------------------------------
# Every kernel of the registry checks its state arguments at trace time (no compile).


def _size(model, name):
    what = STATE[name]
    return getattr(model, what), what


@pytest.mark.parametrize("kernel", kernels())
def test_wrong_length_names_argument(kernel, model, state):
    for name in kernel_of(kernel).state_args:
        size, what = _size(model, name)
        for wrong in (size - 1, size + 1):
            with pytest.raises(ValueError, match=rf"`{name}` must have shape \({size},\) "
                                                 rf"\(the model's {what} = {size}\)"):
                call(kernel, model, state, **{name: np.zeros(wrong)})


@pytest.mark.parametrize("kernel", kernels())
def test_batch_axis_gets_vmap_hint(kernel, model, state):
    for name in kernel_of(kernel).state_args:
        size, _ = _size(model, name)
        with pytest.raises(ValueError, match=rf"`{name}`.*It looks batched.*jax.vmap"):
            call(kernel, model, state, **{name: np.zeros((3, size))})


@pytest.mark.parametrize("kernel", kernels())
@pytest.mark.parametrize("bad_dtype", [np.complex128, bool])
def test_non_real_dtype_raises(bad_dtype, kernel, model, state):
    for name in kernel_of(kernel).state_args:
        size, _ = _size(model, name)
        with pytest.raises(TypeError, match=rf"`{name}` must be a real floating-point array"):
            call(kernel, model, state, **{name: np.zeros(size, bad_dtype)})


def test_other_real_dtypes_are_cast_to_the_model_dtype(model, state):
    model32 = model.astype(jnp.float32)
    out = jaxdyn.inverse_dynamics(model32, state["q"], state["qd"], state["qdd"])  # float64 in
    assert out.dtype == jnp.float32
    ref = jaxdyn.inverse_dynamics(model32, *(state[a].astype(np.float32)
                                             for a in ("q", "qd", "qdd")))
    np.testing.assert_array_equal(out, ref)
    q_int = np.asarray(jaxdyn.neutral_configuration(model), int)  # unit quaternions: exact
    M = jaxdyn.mass_matrix(model, q_int)
    assert M.dtype == jnp.float64
    np.testing.assert_array_equal(M, jaxdyn.mass_matrix(model, q_int.astype(float)))


def test_external_forces_wrong_shape(model, state):
    with pytest.raises(ValueError, match=rf"`f_ext` must have shape \({model.nbodies}, 6\)"):
        jaxdyn.inverse_dynamics(model, state["q"], state["qd"], state["qdd"],
                                np.zeros((model.nbodies, 3)))


# ---- non-finite values -------------------------------------------------------------------


@pytest.mark.parametrize("kernel", kernels("dynamics"))
def test_nan_in_state_propagates(kernel, model, state):
    """A NaN anywhere in an input shows in the output: never a finite wrong answer."""
    for name in kernel_of(kernel).state_args:
        for k in range(len(state[name])):
            x = np.array(state[name], copy=True)
            x[k] = np.nan
            out = call(kernel, model, state, **{name: x})
            leaves = jax.tree_util.tree_leaves(out)
            assert any(not np.all(np.isfinite(leaf)) for leaf in leaves), (
                f"{kernel}: NaN in {name}[{k}] gave a finite result")


@pytest.mark.parametrize("name", kernel_of("inverse_dynamics").state_args)
def test_checked_names_the_bad_argument(name, model, state):
    fn = jaxdyn.checked(jaxdyn.inverse_dynamics)
    np.testing.assert_allclose(fn(model, state["q"], state["qd"], state["qdd"]),
                               jaxdyn.inverse_dynamics(model, state["q"], state["qd"],
                                                       state["qdd"]))
    bad = {**state, name: np.array(state[name], copy=True)}
    bad[name][2] = np.inf
    with pytest.raises(checkify.JaxRuntimeError, match=rf"`{name}` holds a non-finite value "
                                                       r"\(first at flat index 2\)"):
        fn(model, bad["q"], bad["qd"], bad["qdd"])


def test_checked_works_on_a_vmapped_kernel(model, state):
    fn = jaxdyn.checked(jax.vmap(jaxdyn.forward_dynamics, in_axes=(None, 0, 0, 0)))
    Q, QD, TAU = (np.stack([state[a]] * 4) for a in ("q", "qd", "tau"))
    assert fn(model, Q, QD, TAU).shape == (4, model.nv)
    TAU[3, 1] = np.nan
    with pytest.raises(checkify.JaxRuntimeError, match=r"`tau` holds a non-finite value"):
        fn(model, Q, QD, TAU)


def test_checked_catches_bad_model_values_under_jit(model, state):
    """Values set inside a traced function cannot be checked by ``Model.replace``; ``checked``
    catches them at run time."""
    fn = jaxdyn.checked(lambda model, q: jaxdyn.mass_matrix(model, q))
    bad = jax.tree_util.tree_map(lambda x: x, model)  # a copy
    object.__setattr__(bad, "inertia", model.inertia.at[1, 0, 0].set(np.nan))
    with pytest.raises(checkify.JaxRuntimeError, match=r"`model.inertia` holds a non-finite"):
        fn(bad, state["q"])
    object.__setattr__(bad, "inertia", model.inertia)
    object.__setattr__(bad, "mass", model.mass.at[2].set(-1.0))
    with pytest.raises(checkify.JaxRuntimeError, match=r"`model.mass` holds a negative mass"):
        fn(bad, state["q"])


def test_checked_catches_zero_quaternion(model, state):
    i = model.joint_types.index("ball")
    q = np.array(state["q"], copy=True)
    q[model.q_slice(i)] = 0.0
    with pytest.raises(checkify.JaxRuntimeError, match=rf"zero quaternion for joint "
                                                       rf"'{model.joint_names[i]}'"):
        jaxdyn.checked(jaxdyn.mass_matrix)(model, q)


def test_unnormalised_quaternions_are_normalised(model, state):
    i = model.joint_types.index("ball")
    q = np.array(state["q"], copy=True)
    q[model.q_slice(i)] *= 3.0
    np.testing.assert_allclose(jaxdyn.mass_matrix(model, q),
                               jaxdyn.mass_matrix(model, state["q"]), rtol=1e-12, atol=1e-12)


# ---- model parameters --------------------------------------------------------------------


@pytest.mark.parametrize("field, index, value, message", [
    ("mass", 1, np.nan, r"Model.mass holds a non-finite value at body '{body1}'"),
    ("mass", 1, -2.0, r"Model.mass holds a negative value at body '{body1}'"),
    ("inertia", (2, 0, 1), np.inf, r"Model.inertia holds a non-finite value at body '{body2}'"),
    ("com", (0, 2), np.nan, r"Model.com holds a non-finite value at body '{body0}'"),
    ("armature", 0, -1.0, r"Model.armature holds a negative value at dof 0 \(joint '{joint0}'\)"),
    ("q_lower", 0, np.nan, r"Model.q_lower holds a NaN at body '{body0}'"),
    ("gravity", 2, np.inf, r"Model.gravity holds a non-finite value"),
])
def test_model_replace_rejects_bad_values(model, field, index, value, message):
    x = np.array(getattr(model, field), copy=True)
    x[index] = value
    names = {f"body{i}": n for i, n in enumerate(model.body_names)}
    names["joint0"] = model.joint_names[0]
    with pytest.raises(jaxdyn.ModelError, match=message.format(**names)):
        model.replace(**{field: x})


def test_model_replace_rejects_wrong_shapes(model):
    with pytest.raises(jaxdyn.ModelError, match=rf"Model.mass must have shape "
                                                rf"\({model.nbodies},\)"):
        model.replace(mass=np.ones(model.nbodies + 1))
    with pytest.raises(jaxdyn.ModelError, match=r"Model.inertia must have shape"):
        model.replace(inertia=np.ones((model.nbodies, 3)))
    # A batch of models (leading axis) and infinite limits are fine.
    model.replace(mass=np.ones((5, model.nbodies)), q_upper=np.full(model.nbodies, np.inf))


def test_model_replace_inside_jit_is_not_value_checked(model, state):
    """Tracers have no values: replace checks shapes only (use ``checked`` for values)."""
    f = jax.jit(lambda m: jaxdyn.mass_matrix(model.replace(mass=m), state["q"]))
    assert np.all(np.isnan(f(model.mass.at[0].set(np.nan)))[:1])


def test_unknown_names(model):
    with pytest.raises(KeyError, match=r"no frame named 'nope'; the model has \d+ such names"):
        model.frame_index("nope")
    with pytest.raises(KeyError, match=r"no body named 'nope'; the model has \d+ such names"):
        model.body_index("nope")


@pytest.mark.parametrize("joint, kw", [
    ("revolute", dict(axis=(0, 0, 1), mass=1.0)),  # a point mass on the axis
    ("continuous", dict(axis=(1, 0, 0), mass=2.0, com=(0.3, 0, 0))),  # on the axis, off origin
    ("ball", dict(mass=1.0, com=(0, 0, 0.5))),  # a pendulum bob: nothing about the rod's axis
    ("free", dict(mass=1.0)),
])
def test_no_inertia_about_a_joint_axis_is_rejected(joint, kw):
    """M would be singular (forward dynamics infinite): the builder names the joint."""
    b = jaxdyn.ModelBuilder()
    b.add_body("bob", joint=joint, joint_name="j", **kw)
    with pytest.raises(jaxdyn.ModelError, match="joint 'j' \\(body 'bob'\\): the bodies it "
                                                "moves have no inertia about"):
        b.build(np.float64)
    # The same body off the axis (or with rotational inertia) builds, with M positive definite.
    b = jaxdyn.ModelBuilder()
    b.add_body("bob", joint=joint, joint_name="j", **{**kw, "inertia": np.eye(3) * 1e-3})
    model = b.build(np.float64)
    M = jaxdyn.mass_matrix(model, jaxdyn.neutral_configuration(model))
    assert np.linalg.eigvalsh(np.asarray(M)).min() > 0
