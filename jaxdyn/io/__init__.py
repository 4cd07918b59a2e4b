"""Loaders: ``jaxdyn.io.urdf`` (URDF through yourdfpy) and ``jaxdyn.io.mujoco`` (MJCF /
MjModel)."""
