"""MuJoCo's general convex collider (``mjc_Convex`` of ``engine_collision_convex.c`` with its
native CCD, ``engine_collision_gjk.c``) for the geom pairs MuJoCo routes to it among spheres,
capsules, ellipsoids, cylinders, boxes and convex meshes, written for one pair (the driver
``vmap``s it).

The steps are MuJoCo's, branch for branch (``jnp.where`` selections, ``lax.while_loop`` for its
loops, fixed buffers of its sizes), so the contacts are MuJoCo's, not just close to them:

* support functions per geom type, each inflated by half the margin (``mjc_*Support``);
* GJK (``gjk``) as an intersection test, with MuJoCo's switch to ``gjkIntersect`` once a
  tetrahedron forms; spheres and capsules first as a point and a segment (distance mode), the
  contact inflated by their radii unless those cores penetrate (``mjc_ccd``);
* EPA (``epa``): the initial polytope from the GJK simplex (``polytope2/3/4``), expanded with
  MuJoCo's horizon search (depth first, in its order, on an explicit stack) until the depth
  bounds meet within ``ccd_tolerance`` or ``ccd_iterations`` are spent;
* more contacts (multiCCD, on by default in MuJoCo 4.2): box and mesh pairs without margin clip
  the touching faces against each other (``multicontact``, ``polygonClip``: at most 4
  contacts, each at its own depth); the other pairs (capsules, cylinders, and boxes and meshes
  with a margin) rerun the test with both geoms turned by +-1e-3 rad about the two tangents of
  the first contact and keep the distinct contacts at the first one's depth (5 at most).

A mesh geom's ``Shape`` carries its vertices (``vert``, geom frame, ``vert_valid``: the
support is the first farthest valid vertex, which is the vertex MuJoCo's exhaustive search or
hill climbing finds unless two are exactly as far). Multi-contact clipping of a mesh also needs
its convex hull's polygons: a ``MeshShape`` (``mesh_shapes``) has them; a plain ``Shape`` has
none, and MuJoCo skips face clipping for such a mesh (one contact), as it does for a mesh
without polygons.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from .primitives import MINVAL, Found, Shape, compact, make_frame

#: MuJoCo's defaults of ``opt.ccd_iterations`` and ``opt.ccd_tolerance``.
CCD_ITERATIONS = 35
CCD_TOLERANCE = 1e-6

MINVAL2 = MINVAL * MINVAL
MAXVAL2 = 1e20  # mjMAXVAL^2: larger face normals are not recovered
FACE_TOL = 0.996  # normals of two faces facing each other (~5.1 deg)
EDGE_TOL = 0.0888  # an edge parallel to a face (~5.1 deg)
PERTURB_ANGLE = 1e-3  # multiCCD's rotation of both geoms
DISTINCT_TOL = 1e-3  # multiCCD's new contacts: this times the smaller rbound away
HORIZON = 32  # horizon edges of one EPA step (MuJoCo's buffer holds 24)
MAX_MULTI = 4  # face clipping's contacts (maxContacts)

ROUND = ("sphere", "capsule")  # shrunk to a point / segment for the first GJK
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
# 3-vectors in MuJoCo's order of operations (the CCD's branches test exact zeros and signs)


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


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


def _matmul(a, b):
    """a @ b (``mju_mulMatMat3``)."""
    return a[:, 0:1] * b[0:1, :] + a[:, 1:2] * b[1:2, :] + a[:, 2:3] * b[2:3, :]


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


def _support(kind, o: _Obj, d):
    """(point, vertex index) of a geom of type ``kind`` farthest along the unit direction
    ``d`` (``mjc_*Support``; ``point`` and ``line`` are the sphere's and capsule's cores)."""
    none = jnp.int32(-1)
    if kind == "point":
        return o.pos, none
    if kind == "line":
        axis_dot = o.mat[0, 2] * d[0] + o.mat[1, 2] * d[1] + o.mat[2, 2] * d[2]
        return o.mat[:, 2] * jnp.where(axis_dot >= 0, o.size[1], -o.size[1]) + o.pos, none
    if kind == "sphere":
        return o.size[0] * d + o.pos, none
    ld = _local(o.mat, d)
    index = none
    if kind == "capsule":
        ls = (ld * o.size[0]).at[2].add(jnp.where(ld[2] >= 0, o.size[1], -o.size[1]))
    elif kind == "ellipsoid":
        ls = ld * o.size
        n2 = _dot(ls, ls)
        small = n2 < MINVAL2
        ls = ls * ((1 / jnp.sqrt(jnp.where(small, 1.0, n2))) * o.size)
        return jnp.where(small, o.mat[:, 0] * o.size[0] + o.pos, _world(o.mat, o.pos, ls)), none
    elif kind == "cylinder":
        n2 = ld[0] * ld[0] + ld[1] * ld[1]
        big = n2 >= MINVAL2
        scl = jnp.where(big, o.size[0] / jnp.sqrt(jnp.where(big, n2, 1.0)), 0.0)
        ls = jnp.stack([scl * ld[0], scl * ld[1], jnp.where(ld[2] >= 0, o.size[1], -o.size[1])])
    elif kind == "box":
        ls = jnp.where(ld >= 0, o.size, -o.size)
        index = jnp.sum(jnp.where(ls > 0, jnp.array([1, 2, 4]), 0)).astype(jnp.int32)
    elif kind == "mesh":
        dots = o.vert[:, 0] * ld[0] + o.vert[:, 1] * ld[1] + o.vert[:, 2] * ld[2]
        index = jnp.argmax(jnp.where(o.valid, dots, -jnp.inf)).astype(jnp.int32)
        ls = o.vert[index]
    else:
        raise ValueError(f"no support function for geom type {kind!r}")
    return _world(o.mat, o.pos, ls), index


def _rbound(kind, shape):
    """MuJoCo's ``geom_rbound``: the radius about the geom centre that bounds it."""
    s = shape.size
    if kind == "mesh":
        return shape.rbound
    return {"sphere": lambda: s[0], "capsule": lambda: s[0] + s[1],
            "ellipsoid": lambda: jnp.max(s), "cylinder": lambda: jnp.sqrt(s[0] ** 2 + s[1] ** 2),
            "box": lambda: jnp.sqrt(_dot(s, s))}[kind]()


# --------------------------------------------------------------------------------------------
# GJK's distance subalgorithm (Montanari et al. 2017, as MuJoCo has it)


def _project_origin_plane(v1, v2, v3):
    """(failed, the origin projected on the plane of v1 v2 v3) (``projectOriginPlane``)."""
    d21, d31, d32 = v2 - v1, v3 - v1, v3 - v2
    tries = [(_cross(d32, d21), v2), (_cross(d21, d31), v1), (_cross(d31, d32), v3)]
    res = failed = None
    for k, (n, v) in reversed(list(enumerate(tries))):
        nv, nn = _dot(n, v), _dot(n, n)
        proj = n * (nv / jnp.where(nn == 0, 1.0, nn))
        if k == 2:
            res, failed = proj, nn == 0
        else:
            ok = (nv != 0) & (nn > MINVAL)
            res = jnp.where(ok, proj, res)
            failed = jnp.where(nn == 0, True, jnp.where(ok, False, failed))
    return failed, res


