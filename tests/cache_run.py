"""Run by test_compilation_cache.py in a subprocess, with JAX_COMPILATION_CACHE_DIR set as
conftest.py sets it: computes ID, M and FD of the Panda (float64 and float32) and prints a
JSON report: the results' bytes (hex), the executables compiled and those loaded from the
persistent cache, and the warnings raised."""

import json
import os
import sys
import warnings

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)
sys.path.insert(0, os.path.dirname(__file__))

import jaxdyn  # noqa: E402

counts = {"compiles": 0, "cache_hits": 0}


def _duration(event, duration, **_):
    counts["compiles"] += event == "/jax/core/compile/backend_compile_duration"


def _count(event, **_):
    counts["cache_hits"] += event == "/jax/compilation_cache/cache_hits"


jax.monitoring.register_event_duration_secs_listener(_duration)
jax.monitoring.register_event_listener(_count)


def _quantities(model, q, qd, a):
    return (jaxdyn.inverse_dynamics(model, q, qd, a), jaxdyn.mass_matrix(model, q),
            jaxdyn.forward_dynamics(model, q, qd, a))


def main():
    results = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for dtype in (np.float64, np.float32):
            model = jaxdyn.robots.panda(dtype)
            rng = np.random.default_rng(0)
            q, qd, qdd = (np.asarray(rng.normal(size=(8, model.nv)), dtype) for _ in range(3))
            outs = jax.jit(jax.vmap(_quantities, in_axes=(None, 0, 0, 0)))(model, q, qd, qdd)
            for name, out in zip(("ID", "M", "FD"), outs):
                results[f"{name}/{np.dtype(dtype).name}"] = np.asarray(out).tobytes().hex()
    print("REPORT " + json.dumps({"results": results, **counts,
                                  "warnings": [str(w.message) for w in caught]}))


if __name__ == "__main__":
    main()
