"""The examples run end to end in their quick mode (make test), and their numbers are the
reference text's."""

import importlib.util
import io
import os
import re

import numpy as np
import pytest

#: The examples run end to end (minutes): skipped by `make test-fast` (-m "not slow"),
#: run by `make test`.
pytestmark = pytest.mark.slow

EXAMPLES = os.path.join(os.path.dirname(__file__), os.pardir, "examples")


def _load(name):
    spec = importlib.util.spec_from_file_location(name, os.path.join(EXAMPLES, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_seed_2r(tmp_path):
    pytest.importorskip("matplotlib")
    out, paths = _load("seed_2r").main(["--quick", "--out", str(tmp_path)])
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    f = out["fig8_2"]  # L1 = L2 = 1, qd = (1, 1)
    np.testing.assert_allclose(f["a_cent1"], [-1.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(f["a_cent2"], [0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(f["a_cor"], [0.0, -2.0], atol=1e-12)
    right = out["(0, 90 deg)"]
    np.testing.assert_allclose(right["M"], [[3.0, 1.0], [1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(right["mass_semi_axes"], [2 - np.sqrt(2), 2 + np.sqrt(2)],
                               atol=1e-12)
    np.testing.assert_allclose(right["Lambda"], np.diag([1.0, 2.0]), atol=1e-12)  # m2; m1 + m2
    obtuse = out["(0, 150 deg)"]
    np.testing.assert_allclose(obtuse["accel_of_unit_fx"], [0.4, 0.35], atol=0.005)  # fig. 8.4
    np.testing.assert_allclose(obtuse["acceleration_semi_axes"],
                               1.0 / obtuse["mass_semi_axes"], rtol=1e-12)


def test_sysid(tmp_path):
    """Quick mode: least squares reaches the noise level on held-out trajectories; gradient
    descent from +-30 % parameters lowers the held-out error and stays consistent."""
    pytest.importorskip("optax")
    pytest.importorskip("matplotlib")
    r, paths = _load("sysid").main(["--quick", "--out", str(tmp_path)])
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["ls_heldout_rmse"] < 1.2 * r["noise"]  # the noise level
    assert r["ls_heldout_rmse_vs_true"] < 0.5 * r["noise"]
    assert r["gd_heldout_rmse"] < 0.5 * r["initial_heldout_rmse"]
    assert r["loss_last"] < 0.5 * r["loss_first"]
    assert r["gd_consistent"]


def test_trajopt(tmp_path):
    """Quick mode (8 reaching tasks, 20 intervals of 50 ms, multiple shooting with RK4): every
    task solved in continuous time, i.e. its torques replayed through jaxdyn.rollout with RK4
    at dt / 10 end within 1 mm of the goal, within the torque, joint and speed limits."""
    pytest.importorskip("matplotlib")
    r, paths = _load("trajopt").main(["--quick", "--out", str(tmp_path)])
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["solved"] == r["tasks"] == 8
    assert r["cost_final_median"] < 1e-3 * r["cost_initial_median"]
    assert r["goal_error_max_mm"] < 1.0  # the RK4 replay at dt / 10
    assert r["torque_ratio_max"] <= 1.0 and r["speed_ratio_max"] <= 1.0
    assert r["limit_violation_max"] <= 0.0
    assert r["rollout_tracking_max"] < 1e-4  # the defects closed: rollout passes the q_k


def test_legged(tmp_path):
    """Quick mode (2 vertical jumps of Solo12, 4 and 11 cm, 25 ms intervals, the schedule
    stance -> flight -> landing): every jump solved in the replay through jaxdyn.rollout with
    the schedule (an impact at touchdown): apex and final rest reached, the contact forces and
    the touchdown impulses unilateral and inside the friction cone, the torques within
    2.7 N m, the held feet within the stated drift, the feet above the ground in flight."""
    pytest.importorskip("matplotlib")
    legged = _load("legged")
    r, paths = legged.main(["--quick", "--out", str(tmp_path)])
    assert len(paths) == 2
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["solved"] == r["tasks"] == 2
    assert r["cost_final_median"] < 1e-9 * r["cost_initial_median"]
    assert r["apex_error_max_mm"] < 1e3 * legged.APEX_TOL
    assert r["final_height_error_max_mm"] < 1e3 * legged.REST_TOL
    assert r["final_speed_max"] < legged.SPEED_TOL
    # unilateral and friction-cone residuals (N; N s for the impulses): max(0, -f_n) and
    # max(0, |f_t| - mu f_n) over every held foot and step
    assert r["unilateral_residual_max"] <= 1e-9 and r["cone_residual_max"] <= 1e-9
    assert r["impulse_normal_min"] > 0.0 and r["impulse_cone_ratio_max"] <= legged.MU
    assert r["torque_ratio_max"] <= 1.0
    assert r["held_drift_max_mm"] < 1e3 * legged.HELD_TOL
    assert r["clearance_min_mm"] > 0.0
    assert r["rollout_tracking_max"] < 1e-3  # the replay passes the planned states


def test_learn_dynamics(tmp_path):
    """Quick mode: the structured model beats the nominal Panda and the MLP at every data
    size, and stays physically consistent."""
    pytest.importorskip("optax")
    pytest.importorskip("matplotlib")
    r, paths = _load("learn_dynamics").main(["--quick", "--out", str(tmp_path)])
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    for structured, mlp in zip(r["structured"], r["mlp"]):
        assert structured < 0.25 * r["nominal_error"]
        assert structured < 0.1 * mlp
    assert r["consistent"]
    np.testing.assert_allclose(r["viscous"], _load("learn_dynamics").VISCOUS, rtol=0.25)


@pytest.mark.parametrize("name", ["seed_2r", "sysid", "trajopt", "legged", "learn_dynamics",
                                  "apg_quadruped", "contact_trajopt"])
def test_output_folders(name):
    """Quick runs write to out/examples/ (ignored by git), not over the committed figures in
    examples/figures/, which full runs write; --out wins in either mode."""
    parse_args = _load(name).parse_args
    root = os.path.dirname(os.path.abspath(EXAMPLES))
    quick = os.path.abspath(parse_args(["--quick"]).out)
    assert quick == os.path.join(root, "out", "examples")
    with open(os.path.join(root, ".gitignore")) as f:
        assert "/out/" in f.read().split()
    assert os.path.abspath(parse_args([]).out) == os.path.join(root, "examples", "figures")
    assert parse_args(["--quick", "--out", "elsewhere"]).out == "elsewhere"
    assert parse_args(["--out", "elsewhere"]).out == "elsewhere"


def test_progress():
    """The long examples' progress lines: every 10 % and at the end, with an ETA once five
    updates are timed."""
    stream = io.StringIO()
    progress = _load("_progress").Progress(40, "Adam step", seconds=float("inf"), stream=stream)
    for i in range(40):
        progress.update(i + 1, f"loss {i}")
    lines = stream.getvalue().splitlines()
    assert [int(re.search(r"step (\d+)/40", line).group(1)) for line in lines] == [
        4, 8, 12, 16, 20, 24, 28, 32, 36, 40]
    assert lines[0] == "  Adam step 4/40 (10 %), loss 3, elapsed 0 s, ETA ?"  # 4 updates timed
    assert re.fullmatch(r"  Adam step 8/40 \(20 %\), loss 7, elapsed 0 s, ETA \d+ s", lines[1])
    assert lines[-1].endswith("ETA 0 s")
    assert _load("_progress").duration(280) == "4 min 40 s"


def test_quadruped(tmp_path):
    """Quick mode (16 Go1 robots dropped on the ground under MuJoCo's contact dynamics, 0.5 s
    held by the joint PD law, then 0.8 s of the open-loop trot): every robot stands upright at
    the height the statics predict, its feet alone carry its weight, and every robot trots
    forward without falling, each foot lifting and landing."""
    pytest.importorskip("matplotlib")
    quadruped = _load("quadruped")
    args = quadruped.parse_args(["--quick"])
    assert os.path.abspath(args.out) == os.path.abspath(quadruped.QUICK_OUT)
    assert quadruped.parse_args([]).out == quadruped.FIGURES
    r, paths = quadruped.main(["--quick", "--out", str(tmp_path)])
    assert len(paths) == 3
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["robots"] == 16 and r["us_per_world_step"] > 0.0
    # after the stance: every base within 5 mm of the statics' standing height (the PD sag
    # under the weight; dropped from 0.5-4 cm above touching, which is 2 cm higher), its z
    # axis within 5 degrees of vertical; robot 0's joints within 0.03 rad of the statics' pose
    assert np.all(np.abs(r["z_end_stance"] - r["z_stand_predicted"]) < 0.005)
    assert np.all(r["z_touch"] - r["z_end_stance"] > 0.015)  # the legs carry load: they sag
    assert np.all(r["up_end_stance"] > np.cos(np.deg2rad(5.0)))
    assert r["joint_error_end_stance"] < 0.03
    assert r["standing_fraction"] == 1.0
    # robot 0, the stance's last 0.2 s: the four feet touch throughout and their normal
    # forces average m g (the momentum balance of a robot at rest); no other geom touches
    assert r["stance_feet_touching"] == 1.0
    assert abs(r["stance_force_ratio"] - 1.0) < 0.05
    assert r["stance_total_force_ratio"] == pytest.approx(r["stance_force_ratio"], rel=1e-5)
    # the trot: every robot up and forward by more than 5 cm (the gait ramps in over 0.4 s);
    # each foot of robot 0 both in the air and on the ground for part of it
    assert r["walking_fraction"] == 1.0
    assert np.all(r["distance"] > 0.05)
    assert all(0.2 < duty < 0.9 for duty in r["trot_duty"].values()), r["trot_duty"]


def test_apg_quadruped(tmp_path):
    """Quick mode (an MLP policy for Go1 choosing the PD targets, 30 Adam steps on windows of
    8 robots x 50 steps through MuJoCo's contact dynamics): every gradient finite, the
    training loss and the held-out episodes' cost at least halved, and the held-out robots,
    which the untrained policy leaves at the standing height (26.5 cm, commands 20-32 cm),
    held within 1 cm of their commanded heights."""
    pytest.importorskip("matplotlib")
    apg = _load("apg_quadruped")
    r, paths = apg.main(["--quick", "--out", str(tmp_path)])
    assert len(paths) == 2
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["iterations"] == 30 and r["batch"] == 8
    assert r["all_finite"] and r["finite_count"] == r["iterations"]
    assert np.all(np.isfinite(r["grad_norm"])) and np.all(r["grad_norm"] > 0.0)
    assert r["loss_last"] < 0.5 * r["loss_first"]
    assert r["eval_cost_after"] < 0.5 * r["eval_cost_before"]
    assert r["height_error_before"] > 0.02  # the standing pose ignores the command
    assert r["height_error_after"] < 0.01
    assert r["height_error_after"] < 0.3 * r["height_error_before"]


def test_contact_trajopt(tmp_path):
    """Quick mode (the planar hopper, 8 initial torque sequences optimised at once by Adam
    through rollout(world=...)): every gradient finite; the best loss a fifth of its start;
    the hopper starts on the floor carrying its weight, leaves it, and ends on the box's top
    (the torso within 2 cm of the goal, the foot on the top's surface, carrying over half the
    weight; neither the floor nor the box's side touched), a contact its initial guess never
    made; the 1 ms replay of the same
    torques ends up on the box too. (It lands late in the horizon: the test does not ask it to
    be at rest.)"""
    pytest.importorskip("matplotlib")
    trajopt = _load("contact_trajopt")
    r, paths = trajopt.main(["--quick", "--out", str(tmp_path)])
    assert len(paths) == 3
    for path in paths:
        assert os.path.getsize(path) > 1000, path
    assert r["candidates"] == 8 and r["iterations"] == 250
    assert r["all_finite"]
    assert r["loss_last"] < 0.2 * r["loss_first"]
    weight = r["weight"]
    assert abs(r["floor_force_start"] / weight - 1.0) < 0.2  # standing on the floor
    assert r["box_force_initial_max"] == 0.0  # the initial guess never touches the box
    assert r["liftoff"] < trajopt.HORIZON - 0.1  # contact broken ...
    late = int(round(0.1 / trajopt.DT))  # the last 0.1 s: off the floor and the box's side
    assert r["f_floor"][-late:].max() < 0.01 * weight and r["f_side"][-late:].max() == 0.0
    assert len(r["top_phases"]) >= 1  # ... and made, on the box's top
    assert r["top_force_last"] > 0.5 * weight
    x0, x1, height = trajopt.BOX
    assert r["position_error"] < 0.02
    assert r["z_final"] - r["z_start"] > 0.08  # up by the box's height (10 cm)
    assert x0 < r["foot_final"][0] < x1
    assert abs(r["foot_final"][1] - trajopt.RADIUS - height) < 0.005
    assert r["foot_apex"] > height  # the foot rose above the box's top
    assert abs(r["z_final_fine"] - r["z_goal"]) < 0.02  # dt / 5: still up on the box