def _s1d(s1, s2):
    """Barycentric coordinates (2,) of the point of segment s1 s2 nearest the origin."""
    diff = s2 - s1
    dd = _dot(diff, diff)
    p = s2 + diff * -(_dot(s2, diff) / jnp.where(dd == 0, 1.0, dd))
    mu = s1 - s2
    index = jnp.where(jnp.abs(mu[2]) >= jnp.abs(jnp.where(jnp.abs(mu[1]) >= jnp.abs(mu[0]),
                                                          mu[1], mu[0])), 2,
                      jnp.where(jnp.abs(mu[1]) >= jnp.abs(mu[0]), 1, 0))
    mu_max = mu[index]
    c1, c2 = p[index] - s2[index], s1[index] - p[index]
    same = _same_sign(mu_max, c1) & _same_sign(mu_max, c2)
    safe = jnp.where(same, mu_max, 1.0)
    return jnp.where(same, jnp.stack([c1 / safe, c2 / safe]),
                     jnp.array([0.0, 1.0], s1.dtype))


def _s2d(s1, s2, s3):
    """Barycentric coordinates (3,) of the point of triangle s1 s2 s3 nearest the origin."""
    failed, p = _project_origin_plane(s1, s2, s3)
    m14 = s2[1]*s3[2] - s2[2]*s3[1] - s1[1]*s3[2] + s1[2]*s3[1] + s1[1]*s2[2] - s1[2]*s2[1]
    m24 = s2[0]*s3[2] - s2[2]*s3[0] - s1[0]*s3[2] + s1[2]*s3[0] + s1[0]*s2[2] - s1[2]*s2[0]
    m34 = s2[0]*s3[1] - s2[1]*s3[0] - s1[0]*s3[1] + s1[1]*s3[0] + s1[0]*s2[1] - s1[1]*s2[0]
    mu1, mu2, mu3 = jnp.abs(m14), jnp.abs(m24), jnp.abs(m34)
    first = (mu1 >= mu2) & (mu1 >= mu3)
    second = ~first & (mu2 >= mu3)
    m_max = jnp.where(first, m14, jnp.where(second, m24, m34))
    x = jnp.where(first, 1, 0)
    y = jnp.where(first | second, 2, 1)
    c31 = p[x]*s2[y] + p[y]*s3[x] + s2[x]*s3[y] - p[x]*s3[y] - p[y]*s2[x] - s3[x]*s2[y]
    c32 = p[x]*s3[y] + p[y]*s1[x] + s3[x]*s1[y] - p[x]*s1[y] - p[y]*s3[x] - s1[x]*s3[y]
    c33 = p[x]*s1[y] + p[y]*s2[x] + s1[x]*s2[y] - p[x]*s2[y] - p[y]*s1[x] - s2[x]*s1[y]
    c = jnp.stack([c31, c32, c33])
    comp = _same_sign(m_max, c)
    inside = c / jnp.where(m_max == 0, 1.0, m_max)

    # the nearest edge of those the origin's projection is outside of (first of equals)
    pts = jnp.stack([s1, s2, s3])
    edges = np.array([[1, 2], [0, 2], [0, 1]])
    lam1 = jax.vmap(_s1d)(pts[edges[:, 0]], pts[edges[:, 1]])  # (3, 2)
    near = lam1[:, 0, None] * pts[edges[:, 0]] + lam1[:, 1, None] * pts[edges[:, 1]]
    d = jnp.where(comp, jnp.inf, _dot(near, near))
    k = jnp.argmin(d)
    edge_lam = jnp.zeros(3, s1.dtype).at[edges[k, 0]].set(lam1[k, 0]).at[edges[k, 1]].set(
        lam1[k, 1])
    lam = jnp.where(jnp.all(comp), inside, edge_lam)
    seg = jnp.concatenate([_s1d(s1, s2), jnp.zeros(1, s1.dtype)])
    return jnp.where(failed, seg, lam)


def _s3d(s):
    """Barycentric coordinates (4,) of the point of tetrahedron s (4, 3) nearest the origin."""
    s1, s2, s3, s4 = s
    c = jnp.stack([-_det3(s2, s3, s4), _det3(s1, s3, s4), -_det3(s1, s2, s4), _det3(s1, s2, s3)])
    m_det = c[0] + c[1] + c[2] + c[3]
    comp = _same_sign(m_det, c)
    inside = c / jnp.where(m_det == 0, 1.0, m_det)
    faces = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
    lam2 = jax.vmap(_s2d)(s[faces[:, 0]], s[faces[:, 1]], s[faces[:, 2]])  # (4, 3)
    near = jnp.einsum("fk,fkx->fx", lam2, s[faces], precision="highest")
    near = (lam2[:, 0, None] * s[faces[:, 0]] + lam2[:, 1, None] * s[faces[:, 1]]
            + lam2[:, 2, None] * s[faces[:, 2]])
    d = jnp.where(comp, jnp.inf, _dot(near, near))
    k = jnp.argmin(d)
    face_lam = jnp.zeros(4, s.dtype).at[faces[k]].set(lam2[k])
    return jnp.where(jnp.all(comp), inside, face_lam)


def _subdistance(n, s):
    """Barycentric coordinates (4,) of the point nearest the origin of the first n (1 to 4)
    vertices of the simplex s (4, 3)."""
    zero = jnp.zeros(4, s.dtype)
    l2 = zero.at[:2].set(_s1d(s[0], s[1]))
    l3 = zero.at[:3].set(_s2d(s[0], s[1], s[2]))
    return jnp.where(n == 4, _s3d(s), jnp.where(n == 3, l3, jnp.where(n == 2, l2,
                                                                      zero.at[0].set(1.0))))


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
    """Affine coordinates (3,) of p on the plane of triangle v1 v2 v3 (``triAffineCoord``)."""
    m14 = v2[1]*v3[2] - v2[2]*v3[1] - v1[1]*v3[2] + v1[2]*v3[1] + v1[1]*v2[2] - v1[2]*v2[1]
    m24 = v2[0]*v3[2] - v2[2]*v3[0] - v1[0]*v3[2] + v1[2]*v3[0] + v1[0]*v2[2] - v1[2]*v2[0]
    m34 = v2[0]*v3[1] - v2[1]*v3[0] - v1[0]*v3[1] + v1[1]*v3[0] + v1[0]*v2[1] - v1[1]*v2[0]
    mu1, mu2, mu3 = jnp.abs(m14), jnp.abs(m24), jnp.abs(m34)
    first = (mu1 >= mu2) & (mu1 >= mu3)
    second = ~first & (mu2 >= mu3)
    m_max = jnp.where(first, m14, jnp.where(second, m24, m34))
    x = jnp.where(first, 1, 0)
    y = jnp.where(first | second, 2, 1)
    c31 = p[x]*v2[y] + p[y]*v3[x] + v2[x]*v3[y] - p[x]*v3[y] - p[y]*v2[x] - v3[x]*v2[y]
    c32 = p[x]*v3[y] + p[y]*v1[x] + v3[x]*v1[y] - p[x]*v1[y] - p[y]*v3[x] - v1[x]*v3[y]
    c33 = p[x]*v1[y] + p[y]*v2[x] + v1[x]*v2[y] - p[x]*v2[y] - p[y]*v1[x] - v2[x]*v1[y]
    return jnp.stack([c31, c32, c33]) / jnp.where(m_max == 0, 1.0, m_max)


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
# face clipping (multicontact)

# box faces (``boxFace``): corner signs of the 4 corners of faces +x, -x, +y, -y, +z, -z
_BOX_FACES = np.array([
    [[1, 1, 1], [1, 1, -1], [1, -1, -1], [1, -1, 1]],
    [[-1, 1, -1], [-1, 1, 1], [-1, -1, 1], [-1, -1, -1]],
    [[-1, 1, -1], [1, 1, -1], [1, 1, 1], [-1, 1, 1]],
    [[-1, -1, 1], [1, -1, 1], [1, -1, -1], [-1, -1, -1]],
    [[-1, 1, 1], [1, 1, 1], [1, -1, 1], [-1, -1, 1]],
    [[1, 1, -1], [-1, 1, -1], [-1, -1, -1], [1, -1, -1]]], float)


