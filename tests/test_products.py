"""The two ways of writing small products (Model.compute products: "columns", the CPU default, and
"dot", the GPU default and what the rest of the suite traces with) give the same numbers for
every kernel."""

import jax
import numpy as np
import pytest
from helpers import assert_close
from kernel_registry import call
from kernel_registry import names as kernel_names
from models import cases, get, random_state


def _everything(model, q, qd, qdd, tau):
    """Every output of the registry's ``products`` kernels."""
    state = {"q": q, "qd": qd, "qdd": qdd, "tau": tau}
    return {k: call(k, model, state) for k in kernel_names("products")}


# The products are dtype-generic code: each robot is checked in one dtype (every joint type
# in float64, the Panda in float32), which halves this file's compile time.
@pytest.mark.parametrize("name, dtype", cases(("mixed_tree", np.float64), ("panda", np.float32)))
def test_columns_equal_dots(name, dtype):
    model = get(name, dtype)
    state = [np.asarray(x, dtype) for x in random_state(model, 2)]
    results = {}
    for products in ("columns", "dot"):  # a static option of the model: two programs
        results[products] = jax.jit(_everything)(model.with_compute(products=products), *state)
    for key, value in results["columns"].items():
        for k, (a, b) in enumerate(zip(jax.tree_util.tree_leaves(value),
                                       jax.tree_util.tree_leaves(results["dot"][key]))):
            assert_close(a, b, dtype, rtol=1e-12 if dtype == np.float64 else 2e-6,
                         what=f"{key} output {k}")
