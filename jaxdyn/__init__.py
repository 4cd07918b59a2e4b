"""jaxdyn: differentiable, batched rigid-body dynamics for robots, in pure JAX.

Every kernel takes a ``Model`` and the arrays of ONE configuration, is ``jit``-, ``vmap``- and
``grad``-able, and never mutates anything. Conventions are stated in ``jaxdyn.spatial``.
"""

from . import robots, spatial
from .batching import chunked, map_batched
from .builder import ModelBuilder, ModelError
from .checks import checked
from .derivatives import forward_dynamics_derivatives
from .derivatives import inverse_dynamics_derivatives
from .dynamics import aba
from .dynamics import bias_forces
from .dynamics import coriolis_forces
from .dynamics import crba
from .dynamics import forward_dynamics
from .dynamics import forward_dynamics_cholesky
from .dynamics import gravity_forces
from .dynamics import inverse_dynamics
from .dynamics import joint_damping_forces
from .dynamics import mass_matrix
from .dynamics import rnea
from .joints import integrate_configuration
from .joints import neutral_configuration
from .joints import random_configuration
from .kinematics import body_velocities
from .kinematics import forward_kinematics
from .kinematics import frame_poses
from .io.mujoco import from_mujoco
from .io.mujoco import load_mjcf
from .io.mujoco import to_mjcf
from .io.urdf import load_urdf
from .io.urdf import load_urdf_string
from .model import Model

__version__ = "0.1.0"

__all__ = [
    "Model",
    "ModelBuilder",
    "ModelError",
    "aba",
    "bias_forces",
    "body_velocities",
    "checked",
    "chunked",
    "coriolis_forces",
    "crba",
    "forward_dynamics",
    "forward_dynamics_cholesky",
    "forward_dynamics_derivatives",
    "forward_kinematics",
    "from_mujoco",
    "frame_poses",
    "gravity_forces",
    "integrate_configuration",
    "inverse_dynamics",
    "inverse_dynamics_derivatives",
    "joint_damping_forces",
    "load_mjcf",
    "load_urdf",
    "load_urdf_string",
    "map_batched",
    "mass_matrix",
    "neutral_configuration",
    "random_configuration",
    "rnea",
    "robots",
    "spatial",
    "to_mjcf",
]
