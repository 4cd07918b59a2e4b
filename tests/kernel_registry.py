"""The registry of kernels the tests sweep: every public function of ``(model, one state)``,
with its argument kinds and the shape of what it returns.

A kernel is one line of ``KERNELS``::

    Kernel("inverse_dynamics", ("q", "qd", "qdd"), "nv", f_ext=True, tags={"dynamics"}),

* ``args``: the arguments after the model, in call order, by kind (``ARGS``): the state
  vectors ``q``, ``q0``, ``q1`` (nq), ``qd``, ``qdd``, ``tau`` (nv), named as the kernel's
  errors name them; ``dt`` (a scalar); ``frame`` (a frame name: the model's last frame).
* ``out``: the output's shape kind (``OUTPUTS``: ``"nv"``, ``"nv,nv"``, ``"poses"``, ...);
  ``output_shapes(kernel, model)`` turns it into shapes.
* ``f_ext``: it takes external wrenches (nbodies, 6), keyword ``f_ext``.
* ``tags``: the sweeps that take it (``TAGS``); the sweeps of trace-time checks (shapes,
  dtypes, argument errors) take every kernel.

``kernels(*tags)`` gives pytest parameters (id: the kernel's name) of the kernels with all of
``tags``; ``arguments(kernel, model, state)`` builds a call's arguments from a state
(``models.random_state``'s tuple, or a dict), ``call(kernel, model, state)`` calls it.
``test_suite.py`` checks that every public kernel of ``jaxdyn`` is here.
"""

from __future__ import annotations

import dataclasses

import pytest

import jaxdyn

#: What the tags mean (the sweeps that take a kernel).
TAGS = {
    "dynamics": "the dynamics and kinematics whose every input reaches every output: a NaN "
                "anywhere shows (test_bad_input)",
    "compile_once": "one compiled program per model structure (test_design)",
    "singular": "finite derivatives at singular configurations (test_gradients: one function "
                "of them all, with f_ext and dt)",
    "products": "the same numbers with column-sum and dot products (test_products)",
}

#: Argument kinds, and the size of each state vector among them.
ARGS = ("q", "q0", "q1", "qd", "qdd", "tau", "dt", "frame")
STATE = {"q": "nq", "q0": "nq", "q1": "nq", "qd": "nv", "qdd": "nv", "tau": "nv"}

#: Output kinds: their shapes, as functions of the model (a tuple of shapes: several arrays).
OUTPUTS = {
    "scalar": lambda m: (),
    "3": lambda m: (3,),
    "6": lambda m: (6,),
    "nq": lambda m: (m.nq,),
    "nv": lambda m: (m.nv,),
    "nq+nv": lambda m: ((m.nq,), (m.nv,)),
    "3,nv": lambda m: (3, m.nv),
    "6,nv": lambda m: (6, m.nv),
    "6,6": lambda m: (6, 6),
    "nv,nv": lambda m: (m.nv, m.nv),
    "nv,nv,nv": lambda m: (m.nv, m.nv, m.nv),
    "3x(nv,nv)": lambda m: ((m.nv, m.nv),) * 3,
    "2x(6,nv)": lambda m: ((6, m.nv),) * 2,
    "3x(6,nv)": lambda m: ((6, m.nv),) * 3,
    "nv,params": lambda m: (m.nv, 10 * m.nbodies + 3 * m.nv),
    "nbodies,6": lambda m: (m.nbodies, 6),
    "poses": lambda m: ((m.nbodies, 3, 3), (m.nbodies, 3)),
    "frame_poses": lambda m: ((len(m.frame_names), 3, 3), (len(m.frame_names), 3)),
}


@dataclasses.dataclass(frozen=True)
class Kernel:
    name: str
    args: tuple[str, ...]
    out: str
    f_ext: bool = False
    tags: frozenset = frozenset()

    def __post_init__(self):
        object.__setattr__(self, "tags", frozenset(self.tags))
        assert self.tags <= set(TAGS), f"{self.name}: unknown tags {sorted(self.tags - set(TAGS))}"
        assert self.out in OUTPUTS, f"{self.name}: unknown output kind {self.out!r}"
        assert set(self.args) <= set(ARGS), f"{self.name}: unknown argument kinds {self.args}"

    @property
    def fn(self):
        """The public function, ``jaxdyn.<name>``."""
        return getattr(jaxdyn, self.name)

    @property
    def state_args(self) -> tuple[str, ...]:
        """The arguments that are state vectors (checked against nq or nv)."""
        return tuple(a for a in self.args if a in STATE)

    def __call__(self, model, *args, **kwargs):
        return self.fn(model, *args, **kwargs)


_DYN = {"dynamics", "singular", "products"}

