"""The fused kernels (jaxdyn.kernels.fused, issue 26) against the chain kernels, on the CPU: the
Pallas kernels in interpret mode (what runs on a GPU, lowered to HLO instead of Triton) and
the same unrolled code on XLA, for every test robot the chain kernels take, in both dtypes;
their custom vmap and differentiation rules; their errors."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_close, fast_first
from models import chain_tree, get, robots, stacked_states

import jaxdyn
from jaxdyn.kernels import fused

#: Every test robot the chain kernels (and so the fused ones) take, in both dtypes, through the
#: Pallas kernel (interpreted: what runs on a GPU); Talos in float32 only (interpreted, it
#: compiles in about 40 s on the CPU; its paths, a free root with branching 1-dof chains, are
#: those of solo12, chain_floating and chain_two_free in float64).
CASES = [c for c in robots("chain_kernels", dtypes="both")
         if c.values != ("talos_reduced", np.float64)]
#: The trees on which the XLA program (the same generated code, without the pallas_call) is
#: checked too: a fixed arm and two free roots with branches and prismatic joints.
XLA_TOO = {"planar_2r", "chain_two_free"}

#: The mass matrix's unrolled program grows with dofs times depth (Talos': over 8 minutes to
#: compile here); its paths (free roots, branches at the root, mid-chain and at a free base,
#: prismatic and revolute joints) are swept on these robots.
MASS_CASES = robots("chain_paths", dtypes="both") + fast_first([
    pytest.param("planar_2r", np.float32, id="planar_2r-float32"),
    pytest.param("panda", np.float64, id="panda-float64")])


#: Forward dynamics, on the trees that take every path of the unrolled ABA (1-dof roots,
#: branches, a free root's 6x6 solve, two free roots, prismatic joints) and on two arms. The
#: generated ABA compiles more slowly than the RNEA on XLA's CPU (panda_urdf: 4.5 s at the
#: test flags, 2.5x its ID's). The Pallas kernel, interpreted, on one tree in each dtype.
FD_CASES = fast_first([pytest.param(k, d, id=f"{k}-{d.__name__}") for k, d in (
    ("chain_branchy", np.float64), ("chain_two_free", np.float32), ("chain_floating", np.float64),
    ("chain_three", np.float64), ("chain_two_free", np.float64), ("planar_2r", np.float32),
    ("panda", np.float32))], 2)
FD_PALLAS = {("chain_branchy", np.float64), ("chain_two_free", np.float32)}


def _free_pair(dtype):
    """A free root with armature, a revolute-prismatic chain and a branch at the base (nv 9):
    every free-root path of the kernels at a fraction of chain_floating's compile time."""
    return chain_tree("free_pair", dtype)


def _model(kind, dtype):
    return _free_pair(dtype) if kind == "free_pair" else get(kind, dtype)


def _inverse_dynamics(model, q, qd, qdd, f_ext):
    return jax.vmap(lambda *s: jaxdyn.inverse_dynamics(model, *s))(q, qd, qdd, f_ext)


def _mass_matrix(model, q):
    return jax.vmap(lambda q: jaxdyn.mass_matrix(model, q))(q)


def _bias_and_gravity(model, q, qd):
    return (jax.vmap(lambda *a: jaxdyn.bias_forces(model, *a))(q, qd),
            jax.vmap(lambda q: jaxdyn.gravity_forces(model, q))(q))


def _forward_dynamics(model, q, qd, tau, f_ext):
    return jax.vmap(lambda *s: jaxdyn.forward_dynamics(model, *s))(q, qd, tau, f_ext)


_inverse_dynamics_jit = jax.jit(_inverse_dynamics)
_forward_dynamics_jit = jax.jit(_forward_dynamics)
_mass_matrix_jit = jax.jit(_mass_matrix)
_bias_and_gravity_jit = jax.jit(_bias_and_gravity)


@pytest.mark.parametrize("kind, dtype", CASES)
def test_fused_inverse_dynamics_matches_the_chain_kernels(kind, dtype):
    """ID with wrenches by the Pallas kernel (interpreted) and by the same generated code on
    XLA (``XLA_TOO``; one program per robot, dtype and path)."""
    model = get(kind, dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)
    f_ext = jnp.asarray(np.random.default_rng(3).normal(size=(3, model.nbodies, 6)), dtype)
    ref = _inverse_dynamics_jit(model.with_compute(kernels="chain"), q, qd, qdd, f_ext)
    for path in ("fused", "fused-xla") if kind in XLA_TOO else ("fused",):
        tau = _inverse_dynamics_jit(model.with_compute(kernels=path), q, qd, qdd, f_ext)
        assert tau.dtype == dtype
        assert_close(tau, ref, dtype, what=f"inverse_dynamics ({path}, {kind})")


