"""A mesh-free Franka Emika Panda (7-dof arm, optional hand) from published parameters.

Kinematics: Franka's published modified Denavit-Hartenberg parameters (Craig convention;
https://frankaemika.github.io/docs/control_parameters.html, "Denavit-Hartenberg parameters"),
written as the joint origins of franka_description's ``panda.urdf.xacro`` (franka_ros)::

    joint   a (m)     d (m)   alpha       URDF origin: xyz / rpy
    1       0         0.333   0           (0, 0, 0.333)        / (0, 0, 0)
    2       0         0       -pi/2       (0, 0, 0)            / (-pi/2, 0, 0)
    3       0         0.316   pi/2        (0, -0.316, 0)       / (pi/2, 0, 0)
    4       0.0825    0       pi/2        (0.0825, 0, 0)       / (pi/2, 0, 0)
    5       -0.0825   0.384   -pi/2       (-0.0825, 0.384, 0)  / (-pi/2, 0, 0)
    6       0         0       pi/2        (0, 0, 0)            / (pi/2, 0, 0)
    7       0.088     0       pi/2        (0.088, 0, 0)        / (pi/2, 0, 0)
    flange  0         0.107   0           (0, 0, 0.107)        / (0, 0, 0)   (panda_link8)

Every joint rotates about its own z axis. Position limits are Franka's datasheet values
(the same numbers as the URDF's ``<limit>`` and MuJoCo Menagerie's ``range``).

Inertial parameters: the identified, physically feasible parameters of C. Gaz, M. Cognetti,
A. Oliva, P. Robuffo Giordano and A. De Luca, "Dynamic Identification of the Franka Emika
Panda Robot With Retrieval of Feasible Parameters Using Penalty-Based Optimization", IEEE RA-L
4(4):4147-4154, 2019, as transcribed in MuJoCo Menagerie's ``franka_emika_panda/panda.xml``
(google-deepmind/mujoco_menagerie, ``<inertial mass pos fullinertia>``; the centre of mass in
the link frame and the inertia about the centre of mass, link axes). The example-robot-data
``panda_description/urdf/panda.urdf`` carries the same numbers. The hand's mass, centre of
mass and inertia (0.73 kg) and the fingers' (0.015 kg each) are the values of the same files;
they are not part of Gaz et al.'s identification.

``panda_link0`` is bolted to the world, so its published mass (0.629769 kg,
``LINK0_MASS``) cannot affect the joint-space dynamics and is not part of the model.

Joint armature and damping: Menagerie's ``panda.xml`` sets ``armature="0.1" damping="1"`` on
every arm joint; those are simulation choices of that file, not identified values, so the
default here is 0 for both (the pure rigid-body model that Pinocchio builds from the URDF).
Pass ``armature=0.1, damping=1.0`` to match Menagerie's model.
"""

from __future__ import annotations

import numpy as np

from ..builder import ModelBuilder
from ..model import Model

_HALF_PI = np.pi / 2

#: Published mass of ``panda_link0`` (kg); welded to the world, so not in the model.
LINK0_MASS = 0.629769

#: Per arm joint: (xyz, rpy) of the joint origin in the parent link, (lower, upper) limit (rad).
JOINTS = (
    ((0.0, 0.0, 0.333), (0.0, 0.0, 0.0), (-2.8973, 2.8973)),
    ((0.0, 0.0, 0.0), (-_HALF_PI, 0.0, 0.0), (-1.7628, 1.7628)),
    ((0.0, -0.316, 0.0), (_HALF_PI, 0.0, 0.0), (-2.8973, 2.8973)),
    ((0.0825, 0.0, 0.0), (_HALF_PI, 0.0, 0.0), (-3.0718, -0.0698)),
    ((-0.0825, 0.384, 0.0), (-_HALF_PI, 0.0, 0.0), (-2.8973, 2.8973)),
    ((0.0, 0.0, 0.0), (_HALF_PI, 0.0, 0.0), (-0.0175, 3.7525)),
    ((0.088, 0.0, 0.0), (_HALF_PI, 0.0, 0.0), (-2.8973, 2.8973)),
)

