"""``ModelBuilder``: a small API to describe a robot body by body; loaders use it too.

It validates every number (clear errors naming the body and joint), folds fixed joints into
their parent body, and emits a ``Model`` whose bodies are in topological order.

Example::

    b = jaxdyn.ModelBuilder()
    b.add_body("upper", joint="revolute", axis=(0, 1, 0), mass=1.0, com=(0, 0, -0.5))
    b.add_body("lower", parent="upper", joint="revolute", axis=(0, 1, 0),
               xyz=(0, 0, -1.0), mass=1.0, com=(0, 0, -0.5))
    model = b.build()
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from .model import BALL, CONTINUOUS, FIXED, FREE, JOINT_DIMS, REVOLUTE, Model, ModelError

__all__ = ["ModelBuilder", "ModelError", "rpy_matrix"]


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw to a rotation matrix, ``Rz(y) Ry(p) Rx(r)`` (NumPy, float64)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


@dataclasses.dataclass
class _Body:
    name: str
    parent: int  # index into builder bodies, -1 world
    joint: str
    joint_name: str
    axis: np.ndarray
    R: np.ndarray  # joint placement in parent
    p: np.ndarray
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    armature: float
    damping: float
    lower: float
    upper: float


class ModelBuilder:
    """Collects bodies and frames, then ``build()`` makes a ``Model``.

    Args:
        gravity: (3,) gravitational acceleration in the world frame.
        source: a name for error messages (e.g. the file a loader reads).
        invalid_inertia: what a body whose rotational inertia is not positive semi-definite
            gets: ``"raise"`` (default, a ``ModelError``) or ``"warn"`` (a warning naming the
            body; the inertia is kept as given, as Pinocchio does, so M may be indefinite).
    """

    def __init__(self, gravity=(0.0, 0.0, -9.81), source: str | None = None,
                 invalid_inertia: str = "raise"):
        if invalid_inertia not in ("raise", "warn"):
            raise ValueError(f"invalid_inertia must be 'raise' or 'warn', got {invalid_inertia!r}")
        self.gravity = np.asarray(gravity, dtype=float)
        self.source = source
        self.invalid_inertia = invalid_inertia
        self._bodies: list[_Body] = []
        self._index: dict[str, int] = {}
        self._frames: list[tuple[str, int, np.ndarray, np.ndarray]] = []

    def _where(self) -> str:
        return f" in {self.source}" if self.source else ""

    def _fail(self, msg: str):
        raise ModelError(msg + self._where())

    def add_body(
        self,
        name: str,
        parent: str | None = None,
        joint: str = "revolute",
        joint_name: str | None = None,
        axis=(0.0, 0.0, 1.0),
        xyz=(0.0, 0.0, 0.0),
        rpy=None,
        rotation=None,
        mass: float = 0.0,
        com=(0.0, 0.0, 0.0),
        inertia=None,
        armature: float = 0.0,
        damping: float = 0.0,
        lower: float = -np.inf,
        upper: float = np.inf,
    ) -> ModelBuilder:
        """Add a body hanging from ``parent`` (``None``: the world) through one joint.

        Args:
            name: unique body name.
            parent: parent body name or ``None`` for the world.
            joint: "revolute", "continuous", "prismatic", "ball", "free" or "fixed".
            joint_name: defaults to ``name + "_joint"``.
            axis: (3,) joint axis in the joint frame (normalised here).
            xyz, rpy / rotation: joint placement in the parent frame (rpy as in URDF, or a
                (3, 3) rotation matrix). A free joint's placement must be the identity.
            mass, com (3,), inertia (3, 3) about the centre of mass, in the body frame.
            armature, damping: per-dof rotor inertia and viscous damping.
            lower, upper: position limits of a 1-dof joint.
        """
        joint_name = joint_name or f"{name}_joint"
        who = f"body {name!r} (joint {joint_name!r})"
        parent_index = self._check_joint(name, who, joint, parent)
        axis_a = self._joint_axis(who, joint, axis)
        R, p = self._placement(who, joint, xyz, rpy, rotation)
        mass, com_a, I = self._inertial(who, mass, com, inertia)
        self._check_dofs(who, armature, damping, lower, upper)
        self._index[name] = len(self._bodies)
        self._bodies.append(
            _Body(name, parent_index, joint, joint_name, axis_a, R, p, mass, com_a, I,
                  float(armature), float(damping), float(lower), float(upper))
        )
        return self

    def _check_joint(self, name: str, who: str, joint: str, parent: str | None) -> int:
        """Check the new body's name, joint type and parent; return the parent's index (-1:
        the world)."""
        if name in self._index:
            self._fail(f"duplicate body name {name!r}")
        if joint not in JOINT_DIMS and joint != FIXED:
            self._fail(
                f"{who}: unsupported joint type {joint!r}; supported: "
                f"{sorted(list(JOINT_DIMS) + [FIXED])}"
            )
        if parent is None:
            parent_index = -1
        elif parent in self._index:
            parent_index = self._index[parent]
        else:
            self._fail(f"{who}: parent {parent!r} is not a body added before it")
        if joint == FREE and parent_index != -1:
            self._fail(f"{who}: a free joint must attach to the world, not to {parent!r}")
        return parent_index

    def _vec(self, who: str, x, shape, what: str) -> np.ndarray:
        """``x`` as a float array of ``shape`` with finite values, or a ``ModelError``."""
        a = np.asarray(x, dtype=float)
        if a.shape != shape:
            self._fail(f"{who}: {what} must have shape {shape}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            self._fail(f"{who}: {what} holds a non-finite value: {a.tolist()}")
        return a

    def _joint_axis(self, who: str, joint: str, axis) -> np.ndarray:
        """The (3,) axis, normalised for 1-dof joints (which need a nonzero one)."""
        axis_a = self._vec(who, axis, (3,), "axis")
        norm = np.linalg.norm(axis_a)
        if JOINT_DIMS.get(joint, (0, 0))[1] == 1:  # revolute, continuous, prismatic
            if norm < 1e-9:
                self._fail(f"{who}: joint axis is zero")
            axis_a = axis_a / norm
        return axis_a

    def _placement(self, who: str, joint: str, xyz, rpy, rotation):
        """The joint placement ``(R, p)`` in the parent frame, from ``xyz`` and ``rotation``
        (a proper rotation matrix) or ``rpy``; the identity for a free joint."""
        p = self._vec(who, xyz, (3,), "xyz")
        if rotation is not None:
            R = self._vec(who, rotation, (3, 3), "rotation")
            if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
                self._fail(f"{who}: rotation is not a proper rotation matrix")
        else:
            R = rpy_matrix(self._vec(who, rpy if rpy is not None else (0, 0, 0), (3,), "rpy"))
        if joint == FREE and not (np.allclose(R, np.eye(3)) and np.allclose(p, 0)):
            self._fail(f"{who}: a free joint's placement must be the identity "
                       "(its q already is the body pose)")
        return R, p

    def _inertial(self, who: str, mass, com, inertia):
        """Checked ``(mass, com (3,), inertia (3, 3) symmetrised)``; an inertia that is not
        positive semi-definite raises or warns as ``invalid_inertia`` says."""
        mass = float(mass)
        if not np.isfinite(mass):
            self._fail(f"{who}: mass is not finite ({mass})")
        if mass < 0:
            self._fail(f"{who}: negative mass {mass}")
        com_a = self._vec(who, com, (3,), "com")
        I = np.zeros((3, 3)) if inertia is None else self._vec(who, inertia, (3, 3), "inertia")
        if not np.allclose(I, I.T, atol=1e-9 * max(1.0, np.abs(I).max())):
            self._fail(f"{who}: inertia is not symmetric: {I.tolist()}")
        I = 0.5 * (I + I.T)
        eig = np.linalg.eigvalsh(I)
        if eig.min() < -1e-9 * max(1.0, eig.max()):
            msg = f"{who}: inertia is not positive semi-definite (eigenvalues {eig.tolist()})"
            if self.invalid_inertia == "raise":
                self._fail(msg + "; pass invalid_inertia='warn' to keep it as given")
            # stacklevel 3: the caller of add_body
            warnings.warn(msg + self._where() + "; kept as given", stacklevel=3)
        return mass, com_a, I

    def _check_dofs(self, who: str, armature, damping, lower, upper) -> None:
        """Armature and damping finite and >= 0; limits ``lower <= upper``, not NaN."""
        for what, val in (("armature", armature), ("damping", damping)):
            if not np.isfinite(val) or val < 0:
                self._fail(f"{who}: {what} must be finite and >= 0, got {val}")
        if np.isnan(lower) or np.isnan(upper) or lower > upper:
            self._fail(f"{who}: invalid limits [{lower}, {upper}]")


    def add_frame(self, name: str, body: str | None, xyz=(0, 0, 0), rotation=None) -> ModelBuilder:
        """Add a named frame rigidly attached to ``body`` (``None``: world)."""
        b = -1 if body is None else self._index.get(body)
        if b is None:
            self._fail(f"frame {name!r}: unknown body {body!r}")
        R = np.eye(3) if rotation is None else np.asarray(rotation, float)
        self._frames.append((name, b, R, np.asarray(xyz, float)))
        return self

    # ------------------------------------------------------------------------------------

    def _check_inertia_about_axes(self, moving, masses, coms, inertias) -> None:
        """A rotating joint whose subtree has no inertia about its axis (e.g. a point mass on
        a revolute axis) makes ``M`` singular: an error naming the joint. Checked at q = 0
        (relative tolerance 1e-9 of the subtree's inertia about the joint's origin)."""
        for b, (R, _, I_o) in zip(moving, _subtree_inertias_at_zero(moving, masses, coms,
                                                                   inertias)):
            scale = 1e-9 * np.trace(I_o)
            if b.joint in (REVOLUTE, CONTINUOUS):
                a = R @ b.axis / np.linalg.norm(b.axis)
                about = a @ I_o @ a
                where = f"its axis {np.round(a, 6).tolist()} (world, at q = 0)"
            elif b.joint in (BALL, FREE):
                about = np.linalg.eigvalsh(I_o)[0]
                where = "an axis through its origin"
            else:
                continue
            if about <= scale:
                self._fail(
                    f"joint {b.joint_name!r} (body {b.name!r}): the bodies it moves have no "
                    f"inertia about {where}, e.g. a point mass on the axis; the mass matrix "
                    "would be singular and forward dynamics infinite. Give them rotational "
                    "inertia or move the mass off the axis")

    def build(self, dtype=None) -> Model:
        """Fold fixed joints, check the tree and return the ``Model``.

        Args:
            dtype: float dtype of the model's arrays; default: float64 when
                ``jax_enable_x64`` is on, else float32.
        """
        if dtype is None:
            dtype = jax.dtypes.canonicalize_dtype(jnp.float64)
        # Where each builder body ends up: (model body index or -1, X_target_body).
        target: list[tuple[int, np.ndarray, np.ndarray]] = []
        moving: list[_Body] = []
        # Accumulated inertia per model body: list of (mass, com, inertia) in its frame.
        pieces: list[list[tuple[float, np.ndarray, np.ndarray]]] = []
        for b in self._bodies:
            if b.parent == -1:
                t, Rt, pt = -1, np.eye(3), np.zeros(3)
            else:
                t, Rt, pt = target[b.parent]
            # X_target_joint = X_target_parent o X_parent_joint
            R_tj, p_tj = Rt @ b.R, Rt @ b.p + pt
            if b.joint == FIXED:
                target.append((t, R_tj, p_tj))
                if t >= 0:
                    pieces[t].append((b.mass, R_tj @ b.com + p_tj, R_tj @ b.inertia @ R_tj.T))
                continue
            moving.append(dataclasses.replace(b, parent=t, R=R_tj, p=p_tj))
            target.append((len(moving) - 1, np.eye(3), np.zeros(3)))
            pieces.append([(b.mass, b.com, b.inertia)])

        if not moving:
            self._fail("the model has no moving joint")
        masses, coms, inertias = zip(*(_merge(p) for p in pieces))
        # Every moving joint must move something with inertia, or M is singular.
        n = len(moving)
        for i in range(n):
            sub = [i] + [j for j in range(i + 1, n) if _is_descendant(moving, j, i)]
            if all(masses[j] <= 0 and np.abs(inertias[j]).max() <= 0 for j in sub):
                b = moving[i]
                self._fail(
                    f"joint {b.joint_name!r} moves only massless links (link {b.name!r} and "
                    "its children have no mass or inertia): the mass matrix would be singular"
                )

        self._check_inertia_about_axes(moving, masses, coms, inertias)

        frames = [(bb.name, target[k][0], target[k][1], target[k][2])
                  for k, bb in enumerate(self._bodies)]
        for name, bi, R, p in self._frames:
            t, Rt, pt = (-1, np.eye(3), np.zeros(3)) if bi == -1 else target[bi]
            frames.append((name, t, Rt @ R, Rt @ p + pt))

        nv_per = [JOINT_DIMS[b.joint][1] for b in moving]
        armature = np.concatenate([np.full(k, b.armature) for k, b in zip(nv_per, moving)])
        damping = np.concatenate([np.full(k, b.damping) for k, b in zip(nv_per, moving)])

        def arr(x):
            return jnp.asarray(np.asarray(x, dtype=float), dtype=dtype)

        return Model(
            parents=tuple(b.parent for b in moving),
            joint_types=tuple(b.joint for b in moving),
            body_names=tuple(b.name for b in moving),
            joint_names_by_body=tuple(b.joint_name for b in moving),
            frame_names=tuple(f[0] for f in frames),
            frame_bodies=tuple(f[1] for f in frames),
            joint_rotation=arr([b.R for b in moving]),
            joint_translation=arr([b.p for b in moving]),
            joint_axis=arr([b.axis for b in moving]),
            mass=arr(masses),
            com=arr(coms),
            inertia=arr(inertias),
            armature=arr(armature),
            damping=arr(damping),
            q_lower=arr([b.lower for b in moving]),
            q_upper=arr([b.upper for b in moving]),
            gravity=arr(self.gravity),
            frame_rotation=arr([f[2] for f in frames]),
            frame_translation=arr([f[3] for f in frames]),
        )


def _subtree_inertias_at_zero(moving, masses, coms, inertias):
    """Per moving body at q = 0 (every joint at its neutral value, the bodies at their
    placements): (world rotation of its frame, its origin, the rotational inertia (3, 3) of
    its subtree about that origin in world axes)."""
    n = len(moving)
    Rw, pw = [None] * n, [None] * n
    for i, b in enumerate(moving):
        if b.parent == -1:
            Rw[i], pw[i] = b.R, b.p
        else:
            Rw[i], pw[i] = Rw[b.parent] @ b.R, Rw[b.parent] @ b.p + pw[b.parent]
    out = []
    for i in range(n):
        I_o = np.zeros((3, 3))
        for j in range(n):
            if _is_descendant(moving, j, i):
                d = Rw[j] @ coms[j] + pw[j] - pw[i]
                I_o += Rw[j] @ inertias[j] @ Rw[j].T + masses[j] * (d @ d * np.eye(3)
                                                                    - np.outer(d, d))
        out.append((Rw[i], pw[i], I_o))
    return out


def _is_descendant(bodies: list[_Body], j: int, i: int) -> bool:
    while j != -1:
        if j == i:
            return True
        j = bodies[j].parent
    return False


def _merge(pieces):
    """Mass, centre of mass and inertia about it of rigidly joined pieces (one frame)."""
    m = sum(p[0] for p in pieces)
    if m > 0:
        c = sum(p[0] * p[1] for p in pieces) / m
    else:
        c = np.zeros(3)
    I = np.zeros((3, 3))
    for mk, ck, Ik in pieces:
        d = ck - c
        I += Ik + mk * (d @ d * np.eye(3) - np.outer(d, d))
    return m, c, I