@pytest.mark.parametrize("kind, dtype", FD_CASES)
def test_fused_forward_dynamics_matches_the_chain_kernels(kind, dtype):
    """ABA with wrenches and armature (a free root's 6x6 solve and its armature's velocity
    term included) by the same generated code on XLA, and by the Pallas kernel (interpreted)
    (``FD_PALLAS``)."""
    model = get(kind, dtype)
    q, qd, tau, _ = stacked_states(model, range(3), dtype)
    f_ext = jnp.asarray(np.random.default_rng(4).normal(size=(3, model.nbodies, 6)), dtype)
    ref = _forward_dynamics_jit(model.with_compute(kernels="chain"), q, qd, tau, f_ext)
    for path in ("fused-xla", "fused") if (kind, dtype) in FD_PALLAS else ("fused-xla",):
        qdd = _forward_dynamics_jit(model.with_compute(kernels=path), q, qd, tau, f_ext)
        assert qdd.dtype == dtype
        assert_close(qdd, ref, dtype, what=f"forward_dynamics ({path}, {kind})")


#: The Cholesky route of FD on a fixed arm (f32), a free root (f64) through the Pallas kernel
#: (interpreted), and on a branchy tree through the XLA program.
CHOLESKY_CASES = fast_first([pytest.param(k, d, impl, id=f"{k}-{d.__name__}-{impl}")
                             for k, d, impl in (
    ("planar_2r", np.float32, "pallas"), ("free_pair", np.float64, "pallas"),
    ("chain_branchy", np.float64, "xla"))], 2)


@pytest.mark.parametrize("kind, dtype, impl", CHOLESKY_CASES)
def test_fused_cholesky_forward_dynamics_matches_the_chain_kernels(kind, dtype, impl):
    """``fused.forward_dynamics_cholesky`` (M and its LTL^T factorisation in one kernel, with
    wrenches) against the chain ABA."""
    model = _model(kind, dtype)
    q, qd, _, tau = stacked_states(model, range(3), dtype)
    f_ext = jnp.asarray(np.random.default_rng(3).normal(size=(3, model.nbodies, 6)), dtype)
    want = _forward_dynamics_jit(model.with_compute(kernels="chain"), q, qd, tau, f_ext)
    got = jax.jit(fused.forward_dynamics_cholesky, static_argnames=("impl", "interpret"))(
        model, q, qd, tau, f_ext, impl=impl, interpret=impl == "pallas")
    assert got.dtype == dtype and got.shape == want.shape
    assert_close(got, want, dtype)


@pytest.mark.parametrize("kind, dtype", MASS_CASES)
def test_fused_mass_matrix_matches_the_chain_kernels(kind, dtype):
    """M by the Pallas kernel (interpreted) and the XLA program (``XLA_TOO``), exactly
    symmetric."""
    model = get(kind, dtype)
    q, _, _, _ = stacked_states(model, range(3), dtype)
    ref = _mass_matrix_jit(model.with_compute(kernels="chain"), q)
    for path in ("fused", "fused-xla") if kind in XLA_TOO else ("fused",):
        M = _mass_matrix_jit(model.with_compute(kernels=path), q)
        assert M.dtype == dtype
        assert_close(M, ref, dtype, what=f"mass_matrix ({path}, {kind})")
        assert bool(jnp.all(M == jnp.swapaxes(M, 1, 2))), f"M not symmetric ({path}, {kind})"


@pytest.mark.parametrize("kind", ["free_pair",
                                  pytest.param("panda", marks=pytest.mark.slow)])
def test_bias_and_gravity_forces(kind, dtype):
    """The bias and gravity forces take the fused kernel with zero accelerations (and
    velocities): the armature's velocity term stays, its acceleration term drops."""
    model = _model(kind, dtype)
    q, qd, _, _ = stacked_states(model, range(3), dtype)
    ref = _bias_and_gravity_jit(model.with_compute(kernels="chain"), q, qd)
    out = _bias_and_gravity_jit(model.with_compute(kernels="fused"), q, qd)
    for what, a, b in zip(("bias_forces", "gravity_forces"), out, ref):
        assert_close(a, b, dtype, what=f"{what} ({kind})")


