"""MuJoCo's general convex collider (``mjc_Convex`` with its native CCD, ``mjc_ccd`` and
``mjc_multicontact``) for the geom pairs MuJoCo routes to it among spheres, capsules,
ellipsoids, cylinders, boxes and convex meshes, written for one pair (the driver ``vmap``s it).

The steps are MuJoCo 4.2's, branch for branch (``jnp.where`` selections, ``lax.while_loop`` for
its loops, fixed buffers of its sizes, its order of floating-point operations), so the
contacts are MuJoCo's to rounding where they are determined (``tests/test_collision_convex.py``):

* support functions per geom type, each inflated by half the margin (``mjc_*Support``; a mesh
  keeps its previous support vertex among equals, as MuJoCo's search starts from it);
* first the geoms shrunk, spheres to a point, capsules to a segment, every geom by its margin:
  GJK's distance between them, the contact where they are closer than what was taken off;
  where they overlap, GJK on the full geoms to a tetrahedron about the origin, then EPA: the
  initial polytope (``polytope2/3/4``) expanded with MuJoCo's horizon search (depth first, in
  its order, on an explicit stack) until this step's support bound is within
  ``ccd_tolerance`` of the nearest face or ``ccd_iterations`` are spent;
* multiCCD (on by default): the contact's features (the vertices of GJK's simplex or EPA's
  face on each geom) give candidate faces (box faces, mesh polygons, a cylinder's cap, as a
  16-gon) and edges (a capsule's or cylinder's side line); a face of each facing the other, or
  an edge on a face, are clipped against each other into up to 4 contacts (2 for a capsule),
  each at its own depth.

MuJoCo 4.2 differs here from the August 2026 sources (``/tmp/mj``), as measured against the
installed library: GJK has no ``gjkIntersect`` fallback, EPA stops on this step's bound (not
the best so far), any margin shrinks the geoms first, and multiCCD clips capsules and cylinders
too (``mj_maxContact`` 2 and 4) instead of rerunning perturbed copies; the clipping follows
MuJoCo Warp's port (``mujoco_warp/_src/collision_gjk.py``), which tracks it.

A mesh geom's ``Shape`` carries its vertices (``vert``, geom frame, ``vert_valid``); MuJoCo's
hill climbing on a hull of 10 vertices or more finds the same farthest vertex unless two are
exactly as far. Clipping a mesh's faces also needs its hull's polygons: a ``MeshShape``
(``mesh_shapes``) has them; a plain ``Shape`` has none, and its pairs then keep the one CCD
contact, as MuJoCo does for a mesh without polygons.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .primitives import MINVAL, Found, Shape

#: MuJoCo's defaults of ``opt.ccd_iterations`` and ``opt.ccd_tolerance``.
CCD_ITERATIONS = 35
CCD_TOLERANCE = 1e-6

MINVAL2 = MINVAL * MINVAL
MAXVAL2 = 1e20  # mjMAXVAL^2: larger face normals are not recovered
FACE_TOL = 0.996  # normals of two faces facing each other (~5.1 deg)
EDGE_TOL = 0.0888  # an edge parallel to a face (~5.1 deg)
HORIZON = 32  # horizon edges of one EPA step (MuJoCo's buffer holds 24)

ROUND = ("sphere", "capsule")  # shrunk to a point / segment first
DISCRETE = ("box", "mesh")  # polytopes: finite convergence without margin


class MeshShape(NamedTuple):
    """A mesh geom with its convex hull's polygons, for face clipping: ``Shape``'s fields, then
    ``polygons`` (P, M) the vertices (indices into ``vert``) of each polygon in MuJoCo's order
    (-1 padded), ``polygon_normals`` (P, 3) (geom frame) and ``vert_polygons`` (V, D) the
    polygons each vertex is on (MuJoCo's ``mesh_polymap``, -1 padded)."""

    pos: jax.Array
    mat: jax.Array
    size: jax.Array
    rbound: jax.Array | None = None
    vert: jax.Array | None = None
    vert_valid: jax.Array | None = None
    neighbors: jax.Array | None = None
    polygons: jax.Array | None = None
    polygon_normals: jax.Array | None = None
    vert_polygons: jax.Array | None = None


def mesh_shapes(meshes, index, pos, mat, size, dtype=None) -> MeshShape:
    """``MeshShape``s (leading axis) of the mesh geoms whose ``Meshes`` entries are ``index``
    (int array), at world poses ``pos`` (N, 3), ``mat`` (N, 3, 3)."""
    dtype = dtype or jnp.asarray(pos).dtype
    arr = lambda x: None if x is None else jnp.asarray(x)[index]
    return MeshShape(jnp.asarray(pos, dtype), jnp.asarray(mat, dtype), jnp.asarray(size, dtype),
                     jnp.asarray(meshes.rbound, dtype)[index],
                     jnp.asarray(meshes.vert, dtype)[index], arr(meshes.valid),
                     arr(meshes.neighbors), arr(meshes.polygons),
                     None if meshes.polygon_normals is None else
                     jnp.asarray(meshes.polygon_normals, dtype)[index], arr(meshes.vert_polygons))


# --------------------------------------------------------------------------------------------
# 3-vectors, with MuJoCo's formulas (its branches test exact zeros and signs; XLA's CPU code
# may contract products into FMAs as a C compiler may, so exact ties are rounding's)


def _dot(a, b):
    return jnp.sum(a * b, axis=-1)


def _cross(a, b):
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _det3(a, b, c):
    return _dot(a, _cross(b, c))


def _norm(v):
    return jnp.sqrt(_dot(v, v))


def _normalize3(v):
    """``mju_normalize3``: v / |v|, the x axis where |v| < mjMINVAL."""
    n = _norm(v)
    small = n < MINVAL
    x_axis = jnp.zeros_like(v).at[..., 0].set(1.0)
    return jnp.where(small[..., None], x_axis, v * (1 / jnp.where(small, 1.0, n))[..., None])


def _rot(mat, v):
    """mat @ v (row-major ``mju_mulMatVec3``)."""
    return mat[:, 0] * v[..., 0, None] + mat[:, 1] * v[..., 1, None] + mat[:, 2] * v[..., 2, None]


def _world(mat, pos, v):
    """mat @ v + pos (``localToGlobal``, ``globalcoord``)."""
    return _rot(mat, v) + pos


def _local(mat, d):
    """mat^T d (``mulMatTVec3``)."""
    return mat[0] * d[..., 0, None] + mat[1] * d[..., 1, None] + mat[2] * d[..., 2, None]


def _lincomb(lam, v):
    """sum_i lam[i] v[i] over the leading axis, in order (``lincomb``)."""
    out = lam[0] * v[0]
    for i in range(1, v.shape[0]):
        out = out + lam[i] * v[i]
    return out


def _same_sign(a, b):
    """``sameSign2`` as a bool: both positive or both negative."""
    return ((a > 0) & (b > 0)) | ((a < 0) & (b < 0))


def _where(c, a, b):
    """``a`` where the scalar ``c`` else ``b``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(c, x, y), a, b)


def _where_row(rows, value, tree):
    """``tree`` with the rows where ``rows`` (bool (N,)) set to ``value`` (one row)."""
    return jax.tree_util.tree_map(
        lambda x, v: jnp.where(rows.reshape((-1,) + (1,) * (x.ndim - 1)), v, x), tree, value)


def _compact(tree, keep):
    """The rows of ``tree`` where ``keep`` (bool (N,), N small) first, in order, then zeros
    (one-hot selects, cheaper to compile than a gather)."""
    n = keep.shape[0]
    sel = keep[None, :] & ((jnp.cumsum(keep) - 1)[None, :] == jnp.arange(n)[:, None])

    def take(x):
        mask = sel.reshape(sel.shape + (1,) * (x.ndim - 1))
        return jnp.sum(jnp.where(mask, x[None], jnp.zeros((), x.dtype)), axis=1)

    return jax.tree_util.tree_map(take, tree)


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _put(tree, i, value, cond=True):
    """``tree`` with entry ``i`` of every leaf set to ``value``'s where ``cond``."""
    def put(x, v):
        return x.at[jnp.where(cond, i, x.shape[0])].set(v, mode="drop")
    return jax.tree_util.tree_map(put, tree, value)


def _first(mask):
    """(index of the first True of a flat bool array, whether any)."""
    return jnp.argmax(mask), jnp.any(mask)


# --------------------------------------------------------------------------------------------
# geoms and supports


class _Obj(NamedTuple):
    """One geom for the CCD: world pose, ``geom_size``, the margin its support adds half of,
    and a mesh's vertices (geom frame) and topology."""

    pos: jax.Array
    mat: jax.Array
    size: jax.Array
    margin: jax.Array
    vert: jax.Array | None = None
    valid: jax.Array | None = None
    polygons: jax.Array | None = None
    polygon_normals: jax.Array | None = None
    vert_polygons: jax.Array | None = None


class _Vertex(NamedTuple):
    """Minkowski-difference vertices (any leading axes): ``vert = vert1 - vert2``, the support
    points on the two geoms and their vertex indices (boxes: corner bits, meshes: index into
    ``vert``, else -1)."""

    vert: jax.Array
    vert1: jax.Array
    vert2: jax.Array
    index1: jax.Array
    index2: jax.Array


def _support(kind, o: _Obj, d, cache):
    """(point, vertex index, new cache) of a geom of type ``kind`` farthest along the unit
    direction ``d`` (``mjc_*Support``; a sphere or capsule of radius 0 gives MuJoCo's point
    and segment supports exactly). A mesh keeps the vertex of its previous support (``cache``,
    -1: none) among equals, as MuJoCo's search starts from it; a cylinder's index is its cap (0
    top, 1 bottom) and a box's its corner (bit k: +size[k])."""
    none = jnp.asarray(-1)
    if kind == "sphere":
        return o.size[0] * d + o.pos, none, none
    ld = _local(o.mat, d)
    index = none
    if kind == "capsule":
        ls = (ld * o.size[0]).at[2].add(jnp.where(ld[2] >= 0, o.size[1], -o.size[1]))
    elif kind == "ellipsoid":
        ls = ld * o.size
        n2 = _dot(ls, ls)
        small = n2 < MINVAL2
        ls = ls * ((1 / jnp.sqrt(jnp.where(small, 1.0, n2))) * o.size)
        point = jnp.where(small, o.mat[:, 0] * o.size[0] + o.pos, _world(o.mat, o.pos, ls))
        return point, none, none
    elif kind == "cylinder":
        n2 = ld[0] * ld[0] + ld[1] * ld[1]
        big = n2 >= MINVAL2
        scl = jnp.where(big, o.size[0] / jnp.sqrt(jnp.where(big, n2, 1.0)), 0.0)
        ls = jnp.stack([scl * ld[0], scl * ld[1], jnp.where(ld[2] >= 0, o.size[1], -o.size[1])])
        index = jnp.where(ld[2] >= 0, 0, 1)  # the cap (face clipping)
    elif kind == "box":
        ls = jnp.where(ld >= 0, o.size, -o.size)
        index = jnp.sum(jnp.where(ls > 0, jnp.array([1, 2, 4]), 0)).astype(int)
    elif kind == "mesh":
        dots = jnp.where(o.valid, o.vert[:, 0] * ld[0] + o.vert[:, 1] * ld[1]
                         + o.vert[:, 2] * ld[2], -jnp.inf)
        first = jnp.argmax(dots)
        index = jnp.where((cache >= 0) & (dots[jnp.maximum(cache, 0)] >= dots[first]), cache,
                          first).astype(int)
        if o.vert_polygons is not None:
            # the found vertex stays the cache; a vertex inside a polygon merged from nearly
            # coplanar faces gives way to the polygon's farthest outline vertex (MuJoCo 4.2)
            return (*_outline(o, ld, index), index)
        ls = o.vert[index]
    else:
        raise ValueError(f"no support function for geom type {kind!r}")
    return _world(o.mat, o.pos, ls), index, index


def _outline(o, ld, index):
    """(point, index) of mesh vertex ``index``, or where it is on one polygon only (inside a
    polygon merged from nearly coplanar faces) and not on its outline, that outline's vertex
    farthest along the local direction ``ld`` (``mesh_outline_support``)."""
    polys = o.vert_polygons[index]
    outline = o.polygons[jnp.maximum(polys[0], 0)]
    on = outline >= 0
    dots = jnp.where(on, _dot(o.vert[jnp.maximum(outline, 0)], ld), -jnp.inf)
    inside = (jnp.sum(polys >= 0) == 1) & ~jnp.any(on & (outline == index))
    out = jnp.where(inside, outline[jnp.argmax(dots)], index)
    return _world(o.mat, o.pos, o.vert[out]), out


# --------------------------------------------------------------------------------------------
# GJK's distance subalgorithm (Montanari et al. 2017, as MuJoCo has it)


def _project_origin_plane(v1, v2, v3):
    """(failed, the origin projected on the plane of v1 v2 v3) (``projectOriginPlane``)."""
    d21, d31, d32 = v2 - v1, v3 - v1, v3 - v2
    tries = [(_cross(d32, d21), v2), (_cross(d21, d31), v1), (_cross(d31, d32), v3)]
    res = failed = None
    for k, (n, v) in reversed(list(enumerate(tries))):
        nv, nn = _dot(n, v), _dot(n, n)
        proj = n * (nv / jnp.where(nn == 0, 1.0, nn))[..., None]
        if k == 2:  # MuJoCo takes the last without a check
            res, failed = proj, jnp.zeros(nn.shape, bool)
        else:
            ok = (nv != 0) & (nn > MINVAL)
            res = jnp.where(ok[..., None], proj, res)
            failed = jnp.where(nn == 0, True, jnp.where(ok, False, failed))
    return failed, res


def _pick(index, options):
    """``options[index]`` for a traced index into a short static list (selects, no gather)."""
    out = options[-1]
    for k in range(len(options) - 2, -1, -1):
        out = jnp.where(index == k, options[k], out)
    return out


def _s1d(s1, s2):
    """Barycentric coordinates (..., 2) of the point of segment s1 s2 nearest the origin
    (``S1D``); batched over leading axes."""
    diff = s2 - s1
    dd = _dot(diff, diff)
    p = s2 + diff * -(_dot(s2, diff) / jnp.where(dd == 0, 1.0, dd))[..., None]
    mu = s1 - s2
    # the axis of the largest projection (the last of equals)
    use1 = jnp.abs(mu[..., 1]) >= jnp.abs(mu[..., 0])
    best = jnp.where(use1, mu[..., 1], mu[..., 0])
    use2 = jnp.abs(mu[..., 2]) >= jnp.abs(best)
    axis = lambda v: jnp.where(use2, v[..., 2], jnp.where(use1, v[..., 1], v[..., 0]))
    mu_max = axis(mu)
    c1, c2 = axis(p) - axis(s2), axis(s1) - axis(p)
    same = _same_sign(mu_max, c1) & _same_sign(mu_max, c2)
    safe = jnp.where(same, mu_max, 1.0)
    return jnp.stack([jnp.where(same, c1 / safe, 0.0), jnp.where(same, c2 / safe, 1.0)], -1)


def _planar_areas(s1, s2, s3, p):
    """(signed areas (..., 3) of p with each edge of triangle s1 s2 s3, the triangle's) in
    the coordinate plane of the triangle's largest projection (``S2D``'s cofactors C31, C32,
    C33 and M_max)."""
    x_, y_, z_ = (lambda v, k=k: v[..., k] for k in range(3))
    m14 = (y_(s2)*z_(s3) - z_(s2)*y_(s3) - y_(s1)*z_(s3) + z_(s1)*y_(s3) + y_(s1)*z_(s2)
           - z_(s1)*y_(s2))
    m24 = (x_(s2)*z_(s3) - z_(s2)*x_(s3) - x_(s1)*z_(s3) + z_(s1)*x_(s3) + x_(s1)*z_(s2)
           - z_(s1)*x_(s2))
    m34 = (x_(s2)*y_(s3) - y_(s2)*x_(s3) - x_(s1)*y_(s3) + y_(s1)*x_(s3) + x_(s1)*y_(s2)
           - y_(s1)*x_(s2))
    mu1, mu2, mu3 = jnp.abs(m14), jnp.abs(m24), jnp.abs(m34)
    first = (mu1 >= mu2) & (mu1 >= mu3)
    second = ~first & (mu2 >= mu3)
    m_max = jnp.where(first, m14, jnp.where(second, m24, m34))
    # the two coordinates left after dropping the axis of largest projection
    cx = lambda v: jnp.where(first, y_(v), x_(v))
    cy = lambda v: jnp.where(first | second, z_(v), y_(v))
    px, py, ax, ay, bx, by, qx, qy = cx(p), cy(p), cx(s1), cy(s1), cx(s2), cy(s2), cx(s3), cy(s3)
    c31 = px*by + py*qx + bx*qy - px*qy - py*bx - qx*by
    c32 = px*qy + py*ax + qx*ay - px*ay - py*qx - ax*qy
    c33 = px*ay + py*bx + ax*by - px*by - py*ax - bx*ay
    return jnp.stack([c31, c32, c33], -1), m_max


def _s2d(s1, s2, s3, lam1):
    """Barycentric coordinates (..., 3) of the point of triangle s1 s2 s3 nearest the origin
    (``S2D``), given ``lam1`` (..., 3, 2): ``S1D`` of its edges (s2, s3), (s1, s3), (s1, s2)."""
    failed, p = _project_origin_plane(s1, s2, s3)
    c, m_max = _planar_areas(s1, s2, s3, p)
    comp = _same_sign(m_max[..., None], c)
    inside = c / jnp.where(m_max == 0, 1.0, m_max)[..., None]

    # the nearest edge of those the origin's projection is outside of (first of equals)
    pts = (s1, s2, s3)
    ends = ((1, 2), (0, 2), (0, 1))
    near = jnp.stack([lam1[..., e, 0, None] * pts[a] + lam1[..., e, 1, None] * pts[b]
                      for e, (a, b) in enumerate(ends)], -2)
    d = jnp.where(comp, jnp.inf, _dot(near, near))
    zero = jnp.zeros_like(lam1[..., 0, 0])
    # per edge, its coordinates in the triangle's
    options = [jnp.stack([zero, lam1[..., 0, 0], lam1[..., 0, 1]], -1),
               jnp.stack([lam1[..., 1, 0], zero, lam1[..., 1, 1]], -1),
               jnp.stack([lam1[..., 2, 0], lam1[..., 2, 1], zero], -1)]
    edge_lam = _pick(jnp.argmin(d, -1)[..., None], options)
    lam = jnp.where(jnp.all(comp, -1, keepdims=True), inside, edge_lam)
    return jnp.where(failed[..., None], options[2], lam)


# the tetrahedron's edges (for S1D) and faces (for S2D, MuJoCo's S3D order), and per face its
# edges (s2 s3), (s1 s3), (s1 s2) among those
_EDGES = np.array([[2, 3], [1, 3], [1, 2], [0, 3], [0, 2], [0, 1]])
_FACES = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
_FACE_EDGES = np.array([[0, 1, 2], [0, 3, 4], [1, 3, 5], [2, 4, 5]])


def _subdistance(n, s):
    """Barycentric coordinates (4,) of the point nearest the origin of the first n (1 to 4)
    vertices of the simplex s (4, 3) (MuJoCo's ``subdistance``, Montanari et al. 2017): the
    segment, triangle and tetrahedron cases share their edges' and faces' solutions."""
    lam1 = _s1d(s[_EDGES[:, 0]], s[_EDGES[:, 1]])  # (6, 2)
    lam2 = _s2d(s[_FACES[:, 0]], s[_FACES[:, 1]], s[_FACES[:, 2]], lam1[_FACE_EDGES])  # (4, 3)
    s1, s2, s3, s4 = s
    c = jnp.stack([-_det3(s2, s3, s4), _det3(s1, s3, s4), -_det3(s1, s2, s4), _det3(s1, s2, s3)])
    m_det = c[0] + c[1] + c[2] + c[3]
    comp = _same_sign(m_det, c)
    inside = c / jnp.where(m_det == 0, 1.0, m_det)
    near = (lam2[:, 0, None] * s[_FACES[:, 0]] + lam2[:, 1, None] * s[_FACES[:, 1]]
            + lam2[:, 2, None] * s[_FACES[:, 2]])
    d = jnp.where(comp, jnp.inf, _dot(near, near))
    zero = jnp.zeros((), s.dtype)
    options = [jnp.stack([zero, lam2[0, 0], lam2[0, 1], lam2[0, 2]]),
               jnp.stack([lam2[1, 0], zero, lam2[1, 1], lam2[1, 2]]),
               jnp.stack([lam2[2, 0], lam2[2, 1], zero, lam2[2, 2]]),
               jnp.stack([lam2[3, 0], lam2[3, 1], lam2[3, 2], zero])]
    tetra = jnp.where(jnp.all(comp), inside, _pick(jnp.argmin(d), options))
    tri = options[3]
    seg = jnp.stack([lam1[5, 0], lam1[5, 1], zero, zero])
    point = jnp.zeros(4, s.dtype).at[0].set(1.0)
    return _pick(n - 1, [point, seg, tri, tetra])


# --------------------------------------------------------------------------------------------
# EPA's polytope


class _Poly(NamedTuple):
    """MuJoCo's ``Polytope``: vertices, faces (vertex triples, adjacent faces per edge, the
    origin's projection ``fv`` and its squared norm; ``findex`` the position in the map of
    candidate faces, -1 not in it, -2 deleted) and the centre that orients faces outward."""

    vert: _Vertex
    nverts: jax.Array
    fverts: jax.Array
    adj: jax.Array
    fv: jax.Array
    dist2: jax.Array
    findex: jax.Array
    nfaces: jax.Array
    fmap: jax.Array
    nmap: jax.Array
    center: jax.Array


def _face_data(vert, center, v1, v2, v3):
    """(fv, dist2 or 0 where the projection fails) of faces v1 v2 v3 (``attachFace``)."""
    p1 = vert[v1]
    failed, r = _project_origin_plane(vert[v3], vert[v2], p1)
    r = jnp.where((_dot(r, p1 - center) < 0)[..., None], r * -1, r)
    d2 = _dot(r, r)
    return r, jnp.where(failed, 0.0, d2)


def _tri_affine(v1, v2, v3, p):
    """Affine coordinates (..., 3) of p on the plane of triangle v1 v2 v3
    (``triAffineCoord``)."""
    c, m_max = _planar_areas(v1, v2, v3, p)
    return c / jnp.where(m_max == 0, 1.0, m_max)[..., None]


def _tri_point_intersect(v1, v2, v3, p):
    """Whether p lies on triangle v1 v2 v3 (``triPointIntersect``)."""
    lam = _tri_affine(v1, v2, v3, p)
    pr = v1 * lam[0] + v2 * lam[1] + v3 * lam[2]
    return jnp.all(lam >= 0) & (_norm(pr - p) < MINVAL)


def _same_side(p0, p1, p2, p3):
    n = _cross(p1 - p0, p2 - p0)
    dot1, dot2 = _dot(n, p3 - p0), _dot(n, p0 * -1)
    return ((dot1 > 0) & (dot2 > 0)) | ((dot1 < 0) & (dot2 < 0))


def _test_tetra(p0, p1, p2, p3):
    """Whether the origin is inside tetrahedron p0..p3 (``testTetra``)."""
    return (_same_side(p0, p1, p2, p3) & _same_side(p1, p2, p3, p0)
            & _same_side(p2, p3, p0, p1) & _same_side(p3, p0, p1, p2))


def _rotmat(axis):
    """The rotation by 120 degrees about ``axis`` (``rotmat``)."""
    u = axis / _norm(axis)
    s, c = 0.86602540378, -0.5
    u1, u2, u3 = u
    return jnp.array([
        [c + u1*u1*(1 - c), u1*u2*(1 - c) - u3*s, u1*u3*(1 - c) + u2*s],
        [u2*u1*(1 - c) + u3*s, c + u2*u2*(1 - c), u2*u3*(1 - c) - u1*s],
        [u1*u3*(1 - c) - u2*s, u2*u3*(1 - c) + u1*s, c + u3*u3*(1 - c)]])


def _ray_triangle(v1, v2, v3, v4, v5):
    """Whether the ray v1 v2 crosses triangle v3 v4 v5 (``rayTriangle`` != 0)."""
    d12, d13, d14, d15 = v2 - v1, v3 - v1, v4 - v1, v5 - v1
    vol = jnp.stack([_det3(d13, d14, d12), _det3(d14, d15, d12), _det3(d15, d13, d12)])
    return jnp.all(vol >= 0) | jnp.all(vol <= 0)


# --------------------------------------------------------------------------------------------
# multiple contacts: the touching features clipped against each other (``mjc_multicontact``)

# box faces (``boxFace``): corner signs of the 4 corners of faces +x, -x, +y, -y, +z, -z
_BOX_FACES = np.array([
    [[1, 1, 1], [1, 1, -1], [1, -1, -1], [1, -1, 1]],
    [[-1, 1, -1], [-1, 1, 1], [-1, -1, 1], [-1, -1, -1]],
    [[-1, 1, -1], [1, 1, -1], [1, 1, 1], [-1, 1, 1]],
    [[-1, -1, 1], [1, -1, 1], [1, -1, -1], [-1, -1, -1]],
    [[-1, 1, 1], [1, 1, 1], [1, -1, 1], [-1, -1, 1]],
    [[1, 1, -1], [-1, 1, -1], [-1, -1, -1], [1, -1, -1]]], float)
_CYLINDER_SIDES = 16  # a cylinder's cap as a polygon
_CLIP_T_TOL = 3e-7  # an edge crossing a clipping plane this far beyond its ends still counts
_CLIP_TOL = 1e-10  # halfspace and parallel tolerances of the clipping planes
MULTI_CCD = ("box", "mesh", "cylinder")  # geoms with faces; capsules have an edge


def supports_multiccd(t1, t2):
    """Whether MuJoCo clips the features of a geom pair for more contacts: faces against faces
    or a capsule's edge (``supports_multiccd``)."""
    return ((t1 in MULTI_CCD or t1 == "capsule") and t2 in MULTI_CCD) or (
        t1 in MULTI_CCD and t2 == "capsule")


def _feature(index):
    """(dimension 1-3, indices) of the feature of three vertex indices: a repeated first pair
    takes the third index second (``simplexDim``)."""
    v1, v2, v3 = index
    dim = jnp.where(v1 != v2, jnp.where((v3 == v1) | (v3 == v2), 2, 3), jnp.where(v1 != v3, 2, 1))
    return dim, jnp.where(v1 != v2, index, index.at[1].set(v3))


def _corner(o, i):
    """World position of box corner i (bit k set: +size[k])."""
    return _world(o.mat, o.pos, jnp.where((i & jnp.array([1, 2, 4])) != 0, o.size, -o.size))


def _box_normals(o, dim, idx, dirn):
    """Candidate face normals (3, 3), face indices and count of a box's feature
    (``boxNormals``): the face shared by its corners, or one within ``FACE_TOL`` of ``dirn``."""
    bits = (idx[:, None] & jnp.array([1, 2, 4])) != 0  # (3 corners, 3 axes)
    common = lambda b: jnp.all(b, 0).astype(int) - jnp.all(~b, 0).astype(int)
    s3, s2 = common(bits), common(bits[:2])

    def axes(signs):
        order = jnp.argsort(signs == 0, stable=True)  # the nonzero axes first
        normals = (o.mat[:, order] * signs[order]).T
        return normals, 2 * order + (signs[order] < 0), jnp.sum(signs != 0)

    ln = _local(o.mat, dirn)
    ln = ln * (1 / jnp.sqrt(_dot(ln, ln)))
    i, any_ = _first(jnp.stack([ln[0], -ln[0], ln[1], -ln[1], ln[2], -ln[2]]) > FACE_TOL)
    near = (jnp.zeros((3, 3), o.mat.dtype).at[0].set(o.mat[:, i // 2] * jnp.where(
        i % 2 == 0, 1.0, -1.0)), jnp.zeros(3, int).at[0].set(i), jnp.where(any_, 1, 0))
    tri, edge = axes(s3), axes(s2)
    corner = axes(jnp.where(bits[0], 1, -1))
    return _where(dim == 3, _where(tri[2] == 1, tri, near),
                  _where(dim == 2, _where((edge[2] == 1) | (edge[2] == 2), edge, near), corner))


def _mesh_normals(o, dim, idx):
    """Candidate polygon normals (D, 3), polygon indices and count of a mesh's feature
    (``meshNormals``): the polygon of 3 vertices, the (up to 2) of an edge, those of a
    vertex."""
    pm = o.vert_polygons
    a, b, c = pm[idx[0]], pm[idx[1]], pm[idx[2]]
    d = a.shape[0]
    in_b = jnp.any(a[:, None] == b[None, :], 1) & (a >= 0)
    e = a[jnp.nonzero(in_b, size=2, fill_value=0)[0]]
    ne = jnp.minimum(jnp.sum(in_b), 2)
    f, any_f = _first(jnp.any(e[:, None] == c[None, :], 1) & (jnp.arange(2) < ne))
    ids = jnp.where(dim == 3, jnp.zeros(d, int).at[0].set(e[f]),
                    jnp.where(dim == 2, jnp.zeros(d, int).at[:2].set(e), a))
    ids = jnp.maximum(ids, 0)
    count = jnp.where(dim == 3, jnp.where((ne > 0) & any_f, 1, 0),
                      jnp.where(dim == 2, ne, jnp.sum(a >= 0)))
    return _rot(o.mat, o.polygon_normals[ids]), ids, count


def _face_normals(kind, o, dim, idx, dirn):
    """Candidate face normals, face indices and count of a geom's feature: box faces, mesh
    polygons, a cylinder's cap (a feature on one cap), none for a capsule."""
    if kind == "box":
        return _box_normals(o, dim, idx, dirn)
    if kind == "mesh":
        return _mesh_normals(o, dim, idx)
    zero = jnp.zeros((1, 3), o.mat.dtype)
    if kind == "cylinder":
        cap = (o.mat[:, 2] * jnp.where(idx[0] != 0, -1.0, 1.0))[None]
        return cap, idx[:1], jnp.where(dim == 1, 1, 0)
    return zero, jnp.zeros(1, int), jnp.asarray(0)


def _edge_normals(kind, o, dim, idx):
    """Candidate edge directions (K, 3) from the feature's first point, their far ends, the
    first point and count (``boxEdgeNormals``, ``meshEdgeNormals``; a cylinder's or capsule's
    axis)."""
    dt = o.mat.dtype
    if kind in ("cylinder", "capsule"):
        count = jnp.where(dim <= 2, 1, 0) if kind == "cylinder" else jnp.asarray(1)
        zero = jnp.zeros(3, dt)
        return o.mat[:, 2][None], zero[None], zero, count
    if kind == "box":
        v1, v2 = _corner(o, idx[0]), _corner(o, idx[1])
        local = jnp.where((idx[0] & jnp.array([1, 2, 4])) != 0, o.size, -o.size)
        ends = _world(o.mat, o.pos, local * (1 - 2 * jnp.eye(3, dtype=dt)))
        count1 = 3
    else:
        v1 = _world(o.mat, o.pos, o.vert[idx[0]])
        v2 = _world(o.mat, o.pos, o.vert[idx[1]])
        polys = o.vert_polygons[idx[0]]  # the vertex before idx[0] in each of its polygons
        verts = o.polygons[jnp.maximum(polys, 0)]  # (D, M)
        nvert = jnp.sum(verts >= 0, 1)
        j = jnp.argmax(verts == idx[0], 1)
        prev = jnp.take_along_axis(verts, jnp.where(j == 0, nvert - 1, j - 1)[:, None], 1)[:, 0]
        ends = _world(o.mat, o.pos, o.vert[jnp.maximum(prev, 0)])
        count1 = jnp.sum(polys >= 0)
    ends = jnp.where(dim == 2, ends.at[0].set(v2), ends)
    count = jnp.where(dim == 2, 1, jnp.where(dim == 1, count1, 0))
    return _normalize3(ends - v1), ends, v1, count


def _face(kind, o, idx, size):
    """The vertices (size, 3) of face ``idx`` of a box, mesh (a polygon's vertices in reverse)
    or cylinder (cap 0 top, 1 bottom, a 16-gon) and their count (``boxFace``, ``meshFace``,
    ``cylinderFace``)."""
    dt = o.mat.dtype
    if kind == "box":
        pts = _world(o.mat, o.pos, jnp.asarray(_BOX_FACES, dt)[idx] * o.size)
        count = 4
    elif kind == "cylinder":
        sgn = jnp.where(idx != 0, -1.0, 1.0)
        center = o.mat[:, 2] * (sgn * o.size[1]) + o.pos
        col0, col1 = o.mat[:, 0] * o.size[0], o.mat[:, 1] * (o.size[0] * sgn)
        ang = np.arange(_CYLINDER_SIDES) * np.pi / 8
        pts = (col0 * jnp.asarray(np.cos(ang), dt)[:, None]
               - col1 * jnp.asarray(np.sin(ang), dt)[:, None] + center)
        count = _CYLINDER_SIDES
    else:
        poly = o.polygons[idx]
        count = jnp.sum(poly >= 0)
        m = poly.shape[0]
        rev = poly[jnp.clip(count - 1 - jnp.arange(m), 0, m - 1)]
        pts = _world(o.mat, o.pos, o.vert[jnp.maximum(rev, 0)])
    return jnp.zeros((size, 3), dt).at[:pts.shape[0]].set(pts), jnp.asarray(count)


def _face_size(kind, o):
    return {"box": 4, "cylinder": _CYLINDER_SIDES, "capsule": 2}.get(
        kind, o.polygons.shape[1] if kind == "mesh" else 2)


def _edge_segment(kind, o, other_normal, v, end):
    """The edge of a geom's edge contact (2 points) and whether it exists: the cylinder side
    line or the capsule surface line facing the other geom's face (normal ``other_normal``),
    else v to ``end``."""
    axis, h, r = o.mat[:, 2], o.size[1], o.size[0]
    if kind == "cylinder":
        proj = other_normal - _dot(other_normal, axis) * axis
        n = _norm(proj)
        center = o.pos - (r / jnp.where(n < MINVAL, 1.0, n)) * proj
        return jnp.stack([center - h * axis, center + h * axis]), n >= MINVAL
    if kind == "capsule":
        center = o.pos - r * other_normal
        return jnp.stack([center - h * axis, center + h * axis]), jnp.asarray(True)
    return jnp.stack([v, end]), jnp.asarray(True)


def _aligned_faces(n1, c1, n2, c2, dirn):
    """(i, j, found): the most opposed pair of face normals, n1[i] against ``dirn`` and n2[j]
    along it (each beyond ``EDGE_TOL`` |dirn|), opposed beyond ``FACE_TOL``
    (``alignedFaces``)."""
    tol = EDGE_TOL * _norm(dirn)
    ok1 = (jnp.arange(n1.shape[0]) < c1) & (_dot(n1, dirn) < -tol)
    ok2 = (jnp.arange(n2.shape[0]) < c2) & (_dot(n2, dirn) > tol)
    d = _dot(n1[:, None], n2[None])
    d = jnp.where(ok1[:, None] & ok2[None] & (d < -FACE_TOL), d, jnp.inf).reshape(-1)
    k = jnp.argmin(d)  # the first of equals in MuJoCo's loop order
    return k // n2.shape[0], k % n2.shape[0], d[k] < jnp.inf


def _aligned_face_edge(edges, ce, faces, cf, dirn):
    """(edge j, face i, found): the face most along ``dirn`` (beyond ``FACE_TOL`` |dirn|) that
    has an edge perpendicular to it within ``EDGE_TOL``, and its first such edge
    (``alignedFaceEdge``)."""
    d = _dot(faces, dirn)
    perp = (jnp.abs(_dot(edges[None], faces[:, None])) < EDGE_TOL) & (
        jnp.arange(edges.shape[0]) < ce)[None]
    ok = (jnp.arange(faces.shape[0]) < cf) & jnp.any(perp, 1) & (
        d > jnp.maximum(FACE_TOL * _norm(dirn), MINVAL))
    # MuJoCo's scan keeps raising the bar: the first face of the largest d
    i = jnp.argmax(jnp.where(ok, d, -jnp.inf))
    return jnp.argmax(perp[i]), i, jnp.any(ok)


def _plane_normals(face, nface, n):
    """Per edge of a polygon (points ``face``, ``nface`` of them): the normal of the plane
    through the edge along n, unnormalized, and its offset (``planeNormal``)."""
    idx = jnp.arange(face.shape[0])
    nxt = face[jnp.where(idx == nface - 1, 0, (idx + 1) % face.shape[0])]
    pn = _cross(nxt - face, face + n - face)
    return pn, _dot(pn, face)


def _witness(v, p, n, wdir):
    """Witness points of a clipped point v on the face through p with normal n, and their
    distance along ``wdir`` (``witnessOnFace``)."""
    w1 = v - _dot(v - p, n)[..., None] * n
    dist = _dot(w1 - v, wdir)
    return w1, w1 - dist[..., None] * wdir, dist


def _area4(a, b, c, d):
    return 0.5 * _norm(_cross(a - c, b - d))


def _polygon_quad(poly, npoly):
    """Indices (4,) of a largest quadrilateral of the convex polygon (npoly > 4 points),
    (``polygonQuad``: for each a, grow d, then c, then b while the area grows)."""
    area = lambda i: _area4(poly[i[0]], poly[i[1]], poly[i[2]], poly[i[3]])
    nxt = lambda x: (x + 1) % jnp.maximum(npoly, 1)

    def body(s):
        st, abcd, res, m = s
        a, b, c, d = abcd
        # st 0: a new a (keep a, b, c, d distinct); 1: grow d; 2: grow c; 3: grow b
        b2 = jnp.where(b == a, nxt(b), b)
        c2 = jnp.where((b == a) & (c == b2), nxt(c), c)
        d2 = jnp.where((b == a) & (c == b2) & (d == c2), nxt(d), d)
        trial = jnp.stack([jnp.stack([a, b, c, nxt(d)]), jnp.stack([a, b, nxt(c), d]),
                           jnp.stack([a, nxt(b), c, d])])[jnp.clip(st - 1, 0, 2)]
        blocked = jnp.stack([nxt(d) == a, nxt(c) == d, nxt(b) == c])[jnp.clip(st - 1, 0, 2)]
        m_next = area(trial)
        better = (st > 0) & ~blocked & (m_next > m)
        abcd = jnp.where(st == 0, jnp.stack([a, b2, c2, d2]), jnp.where(better, trial, abcd))
        new_st = jnp.where(st == 0, 1, jnp.where(better, jnp.where(st == 1, 2, st),
                                                 jnp.where(st == 1, 0, jnp.where(st == 2, 3, 1))))
        # a grows where growing d stops
        abcd = jnp.where((st == 1) & ~better, abcd.at[0].add(1), abcd)
        new_st = jnp.where((st == 1) & ~better & (a + 1 >= npoly), 4, new_st)
        return new_st, abcd, jnp.where(better, trial, res), jnp.where(better, m_next, m)

    init = (jnp.where(npoly > 4, 0, 4), jnp.arange(4), jnp.arange(4), area(jnp.arange(4)))
    return lax.while_loop(lambda s: s[0] < 4, body, init)[2]


def _polygon_clip(face1, n1, face2, n2, n, wdir, margin):
    """Polygon face2 (n2 points) clipped by the prism of polygon face1 (n1 >= 3 points,
    normal n), points beyond ``margin`` above face1 pruned, more than 4 reduced to a largest
    quadrilateral (``polygonClip``): (count, witness points on face1's and face2's side (4, 3),
    distances (4,))."""
    cap = face1.shape[0] + face2.shape[0]
    pn, pd = _plane_normals(face1, n1, n)

    def clip(e, s):
        poly, npoly = s
        i = jnp.arange(cap)
        p, q = poly, poly[jnp.where(i < npoly - 1, i + 1, 0)]
        in1 = _dot(p - face1[e], pn[e]) > -_CLIP_TOL
        in2 = _dot(q - face1[e], pn[e]) > -_CLIP_TOL
        live = i < npoly
        den = _dot(pn[e], q - p)
        t = jnp.where(jnp.abs(den) < _CLIP_TOL, jnp.inf,
                      (pd[e] - _dot(pn[e], p)) / jnp.where(jnp.abs(den) < _CLIP_TOL, 1.0, den))
        hit = (t > -_CLIP_T_TOL) & (t < 1 + _CLIP_T_TOL)
        t = jnp.clip(t, 0.0, 1.0)
        cross_ = live & (in1 != in2) & hit & ((in1 & (t > 0)) | (in2 & (t < 1)))
        keep_q = live & in2  # Q where PQ ends inside
        counts = cross_.astype(int) + keep_q
        start = jnp.cumsum(counts) - counts
        out = jnp.zeros_like(poly)
        out = out.at[jnp.where(cross_, start, cap)].set(p + t[:, None] * (q - p), mode="drop")
        out = out.at[jnp.where(keep_q, start + cross_, cap)].set(q, mode="drop")
        return _where(e < n1, (out, jnp.minimum(jnp.sum(counts), cap)), s)

    poly = jnp.zeros((cap, 3), face2.dtype).at[:face2.shape[0]].set(face2)
    poly, npoly = lax.fori_loop(0, face1.shape[0], clip, (poly, n2))
    below = (jnp.arange(cap) < npoly) & (_dot(poly - face1[0], n) <= margin)
    poly, npoly = poly[jnp.nonzero(below, size=cap, fill_value=0)[0]], jnp.sum(below)
    pick = jnp.where(npoly > 4, _polygon_quad(poly, npoly), jnp.arange(4))
    w1, w2, dist = _witness(poly[pick], face1[0], n, wdir)
    return jnp.where(n1 >= 3, jnp.minimum(npoly, 4), 0), w1, w2, dist


def _edge_clip(face1, n1, edge, n, wdir, margin):
    """The segment ``edge`` (2 points) clipped by the prism of polygon face1 (n1 >= 3 points,
    normal n), ends beyond ``margin`` above face1 pruned, coincident ends merged
    (``edgeClip``): (count, witness points (4, 3) twice, distances (4,))."""
    pn, _ = _plane_normals(face1, n1, n)
    p0, p1 = edge[0], edge[1]
    span = p1 - p0

    def clip(e, s):
        p0, p1, out = s
        d0, d1 = _dot(p0 - face1[e], pn[e]), _dot(p1 - face1[e], pn[e])
        in0, in1 = d0 > -_CLIP_TOL, d1 > -_CLIP_TOL
        den = d0 - d1
        pt = p0 + jnp.clip(d0 / jnp.where(den != 0, den, 1.0), 0.0, 1.0) * (p1 - p0)
        cut = (in0 != in1) & (den != 0)
        p0n = jnp.where(cut & ~in0, pt, p0)
        p1n = jnp.where(cut & in0, pt, p1)
        return _where(e < n1, (p0n, p1n, out | (~in0 & ~in1)), s)

    p0, p1, out = lax.fori_loop(0, face1.shape[0], clip, (p0, p1, jnp.asarray(False)))
    f0 = face1[0]
    keep0 = _dot(p0 - f0, n) <= margin
    scale2 = jnp.maximum(_dot(span, span), jnp.maximum(_dot(p0, p0), _dot(p1, p1)))
    same = _dot(p1 - p0, p1 - p0) <= 1e-12 * scale2
    keep1 = (_dot(p1 - f0, n) <= margin) & ~(keep0 & same)
    pts = jnp.stack([jnp.where(keep0, p0, p1), p1, p1, p1])
    w1, w2, dist = _witness(pts, f0, n, wdir)
    count = jnp.where((n1 < 3) | out, 0, keep0.astype(int) + keep1)
    return count, w1, w2, dist


def _multicontact(t1, t2, o1, o2, index1, index2, x1, x2):
    """Contacts of the features (vertex indices (3,) per geom) of a CCD contact with witness
    points x1, x2: a face of each geom facing the other, or an edge facing a face, clipped
    against each other (``mjc_multicontact``, MuJoCo 4.2; MuJoCo Warp's port reads the same).
    Returns (count, 0: keep the CCD contact; witness points (4, 3) on geom 1 and 2; distances
    (4,))."""
    nface1, idx1 = _feature(index1)
    nface2, idx2 = _feature(index2)
    dirn = x2 - x1
    n1, ids1, nn1 = _face_normals(t1, o1, nface1, idx1, -dirn)
    n2, ids2, nn2 = _face_normals(t2, o2, nface2, idx2, dirn)
    fi, fj, face_face = _aligned_faces(n1, nn1, n2, nn2, dirn)

    # else an edge of one geom on a face of the other: the smaller feature's edges first
    e1, end1, v1, ne1 = _edge_normals(t1, o1, nface1, idx1)
    e2, end2, v2, ne2 = _edge_normals(t2, o2, nface2, idx2)
    a_j, a_i, a_ok = _aligned_face_edge(e1, ne1, n2, nn2, dirn)
    b_j, b_i, b_ok = _aligned_face_edge(e2, ne2, n1, nn1, -dirn)
    a_ok = a_ok & (nface1 < 3) & (nn2 > 0)
    b_ok = b_ok & (nface2 < 3) & (nn1 > 0)
    geom2_first = ((nface2 < nface1) | (nn2 == 0)) & (nface2 < 3) & (nn1 > 0)
    edge1 = ~face_face & jnp.where(geom2_first, ~b_ok & a_ok, a_ok)
    edge2 = ~face_face & jnp.where(geom2_first, b_ok, ~a_ok & b_ok)
    i = jnp.where(edge1, a_j, jnp.where(edge2, b_j, fi))  # an edge, or geom 1's face
    j = jnp.where(edge1, a_i, jnp.where(edge2, b_i, fj))  # the other geom's face

    size = max(_face_size(t1, o1), _face_size(t2, o2), 2)
    none = (jnp.zeros((size, 3), x1.dtype), jnp.asarray(0))  # a capsule has no face
    face1, nf1 = none if t1 == "capsule" else _face(t1, o1, ids1[jnp.where(edge2, j, i)], size)
    face2, nf2 = none if t2 == "capsule" else _face(t2, o2, ids2[j], size)
    seg1, ok1 = _edge_segment(t1, o1, n2[j], v1, end1[jnp.minimum(i, end1.shape[0] - 1)])
    seg2, ok2 = _edge_segment(t2, o2, n1[j], v2, end2[jnp.minimum(i, end2.shape[0] - 1)])
    face1 = jnp.where(edge1, jnp.zeros_like(face1).at[:2].set(seg1), face1)
    face2 = jnp.where(edge2, jnp.zeros_like(face2).at[:2].set(seg2), face2)
    nf1, nf2 = jnp.where(edge1, 2, nf1), jnp.where(edge2, 2, nf2)

    # clip the edge by the face, or face 2 by face 1; the witness points on each side
    margin1, margin2 = 0.5 * o1.margin, 0.5 * o2.margin
    margin = margin1 + margin2
    clipper, nclipper = jnp.where(edge1, face2, face1), jnp.where(edge1, nf2, nf1)
    clipped, nclipped = jnp.where(edge1, face1, face2), jnp.where(edge1, nf1, nf2)
    n = jnp.where(edge1, n2[j], jnp.where(edge2, n1[j], n1[i]))
    wdir = jnp.where(edge1, -n2[j], jnp.where(edge2, -n1[j], n2[j]))
    normal = jnp.where(edge1, -n2[j], jnp.where(edge2, n1[j], -n2[j]))
    pc = _polygon_clip(clipper, nclipper, clipped, nclipped, n, wdir, margin)
    ec = _edge_clip(clipper, nclipper, clipped[:2], n, wdir, margin)
    count, w1, w2, dist = _where(nclipped == 2, ec, pc)
    w1, w2 = jnp.where(edge1, w2, w1), jnp.where(edge1, w1, w2)
    w1 = jnp.where(margin1 != 0, w1 + margin1 * normal, w1)
    w2 = jnp.where(margin2 != 0, w2 - margin2 * normal, w2)
    ok = (nface1 > 0) & (nface2 > 0) & (face_face | edge1 | edge2) & jnp.where(
        edge1, ok1, True) & jnp.where(edge2, ok2, True)
    return jnp.where(ok, count, 0), w1, w2, dist - margin


# --------------------------------------------------------------------------------------------
# the CCD of one pair of geom types


# the initial polytopes' faces and adjacent faces (per edge) in MuJoCo's order: polytope2's
# on the segment's ends 0, 1 and supports 2-4; polytope3's on the triangle 0-2 and supports 3
# (below) and 4 (above); polytope4's (two unused faces after them)
_P2_FACES = np.array([[0, 2, 3], [0, 4, 2], [0, 3, 4], [1, 3, 2], [1, 2, 4], [1, 4, 3]])
_P3_FACES = np.array([[4, 0, 1], [4, 2, 0], [4, 1, 2], [3, 1, 0], [3, 0, 2], [3, 2, 1]])
_P_ADJ = np.array([[1, 3, 2], [2, 4, 0], [0, 5, 1], [5, 0, 4], [3, 1, 5], [4, 2, 3]])
_P4_FACES = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [3, 2, 1], [0, 1, 2], [0, 1, 2]])
_P4_ADJ = np.array([[1, 3, 2], [2, 3, 0], [0, 3, 1], [2, 0, 1], [0, 0, 0], [0, 0, 0]])


