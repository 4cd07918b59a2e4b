"""Test set-up: float64 is enabled so that both dtype suites run in one process; models are
built with an explicit dtype and every kernel then computes in that dtype."""

import os

# Tests are compile-bound: XLA's backend optimisation level 0 halves compile time and does
# not change what is computed. (test_cli runs the demo without it, at XLA's defaults.)
FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE_FLAGS).strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

#: Relative tolerances per dtype for comparisons with references.
RTOL = {np.float64: 1e-10, np.float32: 1e-4}


@pytest.fixture(params=[np.float32, np.float64], ids=["float32", "float64"])
def dtype(request):
    return request.param


def assert_close(actual, expected, dtype, rtol=None, what=""):
    """Relative agreement measured against the reference's scale (max-abs norm)."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    rtol = RTOL[np.dtype(dtype).type] if rtol is None else rtol
    scale = max(1.0, float(np.max(np.abs(expected)))) if expected.size else 1.0
    err = float(np.max(np.abs(actual - expected))) / scale if expected.size else 0.0
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"
    return err