KERNELS = {k.name: k for k in [
    Kernel("inverse_dynamics", ("q", "qd", "qdd"), "nv", f_ext=True, tags=_DYN | {"compile_once"}),
    Kernel("forward_dynamics", ("q", "qd", "tau"), "nv", f_ext=True, tags=_DYN | {"compile_once"}),
    Kernel("forward_dynamics_cholesky", ("q", "qd", "tau"), "nv", f_ext=True, tags={"singular"}),
    Kernel("mass_matrix", ("q",), "nv,nv", tags=_DYN | {"compile_once"}),
    Kernel("bias_forces", ("q", "qd"), "nv", f_ext=True, tags=_DYN | {"compile_once"}),
    Kernel("gravity_forces", ("q",), "nv", tags={"dynamics", "singular"}),
    Kernel("coriolis_forces", ("q", "qd"), "nv", tags={"singular"}),
    Kernel("joint_damping_forces", ("qd",), "nv", tags={"singular"}),
    Kernel("forward_kinematics", ("q",), "poses", tags=_DYN),
    Kernel("frame_poses", ("q",), "frame_poses", tags={"singular"}),
    Kernel("body_velocities", ("q", "qd"), "nbodies,6", tags={"singular"}),
    Kernel("integrate_configuration", ("q", "qd", "dt"), "nq", tags={"singular"}),
    Kernel("difference_configuration", ("q0", "q1", "dt"), "nv"),
    Kernel("step", ("q", "qd", "tau", "dt"), "nq+nv", f_ext=True),
    Kernel("coriolis_matrix", ("q", "qd"), "nv,nv", tags={"products"}),
    Kernel("mass_matrix_time_derivative", ("q", "qd"), "nv,nv"),
    Kernel("christoffel_symbols", ("q",), "nv,nv,nv"),
    Kernel("regressor", ("q", "qd", "qdd"), "nv,params", tags={"products"}),
    Kernel("inverse_dynamics_derivatives", ("q", "qd", "qdd"), "3x(nv,nv)", f_ext=True,
           tags={"compile_once", "products"}),
    Kernel("forward_dynamics_derivatives", ("q", "qd", "tau"), "3x(nv,nv)", f_ext=True,
           tags={"compile_once"}),
    Kernel("frame_jacobian", ("q", "frame"), "6,nv", tags={"products"}),
    Kernel("point_jacobian", ("q", "frame"), "3,nv"),
    Kernel("frame_velocity", ("q", "qd", "frame"), "6"),
    Kernel("frame_acceleration", ("q", "qd", "qdd", "frame"), "6", tags={"products"}),
    Kernel("jacobian_dot_times_qd", ("q", "qd", "frame"), "6"),
    Kernel("frame_velocity_derivatives", ("q", "qd", "frame"), "2x(6,nv)"),
    Kernel("frame_acceleration_derivatives", ("q", "qd", "qdd", "frame"), "3x(6,nv)"),
    Kernel("end_effector_mass_matrix", ("q", "frame"), "6,6"),
    Kernel("kinetic_energy", ("q", "qd"), "scalar"),
    Kernel("potential_energy", ("q",), "scalar"),
    Kernel("lagrangian", ("q", "qd"), "scalar"),
    Kernel("euler_lagrange_torques", ("q", "qd", "qdd"), "nv"),
    Kernel("center_of_mass", ("q",), "3"),
    Kernel("center_of_mass_velocity", ("q", "qd"), "3"),
    Kernel("com_jacobian", ("q",), "3,nv"),
    Kernel("centroidal_momentum_matrix", ("q",), "6,nv"),
    Kernel("centroidal_momentum", ("q", "qd"), "6"),
    Kernel("centroidal_momentum_rate_bias", ("q", "qd"), "6"),
    Kernel("centroidal_inertia", ("q",), "6,6"),
]}


def kernel_of(kernel: str | Kernel) -> Kernel:
    """The registry's entry of ``kernel`` (a name or an entry)."""
    if isinstance(kernel, Kernel):
        return kernel
    if kernel not in KERNELS:
        raise KeyError(f"no kernel {kernel!r} in the registry; kernels are {list(KERNELS)}")
    return KERNELS[kernel]


def names(*tags: str) -> tuple[str, ...]:
    """The kernels with all of ``tags`` (registry order)."""
    unknown = set(tags) - set(TAGS)
    if unknown:
        raise KeyError(f"unknown kernel tags {sorted(unknown)}; tags are {sorted(TAGS)}")
    return tuple(n for n, k in KERNELS.items() if set(tags) <= k.tags)


def kernels(*tags: str) -> list:
    """pytest parameters (the kernel's name; id: the name) of the kernels with all of
    ``tags`` (every kernel without tags)."""
    return [pytest.param(n, id=n) for n in names(*tags)]


def arguments(kernel: str | Kernel, model, state, **override) -> tuple:
    """The positional arguments of ``kernel`` after the model, from ``state``: the tuple
    ``(q, qd, qdd, tau)`` of ``models.random_state``, or a dict with those keys and, where
    used, ``dt``, ``q0``, ``q1``. ``override`` replaces entries. Defaults: ``frame`` the
    model's last frame, ``dt`` 0.01, ``q0`` and ``q1`` the state's ``q``."""
    k = kernel_of(kernel)
    if not isinstance(state, dict):
        state = dict(zip(("q", "qd", "qdd", "tau"), state))
    values = {"dt": 0.01, "frame": model.frame_names[-1], "q0": state["q"], "q1": state["q"],
              **state, **override}
    return tuple(values[a] for a in k.args)


def call(kernel: str | Kernel, model, state, f_ext=False, **override):
    """``kernel(model, *arguments(kernel, model, state, **override))``; with ``f_ext=True``
    also ``f_ext=state["f_ext"]`` for the kernels that take external wrenches."""
    k = kernel_of(kernel)
    wrenches = {"f_ext": state["f_ext"]} if f_ext and k.f_ext else {}
    return k(model, *arguments(k, model, state, **override), **wrenches)


def output_shapes(kernel: str | Kernel, model):
    """The shapes ``kernel`` returns for ``model``: a tuple of ints, or a tuple of such tuples
    for a kernel that returns several arrays."""
    return OUTPUTS[kernel_of(kernel).out](model)
