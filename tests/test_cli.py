"""``python -m jaxdyn demo`` and ``python -m jaxdyn info PATH``."""

import os
import re
import subprocess
import sys

import pytest

from jaxdyn.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY_URDF = """<?xml version="1.0"?>
<robot name="tiny">
  <link name="base">
    <inertial><mass value="2.0"/><inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/>
    </inertial>
  </link>
  <link name="arm">
    <inertial><origin xyz="0 0 0.25"/><mass value="1.5"/>
      <inertia ixx="0.01" iyy="0.01" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <link name="slider">
    <inertial><mass value="0.5"/>
      <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="arm"/><axis xyz="0 1 0"/>
    <limit lower="-1.5" upper="1.5" effort="10" velocity="1"/>
  </joint>
  <joint name="extend" type="prismatic">
    <parent link="arm"/><child link="slider"/><origin xyz="0 0 0.5"/><axis xyz="0 0 1"/>
    <limit lower="0" upper="0.2" effort="10" velocity="1"/>
  </joint>
</robot>
"""

TINY_MJCF = """<mujoco model="tiny">
  <compiler angle="radian"/>
  <worldbody>
    <body name="pole" pos="0 0 1">
      <joint name="hinge" type="hinge" axis="0 1 0" range="-1 1" limited="true"/>
      <inertial pos="0 0 -0.5" mass="3" diaginertia="0.1 0.1 0.01"/>
      <body name="tip" pos="0 0 -1">
        <joint name="wrist" type="hinge" axis="1 0 0"/>
        <inertial pos="0 0 0" mass="0.25" diaginertia="0.001 0.001 0.001"/>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _run_info(capsys, *argv):
    rc = main(["info", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


# --------------------------------------------------------------------------------------------
# demo


def test_demo_small_batch_prints_the_table():
    """The real entry point in a fresh process: JAX's default float32, no x64, and XLA's
    default optimisation (the other tests compile at level 0)."""
    env = dict(os.environ)
    env.pop("JAX_ENABLE_X64", None)
    env.pop("XLA_FLAGS", None)
    proc = subprocess.run(
        [sys.executable, "-m", "jaxdyn", "demo", "--batch", "256", "--chunk", "100",
         "--no-mjx", "--seed", "3"],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "float32" in out
    assert "compile s" in out and "per state µs" in out and "max rel. error vs MJX" in out
    rows = {}
    for line in out.splitlines():
        cells = [c.strip() for c in line.split("|")]
        if cells[0] in ("inverse_dynamics", "mass_matrix", "forward_dynamics"):
            rows[cells[0]] = cells
    assert set(rows) == {"inverse_dynamics", "mass_matrix", "forward_dynamics"}
    for name, cells in rows.items():
        assert cells[1] == "256", name
        compile_s, run_s, per_state = (float(c) for c in cells[2:5])
        assert compile_s > 0 and run_s > 0 and per_state > 0, name
        assert cells[5] == "skipped", name  # --no-mjx
        if cells[6] != "skipped":  # MuJoCo C in float64, when mujoco and to_mjcf exist
            assert float(cells[6]) < 1e-4, f"{name}: float32 error vs MuJoCo C {cells[6]}"
    # 256 states in chunks of 100: 3 calls of one compiled shape, the last one padded.
    assert "then run on 3 chunk(s)" in out
    m = re.search(r"M \(FD - qdd\) = tau - ID holds to a relative ([0-9.]+e[+-]?[0-9]+)", out)
    assert m and float(m.group(1)) < 1e-3


def test_demo_rejects_bad_batch(capsys):
    assert main(["demo", "--batch", "0"]) == 2
    assert "--batch" in capsys.readouterr().err


def test_no_command_prints_usage(capsys):
    assert main([]) == 2
    assert "demo" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# info: errors that need no loader


def test_info_missing_file(capsys, tmp_path):
    path = str(tmp_path / "nowhere.urdf")
    rc, out, err = _run_info(capsys, path)
    assert rc == 2
    assert path in err and "no such file" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("name", ["broken.urdf", "broken.xml"])
def test_info_malformed_xml(capsys, tmp_path, name):
    path = _write(tmp_path, name, "<robot name='x'><link name='a'></robot>")
    rc, out, err = _run_info(capsys, path)
    assert rc == 2
    assert path in err and "malformed XML" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_info_unknown_extension(capsys, tmp_path):
    path = _write(tmp_path, "robot.sdf", "<sdf/>")
    rc, out, err = _run_info(capsys, path)
    assert rc == 2 and path in err and ".sdf" in err


def test_info_floating_base_is_for_urdf_only(capsys, tmp_path):
    path = _write(tmp_path, "tiny.xml", TINY_MJCF)
    rc, out, err = _run_info(capsys, path, "--floating-base")
    assert rc == 2 and "--floating-base" in err


# --------------------------------------------------------------------------------------------
# info: with the loaders


def test_info_urdf(capsys, tmp_path):
    pytest.importorskip("jaxdyn.io.urdf")
    path = _write(tmp_path, "tiny.urdf", TINY_URDF)
    rc, out, err = _run_info(capsys, path)
    assert rc == 0, err
    assert "nq = 2, nv = 2" in out
    assert "fixed base" in out
    assert re.search(r"shoulder\s+\|\s+revolute\s+\|\s+\(world\)\s+\|\s+arm\s+\|\s+"
                     r"\[-1.5, 1.5\] rad", out), out
    assert re.search(r"extend\s+\|\s+prismatic\s+\|\s+arm\s+\|\s+slider\s+\|\s+\[0, 0.2\] m",
                     out), out
    # The base is welded to the world: the moving bodies weigh 1.5 + 0.5 kg.
    assert "total mass: 2 kg" in out


def test_info_urdf_floating_base(capsys, tmp_path):
    pytest.importorskip("jaxdyn.io.urdf")
    path = _write(tmp_path, "tiny.urdf", TINY_URDF)
    rc, out, err = _run_info(capsys, path, "--floating-base")
    assert rc == 0, err
    assert "nq = 9, nv = 8" in out
    assert "floating base" in out
    assert re.search(r"root_joint\s+\|\s+free\s+\|\s+\(world\)\s+\|\s+base\s+\|", out), out
    assert "total mass: 4 kg" in out


def test_info_urdf_mimic_joints(capsys, tmp_path):
    pytest.importorskip("jaxdyn.io.urdf")
    mimic = TINY_URDF.replace('<limit lower="0" upper="0.2"',
                              '<mimic joint="shoulder"/><limit lower="0" upper="0.2"')
    path = _write(tmp_path, "mimic.urdf", mimic)
    rc, out, err = _run_info(capsys, path)
    assert rc == 2 and path in err and "--ignore-mimic" in err
    rc, out, err = _run_info(capsys, path, "--ignore-mimic")
    assert rc == 0, err
    assert "nq = 2, nv = 2" in out


def test_info_urdf_invalid_inertia(capsys, tmp_path):
    """The error names the flag that keeps such a link, and the flag works."""
    pytest.importorskip("jaxdyn.io.urdf")
    bad = TINY_URDF.replace('ixx="0.01" iyy="0.01"', 'ixx="-0.01" iyy="0.01"')
    path = _write(tmp_path, "bad_inertia.urdf", bad)
    rc, out, err = _run_info(capsys, path)
    assert rc == 2 and "--invalid-inertia warn" in err and "invalid_inertia=" not in err, err
    with pytest.warns(UserWarning, match="arm"):
        rc, out, err = _run_info(capsys, path, "--invalid-inertia", "warn")
    assert rc == 0 and "nq = 2, nv = 2" in out, err
    rc, out, err = _run_info(capsys, _write(tmp_path, "tiny.xml", TINY_MJCF),
                             "--invalid-inertia", "warn")
    assert rc == 2 and "--invalid-inertia is for URDF files" in err


def test_info_into_a_closed_pipe(tmp_path):
    """`python -m jaxdyn info robot.urdf | head` : no BrokenPipeError traceback."""
    path = _write(tmp_path, "tiny.urdf", TINY_URDF)
    cmd = f"{sys.executable} -m jaxdyn info {path} | true"
    proc = subprocess.run(["bash", "-c", f"set -o pipefail; {cmd}"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


def test_info_urdf_that_is_not_a_robot(capsys, tmp_path):
    pytest.importorskip("jaxdyn.io.urdf")
    bad = TINY_URDF.replace('<child link="slider"/>', '<child link="ghost"/>')
    path = _write(tmp_path, "ghost.urdf", bad)
    rc, out, err = _run_info(capsys, path)
    assert rc == 2
    assert path in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_info_mjcf(capsys, tmp_path):
    pytest.importorskip("mujoco")
    pytest.importorskip("jaxdyn.io.mujoco")
    path = _write(tmp_path, "tiny.xml", TINY_MJCF)
    rc, out, err = _run_info(capsys, path)
    assert rc == 0, err
    assert "MJCF" in out and "nq = 2, nv = 2" in out
    assert re.search(r"hinge\s+\|\s+revolute\s+\|\s+\(world\)\s+\|\s+pole\s+\|\s+\[-1, 1\] rad",
                     out), out
    assert re.search(r"wrist\s+\|\s+revolute\s+\|\s+pole\s+\|\s+tip\s+\|\s+none", out), out
    assert "total mass: 3.25 kg" in out


def test_info_mjcf_that_mujoco_rejects(capsys, tmp_path):
    pytest.importorskip("mujoco")
    pytest.importorskip("jaxdyn.io.mujoco")
    path = _write(tmp_path, "bad.xml", TINY_MJCF.replace('type="hinge"', 'type="hinge2"', 1))
    rc, out, err = _run_info(capsys, path)
    assert rc == 2
    assert path in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_python_m_jaxdyn_info(tmp_path):
    """The module entry point returns the exit status to the shell."""
    path = _write(tmp_path, "broken.urdf", "<robot")
    proc = subprocess.run([sys.executable, "-m", "jaxdyn", "info", path], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert path in proc.stderr and "Traceback" not in proc.stderr


def test_demo_without_mujoco(capsys, monkeypatch):
    """Without MuJoCo the demo still runs and says why the comparison is skipped."""
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` raises ImportError
    assert main(["demo", "--batch", "32"]) == 0
    out = capsys.readouterr().out
    assert "MuJoCo is not installed" in out
    rows = [line for line in out.splitlines() if line.startswith("forward_dynamics ")]
    assert len(rows) == 1
    assert [c.strip() for c in rows[0].split("|")][5:] == ["skipped", "skipped"]
