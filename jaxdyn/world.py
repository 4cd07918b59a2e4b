"""``World``: what a robot touches and how its constraints behave, as model data beside the
``Model``: collision geometry (``jaxdyn.collision.Geoms``), the candidate geom pairs, joint
limits, dof friction loss, joint springs, soft equality constraints, and the solver options
(``Options``, MuJoCo's ``mjOption``).

Build one with ``jaxdyn.load_scene`` (an MJCF scene, or a URDF robot with its ``<collision>``
geometry and a ground plane) or ``jaxdyn.io.scene.world_from_mujoco``; ``jaxdyn.step`` and
``jaxdyn.rollout`` take it as ``world=``, ``jaxdyn.world_forward`` runs MuJoCo's ``mj_forward``
on it.

Static fields hold what changes the compiled program (which pairs are tested, which joints are
limited, which dofs have friction loss, cone type, iteration counts); every number is an array,
so ``jax.vmap`` over a batch of worlds (frictions, sizes, stiffnesses) and ``jax.grad`` with
respect to them work without recompiling. Per-joint arrays have a leading body axis (jaxdyn's
bodies are its joints), per-dof arrays a dof axis in jaxdyn's order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from .collision.geoms import Geoms

CONES = ("pyramidal", "elliptic")
#: How equal-priority geoms mix their solref/solimp (MuJoCo's ``mjtSolMix``) and friction
#: (``mjtFricMix``).
SOLMIX = ("average", "series")
FRICMIX = ("max", "geometric", "min")


def _static(**kw):
    return field(metadata={"static": True}, **kw)


@dataclass(frozen=True)
class Options:
    """MuJoCo's solver options (``mjOption``) that jaxdyn uses.

    Static: ``cone`` ("pyramidal" or "elliptic"), ``iterations`` and ``ls_iterations`` (the
    Newton solver's and its line search's budgets), ``solmix`` and ``fricmix`` (``SOLMIX``,
    ``FRICMIX``: how two geoms' contact parameters mix), ``max_contacts`` (None: every
    candidate pair's contact slots get constraint rows; an int: at most that many contacts
    per condim, the deepest: fewer rows, the same result while no more are touching), and the
    switches ``contact``, ``limit``,
    ``frictionloss``, ``equality`` (MuJoCo's ``mjDSBL_*`` flags, inverted) and ``refsafe``
    (``solref[0] >= 2 dt``); ``implicit_gradient``: derivatives of the constraint solve from
    its optimality condition at the solution (True: ``jax.grad`` and ``jax.jvp``, one linear
    solve, whatever the iteration count) or through its iterations (False: ``jax.jvp`` only;
    ``jaxdyn.contacts.solver.solve``). Data: ``timestep`` (the default step), ``impratio``,
    ``tolerance`` and ``ls_tolerance``.
    """

    cone: str = _static(default="pyramidal")
    iterations: int = _static(default=100)
    ls_iterations: int = _static(default=50)
    solmix: str = _static(default="average")
    fricmix: str = _static(default="max")
    max_contacts: int | None = _static(default=None)
    contact: bool = _static(default=True)
    limit: bool = _static(default=True)
    frictionloss: bool = _static(default=True)
    equality: bool = _static(default=True)
    refsafe: bool = _static(default=True)
    implicit_gradient: bool = _static(default=True)
    timestep: jax.Array = 0.002
    impratio: jax.Array = 1.0
    tolerance: jax.Array = 1e-8
    ls_tolerance: jax.Array = 0.01

    def replace(self, **changes) -> Options:
        out = Options(**{**self.__dict__, **changes})
        for name, allowed in (("cone", CONES), ("solmix", SOLMIX), ("fricmix", FRICMIX)):
            if getattr(out, name) not in allowed:
                raise ValueError(f"Options.{name} must be one of {allowed}, got "
                                 f"{getattr(out, name)!r}")
        if int(out.iterations) < 1 or int(out.ls_iterations) < 1:
            raise ValueError("Options.iterations and ls_iterations must be >= 1")
        if out.max_contacts is not None and int(out.max_contacts) < 1:
            raise ValueError(f"Options.max_contacts must be None or >= 1, got "
                             f"{out.max_contacts!r}")
        return out


jax.tree_util.register_dataclass(
    Options, data_fields=["timestep", "impratio", "tolerance", "ls_tolerance"],
    meta_fields=["cone", "iterations", "ls_iterations", "solmix", "fricmix", "max_contacts",
                 "contact", "limit", "frictionloss", "equality", "refsafe",
                 "implicit_gradient"])


@dataclass(frozen=True)
class Pairs:
    """Candidate geom pairs. Static: ``geom1``, ``geom2`` (npair,) (``geom1``'s type comes
    first in ``GEOM_TYPES``) and ``explicit`` (npair,): the row of the pair's own parameters
    (MJCF ``<pair>``) or -1 for parameters mixed from the two geoms (``mj_contactParam``),
    ``condim`` (nexplicit,). Data (nexplicit, ...): ``friction`` (5), ``solref`` (2),
    ``solreffriction`` (2), ``solimp`` (5), ``margin``, ``gap``."""

    geom1: tuple[int, ...] = _static()
    geom2: tuple[int, ...] = _static()
    explicit: tuple[int, ...] = _static()
    condim: tuple[int, ...] = _static(default=())
    friction: jax.Array = None
    solref: jax.Array = None
    solreffriction: jax.Array = None
    solimp: jax.Array = None
    margin: jax.Array = None
    gap: jax.Array = None

    @property
    def count(self) -> int:
        return len(self.geom1)


jax.tree_util.register_dataclass(
    Pairs, data_fields=["friction", "solref", "solreffriction", "solimp", "margin", "gap"],
    meta_fields=["geom1", "geom2", "explicit", "condim"])


@dataclass(frozen=True)
class World:
    """A robot's surroundings and constraint parameters (module notes).

    Fields:
        geoms: ``Geoms``; pairs: ``Pairs``, the geom pairs collision tests.
        limited: (nbodies,) static bools, the joints with limit constraints (1-dof joints at
            the model's ``q_lower``/``q_upper``; ball joints at ``ball_range``).
        limit_solref (nbodies, 2), limit_solimp (nbodies, 5), limit_margin (nbodies,),
            ball_range (nbodies,) (the largest rotation angle of a limited ball joint).
        friction_dofs: static, the dofs with a friction-loss constraint; frictionloss (nv,),
            friction_solref (nv, 2), friction_solimp (nv, 5).
        stiffness (nbodies,), springref (nbodies,): joint springs of 1-dof joints,
            ``tau = -stiffness (q - springref)`` (MuJoCo's passive spring force).
        geom_invweight (ngeom, 2): the inverse inertia (translation, rotation) of each geom's
            body at the reference configuration (MuJoCo's ``body_invweight0``);
            dof_invweight (nv,) (``dof_invweight0``); meaninertia () (``stat.meaninertia``):
            constants of the impedance (``efc_R``) and of the solver's scaling.
        equalities: soft connect/weld constraints (``jaxdyn.contacts.constraint.Equalities``)
            or None.
        options: ``Options``.
    """

    geoms: Geoms
    pairs: Pairs
    limited: tuple[bool, ...] = _static()
    friction_dofs: tuple[int, ...] = _static()
    limit_solref: jax.Array = None
    limit_solimp: jax.Array = None
    limit_margin: jax.Array = None
    ball_range: jax.Array = None
    frictionloss: jax.Array = None
    friction_solref: jax.Array = None
    friction_solimp: jax.Array = None
    stiffness: jax.Array = None
    springref: jax.Array = None
    geom_invweight: jax.Array = None
    dof_invweight: jax.Array = None
    meaninertia: jax.Array = None
    equalities: object = None
    options: Options = field(default_factory=Options)

    def replace(self, **changes) -> World:
        """A copy with some fields replaced (``options=...``, ``geoms=...``, arrays)."""
        return World(**{**self.__dict__, **changes})

    def with_options(self, **changes) -> World:
        """A copy with some ``Options`` replaced, e.g. ``world.with_options(cone="elliptic",
        tolerance=1e-12)``."""
        return self.replace(options=self.options.replace(**changes))

    def astype(self, dtype) -> World:
        """A copy with every floating-point array cast to ``dtype`` (ints and bools kept)."""
        def cast(x):
            x = jnp.asarray(x)
            return x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x
        return jax.tree_util.tree_map(cast, self)

    @property
    def dtype(self):
        return jnp.asarray(self.geom_invweight).dtype

    def __repr__(self) -> str:
        kinds = {}
        for t in self.geoms.types:
            kinds[t] = kinds.get(t, 0) + 1
        return (f"World(geoms={kinds}, pairs={self.pairs.count}, limited joints="
                f"{sum(self.limited)}, friction-loss dofs={len(self.friction_dofs)}, "
                f"cone={self.options.cone!r})")


jax.tree_util.register_dataclass(
    World,
    data_fields=["geoms", "pairs", "limit_solref", "limit_solimp", "limit_margin",
                 "ball_range", "frictionloss", "friction_solref", "friction_solimp",
                 "stiffness", "springref", "geom_invweight", "dof_invweight", "meaninertia",
                 "equalities", "options"],
    meta_fields=["limited", "friction_dofs"])


def check_world(model, world: World) -> None:
    """A ``ModelError``-style ``ValueError`` where ``world`` does not fit ``model`` (its body
    and dof arrays, the bodies its geoms are on)."""
    if not isinstance(world, World):
        raise TypeError(f"world must be a jaxdyn World (jaxdyn.load_scene), got "
                        f"{type(world).__name__}")
    nb, nv = model.nbodies, model.nv
    if len(world.limited) != nb:
        raise ValueError(f"world.limited has {len(world.limited)} entries for a model of "
                         f"{nb} bodies: the world was made for another model")
    for name, n in (("stiffness", nb), ("springref", nb), ("limit_margin", nb),
                    ("frictionloss", nv), ("dof_invweight", nv)):
        shape = np.shape(getattr(world, name))
        if shape[-1:] != (n,):
            raise ValueError(f"world.{name} must end in ({n},) for this model, got {shape}")
    bad = [g for g, b in zip(world.geoms.names, world.geoms.bodies) if b >= nb]
    if bad:
        raise ValueError(f"geoms {bad} are on bodies the model does not have")
