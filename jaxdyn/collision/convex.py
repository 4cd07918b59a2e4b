"""Pair functions of convex meshes (MuJoCo's ``engine_collision_convex.c``).

A mesh geom's ``Shape`` carries its vertices in the geom frame (``vert`` (V, 3), padding
repeats a real vertex), ``vert_valid`` (V,) and ``neighbors`` (V, K): for each vertex, the
vertices MuJoCo scans for further plane contacts once that vertex is the deepest one (its
convex-hull neighbours in MuJoCo's graph order; none for meshes of fewer than 10 vertices,
whose support MuJoCo finds by exhaustive search; every vertex for meshes without a hull
graph), -1 padded.
"""

from __future__ import annotations

import jax.numpy as jnp

from .primitives import Found, Shape, compact, concat, norm

#: MuJoCo's plane-mesh limits: at most this many contacts, extra ones at least
#: ``TOL_PLANE_MESH * rbound`` from the deepest one.
MAX_PLANE_MESH = 3
TOL_PLANE_MESH = 0.3


def support_index(mesh: Shape, direction):
    """The index of the mesh vertex farthest along ``direction`` (world frame); the first of
    equals."""
    local = mesh.mat.T @ direction
    dots = jnp.where(mesh.vert_valid, mesh.vert @ local, -jnp.inf)
    return jnp.argmax(dots)


def plane_mesh(plane: Shape, mesh: Shape, margin) -> Found:
    """Plane : convex mesh, 3 slots (``mjc_PlaneConvex``): the vertex deepest below the plane,
    then up to two of its neighbours within the margin that are not within ``0.3 rbound`` of
    its contact point (``rbound``: the mesh's bounding radius, MuJoCo's ``geom_rbound``)."""
    normal = plane.mat[:, 2]
    best = support_index(mesh, -normal)
    world = mesh.vert @ mesh.mat.T + mesh.pos  # (V, 3)
    first = world[best]
    dist0 = jnp.dot(normal, first - plane.pos)
    valid0 = dist0 <= margin
    zero = jnp.zeros(3, normal.dtype)
    head = Found(dist0[None], (first - 0.5 * dist0 * normal)[None], normal[None], zero[None],
                 valid0[None])

    rbound = mesh.rbound
    nbr = mesh.neighbors[best]
    has = nbr >= 0
    pts = world[jnp.where(has, nbr, 0)]  # (K, 3)
    dist = (pts - plane.pos) @ normal
    threshold = jnp.dot(normal, mesh.pos - plane.pos) - margin
    vdot = -(mesh.vert[jnp.where(has, nbr, 0)] @ (mesh.mat.T @ normal))
    far = norm(pts - head.pos[0]) >= TOL_PLANE_MESH * rbound
    ok = has & (vdot > threshold) & far & valid0
    k = nbr.shape[0]
    rest = Found(dist, pts - 0.5 * dist[:, None] * normal, jnp.broadcast_to(normal, (k, 3)),
                 jnp.zeros((k, 3), normal.dtype), ok)
    return concat(head, compact(rest, MAX_PLANE_MESH - 1))
