"""The test suite's own layout: the registries say what is true of what they list (the robots of
``models.py``, the kernels of ``kernel_registry.py``), every public kernel of one state is
registered, and no test file imports another test file or ``conftest.py`` (what test files
share lives in ``helpers.py``, ``models.py``, ``kernel_registry.py`` and ``reference.py``)."""

from __future__ import annotations

import ast
import glob
import inspect
import os

import kernel_registry
import numpy as np
import pytest
from models import DTYPES, get, mujoco_model, pinocchio_model, robot, robots

import jaxdyn
from jaxdyn import kernels

HERE = os.path.dirname(os.path.abspath(__file__))

# --------------------------------------------------------------------------------------------
# No test file imports another one


def _test_modules() -> set[str]:
    return {os.path.basename(p)[:-3] for p in glob.glob(os.path.join(HERE, "test_*.py"))}


def imported_test_modules(source: str, test_modules: set[str]) -> list[str]:
    """The imports of test modules (``test_*`` or ``conftest``) in ``source``: ``import``,
    ``from ... import`` and ``importlib.import_module`` / ``__import__`` of a literal name."""
    def is_test(name):
        top = name.split(".")[0]
        return top == "conftest" or top in test_modules or (top == "tests" and "." in name)

    found = []
    for node in ast.walk(ast.parse(source)):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module]
        elif isinstance(node, ast.ImportFrom):  # relative: from . import test_x
            names = [a.name for a in node.names]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and (getattr(node.func, "attr", None) == "import_module"
                   or getattr(node.func, "id", None) in ("__import__", "import_module"))):
            names = [node.args[0].value]
        found += [f"line {node.lineno}: {n}" for n in names if is_test(n)]
    return found


@pytest.mark.parametrize("path", sorted(glob.glob(os.path.join(HERE, "test_*.py"))),
                         ids=os.path.basename)
def test_no_test_file_imports_another_or_conftest(path):
    with open(path) as f:
        found = imported_test_modules(f.read(), _test_modules())
    assert not found, (f"{os.path.basename(path)} imports test modules: {found} (move what "
                       "they share to helpers.py, models.py, kernel_registry.py or reference.py)")


def test_the_import_check_can_fail():
    mods = {"test_mujoco", "test_integrators"}
    bad = ("import test_mujoco as tm\nfrom conftest import assert_close\n"
           "def f():\n    from test_integrators import _robot\n"
           "    importlib.import_module('test_mujoco')\n")
    assert len(imported_test_modules(bad, mods)) == 4
    assert imported_test_modules("import models\nfrom helpers import assert_close\n", mods) == []


# --------------------------------------------------------------------------------------------
# The robot registry


@pytest.mark.parametrize("name", robots())
def test_robot_is_what_the_registry_says(name):
    """Joint types, floating base, the kernel path, nq == nv, the frame; the references it is
    compared with accept it (same joints and dofs)."""
    r, model = robot(name), get(name)
    assert set(model.joint_types) - {"fixed"} == r.joint_types, name
    caps = r.capabilities
    assert model.has_floating_base == ("floating" in caps)
    assert kernels.supports(model) == ("chain_kernels" in caps)
    assert (model.nq == model.nv) == ("no_quaternions" in caps)
    assert r.frame is None or r.frame in model.frame_names
    assert set(r.mjx) <= set(DTYPES)
    assert get(name, np.float32).dtype == np.float32
    if r.pinocchio:
        pytest.importorskip("pinocchio")
        from reference import PinocchioMap

        PinocchioMap(model, pinocchio_model(name))  # same nv and joint names
    if r.mujoco or r.mjx:
        pytest.importorskip("mujoco")
        from reference import MujocoMap

        MujocoMap(model, mujoco_model(name))  # same nq, nv and joint names


def test_robot_queries():
    assert [p.values[0] for p in robots("small", "no_quaternions")] == ["planar_2r",
                                                                        "double_pendulum"]
    assert [p.id for p in robots("mjx", dtypes="mjx")][-1] == "solo12-float64"
    with pytest.raises(KeyError, match="unknown robot capabilities"):
        robots("pinochio")
    with pytest.raises(KeyError, match="no test robot 'nope'"):
        get("nope")


# --------------------------------------------------------------------------------------------
# The kernel registry

#: Public functions of (model, q...) that are not kernels of one state.
NOT_ONE_STATE = {
    "euler_torques": "a trajectory of configurations",
    "rollout": "an initial state and torques over time",
    "trajectory_inverse_dynamics": "a batch of states",
    "local_chart": "the chart q(delta) of the tests and the Lagrangian (no argument checks)",
}


def _state_functions():
    """Public functions whose first parameters are a model and a state vector."""
    out = {}
    for name in jaxdyn.__all__:
        fn = getattr(jaxdyn, name)
        if callable(fn) and not isinstance(fn, type):
            params = list(inspect.signature(fn).parameters)
            if params[:1] == ["model"] and params[1:2] and params[1] in kernel_registry.STATE:
                out[name] = fn
    return out


def test_every_public_kernel_is_registered():
    registered = {k.fn for k in kernel_registry.KERNELS.values()}
    missing = [name for name, fn in _state_functions().items()
               if fn not in registered and name not in NOT_ONE_STATE]  # aliases: the same fn
    assert not missing, f"public kernels missing from tests/kernel_registry.py: {missing}"


@pytest.mark.parametrize("kernel", kernel_registry.kernels())
def test_kernel_arguments_are_its_parameters(kernel):
    """The registry's argument kinds are the kernel's parameters, in order (a frame is its
    ``target``), and ``f_ext`` is one of them exactly where the registry says so."""
    k = kernel_registry.KERNELS[kernel]
    params = list(inspect.signature(k.fn).parameters)
    expected = ["model"] + [{"frame": "target"}.get(a, a) for a in k.args]
    assert params[:len(expected)] == expected, (params, expected)
    assert ("f_ext" in params) == k.f_ext
