"""Loaders: ``jaxdyn.io.urdf`` (URDF through yourdfpy) and ``jaxdyn.io.mujoco`` (MJCF /
MjModel); ``jaxdyn.io.mujoco_state``: states, forces and mass matrices between jaxdyn's and
MuJoCo's conventions."""
