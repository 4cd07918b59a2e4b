"""Collision detection (MuJoCo's ``mj_collision``): geometry as model data
(``jaxdyn.collision.geoms``), pair functions (``primitives``, ``box``, ``convex``) and the
driver that tests a world's candidate pairs into a fixed-size ``Contact`` buffer
(``driver``)."""

from .driver import PAIR_FUNCTIONS, Contact, collide, geom_poses, supported  # noqa: F401
from .geoms import GEOM_TYPES, Geoms, Meshes  # noqa: F401

__all__ = ["GEOM_TYPES", "PAIR_FUNCTIONS", "Contact", "Geoms", "Meshes", "collide",
           "geom_poses", "supported"]
