#!/bin/bash
# The GPU benchmark on the device machine (see benchmarks/NOTES.md): carry wheels/ and
# benchmarks/device_robots/ (the four URDFs), results go to $OUT.
set -u
export NCCL_NVLS_ENABLE=0
python -m pip install -q --no-index --no-deps wheels/*.whl 2>&1 | grep -v "root user"
export PYTHONPATH=$PWD JAXDYN_ROBOTS_DIR=$PWD/benchmarks/device_robots
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python - <<'PY'
import time, jax, jax.numpy as jnp
x = jnp.ones((1 << 30,), jnp.float32)  # 4 GiB
f = jax.jit(lambda a: a + 1.0)
f(x).block_until_ready()
ts = []
for _ in range(10):
    t = time.perf_counter(); f(x).block_until_ready(); ts.append(time.perf_counter() - t)
ts.sort()
print(f"copy bandwidth (read + write of 4 GiB, x + 1): {2 * 4 * 2**30 / ts[5] / 1e12:.2f} TB/s")
PY
if [ "${TRAVERSAL:-}" != "" ]; then
  python -m benchmarks.traversal $TRAVERSAL --out "$OUT/traversal_gpu.json" 2>&1 | grep -v "warp"
fi
if [ "${PRODUCTS:-}" != "" ]; then
  python -m benchmarks.products $PRODUCTS --out "$OUT/products_gpu.json" 2>&1 | grep -v "warp"
fi
python -m benchmarks.run "$@" --partial "$OUT/gpu_partial.json" --out "$OUT/gpu.json" 2>&1 | grep -v "warp"