def test_blocks_masks_and_the_direct_call(dtype=np.float32):
    """Batches that are not a multiple of the block: the last block is masked, every row is
    written, and each row is its own state's result."""
    model = get("chain_three", dtype)
    q, qd, qdd, _ = stacked_states(model, range(7), dtype)
    ref = jax.vmap(lambda *a: jaxdyn.inverse_dynamics(model.with_compute(kernels="chain"), *a))(
        q, qd, qdd)
    for block in (2, 4, 8):
        out = fused.inverse_dynamics(model, q, qd, qdd, block=block, interpret=True)
        assert out.shape == (7, model.nv) and bool(jnp.all(jnp.isfinite(out)))
        assert_close(out, ref, dtype, what=f"block {block}")
    assert_close(fused.inverse_dynamics(model, q[3:4], qd[3:4], qdd[3:4], interpret=True)[0],
                 ref[3], dtype)


def test_derivatives_and_vmap_over_the_model(dtype=np.float64):
    """jacfwd (of ID and M), grad (in the state and in the model's numbers) and vmap over the
    model's numbers through the fused path's custom rules (jaxdyn.kernels.fused._one_state:
    the Pallas derivative kernel, interpreted) equal the chain kernels'."""
    model = get("chain_three", dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)

    def loss(m, q, qd, qdd):
        return jnp.sum(jax.vmap(lambda *a: jaxdyn.inverse_dynamics(m, *a))(q, qd, qdd) ** 2)

    @jax.jit
    def everything(m):
        jac = jax.vmap(jax.jacfwd(lambda *a: jaxdyn.inverse_dynamics(m, *a), argnums=1))(
            q, qd, qdd)
        grad_state = jax.grad(loss, argnums=(1, 2, 3))(m, q, qd, qdd)
        grad_model = jax.grad(loss)(m, q, qd, qdd)
        scales = jnp.array([0.5, 1.0, 2.0], dtype)
        per_model = jax.vmap(lambda s: jaxdyn.inverse_dynamics(
            dataclasses.replace(m, mass=m.mass * s), q[0], qd[0], qdd[0]))(scales)
        jac_M = jax.vmap(jax.jacfwd(lambda x: jaxdyn.mass_matrix(m, x)))(q)
        return jac, grad_state, (grad_model.mass, grad_model.joint_axis), per_model, jac_M

    want = everything(model.with_compute(kernels="chain"))
    got = everything(model.with_compute(kernels="fused"))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert_close(a, b, dtype)


def test_forward_dynamics_derivatives_and_vmap(dtype=np.float64):
    """FD's rules: jacfwd in (qd, tau) and a grad through the batched call, on the XLA program
    of the generated ABA (the rules are ``_one_state``'s, as for ID and M above)."""
    model = get("planar_2r", dtype)
    q, qd, tau, _ = stacked_states(model, range(3), dtype)

    @jax.jit
    def both(m):
        jac = jax.jacfwd(lambda v, t: jaxdyn.forward_dynamics(m, q[0], v, t),
                         argnums=(0, 1))(qd[0], tau[0])
        grad = jax.grad(lambda t: jnp.sum(jax.vmap(
            lambda *a: jaxdyn.forward_dynamics(m, *a))(q, qd, t) ** 2))(tau)
        return jac, grad

    want = both(model.with_compute(kernels="chain"))
    got = both(model.with_compute(kernels="fused-xla"))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert_close(a, b, dtype)


#: The RNEA derivative kernel on the trees of every path (1-dof roots, branches, free roots:
#: their own 6x6 block and the armature's velocity term; prismatic joints).
DERIVATIVE_CASES = fast_first([pytest.param(k, d, id=f"{k}-{d.__name__}") for k, d in (
    ("chain_branchy", np.float64), ("free_pair", np.float32), ("free_pair", np.float64),
    ("planar_2r", np.float32))], 2)
#: Where the Pallas kernel (interpreted) is checked; the XLA program elsewhere.
DERIVATIVE_PALLAS = {("chain_branchy", np.float64), ("free_pair", np.float32)}


