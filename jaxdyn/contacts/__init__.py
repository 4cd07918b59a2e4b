"""Contacts and constraints.

* ``jaxdyn.contacts.rigid``: rigid bilateral contacts and loop closures placed by hand
  (Pinocchio's ``constraintDynamics``, impacts, the KKT inverse and their derivatives); its
  public names are this package's (``jaxdyn.contacts.Contacts``, ``contacts``, ...).
* ``jaxdyn.contacts.constraint``: MuJoCo's soft constraints of a ``World`` (contacts found by
  collision, joint limits, dof friction loss, equalities) as constraint rows
  (``mj_makeConstraint``, ``mj_referenceConstraint``).
* ``jaxdyn.contacts.solver``: their solve by MuJoCo's primal Newton method (``mj_solve``).
* ``jaxdyn.contacts.coulomb``: rigid Coulomb friction, the NCP on the Delassus matrix of 3-D
  point contacts, by Pinocchio 4's PGS and ADMM solvers with implicit derivatives
  (``coulomb_forward_dynamics``, ``coulomb_problem`` here; ``coulomb.pgs``, ``coulomb.admm``).
"""

from .coulomb import (  # noqa: F401 (re-exported)
    coulomb_forward_dynamics,
    coulomb_problem,
)
from .rigid import (  # noqa: F401 (re-exported)
    REFERENCES,
    TYPES,
    Contacts,
    _constrained,
    constrain,
    constrained_forward_dynamics,
    constrained_forward_dynamics_derivatives,
    contact_drift,
    contact_jacobian,
    contacts,
    impulse_dynamics,
    impulse_dynamics_derivatives,
    kkt_inverse,
    mujoco_equalities,
    target_placement,
)

__all__ = ["Contacts", "contacts", "contact_jacobian", "contact_drift",
           "constrain", "constrained_forward_dynamics",
           "constrained_forward_dynamics_derivatives",
           "impulse_dynamics", "impulse_dynamics_derivatives", "kkt_inverse",
           "mujoco_equalities", "coulomb_forward_dynamics", "coulomb_problem"]
