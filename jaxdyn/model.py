"""The ``Model`` pytree: a kinematic tree of rigid bodies, one moving joint per body.

Bodies are numbered ``0..nbodies-1`` in topological order (a parent comes before its
children); ``parents[i] == -1`` means body ``i`` hangs from the world. Each body's frame is its
joint's child frame, so the body's pose in its parent is

    X_parent_body(q_i) = compose(X_parent_joint, joint_transform(type_i, axis_i, q_i))

where ``X_parent_joint = (joint_rotation[i], joint_translation[i])`` is the joint's placement
in the parent body's frame. Fixed joints never appear: loaders and the builder fold them into
the parent body (inertia merged, child placements composed), so they cost nothing at run time.

Static (meta) fields hold topology and names only, as hashable tuples; changing them means a
new compile. Data fields hold every number as an array with a leading body (or dof, or frame)
axis, so ``jax.grad`` with respect to masses and ``jax.vmap`` over perturbed models just work.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .joint_types import (  # noqa: F401 (the joint-type names, re-exported)
    BALL,
    CONTINUOUS,
    FIXED,
    FREE,
    JOINT_DIMS,
    PRISMATIC,
    REVOLUTE,
)


class ModelError(ValueError):
    """A robot description that cannot become a valid Model (names the file/link/joint)."""


class UnknownNameError(ModelError, KeyError):
    """A body, frame or joint name the model does not have: the message names close matches
    and, for a joint name given where a body or frame is wanted, the body that joint moves.
    Both a ``ModelError`` and a ``KeyError``."""

    def __str__(self):
        return str(self.args[0]) if self.args else ""


_NAME_FIELDS = {"body": "body_names", "frame": "frame_names", "joint": "joint_names_by_body"}


def unknown_name(model: Model, name, kinds: tuple[str, ...]) -> UnknownNameError:
    """The error for ``name`` not among the model's names of ``kinds`` (``"body"``,
    ``"frame"``, ``"joint"``), with close matches instead of every name."""
    import difflib

    pools = {k: getattr(model, _NAME_FIELDS[k]) for k in kinds}
    names = list(dict.fromkeys(n for k in kinds for n in pools[k]))
    msg = f"no {' or '.join(kinds)} named {name!r}"
    if not isinstance(name, str):
        return UnknownNameError(f"{msg}: names are strings, got {type(name).__name__}")
    hints = []
    if "joint" not in kinds and name in model.joint_names_by_body:
        moved = model.body_names[model.joint_names_by_body.index(name)]
        hints.append(f"{name!r} is a joint; it moves the body {moved!r}")
    close = [] if hints else difflib.get_close_matches(name, names, n=3, cutoff=0.6)
    if close:
        hints.append("did you mean " + " or ".join(repr(c) for c in close) + "?")
    if not hints:
        fields = ", ".join(f"model.{_NAME_FIELDS[k]}" for k in kinds)
        shown = ", ".join(repr(n) for n in names[:6]) + (", ..." if len(names) > 6 else "")
        hints.append(f"the model has {len(names)} such names ({shown}; all in {fields})")
    return UnknownNameError(f"{msg}; " + "; ".join(hints))


def _static(**kw):
    return field(metadata={"static": True}, **kw)


@dataclass(frozen=True)
class Model:
    """A rigid-body tree. Build one with ``jaxdyn.ModelBuilder`` or a loader.

    Static fields:
        parents: (nbodies,) parent body index, -1 for the world.
        joint_types: (nbodies,) names of ``jaxdyn.joint_types.JOINT_TYPES``.
        body_names: (nbodies,) names of the bodies (URDF links / MuJoCo bodies).
        joint_names_by_body: (nbodies,) name of the joint that moves each body.
        frame_names: (nframes,) every named frame, including links folded by fixed joints.
        frame_bodies: (nframes,) the body each frame is rigidly attached to (-1: world).

    Data fields (float arrays; all frames are body frames unless stated):
        joint_rotation: (nbodies, 3, 3) joint placement rotation in the parent frame.
        joint_translation: (nbodies, 3) joint placement origin in the parent frame.
        joint_axis: (nbodies, 3) unit axis of revolute/prismatic joints (unused otherwise).
        mass: (nbodies,) body mass.
        com: (nbodies, 3) centre of mass in the body frame.
        inertia: (nbodies, 3, 3) rotational inertia about the centre of mass, body axes.
        armature: (nv,) rotor inertia added to the mass matrix diagonal.
        damping: (nv,) viscous joint damping (see ``jaxdyn.joint_damping_forces``).
        q_lower, q_upper: (nbodies,) position limits of 1-dof joints (+-inf: none).
        gravity: (3,) gravitational acceleration in the world frame.
        frame_rotation: (nframes, 3, 3) frame orientation in its body's frame.
        frame_translation: (nframes, 3) frame origin in its body's frame.
    """

    parents: tuple[int, ...] = _static()
    joint_types: tuple[str, ...] = _static()
    body_names: tuple[str, ...] = _static()
    joint_names_by_body: tuple[str, ...] = _static()
    frame_names: tuple[str, ...] = _static()
    frame_bodies: tuple[int, ...] = _static()

    joint_rotation: jax.Array
    joint_translation: jax.Array
    joint_axis: jax.Array
    mass: jax.Array
    com: jax.Array
    inertia: jax.Array
    armature: jax.Array
    damping: jax.Array
    q_lower: jax.Array
    q_upper: jax.Array
    gravity: jax.Array
    frame_rotation: jax.Array
    frame_translation: jax.Array
    #: ``(products, strategy, kernels, forward)``: how the kernels are written
    #: (``jaxdyn.compute``).
    compute: tuple[str, ...] = _static(default=("auto", "auto", "auto", "auto"))

    # ---- topology (derived from static fields; cheap, hashable) -----------------------------

    @property
    def nbodies(self) -> int:
        return len(self.parents)

    @property
    def nq(self) -> int:
        return sum(JOINT_DIMS[t][0] for t in self.joint_types)

    @property
    def nv(self) -> int:
        return sum(JOINT_DIMS[t][1] for t in self.joint_types)

    @property
    def q_offsets(self) -> tuple[int, ...]:
        """Start index of each body's joint in ``q``."""
        return tuple(np.cumsum([0] + [JOINT_DIMS[t][0] for t in self.joint_types])[:-1].tolist())

    @property
    def v_offsets(self) -> tuple[int, ...]:
        """Start index of each body's joint in ``qd``, ``qdd`` and ``tau``."""
        return tuple(np.cumsum([0] + [JOINT_DIMS[t][1] for t in self.joint_types])[:-1].tolist())

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the moving joints, in ``q`` order."""
        return self.joint_names_by_body

    @property
    def has_floating_base(self) -> bool:
        return FREE in self.joint_types

    def q_slice(self, i: int) -> slice:
        """Slice of body ``i``'s joint coordinates in ``q``."""
        o = self.q_offsets[i]
        return slice(o, o + JOINT_DIMS[self.joint_types[i]][0])

    def v_slice(self, i: int) -> slice:
        """Slice of body ``i``'s joint velocities in ``qd`` (and ``qdd``, ``tau``)."""
        o = self.v_offsets[i]
        return slice(o, o + JOINT_DIMS[self.joint_types[i]][1])

    def body_index(self, name: str) -> int:
        """Index of the body ``name``; ``UnknownNameError`` (close matches named) if none."""
        if name in self.body_names:
            return self.body_names.index(name)
        raise unknown_name(self, name, ("body",))

    def frame_index(self, name: str) -> int:
        """Index of the frame ``name`` in ``frame_names``; ``UnknownNameError`` if none."""
        if name in self.frame_names:
            return self.frame_names.index(name)
        raise unknown_name(self, name, ("frame",))

    def joint_index(self, name: str) -> int:
        """Index of the joint ``name`` (= the index of the body it moves);
        ``UnknownNameError`` if none."""
        if name in self.joint_names_by_body:
            return self.joint_names_by_body.index(name)
        raise unknown_name(self, name, ("joint",))

    @property
    def dtype(self):
        return self.mass.dtype

    # ---- numbers --------------------------------------------------------------------------

    def replace(self, **changes) -> Model:
        """A copy with some fields replaced (``dataclasses.replace``).

        Each new data field must end in the field's shape (leading batch axes are allowed,
        for a batch of models). Concrete values (not tracers) are also checked: finite (limits
        may be +-inf, not NaN), mass, armature and damping >= 0. A violation raises
        ``ModelError`` naming the field and the body (or dof, or frame).
        """
        for name, value in changes.items():
            if name in _DATA_SHAPES:
                self._check_field(name, value)
        return dataclasses.replace(self, **changes)

    def _check_field(self, name: str, value):
        axis, trailing = _DATA_SHAPES[name]
        n = {"body": self.nbodies, "dof": self.nv, "frame": len(self.frame_names), None: None}
        expected = ((n[axis],) if axis else ()) + trailing
        shape = tuple(np.shape(value))
        if shape[len(shape) - len(expected):] != expected or len(shape) < len(expected):
            raise ModelError(f"Model.{name} must have shape {expected} (or a batch of them), "
                             f"got {shape}")
        if isinstance(value, jax.core.Tracer):
            return
        a = np.asarray(value, dtype=float)
        checks = [("NaN", np.isnan(a))] if name in ("q_lower", "q_upper") else [
            ("non-finite value", ~np.isfinite(a))]
        if name in ("mass", "armature", "damping"):
            checks.append(("negative value", a < 0))
        for what, bad in checks:
            if not bad.any():
                continue
            index = np.argwhere(bad)[0]
            where = ""
            if axis:
                i = int(index[a.ndim - len(expected)])
                if axis == "dof":
                    body = next(b for b in range(self.nbodies) if self.v_offsets[b] <= i
                                and (b + 1 == self.nbodies or self.v_offsets[b + 1] > i))
                    where = f" at dof {i} (joint {self.joint_names[body]!r})"
                else:
                    names = self.body_names if axis == "body" else self.frame_names
                    where = f" at {axis} {names[i]!r}"
            raise ModelError(f"Model.{name} holds a {what}{where}: {a[tuple(index)]}")

    def with_compute(self, products: str | None = None, strategy: str | None = None,
                     kernels: str | None = None, forward: str | None = None) -> Model:
        """A copy with other compute options (``jaxdyn.compute``): ``products`` ``"auto"``,
        ``"columns"`` or ``"dot"``; ``strategy`` ``"auto"``, ``"scan"``, ``"levels"`` or
        ``"unrolled"``; ``kernels`` ``"auto"``, ``"chain"``, ``"fused"`` or ``"fused-xla"``;
        ``forward`` ``"auto"``, ``"aba"`` or ``"cholesky"``. Same numbers (to rounding);
        another compiled program."""
        from .compute import DEFAULT, check

        old = tuple(self.compute) + DEFAULT[len(self.compute):]
        new = check(products or old[0], strategy or old[1], kernels or old[2],
                    forward or old[3])
        return dataclasses.replace(self, compute=new)

    def astype(self, dtype) -> Model:
        """A copy with every floating-point data field cast to ``dtype``.

        float64 needs ``jax.config.update("jax_enable_x64", True)`` (jaxdyn never sets it).
        """
        leaves, treedef = jax.tree_util.tree_flatten(self)
        return jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x, dtype=dtype) for x in leaves])

    def total_mass(self):
        return jnp.sum(self.mass)

    def __repr__(self) -> str:
        return (
            f"Model(nbodies={self.nbodies}, nq={self.nq}, nv={self.nv}, "
            f"joints={dict(zip(self.joint_names, self.joint_types))})"
        )


#: Data field -> (leading axis: "body", "dof", "frame" or None, trailing shape).
_DATA_SHAPES = {
    "joint_rotation": ("body", (3, 3)),
    "joint_translation": ("body", (3,)),
    "joint_axis": ("body", (3,)),
    "mass": ("body", ()),
    "com": ("body", (3,)),
    "inertia": ("body", (3, 3)),
    "armature": ("dof", ()),
    "damping": ("dof", ()),
    "q_lower": ("body", ()),
    "q_upper": ("body", ()),
    "gravity": (None, (3,)),
    "frame_rotation": ("frame", (3, 3)),
    "frame_translation": ("frame", (3,)),
}

jax.tree_util.register_dataclass(
    Model,
    data_fields=[
        "joint_rotation",
        "joint_translation",
        "joint_axis",
        "mass",
        "com",
        "inertia",
        "armature",
        "damping",
        "q_lower",
        "q_upper",
        "gravity",
        "frame_rotation",
        "frame_translation",
    ],
    meta_fields=[
        "parents",
        "joint_types",
        "body_names",
        "joint_names_by_body",
        "frame_names",
        "frame_bodies",
        "compute",
    ],
)
