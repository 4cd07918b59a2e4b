"""The capsule-box and box-box pair functions (``jaxdyn.collision.box``) against MuJoCo C.

Each model is two free bodies with one geom each; at a pose ``d.qpos`` MuJoCo's
``mj_forward`` gives the contacts (``d.ncon``, ``d.contact``) and the geoms' world poses, which
are passed to the pair function in MuJoCo's order (the lower geom type first) with MuJoCo's
margin (``margin + gap`` of the two geoms). The valid slots must be MuJoCo's contacts: as many,
packed first, each MuJoCo contact matched to a slot of the same distance, position and normal
(float64 to 1e-10, float32 to 1e-4): in float64 the slot of the same index (MuJoCo's order),
in float32 the nearest one by position. The poses are
random (penetrating, touching, separated), plus named ones: resting boxes, edge-edge, face-edge
and corner contacts, a capsule flat on a face, poking a face, crossing an edge, through the box.

float64 is on for the whole suite (``conftest.py``). Each function is ``jit(vmap(...))``-ed once
per dtype, over batches of ``BATCH`` poses.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdyn.collision import box, driver
from jaxdyn.collision.primitives import Shape

mujoco = pytest.importorskip("mujoco")

BATCH = 512
TOL = {np.float64: 1e-10, np.float32: 1e-4}
FUNCTIONS = {"capsule_box": box.capsule_box, "box_box": box.box_box}
BATCHED = {name: jax.jit(jax.vmap(fn, in_axes=(0, 0, None))) for name, fn in FUNCTIONS.items()}

MJCF = """
<mujoco>
  <option gravity="0 0 0"/>
  <worldbody>
    <body><freejoint/><geom type="{t1}" size="{s1}" margin="{m1}" gap="{g1}"/></body>
    <body><freejoint/><geom type="{t2}" size="{s2}" margin="{m2}" gap="{g2}"/></body>
  </worldbody>
</mujoco>
"""

# (geom 0, geom 1) as (type, MJCF size). The capsule-box model lists the box first: MuJoCo
# swaps the pair so that the capsule is geom 1 of its contacts.
PAIRS = {
    "capsule_box": (("box", "0.4 0.3 0.5"), ("capsule", "0.2 0.5")),
    "box_box": (("box", "0.5 0.3 0.2"), ("box", "0.4 0.35 0.25")),
}


def _model(geoms, margin=(0.0, 0.0), gap=(0.0, 0.0)):
    (t1, s1), (t2, s2) = geoms
    return mujoco.MjModel.from_xml_string(MJCF.format(
        t1=t1, s1=s1, t2=t2, s2=s2, m1=margin[0], m2=margin[1], g1=gap[0], g2=gap[1]))


def _quat(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def _mul(q1, q2):
    """The quaternion product ``q1 q2``."""
    w1, v1, w2, v2 = q1[0], np.asarray(q1[1:]), q2[0], np.asarray(q2[1:])
    return np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]


def _quat_z_to(v):
    """The rotation taking the z axis to ``v``."""
    v = np.asarray(v, float) / np.linalg.norm(v)
    axis = np.cross([0.0, 0.0, 1.0], v)
    s = np.linalg.norm(axis)
    return np.array([1.0, 0, 0, 0]) if s < 1e-12 else _quat(axis, np.arctan2(s, v[2]))


def _qpos(pos1=(0, 0, 0), quat1=(1, 0, 0, 0), pos2=(0, 0, 0), quat2=(1, 0, 0, 0)):
    return np.concatenate([pos1, quat1, pos2, quat2]).astype(float)


def _random_qpos(rng, n, reach):
    """Body 1 near the origin, body 2 at a random direction and distance below ``reach``, both
    randomly rotated."""
    q = np.zeros((n, 14))
    q[:, 0:3] = rng.normal(size=(n, 3)) * 0.05
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    q[:, 7:10] = direction * rng.uniform(0, reach, (n, 1))
    for o in (3, 10):
        quat = rng.normal(size=(n, 4))
        q[:, o:o + 4] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    return q


def _mujoco(m, qposes):
    """MuJoCo's contacts at each pose (list of (dist, pos, normal) arrays) and the two geoms'
    (pos, mat, size) in MuJoCo's order, stacked over the poses."""
    d = mujoco.MjData(m)
    g1, g2 = (0, 1) if m.geom_type[0] <= m.geom_type[1] else (1, 0)
    contacts, geoms = [], []
    for q in qposes:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        n = d.ncon
        assert all(tuple(d.contact.geom[i]) == (g1, g2) for i in range(n))
        contacts.append((d.contact.dist[:n].copy(), d.contact.pos[:n].copy(),
                         d.contact.frame[:n, :3].copy()))
        geoms.append([(d.geom_xpos[g].copy(), d.geom_xmat[g].reshape(3, 3).copy(),
                       m.geom_size[g].copy()) for g in (g1, g2)])
    stack = lambda k, part: np.stack([g[k][part] for g in geoms])
    shapes = [tuple(stack(k, part) for part in range(3)) for k in (0, 1)]
    return contacts, shapes


