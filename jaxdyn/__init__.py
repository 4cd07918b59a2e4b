"""jaxdyn: differentiable, batched rigid-body dynamics for robots, in pure JAX.

Every kernel takes a ``Model`` and the arrays of ONE configuration, is ``jit``-, ``vmap``- and
``grad``-able, and never mutates anything. Conventions are stated in ``jaxdyn.spatial``.
"""

from . import centroidal, collision, contacts, cores, coupling, parallel, robots, spatial
from .batching import chunked, map_batched
from .builder import ModelBuilder, ModelError
from .model import UnknownNameError
from .centroidal import (
    center_of_mass,
    center_of_mass_velocity,
    centroidal_inertia,
    centroidal_momentum,
    centroidal_momentum_matrix,
    centroidal_momentum_rate_bias,
    com_jacobian,
    total_mass,
)
from .checks import checked
from .cores import use_cpu_cores
from .coriolis import coriolis_matrix
from .coriolis import mass_matrix_time_derivative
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
from .inertial import from_log_cholesky
from .inertial import inertial_parameters
from .inertial import is_physically_consistent
from .inertial import pseudo_inertia
from .inertial import to_log_cholesky
from .inertial import with_inertial_parameters
from .jacobians import frame_acceleration
from .jacobians import frame_jacobian
from .jacobians import frame_velocity
from .jacobians import frame_velocity_derivatives
from .jacobians import frame_acceleration_derivatives
from .jacobians import jacobian_dot_times_qd
from .jacobians import point_jacobian
from .integrators import euler_torques
from .integrators import rollout
from .integrators import step
from .integrators import trajectory_inverse_dynamics
from .joints import difference_configuration
from .joints import integrate_configuration
from .lagrange import christoffel_symbols
from .lagrange import euler_lagrange_torques
from .lagrange import kinetic_energy
from .lagrange import lagrangian
from .lagrange import local_chart
from .lagrange import potential_energy
from .operational import acceleration_ellipsoid
from .regression import base_parameters
from .regression import parameter_vector
from .regression import regressor
from .operational import end_effector_mass_matrix
from .operational import mass_ellipsoid
from .joints import neutral_configuration
from .joints import random_configuration
from .kinematics import body_velocities
from .kinematics import forward_kinematics
from .kinematics import frame_poses
from .forward import WorldForward
from .forward import world_forward
from .io.mujoco import from_mujoco
from .io.mujoco import load_mjcf
from .io.mujoco import to_mjcf
from .io.urdf import load_urdf
from .io.urdf import load_urdf_string
from .io.scene import load_scene
from .model import Model
from .world import Options
from .world import World

__version__ = "0.1.0"

__all__ = [
    "center_of_mass",
    "center_of_mass_velocity",
    "centroidal",
    "collision",
    "contacts",
    "cores",
    "centroidal_inertia",
    "centroidal_momentum",
    "centroidal_momentum_matrix",
    "centroidal_momentum_rate_bias",
    "com_jacobian",
    "total_mass",
    "Model",
    "ModelBuilder",
    "Options",
    "World",
    "WorldForward",
    "ModelError",
    "UnknownNameError",
    "aba",
    "acceleration_ellipsoid",
    "base_parameters",
    "bias_forces",
    "body_velocities",
    "checked",
    "christoffel_symbols",
    "chunked",
    "coriolis_forces",
    "coriolis_matrix",
    "crba",
    "end_effector_mass_matrix",
    "difference_configuration",
    "euler_lagrange_torques",
    "euler_torques",
    "forward_dynamics",
    "forward_dynamics_cholesky",
    "forward_dynamics_derivatives",
    "forward_kinematics",
    "frame_acceleration",
    "frame_jacobian",
    "frame_poses",
    "frame_velocity",
    "frame_velocity_derivatives",
    "frame_acceleration_derivatives",
    "from_log_cholesky",
    "from_mujoco",
    "gravity_forces",
    "inertial_parameters",
    "integrate_configuration",
    "inverse_dynamics",
    "inverse_dynamics_derivatives",
    "is_physically_consistent",
    "jacobian_dot_times_qd",
    "joint_damping_forces",
    "kinetic_energy",
    "lagrangian",
    "load_mjcf",
    "load_scene",
    "load_urdf",
    "load_urdf_string",
    "local_chart",
    "map_batched",
    "mass_ellipsoid",
    "mass_matrix",
    "mass_matrix_time_derivative",
    "neutral_configuration",
    "coupling",
    "parallel",
    "use_cpu_cores",
    "parameter_vector",
    "point_jacobian",
    "potential_energy",
    "pseudo_inertia",
    "random_configuration",
    "regressor",
    "rnea",
    "robots",
    "rollout",
    "spatial",
    "step",
    "to_log_cholesky",
    "to_mjcf",
    "trajectory_inverse_dynamics",
    "with_inertial_parameters",
    "world_forward",
]
