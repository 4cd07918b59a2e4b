"""Test set-up: float64 is enabled so that both dtype suites run in one process; models are
built with an explicit dtype and every kernel then computes in that dtype."""

import gc
import os

# Tests are compile-bound: XLA's backend optimisation level 0 halves compile time and does
# not change what is computed. (test_cli runs the demo without it, at XLA's defaults.)
FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                      "--xla_cpu_use_fusion_emitters=false")
os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + FAST_COMPILE_FLAGS).strip()

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)

# The suite is compile-bound, and the CPU's column-sum products (jaxdyn.compute) compile ~1.5x
# slower than XLA dots. Tests therefore trace with dots (JAXDYN_PRODUCTS, read when jaxdyn is
# imported); test_products.py checks that every kernel gives the same numbers with columns
# (JAXDYN_TEST_PRODUCTS=columns runs the whole suite with them).
os.environ["JAXDYN_PRODUCTS"] = os.environ.get("JAXDYN_TEST_PRODUCTS", "dot")



# XLA's CPU JIT gives each compiled kernel memory mappings of its own: the VJP of every kernel
# (test_gradients.py) holds about 3,500, and a worker that kept every module's executables
# alive reached Linux's vm.max_map_count (65,530). mmap then failed inside LLVM ("Cannot
# allocate memory"), and throwing that error crashed the worker (benchmarks/NOTES.md). Each
# module's executables are therefore freed when it ends; JAXDYN_TEST_MAPS_LOG=<file> records
# the mappings held after every test.


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_executables():
    yield
    jax.clear_caches()
    gc.collect()