def _jaxdyn(name, shapes, margin, dtype):
    """The pair function at every pose (batches of ``BATCH``, the last one padded)."""
    n = shapes[0][0].shape[0]
    pad = -n % BATCH
    arrays = [tuple(np.concatenate([x, np.repeat(x[:1], pad, 0)]).astype(dtype) for x in s)
              for s in shapes]
    parts = []
    for start in range(0, n + pad, BATCH):
        sl = slice(start, start + BATCH)
        s1, s2 = (Shape(*(jnp.asarray(x[sl]) for x in s)) for s in arrays)
        parts.append(jax.tree_util.tree_map(np.asarray, BATCHED[name](
            s1, s2, jnp.asarray(margin, dtype))))
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n], *parts)


def _compare(found, contacts, dtype, ordered=True):
    """Assert that the valid slots are MuJoCo's contacts; returns the largest error."""
    assert not found.tangent.any()
    worst = 0.0
    for k, (dist, pos, normal) in enumerate(contacts):
        valid = found.valid[k]
        n = len(dist)
        assert valid.sum() == n, f"pose {k}: {valid.sum()} contacts, MuJoCo {n}"
        assert valid[:n].all(), f"pose {k}: valid slots not packed first"
        free = list(range(n))
        for c in range(n):
            # slot c itself in MuJoCo's order, else the nearest slot not matched yet
            j = c if ordered else min(free, key=lambda s: np.linalg.norm(found.pos[k, s] - pos[c]))
            free.remove(j)
            err = max(abs(found.dist[k, j] - dist[c]),
                      np.abs(found.pos[k, j] - pos[c]).max(),
                      np.abs(found.normal[k, j] - normal[c]).max())
            assert err <= TOL[dtype], f"pose {k}, contact {c}: error {err:.2e}"
            worst = max(worst, err)
    return worst


def _check(name, qposes, margin=(0.0, 0.0), gap=(0.0, 0.0)):
    """Float64 against MuJoCo at ``qposes``: (largest error, number of poses with 0..8
    contacts, MuJoCo's contacts, the geoms)."""
    contacts, shapes = _mujoco(_model(PAIRS[name], margin, gap), qposes)
    found = _jaxdyn(name, shapes, sum(margin) + sum(gap), np.float64)
    counts = np.bincount([len(c[0]) for c in contacts], minlength=9)
    return _compare(found, contacts, np.float64), counts, contacts, shapes


# --------------------------------------------------------------------------------------------


def test_registered_in_driver():
    assert driver.PAIR_FUNCTIONS[("capsule", "box")] == (box.capsule_box, 4)
    assert driver.PAIR_FUNCTIONS[("box", "box")] == (box.box_box, 8)


@pytest.mark.parametrize("name", ["capsule_box", "box_box"])
def test_random_poses(name):
    """2048 random poses: no contact, one, two (capsule) or up to eight (boxes)."""
    rng = np.random.default_rng(0)
    qposes = _random_qpos(rng, 4 * BATCH, 1.3)
    worst, counts, contacts, shapes = _check(name, qposes)
    print(f"{name}: {len(qposes)} poses, contacts per pose {counts.tolist()}, max error "
          f"{worst:.1e}")
    assert counts[0] > 100 and counts[1] > 100 and counts[2] > 50
    if name == "box_box":
        assert counts[3:5].sum() > 100 and counts[5:].sum() > 100
        # edge-edge contacts: a normal along no face axis of either box
        normals = np.array([c[2][0] for c in contacts if len(c[0]) == 1])
        single = np.array([len(c[0]) == 1 for c in contacts])
        axes = np.concatenate([shapes[0][1][single], shapes[1][1][single]], axis=2)
        along = np.abs(np.einsum("ki,kij->kj", normals, axes)).max(axis=1)
        print(f"  edge-edge contacts: {(along < 0.999).sum()}")
        assert (along < 0.999).sum() > 100
    else:
        # segment inside the box (moved out first): deeper than the radius
        radius = shapes[0][2][0, 0]
        deep = sum(len(c[0]) > 0 and c[0].min() < -radius for c in contacts)
        print(f"  segment inside the box: {deep}")
        assert deep > 100


