"""Pair functions of MuJoCo's ``engine_collision_box.c`` for capsule-box and box-box, written
for one pair of geoms (the driver ``vmap``s them), with the conventions of ``primitives.py``.

They follow MuJoCo 4.2 (the one tested against): ``mjc_BoxBox`` is the separating-axis and
face-clipping collider (MuJoCo >= 3.12); ``mjc_CapsuleBox`` is the classic witness search of
``mjraw_CapsuleBox`` preceded by MuJoCo 4.x's move of a capsule whose segment enters the box out
of it (as MuJoCo Warp's ``capsule_box_shift``; the C source of August 2026 lacks it).

Both are branch-free ports: every branch of the C code is computed and the taken one selected
with ``jnp.where``, loops that keep "the first best" run in MuJoCo's order, and "emit while the
buffer has room" is ``compact``. Sums of products are written out term by term in the C order
(``_dot3``, ``_mat_vec``, ``_mat_t_vec``) so that ties between candidates (faces of aligned
boxes, symmetric capsule poses) are broken as MuJoCo breaks them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .primitives import (
    MINVAL,
    Found,
    Shape,
    compact,
    concat,
    found,
    norm,
    normalize,
    select,
    sphere_box,
)

#: MuJoCo's ``mjMAXVAL``.
MAXVAL = 1e10


def _dot3(a, b):
    """``mju_dot3``, summed in its order."""
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mat_vec(m, v):
    """``mji_mulMatVec3``: ``m @ v``, summed in its order."""
    return m[:, 0] * v[0] + m[:, 1] * v[1] + m[:, 2] * v[2]


def _mat_t_vec(m, v):
    """``mji_mulMatTVec3``: ``m.T @ v``, summed in its order."""
    return m[0] * v[0] + m[1] * v[1] + m[2] * v[2]


def _normalize3(v):
    """``mju_normalize3`` as MuJoCo computes it (times ``1/|v|``, not divided by it)."""
    n = norm(v)
    small = n < MINVAL
    x_axis = jnp.zeros(3, v.dtype).at[0].set(1.0)
    return jnp.where(small, x_axis, v * (1 / jnp.where(small, 1.0, n)))


def _empty(n, dtype) -> Found:
    """``n`` invalid slots."""
    return Found(jnp.zeros(n, dtype), jnp.zeros((n, 3), dtype), jnp.zeros((n, 3), dtype),
                 jnp.zeros((n, 3), dtype), jnp.zeros(n, bool))


def _mask(f: Found, keep) -> Found:
    """``f`` with every slot invalid where ``keep`` (a scalar) is false."""
    return f._replace(valid=f.valid & keep)


# --------------------------------------------------------------------------------------------
# capsule : box


def _min_ratio(current, num, den):
    """``e = num / den; if (e < current) current = e`` for ``num >= 0``, ``den >= 0``: a zero
    ``den`` gives +inf (or NaN) in C, which never replaces ``current``."""
    ok = den != 0
    e = num / jnp.where(ok, den, 1.0)
    return jnp.where(ok & (e < current), e, current)


#: The capsule-box edge candidates in MuJoCo's order: (axis j, corner i with bit j clear).
_CAPSULE_EDGES = [(j, i) for j in range(3) for i in range(8) if not i & (1 << j)]


def _capsule_edge(j, signs, pos, halfaxis, size, hl):
    """Nearest points of the capsule segment and the box edge along axis ``j`` through the
    corner ``signs * size``: ``(ok, squared distance, segment parameter x2, edge parameter
    x1, clamp code 3 * s1 + s2)``, where ``s`` is 0 / 1 / 2 for the lower end / inside / upper
    end. (``vmap``-ed over the 12 edges.)"""
    corner = (signs * size).at[j].set(0.0)
    dif = corner - pos
    ma = size[j] * size[j]
    mb = -size[j] * halfaxis[j]
    mc = hl * hl
    u = -size[j] * dif[j]
    v = _dot3(halfaxis, dif)
    det = ma * mc - mb * mb
    ok = jnp.abs(det) >= MINVAL  # C: parallel to the edge, skipped
    idet = 1 / jnp.where(ok, det, 1.0)
    x1 = (mc * u - mb * v) * idet
    x2 = (ma * v - mb * u) * idet

    hi, lo = x1 > 1, x1 < -1
    s1 = jnp.where(hi, 2, jnp.where(lo, 0, 1))
    x2 = jnp.where(hi, (v - mb) * (1 / mc), jnp.where(lo, (v + mb) * (1 / mc), x2))
    x1 = jnp.where(hi, 1.0, jnp.where(lo, -1.0, x1))

    hi, lo = x2 > 1, x2 < -1
    s2 = jnp.where(hi, 2, jnp.where(lo, 0, 1))
    x1b = jnp.where(hi, (u - mb) * (1 / ma), (u + mb) * (1 / ma))
    # the re-solved x1 keeps the first clamp's s1 when it needs no clamp of its own
    s1b = jnp.where(x1b > 1, 2, jnp.where(x1b < -1, 0, s1))
    x1 = jnp.where(hi | lo, jnp.clip(x1b, -1.0, 1.0), x1)
    s1 = jnp.where(hi | lo, s1b, s1)
    x2 = jnp.where(hi, 1.0, jnp.where(lo, -1.0, x2))

    dif = (corner - pos) + halfaxis * -x2
    dif = dif.at[j].add(size[j] * x1)
    return ok, _dot3(dif, dif), x2, x1, s1 * 3 + s2


def _segment_box_depth(pos, axis, hl, size):
    """How deep the capsule's segment ``pos + t axis``, ``|t| <= hl`` (box frame), is inside
    the box, and the direction out: the nearest plane of the box-segment zonotope, over the
    box's face normals and the box axes crossed with the segment (skipped where parallel).
    Not positive where the segment misses the box."""
    depth = jnp.asarray(MAXVAL, pos.dtype)
    out = jnp.zeros(3, pos.dtype)
    for k in range(6):
        c = jnp.zeros(3, pos.dtype).at[k % 3].set(1.0)
        ok = True
        if k >= 3:
            c, length = normalize(jnp.cross(c, axis))
            ok = length >= MINVAL
        cp = _dot3(c, pos)
        d = (jnp.abs(size[0] * c[0]) + jnp.abs(size[1] * c[1]) + jnp.abs(size[2] * c[2])
             + hl * jnp.abs(_dot3(c, axis)) - jnp.abs(cp))
        take = ok & (d < depth)
        depth = jnp.where(take, d, depth)
        out = jnp.where(take, jnp.where(cp < 0, -c, c), out)
    return depth, out


def capsule_box(capsule: Shape, box: Shape, margin) -> Found:
    """Capsule : box, 4 slots (``mj_maxContact``), of which at most the first two are used
    (``mjc_CapsuleBox``). A capsule whose segment enters the box is first moved out along the
    nearest plane of the box-segment zonotope, until its surface touches the box (MuJoCo 4.x;
    distances and positions are shifted back after). Then the point of the segment closest to
    the box (an end against a face, or the nearest points of the segment and one of the 12
    edges), plus, where the segment lies along the box within 45 degrees, a second point
    towards the farthest point of the segment still above the box; each point is a sphere-box
    test."""
    dtype = box.size.dtype
    margin = jnp.asarray(margin, dtype)
    size = box.size
    radius, hl = capsule.size[0], capsule.size[1]

    # move a segment that enters the box out of it (the witness search below needs it outside)
    depth, exit_dir = _segment_box_depth(_mat_t_vec(box.mat, capsule.pos - box.pos),
                                         _mat_t_vec(box.mat, capsule.mat[:, 2]), hl, size)
    shift = jnp.where(depth > 0, depth + radius, 0.0)
    offset = _mat_vec(box.mat, exit_dir) * shift
    capsule = capsule._replace(pos=capsule.pos + offset)

    # the capsule in the box frame
    pos = _mat_t_vec(box.mat, capsule.pos - box.pos)
    axis = _mat_t_vec(box.mat, capsule.mat[:, 2])
    halfaxis = axis * hl
    axisdir = sum((halfaxis[k] > 0).astype(jnp.int32) << k for k in range(3))

    bestdistmax = margin + 2 * (radius + hl + size[0] + size[1] + size[2])
    bestdist = bestdistmax
    bestsegmentpos = jnp.zeros((), dtype)
    bestboxpos = jnp.zeros((), dtype)
    cltype = jnp.int32(-4)  # -3 / -1: an end at a face; 0..8: an edge (3 * s1 + s2)
    clface = jnp.int32(-1)
    clcorner = jnp.int32(0)
    cledge = jnp.int32(0)

    # an end of the segment closest to a face (clamped along at most one axis)
    for i in (-1, 1):
        end = pos + halfaxis * i
        out = (end < -size) | (end > size)
        dif = jnp.clip(end, -size, size) - end
        dist = _dot3(dif, dif)
        face = jnp.where(out[2], 2, jnp.where(out[1], 1, jnp.where(out[0], 0, -1)))
        take = (jnp.sum(out) <= 1) & (dist < bestdist)
        bestdist = jnp.where(take, dist, bestdist)
        bestsegmentpos = jnp.where(take, float(i), bestsegmentpos)
        cltype = jnp.where(take, -2 + i, cltype)
        clface = jnp.where(take, face, clface)

    # the 12 edges, computed together, then kept in MuJoCo's order (the first of equals)
    js = jnp.array([j for j, _ in _CAPSULE_EDGES], jnp.int32)
    signs = jnp.array([[1.0 if i & (1 << k) else -1.0 for k in range(3)]
                       for _, i in _CAPSULE_EDGES], dtype)
    edges = jax.vmap(_capsule_edge, (0, 0, None, None, None, None))(js, signs, pos, halfaxis,
                                                                    size, hl)
    for e, (j, i) in enumerate(_CAPSULE_EDGES):
        ok, dist, x2, x1, c1 = (x[e] for x in edges)
        take = ok & (dist < bestdist - MINVAL)
        bestdist = jnp.where(take, dist, bestdist)
        bestsegmentpos = jnp.where(take, x2, bestsegmentpos)
        bestboxpos = jnp.where(take, x1, bestboxpos)
        clcorner = jnp.where(take, i + (1 << j) * (c1 // 6), clcorner)
        cledge = jnp.where(take, j, cledge)
        cltype = jnp.where(take, c1, cltype)

    bsp = bestsegmentpos
    ha_abs = jnp.abs(halfaxis)
    flt = lambda x: jnp.asarray(x, dtype)

    # closest at a box corner: a second point along an edge or a face from that corner,
    # unless the segment points at (or away from) the corner
    c1 = axisdir ^ clcorner
    single = (c1 == 1) | (c1 == 2) | (c1 == 4)
    mul = jnp.where(single, flt(1), flt(-1))
    de = jnp.where(single, 1 - bsp, 1 + bsp)  # distances to the segment's ends
    dp = jnp.where(single, 1 + bsp, 1 - bsp)
    c1n = jnp.where(single, c1, 7 - c1)
    ax = jnp.where(c1n == 1, 0, jnp.where(c1n == 2, 1, 2))
    ax1, ax2 = (ax + 1) % 3, (ax + 2) % 3
    along_edge = _min_ratio(de, 2 * size[ax], ha_abs[ax]) * mul
    along_face = _min_ratio(_min_ratio(dp, 2 * size[ax1], ha_abs[ax1]), 2 * size[ax2],
                            ha_abs[ax2]) * -mul
    second_corner = jnp.where((c1 == 0) | (c1 == 7), flt(-4),
                              jnp.where(axis[ax] * axis[ax] > 0.5, along_edge, along_face))

    # closest inside an edge: a second point only for a crossing (not T-shaped) segment
    c1 = (axisdir ^ clcorner) & (7 - (1 << cledge))
    crossing = (c1 == 1) | (c1 == 2) | (c1 == 4)
    ax = cledge
    ax1, ax2 = (ax + 1) % 3, (ax + 2) % 3
    ax1 = jnp.where(jnp.abs(axis[ax1]) > jnp.abs(axis[ax2]), ax2, ax1)  # the flatter face
    ax2 = 3 - ax - ax1
    up = ((c1 >> ax2) & 1) != 0
    mul = jnp.where(up, flt(1), flt(-1))
    second = _min_ratio(jnp.where(up, 1 - bsp, 1 + bsp), 2 * size[ax2], ha_abs[ax2])
    e2 = jnp.where((((axisdir >> ax) & 1) != 0) == up, 1 - bestboxpos, 1 + bestboxpos)
    second = _min_ratio(second, size[ax] * e2, ha_abs[ax])
    second_edge = jnp.where(crossing, second * mul, flt(-4))

    # closest at an end outside a face: the other end, pulled back to the box's side planes
    mul = jnp.where(cltype == -3, flt(1), flt(-1))
    other = pos + halfaxis * -mul
    second = flt(2)
    for i in range(3):
        nonzero = halfaxis[i] != 0  # C: +-inf or NaN, never taken
        den = jnp.where(nonzero, halfaxis[i], 1.0)
        for bound in (size[i], -size[i]):
            e1 = (bound - other[i]) / den * mul
            take = (i != clface) & nonzero & (e1 > 0) & (e1 < second)
            second = jnp.where(take, e1, second)
    second_face = jnp.where(clface == -1, flt(-4), second * mul)

    secondpos = jnp.where(cltype >= 0,
                          jnp.where(cltype // 3 != 1, second_corner, second_edge),
                          second_face)

    # the sphere-box tests run in the box frame (as MuJoCo's): a centre taken to the world and
    # back would round at the scale of the world position
    local_box = Shape(jnp.zeros(3, dtype), jnp.eye(3, dtype=dtype), size)

    def sphere_at(x):
        """Sphere-box test of the capsule's sphere at segment parameter ``x``, in the world,
        shifted back."""
        f = sphere_box(Shape(pos + halfaxis * x, capsule.mat, capsule.size), local_box,
                       margin + shift)
        world = jax.vmap(lambda v: _mat_vec(box.mat, v))
        return f._replace(dist=f.dist - shift, pos=world(f.pos) + box.pos - 0.5 * offset,
                          normal=world(f.normal))

    first = sphere_at(bsp)
    second = _mask(sphere_at(secondpos + bsp), secondpos > -3)
    return _mask(compact(concat(first, second, _empty(2, dtype)), 4), cltype != -4)


# --------------------------------------------------------------------------------------------
# box : box

#: MuJoCo's rounding scales (``mjBOXBOX_*``), double and single (``mjUSESINGLE``) builds:
#: separation slack per unit of summed half sizes, sin^2 below which an edge-cross axis is
#: noise, axis component below which a support corner is ambiguous, squared relative radius
#: of duplicate clipped vertices.
_BOXBOX_EPS = {64: dict(sep=1e-13, par=1e-16, sgn=1e-9, dup=1e-14),
               32: dict(sep=1e-6, par=1e-7, sgn=1e-5, dup=1e-10)}
_EDGEBIAS = 1e-6  # relative penalty of an edge axis on near-ties with a face axis
_MAXVERT = 12  # the clipped polygon's capacity in MuJoCo


def _edge_axis(rot, i, j):
    """Axis ``i`` of box 1 crossed with axis ``j`` of box 2, in the box 1 frame (traced
    ``i``, ``j``)."""
    i1, i2 = (i + 1) % 3, (i + 2) % 3
    return jnp.zeros(3, rot.dtype).at[i1].set(-rot[i2, j]).at[i2].set(rot[i1, j])


def _separating_axis(s1, s2, rot, pos21, pos12, septol, eps):
    """Stage 1 of ``mjc_BoxBox``: (separated, code, best face separation, its code) over the
    15 candidate axes; code 0..2 a face of box 1, 3..5 of box 2, 6 + 3 i + j the edge pair
    (i, j)."""
    rotabs = jnp.abs(rot)
    separated = jnp.zeros((), bool)
    sep_best = jnp.asarray(-MAXVAL, rot.dtype)
    code = jnp.int32(-1)
    for i in range(3):
        radius2 = rotabs[i, 0] * s2[0] + rotabs[i, 1] * s2[1] + rotabs[i, 2] * s2[2]
        sep = jnp.abs(pos21[i]) - s1[i] - radius2
        separated |= sep > septol
        better = sep > sep_best
        sep_best, code = jnp.where(better, sep, sep_best), jnp.where(better, i, code)
    for j in range(3):
        radius1 = rotabs[0, j] * s1[0] + rotabs[1, j] * s1[1] + rotabs[2, j] * s1[2]
        sep = jnp.abs(pos12[j]) - s2[j] - radius1
        separated |= sep > septol
        better = sep > sep_best
        sep_best, code = jnp.where(better, sep, sep_best), jnp.where(better, 3 + j, code)
    sep_face, code_face = sep_best, code

    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            ax1, ax2 = -rot[i2, j], rot[i1, j]
            norm2 = ax1 * ax1 + ax2 * ax2
            ok = ~(norm2 < eps["par"])  # nearly parallel edges: covered by the faces
            inv = 1 / jnp.sqrt(jnp.where(ok, norm2, 1.0))
            ax1, ax2 = ax1 * inv, ax2 * inv
            radius1 = s1[i1] * jnp.abs(ax1) + s1[i2] * jnp.abs(ax2)
            a2_1 = ax1 * rot[i1, j1] + ax2 * rot[i2, j1]
            a2_2 = ax1 * rot[i1, j2] + ax2 * rot[i2, j2]
            radius2 = s2[j1] * jnp.abs(a2_1) + s2[j2] * jnp.abs(a2_2)
            sep = jnp.abs(ax1 * pos21[i1] + ax2 * pos21[i2]) - radius1 - radius2
            separated |= ok & (sep > septol)
            # an edge must beat the faces by a bias: a face gives a multi-point manifold
            better = ok & (sep - _EDGEBIAS * jnp.abs(sep) > sep_best) & (sep > sep_face)
            sep_best = jnp.where(better, sep, sep_best)
            code = jnp.where(better, 6 + 3 * i + j, code)
    return separated, code, sep_best, sep_face, code_face


def _edge_contact(box1, s1, s2, rot, pos21, code, septol, eps) -> Found:
    """Stage 2a of ``mjc_BoxBox``: one contact at the midpoint of the nearest points of the
    two supporting edges (both corners tried where an axis component is ambiguous)."""
    dtype = s1.dtype
    k = jnp.clip(code - 6, 0, 8)
    i, j = k // 3, k % 3
    i1, i2 = (i + 1) % 3, (i + 2) % 3
    j1, j2 = (j + 1) % 3, (j + 2) % 3
    axis = _normalize3(_edge_axis(rot, i, j))
    axis = jnp.where(_dot3(axis, pos21) < 0, -axis, axis)  # from box 1 towards box 2
    a2 = _mat_t_vec(rot, axis)  # the axis in the box 2 frame

    amb = eps["sgn"]
    amb1 = jnp.where(jnp.abs(axis[i1]) < amb, i1, jnp.where(jnp.abs(axis[i2]) < amb, i2, -1))
    amb2 = jnp.where(jnp.abs(a2[j1]) < amb, j1, jnp.where(jnp.abs(a2[j2]) < amb, j2, -1))

    d2 = rot[:, j]
    b = d2[i]
    denom = 1 - b * b
    parallel = denom < MINVAL
    lim1, lim2 = s1[i], s2[j]
    zero3 = jnp.zeros(3, dtype)
    corner1 = zero3.at[i1].set(jnp.where(axis[i1] >= 0, s1[i1], -s1[i1])) \
                   .at[i2].set(jnp.where(axis[i2] >= 0, s1[i2], -s1[i2]))
    corner2 = zero3.at[j1].set(jnp.where(a2[j1] >= 0, -s2[j1], s2[j1])) \
                   .at[j2].set(jnp.where(a2[j2] >= 0, -s2[j2], s2[j2]))
    idx = jnp.arange(3)

    gaps, w1s, w2s = [], [], []
    for v1 in (0, 1):
        for v2 in (0, 1):
            c1 = jnp.where((idx == amb1) & bool(v1), -corner1, corner1)
            cc = jnp.where((idx == amb2) & bool(v2), -corner2, corner2)
            c2 = _mat_vec(rot, cc) + pos21
            e = c2 - c1
            d1e, d2e = e[i], _dot3(d2, e)
            s = jnp.where(parallel, 0.0, (d1e - b * d2e) / jnp.where(parallel, 1.0, denom))
            s = jnp.clip(s, -lim1, lim1)
            t = jnp.clip(b * s - d2e, -lim2, lim2)
            s = jnp.clip(d1e + b * t, -lim1, lim1)
            p1 = c1.at[i].add(s)
            p2 = c2 + d2 * t
            gap = p2 - p1
            run = (v1 == 0 or amb1 >= 0) & (v2 == 0 or amb2 >= 0)
            gaps.append(jnp.where(run, _dot3(gap, gap), jnp.inf))
            w1s.append(p1)
            w2s.append(p2)
    best = jnp.argmin(jnp.stack(gaps))  # the first of equals, as C's strict '<'
    w1, w2 = jnp.stack(w1s)[best], jnp.stack(w2s)[best]

    dist = _dot3(w2 - w1, axis)
    mid = 0.5 * (w1 + w2)
    one = found([dist], [_mat_vec(box1.mat, mid) + box1.pos], [_mat_vec(box1.mat, axis)],
                [zero3], [dist <= septol])
    return concat(one, _empty(7, dtype))


def _clip_half_plane(poly, n, coord, sign, limit, capacity):
    """One Sutherland-Hodgman pass of ``clipHalfPlane``: the first ``n`` rows of ``poly``
    (M, 3), a cyclic polygon, clipped to ``sign * v[coord] <= limit``; each vertex emits
    itself if inside and the crossing point if its edge strictly crosses the line, up to
    ``capacity`` vertices. (MuJoCo's shortcut for an untouched polygon gives the same.)"""
    m = poly.shape[0]
    k = jnp.arange(m)
    live = k < n
    d = sign * poly[:, coord] - limit
    k1 = jnp.where(k + 1 == n, 0, jnp.minimum(k + 1, m - 1))
    q, dq = poly[k1], d[k1]
    keep = live & (d <= 0)
    cross = live & (((d < 0) & (dq > 0)) | ((d > 0) & (dq < 0)))
    t = d / jnp.where(cross, d - dq, 1.0)
    inter = poly + t[:, None] * (q - poly)
    cand = jnp.stack([poly, inter], axis=1).reshape(2 * m, 3)  # p0, x0, p1, x1, ...
    valid = jnp.stack([keep, cross], axis=1).reshape(2 * m)
    take = jnp.nonzero(valid, size=capacity, fill_value=0)[0]
    return cand[take], jnp.minimum(jnp.sum(valid), capacity)


def _face_contact(box1, box2, s1, s2, rot, pos21, pos12, code, margin, eps) -> Found:
    """Stage 2b of ``mjc_BoxBox``: the face of the incident box most opposed to the winning
    (reference) face, clipped to the reference face's side planes; every clipped vertex within
    the margin that is not a near-duplicate is a contact."""
    dtype = s1.dtype
    ref1 = code < 3  # box 1 owns the reference face
    a = jnp.where(ref1, code, code - 3) % 3
    sizeref, sizeinc = jnp.where(ref1, s1, s2), jnp.where(ref1, s2, s1)
    posref, matref = jnp.where(ref1, box1.pos, box2.pos), jnp.where(ref1, box1.mat, box2.mat)
    posoi = jnp.where(ref1, pos21, pos12)  # incident centre in the reference frame
    rinc = jnp.where(ref1, rot, rot.T)  # incident axes (columns) in the reference frame

    sgn = jnp.where(posoi[a] >= 0, 1.0, -1.0).astype(dtype)
    row = rinc[a]
    binc = jnp.argmax(jnp.abs(row))  # first of equals, as C's strict '>'
    tinc = jnp.where(sgn * row[binc] > 0, -1.0, 1.0).astype(dtype)

    # the incident face in (x, y, z): the reference face's in-plane axes and the height
    # above its plane
    ax, ay = (a + 1) % 3, (a + 2) % 3
    bu, bv = (binc + 1) % 3, (binc + 2) % 3
    cs = jnp.stack([ax, ay, a])
    centre = posoi[cs] + tinc * sizeinc[binc] * rinc[cs, binc]
    du = sizeinc[bu] * rinc[cs, bu]
    dv = sizeinc[bv] * rinc[cs, bv]
    flip = jnp.stack([jnp.ones((), dtype), jnp.ones((), dtype), sgn])
    centre = (centre * flip).at[2].add(-sizeref[a])
    du, dv = du * flip, dv * flip
    signs = jnp.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype)
    poly = centre + signs[:, :1] * du + signs[:, 1:] * dv

    n = jnp.int32(4)
    lx, ly = sizeref[ax], sizeref[ay]
    for cap, (coord, sign, limit) in zip((8, _MAXVERT, _MAXVERT, _MAXVERT),
                                         ((0, 1, lx), (0, -1, lx), (1, 1, ly), (1, -1, ly))):
        poly, n = _clip_half_plane(poly, n, coord, sign, limit, cap)

    # accept vertices within the margin, dropping near-duplicates of accepted ones
    dupe2 = eps["dup"] * (lx * lx + ly * ly)
    dx = poly[:, None, 0] - poly[None, :, 0]
    dy = poly[:, None, 1] - poly[None, :, 1]
    close = dx * dx + dy * dy < dupe2  # close[q, k]
    cand = (jnp.arange(_MAXVERT) < n) & (poly[:, 2] <= margin)
    accepted = []
    for k in range(_MAXVERT):
        dupe = jnp.zeros((), bool)
        for q in range(k):
            dupe |= accepted[q] & close[q, k]
        accepted.append(cand[k] & ~dupe)
    accepted = jnp.stack(accepted)

    nsign = jnp.where(ref1, sgn, -sgn)
    normal = nsign * matref[:, a]

    def contact_pos(v):
        local = jnp.zeros(3, dtype).at[ax].set(v[0]).at[ay].set(v[1])
        local = local.at[a].set(sgn * (sizeref[a] + 0.5 * v[2]))
        return _mat_vec(matref, local) + posref

    pos = jax.vmap(contact_pos)(poly)
    zero = jnp.zeros((_MAXVERT, 3), dtype)
    f = Found(poly[:, 2], pos, jnp.broadcast_to(normal, (_MAXVERT, 3)), zero, accepted)
    return compact(f, 8)


