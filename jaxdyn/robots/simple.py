"""Small analytic robots: the planar 2R arm of Lynch & Park, *Modern Robotics* (2017), chapter
8, and a double pendulum."""

from __future__ import annotations

import numpy as np

from ..builder import ModelBuilder
from ..model import Model


def planar_2r(m1: float = 1.0, m2: float = 1.0, L1: float = 1.0, L2: float = 1.0,
              g: float = 9.81, dtype=None) -> Model:
    """The planar 2R open chain of Modern Robotics section 8.1.1 (the book's figure 8.1).

    Both joints rotate about z; the arm moves in the x-y plane with gravity along -y. Link
    ``k`` is a point mass ``m_k`` at its far end, ``L_k`` from its joint. At q = 0 the arm lies
    along +x.
    """
    b = ModelBuilder(gravity=(0.0, -g, 0.0), source="planar_2r")
    b.add_body("link1", joint="revolute", joint_name="joint1", axis=(0, 0, 1),
               mass=m1, com=(L1, 0, 0))
    b.add_body("link2", parent="link1", joint="revolute", joint_name="joint2", axis=(0, 0, 1),
               xyz=(L1, 0, 0), mass=m2, com=(L2, 0, 0))
    b.add_frame("end_effector", "link2", xyz=(L2, 0, 0))
    return b.build(dtype)


def double_pendulum(m1: float = 1.0, m2: float = 1.0, L1: float = 1.0, L2: float = 1.0,
                    g: float = 9.81, dtype=None) -> Model:
    """Two uniform rods (length ``L_k``, mass ``m_k``) hinged about y, hanging along -z at
    q = 0, gravity along -z."""
    def rod(m, L):
        return m * L**2 / 12.0 * np.diag([1.0, 1.0, 0.0]) + 1e-6 * m * np.eye(3)

    b = ModelBuilder(gravity=(0.0, 0.0, -g), source="double_pendulum")
    b.add_body("upper", joint="revolute", joint_name="shoulder", axis=(0, 1, 0),
               mass=m1, com=(0, 0, -L1 / 2), inertia=rod(m1, L1))
    b.add_body("lower", parent="upper", joint="revolute", joint_name="elbow", axis=(0, 1, 0),
               xyz=(0, 0, -L1), mass=m2, com=(0, 0, -L2 / 2), inertia=rod(m2, L2))
    b.add_frame("tip", "lower", xyz=(0, 0, -L2))
    return b.build(dtype)
