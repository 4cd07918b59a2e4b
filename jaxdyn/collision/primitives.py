"""Pair functions of the primitive geoms, MuJoCo's ``engine_collision_primitive.c`` and the
sphere-box test of ``engine_collision_box.c``, written for one pair of geoms (the driver
``vmap``s them over every pair of a kind).

Every function takes the two geoms as ``Shape`` (world position (3,), world rotation (3, 3)
whose columns are the geom's axes, MuJoCo's ``geom_size`` (3,)) in MuJoCo's order (the lower
geom type first) and the detection margin, and returns a ``Found`` of fixed size ``n`` (MuJoCo's
``mj_maxContact`` for the pair): per slot the signed distance (negative: penetration), the
contact position (midway between the surfaces), the normal from geom 1 to geom 2, a first
tangent (zero where MuJoCo leaves the frame to ``mju_makeFrame``) and whether the slot holds a
contact. Where MuJoCo returns fewer contacts than slots, the slots it would fill are the valid
ones, in its order; branches of the C code are ``jnp.where`` selections, so one program serves
every pose.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

#: MuJoCo's ``mjMINVAL``.
MINVAL = 1e-15


class Shape(NamedTuple):
    """A geom as a pair function sees it: ``pos`` (3,) and ``mat`` (3, 3) in the world (the
    columns of ``mat`` are the geom's x, y, z axes), ``size`` (3,) (MuJoCo's ``geom_size``:
    sphere (r, -, -), capsule and cylinder (r, half length, -), box half sizes, plane (half x,
    half y, -)), and for a mesh ``vert`` (V, 3) its vertices in the geom frame with
    ``vert_valid`` (V,), ``neighbors`` (V, K) (-1 padded: the vertex graph MuJoCo walks) and
    ``rbound`` () its bounding radius."""

    pos: jax.Array
    mat: jax.Array
    size: jax.Array
    rbound: jax.Array | None = None
    vert: jax.Array | None = None
    vert_valid: jax.Array | None = None
    neighbors: jax.Array | None = None


class Found(NamedTuple):
    """``n`` contact slots of one geom pair: ``dist`` (n,), ``pos`` (n, 3), ``normal`` (n, 3)
    (geom 1 to geom 2), ``tangent`` (n, 3) and ``valid`` (n,) bool."""

    dist: jax.Array
    pos: jax.Array
    normal: jax.Array
    tangent: jax.Array
    valid: jax.Array


def found(dist, pos, normal, tangent, valid) -> Found:
    """A ``Found`` of slots given as lists (one entry per slot), stacked."""
    stack = lambda xs: jnp.stack([jnp.asarray(x) for x in xs])
    return Found(stack(dist), stack(pos), stack(normal), stack(tangent), stack(valid))


def concat(*parts: Found) -> Found:
    """The slots of several ``Found`` one after the other."""
    return Found(*(jnp.concatenate(xs) for xs in zip(*parts)))


def compact(f: Found, n: int) -> Found:
    """The first ``n`` valid slots of ``f`` in order, then invalid ones: how MuJoCo's
    functions fill their buffer and stop at its size."""
    idx = jnp.nonzero(f.valid, size=n, fill_value=0)[0]
    count = jnp.sum(f.valid)
    take = jax.tree_util.tree_map(lambda x: x[idx], f)
    return take._replace(valid=jnp.arange(n) < count)


def select(cond, a: Found, b: Found) -> Found:
    """``a`` where ``cond`` (a scalar) else ``b``, slot by slot."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(jnp.reshape(cond, (1,) * x.ndim), x, y), a, b)


def norm(v):
    """|v| over the last axis, with a zero (not NaN) derivative at v = 0."""
    sq = jnp.sum(v * v, axis=-1)
    pos = sq > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, sq, 1.0)), 0.0)


def normalize(v):
    """``(v / |v|, |v|)`` of a 3-vector, and ``(1, 0, 0)`` where ``|v| < MINVAL``
    (``mju_normalize3``)."""
    n = norm(v)
    small = n < MINVAL
    x_axis = jnp.zeros(3, v.dtype).at[0].set(1.0)
    return jnp.where(small, x_axis, v / jnp.where(small, 1.0, n)), n


def make_frame(normal, tangent):
    """The contact frame (3, 3), rows (normal, tangent, normal x tangent), from a normal and
    an optional first tangent (zero: none), as ``mju_makeFrame``: the tangent defaults to the
    y axis (the z axis where the normal is close to y), then is made orthogonal to the
    normal."""
    n, _ = normalize(normal)
    y_or_z = jnp.where(jnp.abs(n[1]) < 0.5, jnp.array([0.0, 1.0, 0.0], n.dtype),
                       jnp.array([0.0, 0.0, 1.0], n.dtype))
    t = jnp.where(jnp.dot(tangent, tangent) < 0.25, y_or_z, tangent)
    t, _ = normalize(t - n * jnp.dot(n, t))
    return jnp.stack([n, t, jnp.cross(n, t)])