def box_box(box1: Shape, box2: Shape, margin) -> Found:
    """Box : box, 8 slots (``mjc_BoxBox``): a separating-axis test over the 15 candidate axes
    (faces preferred on near-ties), then for an edge-pair axis one contact between the two
    supporting edges, for a face axis the other box's most opposed face clipped against the
    face (Sutherland-Hodgman), a contact at each clipped vertex within the margin.

    float32 uses MuJoCo's single-precision tolerances (``mjUSESINGLE``)."""
    dtype = box1.size.dtype
    eps = _BOXBOX_EPS[jnp.finfo(dtype).bits]
    margin = jnp.asarray(margin, dtype)
    s1, s2 = box1.size, box2.size
    pos21 = _mat_t_vec(box1.mat, box2.pos - box1.pos)
    pos12 = _mat_t_vec(box2.mat, box1.pos - box2.pos)
    rot = jnp.stack([_mat_t_vec(box1.mat, box2.mat[:, c]) for c in range(3)], axis=1)
    septol = margin + eps["sep"] * (s1[0] + s1[1] + s1[2] + s2[0] + s2[1] + s2[2])

    separated, code, sep_best, sep_face, code_face = _separating_axis(
        s1, s2, rot, pos21, pos12, septol, eps)

    # an edge axis within ~8 degrees of the best face axis gives way to the face unless it is
    # better by 5% of the face's depth
    k = jnp.clip(code - 6, 0, 8)
    axis = _normalize3(_edge_axis(rot, k // 3, k % 3))
    f = code_face % 3
    face_dot = jnp.where(code_face < 3, jnp.abs(axis[f]), jnp.abs(_dot3(axis, rot[:, f])))
    code = jnp.where((code >= 6) & (face_dot > 0.99)
                     & (sep_best < sep_face + 0.05 * jnp.abs(sep_face) + MINVAL),
                     code_face, code)

    edge = _edge_contact(box1, s1, s2, rot, pos21, code, septol, eps)
    face = _face_contact(box1, box2, s1, s2, rot, pos21, pos12, code, margin, eps)
    return _mask(select(code >= 6, edge, face), ~separated)