@pytest.mark.parametrize("name", ["capsule_box", "box_box"])
def test_random_poses_with_margin(name):
    """Positive margins and a gap (MuJoCo passes margin + gap, 0.1): contacts at a distance,
    some beyond the margin (0.07)."""
    rng = np.random.default_rng(1)
    qposes = _random_qpos(rng, BATCH, 1.5)
    worst, counts, contacts, _ = _check(name, qposes, margin=(0.05, 0.02), gap=(0.03, 0.0))
    print(f"{name} with margin: contacts per pose {counts.tolist()}, max error {worst:.1e}")
    assert max(c[0].max() for c in contacts if len(c[0])) > 0.07  # some in the gap


@pytest.mark.parametrize("name", ["capsule_box", "box_box"])
def test_float32(name):
    """float32 (MuJoCo's single-precision tolerances in box-box) agrees to 1e-4, apart from
    poses within float32 rounding of one of MuJoCo's decisions."""
    rng = np.random.default_rng(2)
    qposes = _random_qpos(rng, BATCH, 1.3)
    m = _model(PAIRS[name])
    contacts, shapes = _mujoco(m, qposes)
    found = _jaxdyn(name, shapes, 0.0, np.float32)
    agree, worst = 0, 0.0
    for k in range(len(qposes)):
        one = jax.tree_util.tree_map(lambda x, k=k: x[k:k + 1], found)
        try:
            worst = max(worst, _compare(one, contacts[k:k + 1], np.float32, ordered=False))
            agree += 1
        except AssertionError:
            pass
    print(f"{name} float32: {agree} of {len(qposes)} poses agree, max error {worst:.1e}")
    assert agree >= 0.99 * len(qposes)


# (pair, description, qpos, number of contacts)
S2 = np.sqrt(2.0)
CASES = [
    # box 1 (0.5, 0.3, 0.2) at the origin, box 2 (0.4, 0.35, 0.25)
    ("box_box", "box 2 resting on box 1, turned, overhanging", _qpos(
        pos2=(0.02, -0.01, 0.449), quat2=_quat([0, 0, 1], 0.1)), 5),
    ("box_box", "box 2 resting on box 1, aligned", _qpos(pos2=(0.0, 0.0, 0.4499)), 4),
    ("box_box", "box 2 resting on its side on box 1, turned", _qpos(
        pos2=(0.03, -0.005, 0.2 + 0.35 - 0.01),
        quat2=_mul(_quat([0, 0, 1], 0.1), _quat([1, 0, 0], np.pi / 2))), 4),
    ("box_box", "box 2 turned on a wide box 1 (octagon)", _qpos(
        pos2=(0.0, 0.0, 0.2 + 0.25 - 0.01), quat2=_quat([0, 0, 1], np.pi / 4)), 8),
    ("box_box", "box 2 on its edge on box 1's face", _qpos(
        pos2=(0.0, 0.0, 0.2 + 0.35 * np.sin(0.7) + 0.25 * np.cos(0.7) - 0.01),
        quat2=_quat([1, 0, 0], 0.7)), 2),
    ("box_box", "box 2 on a corner", _qpos(
        pos2=(0.0, 0.0, 0.2 + np.linalg.norm([0.4, 0.35, 0.25]) - 0.01),
        quat2=_quat(np.cross([0.4, 0.35, 0.25], [0, 0, -1]),
                    np.arccos(-0.25 / np.linalg.norm([0.4, 0.35, 0.25])))), 1),
    ("box_box", "crossing edges", _qpos(
        quat1=_quat([1, 0, 0], np.pi / 4),
        pos2=(0.0, 0.0, (0.3 + 0.2) / S2 + (0.4 + 0.25) / S2 - 0.01),
        quat2=_quat([0, 1, 0], np.pi / 4)), 1),
    # capsule (r 0.2, half length 0.5), box (0.4, 0.3, 0.5)
    ("capsule_box", "capsule lying on the top face", _qpos(
        pos1=(0, 0, 0), pos2=(0.0, 0.0, 0.5 + 0.2 - 0.01), quat2=_quat_z_to([1, 0, 0])), 2),
    ("capsule_box", "capsule lying on the top face, tilted", _qpos(
        pos2=(0.05, 0.1, 0.5 + 0.2 - 0.02), quat2=_quat_z_to([1, 0.3, 0.05])), 2),
    ("capsule_box", "capsule end poking the top face", _qpos(
        pos2=(0.1, -0.05, 0.5 + 0.5 + 0.2 - 0.03), quat2=_quat_z_to([0.2, 0.1, 1])), 1),
    ("capsule_box", "capsule crossing a top edge", _qpos(
        pos2=(0.4 + 0.1, 0.0, 0.5 + 0.1), quat2=_quat_z_to([1, 0, -0.3])), None),
    ("capsule_box", "capsule across a vertical edge", _qpos(
        pos2=(0.4 + 0.12, 0.3 + 0.12, 0.1), quat2=_quat_z_to([1, -1, 0.2])), None),
    ("capsule_box", "capsule cutting a top corner (equidistant edges: MuJoCo's order)",
     _qpos(pos2=(-0.3, 0.2, 0.65), quat2=_quat_z_to([1, 1, 0])), 1),
    ("capsule_box", "capsule through the box (moved out first)", _qpos(
        pos2=(0.05, 0.0, 0.1), quat2=_quat_z_to([1, 0.2, 0])), 2),
]