def _zero3(like):
    return jnp.zeros(3, like.dtype)


# --------------------------------------------------------------------------------------------
# plane


def _plane_sphere_raw(pos1, mat1, pos2, radius, margin):
    """One plane-sphere slot (``mjraw_PlaneSphere``)."""
    normal = mat1[:, 2]
    cdist = jnp.dot(pos2 - pos1, normal)
    dist = cdist - radius
    pos = pos2 - normal * (dist / 2 + radius)
    return dist, pos, normal, _zero3(pos), cdist <= margin + radius


def plane_sphere(plane: Shape, sphere: Shape, margin) -> Found:
    """Plane : sphere, 1 slot (``mjc_PlaneSphere``)."""
    return found(*zip(_plane_sphere_raw(plane.pos, plane.mat, sphere.pos, sphere.size[0],
                                        margin)))


def plane_capsule(plane: Shape, capsule: Shape, margin) -> Found:
    """Plane : capsule, 2 slots: a plane-sphere test at each end, the frames' tangent along
    the capsule axis (``mjc_PlaneCapsule``)."""
    axis = capsule.mat[:, 2]
    segment = capsule.size[1] * axis
    slots = []
    for end in (capsule.pos + segment, capsule.pos - segment):
        dist, pos, normal, _, valid = _plane_sphere_raw(plane.pos, plane.mat, end,
                                                        capsule.size[0], margin)
        slots.append((dist, pos, normal, axis, valid))
    return found(*zip(*slots))


def plane_ellipsoid(plane: Shape, ellipsoid: Shape, margin) -> Found:
    """Plane : ellipsoid, 1 slot: the ellipsoid's support point along minus the plane normal,
    the contact halfway between it and the plane (``mjc_PlaneConvex`` on an ellipsoid)."""
    normal = plane.mat[:, 2]
    axes = ellipsoid.size
    direction = -normalize(axes * (ellipsoid.mat.T @ normal))[0]  # on the unit sphere
    support = ellipsoid.pos + ellipsoid.mat @ (axes * direction)
    dist = jnp.dot(normal, support - plane.pos)
    pos = support - normal * (dist / 2)
    return found([dist], [pos], [normal], [_zero3(pos)], [dist <= margin])


def plane_cylinder(plane: Shape, cyl: Shape, margin) -> Found:
    """Plane : cylinder, 4 slots: the rim's deepest point, its opposite on the other disk,
    and two points of a triangle on the deeper disk (``mjc_PlaneCylinder``)."""
    normal = plane.mat[:, 2]
    axis = cyl.mat[:, 2]
    radius, half = cyl.size[0], cyl.size[1]
    prjaxis = jnp.dot(normal, axis)
    flip = prjaxis > 0  # make the axis point towards the plane
    axis = jnp.where(flip, -axis, axis)
    prjaxis = jnp.where(flip, -prjaxis, prjaxis)
    dist0 = jnp.dot(cyl.pos - plane.pos, normal)
    vec = axis * prjaxis - normal  # -normal without its component along the axis
    len_sq = jnp.dot(vec, vec)
    general = len_sq >= MINVAL * MINVAL
    vec = jnp.where(general, vec * (radius / jnp.sqrt(jnp.where(general, len_sq, 1.0))),
                    cyl.mat[:, 0] * radius)  # a disk parallel to the plane: the x axis
    prjvec = jnp.dot(vec, normal)
    axis = axis * half
    prjaxis = prjaxis * half

    d1 = dist0 + prjaxis + prjvec
    d2 = dist0 - prjaxis + prjvec
    prjvec1 = -prjvec * 0.5
    d3 = dist0 + prjaxis + prjvec1
    first = d1 <= margin
    side, _ = normalize(jnp.cross(vec, axis))
    side = side * (radius * jnp.sqrt(3.0) / 2)
    zero = _zero3(vec)
    p1 = cyl.pos + vec + axis - normal * (d1 * 0.5)
    p2 = cyl.pos + vec - axis - normal * (d2 * 0.5)
    pa = cyl.pos + side + axis - vec * 0.5 - normal * (d3 * 0.5)
    pb = cyl.pos - side + axis - vec * 0.5 - normal * (d3 * 0.5)
    return found([d1, d2, d3, d3], [p1, p2, pa, pb], [normal] * 4, [zero] * 4,
                 [first, first & (d2 <= margin), first & (d3 <= margin), first & (d3 <= margin)])


