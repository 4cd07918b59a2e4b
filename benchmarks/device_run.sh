#!/bin/bash
# The GPU benchmark on the device machine (see benchmarks/NOTES.md). Prepare here first:
#   .venv/bin/python -m benchmarks.peers --prepare   # benchmarks/device_robots/: the four URDFs
#                                                    # and jaxsim's SDFs (*.jaxsim.json)
#   .whl/: the wheels (mujoco, mujoco-core, mujoco-mjx, frax, jaxsim and their non-jax
#   dependencies, Python 3.12 manylinux; .whl/fallback/: absl-py, etils, installed only where
#   missing); wheels/ is installed too where present.
# FUSED="--robots ..." runs benchmarks.fused first; with no arguments benchmarks.run is skipped.
# then run it with carry [".whl", "benchmarks/device_robots"]; results go to $OUT.
# Without Pinocchio there, frax and jaxsim are checked against jaxdyn's float64 kernels.
set -u
export NCCL_NVLS_ENABLE=0
for d in .whl wheels; do
  if compgen -G "$d/*.whl" >/dev/null; then
    python -m pip install -q --no-index --no-deps "$d"/*.whl 2>&1 | grep -v "root user"
  fi
done
for m in absl:absl_py etils:etils; do
  if ! python -c "import ${m%%:*}" 2>/dev/null; then
    python -m pip install -q --no-index --no-deps .whl/fallback/"${m#*:}"-*.whl 2>&1 | grep -v "root user"
  fi
done
[ -d benchmarks/device_robots ] || echo "no benchmarks/device_robots (run benchmarks.peers --prepare and carry it)"
export PYTHONPATH=$PWD JAXDYN_ROBOTS_DIR=$PWD/benchmarks/device_robots
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
python - <<'PY'
import importlib, importlib.metadata
for name in ("mujoco", "frax", "jaxsim"):
    try:
        importlib.import_module(name)
        print(name, importlib.metadata.version(name))
    except Exception as e:  # the benchmark then records the peer's rows as failed
        print(name, "not importable:", type(e).__name__, e)
PY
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
  python -m benchmarks.traversal $TRAVERSAL --out "$OUT/traversal_gpu.json" 2>&1 | grep --line-buffered -v "warp"
fi
if [ "${PRODUCTS:-}" != "" ]; then
  python -m benchmarks.products $PRODUCTS --out "$OUT/products_gpu.json" 2>&1 | grep --line-buffered -v "warp"
fi
if [ "${FUSED:-}" != "" ]; then
  python -m benchmarks.fused $FUSED --out "$OUT/fused_gpu.json" 2>&1 | grep --line-buffered -v "warp"
fi
[ $# -eq 0 ] && exit 0
python -m benchmarks.run "$@" --partial "$OUT/gpu_partial.json" --out "$OUT/gpu.json" 2>&1 | grep --line-buffered -v "warp"
