"""The benchmark scripts' shared parts (benchmarks/common.py): the machine record every results
file carries, and the imports (run.py and peers.py share common.py, not each other)."""

import ast
import os
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from benchmarks import common, run  # noqa: E402


def _imports(name: str) -> set[str]:
    """The benchmarks modules that benchmarks/<name>.py imports (relative or absolute)."""
    tree = ast.parse(open(os.path.join(ROOT, "benchmarks", f"{name}.py"), encoding="utf-8").read())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level or module.startswith("benchmarks"):
                base = module.removeprefix("benchmarks").lstrip(".")
                out |= {base} if base else {a.name for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name.removeprefix("benchmarks.") for a in node.names
                    if a.name.startswith("benchmarks.")}
    return out


def test_no_import_circle():
    assert "run" in _imports("fused") and "common" in _imports("run")
    assert _imports("peers") <= {"common"}, _imports("peers")
    assert _imports("common") == set(), _imports("common")


def test_machine_record():
    """CPU model, cores, SIMD flags, JAX's devices, versions and XLA_FLAGS, in the JSON and
    in the table's first line."""
    m = common.machine()
    for key in ("cpu", "cores", "usable_cores", "simd", "python", "jax_backend", "jax_devices",
                "versions", "XLA_FLAGS"):
        assert key in m, key
    assert m["cores"] >= m["usable_cores"] >= 1 and isinstance(m["simd"], list)
    assert m["versions"]["jax"] and m["versions"]["numpy"]
    assert set(m["versions"]) == set(common.LIBRARIES)
    line = common.machine_line(m)
    assert m["cpu"] in line and f"jax {m['versions']['jax']}" in line and "XLA_FLAGS=" in line
    row = dict(library="jaxdyn", robot="panda", kernel="inverse_dynamics", dtype="float32",
               batch=4, run_batch=4, compile_s=1.0, run_s=1e-6, device="cpu", per_state_us=0.25)
    assert run.markdown([row], machine_record=m).startswith(f"Machine: {line}.")
    assert run.markdown([row]).startswith("Device: cpu.")


@pytest.mark.slow  # the world's physics is tests/test_world.py's; this is the script
def test_world_benchmark_quick(tmp_path):
    """``benchmarks.world --quick`` on the quadruped (jaxdyn and MuJoCo C, on 1 and on every
    thread): every row, finite numbers, jaxdyn's float64 rollout within 1e-5 of MuJoCo's."""
    import json
    import math
    import subprocess

    out = tmp_path / "world.json"
    proc = subprocess.run([sys.executable, "-m", "benchmarks.world", "--quick", "--scenes",
                           "quadruped", "--peers", "jaxdyn,mujoco,mujoco_1thread", "--out",
                           str(out)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    result = json.loads(out.read_text())
    assert result["machine"]["cpu"] and result["machine"]["versions"]["mujoco"]
    rows = {r["peer"]: r for r in result["rows"]}
    assert set(rows) == {"jaxdyn", "mujoco", "mujoco_1thread"}, rows
    for r in rows.values():
        assert "error" not in r, r
        for key in ("run_s", "us_per_world_step", "world_steps_per_s"):
            assert math.isfinite(r[key]) and r[key] > 0, (r["peer"], key, r[key])
        assert (r["scene"], r["run_batch"], r["steps"]) == ("quadruped", 64, 10)
    assert math.isfinite(rows["jaxdyn"]["compile_s"]) and rows["jaxdyn"]["max_contacts"] == 8
    (scene,) = result["scenes"]
    assert scene["check"]["max_err"] < 1e-5, scene["check"]
    assert math.isfinite(scene["step_compile_s"]) and scene["step_compile_s"] > 0
    assert set(result["ratios"]["quadruped"]) == {"jaxdyn_over_mujoco",
                                                  "jaxdyn_over_mujoco_1thread"}