def plane_box(plane: Shape, box: Shape, margin) -> Found:
    """Plane : box, 4 slots: the first four corners (in MuJoCo's corner order) below the
    margin and on the plane's side of the box centre (``mjc_PlaneBox``)."""
    normal = plane.mat[:, 2]
    dist = jnp.dot(box.pos - plane.pos, normal)
    signs = jnp.array([[(i & 1) * 2 - 1, (i & 2) - 1, (i & 4) // 2 - 1] for i in range(8)],
                      box.size.dtype)
    corners = (signs * box.size) @ box.mat.T  # (8, 3): corner - centre, world axes
    ldist = corners @ normal
    d = dist + ldist
    pos = corners + box.pos - normal * (d / 2)[:, None]
    zero = jnp.zeros((8, 3), box.size.dtype)
    valid = (d <= margin) & (ldist <= 0)
    return compact(Found(d, pos, jnp.broadcast_to(normal, (8, 3)), zero, valid), 4)


# --------------------------------------------------------------------------------------------
# sphere and capsule


def _sphere_sphere_raw(pos1, mat1, r1, pos2, mat2, r2, margin):
    """One sphere-sphere slot (``mjraw_SphereSphere``): coincident centres take the normal
    ``z1 x z2`` (the x axis where those are parallel)."""
    dif = pos1 - pos2
    cdist_sq = jnp.dot(dif, dif)
    min_dist = margin + r1 + r2
    valid = cdist_sq <= min_dist * min_dist
    dist = norm(dif) - r1 - r2
    normal, length = normalize(pos2 - pos1)
    fallback, _ = normalize(jnp.cross(mat1[:, 2], mat2[:, 2]))
    normal = jnp.where(length < MINVAL, fallback, normal)
    pos = pos1 + normal * (r1 + dist / 2)
    return dist, pos, normal, _zero3(pos), valid


def sphere_sphere(s1: Shape, s2: Shape, margin) -> Found:
    """Sphere : sphere, 1 slot (``mjc_SphereSphere``)."""
    return found(*zip(_sphere_sphere_raw(s1.pos, s1.mat, s1.size[0], s2.pos, s2.mat,
                                         s2.size[0], margin)))


def sphere_capsule(sphere: Shape, capsule: Shape, margin) -> Found:
    """Sphere : capsule, 1 slot: a sphere test against the nearest point of the capsule's
    segment (``mjc_SphereCapsule``)."""
    axis = capsule.mat[:, 2]
    half = capsule.size[1]
    x = jnp.clip(jnp.dot(axis, sphere.pos - capsule.pos), -half, half)
    nearest = capsule.pos + axis * x
    return found(*zip(_sphere_sphere_raw(sphere.pos, sphere.mat, sphere.size[0], nearest,
                                         capsule.mat, capsule.size[0], margin)))


def sphere_cylinder(sphere: Shape, cyl: Shape, margin) -> Found:
    """Sphere : cylinder, 1 slot: the side (sphere test at the axis point), a cap (plane test
    on the cap's plane, normal flipped) or the rim (sphere test against a point)
    (``mjc_SphereCylinder``)."""
    radius, height = cyl.size[0], cyl.size[1]
    axis = cyl.mat[:, 2]
    vec = sphere.pos - cyl.pos
    x = jnp.dot(axis, vec)
    a_proj = axis * x
    p_proj = vec - a_proj
    p_proj_sq = jnp.dot(p_proj, p_proj)
    collide_side = jnp.abs(x) < height
    collide_cap = p_proj_sq < radius * radius
    deep = collide_side & collide_cap
    cap_closer = height - jnp.abs(x) < radius - norm(p_proj)
    collide_side = collide_side & ~(deep & cap_closer)
    collide_cap = collide_cap & ~(deep & ~cap_closer)

    r1 = sphere.size[0]
    side = _sphere_sphere_raw(sphere.pos, sphere.mat, r1, a_proj + cyl.pos, cyl.mat, radius,
                              margin)
    top = x > 0
    pos_cap = cyl.pos + axis * jnp.where(top, height, -height)
    flip = jnp.array([-1.0, 1.0, -1.0], cyl.mat.dtype)
    mat_cap = jnp.where(top, cyl.mat, cyl.mat * flip)
    cap = _plane_sphere_raw(pos_cap, mat_cap, sphere.pos, r1, margin)
    cap = (cap[0], cap[1], -cap[2], cap[3], cap[4])  # normal from the sphere to the cylinder
    p_len = jnp.sqrt(jnp.where(p_proj_sq > 0, p_proj_sq, 1.0))
    rim = p_proj * (radius / p_len) + axis * jnp.where(top, height, -height) + cyl.pos
    corner = _sphere_sphere_raw(sphere.pos, sphere.mat, r1, rim, cyl.mat, 0.0, margin)
    pick = lambda a, b, c: jnp.where(collide_side, a, jnp.where(collide_cap, b, c))
    return found(*zip(jax.tree_util.tree_map(pick, side, cap, corner)))


def _capsule_capsule_general(pos1, mat1, s1, pos2, mat2, s2, margin, ma, mb, mc, u, v, det):
    """The non-parallel branch: nearest points of the two segments, one sphere test."""
    safe = jnp.where(jnp.abs(det) >= MINVAL, det, 1.0)
    x1 = (mc * u - mb * v) / safe
    x2 = (ma * v - mb * u) / safe
    x2 = jnp.where(x1 > 1, (v - mb) / mc, jnp.where(x1 < -1, (v + mb) / mc, x2))
    x1 = jnp.clip(x1, -1.0, 1.0)
    x1 = jnp.where(x2 > 1, jnp.clip((u - mb) / ma, -1, 1),
                   jnp.where(x2 < -1, jnp.clip((u + mb) / ma, -1, 1), x1))
    x2 = jnp.clip(x2, -1.0, 1.0)
    axis1, axis2 = mat1[:, 2] * s1[1], mat2[:, 2] * s2[1]
    one = _sphere_sphere_raw(pos1 + axis1 * x1, mat1, s1[0], pos2 + axis2 * x2, mat2, s2[0],
                             margin)
    zero = jnp.zeros((), pos1.dtype)
    empty = (zero, _zero3(pos1), _zero3(pos1), _zero3(pos1), jnp.zeros((), bool))
    return found(*zip(one, empty))


def capsule_capsule(c1: Shape, c2: Shape, margin) -> Found:
    """Capsule : capsule, 2 slots: the nearest points of the two segments (one contact) or,
    for parallel axes, up to two sphere tests at segment ends (``mjc_CapsuleCapsule``)."""
    pos1, mat1, s1, pos2, mat2, s2 = c1.pos, c1.mat, c1.size, c2.pos, c2.mat, c2.size
    axis1, axis2 = mat1[:, 2] * s1[1], mat2[:, 2] * s2[1]
    dif = pos1 - pos2
    ma, mb, mc = jnp.dot(axis1, axis1), -jnp.dot(axis1, axis2), jnp.dot(axis2, axis2)
    u, v = -jnp.dot(axis1, dif), jnp.dot(axis2, dif)
    det = ma * mc - mb * mb
    general = _capsule_capsule_general(pos1, mat1, s1, pos2, mat2, s2, margin, ma, mb, mc, u,
                                       v, det)

    def sphere_test(x1_end, x2_end):
        """Segment 1 at x1 (or the clipped projection of segment 2's end x2)."""
        if x1_end is not None:
            x1 = jnp.asarray(x1_end, pos1.dtype)
            x2 = jnp.clip((v - mb * x1) / mc, -1, 1)
        else:
            x2 = jnp.asarray(x2_end, pos1.dtype)
            x1 = jnp.clip((u - mb * x2) / ma, -1, 1)
        return _sphere_sphere_raw(pos1 + axis1 * x1, mat1, s1[0], pos2 + axis2 * x2, mat2,
                                  s2[0], margin)

    tests = [sphere_test(1.0, None), sphere_test(-1.0, None), sphere_test(None, 1.0),
             sphere_test(None, -1.0)]
    valid = [t[4] for t in tests]
    n12 = valid[0].astype(jnp.int32) + valid[1]
    valid[2] = valid[2] & (n12 < 2)  # the later tests only run while fewer than two
    valid[3] = valid[3] & (n12 + valid[2] < 2)
    tests = [t[:4] + (ok,) for t, ok in zip(tests, valid)]
    parallel = compact(found(*zip(*tests)), 2)
    return select(jnp.abs(det) >= MINVAL, general, parallel)


def sphere_box(sphere: Shape, box: Shape, margin) -> Found:
    """Sphere : box, 1 slot: the sphere centre clamped into the box; a centre inside takes the
    nearest face (``mjc_SphereBox``)."""
    r = sphere.size[0]
    size = box.size
    center = box.mat.T @ (sphere.pos - box.pos)
    clamped = jnp.clip(center, -size, size)
    tmp, dist0 = normalize(clamped - center)
    # centre inside: the nearest face (MuJoCo's first of equals), normal along its axis
    faces = jnp.abs(jnp.stack([-size[0], size[0], -size[1], size[1], -size[2], size[2]])
                    - jnp.repeat(center, 2))
    k = jnp.argmin(faces)
    closest = faces[k]
    nearest = jnp.zeros(3, size.dtype).at[k // 2].set(jnp.where(k % 2 == 1, -1.0, 1.0))
    inside = dist0 <= MINVAL
    pos_local = jnp.where(inside, center + nearest * ((r - closest) / 2),
                          0.5 * clamped + 0.5 * (center + tmp * r))
    normal = box.mat @ jnp.where(inside, nearest, tmp)
    dist = jnp.where(inside, -closest, dist0)
    return found([dist - r], [box.mat @ pos_local + box.pos], [normal], [_zero3(normal)],
                 [dist0 - r <= margin])
