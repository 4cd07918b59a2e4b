"""The two ways of writing small products (Model.compute products: "columns", the CPU default, and
"dot", the GPU default and what the rest of the suite traces with) give the same numbers for
every kernel."""

import jax
import numpy as np
import pytest
from conftest import assert_close
from models import get, random_state

import jaxdyn


def _everything(model, q, qd, qdd, tau):
    target = model.frame_names[-1]
    return {
        "inverse_dynamics": jaxdyn.inverse_dynamics(model, q, qd, qdd),
        "mass_matrix": jaxdyn.mass_matrix(model, q),
        "forward_dynamics": jaxdyn.forward_dynamics(model, q, qd, tau),
        "bias_forces": jaxdyn.bias_forces(model, q, qd),
        "coriolis_matrix": jaxdyn.coriolis_matrix(model, q, qd),
        "regressor": jaxdyn.regressor(model, q, qd, qdd),
        "frame_jacobian": jaxdyn.frame_jacobian(model, q, target),
        "frame_acceleration": jaxdyn.frame_acceleration(model, q, qd, qdd, target),
        "forward_kinematics": jaxdyn.forward_kinematics(model, q)[0],
        "inverse_dynamics_derivatives": jaxdyn.inverse_dynamics_derivatives(model, q, qd,
                                                                            qdd)[0],
    }


# The products are dtype-generic code: each robot is checked in one dtype (every joint type
# in float64, the Panda in float32), which halves this file's compile time.
@pytest.mark.parametrize("name, dtype", [("mixed_tree", np.float64), ("panda", np.float32)],
                         ids=["mixed_tree-float64", "panda-float32"])
def test_columns_equal_dots(name, dtype):
    model = jaxdyn.robots.panda(dtype) if name == "panda" else get(name, dtype)
    state = [np.asarray(x, dtype) for x in random_state(model, 2)]
    results = {}
    for products in ("columns", "dot"):  # a static option of the model: two programs
        results[products] = jax.jit(_everything)(model.with_compute(products=products), *state)
    for key, value in results["columns"].items():
        assert_close(value, results["dot"][key], dtype,
                     rtol=1e-12 if dtype == np.float64 else 2e-6, what=key)