@pytest.mark.parametrize("name", ["capsule_box", "box_box"])
def test_named_poses(name):
    cases = [c for c in CASES if c[0] == name]
    m = _model(PAIRS[name])
    contacts, shapes = _mujoco(m, [c[2] for c in cases])
    for (_, what, _, n), c in zip(cases, contacts):
        print(f"{name}: {what}: {len(c[0])} contacts")
        assert n is None or len(c[0]) == n, what
    for dtype in (np.float64, np.float32):
        _compare(_jaxdyn(name, shapes, 0.0, dtype), contacts, dtype, dtype == np.float64)


def _loss(name):
    """A scalar of every valid slot (distance, position, normal), weighted per slot."""
    fn = FUNCTIONS[name]

    def loss(p1, r1, p2, r2, s1, s2):
        f = fn(Shape(p1, r1, s1), Shape(p2, r2, s2), 0.0)
        w = jnp.arange(1.0, f.dist.shape[0] + 1)
        per_slot = (w * f.dist + f.pos @ jnp.array([0.3, -0.2, 0.5])
                    + f.normal @ jnp.array([0.1, 0.2, 0.3]))
        return jnp.sum(jnp.where(f.valid, per_slot, 0.0))

    return jax.jit(jax.vmap(jax.value_and_grad(loss, argnums=(0, 2))))


@pytest.mark.parametrize("name", ["capsule_box", "box_box"])
def test_position_gradients(name):
    """Finite gradients at every pose (deep, resting, touching), and equal to central
    differences of the positions wherever a step of 1e-6 changes no branch (nearly all)."""
    rng = np.random.default_rng(3)
    qposes = np.concatenate([_random_qpos(rng, 256, 1.0),
                             np.stack([c[2] for c in CASES if c[0] == name])])
    contacts, shapes = _mujoco(_model(PAIRS[name]), qposes)
    f = _loss(name)
    (p1, r1, s1), (p2, r2, s2) = shapes
    _, (g1, g2) = f(p1, r1, p2, r2, s1, s2)
    assert np.isfinite(g1).all() and np.isfinite(g2).all()

    t1, t2 = rng.normal(size=p1.shape), rng.normal(size=p2.shape)
    eps = 1e-6
    plus, _ = f(p1 + eps * t1, r1, p2 + eps * t2, r2, s1, s2)
    minus, _ = f(p1 - eps * t1, r1, p2 - eps * t2, r2, s1, s2)
    fd = (np.asarray(plus) - np.asarray(minus)) / (2 * eps)
    jvp = np.sum(np.asarray(g1) * t1, 1) + np.sum(np.asarray(g2) * t2, 1)
    touching = np.array([len(c[0]) > 0 for c in contacts])
    agree = np.abs(fd - jvp) <= 1e-5 * np.maximum(1.0, np.abs(fd))
    print(f"{name}: gradients agree with central differences at {agree[touching].sum()} of "
          f"{touching.sum()} poses in contact")
    assert agree[touching].mean() >= 0.98 and agree[~touching].all()