def memory_mappings() -> int:
    """Memory mappings this process holds now (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/maps") as f:
            return sum(1 for _ in f)
    except OSError:
        return 0


def pytest_runtest_teardown(item):
    log = os.environ.get("JAXDYN_TEST_MAPS_LOG")
    if log:
        with open(log, "a") as f:
            f.write(f"{os.getpid()} {memory_mappings()} {item.nodeid}\n")


#: Relative tolerances per dtype for comparisons with references.
RTOL = {np.float64: 1e-10, np.float32: 1e-4}


@pytest.fixture(params=[np.float32, np.float64], ids=["float32", "float64"])
def dtype(request):
    return request.param


def assert_close(actual, expected, dtype, rtol=None, what=""):
    """Relative agreement measured against the reference's scale (max-abs norm)."""
    actual = np.asarray(actual, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    assert actual.shape == expected.shape, f"{what}: shape {actual.shape} != {expected.shape}"
    rtol = RTOL[np.dtype(dtype).type] if rtol is None else rtol
    scale = max(1.0, float(np.max(np.abs(expected)))) if expected.size else 1.0
    err = float(np.max(np.abs(actual - expected))) / scale if expected.size else 0.0
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"
    return err


def check_derivatives(f, args, modes=("fwd", "rev"), directions=2, eps=1e-6, rtol=1e-6, seed=0):
    """``f``'s derivatives with respect to all of ``args`` (a tuple of float64 arrays or
    pytrees) against central differences along random directions ``t`` of all arguments at once.

    fwd: ``jvp(t)`` against ``(f(x + eps t) - f(x - eps t)) / (2 eps)``; rev: ``<u, J t>`` for
    a random cotangent ``u``, the same for ``vjp(u)``; both: ``<u, jvp(t)> == <vjp(u), t>``.
    Errors relative to ``max(1, |difference quotient|_inf)`` (times ``|u|_1`` in reverse
    mode). One compile each of f, its jvp and its vjp (``jax.test_util.check_grads`` compiles
    several times longer).
    """
    tree = jax.tree_util
    f = jax.jit(f)
    jvp = jax.jit(lambda x, t: jax.jvp(f, x, t)[1])
    vjp = jax.jit(lambda x, u: jax.vjp(f, *x)[1](u))
    rng = np.random.default_rng(seed)
    like = lambda x: tree.tree_map(lambda a: rng.standard_normal(np.shape(a)), x)
    dot = lambda a, b: sum(float(np.vdot(x, y)) for x, y in
                           zip(tree.tree_leaves(a), tree.tree_leaves(b)))
    args = tuple(args)
    u = like(jax.eval_shape(f, *args))
    u_l1 = sum(float(np.sum(np.abs(x))) for x in tree.tree_leaves(u))  # |<u, e>| <= |u|_1 |e|_inf
    for k in range(directions):
        t = like(args)
        plus = tree.tree_map(lambda x, d: x + eps * d, args, t)
        minus = tree.tree_map(lambda x, d: x - eps * d, args, t)
        fd = tree.tree_map(lambda a, b: (np.asarray(a) - np.asarray(b)) / (2 * eps),
                           f(*plus), f(*minus))
        scale = max([1.0] + [float(np.max(np.abs(x))) for x in tree.tree_leaves(fd)])
        u_fd = dot(u, fd)
        if "fwd" in modes:
            jt = jvp(args, t)
            err = max(float(np.max(np.abs(np.asarray(a) - b)))
                      for a, b in zip(tree.tree_leaves(jt), tree.tree_leaves(fd)))
            assert err <= rtol * scale, f"direction {k}: jvp differs from central differences " \
                                        f"by {err:.2e} (scale {scale:.2e})"
        if "rev" in modes:
            u_jt_rev = dot(vjp(args, u), t)
            assert abs(u_jt_rev - u_fd) <= rtol * scale * u_l1, (
                f"direction {k}: <vjp(u), t> = {u_jt_rev} but <u, central differences> = {u_fd}")
            if "fwd" in modes:
                u_jt = dot(u, jt)
                assert abs(u_jt - u_jt_rev) <= 1e-10 * max(1.0, abs(u_jt)), (
                    f"direction {k}: <u, jvp(t)> = {u_jt} != <vjp(u), t> = {u_jt_rev}")


# --------------------------------------------------------------------------------------------
# pytest-xdist (make test: -n 2 --dist loadgroup): keep each module on one worker (its
# module-scoped fixtures and jit caches are compiled once), except the corpus, whose robots
# are independent and spread over the workers.


def pytest_collection_modifyitems(items):
    for item in items:
        module = item.module.__name__
        if module != "test_corpus":
            item.add_marker(pytest.mark.xdist_group(module))


# --------------------------------------------------------------------------------------------
# The corpus summary (test_corpus.py records one row per robot; works under pytest-xdist).

_CORPUS_ROWS: list[dict] = []


def pytest_runtest_logreport(report):
    if report.when == "call":
        _CORPUS_ROWS.extend(v for k, v in report.user_properties if k == "corpus_row")


def pytest_terminal_summary(terminalreporter):
    if not _CORPUS_ROWS:
        return
    import corpus

    rows = sorted(_CORPUS_ROWS, key=lambda r: (r["file"], r["floating"]))
    tr = terminalreporter
    tr.section(f"example-robot-data corpus: {len(rows)} configurations vs Pinocchio")
    tr.write_line(f"{'robot':34s} {'base':8s} {'nq':>4s} {'nv':>4s} {'bodies':>6s}  "
                  "max rel. error vs Pinocchio: ID / M / FD")
    for r in rows:
        e = r["pinocchio"]
        tr.write_line(f"{corpus.robot_name(r['file']):34s} "
                      f"{'floating' if r['floating'] else 'fixed':8s} {r['nq']:4d} {r['nv']:4d} "
                      f"{r['nbodies']:6d}  " + " / ".join(f"{e[w]:.1e}" for w in corpus.QUANTITIES))
    measured = [r for r in rows if r["float32"]["inverse_dynamics"]]
    if measured:
        tr.write_line("float32 vs float64 relative error (states, median, p99, max):")
        for what, (n, med, p99, mx) in corpus.float32_envelope(measured).items():
            tr.write_line(f"  {what:18s} {n:5d}  {med:.1e}  {p99:.1e}  {mx:.1e}")
