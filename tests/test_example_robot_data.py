"""jaxdyn.robots.example_robot_data_path finds example-robot-data's files, or says why not."""

import os
from importlib import metadata

import pytest

import jaxdyn
from jaxdyn.robots import example_robot_data as erd


def test_finds_an_installed_file_that_loads():
    pytest.importorskip("yourdfpy")
    try:
        metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError:
        pytest.skip("example-robot-data is not installed")
    path = jaxdyn.robots.example_robot_data_path("ur_description/urdf/ur5_robot.urdf")
    assert os.path.isfile(path)
    assert jaxdyn.load_urdf(path).nv == 6
    root = jaxdyn.robots.example_robot_data_path()
    assert os.path.isdir(os.path.join(root, "talos_data"))


def test_unknown_file_lists_the_robot_folders(tmp_path, monkeypatch):
    (tmp_path / "ur_description").mkdir()
    monkeypatch.setenv("JAXDYN_ROBOTS_DIR", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="no 'ur/ur5.urdf'.*folders: ur_description"):
        jaxdyn.robots.example_robot_data_path("ur/ur5.urdf")
    assert jaxdyn.robots.example_robot_data_path("ur_description") == str(
        tmp_path / "ur_description")


def test_not_installed_says_how_to_install(monkeypatch):
    monkeypatch.delenv("JAXDYN_ROBOTS_DIR", raising=False)

    def missing(name):
        raise metadata.PackageNotFoundError(name)

    monkeypatch.setattr(metadata, "distribution", missing)
    with pytest.raises(FileNotFoundError, match="pip install example-robot-data"):
        erd.example_robot_data_path("ur_description/urdf/ur5_robot.urdf")