#: Per link 1..7: mass (kg), centre of mass (m, link frame), inertia about the centre of mass
#: (kg m^2, link axes) as MuJoCo's ``fullinertia``: (Ixx, Iyy, Izz, Ixy, Ixz, Iyz).
LINKS = (
    (4.970684, (0.003875, 0.002081, -0.04762),
     (0.70337, 0.70661, 0.009117, -0.000139, 0.006772, 0.019169)),
    (0.646926, (-0.003141, -0.02872, 0.003495),
     (0.007962, 0.02811, 0.025995, -0.003925, 0.010254, 0.000704)),
    (3.228604, (0.027518, 0.039252, -0.066502),
     (0.037242, 0.036155, 0.01083, -0.004761, -0.011396, -0.012805)),
    (3.587895, (-0.05317, 0.104419, 0.027454),
     (0.025853, 0.019552, 0.028323, 0.007796, -0.001332, 0.008641)),
    (1.225946, (-0.011953, 0.041065, -0.038437),
     (0.035549, 0.029474, 0.008627, -0.002117, -0.004037, 0.000229)),
    (1.666555, (0.060149, -0.014117, -0.010517),
     (0.001964, 0.004354, 0.005433, 0.000109, -0.001158, 0.000341)),
    (0.735522, (0.010517, -0.004252, 0.061597),
     (0.012516, 0.010027, 0.004815, -0.000428, -0.001196, -0.000741)),
)

#: ``panda_link8`` (the flange) in ``panda_link7``.
FLANGE_XYZ = (0.0, 0.0, 0.107)
#: ``panda_hand`` in ``panda_link8``: rotated -pi/4 about z.
HAND_RPY = (0.0, 0.0, -np.pi / 4)
#: Hand (without fingers): mass, centre of mass and diagonal inertia, hand frame.
HAND = (0.73, (-0.01, 0.0, 0.03), (0.001, 0.0025, 0.0017))
#: Each finger (closed, at ``FINGER_XYZ`` in the hand frame): mass and diagonal inertia.
FINGER = (0.015, (2.375e-6, 2.375e-6, 7.5e-7))
FINGER_XYZ = (0.0, 0.0, 0.0584)
#: ``panda_hand_tcp`` (between the fingertips) in the hand frame.
HAND_TCP_XYZ = (0.0, 0.0, 0.1034)


def _full_inertia(ixx, iyy, izz, ixy, ixz, iyz) -> np.ndarray:
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _per_joint(value, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.shape not in ((), (7,)) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"panda: {what} must be a scalar or 7 values, finite and >= 0; "
                         f"got {value!r}")
    return np.broadcast_to(a, (7,))


def panda(dtype=None, with_hand: bool = False, armature=0.0, damping=0.0) -> Model:
    """The Franka Emika Panda arm: 7 revolute joints ``panda_joint1..7``, fixed base.

    Bodies are ``panda_link1..7``; frames also include ``panda_link0`` (the base, at the world
    origin) and ``panda_link8`` (the flange). Gravity is (0, 0, -9.81) m/s^2. At q = 0 the arm
    points straight up (+z).

    Args:
        dtype: float dtype of the model's arrays; default float64 when ``jax_enable_x64`` is
            on, else float32.
        with_hand: weld the Franka Hand to the flange as a rigid body (0.73 kg hand plus the
            two 0.015 kg fingers, closed), with frames ``panda_hand``, ``panda_leftfinger``,
            ``panda_rightfinger`` and ``panda_hand_tcp``.
        armature: rotor inertia per joint (kg m^2), a scalar or 7 values; 0 by default
            (MuJoCo Menagerie uses 0.1).
        damping: viscous joint damping (N m s / rad), a scalar or 7 values; 0 by default
            (Menagerie uses 1).
    Returns:
        The ``Model`` (nq = nv = 7).
    """
    arm = _per_joint(armature, "armature")
    damp = _per_joint(damping, "damping")
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81), source="panda")
    b.add_body("panda_link0", joint="fixed", joint_name="panda_link0_world")
    parent = "panda_link0"
    for k, ((xyz, rpy, (lo, hi)), (mass, com, inertia)) in enumerate(zip(JOINTS, LINKS)):
        name = f"panda_link{k + 1}"
        b.add_body(name, parent=parent, joint="revolute", joint_name=f"panda_joint{k + 1}",
                   axis=(0.0, 0.0, 1.0), xyz=xyz, rpy=rpy, mass=mass, com=com,
                   inertia=_full_inertia(*inertia), armature=arm[k], damping=damp[k],
                   lower=lo, upper=hi)
        parent = name
    b.add_body("panda_link8", parent="panda_link7", joint="fixed", joint_name="panda_joint8",
               xyz=FLANGE_XYZ)
    if with_hand:
        mass, com, diag = HAND
        b.add_body("panda_hand", parent="panda_link8", joint="fixed",
                   joint_name="panda_hand_joint", rpy=HAND_RPY, mass=mass, com=com,
                   inertia=np.diag(diag))
        fmass, fdiag = FINGER
        for side in ("left", "right"):
            b.add_body(f"panda_{side}finger", parent="panda_hand", joint="fixed",
                       joint_name=f"panda_{side}finger_joint", xyz=FINGER_XYZ, mass=fmass,
                       inertia=np.diag(fdiag))
        b.add_frame("panda_hand_tcp", "panda_hand", xyz=HAND_TCP_XYZ)
    return b.build(dtype)