@pytest.mark.parametrize("kind, dtype", DERIVATIVE_CASES)
def test_fused_derivative_kernel_matches_the_chain_kernels(kind, dtype):
    """``fused.inverse_dynamics_derivatives`` (d tau / dq in the tangent space, d tau / dqd, M)
    with wrenches against ``jaxdyn.inverse_dynamics_derivatives`` on the chain kernels (their
    analytical recursions, themselves checked against Pinocchio), and the public function on
    the fused path."""
    model = _model(kind, dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)
    f_ext = jnp.asarray(np.random.default_rng(5).normal(size=(3, model.nbodies, 6)), dtype)
    public = jax.jit(lambda m, *a: jax.vmap(
        lambda *s: jaxdyn.inverse_dynamics_derivatives(m, *s))(*a))
    want = public(model.with_compute(kernels="chain"), q, qd, qdd, f_ext)
    kernel = jax.jit(fused.inverse_dynamics_derivatives, static_argnames=("impl", "interpret"))
    impls = [("pallas", True)] if (kind, dtype) in DERIVATIVE_PALLAS else [("xla", False)]
    for impl, interpret in impls:
        got = kernel(model, q, qd, qdd, f_ext, impl=impl, interpret=interpret)
        for name, a, b in zip(("d/dq", "d/dqd", "M"), got, want):
            assert a.dtype == dtype and a.shape == b.shape
            assert_close(a, b, dtype, what=f"{name} ({impl}, {kind})")
    got = public(model.with_compute(kernels="fused-xla"), q, qd, qdd, f_ext)
    for name, a, b in zip(("d/dq", "d/dqd", "M"), got, want):
        assert_close(a, b, dtype, what=f"public {name} ({kind})")


def test_fused_rules_on_a_free_root(dtype=np.float64):
    """The tangent rules through the derivative kernel where q has a quaternion (its tangents
    mapped into the tangent space, ``fused.coordinates_to_tangent``): jacfwd of ID in q, and
    grad of a loss through FD in the state, f_ext and the inertial arrays (the FD rule with
    the regressor's term, transposed); on the XLA program."""
    model = _free_pair(dtype)
    q, qd, tau, _ = stacked_states(model, range(2), dtype)
    f_ext = jnp.asarray(np.random.default_rng(6).normal(size=(2, model.nbodies, 6)), dtype)
    inertial = ("mass", "com", "inertia", "armature")

    @jax.jit
    def both(m):
        jac_id = jax.vmap(jax.jacfwd(lambda *a: jaxdyn.inverse_dynamics(m, *a)))(q, qd, tau)

        def loss(q, qd, tau, f_ext, *arrays):
            mm = dataclasses.replace(m, **dict(zip(inertial, arrays)))
            return jnp.sum(jax.vmap(lambda *s: jaxdyn.forward_dynamics(mm, *s))(
                q, qd, tau, f_ext) ** 2)

        grad_fd = jax.grad(loss, argnums=tuple(range(8)))(
            q, qd, tau, f_ext, *(getattr(m, k) for k in inertial))
        return jac_id, grad_fd

    want = both(model.with_compute(kernels="chain"))
    got = both(model.with_compute(kernels="fused-xla"))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert_close(a, b, dtype)


#: The regressor kernel on the trees of every path; the Pallas kernel (interpreted) on the
#: small ones, the XLA program on chain_branchy (its interpreted kernel compiles in ~10 s).
REGRESSOR_CASES = fast_first([pytest.param(k, d, impl, id=f"{k}-{d.__name__}-{impl}")
                              for k, d, impl in (
    ("planar_2r", np.float32, "pallas"), ("free_pair", np.float64, "pallas"),
    ("chain_branchy", np.float64, "xla"))], 2)


@pytest.mark.parametrize("kind, dtype, impl", REGRESSOR_CASES)
def test_fused_regressor_matches_the_general_regressor(kind, dtype, impl):
    """``fused.regressor`` (Pinocchio's computeJointTorqueRegressor) against
    ``jaxdyn.regressor`` on the general kernels, ``Y pi == ID``, and the public function on
    the fused path."""
    model = _model(kind, dtype)
    q, qd, qdd, _ = stacked_states(model, range(3), dtype)
    public = jax.jit(lambda m, *a: jax.vmap(lambda *s: jaxdyn.regressor(m, *s))(*a))
    want = public(model.with_compute(kernels="chain"), q, qd, qdd)
    got = jax.jit(fused.regressor, static_argnames=("impl", "interpret"))(
        model, q, qd, qdd, impl=impl, interpret=impl == "pallas")
    assert got.dtype == dtype and got.shape == want.shape == (3, model.nv,
                                                              10 * model.nbodies + 3 * model.nv)
    assert_close(got, want, dtype)
    n = 10 * model.nbodies + model.nv  # the bodies' and the armature's columns
    pi = jaxdyn.regression.parameter_vector(model)[:n]
    assert_close(got[..., :n] @ pi, _inverse_dynamics_jit(model, q, qd, qdd, None), dtype,
                 what="Y pi against inverse dynamics")
    kernels = "fused" if impl == "pallas" else "fused-xla"
    assert_close(public(model.with_compute(kernels=kernels), q, qd, qdd), want, dtype,
                 what="public")


