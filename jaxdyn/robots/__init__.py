"""Embedded robot models: no files, no downloads.

* ``planar_2r(m1, m2, L1, L2)``: the planar 2R arm with point masses of Lynch & Park, *Modern
  Robotics* (Cambridge University Press, 2017), section 8.1.1.
* ``double_pendulum()``: two uniform rods swinging in the x-z plane.
* ``panda()``: a mesh-free Franka Emika Panda from its published parameters.
* ``random_tree(seed, nbodies)``: seeded random branching trees with mixed joint types.

``example_robot_data_path(relative)`` finds the files of the ``example-robot-data`` package
(Pinocchio's robot collection, ``pip install example-robot-data``) for ``jaxdyn.load_urdf``.
"""

from .example_robot_data import example_robot_data_path
from .panda import panda
from .random_tree import random_tree
from .simple import double_pendulum, planar_2r

__all__ = ["planar_2r", "double_pendulum", "panda", "random_tree", "example_robot_data_path"]
