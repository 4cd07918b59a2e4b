"""Collision geometry as model data: ``Geoms`` (every geom's shape, placement on its body and
contact parameters) and ``Meshes`` (convex meshes as padded vertex arrays).

Static fields hold what changes the compiled program (types, the bodies geoms are on, names,
condim, priority, the collision bitmasks); every number is an array with a leading geom axis,
so ``jax.vmap`` over worlds (a batch of frictions, sizes or margins) and ``jax.grad`` with
respect to them work without recompiling. Sizes follow MuJoCo's ``geom_size``: sphere
``(r, 0, 0)``, capsule and cylinder ``(r, half length, 0)``, box half sizes, plane ``(half x,
half y, grid spacing)`` (a plane is infinite for collisions), ellipsoid semi-axes; a mesh's
size is unused (its vertices are its shape).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import jax
import jax.numpy as jnp
import numpy as np

#: Geom types in MuJoCo's order (``mjtGeom``): a pair is always ordered lower type first.
GEOM_TYPES = ("plane", "hfield", "sphere", "capsule", "ellipsoid", "cylinder", "box", "mesh")

#: MuJoCo's default contact parameters (``mjs_defaultGeom``).
DEFAULT_FRICTION = (1.0, 0.005, 0.0001)
DEFAULT_SOLREF = (0.02, 1.0)
DEFAULT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)


def _static(**kw):
    return field(metadata={"static": True}, **kw)


@dataclass(frozen=True)
class Meshes:
    """Convex meshes, padded to one vertex count: ``vert`` (nmesh, V, 3) in the mesh's geom
    frame, ``valid`` (nmesh, V) bool, ``neighbors`` (nmesh, V, K) int, the vertices scanned
    for further plane contacts after each vertex (``jaxdyn.collision.convex``; -1 padded),
    and ``rbound`` (nmesh,) each mesh's bounding radius about its geom frame.

    The convex hull's polygons, for the face clipping of MuJoCo's multi-contact convex
    collider (``jaxdyn.collision.gjk``; None where not known): ``polygons`` (nmesh, P, M) int,
    each polygon's vertices (indices into ``vert``, MuJoCo's ``mesh_polyvert`` order, -1
    padded), ``polygon_normals`` (nmesh, P, 3) and ``vert_polygons`` (nmesh, V, D) int, the
    polygons each vertex is on (``mesh_polymap``, -1 padded)."""

    vert: jax.Array
    valid: jax.Array
    neighbors: jax.Array
    rbound: jax.Array
    polygons: jax.Array | None = None
    polygon_normals: jax.Array | None = None
    vert_polygons: jax.Array | None = None

    @property
    def count(self) -> int:
        return self.vert.shape[0]


jax.tree_util.register_dataclass(
    Meshes, data_fields=["vert", "valid", "neighbors", "rbound", "polygons", "polygon_normals",
                         "vert_polygons"], meta_fields=[])


@dataclass(frozen=True)
class Geoms:
    """``ngeom`` collision geoms (module notes).

    Static fields:
        names: (ngeom,) geom names. types: (ngeom,) names of ``GEOM_TYPES``.
        bodies: (ngeom,) the jaxdyn body each geom is fixed to, -1 for the world.
        meshes_of: (ngeom,) index into ``meshes`` for mesh geoms, -1 otherwise.
        condim: (ngeom,) contact dimensionality (1, 3, 4 or 6). priority: (ngeom,).
        contype, conaffinity: (ngeom,) collision bitmasks.

    Data fields (body frames):
        size (ngeom, 3); pos (ngeom, 3) and rot (ngeom, 3, 3): the geom's placement in its
        body's frame (the world's for world geoms); friction (ngeom, 3) (sliding, torsional,
        rolling); solref (ngeom, 2); solimp (ngeom, 5); margin (ngeom,); gap (ngeom,).
        meshes: ``Meshes`` (or None when no geom is a mesh).
    """

    names: tuple[str, ...] = _static()
    types: tuple[str, ...] = _static()
    bodies: tuple[int, ...] = _static()
    meshes_of: tuple[int, ...] = _static()
    condim: tuple[int, ...] = _static()
    priority: tuple[int, ...] = _static()
    contype: tuple[int, ...] = _static()
    conaffinity: tuple[int, ...] = _static()
    size: jax.Array = None
    pos: jax.Array = None
    rot: jax.Array = None
    friction: jax.Array = None
    solref: jax.Array = None
    solimp: jax.Array = None
    margin: jax.Array = None
    gap: jax.Array = None
    meshes: Meshes | None = None

    @property
    def count(self) -> int:
        return len(self.types)

    def index(self, name: str) -> int:
        """The index of the geom ``name`` (``KeyError`` naming close matches if none)."""
        if name in self.names:
            return self.names.index(name)
        import difflib

        close = difflib.get_close_matches(name, self.names, n=3, cutoff=0.6)
        raise KeyError(f"no geom named {name!r}" + (
            f"; did you mean {' or '.join(map(repr, close))}?" if close else
            f"; the world has {len(self.names)} geoms"))

    def replace(self, **changes) -> Geoms:
        return Geoms(**{**self.__dict__, **changes})


jax.tree_util.register_dataclass(
    Geoms,
    data_fields=["size", "pos", "rot", "friction", "solref", "solimp", "margin", "gap",
                 "meshes"],
    meta_fields=["names", "types", "bodies", "meshes_of", "condim", "priority", "contype",
                 "conaffinity"])


def check_geom_type(name: str, where: str) -> str:
    if name not in GEOM_TYPES:
        raise ValueError(f"{where}: unknown geom type {name!r}; expected one of {GEOM_TYPES}")
    return name


def _pad_lists(lists, rows):
    """(n, rows, width) int array of per-mesh lists of int lists, -1 padded."""
    width = max(1, max((len(r) for ls in lists for r in ls), default=1))
    out = -np.ones((len(lists), rows, width), np.int32)
    for i, ls in enumerate(lists):
        for j, r in enumerate(ls):
            out[i, j, :len(r)] = r
    return jnp.asarray(out)


def pad_meshes(vertex_lists, neighbor_lists, rbounds, dtype, polygon_lists=None,
               normal_lists=None, vert_polygon_lists=None) -> Meshes:
    """``Meshes`` from per-mesh vertex arrays (V_i, 3), neighbour lists (one list of ints
    per vertex) and bounding radii, padded: extra vertices repeat the first one (so supports
    are unchanged) and are marked invalid. Optionally the hull polygons per mesh: vertex index
    lists, normals (P_i, 3) and each vertex's polygon list (``Meshes``)."""
    vmax = max(len(v) for v in vertex_lists)
    vert = np.zeros((len(vertex_lists), vmax, 3))
    valid = np.zeros((len(vertex_lists), vmax), bool)
    for i, v in enumerate(vertex_lists):
        v = np.asarray(v, float).reshape(-1, 3)
        vert[i, :len(v)] = v
        vert[i, len(v):] = v[0]
        valid[i, :len(v)] = True
    meshes = Meshes(jnp.asarray(vert, dtype), jnp.asarray(valid), _pad_lists(neighbor_lists, vmax),
                    jnp.asarray(np.asarray(rbounds, float), dtype))
    if polygon_lists is None:
        return meshes
    pmax = max(1, max(len(p) for p in polygon_lists))
    normals = np.zeros((len(polygon_lists), pmax, 3))
    for i, n in enumerate(normal_lists):
        normals[i, :len(n)] = np.asarray(n, float).reshape(-1, 3)
    return replace(meshes, polygons=_pad_lists(polygon_lists, pmax),
                   polygon_normals=jnp.asarray(normals, dtype),
                   vert_polygons=_pad_lists(vert_polygon_lists, vmax))