def test_inertial_tangents_through_the_regressor(dtype=np.float64):
    """Tangents in the inertial arrays (mass, com, inertia, armature) go through the regressor
    kernel (``d tau = Y d pi``, ``_held_tangent``, which ID's and FD's rules share; FD's in
    ``test_fused_rules_on_a_free_root``): jacfwd of ID in the masses, and grad through ID with
    the joint axes moved too (their share through the reference: both terms at once),
    against the chain kernels; on the XLA program (the Pallas regressor is checked above)."""
    model = _free_pair(dtype)
    q, qd, qdd, _ = stacked_states(model, range(2), dtype)

    @jax.jit
    def both(m):
        def inverse(**arrays):
            mm = dataclasses.replace(m, **arrays)
            return jax.vmap(lambda *s: jaxdyn.inverse_dynamics(mm, *s))(q, qd, qdd)

        jac = jax.jacfwd(lambda mass: inverse(mass=mass))(m.mass)
        with_axes = jax.grad(lambda mass, inertia, axis: jnp.sum(inverse(
            mass=mass, inertia=inertia, joint_axis=axis) ** 2), argnums=(0, 1, 2))(
            m.mass, m.inertia, m.joint_axis)
        return jac, with_axes

    want = both(model.with_compute(kernels="chain"))
    got = both(model.with_compute(kernels="fused-xla"))
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert_close(a, b, dtype)


def _lower_for_cuda(fn, *args) -> bool:
    """Whether ``jit(fn)`` lowers for CUDA here (no GPU needed): its Pallas kernels through
    Pallas' Triton lowering rules into a Triton module. jaxlib up to 0.10.2 embeds the module's
    IR in the custom call; later ones compile it at once, which needs the CUDA plugin's
    compiler: reaching that step means the module was built."""
    try:
        text = jax.jit(fn).trace(*args).lower(lowering_platforms=("cuda",)).as_text()
    except RuntimeError as e:
        if "does not have a Triton compilation handler" in str(e):
            return True
        raise
    return "triton" in text


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_every_pallas_kernel_lowers_to_triton(dtype):
    """What the interpret mode does not check: each batched kernel's Pallas program lowers
    for CUDA through Triton's lowering rules (every primitive the generated code uses has
    one), on the tree with a free root, a branch and a prismatic joint."""
    model = _free_pair(dtype)
    q, qd, qdd, _ = (jnp.asarray(x, dtype) for x in stacked_states(model, range(3)))
    f_ext = jnp.zeros((3, model.nbodies, 6), dtype)
    calls = {"inverse_dynamics": (q, qd, qdd, f_ext), "mass_matrix": (q,),
             "forward_dynamics": (q, qd, qdd, f_ext),
             "inverse_dynamics_derivatives": (q, qd, qdd), "regressor": (q, qd, qdd)}
    assert set(calls) == set(fused.BATCHED)
    for name, args in calls.items():
        assert _lower_for_cuda(lambda *a, name=name: fused.BATCHED[name](model, *a), *args), name
    assert _lower_for_cuda(lambda *a: fused.forward_dynamics_cholesky(model, *a),
                           *calls["forward_dynamics"])