def _simplex_dim(vi, v):
    """(dimension 1-3 of the feature of vertex indices vi (3,), vi and points v (3, 3) with a
    repeated first pair moved out of the way) (``simplexDim``)."""
    pair = vi[0] == vi[1]
    single = pair & (vi[0] == vi[2])
    vi2 = jnp.where(pair, vi.at[1].set(vi[2]), vi)
    v2 = jnp.where(pair, v.at[1].set(v[2]), v)
    dim = jnp.where(pair, jnp.where(single, 1, 2),
                    jnp.where((vi[2] == vi[0]) | (vi[2] == vi[1]), 2, 3))
    return dim, vi2, v2


def _axis_normals(mat, signs, count):
    """Normals (3, 3) along the nonzero entries of ``signs`` (3,) in axis order, their box
    face indices and how many."""
    nonzero = signs != 0
    order = jnp.argsort(~nonzero, stable=True)
    normals = (mat[:, order] * signs[order]).T
    idx = 2 * order + (signs[order] < 0)
    return normals, idx.astype(jnp.int32), count


def _box_normals2(mat, n):
    """A box face within ``FACE_TOL`` of the normal n, if any (``boxNormals2``)."""
    ln = _local(mat, n)
    ln = ln * (1 / jnp.sqrt(_dot(ln, ln)))
    i, any_ = _first(jnp.stack([ln[0], -ln[0], ln[1], -ln[1], ln[2], -ln[2]]) > FACE_TOL)
    sign = jnp.where(i % 2 == 0, 1.0, -1.0)
    normals = jnp.zeros((3, 3), mat.dtype).at[0].set(mat[:, i // 2] * sign)
    return normals, jnp.zeros(3, jnp.int32).at[0].set(i), jnp.where(any_, 1, 0)


def _box_normals(o, dim, vi, n):
    """Face normals (3, 3), face indices and count of a box's feature (``boxNormals``)."""
    bits = (vi[:, None] & jnp.array([1, 2, 4])) != 0  # (3 vertices, 3 axes)
    fallback = _box_normals2(o.mat, n)

    def common(b):
        return jnp.all(b, 0).astype(jnp.int32) - jnp.all(~b, 0).astype(jnp.int32)

    s3, s2 = common(bits), common(bits[:2])
    c3, c2 = jnp.sum(s3 != 0), jnp.sum(s2 != 0)
    tri = _axis_normals(o.mat, s3, 1)
    edge = _axis_normals(o.mat, s2, 2)
    corner = _axis_normals(o.mat, jnp.where(bits[0], 1, -1), 3)
    return _where(dim == 3, _where(c3 == 1, tri, fallback),
                  _where(dim == 2, _where(c2 == 2, edge, fallback), corner))


def _mesh_normals(o, dim, vi):
    """Polygon normals (D, 3), polygon indices and count of a mesh's feature
    (``meshNormals``)."""
    pm = o.vert_polygons
    a, b, c = pm[vi[0]], pm[vi[1]], pm[vi[2]]
    d = a.shape[0]
    in_b = jnp.any(a[:, None] == b[None, :], 1) & (a >= 0)
    e = a[jnp.nonzero(in_b, size=2, fill_value=0)[0]]
    ne = jnp.minimum(jnp.sum(in_b), 2)
    f, any_f = _first(jnp.any(e[:, None] == c[None, :], 1) & (jnp.arange(2) < ne))
    idx = jnp.where(dim == 3, jnp.zeros(d, jnp.int32).at[0].set(e[f]),
                    jnp.where(dim == 2, jnp.zeros(d, jnp.int32).at[:2].set(e), a))
    idx = jnp.maximum(idx, 0)
    count = jnp.where(dim == 3, jnp.where((ne > 0) & any_f, 1, 0),
                      jnp.where(dim == 2, ne, jnp.sum(a >= 0)))
    return _rot(o.mat, o.polygon_normals[idx]), idx, count


def _edge_normals(kind, o, dim, v, v1i):
    """Unit edge directions (K, 3) from the feature's first point v[0], their far ends and
    count (``boxEdgeNormals``, ``meshEdgeNormals``)."""
    if kind == "box":
        corner = jnp.where((v1i & jnp.array([1, 2, 4])) != 0, o.size, -o.size)
        ends = _world(o.mat, o.pos, corner * (1 - 2 * jnp.eye(3, dtype=corner.dtype)))
        count1 = 3
    else:
        polys = o.vert_polygons[v1i]  # the polygons at v1i; the vertex before it in each
        verts = o.polygons[jnp.maximum(polys, 0)]  # (D, M)
        nvert = jnp.sum(verts >= 0, 1)
        j = jnp.argmax(verts == v1i, 1)
        k = jnp.where(j == 0, nvert - 1, j - 1)
        prev = jnp.take_along_axis(verts, k[:, None], 1)[:, 0]
        ends = _world(o.mat, o.pos, o.vert[jnp.maximum(prev, 0)])
        count1 = jnp.sum(polys >= 0)
    ends = jnp.where(dim == 2, ends.at[0].set(v[1]), ends)
    count = jnp.where(dim == 2, 1, jnp.where(dim == 1, count1, 0))
    return _normalize3(ends - v[0]), ends, count


def _face(kind, o, idx, size):
    """The vertices (size, 3) of face ``idx`` of a box or mesh and their count (``boxFace``,
    ``meshFace``: a mesh polygon's vertices in reverse)."""
    if kind == "box":
        pts = _world(o.mat, o.pos, jnp.asarray(_BOX_FACES, o.size.dtype)[idx] * o.size)
        return jnp.zeros((size, 3), pts.dtype).at[:4].set(pts), 4
    poly = o.polygons[idx]
    nvert = jnp.sum(poly >= 0)
    m = poly.shape[0]
    rev = poly[jnp.clip(nvert - 1 - jnp.arange(m), 0, m - 1)]
    pts = _world(o.mat, o.pos, o.vert[jnp.maximum(rev, 0)])
    return jnp.zeros((size, 3), pts.dtype).at[:m].set(pts), nvert


def _aligned(mask):
    """(row, column) of the first True of a 2-D mask in row-major order, and whether any."""
    k, any_ = _first(mask.reshape(-1))
    return k // mask.shape[1], k % mask.shape[1], any_


def _area4(a, b, c, d):
    """The area of quadrilateral a b c d (``area4``)."""
    e = _cross(d - a, b - d)
    f = _cross(c - b, a - c)
    return 0.5 * _norm(e + f)


def _polygon_quad(poly, npoly):
    """Indices (4,) of a largest-area quadrilateral of the polygon (``polygonQuad``)."""
    nxt = lambda x: jnp.where(x == npoly - 1, 0, x + 1)
    area = lambda i: _area4(poly[i[0]], poly[i[1]], poly[i[2]], poly[i[3]])

    def body(s):
        st, abcd, res, m = s
        a, b, c, d = abcd
        trial = jnp.stack([jnp.stack([a, b, c, nxt(d)]), jnp.stack([a, b, nxt(c), d]),
                           jnp.stack([a, nxt(b), c, d])])[jnp.minimum(st, 2)]
        m_next = area(trial)
        better = (st < 3) & (m_next > m)
        # st 0: grow d (then c, then b); st 1: grow c; st 2: grow b; st 3: next a
        new_st = jnp.where(st == 0, jnp.where(better, 1, 3),
                           jnp.where(st == 1, jnp.where(better, 1, 2),
                                     jnp.where(st == 2, jnp.where(better, 2, 0), 0)))
        b2 = jnp.where(b == a, nxt(b), b)
        c2 = jnp.where((b == a) & (c == b2), nxt(c), c)
        d2 = jnp.where((b == a) & (c == b2) & (d == c2), nxt(d), d)
        bumped = jnp.stack([a + 1, b2, c2, d2])
        abcd = jnp.where(better, trial, jnp.where(st == 3, bumped, abcd))
        res = jnp.where(better, trial, res)
        new_st = jnp.where((st == 3) & (a + 1 >= npoly), 4, new_st)
        return new_st, abcd, res, jnp.where(better, m_next, m)

    init = (jnp.int32(0), jnp.arange(4), jnp.arange(4), area(jnp.arange(4)))
    return lax.while_loop(lambda s: s[0] < 4, body, init)[2]


def _polygon_clip(face1, n1, face2, n2, n, wdir):
    """Contacts of polygon face2 (n2 points) clipped by the prism of polygon face1 (n1 points,
    normal n) and kept below face1 (``polygonClip``): (done, count, dist (4,), witness points
    on geom 1 and 2 (4, 3)); not done leaves EPA's contact."""
    cap = face1.shape[0] + face2.shape[0]
    f1 = face1.shape[0]
    idx = jnp.arange(f1)
    nxt = face1[jnp.where(idx == n1 - 1, 0, (idx + 1) % f1)]
    pn = _normalize3(_cross(nxt - face1, face1 + n - face1))
    pd = _dot(pn, face1)

    def clip(e, s):
        poly, npoly = s
        i = jnp.arange(cap)
        p = poly
        q = poly[jnp.where(i < npoly - 1, i + 1, 0)]
        pq = q - p
        a, en = face1[e], pn[e]
        in1 = _dot(p - a, en) > -MINVAL
        in2 = _dot(q - a, en) > -MINVAL
        live = i < npoly
        tmp = _dot(en, pq)
        t = (pd[e] - _dot(en, p)) / jnp.where(tmp != 0, tmp, 1.0)
        cross_ = live & (in1 != in2) & (tmp != 0) & (t >= 0) & (t <= 1)
        keep_q = live & in2 & (in1 | ~in1)  # Q when both inside or PQ re-enters
        keep_q = live & in2
        counts = cross_.astype(jnp.int32) + keep_q
        start = jnp.cumsum(counts) - counts
        out = jnp.zeros_like(poly)
        out = out.at[jnp.where(cross_, start, cap)].set(p + pq * t[:, None], mode="drop")
        out = out.at[jnp.where(keep_q, start + cross_, cap)].set(q, mode="drop")
        clipped = (out, jnp.minimum(jnp.sum(counts), cap))
        return _where(e < n1, clipped, s)

    poly = jnp.zeros((cap, 3), face2.dtype).at[:face2.shape[0]].set(face2)
    poly, npoly = lax.fori_loop(0, f1, clip, (poly, n2))

    # keep the points below face1
    below = (jnp.arange(cap) < npoly) & (_dot(poly - face1[0], n) <= 0)
    order = jnp.nonzero(below, size=cap, fill_value=0)[0]
    poly, npoly = poly[order], jnp.sum(below)

    # more than 4: the largest quadrilateral; a clipped edge: its two farthest points
    quad = _polygon_quad(poly, npoly)
    i = jnp.arange(cap)
    d2 = _dot(poly[None] - poly[:, None], poly[None] - poly[:, None])
    pairs = (i[:, None] < i[None]) & (i[None] < npoly)
    k = jnp.argmax(jnp.where(pairs, d2, -1.0).reshape(-1))
    far = jnp.array([0, 0, 0, 0]).at[:2].set(jnp.stack([k // cap, k % cap]))
    pick = jnp.where(npoly > 4, quad, jnp.where((n2 == 2) & (npoly > 2), far, jnp.arange(4)))
    count = jnp.where(npoly > 4, 4, jnp.where((n2 == 2) & (npoly > 2), 2,
                                              jnp.minimum(npoly, MAX_MULTI)))
    v = poly[pick]
    dist = _dot(v - face1[0], n)
    w1 = v + wdir * -jnp.abs(dist)[:, None]
    return (n1 >= 3) & (npoly >= 1), count, dist, w1, v


# --------------------------------------------------------------------------------------------
# the CCD of one pair of geom types


class _Ccd:
    """MuJoCo's ``mjc_ccd`` (nativeccd) for geoms of the static types ``t1``, ``t2``."""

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

    def vertex(self, kinds, o1, o2, d, dneg):
        """The Minkowski vertex along d (``support``): S1(d) - S2(-d), each inflated by half
        its margin."""
        p1, i1 = _support(kinds[0], o1, d)
        p2, i2 = _support(kinds[1], o2, dneg)
        p1 = jnp.where(o1.margin > 0, p1 + d * (0.5 * o1.margin), p1)
        p2 = jnp.where(o2.margin > 0, p2 + dneg * (0.5 * o2.margin), p2)
        return _Vertex(p1 - p2, p1, p2, i1, i2)

    def gjk_vertex(self, kinds, o1, o2, x_k, x_norm):
        """The vertex along -x_k (``gjkSupport``)."""
        dneg = x_k * jnp.where(x_norm > 0, 1 / jnp.where(x_norm > 0, x_norm, 1.0), 0.0)
        return self.vertex(kinds, o1, o2, dneg * -1, dneg)

    def epa_vertex(self, o1, o2, d, dnorm):
        """The vertex along d / dnorm, along x where dnorm is tiny (``epaSupport``)."""
        ok = dnorm > MINVAL
        x_axis = jnp.zeros(3, d.dtype).at[0].set(1.0)
        dirn = jnp.where(ok, d / jnp.where(ok, dnorm, 1.0), x_axis)
        return self.vertex((self.t1, self.t2), o1, o2, dirn, dirn * -1)

    def discrete(self, o1, o2):
        return ((self.t1 in DISCRETE) and (self.t2 in DISCRETE)) & (o1.margin == 0) & (
            o2.margin == 0)

    # -- GJK

    def gjk(self, kinds, o1, o2, cutoff=None):
        """MuJoCo's ``gjk`` from the geom centres: an intersection test that hands a
        tetrahedron to ``gjkIntersect`` (``cutoff`` None), or the distance up to ``cutoff``.
        Returns (separated, dist, nsimplex, simplex (_Vertex (4,)), x1, x2)."""
        tol, kmax = self.tol, self.kmax
        discrete = ((kinds[0] in DISCRETE) and (kinds[1] in DISCRETE)) & (o1.margin == 0) & (
            o2.margin == 0)
        eps = jnp.where(discrete, 0.0, 0.5 * tol * tol)
        min_norm = jnp.where(discrete, MINVAL, tol)
        x1, x2 = o1.pos, o2.pos
        x_k = x1 - x2
        dt = x_k.dtype
        i4 = jnp.zeros(4, jnp.int32)
        empty = _Vertex(jnp.zeros((4, 3), dt), jnp.zeros((4, 3), dt), jnp.zeros((4, 3), dt),
                        i4 - 1, i4 - 1)
        # phase 0: GJK step, 1: gjkIntersect step, 2: resume GJK after an inconclusive
        # gjkIntersect, 3: converged (witness points follow), 4: returned (result set)
        state = dict(phase=jnp.int32(0), k=jnp.int32(0), n=jnp.int32(0), simplex=empty,
                     lam=jnp.zeros(4, dt).at[0].set(1.0), x_k=x_k, x_norm=_norm(x_k),
                     x_norm_prev=jnp.zeros((), dt), isimplex=empty, perm=jnp.arange(4),
                     backup=jnp.asarray(cutoff is None), sep=jnp.asarray(False),
                     dist=jnp.zeros((), dt), nsimplex=jnp.int32(0))

        def ret(s, separated, nsimplex, simplex):
            return {**s, "phase": jnp.int32(4), "sep": jnp.asarray(separated),
                    "dist": jnp.where(separated, self.big, 0.0).astype(dt),
                    "nsimplex": jnp.int32(nsimplex), "isimplex": simplex}

        def gjk_step(s):
            fresh = s["phase"] == 0
            n = s["n"]
            v = self.gjk_vertex(kinds, o1, o2, s["x_k"], s["x_norm"])
            stop = (s["x_norm"] < min_norm) | (jnp.abs(s["x_norm_prev"] - s["x_norm"]) < MINVAL)
            gap = _dot(s["x_k"], s["x_k"] - v.vert) < eps
            lower = _dot(s["x_k"], v.vert)
            sep = lower > 0 if cutoff is None else (lower > 0) & (lower >= cutoff * s["x_norm"])
            to_intersect = (n == 3) & s["backup"]
            base = _where(fresh, _put(s["simplex"], n, v), s["simplex"])

            # the distance subalgorithm; drop the vertices of zero weight
            lam = _subdistance(n + 1, base.vert)
            keep = lam != 0
            order = jnp.nonzero(keep, size=4, fill_value=3)[0]
            n2 = jnp.sum(keep)
            lam = jnp.where(jnp.arange(4) < n2, lam[order], 0.0)
            simplex = _take(base, order)
            x_k2 = _lincomb(lam, simplex.vert)
            moved = {**s, "simplex": simplex, "lam": lam, "n": n2, "x_k": x_k2,
                     "x_norm_prev": s["x_norm"], "x_norm": _norm(x_k2), "backup": s["backup"]
                     & ~(s["phase"] == 2), "phase": jnp.where(n2 == 4, 3, 0),
                     "k": jnp.where(n2 == 4, s["k"], s["k"] + 1)}
            moved = _where(n2 < 1, ret(s, True, 0, empty), moved)
            switch = {**s, "phase": jnp.int32(1), "simplex": base, "isimplex": base,
                      "perm": jnp.arange(4)}
            out = _where(to_intersect, switch, moved)
            out = _where(sep, ret(s, True, 0, empty), out)
            out = _where(gap | stop, {**s, "phase": jnp.int32(3)}, out)
            return _where(fresh, out, moved)

        def intersect_step(s):
            sim, perm = s["isimplex"], s["perm"]
            v = sim.vert[perm]
            a, b, c = v[jnp.array([2, 0, 1, 0])], v[jnp.array([1, 2, 0, 1])], v[
                jnp.array([3, 3, 3, 2])]
            nrm = _cross(c - a, b - a)
            n2 = _dot(nrm, nrm)
            ok = (n2 > MINVAL2) & (n2 < MAXVAL2)
            nrm = jnp.where(ok[:, None], nrm * (1 / jnp.sqrt(jnp.where(ok, n2, 1.0)))[:, None],
                            nrm)
            dist = jnp.where(ok, _dot(nrm, a), self.big)
            i = jnp.where(dist[0] < dist[1], 0, 1)
            j = jnp.where(dist[2] < dist[3], 2, 3)
            index = jnp.where(dist[i] < dist[j], i, j)
            w = self.vertex(kinds, o1, o2, nrm[index], nrm[index] * -1)
            out_ = _dot(nrm[index], w.vert) < 0
            i1, j1 = (index + 1) & 3, (index + 2) & 3
            swapped = perm.at[i1].set(perm[j1]).at[j1].set(perm[i1])
            go = {**s, "isimplex": _put(sim, perm[index], w), "perm": swapped, "k": s["k"] + 1}
            go = _where(out_, ret(s, True, 0, empty), go)
            go = _where(dist[index] > 0, ret(s, False, 4, _take(sim, perm)), go)
            resume = {**s, "phase": jnp.int32(2)}
            return _where((s["k"] >= kmax) | jnp.any(dist == 0), resume, go)

        def body(s):
            return _where(s["phase"] == 1, intersect_step(s), gjk_step(s))

        def cond(s):
            return (s["phase"] < 3) & ~((s["phase"] == 0) & (s["k"] >= kmax))

        s = lax.while_loop(cond, body, state)
        n = s["n"]
        lam = s["lam"]
        w1 = jnp.where(n > 0, _lincomb(lam, s["simplex"].vert1), x1)
        w2 = jnp.where(n > 0, _lincomb(lam, s["simplex"].vert2), x2)
        tmp = self.gjk_vertex(kinds, o1, o2, s["x_k"], s["x_norm"])
        sep = _dot(s["x_k"], tmp.vert) > 0
        final = (sep, jnp.where((n == 4) & ~sep, 0.0, s["x_norm"]), n, s["simplex"], w1, w2)
        returned = (s["sep"], s["dist"], s["nsimplex"], s["isimplex"], x1, x2)
        return _where(s["phase"] == 4, returned, final)

    # -- EPA

    def empty_poly(self, dt):
        nv, nf = self.nv, self.nf
        i = jnp.zeros(nv, jnp.int32)
        return _Poly(_Vertex(jnp.zeros((nv, 3), dt), jnp.zeros((nv, 3), dt),
                             jnp.zeros((nv, 3), dt), i - 1, i - 1), jnp.int32(0),
                     jnp.zeros((nf, 3), jnp.int32), jnp.zeros((nf, 3), jnp.int32),
                     jnp.zeros((nf, 3), dt), jnp.zeros(nf, dt), jnp.full(nf, -1, jnp.int32),
                     jnp.int32(0), jnp.zeros(nf, jnp.int32), jnp.int32(0), jnp.zeros(3, dt))

    def init_faces(self, pt, faces, adj):
        """``pt`` with the static faces (F, 3) and adjacencies attached and all in the map;
        and each face's squared distance (0 where its projection failed)."""
        faces, adj = np.asarray(faces), np.asarray(adj)
        nface = len(faces)
        fv, d2 = _face_data(pt.vert.vert, pt.center, faces[:, 0], faces[:, 1], faces[:, 2])
        pt = pt._replace(
            fverts=pt.fverts.at[:nface].set(faces), adj=pt.adj.at[:nface].set(adj),
            fv=pt.fv.at[:nface].set(fv), dist2=pt.dist2.at[:nface].set(d2),
            findex=pt.findex.at[:nface].set(jnp.arange(nface)), nfaces=jnp.int32(nface),
            fmap=pt.fmap.at[:nface].set(jnp.arange(nface)), nmap=jnp.int32(nface))
        return pt, d2

    def insert(self, pt, v):
        return pt._replace(vert=_put(pt.vert, pt.nverts, v), nverts=pt.nverts + 1)

    def polytope2(self, o1, o2, sim):
        """The hexahedron about GJK's segment; or the face to rebuild from (``polytope2``).
        Returns (polytope, status, whether a face failed, its 3 vertices)."""
        v1, v2 = sim.vert[0], sim.vert[1]
        pt = self.empty_poly(v1.dtype)._replace(center=(v1 + v2) * 0.5)
        diff = v2 - v1
        e = jnp.zeros(3, v1.dtype).at[jnp.argmin(jnp.abs(diff))].set(1.0)
        d1 = _cross(e, diff)
        rot = _rotmat(diff)
        d2 = _rot(rot, d1)
        d3 = _rot(rot, d2)
        pt = self.insert(self.insert(pt, _take(sim, 0)), _take(sim, 1))
        for d in (d1, d2, d3):
            pt = self.insert(pt, self.epa_vertex(o1, o2, d, _norm(d)))
        faces = [[0, 2, 3], [0, 4, 2], [0, 3, 4], [1, 3, 2], [1, 2, 4], [1, 4, 3]]
        adj = [[1, 3, 2], [2, 4, 0], [0, 5, 1], [5, 0, 4], [3, 1, 5], [4, 2, 3]]
        pt, dist2 = self.init_faces(pt, faces, adj)
        bad, any_bad = _first(dist2 < self.mindist2)
        p = pt.vert.vert
        convex = _ray_triangle(p[0], p[1], p[2], p[3], p[4])
        return pt, jnp.where(convex, 0, 2), any_bad, _take(pt.vert, jnp.asarray(faces)[bad])

    def polytope3(self, o1, o2, tri):
        """The double tetrahedron on GJK's triangle (``polytope3``): (polytope, status)."""
        v1, v2, v3 = tri.vert
        pt = self.empty_poly(v1.dtype)._replace(center=(v1 + v2 + v3) * (1.0 / 3.0))
        n = _cross(v2 - v1, v3 - v1)
        n_norm = _norm(n)
        for i in range(3):
            pt = self.insert(pt, _take(tri, i))
        pt = self.insert(pt, self.epa_vertex(o1, o2, n * -1, n_norm))  # v5: index 3
        pt = self.insert(pt, self.epa_vertex(o1, o2, n, n_norm))  # v4: index 4
        v5, v4 = pt.vert.vert[3], pt.vert.vert[4]
        faces = [[4, 0, 1], [4, 2, 0], [4, 1, 2], [3, 1, 0], [3, 0, 2], [3, 2, 1]]
        adj = [[1, 3, 2], [2, 4, 0], [0, 5, 1], [5, 0, 4], [3, 1, 5], [4, 2, 3]]
        pt, dist2 = self.init_faces(pt, faces, adj)
        status = jnp.where(n_norm < MINVAL, 3, jnp.where(
            _tri_point_intersect(v1, v2, v3, v4), 4, jnp.where(
                _tri_point_intersect(v1, v2, v3, v5), 5, jnp.where(
                    jnp.any(dist2 < self.mindist2), 7, 0))))
        return pt, status

    def polytope4(self, sim):
        """GJK's tetrahedron; or the face to rebuild from (``polytope4``)."""
        pt = self.empty_poly(sim.vert.dtype)
        for i in range(4):
            pt = self.insert(pt, _take(sim, i))
        p = sim.vert
        pt = pt._replace(center=(p[0] + p[1] + p[2] + p[3]) * 0.25)
        faces = [[0, 1, 2], [0, 3, 1], [0, 2, 3], [3, 2, 1]]
        adj = [[1, 3, 2], [2, 3, 0], [0, 3, 1], [2, 0, 1]]
        pt, dist2 = self.init_faces(pt, faces, adj)
        bad, any_bad = _first(dist2 < self.mindist4)
        status = jnp.where(_test_tetra(p[0], p[1], p[2], p[3]), 0, 9)
        return pt, status, any_bad, _take(sim, jnp.asarray(faces)[bad])

    def polytope(self, o1, o2, nsimplex, sim):
        """The initial polytope of GJK's simplex and its status (0: EPA can run)."""
        pt2, st2, bad2, tri2 = self.polytope2(o1, o2, sim)
        pt4, st4, bad4, tri4 = self.polytope4(sim)
        from2, from4 = (nsimplex == 2) & bad2, (nsimplex == 4) & bad4
        tri = _where(from2, tri2, _where(from4, tri4, _take(sim, jnp.arange(3))))
        pt3, st3 = self.polytope3(o1, o2, tri)
        use3 = from2 | from4 | (nsimplex == 3)
        pt = _where(use3, pt3, _where(nsimplex == 2, pt2, pt4))
        return pt, jnp.where(use3, st3, jnp.where(nsimplex == 2, st2, st4))

    def delete(self, pt, f):
        """``pt`` without face f (``deleteFace``): the map's last face takes its place."""
        idx = pt.findex[f]
        inmap = idx >= 0
        last = pt.fmap[pt.nmap - 1]
        fmap = pt.fmap.at[jnp.where(inmap, idx, self.nf)].set(last, mode="drop")
        findex = pt.findex.at[jnp.where(inmap, last, self.nf)].set(idx, mode="drop")
        return pt._replace(fmap=fmap, findex=findex.at[f].set(-2),
                           nmap=jnp.where(inmap, pt.nmap - 1, pt.nmap))

    def horizon(self, pt, face, w):
        """Delete the faces visible from w, depth first from ``face`` in MuJoCo's order
        (``horizon``, ``horizonRec`` on an explicit stack); returns (polytope, horizon faces
        (H,), their edges (H,), count)."""
        nf = self.nf
        stack = jnp.zeros((nf, 3), jnp.int32).at[0].set(jnp.stack([face, 2, 1]))
        init = (self.delete(pt, face), stack, jnp.int32(1), jnp.zeros(HORIZON, jnp.int32),
                jnp.zeros(HORIZON, jnp.int32), jnp.int32(0))

        def body(s):
            pt, stack, depth, hz_face, hz_edge, nedges = s
            top = depth - 1
            f, e, st = stack[top]
            pop = st > jnp.where(top == 0, 3, 2)  # the start face has 3 edges to search
            i = (e + st) % 3
            a = pt.adj[f, i]
            vtx = pt.fverts[f, (i + 1) % 3]
            av = pt.fverts[a]
            a_edge = jnp.where(av[0] == vtx, 0, jnp.where(av[1] == vtx, 1, 2))
            alive = pt.findex[a] > -2
            visible = _dot(pt.fv[a], w) - pt.dist2[a] > MINVAL
            down = ~pop & alive & visible
            edge = ~pop & alive & ~visible
            stack = stack.at[top, 2].set(st + 1)
            stack = stack.at[jnp.where(down, depth, nf)].set(jnp.stack([a, a_edge, 1]),
                                                             mode="drop")
            pt = _where(down, self.delete(pt, a), pt)
            slot = jnp.where(edge, nedges, HORIZON)
            hz_face = hz_face.at[slot].set(a, mode="drop")
            hz_edge = hz_edge.at[slot].set(a_edge, mode="drop")
            depth = jnp.where(pop, depth - 1, jnp.where(down, depth + 1, depth))
            return pt, stack, depth, hz_face, hz_edge, nedges + edge

        pt, _, _, hz_face, hz_edge, nedges = lax.while_loop(lambda s: s[2] > 0, body, init)
        return pt, hz_face, hz_edge, nedges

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
        fv, d2 = _face_data(pt.vert.vert, pt.center, jnp.full(HORIZON, wi), v2, v1)
        slot = jnp.where(live, cur, self.nf)
        into = live & (d2 >= lower2) & (d2 <= upper2)
        pos = pt.nmap + jnp.cumsum(into) - 1
        pt = pt._replace(
            fverts=pt.fverts.at[slot].set(jnp.stack([jnp.full(HORIZON, wi), v2, v1], 1),
                                          mode="drop"),
            adj=adj.at[slot].set(jnp.stack([prv, hz_face, nxt], 1), mode="drop"),
            fv=pt.fv.at[slot].set(fv, mode="drop"), dist2=pt.dist2.at[slot].set(d2, mode="drop"),
            findex=pt.findex.at[slot].set(jnp.where(into, pos, -1), mode="drop"),
            fmap=pt.fmap.at[jnp.where(into, pos, self.nf)].set(cur, mode="drop"),
            nmap=pt.nmap + jnp.sum(into), nfaces=base + nedges)
        return pt, jnp.any(live & (d2 == 0))

    def epa(self, o1, o2, pt):
        """MuJoCo's ``epa``: the face of the expanded polytope nearest the origin (-1: none)
        and the polytope."""
        discrete = self.discrete(o1, o2)
        tol = jnp.where(discrete, self.minepatol, self.tol)
        dt = pt.fv.dtype
        big = jnp.asarray(self.big, dt)
        kmax = min(self.kmax, 1000)

        def body(s):
            pt, k, face, upper, upper2, _ = s
            pface = face
            cand = jnp.where(jnp.arange(self.nf) < pt.nmap, pt.dist2[pt.fmap], big)
            j = jnp.argmin(cand)
            found = cand[j] < big
            face = jnp.where(found, pt.fmap[j], pface)
            lower2 = jnp.where(found, cand[j], big)
            f = jnp.maximum(face, 0)
            lower = jnp.sqrt(lower2)
            wi = pt.nverts
            w = self.epa_vertex(o1, o2, pt.fv[f], lower)
            pt2 = self.insert(pt, w)
            upper_k = _dot(pt.fv[f], w.vert) / lower
            better = upper_k < upper
            upper, upper2 = jnp.where(better, upper_k, upper), jnp.where(better, upper_k * upper_k,
                                                                         upper2)
            same = (pt.vert.index1 == w.index1) & (pt.vert.index2 == w.index2)
            repeated = discrete & jnp.any(same & (jnp.arange(self.nv) < pt.nverts))
            pt3, hz_face, hz_edge, nedges = self.horizon(pt2, f, w.vert)
            full = (nedges > self.nf - pt3.nfaces) | (nedges > HORIZON)
            pt4, failed = self.attach(pt3, wi, hz_face, hz_edge, nedges, lower2, upper2)

            # MuJoCo's exits in order: (exit, face returned)
            exits = [
                ((lower2 > s[4]) | (face < 0), pface),
                (lower2 <= 0, face),
                (upper - lower < tol, jnp.where((k == 0) & (upper < lower - 1e-10), -1, face)),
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
            return pt4, k + 1, out, upper, upper2, done

        init = (pt, jnp.int32(0), jnp.int32(-1), big, big, jnp.asarray(False))
        pt, _, face, _, _, _ = lax.while_loop(lambda s: ~s[5] & (s[1] < kmax), body, init)
        return face, pt

    # -- the collision test

    def ccd(self, o1, o2):
        """``mjc_ccd`` with one contact: (contact found, dist, witness points x1, x2, EPA's
        face (its 3 _Vertex) and whether EPA found it)."""
        tol = self.tol
        kinds = (self.t1, self.t2)
        g_sep, g_dist, nsimplex, sim, _, _ = self.gjk(kinds, o1, o2)
        run = (g_dist <= tol) & (nsimplex > 1) & ~g_sep
        pt, status = self.polytope(o1, o2, nsimplex, sim)
        face, pt = self.epa(o1, o2, _where(run & (status == 0), pt, self.empty_poly(
            pt.fv.dtype)._replace(nmap=jnp.int32(0))))
        ok = run & (status == 0) & (face >= 0)
        f = jnp.maximum(face, 0)
        fverts = pt.fverts[f]
        fvert = _take(pt.vert, fverts)
        lam = _tri_affine(fvert.vert[0], fvert.vert[1], fvert.vert[2], pt.fv[f])
        x1, x2 = _lincomb(lam, fvert.vert1), _lincomb(lam, fvert.vert2)
        dist = jnp.where(ok, -jnp.sqrt(pt.dist2[f]), 0.0)
        found = ok & (dist < 0)
        if self.t1 not in ROUND and self.t2 not in ROUND:
            return found, dist, x1, x2, fvert, ok

        # spheres and capsules first as their cores: the contact of the inflated cores
        core = []
        fm = []
        for kind, o in ((self.t1, o1), (self.t2, o2)):
            if kind in ROUND:
                core.append(("point" if kind == "sphere" else "line", o._replace(
                    margin=jnp.zeros_like(o.margin))))
                fm.append(o.size[0] + 0.5 * o.margin)
            else:
                core.append((kind, o))
                fm.append(jnp.zeros_like(o.margin))
        c_sep, c_dist, _, _, c1, c2 = self.gjk((core[0][0], core[1][0]), core[0][1], core[1][1],
                                               cutoff=fm[0] + fm[1])
        n = _normalize3(c2 - c1)
        c1 = c1 + n * fm[0] if self.t1 in ROUND else c1
        c2 = c2 - n * fm[1] if self.t2 in ROUND else c2
        c_dist = c_dist - (fm[0] + fm[1])
        shallow = c_dist + (fm[0] + fm[1]) > tol
        c_found = ~c_sep & (c_dist < 0) & (c_dist <= 0)
        c_found = (c_dist < 0)
        return (jnp.where(shallow, c_found, found), jnp.where(shallow, c_dist, dist),
                jnp.where(shallow, c1, x1), jnp.where(shallow, c2, x2), fvert,
                ok & ~shallow)

    def multicontact(self, o1, o2, fvert, x1, x2):
        """Face clipping of the contact features (``multicontact``): (done, count, dist (4,),
        x1 (4, 3), x2 (4, 3))."""
        t1, t2 = self.t1, self.t2
        dim1, v1i, v1 = _simplex_dim(fvert.index1, fvert.vert1)
        dim2, v2i, v2 = _simplex_dim(fvert.index2, fvert.vert2)
        dirn, dneg = x2 - x1, x1 - x2
        n1, idx1, nn1 = (_box_normals(o1, dim1, v1i, dneg) if t1 == "box" else
                         _mesh_normals(o1, dim1, v1i))
        n2, idx2, nn2 = (_box_normals(o2, dim2, v2i, dirn) if t2 == "box" else
                         _mesh_normals(o2, dim2, v2i))
        valid = lambda k, c: jnp.arange(k) < c
        fi, fj, face_face = _aligned((_dot(n1[:, None], n2[None]) < -FACE_TOL)
                                     & valid(len(n1), nn1)[:, None] & valid(len(n2), nn2)[None])
        edge1 = ~face_face & (dim1 < 3) & (dim1 <= dim2)
        edge2 = ~face_face & ~edge1 & (dim2 < 3)
        e1, end1, ne1 = _edge_normals(t1, o1, dim1, v1, v1i[0])
        e2, end2, ne2 = _edge_normals(t2, o2, dim2, v2, v2i[0])
        # (face, edge) pairs: first by face, then edge
        f1i, e1i, ok1 = _aligned((jnp.abs(_dot(e1[None], n2[:, None])) < EDGE_TOL)
                                 & valid(len(n2), nn2)[:, None] & valid(len(e1), ne1)[None])
        f2i, e2i, ok2 = _aligned((jnp.abs(_dot(e2[None], n1[:, None])) < EDGE_TOL)
                                 & valid(len(n1), nn1)[:, None] & valid(len(e2), ne2)[None])
        go = face_face | (edge1 & ok1) | (edge2 & ok2)

        size = max(4 if "box" in (t1, t2) else 0,
                   *(o.polygons.shape[1] for t, o in ((t1, o1), (t2, o2)) if t == "mesh"))
        face1, nf1 = _face(t1, o1, idx1[jnp.where(edge2, f2i, fi)], size)
        face2, nf2 = _face(t2, o2, idx2[jnp.where(edge1, f1i, fj)], size)
        seg = lambda p, q: jnp.zeros((size, 3), p.dtype).at[0].set(p).at[1].set(q)
        face1 = jnp.where(edge1, seg(v1[0], end1[e1i]), face1)
        face2 = jnp.where(edge2, seg(v2[0], end2[e2i]), face2)
        nf1 = jnp.where(edge1, 2, nf1)
        nf2 = jnp.where(edge2, 2, nf2)

        # clip the edge by the face, or face 2 by face 1
        clipper = jnp.where(edge1, face2, face1)
        nclipper = jnp.where(edge1, nf2, nf1)
        clipped = jnp.where(edge1, face1, face2)
        nclipped = jnp.where(edge1, nf1, nf2)
        n = jnp.where(edge1, n2[f1i], jnp.where(edge2, n1[f2i], n1[fi]))
        wdir = jnp.where(edge1, -n2[f1i], jnp.where(edge2, -n1[f2i], n2[fj]))
        done, count, dist, w1, w2 = _polygon_clip(clipper, nclipper, clipped, nclipped, n, wdir)
        w1, w2 = jnp.where(edge1, w2, w1), jnp.where(edge1, w1, w2)
        return go & done, count, dist, w1, w2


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


def _turned(o, origin, rot):
    """The geom turned by ``rot`` about ``origin`` (``mju_rotateFrame``)."""
    rel = origin - o.pos
    return o._replace(mat=_matmul(rot, o.mat), pos=o.pos - (_rot(rot, rel) - rel))


def _perturbation(normal, j):
    """MuJoCo's multiCCD rotation j (1-4): +-PERTURB_ANGLE about the contact frame's tangents;
    the identity for j = 0."""
    frame = make_frame(normal, jnp.zeros_like(normal))
    axis = jnp.where((j - 1) // 2 == 0, frame[1], frame[2])
    angle = jnp.where((j - 1) % 2 == 0, -PERTURB_ANGLE, PERTURB_ANGLE)
    s = jnp.sin(angle * 0.5)
    q0, q1, q2, q3 = jnp.cos(angle * 0.5), axis[0] * s, axis[1] * s, axis[2] * s
    rot = jnp.array([
        [q0*q0 + q1*q1 - q2*q2 - q3*q3, 2*(q1*q2 - q0*q3), 2*(q1*q3 + q0*q2)],
        [2*(q1*q2 + q0*q3), q0*q0 - q1*q1 + q2*q2 - q3*q3, 2*(q2*q3 - q0*q1)],
        [2*(q1*q3 - q0*q2), 2*(q2*q3 + q0*q1), q0*q0 - q1*q1 - q2*q2 + q3*q3]])
    return jnp.where(j == 0, jnp.eye(3, dtype=normal.dtype), rot)


def _has_polygons(kind, o):
    return kind == "box" or o.polygons is not None


def convex(t1, t2, iterations=CCD_ITERATIONS, tolerance=CCD_TOLERANCE):
    """The pair function of geom types ``t1`` <= ``t2`` (MuJoCo's order) through MuJoCo's
    convex collider (``mjc_Convex``): ``fn(shape1, shape2, margin) -> Found`` with
    ``slots(t1, t2)`` slots."""
    n_slots = slots(t1, t2)
    perturb = not ({"sphere", "ellipsoid"} & {t1, t2})
    both_discrete = t1 in DISCRETE and t2 in DISCRETE

    def pair(s1: Shape, s2: Shape, margin) -> Found:
        dt = s1.pos.dtype
        ccd = _Ccd(t1, t2, dt, iterations, tolerance)
        o1, o2 = _obj(t1, s1, margin), _obj(t2, s2, margin)
        margin = jnp.asarray(margin, dt)
        zero3 = jnp.zeros(3, dt)

        def contact(found, dist, x1, x2):
            pos = (x1 + x2) * 0.5
            return margin + dist, pos, _normalize3(x1 - x2), found

        found0, dist0, x10, x20, fvert, epa_ok = ccd.ccd(o1, o2)
        first = contact(found0, dist0, x10, x20)
        if not perturb:
            return Found(first[0][None], first[1][None], first[2][None], zero3[None],
                         first[3][None])

        # multiCCD: rerun with both geoms turned about the first contact
        multi = both_discrete & ~(margin > 0)
        need = found0 & ~multi

        def body(s):
            j, runs = s
            rot = _perturbation(first[2], j)
            res = ccd.ccd(_turned(o1, first[1], rot), _turned(o2, first[1], rot.T))
            return j + 1, _put(runs, j, contact(*res[:4]))

        runs = (jnp.zeros(5, dt), jnp.zeros((5, 3), dt), jnp.zeros((5, 3), dt),
                jnp.zeros(5, bool))
        runs = _put(runs, 0, first)
        _, runs = lax.while_loop(lambda s: (s[0] < 5) & need, body, (jnp.int32(1), runs))
        dist, pos, normal, valid = runs
        tol = DISTINCT_TOL * jnp.minimum(_rbound(t1, s1), _rbound(t2, s2))
        accepted = valid[0]
        keep = [valid[0]]
        for j in range(1, 5):
            far = [jnp.sqrt(_dot(pos[i] - pos[j], pos[i] - pos[j])) > tol for i in range(j)]
            ok = valid[j] & jnp.all(jnp.stack([f | ~k for f, k in zip(far, keep)]))
            keep.append(ok & need)
        del accepted
        perturbed = compact(Found(jnp.where(jnp.arange(5) == 0, dist, dist[0]), pos, normal,
                                  jnp.zeros((5, 3), dt), jnp.stack(keep)), n_slots)
        if not (both_discrete and _has_polygons(t1, o1) and _has_polygons(t2, o2)):
            return perturbed

        # face clipping (boxes and meshes without margin)
        done, count, mdist, w1, w2 = ccd.multicontact(o1, o2, fvert, x10, x20)
        clip = multi & epa_ok & done & (jnp.min(jnp.where(jnp.arange(MAX_MULTI) < count, mdist,
                                                          jnp.inf)) < 0)
        pos_m = (w1 + w2) * 0.5
        normal_m = _normalize3(w1 - w2)
        pad = n_slots - MAX_MULTI
        clipped = Found(jnp.concatenate([margin + mdist, jnp.zeros(pad, dt)]),
                        jnp.concatenate([pos_m, jnp.zeros((pad, 3), dt)]),
                        jnp.concatenate([normal_m, jnp.zeros((pad, 3), dt)]),
                        jnp.zeros((n_slots, 3), dt),
                        jnp.arange(n_slots) < count)
        return jax.tree_util.tree_map(lambda a, b: jnp.where(clip, a, b), clipped, perturbed)

    pair.__name__ = f"{t1}_{t2}"
    pair.__doc__ = (f"{t1.capitalize()} : {t2}, {n_slots} slot(s), MuJoCo's convex collider "
                    f"(``mjc_Convex``, module notes).")
    return pair


def slots(t1, t2):
    """MuJoCo's ``mj_maxContact`` for a convex pair (multiCCD on): 1 with a sphere or an
    ellipsoid, 5 with a capsule or a cylinder, else (boxes and meshes) 4 without a margin and 5
    with one (5 slots)."""
    if {"sphere", "ellipsoid"} & {t1, t2}:
        return 1
    return 5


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