class _Ccd:
    """MuJoCo's ``mjc_ccd`` (nativeccd) for geoms of the static types ``t1``, ``t2``.

    The support caches (``cache``: the last support vertex of each geom) run through every
    step in MuJoCo's order, as its ``mjCCDObj``s carry them from one support call to the
    next."""

    def __init__(self, t1, t2, dtype, iterations, tolerance):
        self.t1, self.t2 = t1, t2
        self.kmax, self.tol = iterations, tolerance
        single = jnp.dtype(dtype) == jnp.float32
        self.big = float(jnp.finfo(dtype).max)  # mjMAX_LIMIT
        # MuJoCo's single-precision limits where jaxdyn runs in float32
        self.mindist2 = 1e-10 if single else MINVAL2
        self.mindist4 = 1e-17 if single else MINVAL2
        self.minepatol = 1e-7 if single else MINVAL
        self.nv, self.nf = 5 + iterations, 6 * iterations

    # -- supports

    def vertex(self, kinds, o1, o2, d, dneg, cache):
        """(the Minkowski vertex along d, the new caches) (``support``): S1(d) - S2(-d), each
        inflated by half its margin."""
        p1, i1, c1 = _support(kinds[0], o1, d, cache[0])
        p2, i2, c2 = _support(kinds[1], o2, dneg, cache[1])
        p1 = jnp.where(o1.margin > 0, p1 + d * (0.5 * o1.margin), p1)
        p2 = jnp.where(o2.margin > 0, p2 + dneg * (0.5 * o2.margin), p2)
        return _Vertex(p1 - p2, p1, p2, i1, i2), (c1, c2)

    def gjk_vertex(self, kinds, o1, o2, x_k, x_norm, cache):
        """The vertex along -x_k (``gjkSupport``)."""
        dneg = x_k * jnp.where(x_norm > 0, 1 / jnp.where(x_norm > 0, x_norm, 1.0), 0.0)
        return self.vertex(kinds, o1, o2, dneg * -1, dneg, cache)

    def epa_vertex(self, o1, o2, d, dnorm, cache):
        """The vertex along d / dnorm, along x where dnorm is tiny (``epaSupport``)."""
        ok = dnorm > MINVAL
        x_axis = jnp.zeros(3, d.dtype).at[0].set(1.0)
        dirn = jnp.where(ok, d / jnp.where(ok, dnorm, 1.0), x_axis)
        return self.vertex((self.t1, self.t2), o1, o2, dirn, dirn * -1, cache)

    def epa_vertices(self, o1, o2, dirs, cache):
        """(the vertices along each of ``dirs`` (K, 3), in order, as _Vertex (K,); caches):
        one traced support, looped (the caches run from one to the next)."""
        def one(cache, d):
            v, cache = self.epa_vertex(o1, o2, d, _norm(d), cache)
            return cache, v

        cache, verts = lax.scan(one, cache, dirs)
        return verts, cache

    def discrete(self, kinds, o1, o2):
        """Both geoms polytopes (boxes, meshes) without margin: finite convergence."""
        return ((kinds[0] in DISCRETE) and (kinds[1] in DISCRETE)) & (o1.margin == 0) & (
            o2.margin == 0)

    # -- GJK

    def gjk(self, kinds, o1, o2, cache, cutoff, distance):
        """MuJoCo's ``gjk`` from the geom centres: the distance up to ``cutoff`` (where
        ``distance``), else an intersection test (stops once a support point proves
        separation). MuJoCo 4.2 runs it to a tetrahedron about the origin (no
        ``gjkIntersect``). Returns (separated, dist, nsimplex, simplex (_Vertex (4,)), x1, x2,
        caches)."""
        tol, kmax = self.tol, self.kmax
        discrete = self.discrete(kinds, o1, o2)
        eps = jnp.where(discrete, 0.0, 0.5 * tol * tol)
        min_norm = jnp.where(discrete, MINVAL, tol)
        x1, x2 = o1.pos, o2.pos
        x_k = x1 - x2
        dt = x_k.dtype
        i4 = jnp.full(4, -1)
        empty = _Vertex(jnp.zeros((4, 3), dt), jnp.zeros((4, 3), dt), jnp.zeros((4, 3), dt),
                        i4, i4)
        # done 0: running, 1: converged (witness points follow), 2: separated
        state = dict(done=jnp.asarray(0), k=jnp.asarray(0), n=jnp.asarray(0), simplex=empty,
                     lam=jnp.zeros(4, dt).at[0].set(1.0), x_k=x_k, x_norm=_norm(x_k),
                     x_norm_prev=jnp.zeros((), dt), cache=cache)

        def body(s):
            n = s["n"]
            stop = (s["x_norm"] < min_norm) | (jnp.abs(s["x_norm_prev"] - s["x_norm"]) < MINVAL)
            v, new_cache = self.gjk_vertex(kinds, o1, o2, s["x_k"], s["x_norm"], s["cache"])
            gap = _dot(s["x_k"], s["x_k"] - v.vert) < eps
            lower = _dot(s["x_k"], v.vert)
            sep = (lower > 0) & (~distance | (lower >= cutoff * s["x_norm"]))

            # the distance subalgorithm; drop the vertices of zero weight
            base = _where_row(jnp.arange(4) == n, v, s["simplex"])
            lam = _subdistance(n + 1, base.vert)
            keep = lam != 0
            n2 = jnp.sum(keep)
            lam, simplex = _compact((lam, base), keep)
            x_k2 = _lincomb(lam, simplex.vert)
            moved = {**s, "simplex": simplex, "lam": lam, "n": n2, "x_k": x_k2,
                     "x_norm_prev": s["x_norm"], "x_norm": _norm(x_k2), "cache": new_cache,
                     "done": jnp.where(n2 == 4, 1, 0), "k": s["k"] + 1}
            out = _where(sep | (n2 < 1), {**s, "done": jnp.asarray(2), "cache": new_cache}, moved)
            out = _where(gap, {**s, "done": jnp.asarray(1), "cache": new_cache}, out)
            return _where(stop, {**s, "done": jnp.asarray(1)}, out)

        s = lax.while_loop(lambda s: (s["done"] == 0) & (s["k"] < kmax), body, state)
        n, lam = s["n"], s["lam"]
        w1 = jnp.where(n > 0, _lincomb(lam, s["simplex"].vert1), x1)
        w2 = jnp.where(n > 0, _lincomb(lam, s["simplex"].vert2), x2)
        tmp, final_cache = self.gjk_vertex(kinds, o1, o2, s["x_k"], s["x_norm"], s["cache"])
        sep = _dot(s["x_k"], tmp.vert) > 0
        final = (sep, jnp.where((n == 4) & ~sep, 0.0, s["x_norm"]), n, s["simplex"], w1, w2,
                 final_cache)
        separated = (jnp.asarray(True), jnp.asarray(self.big, dt), jnp.asarray(0), empty, x1, x2,
                     s["cache"])
        return _where(s["done"] == 2, separated, final)

    # -- EPA

    def empty_poly(self, dt):
        nv, nf = self.nv, self.nf
        i = jnp.full(nv, -1)
        return _Poly(_Vertex(jnp.zeros((nv, 3), dt), jnp.zeros((nv, 3), dt),
                             jnp.zeros((nv, 3), dt), i, i), jnp.asarray(0),
                     jnp.zeros((nf, 3), int), jnp.zeros((nf, 3), int), jnp.zeros((nf, 3), dt),
                     jnp.zeros(nf, dt), jnp.full(nf, -1), jnp.asarray(0), jnp.zeros(nf, int),
                     jnp.asarray(0), jnp.zeros(3, dt))

    def new_poly(self, verts, center, faces, adj, nface):
        """The polytope of vertices ``verts`` (a list of _Vertex) with the first ``nface`` of
        faces (6, 3) and their adjacencies, all in the map (``attachFace``); and each face's
        squared distance (0 where its projection failed)."""
        n = len(verts)
        pt = self.empty_poly(center.dtype)
        stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *verts)
        vert = jax.tree_util.tree_map(lambda x, y: x.at[:n].set(y), pt.vert, stacked)
        fv, d2 = _face_data(stacked.vert, center, faces[:, 0], faces[:, 1], faces[:, 2])
        live = jnp.arange(6) < nface
        pt = pt._replace(
            vert=vert, nverts=jnp.asarray(n), center=center,
            fverts=pt.fverts.at[:6].set(faces), adj=pt.adj.at[:6].set(adj),
            fv=pt.fv.at[:6].set(fv), dist2=pt.dist2.at[:6].set(d2),
            findex=pt.findex.at[:6].set(jnp.where(live, jnp.arange(6), -1)),
            nfaces=jnp.asarray(nface), fmap=pt.fmap.at[:6].set(jnp.arange(6)),
            nmap=jnp.asarray(nface))
        return pt, stacked, d2

    def insert(self, pt, v):
        return pt._replace(vert=_put(pt.vert, pt.nverts, v), nverts=pt.nverts + 1)

    def polytope3(self, o1, o2, tri, cache):
        """The double tetrahedron on a triangle (``polytope3``): (polytope, status, caches)."""
        v1, v2, v3 = tri.vert
        n = _cross(v2 - v1, v3 - v1)
        n_norm = _norm(n)
        sups, cache4 = self.epa_vertices(o1, o2, jnp.stack([n * -1, n]), cache)
        v5, v4 = _take(sups, 0), _take(sups, 1)
        verts = [_take(tri, 0), _take(tri, 1), _take(tri, 2), v5, v4]  # v5 at index 3, v4 at 4
        pt, _, dist2 = self.new_poly(verts, (v1 + v2 + v3) * (1.0 / 3.0), _P3_FACES, _P_ADJ, 6)
        bad_normal = n_norm < MINVAL  # MuJoCo returns before the supports
        status = jnp.where(bad_normal, 3, jnp.where(
            _tri_point_intersect(v1, v2, v3, v4.vert), 4, jnp.where(
                _tri_point_intersect(v1, v2, v3, v5.vert), 5, jnp.where(
                    jnp.any(dist2 < self.mindist2), 7, 0))))
        return pt, status, _where(bad_normal, cache, cache4)

    def polytope(self, o1, o2, nsimplex, sim, cache):
        """The initial polytope of GJK's simplex, its status (0: EPA can run) and caches: the
        hexahedron about a segment (``polytope2``, with three supports about it), the
        tetrahedron (``polytope4``), or the double tetrahedron on a triangle (``polytope3``),
        which the other two fall back to where the origin is on one of their faces."""
        two, four = nsimplex == 2, nsimplex == 4
        p = sim.vert
        diff = p[1] - p[0]
        e = (jnp.arange(3) == jnp.argmin(jnp.abs(diff))).astype(p.dtype)
        d1 = _cross(e, diff)
        rot = _rotmat(diff)
        d2 = _rot(rot, d1)
        d3 = _rot(rot, d2)
        sups, c = self.epa_vertices(o1, o2, jnp.stack([d1, d2, d3]), cache)
        sups = [_take(sups, i) for i in range(3)]
        cache_a = _where(two, c, cache)
        s = [_take(sim, i) for i in range(4)]
        verts = [s[0], s[1], _where(two, sups[0], s[2]), _where(two, sups[1], s[3]), sups[2]]
        center = jnp.where(two, (p[0] + p[1]) * 0.5, (p[0] + p[1] + p[2] + p[3]) * 0.25)
        faces, adj = jnp.where(two, _P2_FACES, _P4_FACES), jnp.where(two, _P_ADJ, _P4_ADJ)
        nface = jnp.where(two, 6, 4)
        pt_a, stacked, dist2 = self.new_poly(verts, center, faces, adj, nface)
        pt_a = pt_a._replace(nverts=jnp.where(two, 5, 4))  # a tetrahedron has no supports
        q = stacked.vert
        status_a = jnp.where(two, jnp.where(_ray_triangle(q[0], q[1], q[2], q[3], q[4]), 0, 2),
                             jnp.where(_test_tetra(p[0], p[1], p[2], p[3]), 0, 9))
        bad = (dist2 < jnp.where(two, self.mindist2, self.mindist4)) & (jnp.arange(6) < nface)
        k, any_bad = _first(bad)
        fallback = (two | four) & any_bad
        tri = _where(fallback, _take(stacked, faces[k]), _take(sim, jnp.arange(3)))
        pt3, st3, cache3 = self.polytope3(o1, o2, tri, cache_a)
        use3 = fallback | (nsimplex == 3)
        return (_where(use3, pt3, pt_a), jnp.where(use3, st3, status_a),
                _where(use3, cache3, cache_a))

    def delete(self, m, f, cond=True):
        """The map ``m`` (findex, fmap, nmap) without face f where ``cond`` (``deleteFace``):
        the map's last face takes its place."""
        findex, fmap, nmap = m
        idx = findex[f]
        inmap = cond & (idx >= 0)
        last = fmap[nmap - 1]
        fmap = fmap.at[jnp.where(inmap, idx, self.nf)].set(last, mode="drop")
        findex = findex.at[jnp.where(inmap, last, self.nf)].set(idx, mode="drop")
        findex = findex.at[jnp.where(cond, f, self.nf)].set(-2, mode="drop")
        return findex, fmap, jnp.where(inmap, nmap - 1, nmap)

    def horizon(self, pt, face, w):
        """Delete the faces visible from w, depth first from ``face`` in MuJoCo's order
        (``horizon``, ``horizonRec`` on an explicit stack); returns (polytope, horizon faces
        (H,), their edges (H,), count). Only the face map changes."""
        nf = self.nf
        stack = jnp.zeros((nf, 3), int).at[0].set(jnp.stack([face, 2, 1]))
        init = (self.delete((pt.findex, pt.fmap, pt.nmap), face), stack, jnp.asarray(1),
                jnp.zeros(HORIZON, int), jnp.zeros(HORIZON, int), jnp.asarray(0))

        def body(s):
            m, stack, depth, hz_face, hz_edge, nedges = s
            top = depth - 1
            f, e, st = stack[top]
            pop = st > jnp.where(top == 0, 3, 2)  # the start face has 3 edges to search
            i = (e + st) % 3
            a = pt.adj[f, i]
            vtx = pt.fverts[f, (i + 1) % 3]
            av = pt.fverts[a]
            a_edge = jnp.where(av[0] == vtx, 0, jnp.where(av[1] == vtx, 1, 2))
            alive = m[0][a] > -2
            visible = _dot(pt.fv[a], w) - pt.dist2[a] > MINVAL
            down = ~pop & alive & visible
            edge = ~pop & alive & ~visible
            stack = stack.at[top, 2].set(st + 1)
            stack = stack.at[jnp.where(down, depth, nf)].set(jnp.stack([a, a_edge, 1]),
                                                             mode="drop")
            m = self.delete(m, a, down)
            slot = jnp.where(edge, nedges, HORIZON)
            hz_face = hz_face.at[slot].set(a, mode="drop")
            hz_edge = hz_edge.at[slot].set(a_edge, mode="drop")
            depth = jnp.where(pop, depth - 1, jnp.where(down, depth + 1, depth))
            return m, stack, depth, hz_face, hz_edge, nedges + edge

        m, _, _, hz_face, hz_edge, nedges = lax.while_loop(lambda s: s[2] > 0, body, init)
        findex, fmap, nmap = m
        return pt._replace(findex=findex, fmap=fmap, nmap=nmap), hz_face, hz_edge, nedges

    def attach(self, pt, wi, hz_face, hz_edge, nedges, lower2, upper2):
        """``pt`` with a face from w to each horizon edge, in order, those within the depth
        bounds in the map; and whether a face's projection failed."""
        i = jnp.arange(HORIZON)
        live = i < nedges
        base = pt.nfaces
        cur = base + i
        nxt = base + (i + 1) % jnp.maximum(nedges, 1)
        prv = jnp.where(i == 0, base + nedges - 1, cur - 1)
        hv = pt.fverts[hz_face]
        v1 = jnp.take_along_axis(hv, hz_edge[:, None], 1)[:, 0]
        v2 = jnp.take_along_axis(hv, ((hz_edge + 1) % 3)[:, None], 1)[:, 0]
        adj = pt.adj.reshape(-1).at[jnp.where(live, hz_face * 3 + hz_edge, 3 * self.nf)].set(
            cur, mode="drop").reshape(-1, 3)
        wv = jnp.full(HORIZON, wi)
        fv, d2 = _face_data(pt.vert.vert, pt.center, wv, v2, v1)
        slot = jnp.where(live, cur, self.nf)
        into = live & (d2 >= lower2) & (d2 <= upper2)
        pos = pt.nmap + jnp.cumsum(into) - 1
        pt = pt._replace(
            fverts=pt.fverts.at[slot].set(jnp.stack([wv, v2, v1], 1), mode="drop"),
            adj=adj.at[slot].set(jnp.stack([prv, hz_face, nxt], 1), mode="drop"),
            fv=pt.fv.at[slot].set(fv, mode="drop"), dist2=pt.dist2.at[slot].set(d2, mode="drop"),
            findex=pt.findex.at[slot].set(jnp.where(into, pos, -1), mode="drop"),
            fmap=pt.fmap.at[jnp.where(into, pos, self.nf)].set(cur, mode="drop"),
            nmap=pt.nmap + jnp.sum(into), nfaces=base + nedges)
        return pt, jnp.any(live & (d2 == 0))

    def epa(self, o1, o2, pt, cache, go):
        """MuJoCo's ``epa`` on the initial polytope ``pt`` where ``go``: (the face of the
        expanded polytope nearest the origin, -1: none; the polytope; caches). MuJoCo 4.2 stops
        once this step's support bound is within the tolerance of the nearest face (the August
        2026 sources: the best bound so far)."""
        discrete = self.discrete((self.t1, self.t2), o1, o2)
        tol = jnp.where(discrete, self.minepatol, self.tol)
        dt = pt.fv.dtype
        big = jnp.asarray(self.big, dt)
        kmax = min(self.kmax, 1000)

        def body(s):
            pt, k, face, upper, upper2, _, cache = s
            pface = face
            cand = jnp.where(jnp.arange(self.nf) < pt.nmap, pt.dist2[pt.fmap], big)
            j = jnp.argmin(cand)
            found = cand[j] < big
            face = jnp.where(found, pt.fmap[j], pface)
            lower2 = jnp.where(found, cand[j], big)
            f = jnp.maximum(face, 0)
            lower = jnp.sqrt(lower2)
            wi = pt.nverts
            w, w_cache = self.epa_vertex(o1, o2, pt.fv[f], lower, cache)
            pt2 = self.insert(pt, w)
            upper_k = _dot(pt.fv[f], w.vert) / lower
            better = upper_k < upper
            upper = jnp.where(better, upper_k, upper)
            upper2 = jnp.where(better, upper_k * upper_k, upper2)
            same = (pt.vert.index1 == w.index1) & (pt.vert.index2 == w.index2)
            repeated = discrete & jnp.any(same & (jnp.arange(self.nv) < pt.nverts))
            pt3, hz_face, hz_edge, nedges = self.horizon(pt2, f, w.vert)
            full = (nedges > self.nf - pt3.nfaces) | (nedges > HORIZON)
            pt4, failed = self.attach(pt3, wi, hz_face, hz_edge, nedges, lower2, upper2)

            # MuJoCo's exits in order: (exit, face returned)
            early = (lower2 > s[4]) | (face < 0)  # before the support
            exits = [
                (early, pface),
                (lower2 <= 0, face),
                (upper_k - lower < tol, jnp.where((k == 0) & (upper < lower - 1e-10), -1, face)),
                (repeated, face),
                (nedges < 3, -1),
                (full, face),
                (failed, -1),
                (pt4.nmap == 0, face),
            ]
            done, out = jnp.asarray(False), face
            for stop, value in reversed(exits):
                out = jnp.where(stop, value, out)
                done = done | stop
            cache = _where(early | (lower2 <= 0), cache, w_cache)
            return pt4, k + 1, out, upper, upper2, done, cache

        init = (pt, jnp.asarray(0), jnp.asarray(-1), big, big, ~go, cache)
        pt, _, face, _, _, _, cache = lax.while_loop(lambda s: ~s[5] & (s[1] < kmax), body,
                                                     init)
        return face, pt, cache

    # -- the collision test

    def ccd(self, o1, o2, cache):
        """``mjc_ccd`` (MuJoCo 4.2): (dist, a contact where negative; witness points x1, x2;
        the contact's features, vertex indices (3,) on each geom; whether they exist;
        caches).

        Spheres and capsules (as a point and a segment) and geoms with a margin (without it)
        are first tested shrunk, by distance; where they stay apart their contact is the
        shrunk one inflated back (features: GJK's simplex), else the full geoms' EPA contact
        (features: EPA's face)."""
        tol = self.tol
        kinds = (self.t1, self.t2)
        shrunk, fm = [], []
        for kind, o in ((self.t1, o1), (self.t2, o2)):
            bare = o._replace(margin=jnp.zeros_like(o.margin))
            if kind in ROUND:  # the core: a sphere or capsule of radius 0
                shrunk.append(bare._replace(size=o.size.at[0].set(0.0)))
                fm.append(o.size[0] + 0.5 * o.margin)
            else:
                shrunk.append(bare)
                fm.append(jnp.where(o.margin > 0, 0.5 * o.margin, 0.0))
        active = (fm[0] + fm[1] > 0) if not (set(kinds) & set(ROUND)) else jnp.asarray(True)

        # both GJK runs as one loop of two (one program): shrunk by distance, then full
        stack = lambda a, b: jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), a, b)
        cutoff = fm[0] + fm[1]
        runs = (stack(shrunk[0], o1), stack(shrunk[1], o2),
                jnp.stack([cutoff, jnp.zeros_like(cutoff)]),
                jnp.array([True, False]), jnp.stack([active, jnp.asarray(True)]))

        def stage(cache, x):
            a, b, cut, distance, on = x
            r = self.gjk(kinds, a, b, cache, cut, distance)
            return _where(on, r[6], cache), r

        _, (gs, gd, gn, gsim, gx1, gx2, gcache) = lax.scan(stage, cache, runs)
        s_dist, s_n, s_sim, c1, c2, s_cache = gd[0], gn[0], _take(gsim, 0), gx1[0], gx2[0], _take(
            gcache, 0)
        shallow = active & (s_dist > tol)
        n = _normalize3(c2 - c1)
        c1 = jnp.where(fm[0] != 0, c1 + n * fm[0], c1)
        c2 = jnp.where(fm[1] != 0, c2 - n * fm[1], c2)
        c_dist = s_dist - (fm[0] + fm[1])
        c_dist = jnp.where(c_dist > 0, self.big, c_dist)  # apart beyond the margin
        pick = jnp.stack([jnp.asarray(0), jnp.where(s_n > 1, 1, 0), jnp.where(s_n > 2, 2, 0)])
        shallow_out = (c_dist, c1, c2, s_sim.index1[pick], s_sim.index2[pick], s_n > 0, s_cache)

        g_sep, g_dist, nsimplex, sim, g_cache = gs[1], gd[1], gn[1], _take(gsim, 1), _take(
            gcache, 1)
        run = (g_dist <= tol) & (nsimplex > 1) & ~g_sep
        pt, status, p_cache = self.polytope(o1, o2, nsimplex, sim, g_cache)
        go = run & (status == 0)
        face, pt, e_cache = self.epa(o1, o2, pt, p_cache, go)
        ok = go & (face >= 0)
        f = jnp.maximum(face, 0)
        fvert = _take(pt.vert, pt.fverts[f])
        lam = _tri_affine(fvert.vert[0], fvert.vert[1], fvert.vert[2], pt.fv[f])
        x1, x2 = _lincomb(lam, fvert.vert1), _lincomb(lam, fvert.vert2)
        dist = jnp.where(ok, -jnp.sqrt(pt.dist2[f]), 0.0)
        full = (dist, x1, x2, fvert.index1, fvert.index2, ok, _where(run, e_cache, g_cache))
        return _where(shallow, shallow_out, full)