def test_a_single_state_outside_vmap_runs_the_chain_kernels(dtype=np.float64):
    """On the fused path one state outside ``vmap`` is computed by the chain kernels (no
    pallas_call in its program) and a batch under ``vmap`` by the fused kernel (one)."""
    model = _free_pair(dtype).with_compute(kernels="fused")
    q, qd, qdd, tau = stacked_states(model, range(2), dtype)
    pallas_calls = lambda fn, *a: str(jax.make_jaxpr(fn)(*a)).count("pallas_call")
    for fn, args in ((lambda *s: jaxdyn.inverse_dynamics(model, *s), (q, qd, qdd)),
                     (lambda *s: jaxdyn.forward_dynamics(model, *s), (q, qd, tau)),
                     (lambda s: jaxdyn.mass_matrix(model, s), (q,)),
                     (lambda *s: jaxdyn.inverse_dynamics_derivatives(model, *s), (q, qd, qdd)),
                     (lambda *s: jaxdyn.regressor(model, *s), (q, qd, qdd))):
        assert pallas_calls(fn, *(x[0] for x in args)) == 0
        assert pallas_calls(jax.vmap(fn), *args) == 1
    assert_close(jaxdyn.forward_dynamics(model, q[0], qd[0], tau[0]),
                 jax.vmap(lambda *s: jaxdyn.forward_dynamics(model, *s))(q, qd, tau)[0], dtype)


def test_coordinate_and_tangent_maps(dtype=np.float64):
    """``G D = 1`` for the maps between q's coordinates and its tangent space, and ``D`` is
    the derivative of ``integrate_configuration`` at a zero step (a non-unit quaternion
    too)."""
    model = get("chain_two_free", dtype)
    q = np.array(stacked_states(model, range(1), dtype)[0][0])
    q[model.q_offsets[0] + 3:model.q_offsets[0] + 7] *= 1.7
    top = fused.Topology.of(model)
    D, G = fused.tangent_to_coordinates(top, q), fused.coordinates_to_tangent(top, q)
    assert_close(G @ D, np.eye(model.nv), dtype)
    step = jax.jacfwd(lambda e: jaxdyn.integrate_configuration(model, q, e, 1.0))(
        jnp.zeros(model.nv, dtype))
    # integrate_configuration normalises: compare the directions a unit quaternion moves in.
    unit = q.copy()
    for b in (b for b, t in enumerate(model.joint_types) if t == "free"):
        o = model.q_offsets[b] + 3
        unit[o:o + 4] /= np.linalg.norm(unit[o:o + 4])
    assert_close(fused.tangent_to_coordinates(top, unit), step, dtype)


def test_second_derivatives_through_the_fused_rules(dtype=np.float64):
    """A Hessian through ID, per state of a batch (vmapped, so the fused kernels run): the
    rules call the function itself, so the second order takes them again (its own tangent
    through the chain kernels' jvp)."""
    model = get("planar_2r", dtype)
    q, qd, qdd, _ = stacked_states(model, range(2), dtype)

    @jax.jit
    def hessian(m):
        return jax.vmap(jax.hessian(lambda *a: jnp.sum(jaxdyn.inverse_dynamics(m, *a) ** 2)))(
            q, qd, qdd)

    assert_close(hessian(model.with_compute(kernels="fused")),
                 hessian(model.with_compute(kernels="chain")), dtype)


def test_errors():
    model = get("chain_two_free", np.float64)
    q, qd, qdd, _ = stacked_states(model, range(2), np.float64)
    with pytest.raises(ValueError, match=r"qd: expected shape \(B, 20\)"):
        fused.inverse_dynamics(model, q, qd[:, :3], qdd, impl="xla")
    with pytest.raises(ValueError, match=r"tau: expected shape \(B, 20\)"):
        fused.forward_dynamics(model, q, qd, qdd[:, :4], impl="xla")
    with pytest.raises(ValueError, match="unknown impl 'cuda'"):
        fused.inverse_dynamics(model, q, qd, qdd, impl="cuda")
    with pytest.raises(ValueError, match=r"f_ext: expected shape \(2, 10, 6\)"):
        fused.inverse_dynamics(model, q, qd, qdd, np.zeros((2, 6)), impl="xla")
    with pytest.raises(ValueError, match="unknown kernels 'triton'"):
        model.with_compute(kernels="triton")
    ball = get("mixed_tree", np.float64)
    qb, qdb, qddb, _ = stacked_states(ball, range(2), np.float64)
    with pytest.raises(ValueError, match="1-dof joints and free-joint roots only"):
        fused.inverse_dynamics(ball, qb, qdb, qddb, impl="xla")
    # The public functions keep the general kernels for such models, whatever the option.
    out = jaxdyn.inverse_dynamics(ball.with_compute(kernels="fused"), qb[0], qdb[0], qddb[0])
    assert_close(out, jaxdyn.inverse_dynamics(ball, qb[0], qdb[0], qddb[0]), np.float64)