# --------------------------------------------------------------------------------------------
# pair functions


def _obj(kind, shape, margin):
    o = _Obj(shape.pos, shape.mat, shape.size, jnp.asarray(margin, shape.pos.dtype))
    if kind == "mesh":
        o = o._replace(vert=shape.vert, valid=shape.vert_valid,
                       polygons=getattr(shape, "polygons", None),
                       polygon_normals=getattr(shape, "polygon_normals", None),
                       vert_polygons=getattr(shape, "vert_polygons", None))
    return o


def slots(t1, t2):
    """MuJoCo 4.2's ``mj_maxContact`` for a convex pair (multiCCD on): 1 with a sphere or an
    ellipsoid, 2 with a capsule (its edge on a face), else 4 (face clipping)."""
    if {"sphere", "ellipsoid"} & {t1, t2}:
        return 1
    return 2 if "capsule" in (t1, t2) else 4


def convex(t1, t2, iterations=CCD_ITERATIONS, tolerance=CCD_TOLERANCE):
    """The pair function of geom types ``t1`` <= ``t2`` (MuJoCo's order) through MuJoCo's
    convex collider (``mjc_Convex``): ``fn(shape1, shape2, margin) -> Found`` with
    ``slots(t1, t2)`` slots."""
    n_slots = slots(t1, t2)
    multi = n_slots > 1 and supports_multiccd(t1, t2)

    def pair(s1: Shape, s2: Shape, margin) -> Found:
        dt = s1.pos.dtype
        ccd = _Ccd(t1, t2, dt, iterations, tolerance)
        o1, o2 = _obj(t1, s1, margin), _obj(t2, s2, margin)
        margin = jnp.asarray(margin, dt)
        dist, x1, x2, index1, index2, has, _ = ccd.ccd(o1, o2, (jnp.asarray(-1),) * 2)
        count = jnp.asarray(1)
        w1, w2, d = x1[None], x2[None], dist[None]
        if multi and all(t != "mesh" or o.polygons is not None for t, o in ((t1, o1), (t2, o2))):
            m_count, m_w1, m_w2, m_d = _multicontact(t1, t2, o1, o2, index1, index2, x1, x2)
            clip = has & (dist < 0) & (m_count > 0)
            pad = lambda a, b: jnp.where(clip, a, jnp.zeros_like(a).at[0].set(b[0]))
            w1, w2, d = pad(m_w1, w1), pad(m_w2, w2), pad(m_d, d)
            count = jnp.where(clip, m_count, 1)
        k = w1.shape[0]
        live = jnp.arange(k) < count
        # MuJoCo keeps all of them where the deepest penetrates
        found = jnp.min(jnp.where(live, d, jnp.inf)) < 0
        f = Found(margin + d, (w1 + w2) * 0.5, _normalize3(w1 - w2), jnp.zeros((k, 3), dt),
                  live & found)
        if k < n_slots:
            f = jax.tree_util.tree_map(
                lambda x: jnp.concatenate([x, jnp.zeros((n_slots - k,) + x.shape[1:], x.dtype)]),
                f)
        return jax.tree_util.tree_map(lambda x: x[:n_slots], f)

    pair.__name__ = f"{t1}_{t2}"
    pair.__doc__ = (f"{t1.capitalize()} : {t2}, {n_slots} slot(s), MuJoCo's convex collider "
                    f"(``mjc_Convex``, module notes).")
    return pair


sphere_ellipsoid = convex("sphere", "ellipsoid")
sphere_mesh = convex("sphere", "mesh")
capsule_ellipsoid = convex("capsule", "ellipsoid")
capsule_cylinder = convex("capsule", "cylinder")
capsule_mesh = convex("capsule", "mesh")
ellipsoid_ellipsoid = convex("ellipsoid", "ellipsoid")
ellipsoid_cylinder = convex("ellipsoid", "cylinder")
ellipsoid_box = convex("ellipsoid", "box")
ellipsoid_mesh = convex("ellipsoid", "mesh")
cylinder_cylinder = convex("cylinder", "cylinder")
cylinder_box = convex("cylinder", "box")
cylinder_mesh = convex("cylinder", "mesh")
box_mesh = convex("box", "mesh")
mesh_mesh = convex("mesh", "mesh")
